name: case2-moving-circle
description: >
  Case 2 about a target going round a 5 m circle at 0.06 rad/s (0.3 m/s, and
  0.018 m/s^2 towards the circle's centre): a beacon (system 200,
  FOLLOW_TARGET at 5 Hz: position, velocity, acceleration) that starts 5 m
  north of the origin; the team follows it from the start.
duration_s: 150
model: ../qball.yaml
control: ../control.yaml
mission:
  target: {north_m: 5.0, east_m: 0.0}   # where the beacon starts
  radius_m: 2.0
  rate_rad_s: 0.15
target_motion:
  sysid: 200
  path: {kind: circle, start_north_m: 0.0, start_east_m: 0.0, radius_m: 5.0, rate_rad_s: 0.06}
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
