# Controller tuning: the LMPC on the feedback-linearized polar model and the
# formation law.  These are also the built-in defaults (a test keeps the two
# equal), so a scenario may point here or leave `control:` out.
control:
  # The formation law (companion/control/formation.py): "slots" (each vehicle derives the same
  # evenly spaced slots from every shared angle and steers to its own: the settling time does not
  # grow with N) or "ring" (the paper's eq. (20), generalized: consensus with the two neighbours;
  # the paper's figures).
  formation_law: slots
  # gamma of the ring law thdot_Di = thdot_D + gamma/N * (gap_ahead - gap_behind) [1/s]
  formation_gain: 0.5
  # The slot law: thdot_Di = thdot_D + s * gain * (slot - angle), s <= 1 the same for the whole team.
  slots:
    gain_per_s: 0.5        # rate correction per radian of slot error, formed [1/s]
    forming_gain_per_s: 1.5  # forming up: this gain until the team's largest slot error is within forming_exit_rad [1/s]
    forming_enter_rad: 0.1   # ... and again once it is over this (a teammate joined or left, a new mission) [rad]
    forming_exit_rad: 0.02   # formed within this: gain_per_s alone, the one steady precision is tuned with [rad]
    max_speed_m_s: 1.5     # the team's largest correction as a speed along the circle at R_D [m/s]
    # one out of the formation on the circle (landing on it, taking off, a pilot holding it there)
    # whose angle turns slowly enough, its gap moving no faster than this along the circle, gets a
    # slot: a gap opens for it; faster (flown across), it is only gone round [m/s]
    gap_max_speed_m_s: 0.5
  # How mission.min_separation_m is kept (companion/control/separation.py): each vehicle's MPC keeps
  # its plan in its own cell, (min separation + margin)/2 off the bisector with each teammate near it,
  # turning about the target with the pair.
  separation:
    margin_m: 0.2            # what the cells do not model: tracking error, linearization [m]
    reach_m: 3.0             # teammates beyond min separation + margin + this are not constrained [m]
    max_neighbours: 6        # the nearest this many within reach are
    uncertainty_m_s: 0.5     # a share's position grows this uncertain per second of its age [m/s]
    lost_uncertainty_s: 1.0  # a lost teammate (its vehicle holding) stays a fixed obstacle, uncertain by uncertainty_m_s x this [s]
    vertical_clearance_m: 1.5  # a teammate out of the formation this much higher is flown under [m] (+ its climb x lookahead); one below is gone round
    obstacle_lookahead_s: 2.0  # how far ahead an obstacle's climb and closing speed are looked [s]
    doubt_margin_m: 2.0        # a teammate whose horizontal estimate is in doubt is kept this much farther off, in our layer [m]
    violation_weight: 10000.0  # cost per metre a cell is entered (exact penalty: 0 when it can be kept)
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
    # compare each velocity change with the inputs the vehicle flew over it, sent the link's
    # delay earlier (the daemon measures it with TIMESYNC); false: with the last input sent
    measured_delay: true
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
    # the autopilot's own floor: the ideal circle open loop, no feedback (one vehicle alone; with a
    # teammate heard the closed loop is flown): `companion sitl KIND --floor`, daemon `--open-loop`
    open_loop: false
  # When this vehicle's own horizontal estimate is in doubt (companion/control/estimate.py: a GPS
  # glitch, an estimator reset): it says so in its share and flies its slot doubt_layer_m above the
  # circle until the estimate has been good for clear_after_s; its teammates fly on under it.
  estimate:
    max_pos_horiz_innovation: 0.3  # EKF_STATUS_REPORT pos_horiz_variance above this: in doubt (ArduPilot)
    max_position_jump_m: 0.5       # a position this far from where the last one and the velocities put it: in doubt [m]
    clear_after_s: 8.0             # in doubt until nothing was wrong for this long [s]
    doubt_layer_m: 3.0             # how far above the circle a vehicle in doubt flies [m]
    layer_rate_m_s: 1.0            # how fast it climbs there and comes back [m/s]
  mpc:
    dt_s: 0.1            # control period = prediction step [s]
    horizon: 8           # prediction horizon Np (paper: 8)
    control_horizon: 2   # control horizon Nc (paper: 2); moves after Nc are held
    weights:             # stage cost, summed over the Np predicted steps
      radius: 4.0        # (r - R_D)^2
      radial_speed: 3.0  # rdot^2 (damping)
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
