"""sd_notify without systemd: a real unix datagram socket plays the service manager; the watchdog's health gate."""

import os
import socket
import uuid

import pytest

from companion.sdnotify import ControlHealth, Notifier, watchdog_interval_s


@pytest.fixture
def manager(tmp_path):
    """A bound AF_UNIX datagram socket, as systemd's notify socket; yields (sock, path)."""
    path = f"/tmp/companion-notify-{uuid.uuid4().hex[:12]}.sock"  # short: sun_path has 108 bytes
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(2.0)
    yield s, path
    s.close()
    os.unlink(path)


def test_notify_to_a_path_socket(manager):
    sock, path = manager
    n = Notifier({"NOTIFY_SOCKET": path})
    assert n.enabled and n.watchdog_interval_s is None
    assert n.notify("READY=1", "STATUS=phase wait_vehicle")
    assert sock.recv(4096) == b"READY=1\nSTATUS=phase wait_vehicle"
    assert n.notify("WATCHDOG=1") and sock.recv(4096) == b"WATCHDOG=1"
    assert n.sent == 2
    n.close()


def test_notify_to_an_abstract_socket():
    name = f"companion-test-{uuid.uuid4().hex}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(2.0)
    try:
        n = Notifier({"NOTIFY_SOCKET": "@" + name})
        assert n.notify("STOPPING=1")
        assert s.recv(4096) == b"STOPPING=1"
    finally:
        s.close()


def test_no_socket_is_a_no_op():
    n = Notifier({})
    assert not n.enabled and n.watchdog_interval_s is None
    assert n.notify("READY=1") is False and n.sent == 0 and n.errors == 0
    assert not Notifier({"NOTIFY_SOCKET": "vsock:2:1234"}).enabled  # a kind we do not speak


def test_a_vanished_manager_is_counted_not_raised(tmp_path):
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    assert n.notify("READY=1") is False and n.notify("WATCHDOG=1") is False
    assert n.errors == 2


def test_watchdog_interval_honours_watchdog_pid():
    me = str(os.getpid())
    assert watchdog_interval_s({"WATCHDOG_USEC": "4000000"}) == 4.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": me}) == 4.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid() + 1)}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "soon"}) is None
    assert watchdog_interval_s({}) is None
    assert Notifier({"WATCHDOG_USEC": "4000000"}).watchdog_interval_s is None  # no socket, no watchdog


# -- the health gate -------------------------------------------------------------


def test_gate_open_while_ticks_follow_telemetry():
    g = ControlHealth(bound_ms=1000)
    assert g.check(None, 0)  # no telemetry yet
    for k in range(1, 50):
        assert g.check(k * 500, k * 5)  # 500 ms of vehicle time and 5 ticks between checks


def test_gate_closes_when_telemetry_flows_but_ticks_stop():
    g = ControlHealth(bound_ms=1000)
    assert g.check(10_000, 100)
    assert g.check(10_500, 105)
    assert g.check(11_000, 105)  # 500 ms without a tick: within the bound
    assert g.check(11_500, 105)  # 1000 ms: still within
    assert not g.check(12_000, 105)  # 1500 ms: stuck
    assert not g.check(15_000, 105)
    assert g.check(15_100, 106)  # ticks again: open again


def test_gate_stays_open_when_the_vehicle_goes_silent():
    """No telemetry is the vehicle's problem, not a stuck daemon: restarting would not help."""
    g = ControlHealth(bound_ms=1000)
    assert g.check(10_000, 100)
    for _ in range(20):
        assert g.check(10_000, 100)


def test_gate_follows_a_vehicle_reboot():
    g = ControlHealth(bound_ms=1000)
    assert g.check(500_000, 5000)
    assert g.check(200, 5000)  # the clock went back: a new start, not a stall
    assert g.check(1_000, 5000)
    assert not g.check(1_300, 5000)


class _FullQueue:
    """A service manager whose queue is full until ``full`` is cleared: every send fails meanwhile
    (EAGAIN on a real socket, counted by ``Notifier``)."""

    enabled = True
    watchdog_interval_s = None

    def __init__(self) -> None:
        self.full = True
        self.got: list[str] = []

    def notify(self, *assignments: str) -> bool:
        if self.full:
            return False
        self.got.append("\n".join(assignments))
        return True

    def close(self) -> None:
        pass


def test_a_status_the_manager_could_not_take_is_sent_again():
    """The daemon (fake clock, bench vehicle) engages while the manager's queue is full: the phase's
    STATUS is not lost, it goes out once the queue has room (once: not again and again)."""
    from tests.bench import daemon_config, run

    async def scenario(b):
        b.add_vehicle(1, 2.0, 0.0)
        d = b.add_daemon(1, daemon_config())
        d.notifier = n = _FullQueue()
        await b.run_until(lambda: d.phase.value == "encircle", 40, "the daemon to engage")
        await b.run_for(1.0)
        assert n.got == []
        n.full = False
        await b.run_for(2.0)
        assert [m for m in n.got if m.startswith("STATUS=")] == ["STATUS=phase encircle, team 1"]

    run(scenario)
