"""Faults produced for real while a team flies: a daemon SIGKILLed and started again.

Separate sim-vehicle and companion processes, real UDP, real MAVLink.  Times
asserted are on the vehicles' own clock (time_boot_ms), which runs at the
emulator's speedup, never on the wall clock.  The other team faults (a killed
vehicle and a newcomer, a pilot's override and the ways back, telemetry lost)
and this one too are flown on a fake clock in tests/test_policy.py.
"""

import math
import re
import signal

import pytest

from companion.control.formation import Member, ring_gaps
from companion.stepdata import setpoint_steps
from tests.integration.harness import Peer, final_stats, free_udp_ports, wait_for
from tests.integration.test_daemon import daemon_config

pytestmark = [pytest.mark.timeout(300), pytest.mark.xdist_group("team")]

SPEEDUP = 4.0
RADIUS_M, RATE_RAD_S, GAP_TOL_RAD = 2.0, 0.15, 0.05


class Team:
    """N vehicle + daemon pairs on one team bus, watched by one GCS peer."""

    def __init__(self, procs, tmp_path, gcs: Peer, base: int, bus_port: int) -> None:
        self.procs, self.tmp, self.gcs, self.base, self.bus_port = procs, tmp_path, gcs, base, bus_port
        self.vehicles, self.daemons = {}, {}
        self.world = tmp_path / "world.clock"

    def port(self, sysid: int) -> int:
        return self.base + sysid

    def add_vehicle(self, sysid: int, angle_deg: float, radius_m: float = 2.0, world: bool = True) -> None:
        n, e = radius_m * math.cos(math.radians(angle_deg)), radius_m * math.sin(math.radians(angle_deg))
        extra = [f"--start={n!r},{e!r}"] + (["--world", str(self.world)] if world else [])
        self.vehicles[sysid] = self.procs.sim_vehicle(sysid, self.port(sysid), *extra, gcs_port=self.gcs_port, speedup=SPEEDUP)

    @property
    def gcs_port(self) -> int:
        return self.gcs.sock.getsockname()[1]

    def add_daemon(self, sysid: int, name: str | None = None, **vehicle) -> None:
        d = self.tmp / f"d{sysid}-{len(self.procs.all)}"
        d.mkdir()
        cfg = daemon_config(d, f"udpin:127.0.0.1:{self.port(sysid)}", self.bus_port, **vehicle)
        self.daemons[sysid] = self.procs.spawn(name or f"companion-{sysid}", "-m", "companion", "--sysid", str(sysid),
                                               "--config", str(cfg), "--tlog", str(self.tmp / f"{name or sysid}.tlog"))

    def engaged(self, sysid: int) -> bool:
        s = self.gcs.get(sysid)
        return self.gcs.mode(sysid) == "OFFBOARD" and self.gcs.armed(sysid) and s.position is not None and abs(s.position.down_m + 2.0) < 0.2

    def t_s(self, sysid: int) -> float:
        return self.gcs.get(sysid).position.time_boot_ms / 1000.0

    def gaps(self, sysids) -> list[float]:
        members = []
        for s in sysids:
            p = self.gcs.get(s).position
            members.append(Member(s, math.atan2(p.east_m, p.north_m)))
        return [g for _, g in ring_gaps(members)]

    def spread(self, sysids) -> bool:
        """Evenly spread on the circle: every gap within tolerance of 2pi/N, radius within 0.05 m."""
        want = 2 * math.pi / len(sysids)
        ok_gaps = all(abs(g - want) <= GAP_TOL_RAD for g in self.gaps(sysids))
        ok_r = all(abs(math.hypot(self.gcs.get(s).position.north_m, self.gcs.get(s).position.east_m) - RADIUS_M) <= 0.05 for s in sysids)
        return ok_gaps and ok_r

    def wait_spread(self, sysids, within_s: float, what: str, clock: int) -> float:
        """Wait until spread (stable for 2 s of vehicle time); returns when it was first reached, on ``clock``'s vehicle."""
        t_first = None
        live = [*self.vehicles.values(), *self.daemons.values()]

        def stable():
            nonlocal t_first
            if not self.spread(sysids):
                t_first = None
                return False
            if t_first is None:
                t_first = self.t_s(clock)
            return self.t_s(clock) - t_first >= 2.0

        # every process still running must stay up (the ones killed on purpose have exited already)
        wait_for(stable, within_s / SPEEDUP + 20, what, watch=tuple(p for p in live if p.popen.poll() is None))
        return t_first

    @staticmethod
    def kill(proc) -> None:
        """SIGKILL, as a crash or a power loss would."""
        proc.popen.send_signal(signal.SIGKILL)
        proc.popen.wait()


def lost_at(log: str, sysid: int) -> float:
    m = re.search(rf"teammate {sysid} lost at t ([0-9.]+) s", log)
    assert m, f"no loss of teammate {sysid} logged"
    return float(m.group(1))


def flying_team(procs, tmp_path) -> tuple["Team", Peer]:
    """Three vehicle + daemon pairs (Case 2 starts), engaged and spread to 2pi/3."""
    base = free_udp_ports(10)
    gcs = Peer(base + 8)
    team = Team(procs, tmp_path, gcs, base, bus_port=base + 9)
    try:
        for sysid, angle in ((1, 0), (2, 150), (3, 210)):
            team.add_vehicle(sysid, angle)
        for sysid in (1, 2, 3):
            team.add_daemon(sysid)
        wait_for(lambda: all(team.engaged(s) for s in (1, 2, 3)), 60, "three vehicles engaged", watch=tuple(procs.all))
        team.wait_spread((1, 2, 3), 60, "the team of 3 spread to 2pi/3", clock=1)
    except BaseException:
        gcs.close()
        raise
    return team, gcs


def test_a_killed_daemon_its_team_respreads_and_its_restart_rejoins_without_a_jump(procs, tmp_path):
    team, gcs = flying_team(procs, tmp_path)
    try:
        # Daemon 2 dies (SIGKILL): its vehicle fails over to hold; 1 and 3 re-spread to pi.
        team.kill(team.daemons[2])
        wait_for(lambda: "teammate 2 lost" in team.daemons[1].log(), 10, "daemon 1 to notice")
        t_lost = lost_at(team.daemons[1].log(), 2)
        wait_for(lambda: gcs.mode(2) == "AUTO.LOITER", 10, "vehicle 2 to fail over to hold")
        t_spread = team.wait_spread((1, 3), 30, "1 and 3 to re-spread to pi", clock=1)
        assert t_spread - t_lost <= 30.0, (t_lost, t_spread)

        # Daemon 2 restarts: it re-attaches to its airborne vehicle (no arming, no climb from the
        # ground), rejoins, and the three re-spread.
        team.add_daemon(2, name="companion-2-restarted")
        d2 = team.daemons[2]
        wait_for(lambda: "phase climb -> encircle" in d2.log(), 30, "the restarted daemon to fly", watch=(d2,))
        log2 = d2.log()
        assert "vehicle armed and airborne in AUTO.LOITER: taking it back" in log2
        assert "arm (attempt" not in log2
        since_loss = lambda: team.daemons[1].log()[team.daemons[1].log().index("teammate 2 lost"):]  # noqa: E731
        # a vehicle shares its angle once it encircles: its first share reaches daemon 1 a moment later
        wait_for(lambda: "teammate 2 joined at t" in since_loss(), 10, "daemon 1 to hear 2 again", watch=(d2,))
        t_join = float(re.search(r"teammate 2 joined at t ([0-9.]+) s", since_loss()).group(1))
        t_spread = team.wait_spread((1, 2, 3), 30, "the three to re-spread after the restart", clock=1)
        assert t_spread - t_join <= 30.0
        for s in (1, 2, 3):
            assert team.daemons[s].stop() == 0
    finally:
        gcs.close()
    # The restarted daemon's first 10 s of setpoints (hold, then the controller): no jump from where
    # the vehicle was, and at most max_setpoint_speed_m_s x 0.1 s (0.2 m) from one to the next.
    jumps = setpoint_steps(tmp_path / "companion-2-restarted.tlog", count=200)
    assert jumps["first_offset_m"] <= 0.05 and jumps["max_step_m"] <= 0.2 + 1e-3, jumps
    # The trajectory interface (PX4's default) starts its reference at the vehicle: the hand-over is smooth
    # by construction, the slew guard never had to act (tests/test_guards.py shows it acting on the position path).
    assert final_stats(team.daemons[2], "companion")["stats"].get("setpoint_slew_limited", 0) == 0


