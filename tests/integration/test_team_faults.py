"""Faults produced for real while a team flies: processes killed and restarted, pilots taking over.

Separate sim-vehicle and companion processes, real UDP, real MAVLink.  Times
asserted are on the vehicles' own clock (time_boot_ms), which runs at the
emulator's speedup, never on the wall clock.
"""

import math
import os
import re
import signal

import pytest

from companion.control.formation import Member, ring_gaps
from companion.stepdata import setpoint_steps
from companion.link.codec import M
from tests.integration.harness import Peer, final_stats, free_udp_ports, wait_for
from tests.integration.test_daemon import daemon_config

pytestmark = pytest.mark.timeout(300)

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


def test_a_killed_vehicle_its_team_respreads_and_a_newcomer_is_absorbed(procs, tmp_path):
    team, gcs = flying_team(procs, tmp_path)
    try:
        # Vehicle 3 dies outright: its daemon loses telemetry and stops; 1 and 2 re-spread.
        team.kill(team.vehicles[3])
        wait_for(lambda: "-> telemetry_lost" in team.daemons[3].log(), 10, "daemon 3 to notice its vehicle is gone")
        wait_for(lambda: "teammate 3 lost" in team.daemons[1].log(), 10, "daemon 1 to lose 3")
        t_lost = lost_at(team.daemons[1].log(), 3)
        t_spread = team.wait_spread((1, 2), 30, "1 and 2 to re-spread to pi", clock=1)
        assert t_spread - t_lost <= 30.0

        # A new vehicle 4 joins mid-run (from the ground, its own clock): absorbed, 2pi/3 again.
        team.add_vehicle(4, 90, world=False)
        team.add_daemon(4)
        wait_for(lambda: team.engaged(4), 60, "vehicle 4 engaged", watch=(team.vehicles[4], team.daemons[4]))
        team.wait_spread((1, 2, 4), 40, "1, 2 and 4 spread to 2pi/3", clock=1)
        for s in (1, 2, 4):
            assert team.daemons[s].stop() == 0
        assert team.daemons[3].stop() == 0  # still alive, not commanding
    finally:
        gcs.close()
    st3 = final_stats(team.daemons[3], "companion")
    assert st3["stats"]["telemetry_lost"] == 1 and st3["phase"] in ("telemetry_lost", "stopping")


@pytest.mark.parametrize("policy", ["reengage", "wait_pilot"])
def test_pilot_override_is_respected_then_the_configured_way_back(procs, tmp_path, policy):
    """The pilot takes over (POSCTL): setpoints stop at once.  `reengage` asks for OFFBOARD again after
    reengage_delay_s by itself; `wait_pilot` flies again only when the pilot selects OFFBOARD."""
    base = free_udp_ports(3)
    vport, gcs_port, bus_port = base, base + 1, base + 2
    gcs = Peer(gcs_port)
    try:
        v = procs.sim_vehicle(1, vport, "--start=2.0,0.0", gcs_port=gcs_port, speedup=2.0)
        cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, after_override=policy, reengage_delay_s=3.0)
        d = procs.spawn("companion-1", "-m", "companion", "--sysid", "1", "--config", str(cfg))
        wait_for(lambda: "phase climb -> encircle" in d.log(), 40, "the daemon to engage", watch=(v, d))
        gcs.send(gcs.codec.command_long(1, 1, M.MAV_CMD_DO_SET_MODE, 1, 3))  # POSCTL
        wait_for(lambda: "phase encircle -> pilot" in d.log(), 10, "the daemon to yield", watch=(v, d))
        assert gcs.mode(1) == "POSCTL"
        if policy == "wait_pilot":
            n0 = len(gcs.get(1).positions)
            wait_for(lambda: len(gcs.get(1).positions) >= n0 + 150, 10, "3 s of vehicle time")
            assert gcs.mode(1) == "POSCTL" and "request OFFBOARD (attempt 1" not in d.log().split("-> pilot")[1]
            gcs.send(gcs.codec.command_long(1, 1, M.MAV_CMD_DO_SET_MODE, 1, 6))  # the pilot selects OFFBOARD again
        wait_for(lambda: d.log().count("-> encircle") == 2, 30, "the daemon to fly again", watch=(v, d))
        wait_for(lambda: gcs.mode(1) == "OFFBOARD", 5, "the GCS to see OFFBOARD (HEARTBEAT at 1 Hz)")
        after = d.log().split("-> pilot")[1]
        if policy == "reengage":
            assert "re-engaging in 3 s" in d.log() and "request OFFBOARD (attempt 1" in after
        else:
            assert "request OFFBOARD" not in after  # the pilot did it
        assert d.stop() == 0
        assert v.stop() == 0
    finally:
        gcs.close()
    vs = final_stats(v, "sim-vehicle")
    modes = [m for _, m in vs["mode_log"]]
    assert modes[modes.index("POSCTL") + 1] == "OFFBOARD"


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_telemetry_lost_stops_commanding_and_resumes_cleanly(procs, tmp_path, autopilot):
    """The vehicle's downlink goes dark for 6 s of its clock (uplink and GCS link fine).

    The daemon stops commanding (no setpoint on stale data) and says so.  PX4 fails over to
    AUTO.LOITER by itself; ArduCopter holds its last target in GUIDED.  When telemetry returns the
    daemon re-engages (PX4: our silence caused the failover) or flies on (ArduCopter)."""
    base = free_udp_ports(3)
    vport, gcs_port, bus_port = base, base + 1, base + 2
    gcs = Peer(gcs_port)
    tlog = tmp_path / "d.tlog"
    blackout = (30.0, 36.0)  # vehicle seconds since boot: well after engagement
    try:
        v = procs.sim_vehicle(1, vport, "--start=2.0,0.0", "--autopilot", autopilot,
                              f"--downlink-faults=blackout={blackout[0]:g}:{blackout[1]:g}", gcs_port=gcs_port, speedup=2.0)
        cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port, telemetry_timeout_s=0.5)
        d = procs.spawn("companion-1", "-m", "companion", "--sysid", "1", "--config", str(cfg), "--tlog", str(tlog))
        wait_for(lambda: "phase climb -> encircle" in d.log(), 40, "the daemon to engage", watch=(v, d))
        assert gcs.get(1).position.time_boot_ms < blackout[0] * 1000, "engaged too late for the blackout window"
        wait_for(lambda: "-> telemetry_lost" in d.log(), 60, "the daemon to notice", watch=(v, d))
        wait_for(lambda: "telemetry back after" in d.log(), 30, "telemetry to return", watch=(v, d))
        wait_for(lambda: d.log().count("-> encircle") == 2, 30, "the daemon to fly again", watch=(v, d))
        control = "OFFBOARD" if autopilot == "px4" else "GUIDED"
        log = d.log()
        if autopilot == "px4":
            assert "failed over to AUTO.LOITER while we could not see it (our setpoints stopped): re-engaging" in log
        else:
            assert "the vehicle holds its last target" in log and "request GUIDED (attempt 1/" not in log.split("telemetry back")[1]
        t_back = gcs.get(1).position.time_boot_ms
        wait_for(lambda: gcs.get(1).position.time_boot_ms > t_back + 4000, 10, "4 s more flight")
        assert gcs.mode(1) == control and gcs.armed(1)
        assert d.stop() == 0
        assert v.stop() == 0
    finally:
        gcs.close()
    st = final_stats(d, "companion")
    assert st["stats"]["telemetry_lost"] == 1 and st["stats"].get("overrides", 0) == 0
    vs = final_stats(v, "sim-vehicle")
    modes = [m for _, m in vs["mode_log"]]
    if autopilot == "px4":
        assert modes.count("OFFBOARD") == 2 and "AUTO.LOITER" in modes[modes.index("OFFBOARD"):]
    else:
        assert modes.count("GUIDED") == 1  # never left it
    # Nothing was sent on stale data: no setpoint between the last position before the blackout
    # and the first one after it.
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(tlog), dialect="common")
    last_pos_wall, gap = None, None
    while (m := mlog.recv_match(type=["LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED"])) is not None:
        if m.get_type() == "LOCAL_POSITION_NED":
            if last_pos_wall is not None and m._timestamp - last_pos_wall > 1.0:
                gap = (last_pos_wall, m._timestamp)
            last_pos_wall = m._timestamp
    assert gap is not None, "no telemetry gap in the tlog"
    mlog = mavutil.mavlink_connection(str(tlog), dialect="common")
    inside = [m._timestamp for m in iter(lambda: mlog.recv_match(type="SET_POSITION_TARGET_LOCAL_NED"), None)
              if gap[0] + 0.06 < m._timestamp < gap[1]]
    assert not inside, f"{len(inside)} setpoints sent while blind"
    # and nothing stale when it returns: the first setpoint after the gap is where the vehicle is
    mlog = mavutil.mavlink_connection(str(tlog), dialect="common")
    pos = None
    while (m := mlog.recv_match(type=["LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED"])) is not None:
        if m._timestamp < gap[1] - 1e-3:
            continue
        if m.get_type() == "LOCAL_POSITION_NED":
            pos = (m.x, m.y)
        elif pos is not None:
            assert math.dist(pos, (m.x, m.y)) <= 0.05, (pos, (m.x, m.y))
            break
    else:
        raise AssertionError("no setpoint after the telemetry came back")
