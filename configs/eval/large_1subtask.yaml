# The large split's first subtasks only: configs/eval/large.yaml with subtasks_per_episode 1 (the
# same buildings and configurations; the first goal is at least 1.5 m geodesic from every start).
# goalswarm eval --config configs/eval/large_1subtask.yaml --seeds 10000-10024 --workers 2 --out runs/large1
# The large split (issue 15): buildings a single drone cannot cover in its budget. Offices and
# schools (rooms on both sides of a 2.2 m corridor) and warehouse floors (a hall of racks and a row
# of offices), 30-45 m across with 300-1200 m^2 of reachable free space (sitl/scene/buildings.py),
# the three in turn by seed (seed mod 3 = 0 office, 1 school, 2 warehouse). The mission map is widened to 48 m at the same 5 cm cells
# (960 x 960 instead of 480 x 480; docs/evaluation.md "Large split" has what that costs).
# goalswarm eval --config configs/eval/large.yaml --seeds 10000-10024 --workers 2 --out runs/large
baseline: goalswarm
subtasks_per_episode: 1      # the first subtask only: the 5-subtask split costs ~2.5 h on 2 cores (dev: 74 s per seed for
                             #   one subtask of all five configurations, two workers)
max_agents: 8
companion:
  map:
    size_m: 48.0               # 960 cells of 5 cm
sitl:
  render_threads: 1            # two worker processes on two cores
  scene:
    building: large            # office, school, warehouse for seed mod 3 = 0, 1, 2
    map_size_m: 48.0           # = companion map.size_m
    extent_min_m: 30.0
    extent_max_m: 45.0
    wall_height_min_m: 2.7     # office and school storeys
    wall_height_max_m: 3.2
dev_seeds: {first: 0, last: 999}              # tune here
val_unseen_seeds: {first: 10000, last: 10024}  # report here; nobody tunes on these
configs:
  goalswarm:      {strategy: goalswarm, n_agents: 2}
  single:         {strategy: single, n_agents: 1}
  no_shared_map:  {strategy: no_shared_map, n_agents: 2}
  goalswarm_n4:   {strategy: goalswarm, n_agents: 4}
  goalswarm_n8:   {strategy: goalswarm, n_agents: 8}
