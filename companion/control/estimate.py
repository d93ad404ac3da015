"""Is this vehicle's own horizontal position estimate in doubt?  Pure: no sockets, clocks or logging.

What the companion can know of its autopilot's estimate is what the autopilot reports and what
its positions show:

* ArduPilot's EKF_STATUS_REPORT: its flags (no horizontal position, constant-position mode,
  uninitialized, GPS glitching) and ``pos_horiz_variance``, the square root of the horizontal
  position innovation's test ratio.  Measured on ArduCopter SITL hovering, a 3 m GPS glitch
  (``SIM_GPS1_GLTCH_X``) for 5 s: the ratio goes from about 0.01 to 0.72 on the first report
  after the glitch starts and to 0.81 after it ends, each time back under 0.3 within about
  1.5 s; the flags do not change; the EKF takes the glitched GPS within about 1 s and the
  vehicle, holding its estimate, moves 3.3 m in truth.
* A LOCAL_POSITION_NED that is farther from the last one than the two velocities explain
  (``max_position_jump_m``): an estimator reset (PX4's EKF2 resets show so; ArduPilot's too).

Either starts a doubt; it ends once nothing has been wrong for ``clear_after_s``.  What this
cannot catch: an offset the estimator takes without a large innovation (a GPS that drifts
slowly, or a glitch that outlasts ``clear_after_s``: the innovation is back under the threshold
while the GPS is still off), which is where the estimate and the truth part without any sign
the companion can see.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control.settings import EstimateSettings

# ArduPilot's EKF_STATUS_FLAGS (ardupilotmega.xml)
EKF_VELOCITY_HORIZ = 2
EKF_POS_HORIZ_ABS = 16
EKF_CONST_POS_MODE = 128
EKF_UNINITIALIZED = 1024
EKF_GPS_GLITCHING = 32768
EKF_NEEDED = EKF_VELOCITY_HORIZ | EKF_POS_HORIZ_ABS  # without these, no horizontal position to fly the circle on
EKF_BAD = EKF_CONST_POS_MODE | EKF_UNINITIALIZED | EKF_GPS_GLITCHING


@dataclass(frozen=True)
class EstimatorReport:
    """The autopilot's word on its horizontal estimate (ArduPilot: EKF_STATUS_REPORT)."""

    flags: int
    pos_horiz_innovation: float  # the square root of the horizontal position test ratio (1: at the gate)


def report_problem(report: EstimatorReport, settings: EstimateSettings) -> str | None:
    """Why ``report`` puts the estimate in doubt, or None."""
    if report.flags & EKF_NEEDED != EKF_NEEDED:
        return f"no horizontal position (EKF flags {report.flags:#06x})"
    if report.flags & EKF_BAD:
        return f"EKF flags {report.flags:#06x} (constant position, uninitialized or GPS glitching)"
    v = report.pos_horiz_innovation
    if not v <= settings.max_pos_horiz_innovation:  # NaN: in doubt
        return f"horizontal position innovation {v:.2f} > {settings.max_pos_horiz_innovation:g}"
    return None


class EstimateHealth:
    """Tracks the doubt, on the vehicle's clock: ``on_report`` and ``on_position`` feed it, ``in_doubt`` says."""

    def __init__(self, settings: EstimateSettings) -> None:
        self.settings = settings
        self.last_bad_s = -math.inf  # when something was last wrong (vehicle time)
        self.reason: str | None = None  # what was last wrong
        self.doubts = 0  # how many times a doubt started
        self._last: tuple[float, float, float, float, float] | None = None  # t, north, east, vn, ve
        self._doubt = False
        self.layer_up_m = 0.0  # how far above the circle to fly now (ramped to doubt_layer_m and back)

    def _bad(self, t_s: float, reason: str) -> None:
        if not self.in_doubt(t_s):
            self.doubts += 1
        self.last_bad_s, self.reason = t_s, reason

    def on_report(self, t_s: float, report: EstimatorReport) -> str | None:
        """The autopilot's report, received at vehicle time ``t_s``: what is wrong, or None."""
        problem = report_problem(report, self.settings)
        if problem is not None:
            self._bad(t_s, problem)
        return problem

    def on_position(self, t_s: float, north_m: float, east_m: float, vn_m_s: float, ve_m_s: float) -> str | None:
        """A LOCAL_POSITION_NED sample (in order): a jump the velocities do not explain, or None."""
        last, self._last = self._last, (t_s, north_m, east_m, vn_m_s, ve_m_s)
        if last is None:
            return None
        t0, n0, e0, vn0, ve0 = last
        dt = t_s - t0
        if not 0.0 < dt <= 1.0:  # a gap (or a reboot): nothing to compare with
            return None
        jump = math.hypot(north_m - n0 - 0.5 * (vn0 + vn_m_s) * dt, east_m - e0 - 0.5 * (ve0 + ve_m_s) * dt)
        if jump > self.settings.max_position_jump_m:
            problem = f"position jumped {jump:.2f} m"
            self._bad(t_s, problem)
            return problem
        return None

    def in_doubt(self, t_s: float) -> bool:
        return t_s - self.last_bad_s < self.settings.clear_after_s

    def changed(self, t_s: float) -> bool | None:
        """True when a doubt started, False when one ended, since the last call; None: no change."""
        now = self.in_doubt(t_s)
        if now == self._doubt:
            return None
        self._doubt = now
        return now

    def step_layer(self, t_s: float, dt_s: float, encircling: bool) -> float:
        """One control period ``dt_s`` nearer the layer the doubt asks for: ``layer_up_m``, ramped at
        ``layer_rate_m_s`` (never a step in height); back to 0 when not encircling."""
        st = self.settings
        goal = st.doubt_layer_m if encircling and self.in_doubt(t_s) else 0.0
        step = st.layer_rate_m_s * dt_s
        h = self.layer_up_m
        self.layer_up_m = min(goal, h + step) if goal > h else max(goal, h - step)
        return self.layer_up_m

    def restart(self) -> None:
        """The vehicle rebooted: its positions start again."""
        self._last = None
