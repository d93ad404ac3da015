"""The two helper processes of ``test_fuzz.py``: a relay on every vehicle link, and the fuzzer.

    python -m tests.integration.fuzzer relay --sysids 1,2,3 --daemon-ports D1,D2,D3 --relay-ports R1,R2,R3
        --gcs-relay G:T --inject-port I
    python -m tests.integration.fuzzer fuzz --sysids 1,2,3 --daemon-ports D1,D2,D3 --inject-port I --bus-port B
        [--count N] [--rate R] [--flood-size K] [--flood-every-s S] [--seed S]

Relay (a router on the vehicle links).  Emulator N sends its offboard link to relay port R_N
(``--offboard``); the relay passes it on to daemon N's ``udpin`` port D_N from that same
socket, and the daemon's replies back.  The daemon pins the relay as its flight controller,
so what the relay sends is decoded as if the flight controller (or a router on that link)
had sent it; from any other socket it is dropped unread (``rx_other_peer``).  The fuzzer
hands the relay what to inject on its inject port I.  The emulators' GCS streams go to G
and on to the test's GCS at T; their source addresses are the emulators' GCS-side sockets.
The relay does nothing else, so the vehicles' setpoints never wait for the fuzzer.

Fuzzer.  Plans every datagram first (``tests.fuzz_frames``), then on SIGUSR1 asks the relay
for the emulators' addresses and sends: ``--rate`` datagrams per second spread over the
daemons' vehicle links (through the relay) and ports (directly: dropped unread), the team
bus, the emulators' offboard and GCS sockets, plus replays of genuine traffic; and every
``--flood-every-s`` a burst of ``--flood-size`` as fast as the socket takes them.  When
``--count`` are out it prints ``fuzz stats {json}`` and ``fuzz done``, and idles until SIGTERM.
"""

from __future__ import annotations

import argparse
import gc
import json
import random
import selectors
import signal
import socket
import sys
import time
from collections import Counter, defaultdict

from tests.fuzz_frames import HostileFrames

LOCAL = "127.0.0.1"
BROADCAST = "127.255.255.255"
DRAIN_MAX = 64  # datagrams read from one socket per loop turn
SEND_BATCH = 48  # paced datagrams per loop turn at most
FLOOD_CHUNK = 200  # flood datagrams per loop turn
# Inject protocol (fuzzer -> relay): one datagram, first byte the kind, second the vehicle.
INJECT, REPLAY, ADDRESSES = 1, 2, 3  # payload follows | replay vehicle byte 2's latest position | reply with the addresses


def _udp(bind: tuple[str, int] | None = None, broadcast: bool = False, reuse: bool = False) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if reuse:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    if broadcast:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
    s.bind(bind or (LOCAL, 0))
    s.setblocking(False)
    return s


def _send(sock: socket.socket, data: bytes, addr, errors: Counter) -> bool:
    try:
        sock.sendto(data, addr)
        return True
    except BlockingIOError:
        errors["send_buffer_full"] += 1
    except OSError as exc:
        errors[f"send_errno_{exc.errno}"] += 1
    return False


def _is_position(data: bytes) -> bool:
    return len(data) > 10 and data[0] == 0xFD and data[7:10] == b"\x20\x00\x00"  # MAVLink 2 LOCAL_POSITION_NED


class Relay:
    def __init__(self, a: argparse.Namespace) -> None:
        self.sysids = [int(x) for x in a.sysids.split(",")]
        self.daemon = {s: (LOCAL, int(p)) for s, p in zip(self.sysids, a.daemon_ports.split(","))}
        self.relay = {s: _udp((LOCAL, int(p))) for s, p in zip(self.sysids, a.relay_ports.split(","))}
        g, t = (int(x) for x in a.gcs_relay.split(":"))
        self.gcs_in, self.gcs_out = _udp((LOCAL, g)), (LOCAL, t)
        self.inject = _udp((LOCAL, a.inject_port))
        self.emu_offboard: dict[int, tuple[str, int]] = {}
        self.emu_gcs: dict[int, tuple[str, int]] = {}
        self.last_position: dict[int, bytes] = {}
        self.last_inject = -1.0
        self.counts: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self.stop = False
        self.sel = selectors.DefaultSelector()
        for s, sock in self.relay.items():
            self.sel.register(sock, selectors.EVENT_READ, s)
        self.sel.register(self.gcs_in, selectors.EVENT_READ, "gcs")
        self.sel.register(self.inject, selectors.EVENT_READ, "inject")

    def _drain(self, sock: socket.socket, what) -> None:
        for _ in range(DRAIN_MAX):
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            if what == "gcs":
                if len(data) > 5 and data[0] == 0xFD:
                    self.emu_gcs[data[5]] = addr
                _send(sock, data, self.gcs_out, self.errors)
            elif what == "inject":
                self._injected(data, addr)
            elif addr == self.daemon[what]:  # the daemon's setpoints, commands, heartbeats: to its vehicle
                if what in self.emu_offboard:
                    _send(sock, data, self.emu_offboard[what], self.errors)
                    self.counts["to_vehicle"] += 1
            else:  # the vehicle's stream: to its daemon
                self.emu_offboard[what] = addr
                if _is_position(data):
                    self.last_position[what] = data
                _send(sock, data, self.daemon[what], self.errors)
                self.counts["to_daemon"] += 1

    def _injected(self, data: bytes, addr) -> None:
        kind, s = data[0], data[1]
        self.last_inject = time.monotonic()
        if kind == ADDRESSES:
            self.counts["fuzz_queries"] += 1
            known = {str(v): {"offboard": self.emu_offboard[v][1], "gcs": self.emu_gcs[v][1]}
                     for v in self.sysids if v in self.emu_offboard and v in self.emu_gcs}
            _send(self.inject, json.dumps(known).encode(), addr, self.errors)
            return
        if s not in self.relay:
            self.counts["inject_unknown_vehicle"] += 1
            return
        payload = data[2:] if kind == INJECT else self.last_position.get(data[2])
        if payload is None:
            self.counts["replay_missing"] += 1
        elif _send(self.relay[s], payload, self.daemon[s], self.errors):
            self.counts["injected"] += 1

    def run(self) -> None:
        signal.signal(signal.SIGTERM, lambda *_: setattr(self, "stop", True))
        print("relay ready", flush=True)
        last, max_gap = time.monotonic(), 0.0  # between turns while the fuzz injects (every ~1 ms): a stall of the relay
        while not self.stop:
            events = self.sel.select(0.2)
            for key, _ in events:
                self._drain(key.fileobj, key.data)
            now = time.monotonic()
            if events and now - self.last_inject < 0.5:
                max_gap = max(max_gap, now - last)
            last = now
        print("relay stats " + json.dumps({"counts": dict(self.counts), "errors": dict(self.errors),
                                           "max_turn_gap_ms": round(max_gap * 1000, 1)}), flush=True)


def _key(target: str, sysid: int) -> str:
    """How the stats name a target: per vehicle, but one team bus."""
    return target if target == "team_bus" else f"{target}:{sysid}"


class Fuzzer:
    def __init__(self, a: argparse.Namespace) -> None:
        self.a = a
        self.sysids = [int(x) for x in a.sysids.split(",")]
        self.daemon = {s: (LOCAL, int(p)) for s, p in zip(self.sysids, a.daemon_ports.split(","))}
        self.relay_inject = (LOCAL, a.inject_port)
        self.bus_port = a.bus_port
        self.bus_rx = _udp(("0.0.0.0", a.bus_port), reuse=True)  # genuine shares, for replays
        self.bus_tx = _udp(broadcast=True)
        self.tx = _udp()  # to the relay, the daemons' ports (a stranger there) and the emulators
        self.emu: dict[str, dict[int, tuple[str, int]]] = {"emulator_offboard": {}, "emulator_gcs": {}}
        self.last_share: bytes | None = None
        self.gen = HostileFrames(a.seed, tuple(self.sysids))
        self.rng = random.Random(a.seed + 1)
        self.sent: dict[str, Counter[str]] = defaultdict(Counter)
        self.total = 0
        self.errors: Counter[str] = Counter()
        self.go = False
        self.stop = False

    def plan(self, paced: int, floods: int) -> None:
        """The paced datagrams (target, sysid, category, bytes) and the floods, all made up front."""
        self.paced, self.floods = [], []
        for _ in range(paced):
            r, s = self.rng.random(), self.rng.choice(self.sysids)
            if r < 0.36:
                h = self.gen.vehicle_link(s)
                self.paced.append(("vehicle_link", s, h.category, bytes([INJECT, s]) + h.data))
            elif r < 0.42:
                h = self.gen.vehicle_link(s)
                self.paced.append(("vehicle_port_stranger", s, h.category, h.data))
            elif r < 0.46:  # genuine traffic: duplicated (out of order), or another vehicle's
                other = self.rng.choice(self.sysids)
                self.paced.append(("vehicle_link", s, "replay" if other == s else "cross_vehicle", bytes([REPLAY, s, other])))
            elif r < 0.68:
                h = self.gen.team_bus()
                self.paced.append(("team_bus", 0, h.category, h.data))
            elif r < 0.72:
                self.paced.append(("team_bus", 0, "replay", None))
            else:
                h = self.gen.emulator(s)
                self.paced.append(("emulator_offboard" if r < 0.86 else "emulator_gcs", s, h.category, h.data))
        for k in range(floods):  # in turn: a daemon's vehicle link, the team bus, an emulator
            s, kind = self.sysids[(k // 3) % len(self.sysids)], ("vehicle", "bus", "emulator")[k % 3]
            target = {"vehicle": "vehicle_link", "bus": "team_bus", "emulator": "emulator_offboard"}[kind]
            frames = self.gen.flood(kind, s, self.a.flood_size)
            self.floods.append((target, s, [bytes([INJECT, s]) + f for f in frames] if kind == "vehicle" else frames))

    def _route(self, target: str, s: int) -> tuple[socket.socket, tuple[str, int] | None]:
        if target == "vehicle_link":
            return self.tx, self.relay_inject
        if target == "vehicle_port_stranger":
            return self.tx, self.daemon[s]
        if target == "team_bus":
            return self.bus_tx, (BROADCAST, self.bus_port)
        return self.tx, self.emu[target].get(s)

    def _send_planned(self, target: str, s: int, category: str, data: bytes | None) -> None:
        if target == "team_bus" and category == "replay":
            data = self.last_share
        sock, addr = self._route(target, s)
        if data is not None and addr is not None and _send(sock, data, addr, self.errors):
            self.sent[_key(target, s)][category] += 1
            self.total += 1

    def _drain(self) -> None:
        for sock in (self.bus_rx, self.bus_tx, self.tx):  # shares to replay; replies (ACKs) to the fuzz: dropped
            for _ in range(DRAIN_MAX):
                try:
                    data, addr = sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                if sock is self.bus_rx and addr[1] == self.bus_port:  # a daemon's share (ours come from elsewhere)
                    self.last_share = data
                elif sock is self.tx and addr == self.relay_inject and data[:1] == b"{":
                    for s, ports in json.loads(data).items():
                        self.emu["emulator_offboard"][int(s)] = (LOCAL, ports["offboard"])
                        self.emu["emulator_gcs"][int(s)] = (LOCAL, ports["gcs"])

    def run(self) -> None:
        signal.signal(signal.SIGUSR1, lambda *_: setattr(self, "go", True))
        signal.signal(signal.SIGTERM, lambda *_: setattr(self, "stop", True))
        a = self.a
        n_floods = int(a.count / (a.rate + a.flood_size / a.flood_every_s) / a.flood_every_s)
        self.plan(a.count - n_floods * a.flood_size + 1000, n_floods)  # a margin for replays not sent
        gc.freeze()  # the plan lives to the end: no collector pass over it in the loop
        print(f"fuzzer ready: {len(self.paced)} paced datagrams and {n_floods} floods of {a.flood_size} planned", flush=True)
        while not self.stop and not self.go:
            time.sleep(0.02)
        while not self.stop and len(self.emu["emulator_gcs"]) < len(self.sysids):  # where the emulators are
            _send(self.tx, bytes([ADDRESSES, 0]), self.relay_inject, self.errors)
            time.sleep(0.05)
            self._drain()
        t0 = time.monotonic()
        print(f"fuzz started: {a.count} datagrams, {a.rate:g}/s paced, floods of {a.flood_size} every {a.flood_every_s:g} s", flush=True)
        i = fl = flood_n = 0
        flood_s = 0.0  # time spent sending floods: their rate is the socket's
        flood: list[bytes] = []
        last, max_gap = t0, 0.0
        while not self.stop and self.total < a.count and (i < len(self.paced) or flood or fl < len(self.floods)):
            time.sleep(0.0005)
            self._drain()
            now = time.monotonic()
            max_gap, last = max(max_gap, now - last), now
            for _ in range(max(min(int(a.rate * (now - t0)) - i, SEND_BATCH), 0)):  # behind: catch up a batch a turn
                if i < len(self.paced):
                    self._send_planned(*self.paced[i])
                    i += 1
            if not flood and fl < len(self.floods) and now - t0 >= (fl + 1) * a.flood_every_s:
                target, s, flood = self.floods[fl]
                fl += 1
                sock, addr = self._route(target, s)
            if flood:  # as fast as the socket takes them, in chunks
                chunk, flood = flood[:FLOOD_CHUNK], flood[FLOOD_CHUNK:]
                n, c0 = 0, time.perf_counter()
                for data in chunk:
                    if not _send(sock, data, addr, self.errors):
                        flood = []  # the socket takes no more: that is the flood's rate
                        break
                    n += 1
                flood_n, flood_s = flood_n + n, flood_s + time.perf_counter() - c0
                self.sent[_key(target, s)]["flood"] += n
                self.total += n
        dt = time.monotonic() - t0
        stats = {"total": self.total, "duration_s": round(dt, 2), "rate_per_s": round(self.total / dt), "max_loop_gap_ms": round(max_gap * 1000, 1),
                 "flood_rate_per_s": round(flood_n / flood_s) if flood_s else None,
                 "sent": {k: dict(v) for k, v in sorted(self.sent.items())}, "errors": dict(self.errors),
                 "emulator_ports": {s: {"offboard": self.emu["emulator_offboard"][s][1], "gcs": self.emu["emulator_gcs"][s][1]} for s in self.sysids}}
        print("fuzz stats " + json.dumps(stats), flush=True)
        print("fuzz done", flush=True)
        while not self.stop:
            time.sleep(0.05)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fuzzer")
    p.add_argument("role", choices=("relay", "fuzz"))
    p.add_argument("--sysids", required=True)
    p.add_argument("--daemon-ports", required=True)
    p.add_argument("--relay-ports")
    p.add_argument("--gcs-relay", help="LISTEN_PORT:FORWARD_PORT")
    p.add_argument("--inject-port", type=int, required=True)
    p.add_argument("--bus-port", type=int)
    p.add_argument("--count", type=int, default=100_000)
    p.add_argument("--rate", type=float, default=2500.0)
    p.add_argument("--flood-size", type=int, default=1000)
    p.add_argument("--flood-every-s", type=float, default=1.5)
    p.add_argument("--seed", type=int, default=4)
    a = p.parse_args(argv)
    (Relay(a) if a.role == "relay" else Fuzzer(a)).run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
