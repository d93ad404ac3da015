# The per-vehicle daemon: `companion --sysid N --config configs/companion.yaml`.
# Deployed, this file lives in /etc/companion/ (see systemd/).
vehicle:
  url: "udpin:127.0.0.1:{offboard_port}"   # PX4 SITL / sim-vehicle; real hardware: serial:/dev/ttyAMA0:921600
  engage: auto            # auto: request OFFBOARD, arm, climb; manual: wait for the pilot to select OFFBOARD and arm
  altitude_m: 2.0
  setpoint_rate_hz: 20
  heartbeat_rate_hz: 1
  prestream_s: 1.5
  command_retries: 10
  command_retry_interval_s: 1.0
  climb_tolerance_m: 0.15
  climb_timeout_s: 30
  max_setpoint_offset_m: 5.0
  max_setpoint_speed_m_s: 2.0   # hand-over from a hold to the controller: the jump is blended out this fast
  signing_key_file: null  # MAVLink 2 signing with the flight controller: its 32-byte key, mode 0600 (null: unsigned)
team:
  name: encircle                      # everyone broadcasting this name is a teammate
  broadcast_address: 127.255.255.255  # on a real mesh: the subnet's broadcast address
  port: 14660
  bind_address: 0.0.0.0
  stale_after_s: 1.0                  # a teammate unheard this long leaves N...
  lost_obstacle_s: 600.0              # ...and stays an obstacle where it was last heard this much longer (or until heard again)
  # faults: {tx: {loss_pct: 20, latency_ms: 50}, rx: {}}   # test/bench knob only: impair the bus
  #   (docs/faults.md); latency/jitter in wall ms, blackouts on the vehicle clock
  signing_key_file: null              # the team's 32-byte key (`companion keygen team.key`), mode 0600; null: unsigned bus
  mission_share_s: 1.0                # the mission flown after a live update, shared this often (a missed update catches up)
gcs:
  # Ground stations and scripts (`companion mission`) change the mission in flight here, or through
  # the vehicle link when the autopilot routes its GCS's messages to component 191 (docs/missions.md).
  url: "udpin:127.0.0.1:{gcs_port}"   # {gcs_port} = 14600 + sysid - 1; this host only (a radio or router: 0.0.0.0); null: none
  signing_key_file: null              # a 32-byte key, mode 0600: unsigned or wrongly signed updates dropped (null: unsigned)
mission:
  target: {north_m: 0.0, east_m: 0.0}
  radius_m: 2.0
  rate_rad_s: 0.15
  min_separation_m: 1.0   # no two vehicles closer [m] (the whole team flies the same value); 0: not kept
  limits:                 # what a live update may ask (outside: refused, saying why)
    radius_min_m: 1.0
    radius_max_m: 30.0
    rate_max_rad_s: 0.5
    speed_max_m_s: 3.0    # radius x |rate|
    target_max_distance_m: 500.0   # a new or followed target at most this far from the target above
  transition:             # how the team moves to a new mission: centre, radius and rate, each smoothly
    target_speed_m_s: 1.0
    target_accel_m_s2: 0.5
    radius_speed_m_s: 0.25
    rate_accel_rad_s2: 0.05
  follow:                 # a moving target: another system's GLOBAL_POSITION_INT or FOLLOW_TARGET
    sysid: null           # follow it from the start (null: the fixed target; `companion mission --follow` in flight)
    timeout_s: 3.0        # unheard this long: stale
    on_stale: hold_circle # hold_circle: circle where it stopped; stop: stop encircling and hold
    velocity_time_constant_s: 1.0
    max_speed_m_s: 2.0    # a faster target is not chased (taken as stale)
model: qball.yaml
control: control.yaml
status_interval_s: 5
