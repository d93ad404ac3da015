name: case2-lossy
description: >
  Case 2 (three vehicles from r = 2, 1.5, 2.5 m at 0, 150, 210 deg) over a
  lossy network: every link loses 20 % of its datagrams and delays the rest
  by 50 +- 10 ms (both directions of each vehicle link, the team bus).  It
  must still converge within twice Case 2's networked bounds.
duration_s: 60
model: ../qball.yaml
control: ../control.yaml
mission:
  target: {north_m: 0.0, east_m: 0.0}
  radius_m: 2.0
  rate_rad_s: 0.15
vehicles:
  - {sysid: 1, start: {radius_m: 2.0, angle_deg: 0}}
  - {sysid: 2, start: {radius_m: 1.5, angle_deg: 150}}
  - {sysid: 3, start: {radius_m: 2.5, angle_deg: 210}}
faults:                  # companion swarm only; ms of vehicle time (the swarm converts for the daemons)
  vehicle_link:
    uplink: {loss_pct: 20, latency_ms: 50, jitter_ms: 10}      # setpoints and commands
    downlink: {loss_pct: 20, latency_ms: 50, jitter_ms: 10}    # positions, heartbeats, acks
  team_bus: {loss_pct: 20, latency_ms: 50, jitter_ms: 10}      # each receiver on its own
requirements:            # companion simulate ignores the faults: Case 2's in-process bounds
  after_s: 30
  radius_tol_m: 0.02
  rate_tol_rad_s: 0.005
  gap_tol_rad: 0.02
swarm_requirements:      # twice case2.yaml's
  after_s: 30
  radius_tol_m: 0.1
  # The rate is the instantaneous one (the true velocity's).  Through loss and latency together it
  # had bursts of a ~1.2 Hz wobble (peaks up to 0.025 rad/s, 0.041 on a slow host) while the
  # disturbance observer compared each velocity change with the last input sent, not the one the
  # vehicle flew 130 ms later; told the delay the daemon measures (TIMESYNC), 0.006-0.009.
  rate_tol_rad_s: 0.02
  gap_tol_rad: 0.1
