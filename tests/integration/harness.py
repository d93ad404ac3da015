"""Real processes, real sockets: helpers for the integration tests.

Nothing here sleeps hoping: every wait polls a condition until a deadline.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from companion import autopilots
from companion.link import codec
from companion.link.codec import Codec, CommandAck, Heartbeat, LocalPosition
from companion import processes

REPO = Path(__file__).resolve().parents[2]


PORTS_LOW = 20000  # test ports start here (the well-known ones, 14540+, 14550, 14600+, 14660, lie below)


def ephemeral_range() -> tuple[int, int]:
    """The kernel's ephemeral port range (first, last), where sockets bound to port 0 land (Linux's default if unreadable)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            first, last = (int(v) for v in f.read().split()[:2])
        return first, last
    except (OSError, ValueError):
        return 32768, 60999


def port_window(worker: str | None = None, workers: int | None = None) -> tuple[int, int]:
    """[low, high) of the ports this test process picks from: outside the kernel's ephemeral range
    (/proc/sys/net/ipv4/ip_local_port_range: any socket bound to port 0 anywhere on the host,
    another test's peer or emulator, may take one of those at any moment; ``free_udp_ports`` once
    handed out a port there that a daemon then found taken, "Address already in use"), one slice
    per pytest-xdist worker, so two workers never pick the same block between probing and binding.
    Below the ephemeral range (20000 up to it, at most 32768); where that leaves too little, above it.
    A replacement worker (xdist restarts a crashed one as gw3, gw4, ...) takes a dead one's slice."""
    low, high = PORTS_LOW, 32768
    first, last = ephemeral_range()
    if first >= PORTS_LOW + 4000:
        high = min(high, first)
    elif 65536 - (last + 1) >= 4000:
        low, high = last + 1, 65536
    else:
        raise RuntimeError(f"no room for test ports outside the ephemeral range {first}-{last}")
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0") if worker is None else worker
    workers = max(int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) if workers is None else workers, 1)
    k = (int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0) % workers
    size = (high - low) // workers
    return low + k * size, low + (k + 1) * size


_next_port: int | None = None  # where the next block is looked for: each call moves on past the last


def free_udp_ports(n: int) -> int:
    """The first port of a block of ``n`` consecutive free UDP ports on 127.0.0.1, from this
    process's ``port_window``; successive calls go round the window, so a block a test just used
    (its processes may still be closing) is not handed out again at once."""
    global _next_port
    low, high = port_window()
    if high - low < 4 * n:
        raise RuntimeError(f"the port window {low}-{high} is too small for a block of {n}")
    if _next_port is None:  # the first block: somewhere in the window (a pid's own place)
        base = low + (os.getpid() * 37) % (high - low - n)
    else:
        base = _next_port if low <= _next_port <= high - n else low
    for _ in range(200):
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            _next_port = base + n if base + 2 * n <= high else low
            return base
        except OSError:
            base = base + n + 7 if base + 2 * n + 7 <= high else low
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port block")


def wait_for(pred: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.02, watch: tuple["Proc", ...] = ()) -> None:
    """Poll ``pred`` until true; fail at the deadline, or at once if a watched process exits."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        for p in watch:
            if p.popen.poll() is not None:
                raise AssertionError(f"{p.name} exited ({p.popen.returncode}) while waiting for {what}:\n{p.log()[-3000:]}")
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            raise AssertionError(f"{self.name} did not exit within {timeout_s:g} s of signal {sig}")


class Procs:
    """Spawned processes of one test; all are gone when it ends (fixture teardown)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.all: list[Proc] = []

    def spawn(self, name: str, *args: str, env: dict[str, str] | None = None, wrap: tuple[str, ...] = ()) -> Proc:
        """``python args...``; ``wrap`` goes in front of it (e.g. ``ip netns exec NS``, which
        execs the interpreter: the pid stays the Python process's)."""
        log_path = self.tmp / f"{name}.log"
        p = processes.spawn([*wrap, sys.executable, *args], log_path, env=env, cwd=REPO)
        proc = Proc(name, p, log_path)
        self.all.append(proc)
        return proc

    def sim_vehicle(self, sysid: int, offboard_port: int, *extra: str, speedup: float = 1.0, gcs_port: int | None = None) -> Proc:
        return self.spawn(f"sim-vehicle-{sysid}", "-m", "sim_vehicle", "--sysid", str(sysid),
                          "--offboard", f"127.0.0.1:{offboard_port}",
                          "--gcs", f"127.0.0.1:{gcs_port}" if gcs_port else "off", "--speedup", str(speedup), *extra)

    def cleanup(self) -> None:
        for p in self.all:
            if p.popen.poll() is None:
                p.popen.kill()
                p.popen.wait()


def processes_mentioning(text: str) -> list[int]:
    """Live processes whose command line contains ``text``."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if text in cmd and state != "Z":
                out.append(int(d.name))
    return out


def udp_socket_drops(pid: int) -> dict[int, int]:
    """Datagrams the kernel dropped (receive buffer full) per local UDP port of process ``pid``.

    From /proc/net/udp, matched to the process by socket inode; read it while the process lives.
    """
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out: dict[int, int] = {}
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if f[9] in inodes:
            port = int(f[1].split(":")[1], 16)
            out[port] = out.get(port, 0) + int(f[12])
    return out


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a live process so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children_alive(pids: list[int]) -> list[int]:
    alive = []
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as fh:
                if fh.read().split()[2] != "Z":
                    alive.append(pid)
        except FileNotFoundError:
            pass
    return alive


@dataclass
class _Seen:
    heartbeat: Heartbeat | None = None
    position: LocalPosition | None = None
    positions: list[LocalPosition] = field(default_factory=list)
    arrivals_s: list[float] = field(default_factory=list)  # time.monotonic() of each of positions
    acks: list[CommandAck] = field(default_factory=list)


class Peer:
    """A UDP MAVLink peer run in a thread: the GCS, or a hand-driven offboard client.

    Bound to 127.0.0.1:port, it records what arrives per sysid and can send
    to whoever last talked to it.
    """

    def __init__(self, port: int, sysid: int = 255, compid: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.codec = Codec(sysid, compid)
        self.seen: dict[int, _Seen] = {}
        self.peer: tuple[str, int] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            now = time.monotonic()
            with self._lock:
                self.peer = addr
                for m in self.codec.decode(data):
                    if isinstance(m, Heartbeat) and m.mav_type != codec.M.MAV_TYPE_ONBOARD_CONTROLLER:
                        self.seen.setdefault(m.sysid, _Seen()).heartbeat = m
                    elif isinstance(m, LocalPosition):
                        s = self.seen.setdefault(m.sysid, _Seen())
                        s.position = m
                        s.positions.append(m)
                        s.arrivals_s.append(now)
                    elif isinstance(m, CommandAck):
                        self.seen.setdefault(m.sysid, _Seen()).acks.append(m)

    def get(self, sysid: int) -> _Seen:
        with self._lock:
            return self.seen.setdefault(sysid, _Seen())

    def mode(self, sysid: int) -> str | None:
        hb = self.get(sysid).heartbeat
        return None if hb is None else autopilots.mode_name(hb.autopilot, hb.custom_mode)

    def armed(self, sysid: int) -> bool:
        hb = self.get(sysid).heartbeat
        return bool(hb and hb.armed)

    def send(self, frame: bytes) -> None:
        assert self.peer is not None, "nobody has talked to this peer yet"
        self.sock.sendto(frame, self.peer)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


def stats_in(log: str, tag: str = "companion") -> dict | None:
    """The last one-line JSON of a process's log that it prints at exit ("companion stats {...}" /
    "sim-vehicle stats {...}"), or None."""
    import json

    head = tag + " stats "
    lines = [line for line in log.splitlines() if line.startswith(head)]
    return json.loads(lines[-1][len(head):]) if lines else None


def final_stats(proc: "Proc", tag: str) -> dict:
    """The stats ``proc`` printed at exit (``stats_in``); fails the test when it printed none."""
    stats = stats_in(proc.log(), tag)
    if stats is None:
        raise AssertionError(f"{proc.name} printed no final stats:\n{proc.log()[-2000:]}")
    return stats
