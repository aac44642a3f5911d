# The paper's Table I configurations with 2 subtasks per episode (instead of 5), full 500-tick
# budget: the run that fits a 2-core machine in under an hour on the 25 val-unseen houses.
# Used for the README's results table; configs/eval/ablations.yaml is the full benchmark.
baseline: goalswarm
subtasks_per_episode: 2
sitl:
  render_threads: 1          # two worker processes on two cores: one render thread each (raycast or llvmpipe)
configs:
  goalswarm:      {strategy: goalswarm, n_agents: 2}
  single:         {strategy: single, n_agents: 1}
  greedy:         {strategy: greedy, n_agents: 2}
  no_shared_map:  {strategy: no_shared_map, n_agents: 2}
  random:         {strategy: random, n_agents: 2}
