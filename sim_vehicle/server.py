"""The emulated vehicle on the wire: a PX4- or ArduCopter-like MAVLink 2 endpoint over UDP.

Like PX4 SITL instance N-1 it sends its offboard link to 127.0.0.1:(14540+N-1)
and answers whoever talks to it; it also streams to a ground-station
endpoint (default 127.0.0.1:14550) so a GCS or a test can watch.

Everything runs on the emulator's clock, which advances ``speedup`` times
faster than wall time: physics at ``physics_rate_hz``, LOCAL_POSITION_NED
at ``position_rate_hz``, HEARTBEAT and SYS_STATUS at ``heartbeat_rate_hz``,
all of emulator time.  ``time_boot_ms`` is that clock.

Its local NED frame is anchored at ``origin`` (GPS_GLOBAL_ORIGIN and
HOME_POSITION, on request), so vehicles of one swarm can have different EKF
origins, as GPS vehicles do.  The personality (``autopilot``: px4 or
ardupilot, see ``sim_vehicle.autopilot``) decides what the wire says and
accepts; the ArduPilot one streams nothing but HEARTBEAT until asked.

Estimate and truth (``plant``, see ``sim_vehicle.dynamics``):

* ``qball`` (default): there is no estimator; both links carry the true state.
* ``cascaded``: the autopilot flies on an estimate that wanders from the truth
  (``sim_vehicle.cascaded``). The **offboard link**'s LOCAL_POSITION_NED
  carries the *estimate*, as a real EKF would send it to a companion; the
  **GCS link** carries the *true* state, so a judge listening there
  (``companion swarm``, the tests) sees where the vehicle really is. The
  autopilot's own decisions (the hold position it captures, RTL's "over the
  origin") use the estimate too. Altitude is the same on both links.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import json
import logging
import math
import mmap
import os
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Annotated, Callable, Literal

import numpy as np

from companion.control.model import HorizontalState, VehicleModel
from companion.bounds import Range
from companion.geo import GeoPoint
from companion.link import codec
from companion.link.codec import M, Codec, Command, Heartbeat, PositionTarget, Timesync
from companion.link.impair import Impairer, VehicleLinkFaults
from sim_vehicle.autopilot import ArduCopterRules, OffboardRules, Target3D, make_autopilot
from sim_vehicle.cascaded import CascadedSettings
from sim_vehicle.dynamics import AltitudeModel, Disturbance, EmulatedVehicle

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class SimVehicleSettings:
    """How the emulated vehicle behaves: the one definition (``sim_vehicle.config`` loads it from
    ``sim_vehicle:`` in YAML, with the file-only keys beside it)."""

    physics_rate_hz: Annotated[float, Range(ge=1.0, le=10000.0)] = 100.0
    position_rate_hz: Annotated[float, Range(ge=0.1, le=1000.0)] = 50.0
    heartbeat_rate_hz: Annotated[float, Range(ge=0.1, le=100.0)] = 1.0
    altitude: AltitudeModel = field(default_factory=AltitudeModel)
    disturbance: Disturbance = field(default_factory=Disturbance)
    offboard: OffboardRules = field(default_factory=OffboardRules)
    autopilot: Literal["px4", "ardupilot"] = "px4"
    ardupilot: ArduCopterRules = field(default_factory=ArduCopterRules)
    origin: GeoPoint = field(default_factory=GeoPoint)  # of the local frame (EKF origin)
    faults: VehicleLinkFaults = field(default_factory=VehicleLinkFaults)  # offboard link only, emulator time
    # cascaded: a PX4/ArduCopter-like position controller on a noisy estimate (like the real
    # stacks: the default); qball: the paper's Qball-X4 model (sim_vehicle.dynamics)
    plant: Literal["qball", "cascaded"] = "cascaded"
    cascaded: CascadedSettings = field(default_factory=CascadedSettings)  # with plant: cascaded


class WorldClock:
    """Emulators of one swarm share one clock: nobody runs ahead of the slowest.

    A small file, mapped by every emulator, holds per sysid (t_s, wall_update).
    An emulator steps only while it is at most ``max_lead_s`` ahead of the
    slowest emulator that is alive (updated within ``alive_s`` of wall time).
    When one process is not scheduled for a while (a host stall), the whole
    emulated world waits for it instead of leaving it behind: the vehicles'
    relative timing, which the formation reacts to, stays true.
    """

    SLOT = struct.Struct("dd")
    SLOTS = 256

    def __init__(self, path: str, sysid: int, max_lead_s: float, alive_s: float = 0.5) -> None:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            size = self.SLOT.size * self.SLOTS
            if os.fstat(fd).st_size < size:
                os.ftruncate(fd, size)
            self._map = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        self.sysid, self.max_lead_s, self.alive_s = sysid, max_lead_s, alive_s

    def publish(self, t_s: float) -> None:
        self.SLOT.pack_into(self._map, self.sysid * self.SLOT.size, t_s, time.monotonic())

    def limit(self) -> float:
        """How far this emulator may advance now (inf when alone)."""
        slowest = _slowest(self._map, self.alive_s, but=self.sysid)
        return math.inf if slowest is None else slowest + self.max_lead_s

    def close(self) -> None:
        self.SLOT.pack_into(self._map, self.sysid * self.SLOT.size, 0.0, 0.0)
        try:
            self._map.close()
        except BufferError:  # a numpy view from limit() is still alive; the OS unmaps at exit
            pass


def _slowest(buf, alive_s: float, but: int | None = None) -> float | None:
    """The time of the slowest emulator alive in a world clock's slots (``but`` left out), or None."""
    slots = np.frombuffer(buf, dtype=np.float64).reshape(WorldClock.SLOTS, 2)
    t, wall = slots[:, 0].copy(), slots[:, 1].copy()
    if but is not None:
        wall[but] = 0.0
    alive = (wall > 0.0) & (time.monotonic() - wall <= alive_s)
    return float(t[alive].min()) if alive.any() else None


class WorldTime:
    """A world clock read by a process that is not an emulator (``companion beacon --world``): the
    emulated world's time, that of its slowest emulator alive; None before one runs."""

    def __init__(self, path: str, alive_s: float = 0.5) -> None:
        self.path, self.alive_s = path, alive_s
        self._map: mmap.mmap | None = None

    def now(self) -> float | None:
        if self._map is None:
            try:
                fd = os.open(self.path, os.O_RDONLY)
            except FileNotFoundError:
                return None
            try:
                if os.fstat(fd).st_size < WorldClock.SLOT.size * WorldClock.SLOTS:
                    return None  # the first emulator is still making it
                self._map = mmap.mmap(fd, WorldClock.SLOT.size * WorldClock.SLOTS, prot=mmap.PROT_READ)
            finally:
                os.close(fd)
        return _slowest(self._map, self.alive_s)

    def close(self) -> None:
        if self._map is not None:
            try:
                self._map.close()
            except BufferError:  # as WorldClock.close
                pass
            self._map = None


@dataclass(frozen=True)
class Endpoints:
    offboard: tuple[str, int]
    gcs: tuple[str, int] | None


class Pacer:
    """The emulator's clock against the wall clock: ``speedup`` times faster.  After a stall it
    catches up at most ``max_catch_up_steps`` physics steps at once and lets the rest slip; with a
    world clock it also waits for the slowest emulator of the swarm (``WorldClock``)."""

    def __init__(self, sysid: int, speedup: float, dt: float, world: str | None, stats: Counter[str]) -> None:
        self.speedup, self.dt, self.stats = speedup, dt, stats
        self.max_catch_up_steps = 2
        self.world = WorldClock(world, sysid, self.max_catch_up_steps * dt) if world else None
        self.world_waits = 0
        self.clock_slip_s = 0.0
        self.clock_slip_armed_s = 0.0
        self._wall: Callable[[], float] = time.monotonic
        self._wall0 = 0.0

    def start(self, wall: Callable[[], float]) -> None:
        self._wall, self._wall0 = wall, wall()

    def until(self, t_s: float, armed: bool) -> float:
        """How far the emulator, at ``t_s``, may advance now (emulator time)."""
        wall, dt = self._wall, self.dt
        emu_now = (wall() - self._wall0) * self.speedup
        if emu_now - t_s > self.max_catch_up_steps * dt:
            # The process was not scheduled for a while.  Catching up in one burst
            # would run many physics steps with no chance for a setpoint to arrive
            # (a stall of 30 ms at speedup 4 is 120 ms of flight without control):
            # let the emulator clock slip instead, as a real-time simulator does.
            self.stats["clock_slips"] += 1
            slip = emu_now - t_s - self.max_catch_up_steps * dt
            self.clock_slip_s += slip
            if armed:
                self.clock_slip_armed_s += slip
            self._wall0 = wall() - (t_s + self.max_catch_up_steps * dt) / self.speedup
            emu_now = t_s + self.max_catch_up_steps * dt
        if self.world is not None:
            self.world.publish(t_s)
            limit = self.world.limit()
            if emu_now > limit:
                # a teammate's emulator is behind: wait for it, on our clock too
                self.world_waits += 1
                self._wall0 = wall() - max(limit, t_s) / self.speedup
                emu_now = max(limit, t_s)
        return emu_now

    def delay_s(self, wake_t_s: float) -> float:
        """Wall seconds until emulator time ``wake_t_s``."""
        return self._wall0 + wake_t_s / self.speedup - self._wall()

    def publish(self, t_s: float) -> None:
        if self.world is not None:
            self.world.publish(t_s)

    def close(self) -> None:
        if self.world is not None:
            self.world.close()


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, owner: "SimVehicleServer", name: str) -> None:
        self.owner, self.name = owner, name

    def datagram_received(self, data: bytes, addr) -> None:
        self.owner._datagram(self.name, data, addr)

    def error_received(self, exc: Exception) -> None:
        self.owner.stats["tx_errors"] += 1


class SimVehicleServer:
    def __init__(
        self,
        sysid: int,
        model: VehicleModel,
        start: HorizontalState,
        endpoints: Endpoints,
        settings: SimVehicleSettings = SimVehicleSettings(),
        speedup: float = 1.0,
        seed: int = 0,
        world: str | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.sysid = sysid
        self.settings = settings
        self.endpoints = endpoints
        self.speedup = speedup
        self.vehicle = EmulatedVehicle(model, start, settings.altitude, settings.disturbance, seed,
                                       plant=settings.plant, cascaded=settings.cascaded)
        self.autopilot = make_autopilot(settings.autopilot, settings.offboard, settings.ardupilot)
        # signing_key: MAVLink 2 signing on the offboard link (as an autopilot with a key set:
        # it signs what it sends there and accepts only frames signed with that key).
        self.codecs = {"offboard": Codec(sysid, codec.MAV_COMP_ID_AUTOPILOT1, signing_key),
                       "gcs": Codec(sysid, codec.MAV_COMP_ID_AUTOPILOT1)}
        self._transports: dict[str, asyncio.DatagramTransport] = {}
        self._remotes: dict[str, tuple[str, int]] = {"offboard": endpoints.offboard}
        if endpoints.gcs is not None:
            self._remotes["gcs"] = endpoints.gcs
        self.t_s = 0.0
        # ArduPilot streams nothing on a companion port until asked (SET_MESSAGE_INTERVAL).
        self.position_interval_s = 1.0 / settings.position_rate_hz if self.autopilot.streams_by_default else math.inf
        self._next_pos_s = 0.0
        self._next_hb_s = 0.0
        # ArduPilot's EKF_STATUS_REPORT on the offboard link, once asked (SET_MESSAGE_INTERVAL 193)
        self.ekf_interval_s = math.inf
        self._next_ekf_s = math.inf
        self.stats: Counter[str] = Counter()
        self.max_setpoint_gap_s = 0.0
        self.max_setpoint_offset_m = 0.0  # horizontal, of every setpoint taken, from where the vehicle was
        self._last_sp_t: float | None = None
        self.pacer = Pacer(sysid, speedup, 1.0 / settings.physics_rate_hz, world, self.stats)
        # Fault injection on the offboard link (the GCS link stays clean); times in emulator time.
        f = settings.faults
        self.uplink = Impairer.maybe(f.uplink, lambda data, addr: self._process("offboard", data, addr),
                                     time_scale=speedup, clock=lambda: self.t_s, stream=f"uplink/{sysid}")
        self.downlink = Impairer.maybe(f.downlink, lambda data, addr: self._sendto("offboard", data, addr),
                                       time_scale=speedup, clock=lambda: self.t_s, stream=f"downlink/{sysid}")

    # -- clock --------------------------------------------------------------

    @property
    def time_boot_ms(self) -> int:
        return int(self.t_s * 1000.0)

    def _position3d(self) -> Target3D:
        """Where the autopilot believes the vehicle is (its estimate; the truth for the qball plant)."""
        st = self.vehicle.estimate
        return Target3D(st.north_m, st.east_m, self.vehicle.down_m)

    # -- I/O ----------------------------------------------------------------

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        for name in self._remotes:
            host = self._remotes[name][0]
            bind = "127.0.0.1" if host.startswith("127.") or host == "localhost" else "0.0.0.0"
            tr, _ = await loop.create_datagram_endpoint(functools.partial(_Proto, self, name), local_addr=(bind, 0))
            self._transports[name] = tr

    def local_port(self, name: str) -> int:
        return self._transports[name].get_extra_info("sockname")[1]

    def _send(self, name: str, data: bytes, addr=None) -> None:
        if name == "offboard" and self.downlink is not None:
            self.downlink.submit(data, addr)
        else:
            self._sendto(name, data, addr)

    def _sendto(self, name: str, data: bytes, addr=None) -> None:
        tr = self._transports.get(name)
        if tr is None:
            return
        try:
            tr.sendto(data, addr or self._remotes[name])
        except OSError:
            self.stats["tx_errors"] += 1

    def _broadcast(self, make) -> None:
        for name in self._transports:
            self._send(name, make(self.codecs[name]))

    def _datagram(self, name: str, data: bytes, addr) -> None:
        if name == "offboard" and self.uplink is not None:
            self.uplink.submit(data, addr)
        else:
            self._process(name, data, addr)

    def _process(self, name: str, data: bytes, addr) -> None:
        for msg in self.codecs[name].decode(data):
            if isinstance(msg, PositionTarget):
                self._on_setpoint(msg)
            elif isinstance(msg, Command):
                self._on_command(name, msg, addr)
            elif isinstance(msg, Heartbeat):
                self.stats["heartbeats_in"] += 1
            elif isinstance(msg, Timesync) and msg.tc1_ns == 0:
                # answered at once with our clock, as PX4 and ArduPilot do (the clock of time_boot_ms)
                self.stats["timesync_answered"] += 1
                self._send(name, self.codecs[name].timesync(int(self.t_s * 1e9), msg.ts1_ns), addr)

    def _on_setpoint(self, sp: PositionTarget) -> None:
        if sp.target_system not in (0, self.sysid):
            self.stats["setpoint_wrong_target"] += 1
            return
        accel = (sp.an_m_s2, sp.ae_m_s2) if not sp.type_mask & codec.IGNORE_ACCEL else ()
        if not all(math.isfinite(v) for v in (sp.north_m, sp.east_m, sp.down_m, sp.vn_m_s, sp.ve_m_s, *accel)):
            self.stats["setpoint_non_finite"] += 1
            return
        here = self._position3d()
        taken = self.autopilot.on_setpoint(self.t_s, sp, here)
        if taken:
            st = here
            self.max_setpoint_offset_m = max(self.max_setpoint_offset_m, math.hypot(sp.north_m - st.north_m, sp.east_m - st.east_m))
        if not self.autopilot.in_control_mode:
            self._last_sp_t = None
        elif taken:  # (one refused in the control mode, e.g. a foreign frame, leaves the stream's gap clock alone)
            if self._last_sp_t is not None:
                gap = self.t_s - self._last_sp_t
                self.max_setpoint_gap_s = max(self.max_setpoint_gap_s, gap)
                if gap > 0.1:  # the daemon streams at 20 Hz: a gap over 2 periods is a missed deadline
                    self.stats["setpoint_gaps_over_100ms"] += 1
            self._last_sp_t = self.t_s

    def _on_command(self, link: str, cmd: Command, addr) -> None:
        if cmd.target_system not in (0, self.sysid):
            self.stats["command_wrong_target"] += 1
            return
        # Unused params may be NaN (MAVSDK sends ARM_DISARM with param2..7 NaN): read non-finite as 0.
        c, p = cmd.command, tuple(v if math.isfinite(v) else 0.0 for v in cmd.params)
        ap = self.autopilot
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result = ap.arm(self.t_s, p[0] >= 0.5, int(p[1]) == 21196, self.vehicle.landed)
        elif c == M.MAV_CMD_DO_SET_MODE:
            result = ap.request_mode(self.t_s, p[0], p[1], p[2], self._position3d())
        elif c == M.MAV_CMD_NAV_TAKEOFF:
            result = ap.takeoff(self.t_s, p[6], self._position3d(), self.vehicle.landed)
        elif c in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = int(p[0]) if c == M.MAV_CMD_REQUEST_MESSAGE else M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            result = self._send_requested(link, msg_id, addr)
        elif c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(p[0]), p[1])
        elif c == M.MAV_CMD_NAV_LAND:
            result = ap.land(self.t_s, self._position3d())
        else:
            result = M.MAV_RESULT_UNSUPPORTED
            self.stats["command_unsupported"] += 1
        self.stats[f"cmd_{c}_{result}"] += 1
        self._send(link, self.codecs[link].command_ack(c, result, cmd.sysid, cmd.compid), addr)
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM and result == M.MAV_RESULT_FAILED:
            self._send(link, self.codecs[link].statustext("PreArm: Need Position Estimate", M.MAV_SEVERITY_CRITICAL), addr)

    def _send_requested(self, link: str, msg_id: int, addr) -> int:
        cd = self.codecs[link]
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            )
            self._send(link, cd.autopilot_version(caps, 0x5EED0000 + self.sysid), addr)
        elif msg_id in (M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            if not self.autopilot.has_position_estimate(self.t_s):
                return M.MAV_RESULT_TEMPORARILY_REJECTED  # no EKF origin yet
            o = self.settings.origin
            if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
                self._send(link, cd.home_position(round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), round(o.alt_m * 1000), 0.0, 0.0, 0.0), addr)
            elif msg_id == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
                self._send(link, cd.gps_global_origin(o.lat_deg, o.lon_deg, o.alt_m), addr)
            else:
                self._send(link, self._position_bytes(cd, link), addr)
        elif msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            self._send(link, self._heartbeat_bytes(cd), addr)
        else:
            return M.MAV_RESULT_UNSUPPORTED
        return M.MAV_RESULT_ACCEPTED

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id == codec.MAVLINK_MSG_ID_EKF_STATUS_REPORT and self.autopilot.autopilot_id == codec.MAV_AUTOPILOT_ARDUPILOTMEGA:
            self.ekf_interval_s = math.inf if interval_us <= 0 else max(interval_us * 1e-6, 1.0 / self.settings.physics_rate_hz)
            self._next_ekf_s = self.t_s if math.isfinite(self.ekf_interval_s) else math.inf
            return M.MAV_RESULT_ACCEPTED
        if msg_id != M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return M.MAV_RESULT_UNSUPPORTED
        if interval_us == 0:
            self.position_interval_s = 1.0 / self.settings.position_rate_hz
        elif interval_us < 0:
            self.position_interval_s = math.inf
        else:
            self.position_interval_s = max(interval_us * 1e-6, 1.0 / self.settings.physics_rate_hz)
        self._next_pos_s = self.t_s if math.isfinite(self.position_interval_s) else math.inf
        return M.MAV_RESULT_ACCEPTED

    def _heartbeat_bytes(self, cd: Codec) -> bytes:
        ap = self.autopilot
        status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
        return cd.heartbeat(M.MAV_TYPE_QUADROTOR, ap.autopilot_id, ap.base_mode, ap.custom_mode, status)

    def _position_bytes(self, cd: Codec, link: str) -> bytes:
        """LOCAL_POSITION_NED for ``link``: the truth to the GCS, the autopilot's estimate to the companion."""
        v = self.vehicle
        st = v.state if link == "gcs" else v.estimate
        return cd.local_position(self.time_boot_ms, st.north_m, st.east_m, v.down_m, st.vn_m_s, st.ve_m_s, v.vd_m_s)

    # -- main loop ----------------------------------------------------------

    def step(self, dt_s: float) -> None:
        """Advance physics and autopilot by one physics step (pure w.r.t. the clock)."""
        self.autopilot.tick(self.t_s, self._position3d(), self.vehicle.landed)
        tgt = self.autopilot.target()
        self.vehicle.step(dt_s, None if tgt is None else
                          (tgt.north_m, tgt.east_m, tgt.down_m, tgt.vn_m_s, tgt.ve_m_s, tgt.an_m_s2, tgt.ae_m_s2))
        self.t_s += dt_s

    def advance(self, emu_now: float) -> None:
        """Run physics steps up to ``emu_now`` of the emulator clock, sending HEARTBEAT/SYS_STATUS
        and LOCAL_POSITION_NED when they are due (pure with respect to the wall clock: ``run``
        drives it in real time, a test on a fake clock)."""
        dt = 1.0 / self.settings.physics_rate_hz
        while self.t_s + dt <= emu_now + 1e-12:
            self.step(dt)
            if self.t_s + 1e-9 >= self._next_hb_s:
                self._next_hb_s += 1.0 / self.settings.heartbeat_rate_hz
                self._broadcast(self._heartbeat_bytes)
                self._broadcast(lambda cd: cd.sys_status())
            if self.t_s + 1e-9 >= self._next_pos_s:
                nxt = self._next_pos_s + self.position_interval_s
                self._next_pos_s = max(nxt, self.t_s) if math.isfinite(nxt) else math.inf
                if self.autopilot.has_position_estimate(self.t_s):  # LOCAL_POSITION_NED needs an EKF origin
                    for name in self._transports:
                        self._send(name, self._position_bytes(self.codecs[name], name))
            if self.t_s + 1e-9 >= self._next_ekf_s:
                self._next_ekf_s = max(self._next_ekf_s + self.ekf_interval_s, self.t_s)
                if "offboard" in self._transports:  # the flags of a healthy EKF using GPS (SITL: 831)
                    self._send("offboard", self.codecs["offboard"].ekf_status(831, self.vehicle.innovation))

    async def run(self, stop: asyncio.Event) -> None:
        loop = asyncio.get_running_loop()
        dt = 1.0 / self.settings.physics_rate_hz
        self._next_hb_s = 0.0
        self._next_pos_s = 0.0
        pace = self.pacer
        pace.start(loop.time)
        log.info("sim-vehicle %d: offboard -> %s:%d, gcs -> %s, speedup %g", self.sysid, *self.endpoints.offboard,
                 "%s:%d" % self.endpoints.gcs if self.endpoints.gcs else "off", self.speedup)
        while not stop.is_set():
            self.advance(pace.until(self.t_s, self.autopilot.armed))
            delay = pace.delay_s(min(self._next_pos_s, self._next_hb_s, self.t_s + dt))
            pace.publish(self.t_s)
            try:
                async with asyncio.timeout(max(delay, 0.0)):
                    await stop.wait()
            except TimeoutError:
                pass

    def close(self) -> None:
        for imp in (self.uplink, self.downlink):
            if imp is not None:
                imp.close()
        for tr in self._transports.values():
            tr.close()
        self.pacer.close()


def final_stats(server: SimVehicleServer) -> dict:
    """What the emulator prints at exit (``sim-vehicle stats {json}``): the tests and benchmarks read its keys."""
    pace = server.pacer
    return {
        "sysid": server.sysid,
        "t_s": round(server.t_s, 3),
        "autopilot": server.settings.autopilot,
        "model": dataclasses.asdict(server.vehicle.model) if dataclasses.is_dataclass(getattr(server.vehicle, "model", None)) else None,
        "disturbance": dataclasses.asdict(server.settings.disturbance),
        "plant": server.settings.plant,
        "cascaded": dataclasses.asdict(server.settings.cascaded) if server.settings.plant == "cascaded" else None,
        "mode_log": [(round(t, 2), m) for t, m in server.autopilot.mode_log],
        "mode_requests": [(round(t, 2), b, m, sub) for t, b, m, sub in server.autopilot.mode_requests],
        "autopilot_events": dict(server.autopilot.events),
        "last_offboard_target": None if server.autopilot.offboard_target is None else dataclasses.asdict(server.autopilot.offboard_target),
        "stats": dict(server.stats),
        "max_setpoint_gap_s": round(server.max_setpoint_gap_s, 4),
        "max_setpoint_offset_m": round(server.max_setpoint_offset_m, 4),
        "clock_slip_s": round(pace.clock_slip_s, 4),
        "clock_slip_armed_s": round(pace.clock_slip_armed_s, 4),
        "world_waits": pace.world_waits,
        "rx_errors": {k: dict(c.rx_errors) for k, c in server.codecs.items()},
        "faults": {k: dict(imp.counts) for k, imp in (("uplink", server.uplink), ("downlink", server.downlink)) if imp is not None},
    }


def print_final_stats(server: SimVehicleServer) -> None:
    print("sim-vehicle stats " + json.dumps(final_stats(server)), file=sys.stderr, flush=True)
