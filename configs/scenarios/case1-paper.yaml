name: case1-paper
description: >
  Paper, Case 1, flown with the paper's formation law (eq. 20, generalized;
  configs/control-paper.yaml) to reproduce its figures; case1.yaml is the same
  team with the default slot law. Case 1: three vehicles start on the circle, evenly spread
  at (2, 0), (-1, 1.732), (-1, -1.732) around a target at the origin.
duration_s: 120
model: ../qball.yaml
control: ../control-paper.yaml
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
