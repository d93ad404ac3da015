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
# Judged on the truth, which the vehicles' own estimate is off by a 2 cm Gauss-Markov wander
# (sim_vehicle.cascaded.EstimatorNoise): that error is what is left; with a perfect estimate the
# same run is within 0.6 mm, 4e-5 rad/s, 2e-4 rad.  Measured: in process 0.062 m, 0.015 rad/s,
# 0.041 rad; through companion swarm at speedup 4, 0.054 m, 0.014 rad/s, 0.039 rad.  The paper's
# position interface on the same vehicles misses by far more (0.12 m, 0.076 rad/s).
requirements:
  after_s: 60
  radius_tol_m: 0.08
  rate_tol_rad_s: 0.02
  gap_tol_rad: 0.06
swarm_requirements:
  after_s: 60
  radius_tol_m: 0.08
  rate_tol_rad_s: 0.02
  gap_tol_rad: 0.06
