"""A fake-clock bench: daemons, emulated vehicles and a team bus in one process, on one clock.

The daemons are the real ``companion.daemon.Daemon`` (session, control loop, engagement, the
periodic tasks), the vehicles the real ``sim_vehicle.server.SimVehicleServer`` (its autopilot
personality, its plant, its MAVLink handling), the bytes real MAVLink 2 frames.  Only the
sockets and the wall clock are replaced: each daemon's vehicle link is a pipe into its
emulator's datagram handling and back, the team bus a pipe into every daemon's bus intake, and
all of them wait on one ``FakeClock`` that the bench advances a physics step at a time.  So a
minute of engagement runs in a fraction of a second of CPU, deterministically, and a policy test
needs no process, no port and no real time.  What only real processes show (a signal, a socket,
the OS scheduler) stays in tests/integration.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import math
from dataclasses import dataclass, field, replace

from companion.clock import FakeClock
from companion.config import CompanionConfig, load_companion
from companion.control.model import HorizontalState
from companion.daemon import Daemon
from companion.engagement import EncircleMission
from companion.link.codec import Codec, Command, Heartbeat, LocalPosition, PositionTarget
from companion.link.impair import Impairer, LinkFaults
from sim_vehicle.server import Endpoints, SimVehicleServer, SimVehicleSettings
from companion.config import load_model
from tests.conftest import CONFIGS

PHYSICS_DT_S = 0.01
QBALL = load_model(CONFIGS / "qball.yaml")
CFG = load_companion(CONFIGS / "companion.yaml")


def daemon_config(**vehicle) -> CompanionConfig:
    """The shipped daemon config with ``vehicle:`` keys changed (faster retries for tests, a policy...)."""
    return replace(CFG, vehicle=replace(CFG.vehicle, **vehicle))


class _Pipe:
    """Stands in for a datagram transport / the daemon's vehicle link: delivers what is sent, records it."""

    def __init__(self, bench: "Bench", deliver, record: list | None = None) -> None:
        self.bench, self.deliver, self.record = bench, deliver, record
        self.up = True  # False: the far end is gone (a killed process): datagrams vanish
        self.rx_other_peer = 0
        self.connected = True

    # the daemon's Link API
    async def open(self) -> None:
        pass

    def send(self, data: bytes) -> bool:
        if self.record is not None:
            self.record.append((self.bench.clock.now(), data))
        if self.up:
            self.deliver(data)
        return True

    def pin_peer(self) -> None:
        pass

    # the emulator's transport API
    def sendto(self, data: bytes, addr=None) -> None:
        self.send(data)

    def close(self) -> None:
        self.up = False


class _Bus:
    """The team bus: what one daemon broadcasts every daemon receives (its own echo too, as on UDP)."""

    def __init__(self, bench: "Bench", owner: int) -> None:
        self.bench, self.owner = bench, owner
        self.up = True

    async def open(self) -> None:
        pass

    def send(self, data: bytes) -> None:
        if not self.up:
            return
        for s, d in list(self.bench.daemons.items()):
            if self.bench.alive(s):
                d._on_bus_data(data, False)

    def fault_counts(self) -> dict:
        return {}

    def close(self) -> None:
        self.up = False


@dataclass
class _Timer:
    callback: object
    args: tuple
    cancelled: bool = False

    def cancel(self) -> None:
        self.cancelled = True


@dataclass
class Sent:
    """What one daemon sent its vehicle, decoded, with the bench clock's time."""

    frames: list[tuple[float, bytes]] = field(default_factory=list)

    def messages(self) -> list[tuple[float, object]]:
        rx, out = Codec(255, 190), []
        for t, data in self.frames:
            out.extend((t, m) for m in rx.decode(data))
        return out

    def setpoints(self) -> list[tuple[float, PositionTarget]]:
        return [(t, m) for t, m in self.messages() if isinstance(m, PositionTarget)]

    def commands(self, command: int | None = None) -> list[tuple[float, Command]]:
        return [(t, m) for t, m in self.messages() if isinstance(m, Command) and (command is None or m.command == command)]


class StandIn:
    """A hand-played flight controller (no emulator): a 1 Hz HEARTBEAT of ``autopilot`` (an id, or a
    callable giving it now), 20 Hz LOCAL_POSITION_NED when ``positions`` (from ``positions_after_s``
    after the first SET_MESSAGE_INTERVAL when that is given), COMMAND_ACKs only with ``ack``;
    everything the daemon sends is in the bench's ``sent``."""

    def __init__(self, bench: "Bench", sysid: int, autopilot, positions: bool, position: tuple[float, float],
                 ack: bool, positions_after_s: float | None) -> None:
        self.bench, self.sysid, self.autopilot = bench, sysid, autopilot
        self.positions, self.position, self.ack, self.positions_after_s = positions, position, ack, positions_after_s
        self.codec = Codec(sysid, 1)
        self.t_s = 0.0
        self._next_hb = self._next_pos = 0.0
        self.positions_from: float | None = 0.0 if positions_after_s is None else None

    def advance(self, t_s: float) -> None:
        from companion.link.codec import M

        self.t_s = t_s
        if t_s >= self._next_hb:
            self._next_hb += 1.0
            ap = self.autopilot() if callable(self.autopilot) else self.autopilot
            self.bench._to_daemon(self.sysid, self.codec.heartbeat(M.MAV_TYPE_QUADROTOR, ap, 1, 0, M.MAV_STATE_STANDBY))
        if self.positions and self.positions_from is not None and t_s >= self.positions_from and t_s >= self._next_pos:
            self._next_pos = t_s + 0.05
            self.bench._to_daemon(self.sysid, self.codec.local_position(int(t_s * 1000), *self.position, 0.0, 0.0, 0.0, 0.0))

    def _datagram(self, name: str, data: bytes, addr) -> None:
        from companion.link.codec import M

        for m in Codec(255, 190).decode(data):
            if isinstance(m, Command):
                if self.ack:
                    self.bench._to_daemon(self.sysid, self.codec.command_ack(m.command, M.MAV_RESULT_ACCEPTED, self.sysid, 191))
                if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and self.positions_from is None:
                    self.positions_from = self.t_s + self.positions_after_s


class Bench:
    def __init__(self) -> None:
        self.clock = FakeClock()
        self.vehicles: dict[int, SimVehicleServer] = {}
        self.daemons: dict[int, Daemon] = {}
        self.tasks: dict[int, asyncio.Task] = {}
        self.sent: dict[int, Sent] = {}
        self._telemetry: dict[int, list[LocalPosition]] = {}
        self._heartbeats: dict[int, Heartbeat] = {}
        self._gcs_frames: dict[int, list[bytes]] = {}  # GCS datagrams not decoded yet (see telemetry)
        self._gcs_codec = Codec(255, 190)
        self._downlink_up: dict[int, bool] = {}
        self._timers: list = []  # (due bench time, seq, _Timer): the impaired links' deliveries
        self._timer_seq = itertools.count()
        # The smallest 3D distance between two vehicles of which at least one is flown by a daemon
        # and both are off the ground, over every physics step: (metres, bench time, pair).
        self.closest: tuple[float, float, tuple[int, int]] = (math.inf, 0.0, (0, 0))

    # -- vehicles -----------------------------------------------------------------

    def add_vehicle(self, sysid: int, north_m: float = 2.0, east_m: float = 0.0, autopilot: str = "px4", plant: str = "qball",
                    link: LinkFaults | None = None, **settings) -> SimVehicleServer:
        """An emulated vehicle; ``link``: faults on its offboard link both ways (on the bench clock)."""
        st = SimVehicleSettings(autopilot=autopilot, plant=plant, **settings)
        v = SimVehicleServer(sysid, QBALL, HorizontalState(north_m, east_m, 0.0, 0.0), Endpoints(("bench", 0), None), st)
        v._transports = {"offboard": _Pipe(self, lambda data, s=sysid: self._to_daemon(s, data)),
                         "gcs": _Pipe(self, lambda data, s=sysid: self._to_gcs(s, data))}
        if link is not None:  # the emulator's own impairers, scheduled on the bench clock
            v.uplink = Impairer(link, lambda data, addr: v._process("offboard", data, addr), clock=lambda: v.t_s,
                                schedule=self.call_later, stream=f"uplink/{sysid}")
            v.downlink = Impairer(link, lambda data, addr: v._sendto("offboard", data, addr), clock=lambda: v.t_s,
                                  schedule=self.call_later, stream=f"downlink/{sysid}")
        v._remotes["gcs"] = ("bench", 0)
        v.t_s = 0.0
        self.vehicles[sysid] = v
        self._downlink_up[sysid] = True
        self._telemetry[sysid] = []
        self._gcs_frames[sysid] = []
        return v

    def add_stand_in(self, sysid: int, autopilot, positions: bool = True, position: tuple[float, float] = (0.0, 0.0),
                     ack: bool = False, positions_after_s: float | None = None) -> StandIn:
        fc = StandIn(self, sysid, autopilot, positions, position, ack, positions_after_s)
        self.vehicles[sysid] = fc
        self._downlink_up[sysid] = True
        return fc

    def _to_daemon(self, sysid: int, data: bytes) -> None:
        d = self.daemons.get(sysid)
        if d is not None and self.alive(sysid) and self._downlink_up[sysid]:
            d._on_vehicle_data(data, False)

    def _to_gcs(self, sysid: int, data: bytes) -> None:
        self._gcs_frames[sysid].append(data)

    @property
    def telemetry(self) -> dict[int, list[LocalPosition]]:
        """The truth each vehicle reported (its GCS stream), decoded when asked for: few tests read it,
        and decoding every vehicle's 50 Hz stream as it came was a tenth of a bench run's CPU.  A
        datagram decodes alike at any time (the codec's parser is reset after each; no signing)."""
        for sysid, frames in self._gcs_frames.items():
            for data in frames:
                for m in self._gcs_codec.decode(data):
                    if isinstance(m, LocalPosition):
                        self._telemetry[sysid].append(m)
                    elif isinstance(m, Heartbeat):
                        self._heartbeats[sysid] = m
            frames.clear()
        return self._telemetry

    @property
    def heartbeats(self) -> dict[int, Heartbeat]:
        """The last HEARTBEAT each vehicle sent on its GCS stream."""
        self.telemetry  # noqa: B018 (decodes what came)
        return self._heartbeats

    def position_at(self, sysid: int, time_boot_ms: int) -> LocalPosition:
        """What the vehicle reported (its GCS stream: the truth) at ``time_boot_ms`` of its clock."""
        return min(self.telemetry[sysid], key=lambda p: abs(p.time_boot_ms - time_boot_ms))

    def blackout(self, sysid: int, on: bool) -> None:
        """The vehicle's downlink goes dark (on) or comes back: the daemon hears nothing from it meanwhile."""
        self._downlink_up[sysid] = not on

    def kill_vehicle(self, sysid: int) -> None:
        """The vehicle is gone: no more physics, no more messages."""
        self.vehicles.pop(sysid)

    def mode(self, sysid: int) -> str:
        v = self.vehicles[sysid]
        return v.autopilot.mode_name(v.autopilot.custom_mode)

    def gcs_command(self, sysid: int, command: int, *params: float) -> None:
        """A ground station (or the pilot's RC switch) asks the vehicle for something, on its GCS link."""
        v = self.vehicles[sysid]
        v._process("gcs", self._gcs_codec.command_long(sysid, 1, command, *params), None)

    # -- daemons ---------------------------------------------------------------------

    def add_daemon(self, sysid: int, cfg: CompanionConfig | None = None, mission=None, join_team: bool = True) -> Daemon:
        d = Daemon(sysid, cfg or CFG, join_team=join_team, mission=mission or EncircleMission(load_in_thread=False), clock=self.clock)
        self.sent[sysid] = Sent()
        d.link = _Pipe(self, lambda data, s=sysid: self._to_vehicle(s, data), self.sent[sysid].frames)
        d.bus = _Bus(self, sysid) if join_team else None
        d.gcs.link = _Pipe(self, lambda data: None)  # no ground station unless a test puts one there
        self.daemons[sysid] = d
        self.tasks[sysid] = asyncio.ensure_future(d.run())
        return d

    def _to_vehicle(self, sysid: int, data: bytes) -> None:
        v = self.vehicles.get(sysid)
        if v is not None:
            v._datagram("offboard", data, None)

    def alive(self, sysid: int) -> bool:
        t = self.tasks.get(sysid)
        return t is not None and not t.done()

    def kill_daemon(self, sysid: int) -> None:
        """As SIGKILL: the daemon is gone at once, with no hand-over."""
        self.tasks[sysid].cancel()
        self.daemons[sysid].link.up = False

    async def stop_daemon(self, sysid: int, timeout_s: float = 10.0) -> None:
        """As SIGTERM: a graceful stop, flown until the daemon has exited."""
        self.daemons[sysid].request_stop()
        await self.run_until(lambda: not self.alive(sysid), timeout_s, f"daemon {sysid} to exit")
        exc = self.tasks[sysid].exception()
        if exc is not None:
            raise exc

    # -- time ---------------------------------------------------------------------------

    async def _settle(self) -> None:
        for _ in range(6):
            await asyncio.sleep(0)

    def call_later(self, delay_s: float, callback, *args) -> "_Timer":
        """``loop.call_later`` on the bench clock (a delivery is due at the first step that reaches it)."""
        timer = _Timer(callback, args)
        heapq.heappush(self._timers, (self.clock.now() + delay_s, next(self._timer_seq), timer))
        return timer

    def _fire_timers(self) -> None:
        while self._timers and self._timers[0][0] <= self.clock.now() + 1e-9:
            _, _, timer = heapq.heappop(self._timers)
            if not timer.cancelled:
                timer.callback(*timer.args)

    async def step(self) -> None:
        """One physics step of every vehicle, and the clock with them."""
        for v in list(self.vehicles.values()):
            v.advance(v.t_s + PHYSICS_DT_S)
        self.clock.advance(PHYSICS_DT_S)
        self._fire_timers()
        self._track_closest()
        await self._settle()

    def _track_closest(self) -> None:
        flown = [(s, v.vehicle) for s, v in self.vehicles.items() if not isinstance(v, StandIn)]  # a stand-in does not fly
        up = [(s, (st.north_m, st.east_m, a.down_m)) for s, a in flown if a.down_m < -0.3 for st in (a.state,)]
        for i, (s1, a) in enumerate(up):
            for s2, b in up[i + 1:]:
                d = math.dist(a, b)
                if d < self.closest[0]:
                    self.closest = (d, self.clock.now(), (s1, s2))

    async def run_for(self, seconds: float) -> None:
        for _ in range(int(round(seconds / PHYSICS_DT_S))):
            await self.step()

    async def run_until(self, pred, timeout_s: float, what: str) -> float:
        """Fly until ``pred()`` (checked every step); the bench time it took; fails at the deadline."""
        t0 = self.clock.now()
        while not pred():
            if self.clock.now() - t0 > timeout_s:
                raise AssertionError(f"timed out after {timeout_s:g} s of bench time waiting for {what}")
            for s, t in self.tasks.items():
                if t.done() and not t.cancelled() and t.exception() is not None:
                    raise AssertionError(f"daemon {s} failed") from t.exception()
            await self.step()
        return self.clock.now() - t0

    async def close(self) -> None:
        for t in self.tasks.values():
            t.cancel()
        await asyncio.gather(*self.tasks.values(), return_exceptions=True)


def run(scenario) -> None:
    """Run an async bench scenario ``scenario(bench)`` to its end, then tear the bench down."""

    async def main() -> None:
        bench = Bench()
        try:
            await scenario(bench)
        finally:
            await bench.close()

    asyncio.run(main())


def angle_of(v: SimVehicleServer) -> float:
    st = v.vehicle.state
    return math.atan2(st.east_m, st.north_m)
