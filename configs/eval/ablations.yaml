# The benchmark of goalswarm and its ablations (paper Table I) plus the agent-count sweep.
# goalswarm eval --config configs/eval/ablations.yaml --seeds 10000-10024 --workers 2 --out runs/val
# Every configuration runs the same episode list (scene seed, starts, subtasks), so differences are paired.
baseline: goalswarm
subtasks_per_episode: 5        # GOAT-Bench style: 5 object categories per episode
max_agents: 8                  # starts drawn per episode; a run with n drones uses the first n
start_radius_m: 1.5            # starts within this of the scene's start point
start_min_sep_m: 0.6           # two airframes (0.34 m) plus margin
start_clearance_m: 0.3         # starts 0.3 m beyond the airframe from walls and furniture (a start touching a wall was a contact at tick 0)
first_goal_min_geodesic_m: 1.5 # Habitat/GOAT: no episode starts within 1.5 m (geodesic) of its first goal
viewpoint_radius_m: 1.0        # issue 6: viewpoints within 1.0 m of the instance footprint
success_radius_m: 1.0          # issue 6: STOP within 1.0 m of a viewpoint
truth_z_m: null                # null = altitude.inspect_m (1.5 m), the height at which drones approach a goal
coverage_every_ticks: 25       # one map-sync period
bootstrap_samples: 2000
stats_seed: 0
bus:                           # simulated swarm bus (InMemoryHub)
  latency_ticks: null          # null = companion swarm.sim_latency_ticks (1 tick = 0.25 s)
  loss_prob: null              # null = companion swarm.sim_loss_prob (0)
companion: {}                  # overrides of configs/companion.yaml for every run
sitl:                          # overrides of configs/sitl.yaml
  render_threads: 1            # --workers 2 on two cores: one render thread per worker (llvmpipe or raycast)
  # camera: {backend: raycast} # the Embree camera instead of the raster one (default; raycast where no GL)
dev_seeds: {first: 0, last: 999}             # tune here
val_unseen_seeds: {first: 10000, last: 10024}  # report here; nobody tunes on these

# Each configuration may also inject faults (docs/evaluation.md "Faults", configs/eval/faults_2subtasks.yaml);
# the defaults, i.e. no fault:
#   faults: {bus_loss_prob: null, bus_latency_ticks: null, odom_noise: null, detector_latency_s: 0.0}
configs:
  goalswarm:      {strategy: goalswarm, n_agents: 2}
  single:         {strategy: single, n_agents: 1}
  greedy:         {strategy: greedy, n_agents: 2}
  no_shared_map:  {strategy: no_shared_map, n_agents: 2}
  random:         {strategy: random, n_agents: 2}
  goalswarm_n1:   {strategy: goalswarm, n_agents: 1}
  goalswarm_n4:   {strategy: goalswarm, n_agents: 4}
  goalswarm_n8:   {strategy: goalswarm, n_agents: 8}
  goalswarm_no_memory: {strategy: goalswarm, n_agents: 2, overrides: {memory: {enabled: false}}}  # issue 16: no re-query of past frames
