r"""Exact feedback linearization of the per-axis second-order model in polar form.

Derivation
----------
Per axis (x = north, y = east; first a stationary target at (x_t, y_t))::

    xddot = -a1x*xdot - a0x*x + bx*Xd
    yddot = -a1y*ydot - a0y*y + by*Yd

Write the position relative to the target as p = r*e_r with
e_r = (cos th, sin th) and e_th = (-sin th, cos th).  Differentiating twice,

    pddot = (rddot - r*thdot^2) e_r + (r*thddot + 2*rdot*thdot) e_th.

Choose the new inputs u1 = rddot and u2 = thddot.  The Cartesian
acceleration that realizes them is

    ax = (u1 - r*thdot^2) cos th - (r*u2 + 2*rdot*thdot) sin th
    ay = (u1 - r*thdot^2) sin th + (r*u2 + 2*rdot*thdot) cos th

and, because each axis model is affine in its setpoint with b != 0,

    Xd = (ax + a1x*xdot + a0x*x) / bx
    Yd = (ay + a1y*ydot + a0y*y) / by.

Substituting back gives rddot = u1 and thddot = u2 exactly, for every state
with r > 0 (the polar coordinates themselves are singular at r = 0; see
``companion.control.polar.SingularPolarState``).  In the new inputs the
polar dynamics are two double integrators,

    d/dt [r, th, rdot, thdot] = [rdot, thdot, u1, u2],

the linear model the LMPC predicts with.  Note that x and y are the
*absolute* positions in the model (a0 multiplies the position, not the
offset from the target), so the target position enters through
x = x_t + r cos th.

A moving target
---------------
With the target at p_T(t) (velocity v_T, acceleration a_T), the polar state
is that of the *relative* motion, p - p_T = r*e_r, with the relative
velocity v - v_T.  The same two lines then give the relative acceleration,
and the vehicle's absolute acceleration is

    (ax, ay) = (the relative acceleration above) + a_T,

inverted through the axis models with the vehicle's absolute state as
before: rddot = u1 and thddot = u2 exactly again, now about the moving
target.  ``target_motion`` (``TargetMotion``) carries v_T and a_T; the
default, ``FIXED_TARGET``, is the stationary case.

Sampled-data correction (``hold_s``)
------------------------------------
The map above is exact *instantaneously*.  In flight the setpoint is held
for a control period while x and xdot move, so the realized acceleration
drifts away from the requested one during the hold (at the paper's 2 m,
0.15 rad/s and a 0.1 s period this biased the orbit by 1.3e-3 rad/s and
2 mm).  With ``hold_s`` set, each axis is inverted through its exact ZOH
discretization instead: Xd is chosen so that the velocity after the hold is
``xdot + a*hold_s``, i.e. the *mean* acceleration over the hold equals the
requested one::

    xdot_{k+1} = Ad[1,0]*x + Ad[1,1]*xdot + Bd[1]*Xd  =>  Xd = (xdot + a*T - Ad[1,0]*x - Ad[1,1]*xdot) / Bd[1]

As ``hold_s -> 0`` this tends to the continuous map.
"""

from __future__ import annotations

import math

from companion.control.model import VehicleModel
from companion.control.polar import PolarState
from companion.control.settings import FIXED_TARGET, TargetMotion


def cartesian_accel(p: PolarState, u_radial_m_s2: float, u_angular_rad_s2: float) -> tuple[float, float]:
    """Cartesian (north, east) acceleration giving rddot = u1, thddot = u2."""
    c, s = math.cos(p.angle_rad), math.sin(p.angle_rad)
    a_r = u_radial_m_s2 - p.radius_m * p.rate_rad_s * p.rate_rad_s
    a_t = p.radius_m * u_angular_rad_s2 + 2.0 * p.radial_speed_m_s * p.rate_rad_s
    return a_r * c - a_t * s, a_r * s + a_t * c


def setpoint_for_accel(
    model: VehicleModel,
    north_m: float,
    east_m: float,
    vn_m_s: float,
    ve_m_s: float,
    an_m_s2: float,
    ae_m_s2: float,
    hold_s: float | None = None,
) -> tuple[float, float]:
    """Invert the axis models: the setpoint giving Cartesian acceleration (an, ae).

    ``hold_s=None``: exactly now (continuous map).  ``hold_s=T``: on average
    over a hold of T seconds (sampled-data map, see the module docstring).
    """
    n, e = model.north, model.east
    if hold_s is not None:
        n10, n11, nb = n.discretize(hold_s).velocity_row
        e10, e11, eb = e.discretize(hold_s).velocity_row
        sp_n = (vn_m_s + an_m_s2 * hold_s - n10 * north_m - n11 * vn_m_s) / nb
        sp_e = (ve_m_s + ae_m_s2 * hold_s - e10 * east_m - e11 * ve_m_s) / eb
        return sp_n, sp_e
    sp_n = (an_m_s2 + n.a1_per_s * vn_m_s + n.a0_per_s2 * north_m) / n.b_per_s2
    sp_e = (ae_m_s2 + e.a1_per_s * ve_m_s + e.a0_per_s2 * east_m) / e.b_per_s2
    return sp_n, sp_e


def fl_setpoint(
    model: VehicleModel,
    north_m: float,
    east_m: float,
    vn_m_s: float,
    ve_m_s: float,
    polar: PolarState,
    u_radial_m_s2: float,
    u_angular_rad_s2: float,
    hold_s: float | None = None,
    target_motion: TargetMotion = FIXED_TARGET,
) -> tuple[float, float]:
    """Position setpoint (Xd = north, Yd = east) realizing the virtual inputs (u1, u2).

    (north, east, vn, ve) is the vehicle's absolute state; ``polar`` must be its polar state
    relative to the target (position and velocity relative: v - v_T).  The target's
    acceleration is added to the relative one (see "A moving target").
    ``hold_s``: see ``setpoint_for_accel``.
    """
    an, ae = cartesian_accel(polar, u_radial_m_s2, u_angular_rad_s2)
    an, ae = an + target_motion.an_m_s2, ae + target_motion.ae_m_s2
    return setpoint_for_accel(model, north_m, east_m, vn_m_s, ve_m_s, an, ae, hold_s)


def accel_for_setpoint(
    model: VehicleModel,
    north_m: float,
    east_m: float,
    vn_m_s: float,
    ve_m_s: float,
    setpoint_north_m: float,
    setpoint_east_m: float,
) -> tuple[float, float]:
    """Forward model: the Cartesian (north, east) acceleration a setpoint commands at this state."""
    n, e = model.north, model.east
    an = -n.a1_per_s * vn_m_s - n.a0_per_s2 * north_m + n.b_per_s2 * setpoint_north_m
    ae = -e.a1_per_s * ve_m_s - e.a0_per_s2 * east_m + e.b_per_s2 * setpoint_east_m
    return an, ae


def polar_accel(
    model: VehicleModel,
    north_m: float,
    east_m: float,
    vn_m_s: float,
    ve_m_s: float,
    setpoint_north_m: float,
    setpoint_east_m: float,
    target_north_m: float = 0.0,
    target_east_m: float = 0.0,
    target_motion: TargetMotion = FIXED_TARGET,
) -> tuple[float, float]:
    """Forward model: (rddot, thddot) about the (moving) target produced by a setpoint at this state (r > 0)."""
    an, ae = accel_for_setpoint(model, north_m, east_m, vn_m_s, ve_m_s, setpoint_north_m, setpoint_east_m)
    tm = target_motion
    an, ae = an - tm.an_m_s2, ae - tm.ae_m_s2
    vn, ve = vn_m_s - tm.vn_m_s, ve_m_s - tm.ve_m_s
    px, py = north_m - target_north_m, east_m - target_east_m
    r = math.hypot(px, py)
    c, s = px / r, py / r
    rdot = c * vn + s * ve
    thdot = (px * ve - py * vn) / (r * r)
    rddot = an * c + ae * s + r * thdot * thdot
    thddot = (-an * s + ae * c - 2.0 * rdot * thdot) / r
    return rddot, thddot
