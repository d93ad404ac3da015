"""Least-squares identification of ``xddot = -a1*xdot - a0*x + b*Xd(t - tau)`` per axis.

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

**The loop's delay.**  A real autopilot answers a setpoint some time after it
was sent (the link, the autopilot's scheduling, its own estimator and the
inner loops that a second-order model leaves out).  So the same two stages
are run with the setpoint delayed by tau = k * dt for every whole number of
samples k from 0 up to ``max_delay_s`` (0.5 s by default), and the tau with
the smallest output error wins.  A grid at the sample period, rather than
tau as a continuous parameter of the nonlinear fit, because:

* the record carries no finer timing: the daemon sends a setpoint only in
  answer to a position sample and stamps it with that sample's time, so the
  setpoint changes exactly on the sample grid, and where it took effect in
  between is not observable beyond what the noise allows;
* the output error is not convex in tau (a delay trades off against the
  damping and the natural frequency), and a gradient step in tau finds the
  nearest local minimum; the grid looks at all of them;
* each grid point is an ordinary fit (the delayed setpoint is just another
  input record), so it is exact on clean data for any delay on the grid,
  and 26 fits of a 50 Hz record take well under a second.

One sample (20 ms at 50 Hz, 33 ms at PX4's 30 Hz) is a fifth to a third of
the controller's 0.1 s period: finer than anything the controller could do
with the number.

**What is reported, what is kept.**  ``AxisFit.model`` is the fit at
tau = 0: the controller has no delay in its model, and the best delay-free
predictor of the recorded response is that fit (its poles absorb the delay
as best they can), not the delayed fit's parameters with the delay dropped.
``AxisFit.delay`` holds the best tau, the model fitted with it, and its fit.
The delay *matters* when it raises the fit by more than
``DELAY_MATTERS_FIT_POINTS`` (1) percentage point: then the delay-free model
misses more than 1 % of the response's spread that a pure delay explains.
On the default Qball model (1 m step, 1 cm measurement noise, 50 Hz) a
delay of 0.1 / 0.2 / 0.3 s raises the fit by 0.5 / 1.6 / 2.9 points, and
noise alone (no delay) by at most a few hundredths: the threshold sits at
about 0.15 s there, one and a half control periods.  Below it, the
delay-free poles absorb the delay (at 0.1 s, a0 comes out 8 % low) and the
disturbance observer takes what is left; above it, the delay-free model is
visibly wrong about when the vehicle answers and its a1, a0, b are bent to
hide it: compare them with the delayed fit's, which ``companion identify``
writes into the model file's header.

Samples need not be uniform: they are resampled to the sample period
(the median over spans of 10 samples; position linearly, setpoint as held).  Pure: arrays in, numbers out.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np

from companion.control.model import AxisModel


class IdentificationError(ValueError):
    """The data cannot support a fit (too short, no excitation, non-finite...)."""


MAX_DELAY_S = 0.5  # the delays tried: 0 .. this, at the sample period
DELAY_MATTERS_FIT_POINTS = 1.0  # a delay that raises the fit by more than this [percentage points] matters
_LOG_PARAM_LIMIT = 10.0  # a1, a0, b are searched within e^-10 .. e^10
_PERIOD_SPAN = 10  # the sample period is measured over this many samples (even: alternating stamps cancel)


@dataclass(frozen=True)
class DelayFit:
    """The best fit of ``xddot = -a1*xdot - a0*x + b*Xd(t - delay_s)`` over the delays tried."""

    delay_s: float  # a whole number of samples
    delay_samples: int
    model: AxisModel  # fitted together with that delay
    rms_residual_m: float
    fit_percent: float
    at_limit: bool  # the best delay is the longest tried: the true one may be longer


@dataclass(frozen=True)
class AxisFit:
    model: AxisModel  # the delay-free fit (tau = 0): what the controller's model can hold
    rms_residual_m: float  # output-error residual of that fit
    fit_percent: float  # 100 * (1 - |res| / |x - mean(x)|), the usual NRMSE fit, at tau = 0
    n_samples: int
    dt_s: float
    delay: DelayFit  # the best delay and its fit (delay 0 when no delay helps, or none was tried)

    @property
    def delay_gain_points(self) -> float:
        """How many percentage points of fit the best delay adds to the delay-free fit."""
        return self.delay.fit_percent - self.fit_percent

    @property
    def delay_matters(self) -> bool:
        return self.delay_gain_points > DELAY_MATTERS_FIT_POINTS


def resample(t_s: np.ndarray, setpoint_m: np.ndarray, position_m: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Uniform grid at the sample period: (dt_s, setpoint held, position interpolated).

    A setpoint change is put on the grid point nearest to it: the grid starts at
    the first sample, and a glitch in the sample clock (a sample 1 ms late, as
    emulators and autopilots both do now and then) leaves every later sample up
    to a period off the grid.  Taking the setpoint in force *at* each grid point
    would then move a step up to one period late, which the fit would read as
    the vehicle answering before it was asked (a0 1.7 % off on a real record).
    """
    order = np.argsort(t_s, kind="stable")
    t, u, x = t_s[order], setpoint_m[order], position_m[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, u, x = t[keep], u[keep], x[keep]
    if t.size < 20:
        raise IdentificationError(f"need at least 20 samples with distinct times, got {t.size}")
    # the period: the median over spans of ``k`` samples, over k.  PX4 stamps its 50 Hz stream
    # 16, 24, 16, 24... ms apart, where the median of single intervals is 16 or 24 ms by one
    # sample's majority; an even span sees the true 20 ms, and a rare gap still moves no median.
    k = min(_PERIOD_SPAN, (t.size - 1) // 2 * 2)
    dt = float(np.median(t[k:] - t[:-k])) / k
    grid = t[0] + dt * np.arange(int(math.floor((t[-1] - t[0]) / dt + 1e-9)) + 1)
    x_g = np.interp(grid, t, x)
    idx = np.searchsorted(t, grid + 0.5 * dt, side="right") - 1  # the setpoint in force half a period on: rounded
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


def delayed(setpoint_m: np.ndarray, samples: int) -> np.ndarray:
    """The setpoint record delayed by a whole number of samples (held at its first value before that)."""
    if samples <= 0:
        return setpoint_m
    return np.concatenate([np.full(min(samples, setpoint_m.size), setpoint_m[0]), setpoint_m[:-samples]])


def simulate_axis(model: AxisModel, dt_s: float, setpoint_m: np.ndarray, x0_m: float, v0_m_s: float,
                  delay_samples: int = 0) -> np.ndarray:
    """Exact ZOH response of one axis on a uniform grid (position at each sample).

    State [x, v] from (x0_m, v0_m_s) at sample 0; s[k+1] = Ad s[k] + Bd u[k-delay].
    The recursion runs as its transfer function in ``scipy.signal.lfilter`` (a
    python loop over the samples made each output-error fit ~50 times slower):
    x[k] = C Ad^k s0 + sum_j C Ad^(k-1-j) Bd u[j], with den(z) = det(zI - Ad).
    """
    from scipy.signal import lfilter

    d = model.discretize(dt_s)
    (a11, a12), (a21, a22) = d.ad
    b1, b2 = d.bd
    den = np.array([1.0, -(a11 + a22), a11 * a22 - a12 * a21])
    forced = lfilter([0.0, b1, a12 * b2 - a22 * b1], den, delayed(np.asarray(setpoint_m, dtype=float), delay_samples))
    # the free response x[k] = C Ad^k s0 obeys the same recursion: the impulse response
    # of a numerator chosen so that x[0] = x0 and x[1] = (Ad s0)[0]
    x1 = a11 * x0_m + a12 * v0_m_s
    impulse = np.zeros(forced.size)
    impulse[0] = 1.0
    return forced + lfilter([x0_m, x1 + den[1] * x0_m], den, impulse)


def _fit_output_error(dt: float, u: np.ndarray, x: np.ndarray, delay_samples: int,
                      start: AxisModel | None) -> tuple[AxisModel, np.ndarray]:
    """Output-error fit with the setpoint delayed by ``delay_samples``: (model, residual)."""
    from scipy.optimize import least_squares

    guess = _arx_guess(dt, delayed(u, delay_samples), x) or start or AxisModel(1.0, 1.0, 1.0)
    v0 = (x[1] - x[0]) / dt

    def residual(p: np.ndarray) -> np.ndarray:
        # log-parameters clipped to e^-10..e^10 (any airframe is well inside): a wrong delay
        # on clean data can send the search far out, where exp and the ZOH would overflow
        m = AxisModel(*np.exp(np.clip(p[:3], -_LOG_PARAM_LIMIT, _LOG_PARAM_LIMIT)))
        return simulate_axis(m, dt, u, p[3], p[4], delay_samples) - x

    p0 = np.array([math.log(guess.a1_per_s), math.log(guess.a0_per_s2), math.log(guess.b_per_s2), x[0], v0])
    sol = least_squares(residual, p0, method="lm", x_scale="jac", max_nfev=2000)
    return AxisModel(*(float(v) for v in np.exp(np.clip(sol.x[:3], -_LOG_PARAM_LIMIT, _LOG_PARAM_LIMIT)))), sol.fun


def fit_axis(t_s: np.ndarray, setpoint_m: np.ndarray, position_m: np.ndarray, max_delay_s: float = MAX_DELAY_S) -> AxisFit:
    """Fit one axis at tau = 0 (``AxisFit.model``) and at every delay up to ``max_delay_s`` (``AxisFit.delay``)."""
    t_s, setpoint_m, position_m = (np.asarray(a, dtype=float) for a in (t_s, setpoint_m, position_m))
    if not (t_s.shape == setpoint_m.shape == position_m.shape and t_s.ndim == 1):
        raise IdentificationError("t_s, setpoint_m and position_m must be 1-D arrays of one length")
    if not (np.all(np.isfinite(t_s)) and np.all(np.isfinite(setpoint_m)) and np.all(np.isfinite(position_m))):
        raise IdentificationError("non-finite values in the data")
    if not (max_delay_s >= 0 and math.isfinite(max_delay_s)):
        raise IdentificationError(f"max_delay_s: expected a finite number >= 0, got {max_delay_s!r}")
    dt, u, x = resample(t_s, setpoint_m, position_m)
    if np.ptp(u) < 1e-6 and np.ptp(x) < 1e-6:
        raise IdentificationError("neither the setpoint nor the position changes: nothing to identify from")
    spread = float(np.linalg.norm(x - x.mean()))

    def fit_percent(res: np.ndarray) -> float:
        return 100.0 * (1.0 - float(np.linalg.norm(res)) / spread) if spread > 0 else 0.0

    # at most a quarter of the record: a longer delay leaves too little response to fit
    max_k = min(int(math.floor(max_delay_s / dt + 1e-9)), x.size // 4)
    fits = []  # (k, model, residual)
    start = None
    for k in range(max_k + 1):
        model, res = _fit_output_error(dt, u, x, k, start)
        fits.append((k, model, res))
        start = model  # where the ARX stage fails, the neighbouring delay's fit is the next best start
    k0_model, k0_res = fits[0][1], fits[0][2]
    k, model, res = min(fits, key=lambda f: float(f[2] @ f[2]))
    delay = DelayFit(k * dt, k, model, float(np.sqrt(np.mean(res**2))), fit_percent(res), at_limit=k == max_k > 0)
    return AxisFit(k0_model, float(np.sqrt(np.mean(k0_res**2))), fit_percent(k0_res), int(x.size), dt, delay)
