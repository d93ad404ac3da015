# Default Qball-X4 horizontal model, one second-order system per axis:
#
#     xddot = -a1 * xdot - a0 * x + b * Xd        (x: position [m], Xd: setpoint [m])
#
# Where the numbers come from: the paper (Hafez et al., Sec. II-B) identifies a
# second-order response for x and y but its eqs. (9)-(10) are garbled; their
# recurring coefficient 12320/10000 suggests a1 ~ a0 ~ 1.23 for x.  We keep that
# and choose b = a0 (static gain 1: the vehicle settles *at* its setpoint, as the
# paper's Fig. 1 step response does and as any autopilot position loop with
# integral action does).  The east axis is made slightly different on purpose
# (a real airframe is never symmetric, and it exercises the per-axis FL).
#
# Step response to a 1 m setpoint step (companion.control.model.step_characteristics):
#   north: wn 1.109 rad/s, zeta 0.555 -> rise (10-90%) 1.58 s, overshoot 12.3 %, 2% settling 5.3 s
#   east:  wn 1.095 rad/s, zeta 0.593 -> rise (10-90%) 1.68 s, overshoot  9.9 %, 2% settling 5.4 s
#
# This is a starting point, not your airframe: fly `companion steptest` and fit
# your own with `companion identify`, which writes a file of this shape.
model:
  north:
    a1_per_s: 1.23
    a0_per_s2: 1.23
    b_per_s2: 1.23
  east:
    a1_per_s: 1.30
    a0_per_s2: 1.20
    b_per_s2: 1.20
