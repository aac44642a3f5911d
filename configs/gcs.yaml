# Ground station (goalswarm gcs). Map geometry and bus settings come from the companions' config.
bind: 127.0.0.1:8080         # web page HOST:PORT; loopback unless told otherwise
companion_config: null       # companions' YAML (map, value_map, swarm); null = their defaults
map_origin_enu_m: null       # map centre [x, y] m when the companion config leaves it to the scene
drones: [1, 2]               # drone ids; drone i's swarm PUB is the companions' template, port 7000 + i
drone_endpoints: {}          # per-drone override, e.g. {1: "tcp://10.0.0.5:7001"}
command_endpoint: null       # ground-command PUB; null = companions' swarm.gcs_endpoint (tcp://127.0.0.1:7100)
update_hz: 10.0              # frames to the browser per second (>= 5 Hz target)
tile_px: 32                  # map tiles of 32 x 32 cells (1.6 m): only changed tiles are sent, PNG
heat_every_s: 1.0            # value-map heat layer re-rendered at most 1 Hz (deltas arrive every 25 ticks)
frontier_every_s: 1.0        # frontiers of the fused map at most 1 Hz
frontier_min_cells: 8        # = companions' frontier.min_size_cells
trail_points: 600            # 60 m of trail at 0.1 m a point
trail_step_m: 0.1
events_max: 50
link_lost_s: 3.0             # = swarm.peer_timeout_s
confirm_ttl_s: 30.0          # a mission command must be confirmed within 30 s
telemetry_endpoint: null     # e.g. udpin:127.0.0.1:14550 for the autopilots' ground-station stream
telemetry_signing_key_file: null  # MAVLink 2 signing key: only telemetry signed with it is shown
