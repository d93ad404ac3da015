"""Least-squares identification of ``xddot = -a1*xdot - a0*x + b*Xd`` per axis.

As in the paper's Section II-B the model is fitted to setpoint/position
records of a step test.  Two stages:

1. **ARX (equation error), linear least squares.**  On a uniform grid
   x[k+1] = al1*x[k] + al2*x[k-1] + be1*u[k] + be2*u[k-1]; the discrete
   poles z_i map to continuous ones s_i = ln(z_i)/T, giving a1 = -(s1+s2),
   a0 = s1*s2, and b = a0 * (be1+be2)/(1-al1-al2) (static gain).  Fast and
   exact on clean data, but biased by measurement noise.
2. **Output error, nonlinear least squares** (``scipy.optimize.least_squares``)
   started from stage 1: simulate the model's exact ZOH response to the
   recorded setpoint and minimize the squared difference to the recorded
   position over (a1, a0, b, x0, xdot0).  Unbiased under measurement noise.

Samples need not be uniform: they are resampled to the median sample
period (position linearly, setpoint as held).  Pure: arrays in, numbers out.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np

from companion.control.model import AxisModel


class IdentificationError(ValueError):
    """The data cannot support a fit (too short, no excitation, non-finite...)."""


@dataclass(frozen=True)
class AxisFit:
    model: AxisModel
    rms_residual_m: float  # output-error residual
    fit_percent: float  # 100 * (1 - |res| / |x - mean(x)|), the usual NRMSE fit
    n_samples: int
    dt_s: float


def resample(t_s: np.ndarray, setpoint_m: np.ndarray, position_m: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Uniform grid at the median sample period: (dt_s, setpoint held, position interpolated)."""
    order = np.argsort(t_s, kind="stable")
    t, u, x = t_s[order], setpoint_m[order], position_m[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, u, x = t[keep], u[keep], x[keep]
    if t.size < 20:
        raise IdentificationError(f"need at least 20 samples with distinct times, got {t.size}")
    dt = float(np.median(np.diff(t)))
    grid = t[0] + dt * np.arange(int(math.floor((t[-1] - t[0]) / dt + 1e-9)) + 1)
    x_g = np.interp(grid, t, x)
    idx = np.searchsorted(t, grid + 1e-6 * dt, side="right") - 1  # tolerate rounding in the grid
    u_g = u[np.clip(idx, 0, t.size - 1)]
    return dt, u_g, x_g


def _arx_guess(dt: float, u: np.ndarray, x: np.ndarray) -> AxisModel | None:
    phi = np.column_stack([x[1:-1], x[:-2], u[1:-1], u[:-2]])
    coef, *_ = np.linalg.lstsq(phi, x[2:], rcond=None)
    al1, al2, be1, be2 = coef
    z1, z2 = np.roots([1.0, -al1, -al2])
    try:
        s1, s2 = cmath.log(complex(z1)) / dt, cmath.log(complex(z2)) / dt
    except ValueError:
        return None
    a1, a0 = -(s1 + s2).real, (s1 * s2).real
    denom = 1.0 - al1 - al2
    if not (a1 > 0 and a0 > 0 and abs(denom) > 1e-12):
        return None
    b = a0 * (be1 + be2) / denom
    return AxisModel(float(a1), float(a0), float(b)) if b > 0 else None


def simulate_axis(model: AxisModel, dt_s: float, setpoint_m: np.ndarray, x0_m: float, v0_m_s: float) -> np.ndarray:
    """Exact ZOH response of one axis on a uniform grid (position at each sample)."""
    d = model.discretize(dt_s)
    out = np.empty(setpoint_m.size)
    s = np.array([x0_m, v0_m_s])
    for k in range(setpoint_m.size):
        out[k] = s[0]
        s = d.ad @ s + d.bd * setpoint_m[k]
    return out


def fit_axis(t_s: np.ndarray, setpoint_m: np.ndarray, position_m: np.ndarray) -> AxisFit:
    from scipy.optimize import least_squares

    t_s, setpoint_m, position_m = (np.asarray(a, dtype=float) for a in (t_s, setpoint_m, position_m))
    if not (t_s.shape == setpoint_m.shape == position_m.shape and t_s.ndim == 1):
        raise IdentificationError("t_s, setpoint_m and position_m must be 1-D arrays of one length")
    if not (np.all(np.isfinite(t_s)) and np.all(np.isfinite(setpoint_m)) and np.all(np.isfinite(position_m))):
        raise IdentificationError("non-finite values in the data")
    dt, u, x = resample(t_s, setpoint_m, position_m)
    if np.ptp(u) < 1e-6 and np.ptp(x) < 1e-6:
        raise IdentificationError("neither the setpoint nor the position changes: nothing to identify from")

    guess = _arx_guess(dt, u, x) or AxisModel(1.0, 1.0, 1.0)
    v0 = (x[1] - x[0]) / dt

    def residual(p: np.ndarray) -> np.ndarray:
        m = AxisModel(*np.exp(p[:3]))
        return simulate_axis(m, dt, u, p[3], p[4]) - x

    p0 = np.array([math.log(guess.a1_per_s), math.log(guess.a0_per_s2), math.log(guess.b_per_s2), x[0], v0])
    sol = least_squares(residual, p0, method="lm", x_scale="jac", max_nfev=2000)
    model = AxisModel(*(float(v) for v in np.exp(sol.x[:3])))
    res = sol.fun
    rms = float(np.sqrt(np.mean(res**2)))
    spread = float(np.linalg.norm(x - x.mean()))
    fit = 100.0 * (1.0 - float(np.linalg.norm(res)) / spread) if spread > 0 else 0.0
    return AxisFit(model, rms, fit, int(x.size), dt)
