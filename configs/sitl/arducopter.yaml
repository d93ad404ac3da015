# The daemon against ArduCopter SITL (../shared/autopilots/arducopter-sitl), one instance per
# vehicle: `companion --sysid N --config configs/sitl/arducopter.yaml`, N = instance + 1.
# SITL instance i sends its companion link (SERIAL1) to UDP 127.0.0.1:14540+i, as PX4 SITL does;
# `companion sitl arducopter` starts a team of them with this file (docs/autopilots.md).
vehicle:
  url: "udpin:127.0.0.1:{offboard_port}"
  autopilot: ardupilot
  # position + velocity + acceleration of the MPC's reference; ArduCopter's own loops track it
  # (docs/how-it-works.md, "Setpoint interfaces").  `position` would fly the paper's FL path with `model:` below.
  interface: trajectory
  altitude_m: 2.0
team:
  name: encircle
  broadcast_address: 127.255.255.255
  port: 14660
gcs:
  url: "udpin:127.0.0.1:{gcs_port}"   # live mission updates (`companion mission --url udpout:127.0.0.1:1460N`)
mission:
  target: {lat_deg: 47.397742, lon_deg: 8.545594}   # the launchers' default home
  radius_m: 2.0
  rate_rad_s: 0.15
# Used by `interface: position` only (the trajectory interface plans on the kinematic model):
# identified on this very SITL by `companion steptest --axis both` + `companion identify`; the
# file says how.  Flown that way the team is about 3x worse (docs/autopilots.md).
model: arducopter-model.yaml
control: ../control.yaml
