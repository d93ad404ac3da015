r"""Offset-free tracking: a constant input-disturbance estimate per polar channel.

Why
---
The LMPC predicts with the feedback-linearized model rddot = u1,
thddot = u2.  Wind and a wrong vehicle model break that: the vehicle then
accelerates by ``u + d`` with an unknown ``d``, and a plain MPC settles where
its input penalty balances ``d`` -- a steady offset (Case 2 in a
0.14 m/s^2 wind: 0.095 m of radius error, nearly five times the clean
bound of 0.02 m).

Choice: a disturbance estimate, not integral action
---------------------------------------------------
Integral action would add one integrator state per channel to the MPC
(a bigger QP, a new weight to tune per channel, wind-up to manage against
the input limits, and it acts only after an error has built up).  The
disturbance estimate instead measures ``d`` directly, one control period
after it appears, and leaves the QP's size and weights as they are:

* Each step compares the measured change of the polar velocities with what
  the input applied over the last period predicted::

      d_r = (rdot_k - rdot_{k-1}) / dt - u1_{k-1}                 [m/s^2]
      d_t = r_k * ((thdot_k - thdot_{k-1}) / dt - u2_{k-1})       [m/s^2]

  (radial and tangential acceleration; ``d_t / r`` is the thddot
  disturbance), with ``dt`` the *real* time between the two steps.
* Each sample is clamped to ``max_m_s2`` and low-pass filtered with time
  constant ``time_constant_s`` (exact first order for any ``dt``), so the
  estimate stays within ``max_m_s2`` whatever the measurements do.
* The MPC predicts with ``u + d`` and penalizes ``u + d`` (the net
  acceleration, so cancelling ``d`` costs nothing in steady state); its input
  limits bound the applied ``u`` itself.  See ``companion.control.mpc``.
* The FL then asks the vehicle for the applied ``u``: together with ``d``
  the net acceleration is the one planned.

Constant in the polar frame means exact for what scales with the orbit (a
wrong gain in the model); a steady wind is constant in the local frame and
so turns at the orbit rate in the polar frame.  The low-pass follows it with
a lag of about ``rate * time_constant_s`` (7.5 % of the wind at the default
0.5 s and 0.15 rad/s), which the MPC's own feedback then handles.

``time_constant_s`` trades that lag against noise: each sample differences
two velocity measurements, so velocity noise of std ``s`` enters the
estimate with std ~ ``0.19 * s / dt`` at 0.5 s (0.3 s: ~0.30, 1 s: ~0.10;
dt = 0.1 s).  In-process Case 2 with 20 % model error and a 0.15 m/s^2 wind
leaves a 0.006 / 0.009 / 0.017 m radius error at 0.3 / 0.5 / 1 s
(``configs/scenarios/case2-mismatch.yaml``; the clean bound is 0.02 m).

``max_m_s2`` bounds what a bad estimate can do.  A model whose static gain
``b/a0`` is wrong by a fraction ``e`` acts like a disturbance of about
``e * a0 * distance from the local origin`` (0.5 m/s^2 for 20 % at 2 m)
and soon exceeds any sensible clamp: identify the model
(``companion identify``) rather than raise the clamp.

The link's delay
----------------
A setpoint computed from a position sample reaches the vehicle later: the
sample's trip down, the daemon's queue, the wait for the next send of the
setpoint stream, the setpoint's trip up (130 ms with 50 ms each way).  The
velocity change measured over a step is then the vehicle's answer to inputs
sent up to that long before, not to the last one.  Compared with the last
one, the estimate takes ``-delay x du/dt`` for a disturbance, and
cancelling it feeds the input's own change back:
through 20 % loss and 50 ms each way the team's rate then wobbled at
~1.2 Hz, up to 0.025 rad/s (0.041 on a slow host).  So ``observe`` takes
the delay (the daemon measures it with TIMESYNC, ``companion.link.latency``;
``measured_delay: false`` or none known: 0) and compares each interval
with the inputs in force over it, each that much later: exact for a pure
delay, whole steps or not.  Just after a reset, until the inputs in force
are known, it does not update.

A moving target
---------------
The polar state is the vehicle's relative to the target (position and
velocity relative) and the FL adds the target's acceleration to the relative
one (``companion.control.feedback_lin``), so the relative motion follows
``u``: the target's own motion is no disturbance.  What the caller's
``target_motion`` gets wrong -- the lag of a filtered velocity, a manoeuvre
between two reports -- does look like one, and is cancelled like wind.

Reset
-----
Back to zero, with nothing pending, on ``reset()`` (the controller calls it
when the polar state is singular and it steers radially out without the
MPC), and when the time since the last step is not in ``(0, max_gap_s]``
(ticks skipped for long, telemetry stopped, a clock restart): the input
applied then no longer explains the velocity change.

Pure: no clocks; the caller passes the elapsed time.
"""

from __future__ import annotations

import math

from companion.control.polar import PolarState
from companion.control.settings import DisturbanceObserverSettings

MAX_INPUT_DELAY_S = 1.0  # a longer input delay is taken as this (the link's own estimate drops beyond it)
TIME_EPS_S = 1e-9  # the observer's sums of dt_s: equal within this


class DisturbanceObserver:
    """``observe(polar, dt_s, input_delay_s)`` then ``applied(polar, u1, u2)``, once per control step."""

    def __init__(self, settings: DisturbanceObserverSettings = DisturbanceObserverSettings()) -> None:
        self.settings = settings
        self.radial_m_s2 = 0.0
        self.tangential_m_s2 = 0.0
        # (rdot, thdot) at the last step: what the next one is compared with.
        self._pending: tuple[float, float] | None = None
        self._t_s = 0.0  # the observer's own time: the sum of the dt_s it was given since the reset
        # The inputs applied, (from when, u1, u2), oldest first: those a delayed interval may still need.
        self._inputs: list[tuple[float, float, float]] = []

    def reset(self) -> None:
        self.radial_m_s2 = 0.0
        self.tangential_m_s2 = 0.0
        self._pending = None
        self._t_s = 0.0
        self._inputs.clear()

    def observe(self, polar: PolarState, dt_s: float, input_delay_s: float = 0.0) -> str | None:
        """Update from the state measured ``dt_s`` after the last ``applied``.

        ``input_delay_s``: how long after a step the vehicle acts on its input (the link's delay,
        ``companion.link.latency``); the interval just measured is then compared with the inputs
        in force over it, each ``input_delay_s`` late, not with the last one.  When the interval
        began before the first input known (just after a reset, or the delay grew) the estimate is
        left as it is, as on the first step after a reset.  Returns the reason when this restarted
        the estimate (``"gap"``, ``"non_finite"``), else None.
        """
        pending, self._pending = self._pending, None
        if pending is None:
            return None
        s = self.settings
        if not 0.0 < dt_s <= s.max_gap_s:  # also NaN
            self.reset()
            return "gap"
        delay_s = min(max(input_delay_s, 0.0), MAX_INPUT_DELAY_S) if input_delay_s == input_delay_s else 0.0
        t0 = self._t_s
        self._t_s = t1 = t0 + dt_s
        u = self._inputs_over(t0 - delay_s, t1 - delay_s)
        if u is None:  # the interval began before the first input we know (just after a reset)
            return None
        u1, u2 = u
        rdot0, thdot0 = pending
        raw_r = (polar.radial_speed_m_s - rdot0) / dt_s - u1
        raw_t = polar.radius_m * ((polar.rate_rad_s - thdot0) / dt_s - u2)
        lim = s.max_m_s2
        raw_r = min(max(raw_r, -lim), lim)  # min/max also map inf to the clamp;
        raw_t = min(max(raw_t, -lim), lim)
        if raw_r != raw_r or raw_t != raw_t:  # NaN passes min/max unchanged
            self.reset()
            return "non_finite"
        alpha = -math.expm1(-dt_s / s.time_constant_s)
        self.radial_m_s2 += alpha * (raw_r - self.radial_m_s2)
        self.tangential_m_s2 += alpha * (raw_t - self.tangential_m_s2)
        return None

    def applied(self, polar: PolarState, u_radial_m_s2: float, u_angular_rad_s2: float) -> None:
        """The input applied from now until the next ``observe``."""
        self._pending = (polar.radial_speed_m_s, polar.rate_rad_s)
        self._inputs.append((self._t_s, u_radial_m_s2, u_angular_rad_s2))

    def _inputs_over(self, a_s: float, b_s: float) -> tuple[float, float] | None:
        """The mean input in force over ``[a_s, b_s]`` (each input until the next), None if it began before the first.

        Drops the inputs no later interval can need (those that ended by ``a_s``).
        """
        inputs = self._inputs
        while len(inputs) > 1 and inputs[1][0] <= a_s + TIME_EPS_S:
            del inputs[0]
        if not inputs or inputs[0][0] > a_s + TIME_EPS_S:
            return None
        if len(inputs) == 1 or inputs[1][0] >= b_s:  # one input in force over the whole interval (as below, exactly)
            _, u1, u2 = inputs[0]
            return u1, u2
        span = b_s - a_s
        s1 = s2 = 0.0
        for i, (start, u1, u2) in enumerate(inputs):
            end = inputs[i + 1][0] if i + 1 < len(inputs) else math.inf
            w = min(end, b_s) - max(start, a_s)
            if w > 0.0:
                s1 += w * u1
                s2 += w * u2
        return s1 / span, s2 / span

    def input_disturbance(self, radius_m: float) -> tuple[float, float]:
        """The estimate in the MPC's input units: (rddot [m/s^2], thddot [rad/s^2]) at ``radius_m``."""
        return self.radial_m_s2, self.tangential_m_s2 / radius_m
