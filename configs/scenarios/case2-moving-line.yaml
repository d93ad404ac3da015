name: case2-moving-line
description: >
  Case 2 about a moving target: a beacon (system 200, FOLLOW_TARGET at 5 Hz)
  goes in a straight line at 0.3 m/s, 60 deg east of north, from the origin;
  the three vehicles start at r = 2, 1.5, 2.5 m and 0, 150, 210 deg about it
  and follow it from the start.  Judged about where the target truly is.
duration_s: 120
model: ../qball.yaml
control: ../control.yaml
mission:
  target: {north_m: 0.0, east_m: 0.0}   # where the beacon starts
  radius_m: 2.0
  rate_rad_s: 0.15
target_motion:
  sysid: 200
  path: {kind: line, start_north_m: 0.0, start_east_m: 0.0, vn_m_s: 0.15, ve_m_s: 0.2598}
  message: follow
  rate_hz: 5
vehicles:
  - {sysid: 1, start: {radius_m: 2.0, angle_deg: 0}}
  - {sysid: 2, start: {radius_m: 1.5, angle_deg: 150}}
  - {sysid: 3, start: {radius_m: 2.5, angle_deg: 210}}
requirements:
  after_s: 60
  radius_tol_m: 0.02
  rate_tol_rad_s: 0.005
  gap_tol_rad: 0.02
swarm_requirements:
  after_s: 60
  radius_tol_m: 0.05
  rate_tol_rad_s: 0.01
  gap_tol_rad: 0.05
