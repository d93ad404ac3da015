name: case2-retarget
description: >
  Case 2, then three live updates from a ground station, each to one vehicle
  and shared by the team: the radius 2 -> 3 m (at 20 s, to vehicle 1), the
  rate 0.15 -> -0.1 rad/s (at 40 s, to vehicle 2: the team turns round), and
  the target 10 m north (at 60 s, to vehicle 3).  The team re-forms after
  each; judged on the last 20 s.
duration_s: 110
model: ../qball.yaml
control: ../control.yaml
mission:
  target: {north_m: 0.0, east_m: 0.0}
  radius_m: 2.0
  rate_rad_s: 0.15
vehicles:
  - {sysid: 1, start: {radius_m: 2.0, angle_deg: 0}}
  - {sysid: 2, start: {radius_m: 1.5, angle_deg: 150}}
  - {sysid: 3, start: {radius_m: 2.5, angle_deg: 210}}
mission_changes:
  - {at_s: 20, radius_m: 3.0, via: 1}
  - {at_s: 40, rate_rad_s: -0.1, via: 2}
  - {at_s: 60, target: {north_m: 10.0, east_m: 0.0}, via: 3}
requirements:
  after_s: 90
  radius_tol_m: 0.02
  rate_tol_rad_s: 0.005
  gap_tol_rad: 0.02
swarm_requirements:
  after_s: 90
  radius_tol_m: 0.05
  rate_tol_rad_s: 0.01
  gap_tol_rad: 0.05
