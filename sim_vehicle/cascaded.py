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
from sim_vehicle.disturbance import Disturbance, DisturbanceProcess, NormalPairs, gauss_markov_coefficients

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


def sqrt_correction(error_n: float, error_e: float, p: float, accel_limit: float, dt_s: float) -> tuple[float, float]:
    """ArduPilot's square-root controller on an error (north, east): linear near zero, sqrt beyond.

    Within ``accel_limit / p^2`` the correction is ``p * error``; farther out it
    is ``sqrt(2 * accel_limit * (|error| - accel_limit / (2 p^2)))``, the speed
    from which ``accel_limit`` stops at the target (continuous in value and
    slope at the switch). Never more than would cross the target in ``dt_s``.
    """
    length = math.hypot(error_n, error_e)
    if length == 0.0:
        return 0.0, 0.0
    if accel_limit <= 0.0:
        corr = p * length
    elif p == 0.0:
        corr = math.sqrt(2.0 * accel_limit * length)
    else:
        linear = accel_limit / (p * p)
        corr = p * length if length <= linear else math.sqrt(2.0 * accel_limit * (length - linear / 2.0))
    if dt_s > 0.0:
        corr = min(corr, length / dt_s)
    k = corr / length
    return error_n * k, error_e * k


def constrained_sum(pn: float, pe: float, rn: float, re: float, max_length: float) -> tuple[float, float]:
    """``priority + rest`` limited to ``max_length``, keeping as much of ``priority`` as fits (PX4's
    ``ControlMath::constrainXY``); vectors as (north, east)."""
    tn, te = pn + rn, pe + re
    if math.hypot(tn, te) <= max_length:
        return tn, te
    lp = math.hypot(pn, pe)
    if lp >= max_length:
        k = max_length / lp
        return pn * k, pe * k
    lr = math.hypot(rn, re)
    # |priority + s * u| = max_length for s >= 0, with u the unit vector of rest
    un, ue = rn / lr, re / lr
    m = un * pn + ue * pe
    s = -m + math.sqrt(max(m * m - (lp * lp - max_length * max_length), 0.0))
    return pn + un * s, pe + ue * s


def _limit_length(vn: float, ve: float, max_length: float) -> tuple[float, float, bool]:
    length = math.hypot(vn, ve)
    if length > max_length:
        k = max_length / length
        return vn * k, ve * k, True
    return vn, ve, False


def _alpha(cutoff_hz: float, dt_s: float) -> float:
    """Coefficient of a first-order low-pass at ``cutoff_hz`` (as ArduPilot's LowPassFilter); 1: no filter."""
    if cutoff_hz <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt_s / (dt_s + rc)


Vec = tuple[float, float]  # (north, east)
Target = tuple[float, float, float, float, float, float]  # a HorizontalTarget's fields, in order


class CascadedPlant:
    """One vehicle's horizontal flight under a PX4/ArduCopter-like position controller.

    Its state is kept in Python floats, pairs (north, east): a control period is a few dozen
    operations on 2-vectors, which numpy's per-call cost made five times slower (every test and
    emulator flying the cascaded plant runs 100 of them per vehicle-second).
    """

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
        est_rng = np.random.default_rng(est_ss)
        self._pos: Vec = (float(initial.north_m), float(initial.east_m))
        self._vel: Vec = (float(initial.vn_m_s), float(initial.ve_m_s))
        self._acc: Vec = (0.0, 0.0)  # true acceleration from the attitude lag (without the disturbance)
        # estimator errors: Gauss-Markov parts start from their stationary spread
        est = settings.estimator
        pn, pe = (est.position_gm_std_m * est_rng.standard_normal(2)).tolist()
        vn, ve = (est.velocity_gm_std_m_s * est_rng.standard_normal(2)).tolist()
        self._pos_gm: Vec = (pn, pe)
        self._vel_gm: Vec = (vn, ve)
        self._normals = NormalPairs(est_rng)  # the estimator's draws from here on
        self._pos_err = self._pos_gm
        self._vel_err = self._vel_gm
        self._coeff_h = -1.0  # the period the cached coefficients below are for (none yet)
        self._coeffs: tuple[float, ...] = ()
        self.t_s = 0.0
        self._queue: deque[tuple[float, Target]] = deque()
        self.last_disturbance_m_s2 = (0.0, 0.0)
        self.saturations = 0  # control periods whose acceleration setpoint hit max_accel_m_s2
        self._reset_controller()

    def _reset_controller(self) -> None:
        self._integrator: Vec = (0.0, 0.0)
        self._err_filt: Vec | None = None  # None: the next period starts the filters
        self._deriv_filt: Vec = (0.0, 0.0)
        self._acc_cmd: Vec = self._acc
        self.last_velocity_setpoint_m_s: Vec = (0.0, 0.0)
        self.last_accel_setpoint_m_s2: Vec = (0.0, 0.0)
        self.last_accel_saturated = False

    # -- what the world and the autopilot see --------------------------------

    @property
    def state(self) -> HorizontalState:
        """The true state (what a ground-truth observer, the GCS stream, sees)."""
        return HorizontalState(self._pos[0], self._pos[1], self._vel[0], self._vel[1])

    @property
    def estimate(self) -> HorizontalState:
        """The autopilot's estimate (what its EKF would send as LOCAL_POSITION_NED)."""
        (pn, pe), (vn, ve), (epn, epe), (evn, eve) = self._pos, self._vel, self._pos_err, self._vel_err
        return HorizontalState(pn + epn, pe + epe, vn + evn, ve + eve)

    @property
    def estimator_error(self) -> tuple[float, float, float, float]:
        """estimate - truth: (north_m, east_m, vn_m_s, ve_m_s)."""
        return (*self._pos_err, *self._vel_err)

    @property
    def accel_m_s2(self) -> tuple[float, float]:
        """The true acceleration over the last period, disturbance included."""
        return (self._acc[0] + self.last_disturbance_m_s2[0], self._acc[1] + self.last_disturbance_m_s2[1])

    # -- stepping --------------------------------------------------------------

    def _periods(self, dt_s: float) -> tuple[int, float]:
        n = max(1, math.ceil(dt_s * self.settings.control_rate_hz - 1e-9))
        return n, dt_s / n

    def _coefficients(self, h: float) -> tuple[float, ...]:
        """Per period ``h``: the estimator's Gauss-Markov (rho, c) for position and velocity, the
        filters' alphas (error, derivative), the attitude lag's decay (cached: h rarely changes)."""
        if h != self._coeff_h:
            s = self.settings
            est = s.estimator
            tau = s.attitude_time_constant_s
            self._coeffs = (*gauss_markov_coefficients(est.position_gm_std_m, est.position_gm_tau_s, h),
                            *gauss_markov_coefficients(est.velocity_gm_std_m_s, est.velocity_gm_tau_s, h),
                            _alpha(s.velocity_error_filter_hz, h), _alpha(s.velocity_d_filter_hz, h),
                            math.exp(-h / tau) if tau > 0.0 else 0.0)
            self._coeff_h = h
        return self._coeffs

    def _advance_estimator(self, h: float) -> None:
        est, nrm = self.settings.estimator, self._normals
        rho_p, c_p, rho_v, c_v = self._coefficients(h)[:4]
        pn, pe = self._pos_gm
        if est.position_gm_std_m > 0.0:
            a, b = nrm.pair()
            pn, pe = self._pos_gm = (rho_p * pn + c_p * a, rho_p * pe + c_p * b)
        vn, ve = self._vel_gm
        if est.velocity_gm_std_m_s > 0.0:
            a, b = nrm.pair()
            vn, ve = self._vel_gm = (rho_v * vn + c_v * a, rho_v * ve + c_v * b)
        if est.position_white_std_m > 0.0:
            a, b = nrm.pair()
            w = est.position_white_std_m
            pn, pe = pn + w * a, pe + w * b
        if est.velocity_white_std_m_s > 0.0:
            a, b = nrm.pair()
            w = est.velocity_white_std_m_s
            vn, ve = vn + w * a, ve + w * b
        self._pos_err, self._vel_err = (pn, pe), (vn, ve)

    def rest(self, dt_s: float) -> HorizontalState:
        """On the ground or motors off: no motion, the controller reset; the estimator keeps running."""
        n, h = self._periods(dt_s)
        for _ in range(n):
            self._advance_estimator(h)
        self._vel = (0.0, 0.0)
        self._acc = (0.0, 0.0)
        self.last_disturbance_m_s2 = (0.0, 0.0)
        self._queue.clear()
        self._reset_controller()
        self.t_s += dt_s
        return self.state

    def _active_target(self, target: Target) -> Target:
        """The target in force now: each new target takes effect setpoint_latency_s after it
        was given, then (extrapolate_target) moves on by its own velocity and acceleration."""
        q = self._queue
        if not q:
            q.append((self.t_s, target))  # the first one (after a rest) at once
        elif q[-1][1] != target:
            q.append((self.t_s + self.settings.setpoint_latency_s, target))
        while len(q) > 1 and q[1][0] <= self.t_s + 1e-12:
            q.popleft()
        since, tgt = q[0]
        age = self.t_s - since
        if age <= 0.0:
            return tgt
        timeout = self.settings.feedforward_timeout_s
        expired = timeout > 0.0 and age > timeout
        north, east, vn, ve, an, ae = tgt
        if not self.settings.extrapolate_target:
            return (north, east, 0.0, 0.0, 0.0, 0.0) if expired else tgt
        a = min(age, timeout) if timeout > 0.0 else age
        north = north + vn * a + 0.5 * an * a * a
        east = east + ve * a + 0.5 * ae * a * a
        if expired:  # stopped where the extrapolation got to
            return (north, east, 0.0, 0.0, 0.0, 0.0)
        return (north, east, vn + an * a, ve + ae * a, an, ae)

    def step(self, target: HorizontalTarget, dt_s: float) -> HorizontalState:
        """Advance by ``dt_s`` tracking ``target``; return the new true state."""
        if not target.finite:
            raise ValueError(f"non-finite target {target!r}")
        t = (target.north_m, target.east_m, target.vn_m_s, target.ve_m_s, target.an_m_s2, target.ae_m_s2)
        n, h = self._periods(dt_s)
        for _ in range(n):
            self._control_period(self._active_target(t), h)
        return self.state

    def _control_period(self, tgt: Target, h: float) -> None:
        s = self.settings
        self._advance_estimator(h)
        alpha_e, alpha_d, decay = self._coefficients(h)[4:]
        (pn, pe), (vn, ve) = self._pos, self._vel
        (epn, epe), (evn, eve) = self._pos_err, self._vel_err
        t_n, t_e, t_vn, t_ve, t_an, t_ae = tgt

        # position loop -> velocity setpoint
        cn, ce = sqrt_correction(t_n - (pn + epn), t_e - (pe + epe), s.position_p_per_s, s.position_accel_m_s2, h)
        sp_vn, sp_ve = constrained_sum(cn, ce, t_vn, t_ve, s.max_speed_m_s)

        # velocity loop (PID) -> acceleration setpoint
        en, ee = sp_vn - (vn + evn), sp_ve - (ve + eve)
        if self._err_filt is None:  # (re)started: filters take the first error, no derivative kick
            dn = de = 0.0
        else:
            qn, qe = self._err_filt
            en, ee = qn + alpha_e * (en - qn), qe + alpha_e * (ee - qe)
            d0n, d0e = self._deriv_filt
            dn = d0n + alpha_d * ((en - qn) / h - d0n)
            de = d0e + alpha_d * ((ee - qe) / h - d0e)
        self._err_filt, self._deriv_filt = (en, ee), (dn, de)
        kp, kd, ki = s.velocity_p_per_s, s.velocity_d, s.velocity_i_per_s2
        i_n, i_e = self._integrator
        un = t_an + kp * en + i_n + kd * dn
        ue = t_ae + kp * ee + i_e + kd * de
        an, ae, saturated = _limit_length(un, ue, s.max_accel_m_s2)
        # anti-windup: along a saturated output the integrator may turn but not grow
        dl_n, dl_e = ki * en * h, ki * ee * h
        before = math.hypot(i_n, i_e)
        i_n, i_e = i_n + dl_n, i_e + dl_e
        if saturated and dl_n * un + dl_e * ue > 0.0:
            i_n, i_e, _ = _limit_length(i_n, i_e, before)
        i_n, i_e, _ = _limit_length(i_n, i_e, s.velocity_i_max_m_s2)
        self._integrator = (i_n, i_e)
        self.saturations += saturated
        self.last_velocity_setpoint_m_s = (sp_vn, sp_ve)
        self.last_accel_setpoint_m_s2 = (an, ae)
        self.last_accel_saturated = saturated

        # optional jerk limit on the command
        if s.max_jerk_m_s3 > 0.0:
            c0n, c0e = self._acc_cmd
            jn, je, _ = _limit_length(an - c0n, ae - c0e, s.max_jerk_m_s3 * h)
            an, ae = c0n + jn, c0e + je
        self._acc_cmd = (an, ae)

        # airframe: first-order lag to the command, plus the disturbance, integrated exactly over h
        d_n, d_e = self.last_disturbance_m_s2 = self._dist.sample(h)
        tau = s.attitude_time_constant_s
        wn, we = an + d_n, ae + d_e  # command + disturbance
        h2 = h * h / 2.0
        if tau > 0.0:
            a0n, a0e = self._acc
            gn, ge = a0n - an, a0e - ae
            xp, xv = h - tau * (1.0 - decay), 1.0 - decay
            self._pos = (pn + vn * h + wn * h2 + gn * tau * xp, pe + ve * h + we * h2 + ge * tau * xp)
            self._vel = (vn + wn * h + gn * tau * xv, ve + we * h + ge * tau * xv)
            self._acc = (an + gn * decay, ae + ge * decay)
        else:
            self._pos = (pn + vn * h + wn * h2, pe + ve * h + we * h2)
            self._vel = (vn + wn * h, ve + we * h)
            self._acc = (an, ae)
        self.t_s += h
