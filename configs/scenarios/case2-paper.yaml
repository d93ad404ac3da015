name: case2-paper
description: >
  Paper, Case 2, flown with the paper's formation law (eq. 20, generalized;
  configs/control-paper.yaml) to reproduce its figures; case2.yaml is the same
  team with the default slot law. Case 2: three vehicles start at r = 2, 1.5, 2.5 m and angles
  0, 5pi/6, 7pi/6 rad (0, 150, 210 deg) around a target at the origin.
duration_s: 120
model: ../qball.yaml
control: ../control-paper.yaml
mission:
  target: {north_m: 0.0, east_m: 0.0}
  radius_m: 2.0
  rate_rad_s: 0.15
vehicles:
  - {sysid: 1, start: {radius_m: 2.0, angle_deg: 0}}
  - {sysid: 2, start: {radius_m: 1.5, angle_deg: 150}}
  - {sysid: 3, start: {radius_m: 2.5, angle_deg: 210}}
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
