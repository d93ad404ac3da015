r"""Minimum separation: each vehicle keeps to its own cell of a buffered Voronoi partition that turns with the team.

The mechanism
-------------
A vehicle i knows where every teammate j is: j's shared angle (moved forward
by its shared rate to now, as the formation law does) and radius about the
target.  With p_i, p_j those positions, d = |p_j - p_i| and n = (p_j - p_i)/d,
vehicle i keeps to the half-plane

    n . (p - (p_i + p_j) / 2) <= -(D_c / 2 + u_j),    D_c = min_separation_m + margin_m,

and j, computing the same from its side, to the mirror image.  The two
half-planes are D_c apart, so two vehicles that each stay in theirs are never
closer than D_c (a buffered Voronoi cell: Zhou et al., "Fast, on-line
collision avoidance for dynamic vehicles using buffered Voronoi cells",
RA-L 2017).  Each control step builds the cells again from where everyone is
now; as long as no two vehicles are closer than D_c, each one is inside its
new cell, so the rule can be kept step after step.  ``u_j`` is what i does not
know of j: ``uncertainty_m_s`` times the age of j's share (its radial speed is
not shared).  ``margin_m`` covers what the cell does not model: the
autopilot's error in following the plan and the linearization below.

The cell turns.  A half-plane fixed in the local frame would stop a team that
circles (two neighbours on the circle would each run into the bisector
between them), so each half-plane turns about the target at the pair's mean
rate, (thdot_i + thdot_j) / 2, which both vehicles compute from the same
shares.  A rotation about the target is a rigid motion, so the argument above
holds in the turning frame.

In the MPC (``companion.control.mpc``) the half-plane is linear in the
predicted polar displacements from now, with a = n . e_r and b = n . e_theta
at the vehicle:

    a (r_k - r_0) + b r_0 (theta_k - theta_0 - w_p t_k) <= room = (d - D_c) / 2 - u_j

for every predicted step k (t_k = k dt): the plan brakes in time, within the
input limits, for a cell it would leave later in the horizon.  The constraint is
the position's first-order expansion; over a control period (0.1 s) the
second-order rest is millimetres.  Each constraint has its own slack at
``violation_weight`` per metre (an exact penalty: it stays 0 whenever the cell
can be kept), so the QP is always feasible and a vehicle that cannot keep its
cell (starts closer than D_c, a teammate that pushes in) leaves it as little as
it can and moves back out.

The nearest ``max_neighbours`` teammates within D_c + ``reach_m`` are
constrained; farther ones cannot close the distance within a step.

Both interfaces: the position interface constrains the vehicle's own polar
state; the trajectory interface constrains the displacement of its
reference, which the vehicle follows with the estimated offset (the cell is
built where the vehicle is estimated to be, as the team is told).

A lost teammate (unheard for ``team.stale_after_s``: its daemon stopped and
its vehicle holds, or the bus to it failed) leaves the formation but stays in
the cells for ``team.lost_obstacle_s`` as a fixed point where it was last
heard (the half-plane does not turn; uncertainty ``uncertainty_m_s`` x
``lost_uncertainty_s``): the team, re-spread without it, goes round its
vehicle instead of through it.  Without that, two vehicles flew within 2 cm
of a teammate holding on the circle after its daemon was killed.  After a
bus failure it is a phantom the vehicle goes round (safe, but the team is
slowed there until the teammate is heard again).

A teammate out of the formation (taking off, flown by its pilot, returning,
landing: every daemon shares from its first sample) does not give way: the
vehicle keeps the whole d - D_c from it, the half-plane does not turn, and it
comes at the vehicle by the teammate's closing speed over the horizon (a
per-row ``closing_m_s``: room_k = room - closing t_k); it is constrained from
``obstacle_lookahead_s`` x that speed farther out.  The room is less, from the
start, the distance the vehicle loses while it speeds up to the closing speed
at its input limit, closing^2 / (2 a): over the horizon (0.8 s) alone the cell
closed too late to get away.  A teammate flown straight at a vehicle from any
side (``tests/unit/test_separation.py``, ``flown_at``) came within 1.27 m of it
at 1 m/s and 0.42 m at 1.5 m/s; with it, 1.47 m and 0.79 m.  Only one within this
vehicle's height layer is passed in (``in_layer``, the control loop's choice).

A teammate whose horizontal estimate is in doubt (``in_doubt``: its estimator
reported trouble or its position jumped, ``companion.control.estimate``) may be
metres from where it says.  It is treated as one out of the formation (moving as
it shared, giving no way) and kept ``doubt_margin_m`` farther off, but only while
it is in this vehicle's layer: its height is barometric and still holds, and a
vehicle in doubt climbs ``control.estimate.doubt_layer_m`` above the circle, so
its teammates fly on under it instead of being pushed away for the whole doubt.

What it does not cover: a pilot flying a vehicle at a teammate faster than
the teammate can get away (head-on, from 1.5 m/s: the vehicle runs ahead of it
within its radial speed limit, it is not steered aside); heights measured from origins at different ground
levels; a vehicle on its escape from the target (``min_radius_m``) or on
the MPC's fallback input does not keep its cell for that step.

When it cannot be kept at all: N vehicles evenly spaced on a circle of radius
R are 2 R sin(pi / N) apart, and the cells need D_c plus the margin again
(``spacing_needed_m``).  ``companion simulate`` and ``companion swarm``
refuse such a scenario at start, naming the numbers
(``mission_infeasible``); a daemon, which only learns N in flight, flies the
smallest circle that holds the team it hears (``circle_radius_m``) and
counts it.

Pure: no sockets, clocks or logging.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from companion.control.settings import Mission, SeparationSettings, TeammateReport


@dataclass(slots=True)  # a per-step value, never changed: not frozen for speed (companion.control.step)
class Cell:
    """One vehicle's half-planes, one per constrained teammate (nearest first)."""

    radius_m: float  # r_0: the vehicle's radius, which scales an angle into metres along the track
    radial: tuple[float, ...]  # a = n . e_r
    along: tuple[float, ...]  # b = n . e_theta
    rate_rad_s: tuple[float, ...]  # w_p: the rate each half-plane turns at about the target
    room_m: tuple[float, ...]  # how far the vehicle may move towards each teammate (< 0: too close already)
    sysids: tuple[int, ...]
    distance_m: tuple[float, ...]  # to each constrained teammate, as seen now
    # How fast each half-plane comes at the vehicle [m/s] (a teammate out of the formation moving
    # towards it: the room shrinks by this x t over the horizon); () : none does.
    closing_m_s: tuple[float, ...] = ()

    def __len__(self) -> int:
        return len(self.sysids)


def cell_distance_m(mission: Mission, settings: SeparationSettings) -> float:
    """D_c: how far apart two vehicles' cells are."""
    return mission.min_separation_m + settings.margin_m


def spacing_needed_m(mission: Mission, settings: SeparationSettings) -> float:
    """The distance evenly spaced neighbours on the circle need: D_c, and the margin again for the cells to be free."""
    return mission.min_separation_m + 2.0 * settings.margin_m


def circle_spacing_m(radius_m: float, n: int) -> float:
    """The distance between neighbours of n vehicles evenly spaced on a circle (the chord)."""
    return 2.0 * radius_m * math.sin(math.pi / n) if n >= 2 else math.inf


def radius_needed_m(n: int, spacing_m: float) -> float:
    """The smallest circle on which n evenly spaced vehicles are ``spacing_m`` apart."""
    return spacing_m / (2.0 * math.sin(math.pi / n)) if n >= 2 else 0.0


def mission_infeasible(mission: Mission, n: int, settings: SeparationSettings) -> str | None:
    """Why ``n`` vehicles cannot keep the separation on the mission's circle, or None."""
    if mission.min_separation_m <= 0.0 or n < 2:
        return None
    need = spacing_needed_m(mission, settings)
    have = circle_spacing_m(mission.radius_m, n)
    if have >= need:
        return None
    return (
        f"{n} vehicles on a {mission.radius_m:g} m circle are {have:.3f} m apart (2 R sin(pi/N)), less than the "
        f"{need:g} m the separation needs (mission.min_separation_m {mission.min_separation_m:g} m + 2 x "
        f"control.separation.margin_m {settings.margin_m:g} m); a radius of at least {radius_needed_m(n, need):.3f} m holds {n}"
    )


def circle_radius_m(mission: Mission, n: int, settings: SeparationSettings) -> float:
    """The radius to fly with a team of n: the mission's, or the smallest that keeps the separation."""
    if mission.min_separation_m <= 0.0 or n < 2:
        return mission.radius_m
    return max(mission.radius_m, radius_needed_m(n, spacing_needed_m(mission, settings)))


LANDED_M = 0.3  # a teammate lower than this [m] is on the ground: an obstacle gone round, not one crossing the circle


def in_layer(own_up_m: float, t: TeammateReport, now_s: float, settings: SeparationSettings, max_extrapolation_s: float) -> bool:
    """Is teammate ``t`` an obstacle for a vehicle at height ``own_up_m``: within its layer, or of any height?

    Only a teammate out of the formation or in doubt (its horizontal estimate: ``in_doubt``), of
    known height and heard, is ever out of the layer, and one out of the formation only above it:
    more than ``vertical_clearance_m`` plus its climb rate x ``obstacle_lookahead_s`` higher, from
    its height moved forward by its climb to now.  One below (landed under the circle, landing) is
    always gone round, never flown over: a LAND or failsafe of this vehicle would come straight
    down on it.
    """
    if t.lost or t.up_m is None or (t.in_formation and not t.in_doubt):
        return True
    age = min(max(now_s - t.stamp_s, 0.0), max_extrapolation_s)
    up = t.up_m + t.climb_m_s * age
    if not t.in_formation and not up > own_up_m:  # at or below this vehicle (NaN too)
        return True
    return not abs(up - own_up_m) >= settings.vertical_clearance_m + abs(t.climb_m_s) * settings.obstacle_lookahead_s


def cell(
    sysid: int, angle_rad: float, radius_m: float, rate_rad_s: float, teammates: Sequence[TeammateReport], now_s: float,
    mission: Mission, settings: SeparationSettings, max_extrapolation_s: float, escape_m_s2: float = math.inf,
) -> Cell | None:
    """The cell of vehicle ``sysid`` at (angle, radius) about the target; None when no teammate is within reach.

    Teammates in the formation share the room (each keeps to its half); a lost one is a fixed point
    where it was last heard; one out of the formation (``in_formation`` False) moves as it shared
    and does not give way: this vehicle keeps the whole distance from it, and the half-plane comes
    at it as fast as that teammate closes in (``closing_m_s``), less from the start the distance the
    vehicle loses while it speeds up to that closing speed at ``escape_m_s2`` (closing^2 / 2a: the
    horizon alone is too short to start in time).  Which teammates are passed in is the caller's:
    ``in_layer`` drops those above or below.
    """
    if mission.min_separation_m <= 0.0 or settings.max_neighbours < 1:
        return None
    d_c = cell_distance_m(mission, settings)
    reach = d_c + settings.reach_m
    unc, lost_cap, ahead = settings.uncertainty_m_s, settings.lost_uncertainty_s, settings.obstacle_lookahead_s
    doubt = settings.doubt_margin_m
    cos, sin, sqrt = math.cos, math.sin, math.sqrt
    ci, si = cos(angle_rad), sin(angle_rad)
    xi, yi = radius_m * ci, radius_m * si
    half_rate = 0.5 * rate_rad_s
    rows = []
    for t in teammates:
        if t.sysid == sysid or not t.obstacle:
            continue
        age = now_s - t.stamp_s
        if age < 0.0:  # as max(age, 0.0), NaN kept
            age = 0.0
        ext = max_extrapolation_s if max_extrapolation_s < age else age
        alone = False  # out of the formation: moves with its velocity (vx, vy) about the target, gives no way
        if t.lost:  # its vehicle holds where it was last heard: a fixed point, as uncertain as a share just stale
            th, turn, u_j = t.angle_rad, 0.0, unc * (lost_cap if lost_cap < age else age)
            px, py = t.radius_m * cos(th), t.radius_m * sin(th)
        elif t.in_formation and not t.in_doubt:  # turns with the pair's mean rate
            th, turn, u_j = t.angle_rad + t.rate_rad_s * ext, half_rate + 0.5 * t.rate_rad_s, unc * age
            px, py = t.radius_m * cos(th), t.radius_m * sin(th)
        else:  # moved on along its velocity (not round the target: it is not circling)
            cj, sj = cos(t.angle_rad), sin(t.angle_rad)
            vx = t.radial_speed_m_s * cj - t.radius_m * t.rate_rad_s * sj
            vy = t.radial_speed_m_s * sj + t.radius_m * t.rate_rad_s * cj
            turn, u_j, alone = 0.0, unc * age, True
            px, py = t.radius_m * cj + vx * ext, t.radius_m * sj + vy * ext
            if t.in_doubt:  # it may be this much farther from where it says
                u_j += doubt
        dx, dy = px - xi, py - yi
        d = sqrt(dx * dx + dy * dy)
        closing = 0.0
        if alone and d > 1e-9:
            closing = max(0.0, -(dx * vx + dy * vy) / d)  # moving away counts as still
        if not d - closing * ahead < reach:
            continue
        if d > 1e-9:
            nx, ny = dx / d, dy / d
        else:  # the same point: the lower sysid goes in, the higher out (both agree)
            sgn = 1.0 if t.sysid > sysid else -1.0
            nx, ny = sgn * ci, sgn * si
        # distance, teammate, a, b, the rate it turns at (a fixed obstacle's half-plane does not),
        # room (all of it from one that does not give way, less what speeding up to its closing
        # speed costs), closing speed
        room_j = (d - d_c) - u_j - closing * closing / (2.0 * escape_m_s2) if alone else 0.5 * (d - d_c) - u_j
        rows.append((d, t.sysid, nx * ci + ny * si, ny * ci - nx * si, turn, room_j, closing))
    if not rows:
        return None
    rows.sort()  # nearest first (ties by sysid)
    del rows[settings.max_neighbours:]
    dist, ids, radial, along, rate, room, closing_m_s = zip(*rows)
    return Cell(radius_m, radial, along, rate, room, ids, dist, closing_m_s if any(closing_m_s) else ())
