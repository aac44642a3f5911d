# A ready mission for `goalswarm launch configs/mission.yaml`: 2 drones search the built-in house
# for a chair over MAVLink against `goalswarm sitl`; about 2-3 minutes. Unknown keys are errors.
name: house-chair-2
goal: chair                  # free-text target prompt
n_drones: 2
scene: default               # the built-in house (sitl.scene.generate.default_house); or a seed / a .glb
flavor: ardupilot            # ardupilot (vehicle i on TCP 5760 + 10 (i-1)) | px4 (UDP 14540 + (i-1))
speedup: 1.0                 # SITL real-time factor; the companions' loop follows it
max_ticks: 500               # (paper) step budget per drone: 500 ticks of 0.25 s
land_at_end: true
run_dir: runs/launch         # each launch gets runs/launch/<name>-<UTC time>/
host: 127.0.0.1
ardupilot_base_port: 5760
px4_base_port: 14540
px4_local_base_port: 14580   # PX4 vehicle i sends from UDP 14580 + (i-1)
gcs_udp_port: 14550          # the SITL also sends MAVLink here for a ground station (0 = off)
camera_base_port: 6000       # camera stream of vehicle i: PUB tcp://host:(6000 + i)
detector_port: 5555
start_detector: true         # standalone SITL detector server (ground truth from the frames' instance ids)
start_gcs: false             # true: also the swarm monitor on gcs_bind
gcs_bind: 127.0.0.1:8080
sitl_config: configs/sitl.yaml
companion_config: configs/companion.yaml
curve_keys_dir: null         # a `goalswarm keys generate` dir (drone-1..N, detector, gcs): CURVE on bus + detector link
seed: 0
drones: []                   # per-drone overrides: - {id: 1, mavlink: "tcp:10.0.0.5:5760", camera: ..., offset_enu_m: [x, y, z]}
link:
  connect_timeout_s: 30.0
  link_lost_s: 3.0
  reconnect_timeout_s: 60.0
  telemetry_rate_hz: 20.0
  status_rate_hz: 2.0
  heartbeat_hz: 1.0          # own HEARTBEAT as MAV_TYPE_ONBOARD_CONTROLLER
  command_timeout_s: 1.0
  command_retries: 3
  ready_timeout_s: 60.0
  takeoff_timeout_s: 30.0
  land_timeout_s: 60.0
  takeoff_tolerance_m: 0.2
  px4_prestream_s: 1.0       # PX4 accepts OFFBOARD only after > 2 Hz setpoints; 1 s of them first
  climb_speed_m_s: 0.5
  px4_hold_position: true    # PX4: a zero horizontal velocity holds the position once braked (PX4 drifts otherwise)
  px4_hold_speed_m_s: 0.15   # ... latched below this horizontal speed
  px4_hold_after_s: 0.75     # ... or this long after the command became zero (the drift can be faster)
  px4_hold_max_m: 1.0        # ... dropped when farther than this (an estimator reset)
  px4_mute_unused: true      # PX4: stop the onboard link's unread high-rate messages (IMU, odometry, ...: ~250/s)
  source_system: null        # null = 200 + drone id: own system id (the SITL drops its own id's traffic)
  source_component: 191      # MAV_COMP_ID_ONBOARD_COMPUTER
  param_timeout_s: 3.0       # the braking parameters read at connect (ArduCopter WPNAV_ACCEL, PSC_JERK_XY) wait this long
  param_store_max: 1024      # PARAM_VALUEs kept per sender (bounded against floods)
  param_senders_max: 4       # senders whose PARAM_VALUEs are kept
  require_gps: false         # indoors: no GPS; readiness from the EKF's local position
  set_origin: true           # no home without GPS: send SET_GPS_GLOBAL_ORIGIN at these coordinates
  origin_wait_s: 5.0         # ... only after asking for the vehicle's own origin / home for 5 s
  origin_wait_gps_s: 60.0    # ... 60 s when the vehicle has a GPS receiver (ArduCopter SITL sets its own ~19 s after boot)
  fixed_camera_pitch_deg: 0.0 # no gimbal (mount command FAILED/UNSUPPORTED): the fixed camera's pitch
  origin_lat_deg: 47.397742
  origin_lon_deg: 8.545594
  origin_alt_m: 488.0
  offset_enu_m: [0.0, 0.0, 0.0]
  signing:                   # MAVLink 2 signing (docs/protocol.md, "MAVLink signing")
    key_file: null           # 32-byte key file (`goalswarm keys signing`); null = unsigned link
    link_id: 0               # link id in the companion's signatures
    install: false           # true: send SETUP_SIGNING with the key after connecting (autopilot disarmed)
