# /etc/companion/config.yaml: settings of `companion run --config`.
# Keys are the fields of companion/runtime/config.py AppConfig (unknown keys
# are errors, so a typo stops the start instead of falling back to a default).
# The values below are the defaults; delete a line to keep the default.

setpoint_rate_hz: 20.0        # velocity setpoints to the autopilot (>= 5 Hz)
planner_rate_hz: 10.0         # planning cycles
segmentation_backend: onnx    # onnx (the runtime) or torch (needs torch)
segmentation_threads: 2       # intra-op threads of ONNX Runtime (they sleep, never spin,
                              # between frames); on 2 x86 cores 1 thread was as fast
                              # for canh-sim (13.9 vs 14.0 ms); measure on your board
gate: learned                 # learned (the keyframe gate) or always
# segmentation_weights and gate_weights default to the files shipped in the
# package (companion/data/weights); set absolute paths to use others:
# segmentation_weights: /var/lib/companion/weights/canh-sdd.onnx
# gate_weights: /var/lib/companion/weights/gate.json
map_resolution_m: 1.0         # cost-map cell size
map_margin_m: 15.0            # map = geofence (or targets) plus this margin
altitude_gain_per_s: 0.8      # vertical speed per metre of altitude error
max_climb_m_s: 1.5
costmap_interval_s: 1.0       # cost-map snapshot to the flight log

failsafe:                     # every time in seconds
  command_ttl_s: 0.3          # older planner command -> zero velocity
  hold_after_s: 2.0           # no planner command -> hold, mission aborted
  camera_zero_after_s: 1.0    # no camera frame -> zero velocity
  camera_end_after_s: 10.0    # no camera frame -> the mission's end action
  link_wait_s: 30.0           # MAVLink lost: wait this long for it to return
  link_lost_action: hold      # once it is back: hold (mission aborted), rtl or land
  low_battery_pct: 20.0       # at or below: low_battery_action
  low_battery_action: rtl     # rtl (return to launch) or land (where it is)
  no_admissible_hold_s: 5.0   # no admissible trajectory -> hold and report

camera:                       # intrinsics and mount of the camera
  width_px: 640
  height_px: 480
  hfov_deg: 70.0
  mount_pitch_deg: 40.0       # forward tilt from nadir (0 = straight down; README "Camera tilt")

mqtt:                         # missions and telemetry over MQTT (README "Missions over MQTT")
  broker_url: null            # mqtt://HOST:PORT or mqtts://HOST:PORT (TLS); null: no MQTT
  vehicle_id: null            # the <id> of the companion/<id>/... topics (required with a broker)
  # username / password: never here (this file is world-readable: the service's
  # transient user must read it): COMPANION_MQTT_USERNAME / COMPANION_MQTT_PASSWORD
  # in companion.env (root's, 0600).
  ca_file: null               # CA certificate of the broker (mqtts), a path the service can
                              # read (e.g. /etc/companion/ca.crt, 0644); null: the system's store
  telemetry_rate_hz: 4.0      # telemetry messages per second (>= 2)
  keepalive_s: 10             # the broker publishes the last will (offline) after 1.5x this
  publish_queue: 256          # messages held while the broker is slow or away (oldest dropped)
  reconnect_min_s: 0.5        # reconnect back-off, doubling up to reconnect_max_s
  reconnect_max_s: 2.0
