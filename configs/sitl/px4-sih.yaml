# The daemon against PX4 SITL with SIH (../shared/autopilots/px4-sih), one instance per
# vehicle: `companion --sysid N --config configs/sitl/px4-sih.yaml`, N = instance + 1.
# PX4 instance i sends its onboard (offboard API) link to UDP 127.0.0.1:14540+i from 14580+i.
vehicle:
  url: "udpin:127.0.0.1:{offboard_port}"
  autopilot: px4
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
