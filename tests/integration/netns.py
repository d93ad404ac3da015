"""Several machines on one host: Linux network namespaces on a bridge, with lossy links.

Each namespace is one "machine" (a vehicle and its companion computer): its own
loopback, and one veth, ``eth0`` = 10.77.X.i/24, into a bridge in the root
namespace, which holds 10.77.X.254 (the ground station's address). Nothing but
the bridge joins the machines, so a team that works here works across hosts on
one subnet.

Loss on every link, at both ends of its veth (out of the machine, and from the
bridge into it): netem (loss and delay) where the kernel has ``sch_netem``;
else a classic-BPF classifier that sends a random share of the IPv4 packets to
a zero-length pfifo (loss only: without netem the kernel has no way to delay).
Either way the drops are counted by the root qdisc (``tc -s qdisc``).

Needs root, ``ip`` and ``tc`` (iproute2). Note for Docker hosts: with
``net.bridge.bridge-nf-call-iptables = 1`` bridged packets pass the iptables
FORWARD chain, whose policy Docker sets to DROP; the machines then cannot hear
each other.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field

SUBNET = "10.77"
LOCK_PATH = "/tmp/encircle-netns.lock"  # serializes the choice of a free 10.77.X.0/24 between runs


class Unavailable(Exception):
    """Namespaces (or veths, or a bridge) cannot be created here: the reason, for a skip."""


class NetnsError(RuntimeError):
    pass


def _run(cmd: list[str], check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=20)
    if check and r.returncode != 0:
        raise NetnsError(f"{' '.join(cmd)}: {r.stderr.strip() or r.stdout.strip() or f'exit {r.returncode}'}")
    return r


def ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    return _run(["ip", *(("-n", ns) if ns else ()), *args], check)


def tc(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    return _run(["tc", *(("-n", ns) if ns else ()), *args], check)


@dataclass(frozen=True)
class Machine:
    index: int  # 1..N: its host part on the subnet
    ns: str  # network namespace name
    address: str  # of its eth0
    host_if: str  # the root-namespace end of its veth (a bridge port)

    def exec_prefix(self) -> tuple[str, ...]:
        """Runs a command inside this machine (``ip netns exec`` execs it: same pid)."""
        return ("ip", "netns", "exec", self.ns)


@dataclass
class LinkLoss:
    """What emulates loss on the links: "netem", "bpf" (random drop, no delay), or None."""

    method: str | None
    loss_pct: float
    delay_ms: float  # applied (0 unless netem)
    note: str = ""  # why a weaker method (or none) was used


@dataclass
class QdiscCounts:
    where: str  # "<machine ns>:eth0" (out of the machine) or "<bridge port>" (into it)
    packets: int  # sent
    drops: int


@dataclass
class Lan:
    n: int
    loss_pct: float = 10.0
    delay_ms: float = 3.0
    tag: str = field(default_factory=lambda: f"enc{os.getpid()}")
    machines: list[Machine] = field(default_factory=list)
    octet: int | None = None
    loss: LinkLoss | None = None

    # Names: "enc<pid>-br", "enc<pid>-v<i>" (interface names are <= 15 characters: a pid has
    # <= 7 digits), namespaces "enc<pid>-m<i>". The pid tells a run's leftovers from a live run's.
    @property
    def bridge(self) -> str:
        return f"{self.tag}-br"

    @property
    def host_address(self) -> str:
        return f"{SUBNET}.{self.octet}.254"

    @property
    def broadcast_address(self) -> str:
        return f"{SUBNET}.{self.octet}.255"

    # -- building ---------------------------------------------------------------------

    def up(self) -> None:
        """Create everything; on any failure tear down what was made, then raise."""
        if os.geteuid() != 0:
            raise Unavailable("network namespaces need root")
        for tool in ("ip", "tc"):
            if shutil.which(tool) is None:
                raise Unavailable(f"'{tool}' (iproute2) is not installed")
        try:
            self._build()
        except BaseException:
            self.down()
            raise

    def _build(self) -> None:
        sweep_stale()
        probe = f"{self.tag}-probe"
        r = ip("netns", "add", probe, check=False)
        if r.returncode != 0:
            raise Unavailable(f"ip netns add failed: {r.stderr.strip()}")
        ip("netns", "del", probe)
        try:
            with open(LOCK_PATH, "a") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                self.octet = self._free_octet()
                self._bridge_up()
        except NetnsError as exc:
            raise Unavailable(f"cannot create a bridge: {exc}") from None
        for i in range(1, self.n + 1):
            m = Machine(i, f"{self.tag}-m{i}", f"{SUBNET}.{self.octet}.{i}", f"{self.tag}-v{i}")
            ip("netns", "add", m.ns)
            self.machines.append(m)
            try:
                ip("link", "add", m.host_if, "type", "veth", "peer", "name", "eth0", "netns", m.ns)
            except NetnsError as exc:
                raise Unavailable(f"cannot create a veth pair: {exc}") from None
            ip("link", "set", m.host_if, "master", self.bridge)
            ip("link", "set", m.host_if, "up")
            ip("link", "set", "lo", "up", ns=m.ns)
            ip("addr", "add", f"{m.address}/24", "brd", "+", "dev", "eth0", ns=m.ns)
            ip("link", "set", "eth0", "up", ns=m.ns)
        self.loss = self._add_loss()
        deadline = time.monotonic() + 10.0
        while not all(self._carrier(m) for m in self.machines):
            if time.monotonic() > deadline:
                raise NetnsError("veth links did not come up within 10 s")
            time.sleep(0.02)

    def _free_octet(self) -> int:
        used = ip("-4", "-o", "addr", "show").stdout + ip("-4", "route", "show").stdout
        start = os.getpid() % 250
        for k in range(250):
            x = 1 + (start + k) % 250
            if f"{SUBNET}.{x}." not in used:
                return x
        raise Unavailable(f"no free {SUBNET}.X.0/24 subnet")

    def _bridge_up(self) -> None:
        ip("link", "add", self.bridge, "type", "bridge")
        ip("addr", "add", f"{self.host_address}/24", "brd", "+", "dev", self.bridge)
        ip("link", "set", self.bridge, "up")

    def _carrier(self, m: Machine) -> bool:
        inside = ip("-br", "link", "show", "eth0", ns=m.ns).stdout
        outside = ip("-br", "link", "show", m.host_if).stdout
        return " UP " in f" {inside} " and " UP " in f" {outside} "

    def _ends(self) -> list[tuple[str, str | None]]:
        """Every veth end as (device, namespace): out of each machine, and from the bridge into it."""
        return [e for m in self.machines for e in (("eth0", m.ns), (m.host_if, None))]

    def _add_loss(self) -> LinkLoss:
        """netem if the kernel has it, else the BPF random drop; neither: no loss, and why."""
        if self.loss_pct <= 0:
            return LinkLoss(None, 0.0, 0.0, "no loss asked for")
        dev, ns = self._ends()[0]
        netem = ["netem", "loss", f"{self.loss_pct:g}%", "delay", f"{self.delay_ms:g}ms", f"{self.delay_ms / 3:g}ms"]
        r = tc("qdisc", "add", "dev", dev, "root", *netem, ns=ns, check=False)
        if r.returncode == 0:
            for dev, ns in self._ends()[1:]:
                tc("qdisc", "add", "dev", dev, "root", *netem, ns=ns)
            return LinkLoss("netem", self.loss_pct, self.delay_ms)
        why = f"netem unavailable ({r.stderr.strip()}): random drop by a BPF classifier, no delay"
        try:
            for dev, ns in self._ends():
                self._bpf_drop(dev, ns)
        except NetnsError as exc:
            for dev, ns in self._ends():
                tc("qdisc", "del", "dev", dev, "root", ns=ns, check=False)
            return LinkLoss(None, 0.0, 0.0, f"netem unavailable ({r.stderr.strip()}) and the BPF fallback failed ({exc})")
        return LinkLoss("bpf", self.loss_pct, 0.0, why)

    def _bpf_drop(self, dev: str, ns: str | None) -> None:
        """HTB root: class 1:1 passes (default), class 1:2 ends in a pfifo of length 0 (drops all).

        The filter, classic BPF: A = random u32 (ancillary load SKF_AD_RANDOM); if A > threshold
        return 0 (no match: default class), else return -1 (match: class 1:2). IPv4 only, so ARP
        is never lost.
        """
        threshold = int(self.loss_pct / 100.0 * 2**32)
        skf_ad_random = (1 << 32) - 0x1000 + 56
        prog = f"4,32 0 0 {skf_ad_random},37 1 0 {threshold},6 0 0 {(1 << 32) - 1},6 0 0 0"
        tc("qdisc", "add", "dev", dev, "root", "handle", "1:", "htb", "default", "1", "r2q", "100000", ns=ns)
        tc("class", "add", "dev", dev, "parent", "1:", "classid", "1:1", "htb", "rate", "10gbit", ns=ns)
        tc("class", "add", "dev", dev, "parent", "1:", "classid", "1:2", "htb", "rate", "10gbit", ns=ns)
        tc("qdisc", "add", "dev", dev, "parent", "1:2", "handle", "20:", "pfifo", "limit", "0", ns=ns)
        tc("filter", "add", "dev", dev, "parent", "1:", "protocol", "ip", "prio", "1", "bpf", "bytecode", prog, "classid", "1:2", ns=ns)

    # -- reading ----------------------------------------------------------------------

    def loss_counts(self) -> list[QdiscCounts]:
        """Packets sent and dropped by each veth end's root qdisc."""
        out = []
        for dev, ns in self._ends():
            rows = json.loads(tc("-s", "-j", "qdisc", "show", "dev", dev, ns=ns).stdout or "[]")
            root = next((q for q in rows if q.get("root")), None)
            if root is not None:
                out.append(QdiscCounts(f"{ns}:{dev}" if ns else dev, int(root.get("packets", 0)), int(root.get("drops", 0))))
        return out

    # -- tearing down -----------------------------------------------------------------

    def pids(self) -> list[int]:
        out = []
        for m in self.machines:
            r = ip("netns", "pids", m.ns, check=False)
            out += [int(p) for p in r.stdout.split() if p.isdigit()]
        return out

    def down(self) -> None:
        """Kill what still runs inside, delete links, namespaces and the bridge; wait until they are gone."""
        for pid in self.pids():  # only ours: these namespaces were made by this run
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 10.0
        while self.pids() and time.monotonic() < deadline:
            time.sleep(0.02)
        for m in self.machines:
            ip("link", "del", m.host_if, check=False)  # takes the peer inside with it
            ip("netns", "del", m.ns, check=False)
        ip("link", "del", self.bridge, check=False)
        ip("netns", "del", f"{self.tag}-probe", check=False)
        while self.leftovers() and time.monotonic() < deadline:
            time.sleep(0.02)

    def leftovers(self) -> list[str]:
        """Namespaces and links of this testbed that still exist."""
        return [name for _, name in _names() if name.startswith(self.tag + "-")]


_NAME = re.compile(r"^enc(\d+)-")


def _names() -> list[tuple[str, str]]:
    """("link" | "netns", name) of everything named like a testbed's."""
    links = [line.split(":")[1].strip().split("@")[0] for line in ip("-o", "link", "show", check=False).stdout.splitlines()]
    ns = [line.split()[0] for line in ip("netns", "list", check=False).stdout.splitlines() if line.strip()]
    return [(kind, n) for kind, names in (("link", links), ("netns", ns)) for n in names if _NAME.match(n)]


def sweep_stale() -> None:
    """Delete what runs that no longer exist left behind (a test process killed with SIGKILL)."""
    for kind, name in _names():
        pid = int(_NAME.match(name).group(1))
        if pid == os.getpid() or not os.path.exists(f"/proc/{pid}"):
            ip(kind, "del", name, check=False)
