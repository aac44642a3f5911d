# The benchmark under a harder detector (issue 15): more misses, more confusions between similar
# categories, more ghosts and noisier scores than the default SITL detector model (configs/sitl.yaml
# "detector", the defaults). The default profile is fitted to SAM3 on clean rendered frames; this one
# stands for real indoor imagery (motion blur, clutter, lighting), roughly doubling to tripling each
# error rate. Same houses and episodes as configs/eval/ablations.yaml, so runs pair with it.
# goalswarm eval --config configs/eval/hard_detector.yaml --seeds 10000-10024 --workers 2 --out runs/hard
baseline: goalswarm
subtasks_per_episode: 5
max_agents: 8
sitl:
  render_threads: 1            # two worker processes on two cores
  detector:
    miss_base: 0.15            # default 0.05
    miss_per_m: 0.10           # default 0.06: at 3 m a large object is missed 45 % of the time
    miss_small: 0.7            # default 0.5
    score_sigma: 0.15          # default 0.08
    confusion_rate: 0.15       # default 0.05
    confusion_score: 0.5       # default 0.45: confusions pass the 0.3 gate more often
    ghost_rate: 0.05           # default 0.01 per frame
    ghost_score_max: 0.7       # default 0.6
dev_seeds: {first: 0, last: 999}              # tune here
val_unseen_seeds: {first: 10000, last: 10024}  # report here; nobody tunes on these
configs:
  goalswarm:      {strategy: goalswarm, n_agents: 2}
  single:         {strategy: single, n_agents: 1}
  no_shared_map:  {strategy: no_shared_map, n_agents: 2}
  greedy:         {strategy: greedy, n_agents: 2}
  random:         {strategy: random, n_agents: 2}
