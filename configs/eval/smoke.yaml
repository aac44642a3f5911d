# A fast smoke run of every configuration (used by tests/integration/test_eval_small.py):
# 2 subtasks per episode with a 40-tick budget each instead of 5 x 500. The numbers mean nothing;
# it checks that the whole pipeline runs and writes a valid results.json.
baseline: goalswarm
subtasks_per_episode: 2
max_agents: 8
coverage_every_ticks: 10
bootstrap_samples: 200
companion:
  timing:
    subtask_budget_ticks: 40
configs:
  goalswarm:      {strategy: goalswarm, n_agents: 2}
  single:         {strategy: single, n_agents: 1}
  greedy:         {strategy: greedy, n_agents: 2}
  no_shared_map:  {strategy: no_shared_map, n_agents: 2}
  random:         {strategy: random, n_agents: 2}
  goalswarm_n1:   {strategy: goalswarm, n_agents: 1}
  goalswarm_n4:   {strategy: goalswarm, n_agents: 4}
  goalswarm_n8:   {strategy: goalswarm, n_agents: 8}
