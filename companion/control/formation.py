r"""Formation laws: who is where around the target, and the desired angular rate.

Angles are measured about the target (``companion.control.polar``).  The
vehicles are sorted by angle (ties broken by sysid, so the order is the same
on every vehicle); each vehicle's *ahead* neighbour is the next one in the
+angle direction and its *behind* neighbour the previous one.  The gaps are
taken in sorted order so that they are never negative and always sum to
exactly 2*pi, even when two vehicles share an angle.

The ring law (``formation_law: ring``, the paper's)
---------------------------------------------------
The paper's eq. (20), thdot_Di = (3*thdot_D + gamma*(th_lead - th_lag)) / N,
keeps the team's mean rate at thdot_D only for N = 3.  We use the
generalization

    thdot_Di = thdot_D + (gamma / N) * (gap_ahead - gap_behind)

which equals eq. (20) at N = 3, keeps the mean rate at thdot_D for every N
(the differences telescope to zero over the ring), and has equal spacing as
its equilibrium.  It does not depend on the direction of travel: when the
gap ahead (+angle side) is larger, the vehicle moves towards +angle.  When
the team circles with thdot_D >= 0 the ahead neighbour is the *leader*;
with thdot_D < 0 it is the *lagger*.

It is consensus on a ring: each vehicle acts only on its two neighbours'
gaps, so an uneven spacing diffuses round the ring.  Its slowest mode decays
at the ring Laplacian's smallest eigenvalue, 2 (1 - cos(2 pi / N)) ~
(2 pi / N)^2, times the gain (gamma / N in the rate, plus the MPC's weight on
the separation state): the settling time grows as N^2 to N^3.

The slot law (``formation_law: slots``, the default)
----------------------------------------------------
Every vehicle already hears every teammate, so each derives the same evenly
spaced *slots* from all the angles it knows and steers to its own.  With the
vehicles sorted by angle (index k = 0..N-1) the slots are
phi + 2 pi k / N: the order is kept (slot k goes to the k-th vehicle), and
phi is the rotation that moves the team least, the mean of
delta_k = angle_k - 2 pi k / N.  Vehicle k's slot error is then

    e_k = mean(delta) - delta_k,        sum_k e_k = 0,

which does not depend on which vehicle is called k = 0 (every delta moves by
the same 2 pi j / N), so it is continuous as vehicles cross the angle 0, and
e_{k+1} - e_k = 2 pi / N - gap_k: the errors are the gaps' errors
accumulated.  The desired rate is

    thdot_Di = thdot_D + s * gain * e_i,

with one scale s <= 1 for the whole team, chosen so that the largest
correction is at most ``max_speed_m_s`` along the circle.  Every vehicle
computes the same s from the same angles, so the corrections still sum to
zero: the mean desired rate is thdot_D for any N.  A vehicle that flies its
rate has e' = -s * gain * e: every error decays at the same rate whatever N
is (the settling time does not grow with the team), and each gap moves
monotonically from where it started to 2 pi / N, never crossing zero: the
order is kept.  The MPC's separation state is s * e_i, moving at the slots'
rate (the team's mean rate).

Stale or missing shares: N and the slots come from whoever is heard (own
vehicle plus the fresh teammates), so a lost teammate's slot closes up and a
newcomer's opens; two vehicles that hear different teams disagree about the
slots only until they hear the same one.

N = 1 (alone) gives gap_ahead = gap_behind = 2*pi and e = 0, so
thdot_Di = thdot_D: a plain orbit.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Callable, Final, Iterable, Sequence

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Member:
    """One vehicle's shared state as used by the formation law."""

    sysid: int
    angle_rad: float
    rate_rad_s: float = 0.0


@dataclass(slots=True)  # a per-step value, never changed: not frozen for speed (companion.control.step)
class Neighbours:
    n_vehicles: int
    gap_ahead_rad: float
    gap_behind_rad: float
    ahead_sysid: int
    behind_sysid: int
    ahead_rate_rad_s: float
    behind_rate_rad_s: float

    @property
    def separation_error_rad(self) -> float:
        """Half the gap imbalance; 0 when midway between the neighbours."""
        return 0.5 * (self.gap_ahead_rad - self.gap_behind_rad)

    @property
    def neighbour_rate_rad_s(self) -> float:
        """Rate at which the midpoint between the two neighbours moves."""
        return 0.5 * (self.ahead_rate_rad_s + self.behind_rate_rad_s)


def _sorted(members: Iterable[Member]) -> list[Member]:
    return sorted(members, key=lambda m: (m.angle_rad % TWO_PI, m.sysid))


def ring_gaps(members: Sequence[Member]) -> list[tuple[Member, float]]:
    """Each member (sorted by angle) with the gap from it to the next, summing to 2*pi."""
    ring = _sorted(members)
    n = len(ring)
    if n == 0:
        return []
    angles = [m.angle_rad % TWO_PI for m in ring]
    gaps = [angles[i + 1] - angles[i] for i in range(n - 1)]
    gaps.append(TWO_PI - (angles[-1] - angles[0]))
    return list(zip(ring, gaps))


# Fields of a ``Ring`` entry, (angle mod 2*pi, sysid, rate).
ANGLE: Final = 0
SYSID: Final = 1
RATE: Final = 2
_ANGLE_SYSID = operator.itemgetter(ANGLE, SYSID)


class Ring:
    """The live team (own + teammates, own echoes ignored) sorted by angle, ties by sysid: what both laws read.

    Sorted once for both (``neighbours`` and ``slots`` build one each); entries are
    (angle mod 2*pi, sysid, rate) tuples, so a control step builds no ``Member`` at all.
    """

    __slots__ = ("entries", "own_index", "rate_sum", "pinned")

    def __init__(self, own_sysid: int, own_angle_rad: float, own_rate_rad_s: float,
                 teammates: Iterable[tuple[int, float, float]], pinned: Iterable[tuple[int, float, float]] = ()) -> None:
        """``teammates``: (sysid, angle, rate) of each teammate heard; ``pinned``: of each vehicle out of the
        formation crossing the circle, which the slot law opens a gap for (``slots``)."""
        self.pinned = [(a % TWO_PI, s, w) for s, a, w in pinned if s != own_sysid] if pinned else []
        own = (own_angle_rad % TWO_PI, own_sysid, own_rate_rad_s)
        team: list[tuple[float, int, float]] = [own]
        team += [(a % TWO_PI, s, w) for s, a, w in teammates if s != own_sysid]
        self.rate_sum = sum([e[RATE] for e in team])  # in team order, own first (as the slots' mean rate always was)
        self.entries = sorted(team)  # by angle, ties by sysid (as ``_sorted``: sysids are unique, so the rate never decides)
        self.own_index = self.entries.index(own)  # the only entry with own's sysid

    @classmethod
    def of(cls, own: Member, teammates: Sequence[Member]) -> "Ring":
        return cls(own.sysid, own.angle_rad, own.rate_rad_s, ((m.sysid, m.angle_rad, m.rate_rad_s) for m in teammates))

    def __len__(self) -> int:
        return len(self.entries)

    def neighbours(self) -> Neighbours:
        """The ahead/behind neighbours of own (as ``neighbours``)."""
        ring, i = self.entries, self.own_index
        n = len(ring)
        ahead, own, behind = ring[(i + 1) % n], ring[i], ring[(i - 1) % n]
        # gap from each member to the next, the last one's closing the ring (as ``ring_gaps``)
        gap_ahead = ahead[ANGLE] - own[ANGLE] if i + 1 < n else TWO_PI - (own[ANGLE] - ring[0][ANGLE])
        gap_behind = own[ANGLE] - behind[ANGLE] if i > 0 else TWO_PI - (behind[ANGLE] - own[ANGLE])
        return Neighbours(n, gap_ahead, gap_behind, ahead[SYSID], behind[SYSID], ahead[RATE], behind[RATE])

    def slots(self, gain_per_s: float, max_correction_rad_s: float, gain_for: Callable[[float], float] | None = None) -> Slots:
        """The slot law for own (as ``slots``).

        With ``pinned`` vehicles (out of the formation, crossing the circle: they do not fly the
        slots) the slots are N + P evenly spaced, placed so that the pinned ones sit in theirs
        (the phase is their deltas' mean) and moving at their mean rate: the team opens a gap
        where each crosses and holds it there until it has gone.

        ``gain_for(largest slot error) -> gain``, when given, sets the gain from the team's largest
        slot error (``FormingUp``: the same on every vehicle, so the corrections still sum to zero)."""
        if not self.pinned:
            ring = self.entries
            n = len(ring)
            flying = deltas = [e[ANGLE] - TWO_PI * k / n for k, e in enumerate(ring)]
            phi, own_delta, slot_rate = sum(deltas) / n, deltas[self.own_index], self.rate_sum / n
        else:
            own = self.entries[self.own_index]
            merged = sorted([(*e, False) for e in self.entries] + [(*p, True) for p in self.pinned], key=_ANGLE_SYSID)
            n = len(merged)
            deltas = [e[ANGLE] - TWO_PI * k / n for k, e in enumerate(merged)]
            pins = [d for d, e in zip(deltas, merged) if e[3]]
            flying = [d for d, e in zip(deltas, merged) if not e[3]]
            phi, own_delta = sum(pins) / len(pins), deltas[merged.index((*own, False))]
            slot_rate = sum(p[RATE] for p in self.pinned) / len(self.pinned)
        worst = max(max(flying) - phi, phi - min(flying))  # the team's largest slot error |phi - delta|
        if gain_for is not None:
            gain_per_s = gain_for(worst)
        largest = gain_per_s * worst
        scale = 1.0 if largest <= max_correction_rad_s else max_correction_rad_s / largest
        e_own = phi - own_delta
        return Slots(n, scale * e_own, scale * gain_per_s * e_own, slot_rate, scale)


def neighbours(own: Member, teammates: Sequence[Member]) -> Neighbours:
    """The ahead/behind neighbours of ``own`` in the live team (own + teammates).

    Teammates with ``own.sysid`` are ignored (own echoes).
    """
    return Ring.of(own, teammates).neighbours()


def desired_rate(rate_d_rad_s: float, gain: float, nb: Neighbours) -> float:
    """Generalized eq. (20): this vehicle's desired angular rate."""
    return rate_d_rad_s + (gain / nb.n_vehicles) * (nb.gap_ahead_rad - nb.gap_behind_rad)


def lyapunov(angles_rad: Sequence[float]) -> float:
    """Eq. (16): V = 1/2 * sum_i (gap_i - 2*pi/N)^2 over the sorted ring."""
    n = len(angles_rad)
    if n < 2:
        return 0.0
    ring = ring_gaps([Member(i, a) for i, a in enumerate(angles_rad)])
    target = TWO_PI / n
    return 0.5 * sum((g - target) ** 2 for _, g in ring)


@dataclass(slots=True)  # a per-step value, never changed: not frozen for speed (companion.control.step)
class Slots:
    """One vehicle's place in the slot law (see the module docstring)."""

    n_vehicles: int
    error_rad: float  # this vehicle's slot error, slot - angle, times the team's scale
    correction_rad_s: float  # its desired rate minus the mission's
    slot_rate_rad_s: float  # the rate the slots move at: the team's mean rate
    scale: float  # 1, or less when the team's largest correction is limited


class FormingUp:
    """The slot law's gain, forming up or formed (``SlotSettings.forming_*``); one per vehicle, kept across steps.

    Forming (at the start, and again once the team's largest slot error is over
    ``forming_enter_rad``: a teammate joined or left, the mission changed) the gain is
    ``forming_gain_per_s``, easing to ``gain_per_s`` as that error comes down from twice
    ``forming_exit_rad``; within ``forming_exit_rad`` the team is formed and the gain is
    ``gain_per_s`` alone, the one its steady precision is tuned with.  Why a latch and not a gain
    that grows with the error: a higher gain while formed passes the shares' noise into the rate
    (ArduCopter SITL, the gain 1.2 throughout: the rate's rms +15 % in truth, +30 % in its estimate).
    """

    def __init__(self, gain_per_s: float, forming_gain_per_s: float, enter_rad: float, exit_rad: float) -> None:
        self.gain_per_s, self.forming_gain_per_s = gain_per_s, forming_gain_per_s
        self.enter_rad, self.exit_rad = enter_rad, exit_rad
        self.forming = True

    def reset(self) -> None:
        """Forming again until the team is seen formed (a fresh start after a gap, a hand-over)."""
        self.forming = True

    def __call__(self, largest_error_rad: float) -> float:
        e = largest_error_rad
        if self.forming and e < self.exit_rad:
            self.forming = False
        elif not self.forming and e > self.enter_rad:
            self.forming = True
        if not self.forming:
            return self.gain_per_s
        ease = min(1.0, (e - self.exit_rad) / self.exit_rad) if e == e else 1.0  # (NaN: forming on)
        return self.gain_per_s + max(ease, 0.0) * (self.forming_gain_per_s - self.gain_per_s)


def slot_errors(members: Sequence[Member]) -> list[tuple[Member, float]]:
    """Each member (sorted by angle, as ``ring_gaps``) with its slot error, slot - angle [rad]; they sum to 0."""
    ring = _sorted(members)
    n = len(ring)
    if n == 0:
        return []
    deltas = [(m.angle_rad % TWO_PI) - TWO_PI * k / n for k, m in enumerate(ring)]
    phi = sum(deltas) / n
    return [(m, phi - d) for m, d in zip(ring, deltas)]


def slots(own: Member, teammates: Sequence[Member], gain_per_s: float, max_correction_rad_s: float) -> Slots:
    """The slot law for ``own`` in the live team (own + teammates; own echoes ignored)."""
    return Ring.of(own, teammates).slots(gain_per_s, max_correction_rad_s)
