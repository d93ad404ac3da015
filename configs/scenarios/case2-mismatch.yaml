name: case2-mismatch
description: >
  Paper, Case 2 (same team, start and mission as case2.yaml), flown against
  vehicles that are not the controller's model and in a steady wind: the
  plants' north axis is 20 % faster than configs/qball.yaml (a1, a0, b all
  x1.2), their east axis 20 % slower (all x0.8), and a constant 0.15 m/s^2
  wind (0.12 north, -0.09 east) pushes them.  Without the disturbance
  observer (control.disturbance_observer.enabled: false) the orbit keeps a
  ~0.1 m radius offset; with it the run must meet Case 2's clean bounds.
duration_s: 120
model: ../qball.yaml          # what the controllers believe
control: ../control.yaml
plant_model:                  # what the (emulated) vehicles are
  north:                      # qball north x 1.2
    a1_per_s: 1.476
    a0_per_s2: 1.476
    b_per_s2: 1.476
  east:                       # qball east x 0.8
    a1_per_s: 1.04
    a0_per_s2: 0.96
    b_per_s2: 0.96
disturbance:
  constant_north_m_s2: 0.12
  constant_east_m_s2: -0.09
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
