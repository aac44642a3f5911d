# The simulated world. Unknown keys are errors.
camera_rate_hz: 4.0
camera_only_connect_s: 120.0  # --camera-only retries a refused autopilot port this long (ArduCopter opens 5762 after 5760)
render_threads: 0            # render threads per camera: raycast threads / llvmpipe LP_NUM_THREADS (0 = cores; raycast at most 4)

camera:                      # same intrinsics as the companion's camera
  backend: raster            # raster (OpenGL, headless EGL; raycast + one warning if no GL context) | raycast (Embree)
  height_px: 360
  width_px: 640
  hfov_deg: 42.0
  depth_min_m: 0.5
  depth_max_m: 5.0

camera_noise:
  enabled: false
  sigma_m_per_m2: 0.001
  dropout: 0.0

scene:
  building: house            # house | office | school | warehouse | large (configs/eval/large.yaml)
  map_size_m: 24.0           # the mission map (companion map.size_m) the building must fit
  rooms_min: 4
  rooms_max: 12
  extent_min_m: 10.0
  extent_max_m: 22.0         # fits the 24 m map
  wall_height_min_m: 2.5
  wall_height_max_m: 3.0
  wall_thickness_m: 0.12
  door_width_m: 1.0
  min_passage_m: 0.5         # every instance reachable by a path this wide
  min_room_side_m: 2.6       # no room narrower than this
  reach_m: 0.8               # "reachable" = the path gets this close to the instance
  door_clear_m: 0.9          # furniture-free depth on both sides of a door
  start_clear_m: 2.0         # furniture-free square around the start (room for 8 vehicles)
  truth_cell_m: 0.1          # reachability check grid
  truth_z_min_m: 0.05        # reachability check band: everything from ankle height ...
  truth_z_max_m: 2.2         # ... to just below the lowest ceiling
  corridor_width_m: 2.2      # large buildings: corridor width (public-building corridors are 1.8-2.4 m)
  bay_depth_max_m: 8.5       # large buildings: deeper rows of rooms are split in two

vehicle:
  tau_s: 0.15
  tau_z_s: 0.3
  tau_yaw_s: 0.1
  max_speed_m_s: 1.0         # 0.25 m per 0.25 s tick
  max_vz_m_s: 1.0
  max_accel_m_s2: 4.0
  max_yaw_rate_rad_s: 2.0944 # 30 deg per tick
  radius_m: 0.17             # (paper)
  height_m: 0.2
  physics_dt_s: 0.05
  gimbal_rate_rad_s: 3.0
  collision_voxel_m: 0.05    # collision grid; the airframe stops ~8 cm (<= 16 cm) early, never inside

detector:
  enabled: true
  miss_base: 0.05
  miss_per_m: 0.06
  miss_small_area_frac: 0.004
  miss_small: 0.5
  score_sigma: 0.08
  confusion_rate: 0.05
  ghost_rate: 0.01
  latency_ms: 0.0
  match_threshold: 0.45
  category_margin: 0.1       # "couch" (sofa 0.86, chair 0.56 with MiniLM) matches only the sofa
  sim_full: 0.85             # mean of category and description similarity giving the full score
  score_max: 0.95
  full_visibility_area_frac: 0.01   # masks under 1 % of the frame score lower (sqrt)
  hard_categories: [mirror, statue] # weak SAM3 signal (paper, failure modes)
  hard_score_factor: 0.45    # chosen so far/small mirrors and statues often stay under tau = 0.3
  confusion_min_sim: 0.5
  confusion_score: 0.45
  ghost_score_min: 0.2
  ghost_score_max: 0.6
  ghost_area_min_frac: 0.005
  ghost_area_max_frac: 0.05
  report_threshold: 0.1      # the server's own output threshold (below the companion's gate)
  depth_unknown_m: 5.0       # = depth_max_m: no valid depth means far
  stream_wait_ms: 100.0      # a request may arrive before the detector's copy of its camera frame
  stream_capacity_frames: 16 # 4 s of frames at 4 Hz per vehicle
  prompt_cache_size: 1024    # prompts whose scores are kept; a peer's ever new prompts evict the oldest
  text_cache_size: 4096      # embeddings kept (prompts and the scene's descriptions)

detector_server:              # goalswarm detector's link
  curve_keys_dir: null       # CURVE keys dir: detector.key_secret + every client's <name>.key (admitted); null = plain TCP
  curve_key_name: detector   # the server's own keys are <curve_keys_dir>/detector.key(_secret)

autopilot:
  flavor: ardupilot          # or px4
  origin_lat_deg: 47.397742  # geodetic position of world (0, 0, 0) (PX4 SITL default home)
  origin_lon_deg: 8.545594
  origin_alt_m: 488.0
  gps_enabled: false         # indoors: readiness from the local position
  setpoint_timeout_s: 1.0    # PX4 COM_OF_LOSS_T default
  guided_timeout_s: 3.0      # ArduPilot GUID_TIMEOUT default
  geofence_margin_m: 0.5
  max_alt_m: 3.5
  battery_capacity_s: 1200.0
  takeoff_alt_m: 1.31        # DESIGN hover height after takeoff
  rtl_alt_m: 2.0             # under 2.5-3 m ceilings
  land_speed_m_s: 0.5        # ArduPilot LAND_SPEED 50 cm/s
  land_disarm_s: 2.0         # PX4 COM_DISARM_LAND default
  land_detect_s: 1.0         # land detector: 1 s of ~zero climb rate while descending = landed, on any surface
  land_detect_vz_m_s: 0.2    # ArduPilot: climb rate within +-20 cm/s (PX4 LNDMC_Z_VEL_MAX 0.25)
  preflight_disarm_s: 10.0   # ArduPilot DISARM_DELAY / PX4 COM_DISARM_PRFLT default
  ekf_init_s: 1.0
  pos_gain_1_s: 1.0
  yaw_gain_1_s: 2.0
  telemetry_rate_hz: 10.0
  arrive_radius_m: 0.1
  home_max_alt_diff_m: 50000.0  # ArduCopter EKF_ORIGIN_MAX_ALT_KM: home within 50 km of the origin vertically
  px4_cp_offboard: false     # PX4 documents Collision Prevention (CP_DIST) for Position mode only: not in OFFBOARD

signing:                     # MAVLink 2 signing (docs/protocol.md, "MAVLink signing")
  key_file: null             # installed on every vehicle at start (32 raw bytes or 64 hex; `goalswarm keys signing`)
  store_dir: null            # vehicle i persists its key + timestamp in DIR/vehicle<i>.signing; null = memory only
  trust_primary_link: false  # true: the primary port accepts unsigned frames, as ArduPilot's channel 0 (USB)
