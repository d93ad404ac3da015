name: case2-gps
description: >
  Case 2 for GPS vehicles: the target is given as latitude/longitude, and each
  vehicle's EKF origin is somewhere else (tens of metres apart), so the three
  local frames differ.  Each daemon asks its vehicle for GPS_GLOBAL_ORIGIN and
  places the target in its own frame; the swarm judges in the common frame.
duration_s: 120
model: ../qball.yaml
control: ../control.yaml
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}   # the common frame (PX4 SITL home)
mission:
  target: {lat_deg: 47.3979, lon_deg: 8.5459}   # ~17.6 m north, ~23.0 m east of the common origin
  radius_m: 2.0
  rate_rad_s: 0.15
vehicles:
  - {sysid: 1, start: {radius_m: 2.0, angle_deg: 0},   origin_offset: {north_m: 0.0, east_m: 0.0}}
  - {sysid: 2, start: {radius_m: 1.5, angle_deg: 150}, origin_offset: {north_m: 40.0, east_m: -25.0}}
  - {sysid: 3, start: {radius_m: 2.5, angle_deg: 210}, origin_offset: {north_m: -60.0, east_m: 55.0}}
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
