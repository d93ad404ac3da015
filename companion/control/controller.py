"""One vehicle's encirclement controller: polar transform -> formation law -> LMPC -> FL.

``EncirclementController.step(own, teammates, now_s)`` is the whole control
step, pure: it sees exactly what a vehicle sees in flight -- its own
horizontal state and the angles/rates its teammates last shared (with their
timestamps) -- and returns the position setpoint to send.

With ``disturbance_observer.enabled`` each step first updates the input
disturbance estimate (``companion.control.disturbance``) from the time since
the previous step (``now_s`` differences: the real elapsed time, whether or
not the caller skipped ticks) and hands it to the MPC, which cancels it.

A moving target: the caller sets ``mission`` (the target where it is at
``now_s``) and ``target_motion`` (its velocity and acceleration now) before
each step.  The polar state is the vehicle's relative to the target
(``polar_about_target``), the MPC plans that relative motion, and the FL adds
the target's acceleration to the relative one it asks for (see
``companion.control.feedback_lin``).  The default ``FIXED_TARGET`` is the
stationary target.

What this controller shares with the trajectory interface's (the output, the
formation reference, the MPC solve, the escape from the target) is
``companion.control.step``; ``companion.control.interfaces`` picks the
controller for an interface.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Sequence

import numpy as np

from companion.control.disturbance import DisturbanceObserver
from companion.control.feedback_lin import fl_setpoint
from companion.control.model import HorizontalState, VehicleModel
from companion.control.mpc import N_STATES, RDOT, SEP, THETA, THETADOT, R
from companion.control.polar import SingularPolarState
from companion.control.settings import FIXED_TARGET, ControllerSettings, Mission, Target, TargetMotion, TeammateReport  # noqa: F401 (re-exported)
from companion.control.step import (
    ControlOutput, Mpc, cell_mpc, escape_output, formation_reference, forming_up, polar_about_target, solve_with_cell,
)


class EncirclementController:
    def __init__(
        self,
        sysid: int,
        mission: Mission,
        model: VehicleModel,
        settings: ControllerSettings = ControllerSettings(),
        mpc: Mpc | None = None,
    ) -> None:
        self.sysid = sysid
        self.mission = mission
        self.target_motion: TargetMotion = FIXED_TARGET  # the caller's, with ``mission``, before each step
        # How long after a step the vehicle acts on its setpoint [s] (the caller's: the link's measured
        # delay), for the disturbance observer.
        self.input_delay_s = 0.0
        self.model = model
        self.settings = settings
        self.mpc: Mpc = mpc if mpc is not None else cell_mpc(settings)
        self.events: Counter[str] = Counter()
        self._x0 = np.zeros(N_STATES)
        self.observer = DisturbanceObserver(settings.disturbance_observer) if settings.disturbance_observer.enabled else None
        self._disturbance = np.zeros(2)  # [d1, d2] handed to the MPC
        self._last_step_s: float | None = None
        self.forming = forming_up(settings)

    def reset(self) -> None:
        """Forget what was learnt in flight (the disturbance estimate): a fresh start after a gap."""
        if self.observer is not None:
            self.observer.reset()
        self.forming.reset()

    def estimate_in_doubt(self, on: bool) -> None:
        """The vehicle's horizontal estimate is (on) or is no longer in doubt: the disturbance
        estimate, learnt from its jumps, starts again."""
        self.reset()

    @property
    def dt_s(self) -> float:
        return self.settings.mpc.dt_s

    def step(self, own: HorizontalState, teammates: Sequence[TeammateReport], now_s: float) -> ControlOutput:
        if not own.is_finite():
            raise ValueError(f"non-finite vehicle state {own!r}")
        m, s, tm = self.mission, self.settings, self.target_motion
        elapsed_s = math.nan if self._last_step_s is None else now_s - self._last_step_s
        self._last_step_s = now_s
        try:
            polar = polar_about_target(own, m, tm, s.min_radius_m)
        except SingularPolarState:
            if self.observer is not None:
                self.observer.reset()  # no FL input applied: nothing to compare with next time
            return self._escape(own)
        obs, d = self.observer, self._disturbance
        if obs is not None:
            reset = obs.observe(polar, elapsed_s, self.input_delay_s)
            if reset is not None:
                self.events[f"observer_reset_{reset}"] += 1
            d[0], d[1] = obs.input_disturbance(polar.radius_m)

        fr = formation_reference(self.sysid, polar.angle_rad, polar.rate_rad_s, teammates, now_s, m, s, polar.radius_m, self.forming)
        nb, rate_ref = fr.neighbours, fr.rate_rad_s

        x0 = self._x0
        x0[R], x0[THETA], x0[RDOT], x0[THETADOT], x0[SEP] = (
            polar.radius_m, polar.angle_rad, polar.radial_speed_m_s, polar.rate_rad_s, fr.separation_rad,
        )
        sol = solve_with_cell(self.mpc, x0, fr, d, self.events)
        if obs is not None:
            obs.applied(polar, sol.u_radial_m_s2, sol.u_angular_rad_s2)
        sp_n, sp_e = fl_setpoint(
            self.model, own.north_m, own.east_m, own.vn_m_s, own.ve_m_s,
            polar, sol.u_radial_m_s2, sol.u_angular_rad_s2,
            hold_s=self.dt_s if s.sampled_fl else None, target_motion=tm,
        )
        return ControlOutput(
            sp_n, sp_e, sol.u_radial_m_s2, sol.u_angular_rad_s2, polar, nb, rate_ref,
            mode="mpc" if sol.ok else "fallback", status=sol.status,
            disturbance_radial_m_s2=obs.radial_m_s2 if obs is not None else 0.0,
            disturbance_tangential_m_s2=obs.tangential_m_s2 if obs is not None else 0.0,
        )

    def _escape(self, own: HorizontalState) -> ControlOutput:
        self.events["singular"] += 1
        return escape_output(own, self.mission)

