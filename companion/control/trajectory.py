r"""The trajectory interface: the MPC plans a reference, the autopilot's own loops track it.

Why
---
Real autopilots (PX4's ``PositionControl``, ArduCopter's ``AC_PosControl``) are
cascaded loops -- position P, velocity PID, attitude, rates -- with speed,
acceleration and jerk limits, running on an EKF.  A position setpoint alone
is not a second-order plant input for them (ArduCopter even re-plans it through
its own path shaping), so the paper's feedback linearization through an
identified (a1, a0, b) model inverts a model the vehicle does not follow, and it
feeds the EKF's noise straight into the setpoint.  Both stacks take position,
velocity and acceleration in one SET_POSITION_TARGET_LOCAL_NED and use the
velocity and acceleration as feed-forward.  So here the MPC plans on the
kinematic polar model itself -- after FL the paper's model *is* a double
integrator in (r, theta) -- and the whole planned state goes to the autopilot,
which closes the loop with its own tuned gains.

The reference
-------------
A virtual vehicle about the target, ``PolarSegment`` (``companion.control.step``,
beside the ``ControlOutput`` that carries it): (r, theta, rdot, thdot)
at ``t0_s`` and the MPC's inputs (u1 = rddot, u2 = thddot), held constant
until the next control step.  It is exact kinematics: sampled at any time in
between it gives the position, velocity and acceleration (centripetal and
Coriolis terms included) the autopilot is sent.  Each step propagates it to
the new time and solves the same condensed QP as ``FastMpc`` from *its*
state, not from the measurement: the reference is smooth by construction and
EKF noise never reaches the setpoint directly.

Feedback from the vehicle
-------------------------
The vehicle does not sit exactly on its reference.  Part of the offset turns
with it -- it lags along the track and cuts inside or swings outside (loop
delays, the autopilot's own limits) -- and part stays put in the local frame
(a steady wind its integrators have not caught up with, a trim, an EKF bias).
``OffsetEstimator`` estimates both from the measured offset vehicle - reference,
as one Kalman filter over four constants: (north, east) fixed in the frame and
(radial, along) turning with the vehicle.  The vehicle's motion around the
circle is what tells them apart; each behaves as a low-pass of its own time
constant, so what is slow (offsets the autopilot keeps) passes and what is
fast (estimator noise) does not.  Both are planned around, as output
disturbances: the reference circles the target moved by minus the fixed part,
at the radius R_D minus the radial part, so that the *vehicle* circles the
target at R_D; and the angle this vehicle shares with its team (and spaces
itself by) is where the vehicle is estimated to be -- reference plus both
offsets -- not where its reference is.  When the vehicle is farther than
``reset_error_m`` from its reference (it cannot follow: a limit, wind, a
pilot) or the steps stop for ``max_gap_s``, the reference restarts from the
measured state (counted).

A moving target
---------------
The caller sets ``mission`` (the target where it is now) and
``target_motion`` (its velocity and acceleration now) before each step.
Everything polar is relative to the target: the reference's (r, theta, rdot,
thdot) is the relative motion the MPC plans, the restart from the vehicle
takes its position and velocity relative to the target, and the shares are
angles and rates about it.  A segment carries the target's motion at
``t0_s``: sampled later, its centre has moved by v_T tau + a_T tau^2 / 2 and
its velocity and acceleration gain the target's (v_T + a_T tau, a_T), so the
autopilot gets the whole feed-forward.  The next step takes the reference's
absolute state where the segment put it and re-expresses it about the target
as reported then (the setpoints stay continuous; a target that strayed from
the extrapolation shows as a small change of the relative state).  The
offsets are measured between absolute positions, so their fixed part is
still fixed in the local frame and their turning part turns with the angle
about the target.

Pure: no sockets, clocks or logging; ``step(own, teammates, now_s)``.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Sequence

import numpy as np

from companion.control.model import HorizontalState
from companion.control.mpc import N_STATES, RDOT, SEP, THETA, THETADOT, R
from companion.control.polar import PolarState, SingularPolarState, to_polar, wrap_2pi
from companion.control.settings import FIXED_TARGET, ControllerSettings, Mission, TargetMotion, TeammateReport
from companion.control.step import (
    ControlOutput, FormationReference, Mpc, PolarSegment, cell_mpc, escape_output, formation_reference, forming_up, polar_about_target,
    solve_with_cell,
)


class OffsetEstimator:
    """vehicle - reference = c + R(theta) d: c fixed in the local frame, d = (radial, along) turning with theta.

    A Kalman filter over x = [c_north, c_east, d_radial, d_along] (metres), each a random
    walk.  With measurements every T seconds of noise sigma, a random walk of intensity q
    [m^2/s] is followed as by a low-pass of time constant sigma * sqrt(T / q); so
    q = sigma^2 T / tau^2 gives each part the time constant asked for (sigma only sets the
    scale).  The two parts are told apart by the vehicle's motion around the circle; a vehicle
    that does not move around leaves their split to the prior, and only their sum matters then.
    """

    SIGMA_M = 0.01

    def __init__(self, time_constant_s: float, fixed_time_constant_s: float, max_offset_m: float, dt_s: float) -> None:
        s2 = self.SIGMA_M**2
        self._q = (s2 * dt_s / fixed_time_constant_s**2,) * 2 + (s2 * dt_s / time_constant_s**2,) * 2
        self._r = s2
        self.max_offset_m = max_offset_m
        self.reset()

    def reset(self) -> None:
        self.x = [0.0, 0.0, 0.0, 0.0]
        # no offset known: a small prior, so nothing jumps at a start (lists: 4x4 in plain Python
        # is several times faster than numpy at this size, and this runs every control step)
        self.p = [[self.SIGMA_M**2 if i == j else 0.0 for j in range(4)] for i in range(4)]

    @property
    def fixed_m(self) -> tuple[float, float]:
        return self.x[0], self.x[1]

    @property
    def turning_m(self) -> tuple[float, float]:
        return self.x[2], self.x[3]

    def update(self, err_north_m: float, err_east_m: float, angle_rad: float, elapsed_s: float) -> None:
        """One Kalman step with the measured offset (north, east) of a vehicle whose reference is at ``angle_rad``.

        H = [[1, 0, cos, -sin], [0, 1, sin, cos]]; written out, P kept symmetric.
        """
        c, s = math.cos(angle_rad), math.sin(angle_rad)
        p, x, q = self.p, self.x, self._q
        dt = max(elapsed_s, 0.0)
        for i in range(4):
            p[i][i] += q[i] * dt
        ph1 = [row[0] + c * row[2] - s * row[3] for row in p]  # P H^T, first column
        ph2 = [row[1] + s * row[2] + c * row[3] for row in p]  # second column
        s11 = ph1[0] + c * ph1[2] - s * ph1[3] + self._r
        s12 = ph2[0] + c * ph2[2] - s * ph2[3]
        s22 = ph2[1] + s * ph2[2] + c * ph2[3] + self._r
        det = s11 * s22 - s12 * s12
        k1 = [(a * s22 - b * s12) / det for a, b in zip(ph1, ph2)]
        k2 = [(b * s11 - a * s12) / det for a, b in zip(ph1, ph2)]
        y1 = err_north_m - (x[0] + c * x[2] - s * x[3])
        y2 = err_east_m - (x[1] + s * x[2] + c * x[3])
        for i in range(4):
            x[i] += k1[i] * y1 + k2[i] * y2
            row = p[i]
            for j in range(4):
                row[j] -= k1[i] * ph1[j] + k2[i] * ph2[j]
        for a, b in ((0, 1), (2, 3)):  # each part's length clamped
            n = math.hypot(x[a], x[b])
            if n > self.max_offset_m:
                f = self.max_offset_m / n
                x[a] *= f
                x[b] *= f

    def offset_at(self, angle_rad: float) -> tuple[float, float]:
        """The estimated (north, east) offset of a vehicle whose reference is at ``angle_rad``."""
        c, s = math.cos(angle_rad), math.sin(angle_rad)
        cn, ce, dr, dt = self.x
        return cn + c * dr - s * dt, ce + s * dr + c * dt


class TrajectoryController:
    """One vehicle's encirclement on the trajectory interface (see the module docstring)."""

    def __init__(self, sysid: int, mission: Mission, settings: ControllerSettings = ControllerSettings(), mpc: Mpc | None = None) -> None:
        self.sysid = sysid
        self.mission = mission
        self.target_motion: TargetMotion = FIXED_TARGET  # the caller's, with ``mission``, before each step
        self.input_delay_s = 0.0  # the caller's (the link's delay), as the position interface's; no observer here uses it
        self.settings = settings
        self.mpc: Mpc = mpc if mpc is not None else cell_mpc(settings)
        self.events: Counter[str] = Counter()
        self.reference: PolarSegment | None = None
        ts = settings.trajectory
        self.offsets = OffsetEstimator(ts.offset_time_constant_s, ts.fixed_offset_time_constant_s, ts.max_offset_m, settings.mpc.dt_s)
        self._x0 = np.zeros(N_STATES)
        self._learning = True  # the offsets are learnt (not while the vehicle's estimate is in doubt)
        self._open_loop_from: tuple[float, float] | None = None  # (time, angle) the ideal circle starts at (open_loop)
        self.forming = forming_up(settings)

    def reset(self) -> None:
        """Start the reference from the vehicle at the next step (after a gap, a hand-over)."""
        self.reference = None
        self.offsets.reset()
        self._open_loop_from = None
        self.forming.reset()

    def estimate_in_doubt(self, on: bool) -> None:
        """The vehicle's horizontal estimate is (on) or is no longer in doubt.  While it is, its jumps
        (a glitch taken, an estimator reset) are not the autopilot's offsets: the offsets are kept
        as they were, not learnt from it, and a reference restart starts from the vehicle less them."""
        self._learning = not on

    @property
    def dt_s(self) -> float:
        return self.settings.mpc.dt_s

    def step(self, own: HorizontalState, teammates: Sequence[TeammateReport], now_s: float) -> ControlOutput:
        if not own.is_finite():
            raise ValueError(f"non-finite vehicle state {own!r}")
        m, s, ts, tm = self.mission, self.settings, self.settings.trajectory, self.target_motion
        tn, te = m.target.north_m, m.target.east_m
        try:
            polar = polar_about_target(own, m, tm, s.min_radius_m)
        except SingularPolarState:
            self.reset()
            return self._escape(own)
        if ts.open_loop:
            if not teammates:
                return self._open_loop(polar, now_s)
            self.events["open_loop_refused_team"] += 1  # never without the cells among teammates
            self._open_loop_from = None
        ref, est = self.reference, self.offsets
        restart: str | None = None
        if ref is None:
            restart = "start"
        elif not 0.0 <= now_s - ref.t0_s <= ts.max_gap_s:
            restart = "restart"
        else:
            here = ref.at(now_s)
            err_n, err_e = own.north_m - here.north_m, own.east_m - here.east_m
            if math.hypot(err_n, err_e) > ts.reset_error_m:
                restart = "reset"
            else:
                if self._learning:
                    est.update(err_n, err_e, ref.polar_at(now_s)[1], now_s - ref.t0_s)
                pn, pe, vn, ve = here.north_m, here.east_m, here.vn_m_s, here.ve_m_s
        if restart is not None:
            self.events[f"reference_{restart}"] += 1
            pn, pe, vn, ve = own.north_m, own.east_m, own.vn_m_s, own.ve_m_s
            if self._learning:
                est.reset()
            else:  # the offsets kept: the reference is where the vehicle is less them
                on, oe = est.offset_at(polar.angle_rad)
                pn, pe = pn - on, pe - oe
        # The reference circles the target moved by minus the fixed offset (its own centre);
        # (pn, pe, vn, ve) is absolute, its polar state relative to that centre (v - v_T).
        cn, ce = est.fixed_m
        centre_n, centre_e = tn - cn, te - ce
        try:
            rp = to_polar(pn, pe, vn - tm.vn_m_s, ve - tm.ve_m_s, centre_n, centre_e, min_radius_m=s.min_radius_m)
        except SingularPolarState:
            self.reset()
            return self._escape(own)
        # Where the vehicle is estimated to be (reference + both offsets): what the team is told.
        on, oe = est.offset_at(rp.angle_rad)
        vehicle_n, vehicle_e = pn + on, pe + oe
        own_angle = wrap_2pi(math.atan2(vehicle_e - te, vehicle_n - tn))
        own_radius = math.hypot(vehicle_n - tn, vehicle_e - te)
        d_r, d_along = est.turning_m
        # The formation and the cell where the vehicle is estimated to be; the plan keeps the
        # reference's displacement in it (the vehicle moves with its reference).
        fr = formation_reference(self.sysid, own_angle, rp.rate_rad_s, teammates, now_s, m, s, own_radius, self.forming)
        nb, rate_ref = fr.neighbours, fr.rate_rad_s
        fr = FormationReference(fr.neighbours, fr.rate_rad_s, fr.separation_rad, fr.neighbour_rate_rad_s, fr.radius_m - d_r,
                                fr.cell, fr.circle_widened)  # the circle less the radial offset
        x0 = self._x0
        x0[R], x0[THETA], x0[RDOT], x0[THETADOT], x0[SEP] = rp.radius_m, rp.angle_rad, rp.radial_speed_m_s, rp.rate_rad_s, fr.separation_rad
        sol = solve_with_cell(self.mpc, x0, fr, None, self.events)
        self.reference = seg = PolarSegment(now_s, centre_n, centre_e, rp.radius_m, rp.angle_rad, rp.radial_speed_m_s,
                                            rp.rate_rad_s, sol.u_radial_m_s2, sol.u_angular_rad_s2, tm)
        return ControlOutput(
            pn, pe, sol.u_radial_m_s2, sol.u_angular_rad_s2, polar, nb, rate_ref,
            mode="mpc" if sol.ok else "fallback", status=sol.status,
            trajectory=seg, share=(own_angle, rp.rate_rad_s, own_radius),
            offset_radial_m=d_r, offset_along_m=d_along, offset_north_m=cn, offset_east_m=ce,
        )

    def _open_loop(self, polar: PolarState, now_s: float) -> ControlOutput:
        """The mission's ideal circle from where the vehicle was when it started: radius R_D, the
        mission's rate, no input; nothing measured feeds back (``TrajectorySettings.open_loop``)."""
        m = self.mission
        if self._open_loop_from is None or now_s < self._open_loop_from[0]:
            self._open_loop_from = (now_s, polar.angle_rad)
        t0, th0 = self._open_loop_from
        angle = wrap_2pi(th0 + m.rate_rad_s * (now_s - t0))
        self.reference = seg = PolarSegment(now_s, m.target.north_m, m.target.east_m, m.radius_m, angle, 0.0, m.rate_rad_s,
                                            target_motion=self.target_motion)
        here = seg.at(now_s)
        return ControlOutput(here.north_m, here.east_m, 0.0, 0.0, polar, None, m.rate_rad_s, mode="open_loop",
                             status="open_loop", trajectory=seg, share=(polar.angle_rad, polar.rate_rad_s, polar.radius_m))

    def _escape(self, own: HorizontalState) -> ControlOutput:
        """On (or next to) the target: a position setpoint radially out to the circle, no feed-forward."""
        self.events["singular"] += 1
        return escape_output(own, self.mission)
