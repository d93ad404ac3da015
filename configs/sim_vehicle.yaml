# The emulated vehicle (`sim-vehicle`): a PX4-like MAVLink endpoint around the
# Qball model, or around a cascaded PX4/ArduCopter-like position controller.
# Times and rates are on the emulator's clock (--speedup K runs it K times
# faster than wall time).
sim_vehicle:
  model: qball.yaml                       # the airframe (path relative to this file); the qball plant's
  plant: cascaded                         # cascaded (like PX4/ArduCopter, the default) | qball (the paper's Qball-X4) (--plant)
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
  # The cascaded plant (plant: cascaded; sim_vehicle/cascaded.py): position P -> velocity PID
  # -> acceleration, with limits, a first-order attitude lag, and an estimate that wanders
  # from the truth. Its offboard link reports the estimate, its GCS link the truth.
  # Defaults: ArduCopter 4.x's parameters where it has one (named), the rest fitted to
  # ArduCopter SITL flying a 2 m circle at 0.15 rad/s open loop (last 60 s, true position):
  #   SITL, position+velocity+acceleration: radius 1.95-2.06 m, |along-track| 2.8 cm mean,
  #     4.2 cm mean error; EKF - truth: position 1.8 cm rms per axis (1.2 cm std, tau ~7 s,
  #     around a 1.3 cm offset), velocity a near-constant 1.7 cm/s per axis, white < 0.5 mm/s.
  #   SITL, position only: 30-32 cm behind along the track (v / PSC_POSXY_P = 0.30 m).
  #   These defaults, 10 seeds: radius 1.95-2.04 m (seed extremes 1.90 / 2.07), |along-track|
  #     2.1 cm mean (1.3-3.0), 3.1 cm mean error; position only 31 cm behind.
  cascaded:
    position_p_per_s: 1.0                 # PSC_POSXY_P
    position_accel_m_s2: 2.5              # WPNAV_ACCEL: sqrt law beyond accel/Kp^2 (2.5 m) of the target; 0: linear
    max_speed_m_s: 10.0                   # WPNAV_SPEED: velocity setpoint limit
    velocity_p_per_s: 2.0                 # PSC_VELXY_P
    velocity_i_per_s2: 1.0                # PSC_VELXY_I
    velocity_d: 0.5                       # PSC_VELXY_D (on d(velocity error)/dt, dimensionless)
    velocity_i_max_m_s2: 10.0             # PSC_VELXY_IMAX (1000 cm/s^2)
    velocity_error_filter_hz: 5.0         # PSC_VELXY_FLTE; 0: none
    velocity_d_filter_hz: 5.0             # PSC_VELXY_FLTD; 0: none
    max_accel_m_s2: 5.66                  # ANGLE_MAX 30 deg: g tan(30 deg)
    max_jerk_m_s3: 0.0                    # rate limit on the commanded acceleration; 0: none (it acts in the loop,
                                          # not as ArduCopter's input shaping: big steps overshoot with it)
    attitude_time_constant_s: 0.15        # attitude + rate loops as a first-order lag (ATC_INPUT_TC 0.15 s)
    setpoint_latency_s: 0.02              # a setpoint takes effect this much later
    extrapolate_target: true              # ArduCopter GUIDED advances a target by its velocity/acceleration; false: hold (PX4)
    feedforward_timeout_s: 3.0            # GUID_TIMEOUT: a target this old loses its velocity/acceleration and stops; 0: never
    control_rate_hz: 100.0
    estimator:                            # estimate - truth, per horizontal axis
      position_gm_std_m: 0.02             # Gauss-Markov (first-order) part
      position_gm_tau_s: 10.0
      position_white_std_m: 0.003         # white, per control period
      velocity_white_std_m_s: 0.002
      velocity_gm_std_m_s: 0.017          # Gauss-Markov: a slowly varying velocity bias
      velocity_gm_tau_s: 60.0
  # A PX4-SIH-like set (PX4's gains as the px4-sih launcher tunes them: MPC_XY_P 1.5,
  # MPC_XY_VEL_P_ACC 3.0, _I_ACC 1.5, _D_ACC 0.2 (default); MPC_TILTMAX_AIR 45 deg; no error filter,
  # no sqrt law, no target extrapolation; SIH's far noisier estimate). On the circle above, 8 seeds:
  # radius 1.79-2.16 m, 0.107 m mean error (PX4 SIH, measured: 1.78-2.21 m, 0.10 m).
  #   cascaded: {position_p_per_s: 1.5, position_accel_m_s2: 0.0, max_speed_m_s: 12.0, velocity_p_per_s: 3.0,
  #              velocity_i_per_s2: 1.5, velocity_d: 0.2, velocity_error_filter_hz: 0.0, max_accel_m_s2: 9.8,
  #              extrapolate_target: false,
  #              estimator: {position_gm_std_m: 0.08, position_gm_tau_s: 6.0, position_white_std_m: 0.005,
  #                          velocity_white_std_m_s: 0.01, velocity_gm_std_m_s: 0.05, velocity_gm_tau_s: 1.0}}
