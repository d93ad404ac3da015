"""`companion beacon` as its own process over real UDP: what arrives decodes, and the fixes lie on
the path it was given (each fix placed by its own timestamp: nothing here depends on timing)."""

from __future__ import annotations

import socket

import pytest

from companion import geo
from companion.lab.beacon import TargetPath
from companion.link.codec import Codec, FollowTarget, GlobalPosition
from tests.integration.harness import wait_for

KEY = bytes(range(32))
ORIGIN = (47.397742, 8.545594)


@pytest.fixture
def receiver():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))  # a free unprivileged port, bound before the beacon starts
        s.settimeout(0.1)
        yield s


def collect(sock: socket.socket, codec: Codec, until, timeout_s: float, watch=()) -> list:
    got: list = []

    def more() -> bool:
        try:
            got.extend(codec.decode(sock.recv(65536)))
        except socket.timeout:
            pass
        return until(got)

    wait_for(more, timeout_s, "the beacon's fixes", poll_s=0.0, watch=watch)
    return got


def test_the_beacon_sends_signed_fixes_on_its_circle(procs, receiver, tmp_path):
    key = tmp_path / "team.key"
    key.write_bytes(KEY)
    key.chmod(0o600)
    port = receiver.getsockname()[1]
    p = procs.spawn("beacon", "-m", "companion", "beacon", "--sysid", "201", "--to", f"127.0.0.1:{port}",
                    "--path", "circle:8,0.3", "--start", "5,-3", "--rate-hz", "20", "--message", "both", "--key", str(key))
    rx = Codec(1, 191, KEY)
    msgs = collect(receiver, rx, lambda got: sum(isinstance(m, FollowTarget) for m in got) >= 10
                   and sum(isinstance(m, GlobalPosition) for m in got) >= 10, 30.0, watch=(p,))
    assert p.stop() == 0
    assert not rx.rx_errors  # every frame signed with the key
    path = TargetPath.parse("circle:8,0.3", (5.0, -3.0))
    stamps = []
    for m in msgs:
        assert m.sysid == 201
        if isinstance(m, FollowTarget):
            t = m.timestamp_ms / 1000.0
            truth = path.at(t)
            assert m.est_capabilities == 7
            assert m.vel_ned_m_s[:2] == pytest.approx((truth.vn_m_s, truth.ve_m_s), abs=1e-5)
            assert m.acc_ned_m_s2[:2] == pytest.approx((truth.an_m_s2, truth.ae_m_s2), abs=1e-5)
            stamps.append(m.timestamp_ms)
        elif isinstance(m, GlobalPosition):
            t = m.time_boot_ms / 1000.0
            truth = path.at(t)
            assert (m.vn_m_s, m.ve_m_s) == pytest.approx((truth.vn_m_s, truth.ve_m_s), abs=0.006)  # cm/s
        else:
            raise AssertionError(f"unexpected {m}")
        north, east = geo.to_ned(*ORIGIN, m.lat_deg, m.lon_deg)
        assert (north, east) == pytest.approx((truth.north_m, truth.east_m), abs=0.02)  # 1e-7 degree: about 1 cm
    assert stamps == sorted(stamps) and stamps[0] == 0 and all(b - a == 50 for a, b in zip(stamps, stamps[1:]))


def test_stop_after_goes_silent_and_duration_ends_it(procs, receiver):
    port = receiver.getsockname()[1]
    p = procs.spawn("beacon", "-m", "companion", "beacon", "--to", f"127.0.0.1:{port}", "--path", "line:2,-1",
                    "--origin", "-33.9,151.2,20", "--message", "global", "--rate-hz", "10", "--stop-after", "0.5", "--duration", "1.5")
    wait_for(lambda: p.popen.poll() is not None, 30.0, "the beacon to end after --duration")
    assert p.popen.returncode == 0, p.log()
    rx = Codec(1, 191)
    receiver.setblocking(False)
    msgs = []
    while True:
        try:
            msgs += rx.decode(receiver.recv(65536))
        except BlockingIOError:
            break
    # the fixes of t = 0, 0.1, ... 0.4 s, then silence (the beacon's own schedule, not the wall clock)
    assert [m.time_boot_ms for m in msgs] == [0, 100, 200, 300, 400] and all(isinstance(m, GlobalPosition) for m in msgs)
    path = TargetPath.parse("line:2,-1")
    for m in msgs:
        truth = path.at(m.time_boot_ms / 1000.0)
        assert geo.to_ned(-33.9, 151.2, m.lat_deg, m.lon_deg) == pytest.approx((truth.north_m, truth.east_m), abs=0.02)
    assert "silent from 0.5 s (5 fixes sent)" in p.log()


def test_a_broadcast_reaches_a_team_bus_socket(procs):
    """The default destination kind: a broadcast address, received the way TeamBus binds (SO_REUSEADDR, 0.0.0.0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("0.0.0.0", 0))
        s.settimeout(0.1)
        port = s.getsockname()[1]
        p = procs.spawn("beacon", "-m", "companion", "beacon", "--to", f"127.255.255.255:{port}", "--rate-hz", "20")  # FOLLOW_TARGET by default
        msgs = collect(s, Codec(1, 191), lambda got: len(got) >= 3, 30.0, watch=(p,))
        assert p.stop() == 0
    assert all(isinstance(m, FollowTarget) and (m.sysid, m.vel_ned_m_s) == (200, (0.0, 0.0, 0.0)) for m in msgs)
    assert (msgs[0].lat_deg, msgs[0].lon_deg) == pytest.approx(ORIGIN, abs=1e-7)




def test_on_a_world_clock_the_fixes_are_of_the_emulated_worlds_time(procs, receiver, tmp_path):
    """``--world``: the clock of a swarm's emulators (here one stand-in emulator, at 100 s and twice
    wall speed): every fix is of the world's time (none of the beacon's own, from 0), lies on the path
    at that time, and one goes out per 1/rate tick."""
    import time

    from sim_vehicle.server import WorldClock

    world = tmp_path / "world.clock"
    port = receiver.getsockname()[1]
    p = procs.spawn("beacon", "-m", "companion", "beacon", "--to", f"127.0.0.1:{port}", "--path", "line:0.5,-0.25",
                    "--rate-hz", "10", "--world", str(world))
    emulator = WorldClock(str(world), 1, max_lead_s=0.02)
    wall0 = time.monotonic()

    def world_runs(got) -> bool:
        emulator.publish(100.0 + 2.0 * (time.monotonic() - wall0))
        return len(got) >= 8

    msgs = collect(receiver, Codec(1, 191), world_runs, 30.0, watch=(p,))
    assert p.stop() == 0
    emulator.close()
    stamps = [m.timestamp_ms for m in msgs]
    assert stamps[0] >= 100_000 and stamps == sorted(set(stamps))
    assert len({s // 100 for s in stamps}) == len(stamps)  # one fix per 0.1 s tick of the world
    path = TargetPath.parse("line:0.5,-0.25")
    for m in msgs:
        truth = path.at(m.timestamp_ms / 1000.0)
        assert geo.to_ned(*ORIGIN, m.lat_deg, m.lon_deg) == pytest.approx((truth.north_m, truth.east_m), abs=0.02)
