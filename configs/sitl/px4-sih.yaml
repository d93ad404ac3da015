# The daemon against PX4 SITL with SIH (../shared/autopilots/px4-sih), one instance per vehicle:
# `companion --sysid N --config configs/sitl/px4-sih.yaml`, N = instance + 1.
# PX4 instance i sends its onboard (offboard API) link to UDP 127.0.0.1:14540+i from 14580+i;
# `companion sitl px4` starts a team of them with this file (README, "Flying the real autopilots").
vehicle:
  url: "udpin:127.0.0.1:{offboard_port}"
  autopilot: px4
  # position + velocity + acceleration of the MPC's reference; PX4's own loops track it
  # (README, "Setpoint interfaces").  `position` would fly the paper's FL path with `model:` below.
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
# file says how.
model: px4-sih-model.yaml
# The built-in controller defaults (= configs/control.yaml) but for the slot law's gain: on SIH
# 0.5 /s passed the teammates' wander into each vehicle's rate, 1.2-1.5x the rate error one PX4 alone
# fed the ideal circle open loop makes (`companion sitl px4 --floor`); with 0.25 /s, 0.85-1.24x of it
# on a quiet host (docs/autopilots.md, "The autopilot's own floor").
# The forming gain and the MPC's radius weights of the forming-up work (2026-12-25) are not used here
# yet: flown with them, the killed-daemon test's two remaining vehicles were not pi apart in its
# window (gap 0.186 rad against 0.15, fresh-clone CI), swinging round the lost teammate; its calm and
# windy floor runs passed (0.94-1.21x).  Until that is understood PX4 SIH flies as it did before.
control:
  slots: {gain_per_s: 0.25, forming_gain_per_s: 0.25}
  mpc:
    weights: {radius: 2.0, radial_speed: 2.0}
