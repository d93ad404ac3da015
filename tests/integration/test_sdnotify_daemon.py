"""The daemon as a systemd Type=notify service, without systemd: the test holds the notify socket.

A real daemon process against a real sim-vehicle, NOTIFY_SOCKET pointing at an
abstract unix datagram socket bound here, WATCHDOG_USEC = 1 s (pings every
0.5 s).  SIGSTOP freezes the daemon (its event loop with it): the pings must
stop, which is what makes systemd restart a stalled service; SIGCONT: they resume.
"""

import signal
import socket
import uuid
from pathlib import Path

import pytest

from tests.integration.harness import final_stats, free_udp_ports, wait_for
from tests.integration.test_daemon import daemon_config

pytestmark = pytest.mark.timeout(180)


class Manager:
    """Plays systemd's side of the notify protocol: collects every datagram."""

    def __init__(self) -> None:
        self.name = f"companion-test-{uuid.uuid4().hex}"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind("\0" + self.name)
        self.messages: list[str] = []

    def drain(self) -> list[str]:
        """Everything queued now (a unix datagram is queued when sendto returns)."""
        new = []
        self.sock.setblocking(False)
        while True:
            try:
                new.append(self.sock.recv(4096).decode())
            except BlockingIOError:
                break
        self.messages += new
        return new

    def count(self, line: str) -> int:
        self.drain()
        return sum(line in m.split("\n") for m in self.messages)

    def close(self) -> None:
        self.sock.close()


def draining(mgr: Manager, pred):
    """``pred``, polled while reading the notify socket as systemd does all the time: its queue holds
    only ten datagrams (net.unix.max_dgram_qlen), five seconds of WATCHDOG=1 pings."""
    def poll() -> bool:
        mgr.drain()
        return pred()
    return poll


def state(pid: int) -> str:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]


def test_ready_watchdog_pings_stop_when_the_daemon_is_frozen_and_resume(procs, tmp_path):
    mgr = Manager()
    try:
        base = free_udp_ports(2)
        vport, bus_port = base, base + 1
        v = procs.sim_vehicle(1, vport, "--start=2.0,0.0")
        cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{vport}", bus_port)
        d = procs.spawn("companion-1", "-m", "companion", "--sysid", "1", "--config", str(cfg),
                        env={"NOTIFY_SOCKET": "@" + mgr.name, "WATCHDOG_USEC": "1000000"})
        wait_for(lambda: mgr.count("READY=1") == 1, 30, "READY=1", watch=(v, d))
        assert mgr.messages[0].startswith("READY=1\nSTATUS=phase wait_vehicle")
        wait_for(draining(mgr, lambda: "phase climb -> encircle" in d.log()), 40, "the daemon to engage", watch=(v, d))
        wait_for(lambda: mgr.count("STATUS=phase encircle, team 1") >= 1, 5, "STATUS with the phase")
        n = mgr.count("WATCHDOG=1")
        wait_for(lambda: mgr.count("WATCHDOG=1") >= n + 4, 10, "periodic WATCHDOG=1 pings", watch=(v, d))
        assert "watchdog 1 s, pinged every 0.5 s" in d.log()

        # Frozen: not one ping more, over five ping intervals.
        d.popen.send_signal(signal.SIGSTOP)
        wait_for(lambda: state(d.popen.pid) == "T", 5, "the daemon to be stopped")
        mgr.drain()  # what it sent before it froze
        mgr.sock.settimeout(2.5)
        with pytest.raises(socket.timeout):
            mgr.sock.recv(4096)

        # Thawed: the pings come back (the vehicle meanwhile failed over to hold: the daemon hands off).
        n = mgr.count("WATCHDOG=1")
        d.popen.send_signal(signal.SIGCONT)
        wait_for(lambda: mgr.count("WATCHDOG=1") >= n + 2, 10, "the pings to resume", watch=(v, d))

        assert d.stop() == 0
        assert mgr.count("STOPPING=1") == 1
        stats = final_stats(d, "companion")
        assert stats["stats"]["watchdog_pings"] >= 6 and "watchdog_withheld" not in stats["stats"]
    finally:
        mgr.close()


def test_without_notify_socket_nothing_is_sent(procs, tmp_path):
    """The same daemon outside systemd: no notify task, no errors (checked on its own log)."""
    base = free_udp_ports(2)
    v = procs.sim_vehicle(1, base)
    cfg = daemon_config(tmp_path, f"udpin:127.0.0.1:{base}", base + 1)
    d = procs.spawn("companion-1", "-m", "companion", "--sysid", "1", "--config", str(cfg), env={"NOTIFY_SOCKET": ""})
    wait_for(lambda: "phase wait_position -> prestream" in d.log(), 30, "the daemon to see the vehicle", watch=(v, d))
    assert d.stop() == 0
    assert "systemd" not in d.log() and "watchdog_pings" not in d.log()
