"""Cartesian (local NED, horizontal) <-> polar state about a target point.

Convention: ``x`` is north and ``y`` is east, the angle is
``atan2(east - target_east, north - target_north)``, so 0 rad points north
and the angle grows towards east (clockwise seen from above, since NED's
down axis points into the ground).  A positive ``rate_rad_s`` therefore
means circling clockwise seen from above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TWO_PI = 2.0 * math.pi


class SingularPolarState(ValueError):
    """The vehicle is (numerically) on the target: the angle is undefined."""


@dataclass(slots=True)  # a per-step value, never changed: not frozen for speed (companion.control.step)
class PolarState:
    radius_m: float
    angle_rad: float  # wrapped to [0, 2pi)
    radial_speed_m_s: float
    rate_rad_s: float


def wrap_2pi(angle_rad: float) -> float:
    """Wrap to [0, 2pi)."""
    a = math.fmod(angle_rad, TWO_PI)
    if a < 0.0:
        a += TWO_PI
    return 0.0 if a >= TWO_PI else a


def wrap_pi(angle_rad: float) -> float:
    """Wrap to [-pi, pi)."""
    return wrap_2pi(angle_rad + math.pi) - math.pi


def to_polar(
    north_m: float,
    east_m: float,
    vn_m_s: float,
    ve_m_s: float,
    target_north_m: float = 0.0,
    target_east_m: float = 0.0,
    min_radius_m: float = 1e-6,
) -> PolarState:
    """Polar state of a vehicle about a target point.

    The velocity is taken as given: for a moving target pass it relative to the target
    (v - v_T), and the rates are those of the relative motion.

    Raises ``SingularPolarState`` when the vehicle is closer than
    ``min_radius_m`` to the target, where the angle and the angular rate
    are not defined.
    """
    px = north_m - target_north_m
    py = east_m - target_east_m
    r = math.hypot(px, py)
    if not r >= min_radius_m:  # also catches NaN
        raise SingularPolarState(f"radius {r!r} m below {min_radius_m} m: angle undefined")
    rdot = (px * vn_m_s + py * ve_m_s) / r
    thetadot = (px * ve_m_s - py * vn_m_s) / (r * r)
    return PolarState(r, wrap_2pi(math.atan2(py, px)), rdot, thetadot)


def from_polar(p: PolarState, target_north_m: float = 0.0, target_east_m: float = 0.0) -> tuple[float, float, float, float]:
    """(north_m, east_m, vn_m_s, ve_m_s) of a polar state."""
    c, s = math.cos(p.angle_rad), math.sin(p.angle_rad)
    vr, vt = p.radial_speed_m_s, p.radius_m * p.rate_rad_s
    return (
        target_north_m + p.radius_m * c,
        target_east_m + p.radius_m * s,
        vr * c - vt * s,
        vr * s + vt * c,
    )
