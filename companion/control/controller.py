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
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, Sequence

import numpy as np

from companion.control import formation, separation
from companion.control.disturbance import DisturbanceObserver
from companion.control.feedback_lin import fl_setpoint
from companion.control.model import HorizontalState, VehicleModel
from companion.control.mpc import N_STATES, RDOT, SEP, THETA, THETADOT, R, FastMpc, MpcReference, MpcSolution
from companion.control.polar import PolarState, SingularPolarState, to_polar
from companion.control.settings import FIXED_TARGET, ControllerSettings, Mission, Target, TargetMotion, TeammateReport  # noqa: F401 (re-exported)

if TYPE_CHECKING:  # the trajectory interface imports this module; the daemon loads it only when it flies it
    from companion.control.trajectory import PolarSegment, TrajectoryController


@dataclass(frozen=True)
class ControlOutput:
    setpoint_north_m: float
    setpoint_east_m: float
    u_radial_m_s2: float
    u_angular_rad_s2: float
    polar: PolarState | None
    neighbours: formation.Neighbours | None
    rate_ref_rad_s: float
    mode: str  # "mpc", "fallback" (solver failed, safe inputs), "singular" (too close to the target)
    status: str
    # The input disturbance estimate this step cancelled (0 with the observer off).
    disturbance_radial_m_s2: float = 0.0
    disturbance_tangential_m_s2: float = 0.0
    # The trajectory interface (companion.control.trajectory): the reference to sample for
    # position + velocity + acceleration setpoints until the next step; None: a position setpoint.
    trajectory: PolarSegment | None = None
    # What to share on the team bus (angle, rate, radius); None: the measured polar state.
    share: tuple[float, float, float] | None = None
    # The trajectory interface's offset estimate, vehicle - reference: the part turning with the
    # vehicle (radial, along the track) and the part fixed in the local frame (north, east).
    offset_radial_m: float = 0.0
    offset_along_m: float = 0.0
    offset_north_m: float = 0.0
    offset_east_m: float = 0.0


class Mpc(Protocol):
    def solve(self, x0: np.ndarray, ref: MpcReference, disturbance: np.ndarray | None = None, cell=None) -> MpcSolution: ...


@dataclass(frozen=True)
class FormationReference:
    """What the formation asks of one vehicle this step (``formation_reference``)."""

    neighbours: formation.Neighbours  # its ring neighbours and gaps (both laws: the status line shows them)
    rate_rad_s: float  # the desired angular rate
    separation_rad: float  # the MPC's separation state: the gap imbalance (ring), the slot error (slots)
    neighbour_rate_rad_s: float  # the rate that state is measured against (the neighbours' midpoint, the slots)
    radius_m: float  # the circle to fly: the mission's, or wider when the team it hears does not fit the separation
    cell: separation.Cell | None  # the separation cell to keep to, or None (no teammate within reach, or no separation)
    circle_widened: bool = False  # the team heard is too large for the mission's circle (counted)

    @property
    def mpc_reference(self) -> MpcReference:
        return MpcReference(self.radius_m, self.rate_rad_s, self.neighbour_rate_rad_s)


def formation_reference(
    sysid: int, angle_rad: float, rate_rad_s: float, teammates: Sequence[TeammateReport], now_s: float,
    mission: Mission, settings: ControllerSettings, radius_m: float | None = None,
) -> FormationReference:
    """The formation law and the separation cell for one vehicle at ``angle_rad`` (and ``radius_m``) about the target.

    The one place both controllers (the position and the trajectory interface) take their formation
    terms from.  Teammates' shared angles are moved forward by their shared rate to ``now_s`` (at most
    ``max_extrapolation_s``).  Alone, there is nothing to space from: sep 0, midpoint rate = desired
    rate.  Without ``radius_m`` no cell is built.
    """
    cap = settings.max_extrapolation_s
    members = [
        formation.Member(t.sysid, t.angle_rad + t.rate_rad_s * min(max(now_s - t.stamp_s, 0.0), cap), t.rate_rad_s)
        for t in teammates if t.sysid != sysid and not t.lost  # a lost teammate is only an obstacle (separation)
    ]
    own = formation.Member(sysid, angle_rad, rate_rad_s)
    nb = formation.neighbours(own, members)
    n = nb.n_vehicles
    sep_s = settings.separation
    circle = separation.circle_radius_m(mission, n, sep_s)
    cell = None if radius_m is None else separation.cell(
        sysid, angle_rad, radius_m, rate_rad_s, teammates, now_s, mission, sep_s, cap)
    wide = circle > mission.radius_m
    if settings.formation_law == "slots":
        sl = formation.slots(own, members, settings.slots.gain_per_s, settings.slots.max_speed_m_s / circle)
        rate_ref = mission.rate_rad_s + sl.correction_rad_s
        if n > 1:
            return FormationReference(nb, rate_ref, sl.error_rad, sl.slot_rate_rad_s, circle, cell, wide)
        return FormationReference(nb, rate_ref, 0.0, rate_ref, circle, cell, wide)
    rate_ref = formation.desired_rate(mission.rate_rad_s, settings.formation_gain, nb)
    if n > 1:
        return FormationReference(nb, rate_ref, nb.separation_error_rad, nb.neighbour_rate_rad_s, circle, cell, wide)
    return FormationReference(nb, rate_ref, 0.0, rate_ref, circle, cell, wide)


def cell_mpc(settings: ControllerSettings) -> FastMpc:
    """The controllers' MPC, with the separation cells' violation weight."""
    return FastMpc(settings.mpc, settings.separation.violation_weight)


def solve_with_cell(mpc: Mpc, x0: np.ndarray, fr: FormationReference, disturbance: np.ndarray | None, events) -> MpcSolution:
    """One MPC solve for the formation's reference and cell; failures, cells entered and widened circles counted."""
    ref = fr.mpc_reference
    sol = mpc.solve(x0, ref, disturbance) if fr.cell is None else mpc.solve(x0, ref, disturbance, fr.cell)
    if not sol.ok:
        events[f"mpc_{sol.status}"] += 1
    if sol.cell_violation_m > 1e-3:
        events["cell_entered"] += 1
    if fr.circle_widened:
        events["circle_widened"] += 1
    return sol


def polar_about_target(own: HorizontalState, mission: Mission, motion: TargetMotion, min_radius_m: float) -> PolarState:
    """The vehicle's polar state relative to the (moving) target: position and velocity relative (v - v_T).

    Raises ``SingularPolarState`` within ``min_radius_m`` of the target.
    """
    t = mission.target
    return to_polar(own.north_m, own.east_m, own.vn_m_s - motion.vn_m_s, own.ve_m_s - motion.ve_m_s,
                    t.north_m, t.east_m, min_radius_m=min_radius_m)


def escape_output(own: HorizontalState, mission: Mission) -> ControlOutput:
    """On (or next to) the target: a position setpoint radially out to the circle.

    The direction is away from the target, or north when exactly on it.
    """
    dn, de = own.north_m - mission.target.north_m, own.east_m - mission.target.east_m
    d = math.hypot(dn, de)
    cn, ce = (dn / d, de / d) if d > 1e-9 else (1.0, 0.0)
    return ControlOutput(
        mission.target.north_m + mission.radius_m * cn, mission.target.east_m + mission.radius_m * ce,
        0.0, 0.0, None, None, mission.rate_rad_s, mode="singular", status="inside_min_radius",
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

    def reset(self) -> None:
        """Forget what was learnt in flight (the disturbance estimate): a fresh start after a gap."""
        if self.observer is not None:
            self.observer.reset()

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

        fr = formation_reference(self.sysid, polar.angle_rad, polar.rate_rad_s, teammates, now_s, m, s, polar.radius_m)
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


def make_controller(interface: str, sysid: int, mission: Mission, model: VehicleModel,
                    settings: ControllerSettings) -> EncirclementController | TrajectoryController:
    """The controller for a vehicle interface: ``position`` (the paper's FL path) or ``trajectory``."""
    if interface == "position":
        return EncirclementController(sysid, mission, model, settings)
    if interface == "trajectory":
        from companion.control.trajectory import TrajectoryController

        return TrajectoryController(sysid, mission, settings)
    raise ValueError(f"unknown interface {interface!r} (expected 'position' or 'trajectory')")
