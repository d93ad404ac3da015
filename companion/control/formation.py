r"""Formation law: who leads, who lags, and the desired angular rate.

Angles are measured about the target (``companion.control.polar``).  The
vehicles are sorted by angle (ties broken by sysid, so the order is the same
on every vehicle); each vehicle's *ahead* neighbour is the next one in the
+angle direction and its *behind* neighbour the previous one.  The gaps are
taken in sorted order so that they are never negative and always sum to
exactly 2*pi, even when two vehicles share an angle.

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

N = 1 (alone) gives gap_ahead = gap_behind = 2*pi, so thdot_Di = thdot_D:
a plain orbit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Member:
    """One vehicle's shared state as used by the formation law."""

    sysid: int
    angle_rad: float
    rate_rad_s: float = 0.0


@dataclass(frozen=True)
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


def neighbours(own: Member, teammates: Sequence[Member]) -> Neighbours:
    """The ahead/behind neighbours of ``own`` in the live team (own + teammates).

    Teammates with ``own.sysid`` are ignored (own echoes).
    """
    team = [own] + [m for m in teammates if m.sysid != own.sysid]
    ring = ring_gaps(team)
    n = len(ring)
    i = next(k for k, (m, _) in enumerate(ring) if m.sysid == own.sysid)
    ahead, gap_ahead = ring[(i + 1) % n][0], ring[i][1]
    behind, gap_behind = ring[(i - 1) % n][0], ring[(i - 1) % n][1]
    return Neighbours(
        n_vehicles=n,
        gap_ahead_rad=gap_ahead,
        gap_behind_rad=gap_behind,
        ahead_sysid=ahead.sysid,
        behind_sysid=behind.sysid,
        ahead_rate_rad_s=ahead.rate_rad_s,
        behind_rate_rad_s=behind.rate_rad_s,
    )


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
