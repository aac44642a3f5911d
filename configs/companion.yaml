# One drone's companion. Values marked (paper) are the paper's; the others the paper leaves open,
# and each says how its default was chosen. Unknown keys are errors.
strategy: goalswarm          # allocation strategy by name: goalswarm | greedy | random | no_shared_map | single

map:
  size_m: 24.0               # (paper) L
  cell_m: 0.05               # (paper) r
  z_res_m: 0.05              # r_z: same as r, so the 0.25..1.91 m band is 33 voxels
  n_semantic: 16             # (paper) K
  agent_height_m: 1.41       # (paper) h_a
  band_min_m: 0.25           # (paper) bottom of the obstacle band
  band_margin_m: 0.5         # (paper) top of band = h_a + 0.5 m
  tau_map: 1                 # tau_map: >1 hit voxel in the band; 1 rejects single-pixel depth speckle
  origin_enu_m: null         # map centre; null = the scene's centre (the mission sets it for all drones)
  floor_z_m: 0.0
  pixel_stride: 2            # project every 2nd pixel in u and v: 4x faster, >= 4 points per cell at 5 m
  ray_stride: 4              # free space from every 4th pixel: 0.26 deg apart, two rays per azimuth bin
  azimuth_bins: 720          # 0.5 deg free-space rays: 4.4 cm arc at 5 m, under one 5 cm cell

camera:
  height_px: 360             # (paper)
  width_px: 640              # (paper)
  hfov_deg: 42.0             # (paper)
  depth_min_m: 0.5           # (paper)
  depth_max_m: 5.0           # (paper)
  mount_offset_m: 0.0        # DESIGN §3: the camera sits at the vehicle position
  pitch_step_deg: 30.0       # (paper) LOOK_UP / LOOK_DOWN
  pitch_min_deg: -90.0
  pitch_max_deg: 30.0

value_map:
  mu0: 0.5                   # (paper)
  var0: 0.5                  # (paper)
  c_min: 0.25                # (paper)
  eps: 1.0e-6                # (paper: epsilon -> 0+)
  depth_falloff_m: 5.0       # confidence falls linearly to c_min at the depth limit of the camera

perception:
  endpoint: tcp://127.0.0.1:5555
  query_every_ticks: 3       # (paper)
  tau_gate: 0.3              # (paper)
  confirm_count: 2           # (paper) consecutive detections
  confirm_window: 3          # sliding window of 3 queries: 2 of them consecutive
  timeout_ms: 1000           # a query's deadline: a reply within it is used (queries run on a worker thread)
  retries: 1                 # re-sends on a fresh socket when the server's connection drops mid-query
  jpeg_quality: 90
  encoding: jpeg             # jpeg or png (OpenCV) on the wire
  min_mask_px: 20
  gate_area_ref_frac: 0.02   # gate on s*min(1, |m|/(HW)/0.02): masks >= 2 % of the frame count fully; 1.0 = eq. 5 literally
  curve_keys_dir: null       # CURVE keys dir (goalswarm keys generate): drone-<id>.key_secret + detector.key; null = plain TCP
  curve_server_key: detector # the detector server's key is <curve_keys_dir>/detector.key
  background_queries: true   # ask the detector on a worker thread: the loop never waits for it

frontier:
  min_size_cells: 8          # 40 cm of boundary at 5 cm: drops speckle frontiers
  ucb_beta: 1.7              # (paper) beta
  ucb_radius_m: 0.5          # R: about one drone footprint plus margin

bidding:
  w_utility: 1.0             # w1: utility U is O(1)
  w_cost: 0.1                # w2: 10 m of geodesic cost weighs as much as U = 1
  w_size: 0.005              # w3: a 100-cell (5 m) frontier adds 0.5
  sep_lambda: 0.5            # lambda per metre inside d_min
  d_min_m: 3.0               # about one room width
  tau_goal: 0.3              # issue 15: = the gate tau; confirmed goals hold gate values 0.3-0.5, so 0.5 never let them in
  goal_handoff: true         # issue 15: yield a goal only to a nearer peer whose heartbeat says it is exploiting it
  claim_timeout_s: 5.0
  claim_radius_m: 1.0        # claims closer than this are the same frontier
  reached_m: 0.5             # the random strategy re-picks when its target is this close

planner:
  plan_cell_m: 0.10          # planning on 10 cm cells (DESIGN §4 allows a coarser grid)
  airframe_radius_m: 0.17    # (paper) UAV radius
  inflate_margin_m: 0.15     # issue 17: paths and viewpoints keep safety.clearance_m (0.15)
  start_escape_m: 1.5        # a drone boxed in by mapped obstacles (over a counter among cupboards) is connected to free
                             #   space up to 1.5 m away; with 0.52 m it hovered 229 ticks (hard-detector dev seed 106)
  stop_cells: 3              # (paper) STOP within 3 cells (15 cm)
  viewpoint_radius_m: 1.0    # (paper) success radius
  viewpoint_standoff_m: 0.8  # stop 0.8 m from the object, inside the 1.0 m success radius: the goal check sees it whole (at 0.6 m it
                             #   rejected 10 true goals in 27 dev subtasks, at 0.95 m 1) and the last leg is 0.2 m shorter
  viewpoint_line_of_sight: true  # prefer goal points that see the object over the obstacle map (one behind a wall beside it
                             #   made the check reject a true plant: dev seed 303)
  hold_view_m: 1.5            # a drone that already sees the object from 0.8-1.5 m checks and STOPs where it is (the task
                             #   counts a STOP within 1 m of a viewpoint, itself within 1 m of the object)
  waypoint_lookahead_m: 0.75
  unknown_is_free: true
  unknown_reach_m: 1.0       # ... but only within 1 m of explored cells: FMM cost grows with free cells
  window_margin_m: 1.0       # fields cover the explored box + 1 m: frontiers lie on explored cells
  fmm_order: 1               # first order: 1.1 % off the exact geodesic on the test maze (2nd: 0.7 %), faster
  narrow_band_m: 6.0         # FMM first within 6 m (~2 ms vs ~10 ms); exact fallback to the full field

navigation:
  n_sectors: 5               # (paper)
  d_safe_m: 1.0              # (paper)
  d_safe_exploit_m: 0.5      # DESIGN §4: closer approach when exploiting a confirmed goal
  min_valid_fraction: 0.2
  stuck_ticks: 10            # (paper)
  stuck_eps_m: 0.05
  escape_ticks: 4
  max_step_m: 0.25           # (paper) MOVE_FORWARD
  max_turn_deg: 30.0         # (paper) TURN_LEFT / TURN_RIGHT
  heading_gain: 1.0
  forward_cone_deg: 45.0
  turn_slowdown: false       # off; on: forward speed x (1 - |yaw rate| / 120 deg/s) (ArduCopter touched walls turning at the
                             #   limit at full speed; one flight with it: 0 contacts; dev 300-319 SPL -0.025, contacts 0 -> 5)
  band_fraction: 0.5         # middle half of the rows: ignores floor and ceiling at the image edges
  escape_speed_fraction: 0.5 # back off at half the speed limit

altitude:
  survey_m: 3.0              # (paper)
  room_m: 2.0                # (paper)
  inspect_m: 1.5             # (paper)
  takeoff_m: 1.31            # (paper) camera height
  ceiling_margin_m: 0.4      # DESIGN §3
  survey_ticks: 8
  kp: 1.3                    # PID on vz, designed with python-control (tests/unit/test_altitude.py):
  ki: 0.0                    #   plant 1/(s(0.3 s + 1)) sampled at dt = 0.25 s: overshoot ~1 %, settling ~2 s;
  kd: 0.15                   #   any ki >= 0.1 leaves a slow tail (settling > 3 s), and the plant integrates anyway
  vz_max_m_s: 1.0
  integral_limit: 1.0
  vertical_tau_s: 0.3
  survey_pitch_deg: -30.0
  room_pitch_deg: -30.0
  inspect_pitch_deg: 0.0
  min_alt_m: 0.5             # never below the obstacle band bottom + margin
  inspect_hold_ticks: 12     # 3 s at dt = 0.25 s: four detector queries without a gated hit

timing:
  dt_s: 0.25
  sync_every_ticks: 25       # (paper)
  subtask_budget_ticks: 500  # (paper)
  setpoint_rate_hz: 10.0

swarm:
  pub_endpoint_template: tcp://127.0.0.1:{port}
  pub_base_port: 7000        # drone i publishes on 7000 + i
  gcs_endpoint: tcp://127.0.0.1:7100
  peers: []
  heartbeat_hz: 2.0
  peer_timeout_s: 3.0
  curve_keys_dir: null        # directory of CURVE keys (goalswarm keys generate); null = plain TCP
  map_request_retry_s: 1.0   # PUB/SUB slow joiner: re-ask a new peer for its full map until it arrives
  max_receive_per_call: 2000 # bounds the time one receive() can take under a flood
  hwm_messages: 1000         # ZMQ high-water mark; a full queue drops (counted), never blocks the loop
  sim_latency_ticks: 1       # lockstep eval bus: delivery one tick later, as a real bus between ticks
  sim_loss_prob: 0.0         # lockstep eval bus: per-delivery loss (issue 10 runs 0.3)

agent:
  replan_every_ticks: 4      # 1 s at dt = 0.25 s: frontiers change little faster than that
  replan_stagger: true       # drone i allocates on ticks (tick + i - 1) % 4 == 0: bidding all on one tick, each saw only
                             #   claims a replan old (three drones picked one frontier, then swapped: large dev seed 1)
  approach_m: 0.6            # last 0.6 m to the goal point flown straight, slowing to stop within 15 cm
  ceiling_m: null            # the mission may give the building's ceiling height
  default_ceiling_m: 2.5     # lowest ceiling of the houses we fly: survey flies at 2.1 m until measured
  fence_margin_m: 0.5        # geofence: the map square less 0.5 m (houses are <= 22 m in the 24 m map)
  max_alt_m: 3.2             # geofence: survey height 3.0 m plus the PID's overshoot margin
  goal_min_cells: 3          # a goal projected onto fewer than 3 cells (7.5 cm^2) is noise
  goal_blob: nearest         # the goal is the blob (>= goal_min_cells) with the nearest viewpoint by geodesic cost, not
                             #   the largest: a peer's or a remembered confusion grew larger than the chair 2 m away (dev seed 302)
  search_when_no_frontiers: true  # issue 15: frontiers run out long before the prompt was looked for everywhere
  search_var_frac: 0.9       # value-map variance above 0.9 var0: the detector never saw the cell for this prompt
  search_block_m: 1.0        # unsearched space grouped in 1 m blocks, each a target the drones bid for
  search_min_cells: 40       # at least 0.1 m^2 unsearched in a block
  landing_clear_m: 0.6       # issue 17: after the goal, land only 0.6 m from mapped obstacles (airframe + clearance
                             #   + 0.26 m of landing drift measured on a real ArduCopter), not on the object ...
  landing_search_m: 2.0      # ... searched for within 2 m
  lookaround_ticks: 12       # issue 15: a full turn (12 x 30 deg, 3 s) where each subtask starts, before leaving
  lookaround_full: false     # off: a remembered or announced goal ends the turn (on: only a live one or a held view; dev
                             #   seeds 300-319 SPL -0.019 [-0.080, +0.044], with the low turn +0.025 [-0.049, +0.100])
  lookaround_low_ticks: 0     # off; 12 = a second turn with the camera at -60 deg (a bathtub 1 m from the start is below the -30 deg view)
  lookaround_low_pitch_deg: -60.0
  lookaround_query_every_ticks: 1  # one query per 30 deg step: the 42 deg field of view leaves no gap
  search_relax: 0.5          # all searched: blocks above 0.45, 0.225, 0.11 var0 (looked at least), then any block,
  search_relax_steps: 3      #   so a drone never hovers idle while budget is left and the goal is unknown

memory:                      # keyframes kept across subtasks (issue 16): what the cameras saw, for the next prompt
  enabled: true
  max_frames: 256            # a rendered 360 x 640 frame is ~7 KB of JPEG + 10-32 KB of 16-bit depth PNG: ~8 MB
  max_bytes: 20000000        # and never more than 20 MB (real camera frames are larger; target <= 25 MB per drone)
  coverage_cell_m: 0.2       # coverage counted on 20 cm cells (4 x 4 map cells)
  min_new_frac: 0.2          # kept if a fifth of what it sees is seen by no other keyframe
  same_view_overlap: 0.8     # replaces a keyframe whose space it covers 80 % of, when it sees more
  min_view_cells: 10         # ignores frames that see under 0.4 m^2 (a wall close up)
  jpeg_quality: 90
  queries_per_tick: 2        # stored frames asked about per tick after a new prompt, beside the live query
  focus: false               # true: after a gated stored answer, ask the frames that saw that place next

safety:                      # contact-free flight (issue 17): every setpoint limited to what the drone can stop within
  enabled: true
  clearance_m: 0.15          # kept beyond the 0.17 m airframe radius (a 0.64 m wide swept corridor)
  lookahead_m: 2.0           # obstacles looked for along the motion; 1 m/s needs 0.57 m to stop
  reaction_s: 0.4            # the setpoint is held one 0.25 s tick, the velocity lags 0.15 s
  brake_accel_m_s2: 3.0      # below the vehicle model's 4 m/s^2 acceleration limit
  jerk_m_s3: null            # a real ArduCopter ramps its braking (PSC_JERK_XY 5, WPNAV_ACCEL 2.5) ...
  brake_from_autopilot: true #   ... so the companion reads those two at connect and brakes by them (PX4: these values)
  fov_margin_deg: 3.0        # motion within +-18 deg of the camera axis counts as seen
  airframe_half_height_m: 0.1
  band_margin_m: 0.1         # depth points 0.1 m above and below the airframe count
  pixel_stride: 4            # 90 x 160 of the 360 x 640 depth pixels
  memory_ticks: 20           # 5 s of recent depth points: what was ahead is beside the drone now (drift-free locally)
  max_points_per_frame: 2000 # band points kept per frame
  min_valid_fraction: 0.2    # a frame of mostly no-returns may face something nearer than 0.5 m: use the map too
  descent_guard_m: 0.1       # no descent over furniture below 0.1 m above the 1.95 m obstacle band
  guide_angle_deg: 45.0      # limited ahead: try up to 45 deg either side (15 deg steps), fly the most progress (0 = off)
  map_near_m: 0.1            # map obstacles within 0.1 m of the corridor count also in view (the pitched camera cannot see its height band up close)
  map_side_m: 0.8            # map obstacles within 0.8 m outside the camera's view count also in view (a wall corner beside the flight line; docs/notes/safety.md); 0 = off
  recover_speed_m_s: 0.2     # stopped with an obstacle inside the clearance disc: back away from it at up to 0.2 m/s (0 = off)
  peer_margin_m: 0.1         # peers are obstacles of 0.17 m + 0.1 m in the corridor (0 = off: 2.5 drone-drone contacts per subtask with 4 drones on dev)
  peer_predict_s: 1.0        # a peer's path over the next 1 s (its commanded velocity) is an obstacle too

obstacle:                    # OBSTACLE_DISTANCE to the autopilot (issue 17): 72 sectors of 5 deg, body FRD
  enabled: true
  rate_hz: 10.0              # sent from the link's own thread (the tick is 4 Hz)
  max_age_s: 1.0             # no new frame for 1 s: stop sending, the autopilot's 0.5 s timeout acts
  band_half_height_m: 0.3    # depth points within 0.3 m of the vehicle's height are obstacles
  floor_clear_m: 0.15        # below 0.15 m above the floor is floor
  pixel_stride: 4
  rays_per_sector: 3         # map rays per sector (at 5 m a sector is 0.44 m wide)

verify:                      # look again before a STOP (issue 15): confusions and ghosts confirmed from afar
  enabled: true
  hits: 3                    # three answers seeing the goal from its viewpoint verify it, four with the object in
  misses: 4                  #   view that do not reject it: true goal 0.998 / 0.96, confusion 0.002 / 0.05 (default / hard SITL detector)
  max_ticks: 24              # 6 s at most; then the majority decides (no answers: the confirmation stands)
  query_every_ticks: 1       # ask on every tick while checking (4 Hz for a few seconds, then the paper's rate again)
  radius_m: 1.0              # a hit's mask comes within 1 m of the object (= the success radius)
  reject_radius_m: 1.0       # a rejected object's goal cells within 1 m are dropped for the rest of the subtask
  held_range_m: 1.75         # checked from a held view (planner.hold_view_m), the object must be seen within 1.75 m,
                             #   else fly to the standoff and check again (a blob 0.8 m off its table: dev seed 311)
  default_z_m: 0.5           # object height when only a peer's announcement is known (furniture centre)
  stop_speed_m_s: 0.15       # STOP only once at rest (speed from the last two poses): ArduCopter's jerk-limited braking
  settle_max_ticks: 8        #   carried a held STOP 0.7 m on (docs/notes/real_autopilots.md); 2 s at most, then STOP
  stop_drift_m: 0.3          # come to rest > 0.3 m from where it checked: allocate again instead of STOPping there
  view_margin_frac: 0.8      # answers count when the object is within 80 % of the half fields of view
  aim_candidates: true       # point the gimbal at an unconfirmed candidate too (pitch 0 lost low objects)
  occlusion_tol_m: null      # off. 0.15 m: an answer counts only if the depth frame could show the object (no surface nearer
                             #   than all its points less 0.15 m). It also dropped the misses about a confusion whose map cells
                             #   lay 0.25 m behind its seen surface, and a check left unanswered keeps the confirmation:
                             #   hard-detector dev seeds 100-119, 3 false STOPs with it, 1 without (docs/notes/verify.md)
