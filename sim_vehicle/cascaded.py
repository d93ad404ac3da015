"""Pure: a cascaded horizontal position controller, as PX4 and ArduCopter fly one.

No sockets, clocks or logging: ``CascadedPlant.step(target, dt_s)`` advances
the airframe by ``dt_s`` and returns its true horizontal state.

The structure is that of PX4's ``PositionControl`` (``mc_pos_control``) and
ArduCopter's ``AC_PosControl::update_xy_controller``; per control period ``h``
(``control_rate_hz``), in the local NED frame, on 2-vectors (north, east):

1. **Estimate.** The controller never sees the truth. Estimated position =
   true position + a Gauss-Markov error (``estimator.position_gm_std_m``,
   correlation time ``position_gm_tau_s``: an EKF's slow GPS wander) + white
   noise (``position_white_std_m``); estimated velocity = true velocity +
   white noise (``velocity_white_std_m_s``) + an optional Gauss-Markov part.
2. **Position loop.** ``vel_sp = vel_ff + sqrt_controller(pos_sp - pos_est)``:
   linear, ``position_p_per_s * error``, within ``position_accel_m_s2 / Kp^2``
   of the target; beyond it ArduCopter's square-root law (``AC_P_2D``), so that
   the approach can be braked at ``position_accel_m_s2``
   (``position_accel_m_s2: 0``: linear everywhere, as PX4). ``vel_sp`` is
   limited to ``max_speed_m_s``, giving the position part priority over the
   feed-forward (PX4's ``ControlMath::constrainXY``).
3. **Velocity loop.** A PID on ``vel_sp - vel_est`` (``AC_PID_2D``): the error is
   low-passed at ``velocity_error_filter_hz`` (P and I), its derivative at
   ``velocity_d_filter_hz`` (D). ``acc_sp = acc_ff + P + I + D``, limited in
   length to ``max_accel_m_s2`` (the tilt limit: ``g tan(max tilt)``). The
   integrator is limited to ``velocity_i_max_m_s2`` and may not grow along a
   saturated output (ArduCopter's anti-windup). With ``max_jerk_m_s3 > 0`` the
   commanded acceleration moves toward ``acc_sp`` at most that fast.
4. **Airframe.** The attitude and rate loops make the true acceleration follow
   the command through a first-order lag (``attitude_time_constant_s``); the
   disturbance (wind, gusts, noise: ``sim_vehicle.disturbance``) adds to it.
   Position and velocity are integrated exactly over ``h`` with the command and
   the disturbance held.

Setpoints take effect ``setpoint_latency_s`` after they are given (a
companion link's and the autopilot's own delay). With ``extrapolate_target``
(ArduCopter's GUIDED: ``input_pos_vel_accel_xy`` advances the target by its own
velocity and acceleration every loop) a target moves on kinematically until
the next one comes; without it (PX4's offboard) it is held. A target older than
``feedforward_timeout_s`` (ArduCopter's GUID_TIMEOUT) loses its velocity and
acceleration: it stops where it got to, so a companion that dies does not send
the vehicle off along its last velocity. Feed-forward that a type_mask ignores
is simply zero (``HorizontalTarget``'s defaults), so a position-only target is
held either way.

All randomness comes from generators spawned from one seed (one for the
disturbance, one for the estimator), so a run is reproducible from its seed
and turning gusts on does not change the estimator's noise.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np

from companion.bounds import NonNeg, Positive, Range
from companion.control.model import HorizontalState
from sim_vehicle.disturbance import Disturbance, DisturbanceProcess, gauss_markov_step

@dataclass(frozen=True)
class EstimatorNoise:
    """How far the autopilot's estimate is from the truth, per horizontal axis."""

    position_gm_std_m: NonNeg = 0.02  # Gauss-Markov part: the EKF's slow wander [m]
    position_gm_tau_s: Positive = 10.0  # its correlation time [s]
    position_white_std_m: NonNeg = 0.003  # white, per control sample [m]
    velocity_white_std_m_s: NonNeg = 0.002  # white, per control sample [m/s]
    velocity_gm_std_m_s: NonNeg = 0.017  # Gauss-Markov part: a slowly varying velocity bias [m/s]
    velocity_gm_tau_s: Positive = 60.0  # its correlation time [s]


@dataclass(frozen=True)
class CascadedSettings:
    """Gains and limits of the cascaded controller; the defaults are ArduCopter 4.x's.

    ``PSC_POSXY_P`` 1.0, ``PSC_VELXY_P`` 2.0, ``_I`` 1.0, ``_D`` 0.5, ``_IMAX``
    1000 cm/s^2, ``_FLTE``/``_FLTD`` 5 Hz; position correction at
    ``WPNAV_ACCEL`` 250 cm/s^2 and ``WPNAV_SPEED`` 1000 cm/s; lean angle
    ``ANGLE_MAX`` 30 deg (g tan 30 deg = 5.66 m/s^2); the attitude lag is
    ``ATC_INPUT_TC``, the latency a guess for a serial link, and the estimator
    error is fitted to ArduCopter SITL (figures in ``configs/sim_vehicle.yaml``).
    """

    position_p_per_s: Annotated[float, Range(gt=0.0, le=20.0)] = 1.0  # Kp of the position loop [1/s]
    position_accel_m_s2: NonNeg = 2.5  # square-root law beyond accel/Kp^2 of the target; 0: linear [m/s^2]
    max_speed_m_s: Annotated[float, Range(gt=0.0, le=100.0)] = 10.0  # horizontal velocity setpoint limit [m/s]
    velocity_p_per_s: Annotated[float, Range(gt=0.0, le=50.0)] = 2.0  # Kp of the velocity loop [1/s]
    velocity_i_per_s2: Annotated[float, Range(ge=0.0, le=50.0)] = 1.0  # Ki [1/s^2]
    velocity_d: Annotated[float, Range(ge=0.0, le=5.0)] = 0.5  # Kd on d(velocity error)/dt [dimensionless]
    velocity_i_max_m_s2: NonNeg = 10.0  # integrator limit [m/s^2]
    velocity_error_filter_hz: NonNeg = 5.0  # low-pass of the velocity error (P, I); 0: none [Hz]
    velocity_d_filter_hz: NonNeg = 5.0  # low-pass of its derivative (D); 0: none [Hz]
    max_accel_m_s2: Annotated[float, Range(gt=0.0, le=50.0)] = 5.66  # acceleration setpoint limit: g tan(max tilt) [m/s^2]
    max_jerk_m_s3: NonNeg = 0.0  # rate limit of the commanded acceleration; 0: none [m/s^3]
    attitude_time_constant_s: Annotated[float, Range(ge=0.0, le=2.0)] = 0.15  # attitude + rate loops as a first-order lag; 0: none [s]
    setpoint_latency_s: Annotated[float, Range(ge=0.0, le=2.0)] = 0.02  # a setpoint takes effect this much later [s]
    extrapolate_target: bool = True  # advance a target by its velocity/acceleration until the next (ArduCopter); false: hold (PX4)
    feedforward_timeout_s: Annotated[float, Range(ge=0.0, le=3600.0)] = 3.0  # a target this old loses its feed-forward and stops (GUID_TIMEOUT); 0: never [s]
    control_rate_hz: Annotated[float, Range(ge=1.0, le=10000.0)] = 100.0  # the controller's rate: a step of dt_s runs ceil(dt_s * rate) periods [Hz]
    estimator: EstimatorNoise = field(default_factory=EstimatorNoise)




@dataclass(frozen=True)
class HorizontalTarget:
    """A horizontal setpoint: position, and velocity and acceleration feed-forward (0: none)."""

    north_m: float
    east_m: float
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    an_m_s2: float = 0.0
    ae_m_s2: float = 0.0

    @property
    def finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.north_m, self.east_m, self.vn_m_s, self.ve_m_s, self.an_m_s2, self.ae_m_s2))


def sqrt_controller(error: np.ndarray, p: float, accel_limit: float, dt_s: float) -> np.ndarray:
    """ArduPilot's square-root controller on a 2-vector error: linear near zero, sqrt beyond.

    Within ``accel_limit / p^2`` the correction is ``p * error``; farther out it
    is ``sqrt(2 * accel_limit * (|error| - accel_limit / (2 p^2)))``, the speed
    from which ``accel_limit`` stops at the target (continuous in value and
    slope at the switch). Never more than would cross the target in ``dt_s``.
    """
    length = float(math.hypot(error[0], error[1]))
    if length == 0.0:
        return np.zeros(2)
    if accel_limit <= 0.0:
        corr = p * length
    elif p == 0.0:
        corr = math.sqrt(2.0 * accel_limit * length)
    else:
        linear = accel_limit / (p * p)
        corr = p * length if length <= linear else math.sqrt(2.0 * accel_limit * (length - linear / 2.0))
    if dt_s > 0.0:
        corr = min(corr, length / dt_s)
    return error * (corr / length)


def constrain_xy(v_priority: np.ndarray, v_rest: np.ndarray, max_length: float) -> np.ndarray:
    """``v_priority + v_rest`` limited to ``max_length``, keeping as much of ``v_priority`` as fits (PX4)."""
    total = v_priority + v_rest
    if math.hypot(total[0], total[1]) <= max_length:
        return total
    lp = math.hypot(v_priority[0], v_priority[1])
    if lp >= max_length:
        return v_priority * (max_length / lp)
    lr = math.hypot(v_rest[0], v_rest[1])
    # |v_priority + s * u| = max_length for s >= 0, with u the unit vector of v_rest
    u = v_rest / lr
    m = float(u @ v_priority)
    s = -m + math.sqrt(max(m * m - (lp * lp - max_length * max_length), 0.0))
    return v_priority + u * s


def _limit_length(v: np.ndarray, max_length: float) -> tuple[np.ndarray, bool]:
    length = math.hypot(v[0], v[1])
    if length > max_length:
        return v * (max_length / length), True
    return v, False


def _alpha(cutoff_hz: float, dt_s: float) -> float:
    """Coefficient of a first-order low-pass at ``cutoff_hz`` (as ArduPilot's LowPassFilter); 1: no filter."""
    if cutoff_hz <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt_s / (dt_s + rc)


class CascadedPlant:
    """One vehicle's horizontal flight under a PX4/ArduCopter-like position controller."""

    def __init__(
        self,
        settings: CascadedSettings,
        initial: HorizontalState,
        disturbance: Disturbance = Disturbance(),
        seed: int = 0,
    ) -> None:
        self.settings = settings
        self.disturbance = disturbance
        dist_ss, est_ss = np.random.SeedSequence(seed).spawn(2)
        self._dist = DisturbanceProcess(disturbance, np.random.default_rng(dist_ss))
        self._est_rng = np.random.default_rng(est_ss)
        self._pos = np.array([initial.north_m, initial.east_m], dtype=float)
        self._vel = np.array([initial.vn_m_s, initial.ve_m_s], dtype=float)
        self._acc = np.zeros(2)  # true acceleration from the attitude lag (without the disturbance)
        # estimator errors: Gauss-Markov parts start from their stationary spread
        est = settings.estimator
        self._pos_gm = est.position_gm_std_m * self._est_rng.standard_normal(2)
        self._vel_gm = est.velocity_gm_std_m_s * self._est_rng.standard_normal(2)
        self._pos_err = self._pos_gm.copy()
        self._vel_err = self._vel_gm.copy()
        self.t_s = 0.0
        self._queue: deque[tuple[float, HorizontalTarget]] = deque()
        self.last_disturbance_m_s2 = (0.0, 0.0)
        self.saturations = 0  # control periods whose acceleration setpoint hit max_accel_m_s2
        self._reset_controller()

    def _reset_controller(self) -> None:
        self._integrator = np.zeros(2)
        self._err_filt: np.ndarray | None = None  # None: the next period starts the filters
        self._deriv_filt = np.zeros(2)
        self._acc_cmd = self._acc.copy()
        self.last_velocity_setpoint_m_s = np.zeros(2)
        self.last_accel_setpoint_m_s2 = np.zeros(2)
        self.last_accel_saturated = False

    # -- what the world and the autopilot see --------------------------------

    @property
    def state(self) -> HorizontalState:
        """The true state (what a ground-truth observer, the GCS stream, sees)."""
        return HorizontalState(float(self._pos[0]), float(self._pos[1]), float(self._vel[0]), float(self._vel[1]))

    @property
    def estimate(self) -> HorizontalState:
        """The autopilot's estimate (what its EKF would send as LOCAL_POSITION_NED)."""
        p, v = self._pos + self._pos_err, self._vel + self._vel_err
        return HorizontalState(float(p[0]), float(p[1]), float(v[0]), float(v[1]))

    @property
    def estimator_error(self) -> tuple[float, float, float, float]:
        """estimate - truth: (north_m, east_m, vn_m_s, ve_m_s)."""
        return (float(self._pos_err[0]), float(self._pos_err[1]), float(self._vel_err[0]), float(self._vel_err[1]))

    @property
    def accel_m_s2(self) -> tuple[float, float]:
        """The true acceleration over the last period, disturbance included."""
        return (float(self._acc[0] + self.last_disturbance_m_s2[0]), float(self._acc[1] + self.last_disturbance_m_s2[1]))

    # -- stepping --------------------------------------------------------------

    def _periods(self, dt_s: float) -> tuple[int, float]:
        n = max(1, math.ceil(dt_s * self.settings.control_rate_hz - 1e-9))
        return n, dt_s / n

    def _advance_estimator(self, h: float) -> None:
        est, rng = self.settings.estimator, self._est_rng
        if est.position_gm_std_m > 0.0:
            self._pos_gm = gauss_markov_step(self._pos_gm, est.position_gm_std_m, est.position_gm_tau_s, h, rng)
        if est.velocity_gm_std_m_s > 0.0:
            self._vel_gm = gauss_markov_step(self._vel_gm, est.velocity_gm_std_m_s, est.velocity_gm_tau_s, h, rng)
        self._pos_err = self._pos_gm + (est.position_white_std_m * rng.standard_normal(2) if est.position_white_std_m > 0.0 else 0.0)
        self._vel_err = self._vel_gm + (est.velocity_white_std_m_s * rng.standard_normal(2) if est.velocity_white_std_m_s > 0.0 else 0.0)

    def rest(self, dt_s: float) -> HorizontalState:
        """On the ground or motors off: no motion, the controller reset; the estimator keeps running."""
        n, h = self._periods(dt_s)
        for _ in range(n):
            self._advance_estimator(h)
        self._vel[:] = 0.0
        self._acc[:] = 0.0
        self.last_disturbance_m_s2 = (0.0, 0.0)
        self._queue.clear()
        self._reset_controller()
        self.t_s += dt_s
        return self.state

    def _active_target(self, target: HorizontalTarget) -> HorizontalTarget:
        """The target in force now: each new target takes effect setpoint_latency_s after it
        was given, then (extrapolate_target) moves on by its own velocity and acceleration."""
        lat = self.settings.setpoint_latency_s
        if not self._queue:
            self._queue.append((self.t_s, target))  # the first one (after a rest) at once
        elif self._queue[-1][1] != target:
            self._queue.append((self.t_s + lat, target))
        while len(self._queue) > 1 and self._queue[1][0] <= self.t_s + 1e-12:
            self._queue.popleft()
        since, tgt = self._queue[0]
        age = self.t_s - since
        if age <= 0.0:
            return tgt
        timeout = self.settings.feedforward_timeout_s
        expired = timeout > 0.0 and age > timeout
        if not self.settings.extrapolate_target:
            return HorizontalTarget(tgt.north_m, tgt.east_m) if expired else tgt
        a = min(age, timeout) if timeout > 0.0 else age
        north = tgt.north_m + tgt.vn_m_s * a + 0.5 * tgt.an_m_s2 * a * a
        east = tgt.east_m + tgt.ve_m_s * a + 0.5 * tgt.ae_m_s2 * a * a
        if expired:  # stopped where the extrapolation got to
            return HorizontalTarget(north, east)
        return HorizontalTarget(north, east, tgt.vn_m_s + tgt.an_m_s2 * a, tgt.ve_m_s + tgt.ae_m_s2 * a, tgt.an_m_s2, tgt.ae_m_s2)

    def step(self, target: HorizontalTarget, dt_s: float) -> HorizontalState:
        """Advance by ``dt_s`` tracking ``target``; return the new true state."""
        if not target.finite:
            raise ValueError(f"non-finite target {target!r}")
        n, h = self._periods(dt_s)
        for _ in range(n):
            self._control_period(self._active_target(target), h)
        return self.state

    def _control_period(self, tgt: HorizontalTarget, h: float) -> None:
        s = self.settings
        self._advance_estimator(h)
        pos_est = self._pos + self._pos_err
        vel_est = self._vel + self._vel_err

        # position loop -> velocity setpoint
        pos_sp = np.array([tgt.north_m, tgt.east_m])
        vel_ff = np.array([tgt.vn_m_s, tgt.ve_m_s])
        vel_corr = sqrt_controller(pos_sp - pos_est, s.position_p_per_s, s.position_accel_m_s2, h)
        vel_sp = constrain_xy(vel_corr, vel_ff, s.max_speed_m_s)

        # velocity loop (PID) -> acceleration setpoint
        err = vel_sp - vel_est
        if self._err_filt is None:  # (re)started: filters take the first error, no derivative kick
            self._err_filt = err.copy()
            self._deriv_filt = np.zeros(2)
        else:
            prev = self._err_filt
            self._err_filt = prev + _alpha(s.velocity_error_filter_hz, h) * (err - prev)
            deriv = (self._err_filt - prev) / h
            self._deriv_filt = self._deriv_filt + _alpha(s.velocity_d_filter_hz, h) * (deriv - self._deriv_filt)
        e = self._err_filt
        acc_ff = np.array([tgt.an_m_s2, tgt.ae_m_s2])
        unlimited = acc_ff + s.velocity_p_per_s * e + self._integrator + s.velocity_d * self._deriv_filt
        acc_sp, saturated = _limit_length(unlimited, s.max_accel_m_s2)
        # anti-windup: along a saturated output the integrator may turn but not grow
        delta = s.velocity_i_per_s2 * e * h
        before = math.hypot(self._integrator[0], self._integrator[1])
        self._integrator = self._integrator + delta
        if saturated and float(delta @ unlimited) > 0.0:
            self._integrator, _ = _limit_length(self._integrator, before)
        self._integrator, _ = _limit_length(self._integrator, s.velocity_i_max_m_s2)
        self.saturations += saturated
        self.last_velocity_setpoint_m_s = vel_sp
        self.last_accel_setpoint_m_s2 = acc_sp
        self.last_accel_saturated = saturated

        # optional jerk limit on the command
        if s.max_jerk_m_s3 > 0.0:
            step, _ = _limit_length(acc_sp - self._acc_cmd, s.max_jerk_m_s3 * h)
            self._acc_cmd = self._acc_cmd + step
        else:
            self._acc_cmd = acc_sp

        # airframe: first-order lag to the command, plus the disturbance, integrated exactly over h
        d = np.array(self._dist.sample(h))
        self.last_disturbance_m_s2 = (float(d[0]), float(d[1]))
        u, a0, tau = self._acc_cmd, self._acc, s.attitude_time_constant_s
        if tau > 0.0:
            decay = math.exp(-h / tau)
            gap = a0 - u
            self._pos = self._pos + self._vel * h + (u + d) * (h * h / 2.0) + gap * tau * (h - tau * (1.0 - decay))
            self._vel = self._vel + (u + d) * h + gap * tau * (1.0 - decay)
            self._acc = u + gap * decay
        else:
            self._pos = self._pos + self._vel * h + (u + d) * (h * h / 2.0)
            self._vel = self._vel + (u + d) * h
            self._acc = u.copy()
        self.t_s += h
