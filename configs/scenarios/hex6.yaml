name: hex6
description: >
  Six vehicles from scattered starts (uneven angles and radii, one inside
  the circle, one far outside) around a target away from the origin;
  the team must spread to 2pi/6.
duration_s: 120
model: ../qball.yaml
control: ../control.yaml
mission:
  target: {north_m: 5.0, east_m: -3.0}
  radius_m: 2.0
  rate_rad_s: 0.15
vehicles:
  - {sysid: 1, start: {radius_m: 2.0, angle_deg: 10}}
  - {sysid: 2, start: {radius_m: 3.5, angle_deg: 35}}
  - {sysid: 3, start: {radius_m: 0.8, angle_deg: 95}}
  - {sysid: 4, start: {radius_m: 2.6, angle_deg: 170}}
  - {sysid: 5, start: {radius_m: 1.2, angle_deg: 185}}
  - {sysid: 6, start: {radius_m: 4.0, angle_deg: 300}}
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
