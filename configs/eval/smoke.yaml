# A fast smoke run of every configuration (used by tests/integration/test_eval_small.py):
# 2 subtasks per episode with a 15-tick budget each instead of 5 x 500, and a 90 x 160 camera
# (same 42 deg field of view) instead of 360 x 640 so that rendering is 16x cheaper. The numbers
# mean nothing; it checks that the whole pipeline runs and writes a valid results.json.
baseline: goalswarm
subtasks_per_episode: 2
max_agents: 8
coverage_every_ticks: 10
bootstrap_samples: 200
companion:
  timing:
    subtask_budget_ticks: 15
  camera: {height_px: 90, width_px: 160}
sitl:
  camera: {height_px: 90, width_px: 160}
  render_threads: 1
configs:
  goalswarm:      {strategy: goalswarm, n_agents: 2}
  single:         {strategy: single, n_agents: 1}
  greedy:         {strategy: greedy, n_agents: 2}
  no_shared_map:  {strategy: no_shared_map, n_agents: 2}
  random:         {strategy: random, n_agents: 2}
  goalswarm_n1:   {strategy: goalswarm, n_agents: 1}
  goalswarm_n4:   {strategy: goalswarm, n_agents: 4}
  goalswarm_n8:   {strategy: goalswarm, n_agents: 8}
