"""What one control step is made of, shared by both vehicle interfaces' controllers.

The position interface (``companion.control.controller``) and the trajectory interface
(``companion.control.trajectory``) both take their formation terms from ``formation_reference``,
solve the same MPC (``cell_mpc``, ``solve_with_cell``) from the polar state about the target
(``polar_about_target``), step out radially when on the target (``escape_output``), and return a
``ControlOutput`` -- with, on the trajectory interface, the reference to sample until the next step
(``PolarSegment``, sampled as ``Sample``).  Neither controller module imports the other; what picks
one for an interface is ``companion.control.interfaces``.

The values a step builds (``PolarState``, ``Neighbours``, ``Slots``, ``Cell``, ``MpcReference``,
``MpcSolution``, ``FormationReference``, ``ControlOutput``, ``PolarSegment``, ``Sample``) are
dataclasses with slots, not frozen: a frozen dataclass's ``__init__`` sets each field through
``object.__setattr__`` (~2 us each on the benchmark host, ten of them a step: a third of the
step), a plain one ~0.2 us.  Nothing changes them once built.

Pure: no sockets, clocks or logging.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from companion.control import formation, separation
from companion.control.model import HorizontalState
from companion.control.mpc import FastMpc, MpcReference, MpcSolution
from companion.control.polar import PolarState, to_polar
from companion.control.settings import FIXED_TARGET, ControllerSettings, Mission, TargetMotion, TeammateReport


@dataclass(slots=True)  # a per-step value, never changed: not frozen for speed (companion.control.step)
class Sample:
    """The reference at one instant, in the local NED frame (horizontal)."""

    north_m: float
    east_m: float
    vn_m_s: float
    ve_m_s: float
    an_m_s2: float
    ae_m_s2: float


@dataclass(slots=True)  # a per-step value, never changed: not frozen for speed (companion.control.step)
class PolarSegment:
    """A reference about the target: its polar state at ``t0_s`` and the inputs held from then on.

    The polar state is relative to the target (its centre, at ``target_*_m`` at ``t0_s``), which
    moves on from there with ``target_motion`` (its velocity and acceleration at ``t0_s``).
    """

    t0_s: float
    target_north_m: float
    target_east_m: float
    radius_m: float
    angle_rad: float
    radial_speed_m_s: float
    rate_rad_s: float
    u_radial_m_s2: float = 0.0
    u_angular_rad_s2: float = 0.0
    target_motion: TargetMotion = FIXED_TARGET

    def polar_at(self, t_s: float) -> tuple[float, float, float, float]:
        """(r, theta, rdot, thdot) relative to the target at ``t_s``: the double integrators advanced exactly."""
        tau = t_s - self.t0_s
        u1, u2 = self.u_radial_m_s2, self.u_angular_rad_s2
        return (
            self.radius_m + self.radial_speed_m_s * tau + 0.5 * u1 * tau * tau,
            self.angle_rad + self.rate_rad_s * tau + 0.5 * u2 * tau * tau,
            self.radial_speed_m_s + u1 * tau,
            self.rate_rad_s + u2 * tau,
        )

    def at(self, t_s: float) -> Sample:
        """Position, velocity and acceleration of the reference at ``t_s`` (absolute: the target's motion added)."""
        r, th, rd, w = self.polar_at(t_s)
        c, s = math.cos(th), math.sin(th)
        vt = r * w
        a_r = self.u_radial_m_s2 - r * w * w
        a_t = r * self.u_angular_rad_s2 + 2.0 * rd * w
        tm, tau = self.target_motion, t_s - self.t0_s
        tvn, tve = tm.vn_m_s + tm.an_m_s2 * tau, tm.ve_m_s + tm.ae_m_s2 * tau
        tn = self.target_north_m + (tm.vn_m_s + 0.5 * tm.an_m_s2 * tau) * tau
        te = self.target_east_m + (tm.ve_m_s + 0.5 * tm.ae_m_s2 * tau) * tau
        return Sample(
            tn + r * c, te + r * s,
            rd * c - vt * s + tvn, rd * s + vt * c + tve,
            a_r * c - a_t * s + tm.an_m_s2, a_r * s + a_t * c + tm.ae_m_s2,
        )


@dataclass(slots=True)  # a per-step value, never changed: not frozen for speed (companion.control.step)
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


@dataclass(slots=True)  # a per-step value, never changed: not frozen for speed (companion.control.step)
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
    mission: Mission, settings: ControllerSettings, radius_m: float | None = None, forming: formation.FormingUp | None = None,
) -> FormationReference:
    """The formation law and the separation cell for one vehicle at ``angle_rad`` (and ``radius_m``) about the target.

    The one place both controllers (the position and the trajectory interface) take their formation
    terms from.  Teammates' shared angles are moved forward by their shared rate to ``now_s`` (at most
    ``max_extrapolation_s``).  Alone, there is nothing to space from: sep 0, midpoint rate = desired
    rate.  Without ``radius_m`` no cell is built.  ``forming``: the vehicle's slot-law gain across
    steps (``forming_up``); None: ``slots.gain_per_s`` alone.
    """
    cap = settings.max_extrapolation_s
    sep_s = settings.separation
    slot_law = settings.formation_law == "slots"
    # A lost teammate, or one out of the formation, is only an obstacle (separation) ...
    flying, others = [], []
    for t in teammates:
        if t.sysid == sysid or t.lost:
            continue
        age = now_s - t.stamp_s
        ahead = t.angle_rad + t.rate_rad_s * (cap if age > cap else age if age > 0.0 else 0.0)  # moved on to now
        if t.in_formation:
            flying.append((t.sysid, ahead, t.rate_rad_s))
        elif slot_law and t.obstacle:
            others.append((t, ahead))
    circle = separation.circle_radius_m(mission, len(flying) + 1, sep_s)
    # ... but one crossing the circle in this vehicle's layer (returning home onto it, taking off, a
    # pilot holding it there) is given a slot of its own: the slot law opens a gap for it.  Only while
    # its angle turns slowly, the gap moving at most ``slots.gap_max_speed_m_s`` along the circle: one
    # flying across, or passing near the target with its angle swinging round, would whirl the team
    # round after it (2.6 m/s along the circle on ArduCopter SITL, 0.93 m from it); it is gone round.
    crossing = []
    if others:
        band = separation.spacing_needed_m(mission, sep_s)
        gap_speed = settings.slots.gap_max_speed_m_s
        crossing = [(t.sysid, ahead, t.rate_rad_s) for t, ahead in others
                    if abs(t.radius_m - circle) < band and not (t.up_m is not None and t.up_m < separation.LANDED_M)
                    and abs(t.rate_rad_s) * circle <= gap_speed]  # (a landed one is gone round, not waited for)
    ring = formation.Ring(sysid, angle_rad, rate_rad_s, flying, crossing)
    nb = ring.neighbours()
    n = nb.n_vehicles
    lim = settings.mpc.limits
    cell = None if radius_m is None else separation.cell(
        sysid, angle_rad, radius_m, rate_rad_s, teammates, now_s, mission, sep_s, cap,
        escape_m_s2=min(lim.u_radial_m_s2, lim.u_angular_rad_s2 * radius_m))  # how fast it can speed away
    wide = circle > mission.radius_m
    if slot_law:
        sl = ring.slots(settings.slots.gain_per_s, settings.slots.max_speed_m_s / circle, forming)
        rate_ref = (sl.slot_rate_rad_s if crossing else mission.rate_rad_s) + sl.correction_rad_s  # a gap held where one crosses
        if n > 1 or crossing:
            return FormationReference(nb, rate_ref, sl.error_rad, sl.slot_rate_rad_s, circle, cell, wide)
        return FormationReference(nb, rate_ref, 0.0, rate_ref, circle, cell, wide)
    rate_ref = formation.desired_rate(mission.rate_rad_s, settings.formation_gain, nb)
    if n > 1:
        return FormationReference(nb, rate_ref, nb.separation_error_rad, nb.neighbour_rate_rad_s, circle, cell, wide)
    return FormationReference(nb, rate_ref, 0.0, rate_ref, circle, cell, wide)


def forming_up(settings: ControllerSettings) -> formation.FormingUp:
    """A controller's slot-law gain, forming up or formed (``formation.FormingUp``), from the settings."""
    sl = settings.slots
    return formation.FormingUp(sl.gain_per_s, sl.forming_gain_per_s, sl.forming_enter_rad, sl.forming_exit_rad)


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
