"""The teammate table: who is in the live team, how fresh, and what they shared.

Fed with ``TeamShare`` values from the team bus; time is the daemon's
control clock (its vehicle's boot time, seconds).  A share is stamped with
its *arrival* time on that clock, so teammates' clocks never need to agree:
the sender's ``time_usec`` only orders one sender's shares (older or equal
ones are dropped as replays/reorders; a jump back of more than
``stale_after_s`` is taken as the sender restarting).

Rejections are counted by reason in ``dropped``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter
from dataclasses import dataclass

from companion.control.settings import TeammateReport
from companion.link.codec import TeamShare

log = logging.getLogger(__name__)

MAX_RATE_RAD_S = 10.0  # no quadrotor circles a target faster: larger is garbage
MAX_RADIUS_M = 10_000.0
MAX_SPEED_M_S = 100.0  # radial or vertical: no multirotor is faster
MAX_HEIGHT_M = 10_000.0
# Shared angles are wrapped ([0, 2pi) here; [-pi, pi) would do as well); the slack covers
# float32 rounding of 2pi.  A larger angle is garbage.
MAX_ANGLE_RAD = 2.0 * math.pi + 1e-5


@dataclass
class _Entry:
    report: TeammateReport
    sender_usec: int


class TeamTable:
    def __init__(self, own_sysid: int, team_name: str, stale_after_s: float, lost_obstacle_s: float = 600.0) -> None:
        self.own_sysid = own_sysid
        self.team_name = team_name
        self.stale_after_s = stale_after_s
        self.lost_obstacle_s = lost_obstacle_s
        self._entries: dict[int, _Entry] = {}
        self.dropped: Counter[str] = Counter()
        self.accepted = 0
        self._live: set[int] = set()

    def on_share(self, share: TeamShare, now_s: float) -> bool:
        if share.team != self.team_name:
            self.dropped["other_team"] += 1
            return False
        if share.sysid == self.own_sysid:
            self.dropped["own_echo"] += 1
            return False
        if not (math.isfinite(share.angle_rad) and math.isfinite(share.rate_rad_s) and math.isfinite(share.radius_m)):
            self.dropped["non_finite"] += 1
            return False
        if not (0.0 <= share.radius_m <= MAX_RADIUS_M and abs(share.rate_rad_s) <= MAX_RATE_RAD_S and abs(share.angle_rad) <= MAX_ANGLE_RAD):
            self.dropped["out_of_range"] += 1
            return False
        up = share.up_m
        if not (math.isfinite(share.radial_speed_m_s) and math.isfinite(share.climb_m_s) and (up is None or math.isfinite(up))):
            self.dropped["non_finite"] += 1
            return False
        if not (abs(share.radial_speed_m_s) <= MAX_SPEED_M_S and abs(share.climb_m_s) <= MAX_SPEED_M_S
                and (up is None or abs(up) <= MAX_HEIGHT_M)):
            self.dropped["out_of_range"] += 1
            return False
        prev = self._entries.get(share.sysid)
        if prev is not None and share.time_usec <= prev.sender_usec:
            restarted = prev.sender_usec - share.time_usec > self.stale_after_s * 1e6
            if not restarted:
                self.dropped["out_of_order"] += 1
                return False
        if share.in_doubt != (prev is not None and prev.report.in_doubt):
            if share.in_doubt:
                log.warning("teammate %d: its horizontal estimate is in doubt (kept clear of in its layer, spaced around "
                            "its slot)", share.sysid)
            elif prev is not None:
                log.info("teammate %d: its horizontal estimate is good again", share.sysid)
        self._entries[share.sysid] = _Entry(
            TeammateReport(share.sysid, share.angle_rad, share.rate_rad_s, share.radius_m, now_s,
                           in_formation=share.in_formation, radial_speed_m_s=share.radial_speed_m_s, up_m=up,
                           climb_m_s=share.climb_m_s, in_doubt=share.in_doubt),
            share.time_usec,
        )
        self.accepted += 1
        return True

    def clear(self) -> None:
        """Forget every teammate (e.g. our clock restarted)."""
        self._entries.clear()

    def fresh(self, now_s: float) -> list[TeammateReport]:
        """Teammates heard from within ``stale_after_s``; logs joins and losses."""
        out = [e.report for e in self._entries.values() if now_s - e.report.stamp_s <= self.stale_after_s]
        live = {r.sysid for r in out}
        for s in sorted(live - self._live):
            log.info("teammate %d joined at t %.2f s (team of %d)", s, now_s, len(live) + 1)
        for s in sorted(self._live - live):
            log.warning("teammate %d lost at t %.2f s: nothing for %.1f s (team of %d)", s, now_s, self.stale_after_s, len(live) + 1)
        self._live = live
        return out

    def lost(self, now_s: float) -> list[TeammateReport]:
        """Teammates unheard for longer than ``stale_after_s`` but not ``lost_obstacle_s`` more, marked lost.

        Its daemon stopped (or its vehicle is flown by its pilot): out of the formation, but the
        separation cells keep it as a fixed obstacle where it was last heard (its vehicle holds).
        """
        return [dataclasses.replace(e.report, lost=True) for e in self._entries.values()
                if self.stale_after_s < now_s - e.report.stamp_s <= self.stale_after_s + self.lost_obstacle_s]

    def size(self, now_s: float) -> int:
        """N: fresh teammates plus this vehicle."""
        return 1 + sum(1 for e in self._entries.values() if now_s - e.report.stamp_s <= self.stale_after_s)
