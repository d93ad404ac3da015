name: case1
description: >
  Paper, Case 1: three vehicles start on the circle, evenly spread
  at (2, 0), (-1, 1.732), (-1, -1.732) around a target at the origin.
duration_s: 120
model: ../qball.yaml
control: ../control.yaml
mission:
  target: {north_m: 0.0, east_m: 0.0}
  radius_m: 2.0
  rate_rad_s: 0.15
vehicles:
  - {sysid: 1, start: {north_m: 2.0, east_m: 0.0}}
  - {sysid: 2, start: {north_m: -1.0, east_m: 1.732}}
  - {sysid: 3, start: {north_m: -1.0, east_m: -1.732}}
requirements:
  after_s: 60
  radius_tol_m: 0.02
  rate_tol_rad_s: 0.005
  gap_tol_rad: 0.02
swarm_requirements:      # through `companion swarm` (processes, UDP, MAVLink), last half of the run
  after_s: 60
  radius_tol_m: 0.05
  rate_tol_rad_s: 0.01
  gap_tol_rad: 0.05
