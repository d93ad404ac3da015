# Controller tuning: the LMPC on the feedback-linearized polar model and the
# formation law.  These are also the built-in defaults (a test keeps the two
# equal), so a scenario may point here or leave `control:` out.
control:
  # gamma of the formation law thdot_Di = thdot_D + gamma/N * (gap_ahead - gap_behind) [1/s]
  formation_gain: 0.5
  # Closer than this to the target the polar angle is ill-defined: steer radially out.
  min_radius_m: 0.1
  # Invert the feedback linearization over the control period the setpoint is
  # held for (exact for the sampled plant) rather than instantaneously.
  sampled_fl: true
  # Teammate angles are moved forward by their shared rate for at most this long.
  max_extrapolation_s: 1.0
  # Offset-free tracking (companion/control/disturbance.py): estimate the
  # constant acceleration that wind or a wrong model adds, per polar channel
  # (radial, tangential), from the measured velocity change against the input
  # applied; the MPC cancels it within its input limits.
  disturbance_observer:
    enabled: true
    time_constant_s: 0.5   # low-pass of the estimate [s]
    max_m_s2: 0.5          # clamp of each channel's estimate [m/s^2]
    max_gap_s: 0.5         # more time than this between two steps restarts it from zero [s]
  # The trajectory interface (vehicle.interface: trajectory, the default for PX4 and ArduCopter;
  # companion/control/trajectory.py): the MPC plans a reference on the kinematic polar model and
  # the autopilot tracks its position + velocity + acceleration.  The offset vehicle - reference
  # is estimated (a part turning with the vehicle, a part fixed in the local frame) and planned
  # around, so that the vehicle, not only its reference, flies the mission.
  trajectory:
    offset_time_constant_s: 2.0        # the turning part (lag, limits) [s]
    fixed_offset_time_constant_s: 10.0 # the fixed part (wind, trim, EKF bias) [s]
    max_offset_m: 0.5                  # clamp of each part [m]
    reset_error_m: 1.0                 # the vehicle this far from its reference: restart it from the vehicle [m]
    lead_s: 0.0                        # sample the reference this far ahead of the position's time [s]
    max_gap_s: 0.5                     # longer between two steps: restart the reference [s]
  mpc:
    dt_s: 0.1            # control period = prediction step [s]
    horizon: 8           # prediction horizon Np (paper: 8)
    control_horizon: 2   # control horizon Nc (paper: 2); moves after Nc are held
    weights:             # stage cost, summed over the Np predicted steps
      radius: 2.0        # (r - R_D)^2
      radial_speed: 2.0  # rdot^2 (damping)
      rate: 200.0        # (thdot - thdot_Di)^2
      separation: 5.0    # ((gap_ahead - gap_behind)/2)^2
      u_radial: 0.2      # u1^2 = rddot^2, per move
      u_angular: 2.0     # u2^2 = thddot^2, per move
    limits:              # hard limits
      u_radial_m_s2: 1.0       # |rddot|
      u_angular_rad_s2: 0.5    # |thddot|
      radial_speed_m_s: 0.5    # |rdot| over the horizon
    solver:              # OSQP, called directly (companion/control/mpc.py)
      eps_abs: 1.0e-7
      eps_rel: 1.0e-7
      max_iter: 4000
      polishing: false   # true prints a line to stdout per solve (OSQP, even when quiet)
