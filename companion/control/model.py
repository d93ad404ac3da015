"""The identified vehicle model: one second-order system per horizontal axis.

Each axis (north, east) of the Qball-X4 position loop is modelled, as in
Section II-B of the paper, by

    xddot = -a1 * xdot - a0 * x + b * Xd (+ d)

where ``x`` is the position [m], ``Xd`` the position setpoint sent to the
autopilot [m], and ``d`` an unmodelled acceleration [m/s^2] (wind, gusts,
process noise; zero in the controller's model).  Units: a1 [1/s],
a0 [1/s^2], b [1/s^2].  ``b / a0`` is the static gain from setpoint to
position (1 for a position loop without steady-state error).

This module is the single home of those parameters and of their exact
zero-order-hold discretization, shared by the emulated plant
(``sim_vehicle.dynamics``), the feedback linearization and system
identification.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

from typing import TYPE_CHECKING

from companion.bounds import Positive

if TYPE_CHECKING:
    import numpy as np

# numpy is imported where it is used: the daemon loads this module (for its
# dataclasses) before its first setpoint, and numpy costs ~0.12 s to import.


@dataclass(frozen=True)
class HorizontalState:
    """Horizontal position and velocity in the local NED frame."""

    north_m: float
    east_m: float
    vn_m_s: float
    ve_m_s: float

    def is_finite(self) -> bool:
        isfinite = math.isfinite
        return isfinite(self.north_m) and isfinite(self.east_m) and isfinite(self.vn_m_s) and isfinite(self.ve_m_s)


@dataclass(frozen=True)
class AxisModel:
    """Parameters of ``xddot = -a1*xdot - a0*x + b*Xd`` for one axis."""

    a1_per_s: Positive
    a0_per_s2: Positive
    b_per_s2: Positive

    @property
    def static_gain(self) -> float:
        """Steady-state position per metre of setpoint (b / a0)."""
        return self.b_per_s2 / self.a0_per_s2

    @property
    def natural_frequency_rad_s(self) -> float:
        return math.sqrt(self.a0_per_s2)

    @property
    def damping_ratio(self) -> float:
        return self.a1_per_s / (2.0 * math.sqrt(self.a0_per_s2))

    def continuous(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, E) of ``d/dt [x, xdot] = A [x, xdot] + B Xd + E d``."""
        import numpy as np

        a = np.array([[0.0, 1.0], [-self.a0_per_s2, -self.a1_per_s]])
        b = np.array([[0.0], [self.b_per_s2]])
        e = np.array([[0.0], [1.0]])
        return a, b, e

    def discretize(self, dt_s: float) -> "DiscreteAxis":
        """Exact zero-order-hold discretization over ``dt_s`` (cached)."""
        return _discretize(self, float(dt_s))


@dataclass(frozen=True)
class DiscreteAxis:
    """``[x, v]_{k+1} = ad @ [x, v]_k + bd * Xd_k + ed * d_k`` (inputs held over dt)."""

    dt_s: float
    ad: np.ndarray  # (2, 2)
    bd: np.ndarray  # (2,)
    ed: np.ndarray  # (2,)

    @cached_property
    def velocity_row(self) -> tuple[float, float, float]:
        """(ad[1, 0], ad[1, 1], bd[1]) as floats: the velocity update, which the sampled FL inverts every step."""
        return float(self.ad[1, 0]), float(self.ad[1, 1]), float(self.bd[1])


@lru_cache(maxsize=256)
def _discretize(axis: AxisModel, dt_s: float) -> DiscreteAxis:
    import numpy as np

    from companion.control.linalg import expm

    if not (dt_s > 0.0 and math.isfinite(dt_s)):
        raise ValueError(f"dt_s must be positive and finite, got {dt_s!r}")
    a, b, e = axis.continuous()
    # Van Loan: expm([[A, [B E]], [0, 0]] * dt) = [[Ad, [Bd Ed]], [0, I]]
    m = np.zeros((4, 4))
    m[:2, :2] = a
    m[:2, 2:3] = b
    m[:2, 3:4] = e
    phi = expm(m * dt_s)
    ad = phi[:2, :2].copy()
    bd = phi[:2, 2].copy()
    ed = phi[:2, 3].copy()
    for arr in (ad, bd, ed):
        arr.setflags(write=False)
    return DiscreteAxis(dt_s=dt_s, ad=ad, bd=bd, ed=ed)


@dataclass(frozen=True)
class VehicleModel:
    """Horizontal model of one vehicle, in the local NED frame."""

    north: AxisModel
    east: AxisModel

    def axis(self, name: str) -> AxisModel:
        if name == "north":
            return self.north
        if name == "east":
            return self.east
        raise ValueError(f"unknown axis {name!r}, expected 'north' or 'east'")

    def scaled(self, factor: float) -> "VehicleModel":
        """Every parameter multiplied by ``factor`` (for model-mismatch studies)."""

        def s(ax: AxisModel) -> AxisModel:
            return AxisModel(ax.a1_per_s * factor, ax.a0_per_s2 * factor, ax.b_per_s2 * factor)

        return VehicleModel(north=s(self.north), east=s(self.east))


def step_response(axis: AxisModel, step_m: float, duration_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position response from rest at 0 to a setpoint step of ``step_m``: (t_s, x_m)."""
    import numpy as np

    n = int(round(duration_s / dt_s))
    d = axis.discretize(dt_s)
    x = np.zeros(2)
    out = np.empty(n + 1)
    out[0] = 0.0
    for k in range(n):
        x = d.ad @ x + d.bd * step_m
        out[k + 1] = x[0]
    return np.arange(n + 1) * dt_s, out


@dataclass(frozen=True)
class StepCharacteristics:
    rise_time_s: float  # 10% -> 90% of the final value
    overshoot_pct: float
    settling_time_s: float  # last entry into the 2% band
    final_value_m: float


def step_characteristics(axis: AxisModel, step_m: float = 1.0, duration_s: float = 30.0, dt_s: float = 0.001) -> StepCharacteristics:
    import numpy as np

    t, x = step_response(axis, step_m, duration_s, dt_s)
    final = axis.static_gain * step_m
    rise_lo = t[np.argmax(x >= 0.1 * final)]
    rise_hi = t[np.argmax(x >= 0.9 * final)]
    overshoot = max(0.0, (x.max() - final) / abs(final) * 100.0)
    outside = np.nonzero(np.abs(x - final) > 0.02 * abs(final))[0]
    settling = t[outside[-1] + 1] if outside.size and outside[-1] + 1 < t.size else 0.0
    return StepCharacteristics(float(rise_hi - rise_lo), float(overshoot), float(settling), float(final))
