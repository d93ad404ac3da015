name: case2-stale-target
description: >
  Case 2 about a target moving in a straight line at 0.3 m/s (GLOBAL_POSITION_INT
  at 5 Hz: position and velocity) whose beacon goes silent at 50 s.  After
  mission.follow.timeout_s (3 s) it is stale: with on_stale hold_circle the team
  brings the circle smoothly to a stop where the target was extrapolated to and
  keeps circling there.
duration_s: 100
model: ../qball.yaml
control: ../control.yaml
mission:
  target: {north_m: 0.0, east_m: 0.0}
  radius_m: 2.0
  rate_rad_s: 0.15
  follow: {on_stale: hold_circle, timeout_s: 3.0}
target_motion:
  sysid: 200
  path: {kind: line, start_north_m: 0.0, start_east_m: 0.0, vn_m_s: 0.3, ve_m_s: 0.0}
  message: global
  rate_hz: 5
  stop_at_s: 50
vehicles:
  - {sysid: 1, start: {radius_m: 2.0, angle_deg: 0}}
  - {sysid: 2, start: {radius_m: 1.5, angle_deg: 150}}
  - {sysid: 3, start: {radius_m: 2.5, angle_deg: 210}}
requirements:
  after_s: 80
  radius_tol_m: 0.02
  rate_tol_rad_s: 0.005
  gap_tol_rad: 0.02
swarm_requirements:
  after_s: 80
  radius_tol_m: 0.05
  rate_tol_rad_s: 0.01
  gap_tol_rad: 0.05
