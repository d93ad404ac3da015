# The emulated vehicle (`sim-vehicle`): a PX4-like MAVLink endpoint around the
# Qball model.  Times and rates are on the emulator's clock (--speedup K runs
# it K times faster than wall time).
sim_vehicle:
  model: qball.yaml                       # the airframe (path relative to this file)
  offboard_remote: "127.0.0.1:{offboard_port}"   # like PX4 SITL: 14540 + sysid - 1
  gcs_remote: "127.0.0.1:14550"           # ground-station stream; null turns it off
  physics_rate_hz: 100
  position_rate_hz: 50                    # LOCAL_POSITION_NED (MAV_CMD_SET_MESSAGE_INTERVAL changes it)
  heartbeat_rate_hz: 1                    # HEARTBEAT and SYS_STATUS
  altitude:
    time_constant_s: 1.0
    max_rate_m_s: 1.0
  disturbance:                            # see sim_vehicle/dynamics.py
    constant_north_m_s2: 0.0
    constant_east_m_s2: 0.0
    gust_std_m_s2: 0.0
    gust_tau_s: 2.0
    noise_std_m_s2: 0.0
  offboard:                               # PX4's offboard rules
    min_stream_rate_hz: 2.0               # OFFBOARD only after setpoints at > 2 Hz ...
    min_stream_duration_s: 1.0            # ... for 1 s
    loss_timeout_s: 1.0                   # COM_OF_LOSS_T: then fail over to hold
  autopilot: px4                          # px4 | ardupilot (ArduCopter on the wire: GUIDED, takeoff, no streams until asked)
  ardupilot:                              # ArduCopter's rules (autopilot: ardupilot)
    ekf_settle_s: 3.0                     # no LOCAL_POSITION_NED (no EKF origin) before this
    arm_ready_s: 8.0                      # arming refused ("PreArm: Need Position Estimate") before this
    disarm_delay_s: 10.0                  # DISARM_DELAY: armed on the ground this long -> disarmed
    takeoff_tolerance_m: 0.1
  origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}   # EKF origin of the local frame (--origin)
  faults:                                 # fault injection on the offboard link (the GCS link stays clean); a test knob
    uplink: {}                            # companion -> vehicle, before the emulator reads it
    downlink: {}                          # vehicle -> companion, before the socket
    # keys (all default 0 = clean): loss_pct, latency_ms, jitter_ms, duplicate_pct, reorder_pct,
    # reorder_hold_ms (100), blackouts: [{start_s, end_s}], seed; ms and s of emulator time.
    # CLI: --faults K=V,... (both directions), --uplink-faults / --downlink-faults (one direction).
