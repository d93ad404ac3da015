name: case2-px4-like
description: >
  Forming up on held-out vehicles: Case 2's starts on the cascaded autopilot with PX4's default
  gains (not the ArduCopter defaults the other cascaded scenarios fly, and not fitted to the
  companion), the daemons on the trajectory interface.  benchmarks/forming_up.py times it against a
  reactive law; tests/test_closed_loop.py asserts it.
duration_s: 90
model: ../qball.yaml
control: ../control.yaml
plant: cascaded            # interface: trajectory (the default for this plant)
# PX4 v1.14's multicopter defaults: MPC_XY_P 0.95, MPC_XY_VEL_P/I/D_ACC 1.8 / 0.4 / 0.2,
# MPC_XY_VEL_MAX 12 m/s, MPC_TILTMAX_AIR 45 deg (g tan 45), a linear position loop, offboard targets
# held, not extrapolated; an attitude lag of 0.1 s and 20 ms latency.  The estimate has its white
# noise (3 mm, 2 mm/s per sample) but not the EKF's slow wander (case2-cascaded's 2 cm): no law sees
# that, and under a 5 cm bound it would hide the forming up.  Light gusts: ~3 mm of tracking error.
cascaded:
  position_p_per_s: 0.95
  position_accel_m_s2: 0.0
  max_speed_m_s: 12.0
  velocity_p_per_s: 1.8
  velocity_i_per_s2: 0.4
  velocity_d: 0.2
  velocity_i_max_m_s2: 5.0
  max_accel_m_s2: 9.81
  attitude_time_constant_s: 0.1
  setpoint_latency_s: 0.02
  extrapolate_target: false
  feedforward_timeout_s: 0.0
  estimator: {position_gm_std_m: 0.0, velocity_gm_std_m_s: 0.0}
disturbance:
  gust_std_m_s2: 0.005
  gust_tau_s: 2.0
mission:
  target: {north_m: 0.0, east_m: 0.0}
  radius_m: 2.0
  rate_rad_s: 0.15
vehicles:
  - {sysid: 1, start: {radius_m: 2.0, angle_deg: 0}}
  - {sysid: 2, start: {radius_m: 1.5, angle_deg: 150}}
  - {sysid: 3, start: {radius_m: 2.5, angle_deg: 210}}
requirements:
  after_s: 30
  radius_tol_m: 0.02
  rate_tol_rad_s: 0.01
  gap_tol_rad: 0.02
swarm_requirements:
  after_s: 45
  radius_tol_m: 0.05
  rate_tol_rad_s: 0.01
  gap_tol_rad: 0.05
