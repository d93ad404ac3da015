name: case2-cascaded
description: >
  Case 2 against vehicles like the real stacks: the cascaded autopilot (sim_vehicle/cascaded.py:
  position P -> velocity PID, speed and tilt limits, attitude lag, 20 ms latency, ArduCopter's
  defaults) flying on a noisy estimate, and the daemons on the trajectory interface (position +
  velocity + acceleration).  Judged on the truth, which the estimate is off by centimetres.
duration_s: 120
model: ../qball.yaml
control: ../control.yaml
plant: cascaded            # interface: trajectory (the default for this plant)
mission:
  target: {north_m: 0.0, east_m: 0.0}
  radius_m: 2.0
  rate_rad_s: 0.15
vehicles:
  - {sysid: 1, start: {radius_m: 2.0, angle_deg: 0}}
  - {sysid: 2, start: {radius_m: 1.5, angle_deg: 150}}
  - {sysid: 3, start: {radius_m: 2.5, angle_deg: 210}}
requirements:            # in process: the truth, with the estimator's error in it
  after_s: 60
  radius_tol_m: 0.05
  rate_tol_rad_s: 0.01
  gap_tol_rad: 0.05
swarm_requirements:
  after_s: 60
  radius_tol_m: 0.05
  rate_tol_rad_s: 0.01
  gap_tol_rad: 0.05
