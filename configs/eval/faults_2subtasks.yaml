# Issue 10 "Faults": GoalSwarm (2 drones) with and without injected faults, on identical episodes,
# so each fault's SR cost is a paired difference against the clean run. Same layout as
# table1_2subtasks.yaml (2 subtasks per episode, 500-tick budget, one render thread per worker):
# goalswarm eval --config configs/eval/faults_2subtasks.yaml --seeds 10000-10024 --workers 2 --out runs/faults
# Fault fields (RunSpec.faults; docs/evaluation.md "Faults"), every default = no fault:
#   bus_loss_prob: null        # each swarm-bus delivery lost with this probability; null = bus.loss_prob
#   bus_latency_ticks: null    # swarm-bus latency in ticks; null = bus.latency_ticks
#   odom_noise: null           # odometry error of the pose the Agent sees; null = the true pose
#   detector_latency_s: 0.0    # detections reach the Agent this much later, rounded up to whole ticks
baseline: goalswarm
subtasks_per_episode: 2
sitl:
  render_threads: 1          # two worker processes on two cores: one render thread each (raycast or llvmpipe)
configs:
  goalswarm:         {strategy: goalswarm, n_agents: 2}
  goalswarm_loss30:  {strategy: goalswarm, n_agents: 2, faults: {bus_loss_prob: 0.3}}
  goalswarm_odom:                    # typical indoor VIO drift (the OdomNoiseConfig defaults), ~1.3 % of distance
    strategy: goalswarm
    n_agents: 2
    faults:
      odom_noise:
        scale_sigma: 0.01            # std of the scale error, drawn once per drone and episode
        xy_walk_m_per_sqrt_m: 0.06   # xy random walk per axis, m per sqrt(m) flown
        yaw_walk_rad_per_sqrt_s: 0.003  # heading random walk, rad per sqrt(s) (~1.3 deg after 1 min)
        xy_white_m: 0.02             # white noise per axis, m
        z_white_m: 0.02              # white noise of height, m (no drift: rangefinder)
        yaw_white_rad: 0.005         # white noise of heading, rad (0.3 deg)
  goalswarm_lat250:  {strategy: goalswarm, n_agents: 2, faults: {detector_latency_s: 0.25}}  # 1 tick
  # not a fault: the paired effect of the setpoint safety filter (companion/core/safety.py, issue 17)
  goalswarm_no_safety: {strategy: goalswarm, n_agents: 2, overrides: {safety: {enabled: false}}}
