# The daemon against ArduCopter SITL (../shared/autopilots/arducopter-sitl), one instance per
# vehicle: `companion --sysid N --config configs/sitl/arducopter.yaml`, N = instance + 1.
# SITL instance i sends its companion link (SERIAL1) to UDP 127.0.0.1:14540+i, as PX4 SITL does.
vehicle:
  url: "udpin:127.0.0.1:{offboard_port}"
  autopilot: ardupilot
  altitude_m: 2.0
team:
  name: encircle
  broadcast_address: 127.255.255.255
  port: 14660
mission:
  target: {lat_deg: 47.397742, lon_deg: 8.545594}   # the launchers' default home
  radius_m: 2.0
  rate_rad_s: 0.15
model: ../qball.yaml
control: ../control.yaml
