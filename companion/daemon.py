"""The per-vehicle daemon: vehicle link + team bus + control core.

Clock.  The control clock is the vehicle's own ``time_boot_ms`` from
LOCAL_POSITION_NED.  Each position sample that crosses the next control
deadline (every ``control.mpc.dt_s``) runs one control step and one share on
the team bus.  Each sample that crosses the next stream deadline (every
1/``setpoint_rate_hz``) sends the current setpoint.  So the daemon behaves
the same at any emulator ``--speedup``, and when telemetry stops, setpoints
stop too: the autopilot's own offboard-loss failover then holds the vehicle.

Engagement (PX4 profile), each step logged and each mode change confirmed
from HEARTBEAT, never from the ACK alone:

    wait_vehicle -> wait_position -> prestream (hold setpoints)
      -> request_offboard -> arm -> climb -> encircle
    (engage: manual waits for the pilot to select OFFBOARD and arm instead)

If the vehicle leaves OFFBOARD after engaging (the pilot took over, or a
failover), the daemon stops sending setpoints and does not re-engage.
SIGINT/SIGTERM: hold at the current position, ask for AUTO.LOITER, exit 0.
"""

from __future__ import annotations

import asyncio
import enum
import gc
import json
import logging
import math
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Callable

from companion.config import CompanionConfig, expand_address
from companion.control.model import HorizontalState
from companion.control.polar import SingularPolarState, to_polar
from companion.link import codec
from companion.link.codec import M, Codec, CommandAck, Heartbeat, LocalPosition, TeamShare
from companion.link.transport import Link, TeamBus, TlogWriter, UdpLink, make_link
from companion.team import TeamTable

log = logging.getLogger(__name__)

PX4_OFFBOARD = codec.px4_custom_mode(codec.PX4_MAIN_OFFBOARD)
_RESULT_NAMES = {v: k.removeprefix("MAV_RESULT_") for k, v in vars(M).items() if k.startswith("MAV_RESULT_") and isinstance(v, int)}
PX4_LOITER = codec.px4_custom_mode(codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LOITER)


class Phase(enum.Enum):
    WAIT_VEHICLE = "wait_vehicle"
    WAIT_POSITION = "wait_position"
    PRESTREAM = "prestream"
    REQUEST_OFFBOARD = "request_offboard"
    WAIT_PILOT = "wait_pilot"
    ARM = "arm"
    CLIMB = "climb"
    ENCIRCLE = "encircle"
    STEP_TEST = "step_test"
    PILOT = "pilot"  # the vehicle left OFFBOARD: hands off
    REFUSED = "refused"  # unknown autopilot, or engagement gave up: hands off
    STOPPING = "stopping"


class _Stop(Exception):
    """The stop event fired while waiting."""


def process_age_s() -> float:
    """Seconds since this process started (from /proc: imports and config loading included)."""
    try:
        with open("/proc/self/stat") as fh:
            start_ticks = int(fh.read().rsplit(")", 1)[1].split()[19])
        return time.clock_gettime(time.CLOCK_BOOTTIME) - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


class Daemon:
    def __init__(self, sysid: int, cfg: CompanionConfig, tlog_path: str | None = None, join_team: bool = True) -> None:
        self.sysid = sysid
        self.cfg = cfg
        self.url = expand_address(cfg.vehicle.url, sysid, cfg.source, "vehicle.url")
        self.codec = Codec(sysid, codec.MAV_COMP_ID_ONBOARD_COMPUTER)
        self.bus_codec = Codec(sysid, codec.MAV_COMP_ID_ONBOARD_COMPUTER)
        self.team = TeamTable(sysid, cfg.team.name, cfg.team.stale_after_s)
        # The control core (numpy, scipy.sparse, osqp: ~0.5 s of imports) is loaded in a
        # thread once the vehicle is engaged and climbing; see _load_controller.
        self.controller = None
        self._controller_task: asyncio.Future | None = None
        self.dt_s = cfg.control.mpc.dt_s
        self.stream_interval_s = 1.0 / cfg.vehicle.setpoint_rate_hz
        self.join_team = join_team
        self.tlog = TlogWriter(tlog_path) if tlog_path else None
        if self.tlog is not None:
            self.codec.on_frame = self.tlog.write

        self.link: Link | None = None
        self.bus: TeamBus | None = None
        self.phase = Phase.WAIT_VEHICLE
        self.heartbeat: Heartbeat | None = None
        self.position: LocalPosition | None = None
        self.vehicle_time_s: float | None = None
        self.vehicle_time_ms: int | None = None  # exact, for deadlines and stamps
        self.setpoint: tuple[float, float, float] | None = None  # north_m, east_m, down_m
        self.last_output = None
        # Deadlines in integer vehicle milliseconds: no float drift against time_boot_ms.
        self.dt_ms = int(round(self.dt_s * 1000))
        self.stream_ms = int(round(self.stream_interval_s * 1000))
        self._next_control_ms: int | None = None
        self._next_stream_ms: int | None = None
        self._changed = asyncio.Event()
        self.stats: Counter[str] = Counter()
        self.tick_cpu_us_max = 0.0  # CPU time of the slowest control tick (preemption excluded)
        self.first_setpoint_wall_s: float | None = None
        self._heartbeat_requested_wall = -math.inf
        self.acks: dict[int, int] = {}  # last COMMAND_ACK result per command (logged, never trusted)

    # -- sending -------------------------------------------------------------

    def _send(self, frame: bytes) -> None:
        assert self.link is not None
        if self.link.send(frame) and self.tlog is not None:
            self.tlog.write(frame)

    def _command(self, command: int, *params: float) -> None:
        self._send(self.codec.command_long(self.sysid, codec.MAV_COMP_ID_AUTOPILOT1, command, *params))
        self.stats[f"cmd_{command}_sent"] += 1

    def _send_setpoint(self) -> None:
        if self.setpoint is None or self.vehicle_time_s is None:
            return
        n, e, d = self.setpoint
        self._send(self.codec.position_target(self.vehicle_time_ms, self.sysid, codec.MAV_COMP_ID_AUTOPILOT1, n, e, d))
        self.stats["setpoints_sent"] += 1
        if self.first_setpoint_wall_s is None:
            self.first_setpoint_wall_s = process_age_s()
            log.info("first setpoint sent %.2f s after the process started", self.first_setpoint_wall_s)

    # -- receiving -----------------------------------------------------------

    def _on_vehicle_data(self, data: bytes, stream: bool) -> None:
        for msg in (self.codec.decode_stream(data) if stream else self.codec.decode(data)):
            if isinstance(msg, LocalPosition):
                self._on_position(msg)
            elif isinstance(msg, Heartbeat):
                self._on_heartbeat(msg)
            elif isinstance(msg, CommandAck):
                if msg.target_system in (0, self.sysid):
                    self.acks[msg.command] = msg.result
                    self._changed.set()

    def _on_heartbeat(self, hb: Heartbeat) -> None:
        if hb.sysid != self.sysid or hb.autopilot == M.MAV_AUTOPILOT_INVALID or hb.mav_type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER):
            # another system, or not the flight controller (GCS, companion, camera, gimbal...
            # send MAV_AUTOPILOT_INVALID): its custom_mode says nothing about the vehicle's mode
            self.stats["heartbeat_not_autopilot"] += 1
            return
        prev = self.heartbeat
        self.heartbeat = hb
        if isinstance(self.link, UdpLink):
            self.link.pin_peer()  # this datagram came from the flight controller
        if prev is None:
            log.info("vehicle %d: heartbeat, autopilot %d, type %d", hb.sysid, hb.autopilot, hb.mav_type)
        elif prev.custom_mode != hb.custom_mode or prev.armed != hb.armed:
            log.info("vehicle mode %s, %s", self._mode_name(hb), "armed" if hb.armed else "disarmed")
        self._changed.set()

    def _mode_name(self, hb: Heartbeat) -> str:
        return codec.px4_mode_name(hb.custom_mode) if hb.autopilot == codec.MAV_AUTOPILOT_PX4 else str(hb.custom_mode)

    def _on_position(self, pos: LocalPosition) -> None:
        if pos.sysid != self.sysid:
            self.stats["position_other_sysid"] += 1
            return
        t_ms = pos.time_boot_ms
        if self.vehicle_time_ms is not None:
            if t_ms < self.vehicle_time_ms - 1000:
                log.warning("vehicle clock went back %.1f s -> %.1f s: vehicle rebooted?", self.vehicle_time_ms / 1000, t_ms / 1000)
                self._next_control_ms = self._next_stream_ms = None
                self.team.clear()  # their arrival stamps are on the old clock
            elif t_ms <= self.vehicle_time_ms:
                self.stats["position_out_of_order"] += 1
                return
        self.position = pos
        self.vehicle_time_ms = t_ms
        self.vehicle_time_s = t_ms / 1000.0
        self._changed.set()
        if self.heartbeat is None:
            self._request_heartbeat()
        if self._next_control_ms is None or t_ms >= self._next_control_ms:
            self._control_tick(t_ms, pos)
        if self._next_stream_ms is None or t_ms >= self._next_stream_ms:
            nxt = self._next_stream_ms
            self._next_stream_ms = nxt + self.stream_ms if nxt is not None and t_ms - nxt < self.stream_ms else t_ms + self.stream_ms
            self._send_setpoint()

    def _request_heartbeat(self) -> None:
        """Telemetry but no HEARTBEAT yet (its first one went out before we listened): ask, at most 1/s.

        MAV_CMD_REQUEST_MESSAGE is common to every autopilot; no mode number is involved.
        """
        now = time.monotonic()
        if now - self._heartbeat_requested_wall >= 1.0:
            self._heartbeat_requested_wall = now
            self._command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HEARTBEAT)

    def _on_bus_data(self, data: bytes, stream: bool) -> None:
        for msg in self.bus_codec.decode(data):
            if isinstance(msg, TeamShare):
                if self.vehicle_time_s is None:
                    self.team.dropped["no_clock_yet"] += 1
                    continue
                self.team.on_share(msg, self.vehicle_time_s)

    # -- control ---------------------------------------------------------------

    def _control_tick(self, t_ms: int, pos: LocalPosition) -> None:
        cpu0 = time.thread_time_ns()
        nxt = self._next_control_ms
        late_ms = None if nxt is None else t_ms - nxt
        if late_ms is not None and late_ms > self.dt_ms // 2:
            self.stats["missed_deadlines"] += max(1, late_ms // self.dt_ms)
        self._next_control_ms = nxt + self.dt_ms if late_ms is not None and late_ms < self.dt_ms else t_ms + self.dt_ms
        t = t_ms / 1000.0
        self.stats["control_ticks"] += 1
        own = HorizontalState(pos.north_m, pos.east_m, pos.vn_m_s, pos.ve_m_s)
        tgt = self.cfg.mission.target
        try:
            p = to_polar(own.north_m, own.east_m, own.vn_m_s, own.ve_m_s, tgt.north_m, tgt.east_m,
                         min_radius_m=self.cfg.control.min_radius_m)
        except SingularPolarState:
            p = None
        if p is not None and self.bus is not None:
            self.bus.send(self.bus_codec.team_share(self.cfg.team.name, t_ms * 1000, p.angle_rad, p.rate_rad_s, p.radius_m))
        mates = self.team.fresh(t)
        if self.phase is Phase.ENCIRCLE and self.controller is not None:
            try:
                out = self.controller.step(own, mates, t)
            except Exception:  # never leave the vehicle without a setpoint
                log.exception("control step failed: holding position")
                self.stats["control_errors"] += 1
                self.setpoint = (pos.north_m, pos.east_m, -self.cfg.vehicle.altitude_m)
                return
            self.last_output = out
            self.setpoint = (*self._bounded(pos, out.setpoint_north_m, out.setpoint_east_m), -self.cfg.vehicle.altitude_m)
        self.tick_cpu_us_max = max(self.tick_cpu_us_max, (time.thread_time_ns() - cpu0) / 1000.0)

    def _bounded(self, pos: LocalPosition, n: float, e: float) -> tuple[float, float]:
        """Clip a setpoint to ``max_setpoint_offset_m`` from the vehicle (a guard, counted)."""
        lim = self.cfg.vehicle.max_setpoint_offset_m
        dn, de = n - pos.north_m, e - pos.east_m
        d = math.hypot(dn, de)
        if not math.isfinite(d):
            self.stats["setpoint_non_finite"] += 1
            return pos.north_m, pos.east_m
        if d > lim:
            self.stats["setpoint_clipped"] += 1
            return pos.north_m + dn * lim / d, pos.east_m + de * lim / d
        return n, e

    # -- engagement --------------------------------------------------------------

    def _set_phase(self, phase: Phase, why: str = "") -> None:
        if phase is not self.phase:
            log.info("phase %s -> %s%s", self.phase.value, phase.value, f": {why}" if why else "")
            self.phase = phase

    async def _until(self, pred: Callable[[], bool], stop: asyncio.Event, timeout_s: float | None = None) -> bool:
        """Wait (wall time) until ``pred()``; False on timeout; raises _Stop when stopping."""
        loop = asyncio.get_running_loop()
        deadline = None if timeout_s is None else loop.time() + timeout_s
        while True:
            if stop.is_set():
                raise _Stop
            if pred():
                return True
            remaining = None if deadline is None else deadline - loop.time()
            if remaining is not None and remaining <= 0:
                return False
            self._changed.clear()
            waiter = asyncio.ensure_future(self._changed.wait())
            stopper = asyncio.ensure_future(stop.wait())
            try:
                await asyncio.wait({waiter, stopper}, timeout=remaining, return_when=asyncio.FIRST_COMPLETED)
            finally:
                waiter.cancel()
                stopper.cancel()

    def _hold_here(self, down_m: float | None = None) -> None:
        p = self.position
        assert p is not None
        self.setpoint = (p.north_m, p.east_m, p.down_m if down_m is None else down_m)

    def _in_offboard(self) -> bool:
        hb = self.heartbeat
        return hb is not None and codec.px4_main_mode(hb.custom_mode) == codec.PX4_MAIN_OFFBOARD

    async def _confirmed(self, what: str, command: int, params: tuple[float, ...], pred: Callable[[], bool], stop: asyncio.Event) -> bool:
        """Send a command until HEARTBEAT shows its effect; bounded retries; the ACK is only logged."""
        v = self.cfg.vehicle
        for attempt in range(1, v.command_retries + 1):
            if pred():
                return True
            log.info("%s (attempt %d/%d)", what, attempt, v.command_retries)
            self.acks.pop(command, None)
            self._command(command, *params)
            if await self._until(pred, stop, v.command_retry_interval_s):
                log.info("%s: confirmed by heartbeat", what)
                return True
            ack = self.acks.get(command)
            log.warning("%s: heartbeat does not show it yet (ACK: %s)", what,
                        "none" if ack is None else _RESULT_NAMES.get(ack, str(ack)))
        log.error("%s: not confirmed after %d attempts", what, v.command_retries)
        return False

    async def _engage(self, stop: asyncio.Event) -> None:
        v = self.cfg.vehicle
        self._set_phase(Phase.WAIT_VEHICLE)
        await self._until(lambda: self.heartbeat is not None, stop)
        hb = self.heartbeat
        assert hb is not None
        if hb.autopilot != codec.MAV_AUTOPILOT_PX4:
            self._set_phase(Phase.REFUSED, f"autopilot {hb.autopilot} is not PX4 ({codec.MAV_AUTOPILOT_PX4}); "
                                           "no profile for it, sending no commands")
            await self._hands_off(stop)
        self._command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000)  # 50 Hz
        self._set_phase(Phase.WAIT_POSITION)
        await self._until(lambda: self.position is not None, stop)
        assert self.position is not None and self.vehicle_time_s is not None
        self._hold_here()
        start = self.vehicle_time_s
        self._set_phase(Phase.PRESTREAM, f"hold setpoints for {v.prestream_s:g} s")
        await self._until(lambda: self.vehicle_time_s - start >= v.prestream_s, stop)
        if v.engage == "auto":
            self._set_phase(Phase.REQUEST_OFFBOARD)
            ok = await self._confirmed(
                "request OFFBOARD", M.MAV_CMD_DO_SET_MODE,
                (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, codec.PX4_MAIN_OFFBOARD, 0), self._in_offboard, stop,
            )
            if not ok:
                self._set_phase(Phase.REFUSED, "vehicle would not enter OFFBOARD; holding, hands off")
                await self._hands_off(stop)
            self._set_phase(Phase.ARM)
            ok = await self._confirmed(
                "arm", M.MAV_CMD_COMPONENT_ARM_DISARM, (1,), lambda: bool(self.heartbeat and self.heartbeat.armed), stop
            )
            if not ok:
                self._set_phase(Phase.REFUSED, "vehicle would not arm; hands off")
                await self._hands_off(stop)
        else:
            self._set_phase(Phase.WAIT_PILOT, "engage: manual; waiting for the pilot to select OFFBOARD and arm")
            await self._until(lambda: self._in_offboard() and bool(self.heartbeat and self.heartbeat.armed), stop)
        # Only now load the control core (needed at encircle): on a machine where many
        # daemons start at once, it then does not compete with their first setpoints.
        self._load_controller()
        self._hold_here(-v.altitude_m)
        t_climb = self.vehicle_time_s
        self._set_phase(Phase.CLIMB, f"to {v.altitude_m:g} m")
        reached = await self._until(
            lambda: abs(self.position.down_m + v.altitude_m) <= v.climb_tolerance_m or not self._in_offboard()
            or self.vehicle_time_s - t_climb > v.climb_timeout_s,
            stop,
        )
        if not self._in_offboard():
            self._set_phase(Phase.PILOT, f"vehicle left OFFBOARD ({self._mode_name(self.heartbeat)}) while climbing")
            self.setpoint = None
            await self._hands_off(stop)
        if reached and abs(self.position.down_m + v.altitude_m) > v.climb_tolerance_m:
            log.warning("climb: altitude not reached in %g s (at %.2f m); going on anyway", v.climb_timeout_s, -self.position.down_m)
        await self._mission(stop)
        if stop.is_set():
            raise _Stop
        self._set_phase(Phase.PILOT, f"vehicle left OFFBOARD ({self._mode_name(self.heartbeat)}): not fighting the pilot")
        self.setpoint = None
        await self._hands_off(stop)

    async def _hands_off(self, stop: asyncio.Event) -> None:
        """Nothing more to command (refused, or the pilot has the vehicle): wait to be stopped."""
        await self._until(lambda: False, stop)

    def _load_controller(self) -> None:
        """Import and build the control core in a thread while the climb setpoints stream.

        The event loop keeps running (the import releases the GIL every few
        ms), so the first setpoint does not wait for numpy/osqp and the
        prestream keeps its rate.
        """
        if self._controller_task is not None:
            return

        def build():
            from companion.control.controller import EncirclementController

            return EncirclementController(self.sysid, self.cfg.mission, self.cfg.model, self.cfg.control)

        self._controller_task = asyncio.ensure_future(asyncio.to_thread(build))

    async def _mission(self, stop: asyncio.Event) -> None:
        """What to fly once engaged; returns when the vehicle leaves OFFBOARD."""
        assert self._controller_task is not None
        if not self._controller_task.done():
            log.info("waiting for the control core to load")
        self.controller = await self._controller_task
        # Everything loaded so far lives for the whole flight: keep it out of the
        # cyclic GC, whose full passes over it took ~10 ms in the loop thread.
        gc.freeze()
        self._set_phase(Phase.ENCIRCLE)
        await self._until(lambda: not self._in_offboard(), stop)

    async def _shutdown(self) -> None:
        """Hold where we are, then hand the vehicle to AUTO.LOITER (confirmed) before exiting."""
        was = self.phase
        self._set_phase(Phase.STOPPING)
        if self.position is None or was in (Phase.PILOT, Phase.REFUSED) or not self._in_offboard():
            return
        self._hold_here()
        self._send_setpoint()
        never = asyncio.Event()
        t0 = self.vehicle_time_s
        try:
            await self._until(lambda: self.vehicle_time_s - t0 >= 0.3, never, 1.0)
            for attempt in range(3):
                self._command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LOITER)
                if await self._until(lambda: not self._in_offboard(), never, 0.5):
                    log.info("vehicle holding in %s", self._mode_name(self.heartbeat))
                    return
        except _Stop:
            pass
        log.warning("vehicle did not confirm AUTO.LOITER; its offboard-loss failover will hold it")

    # -- periodic ------------------------------------------------------------------

    async def _heartbeat_loop(self, stop: asyncio.Event) -> None:
        interval = 1.0 / self.cfg.vehicle.heartbeat_rate_hz
        while not stop.is_set():
            self._send(self.codec.heartbeat(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE))
            try:
                async with asyncio.timeout(interval):
                    await stop.wait()
            except TimeoutError:
                pass

    async def _status_loop(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            try:
                async with asyncio.timeout(self.cfg.status_interval_s):
                    await stop.wait()
            except TimeoutError:
                try:
                    log.info("%s", self.status_line())
                except Exception:  # a reporting bug must never take the control loop down with it
                    log.exception("status line failed")

    def status_line(self) -> str:
        out, t = self.last_output, self.vehicle_time_s
        n = self.team.size(t) if t is not None else 1
        parts = [f"phase {self.phase.value}", f"team {n}"]
        if out is not None and out.polar is not None:
            p, nb = out.polar, out.neighbours
            parts.append(f"r {p.radius_m:.3f} m rate {p.rate_rad_s:.4f} rad/s")
            if nb is not None and nb.n_vehicles > 1:
                parts.append(f"gaps ahead {nb.gap_ahead_rad:.3f} behind {nb.gap_behind_rad:.3f} rad")
            if self.cfg.control.disturbance_observer.enabled:
                parts.append(f"disturbance radial {out.disturbance_radial_m_s2:+.3f} tangential {out.disturbance_tangential_m_s2:+.3f} m/s^2")
        drops = dict(self.team.dropped)
        drops |= {f"vehicle_{k}": v for k, v in self.codec.rx_errors.items()}
        drops |= {f"bus_{k}": v for k, v in self.bus_codec.rx_errors.items()}
        if isinstance(self.link, UdpLink) and self.link.rx_other_peer:
            drops["vehicle_other_sender"] = self.link.rx_other_peer
        if drops:
            parts.append("dropped " + ",".join(f"{k}={v}" for k, v in sorted(drops.items())))
        if self.stats["missed_deadlines"]:
            parts.append(f"missed deadlines {self.stats['missed_deadlines']}")
        ev = dict(self.controller.events) if self.controller is not None else {}
        if ev:
            parts.append("events " + ",".join(f"{k}={v}" for k, v in sorted(ev.items())))
        return "status: " + "; ".join(parts)

    def final_stats(self) -> dict:
        return {
            "sysid": self.sysid,
            "phase": self.phase.value,
            "stats": dict(self.stats),
            "team_dropped": dict(self.team.dropped),
            "team_accepted": self.team.accepted,
            "vehicle_rx_errors": dict(self.codec.rx_errors),
            "vehicle_other_sender": self.link.rx_other_peer if isinstance(self.link, UdpLink) else 0,
            "bus_rx_errors": dict(self.bus_codec.rx_errors),
            "controller_events": dict(self.controller.events) if self.controller is not None else {},
            "tick_cpu_us_max": round(self.tick_cpu_us_max, 1),
            "first_setpoint_s": None if self.first_setpoint_wall_s is None else round(self.first_setpoint_wall_s, 3),
        }

    # -- lifecycle -------------------------------------------------------------------

    async def run(self, stop: asyncio.Event) -> None:
        self.link = make_link(self.url, self._on_vehicle_data)
        await self.link.open()
        t = self.cfg.team
        if self.join_team:
            self.bus = TeamBus(t.broadcast_address, t.port, self._on_bus_data, t.bind_address)
            await self.bus.open()
            log.info("companion %d: vehicle link %s, team %r on %s:%d", self.sysid, self.url, t.name, t.broadcast_address, t.port)
        else:
            log.info("companion %d: vehicle link %s (not joining the team)", self.sysid, self.url)
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._heartbeat_loop(stop), name="heartbeat")
                tg.create_task(self._status_loop(stop), name="status")
                try:
                    await self._engage(stop)
                except _Stop:
                    pass
                await self._shutdown()
                stop.set()
        finally:
            self.link.close()
            if self.bus is not None:
                self.bus.close()
            if self.tlog is not None:
                self.tlog.close()
            print("companion stats " + json.dumps(self.final_stats()), file=sys.stderr, flush=True)


class StepTest(Daemon):  # flies no encirclement: never loads the control core
    """``companion steptest``: engage, hold, step one axis, record, hand back to hold.

    The record is the daemon's tlog: setpoints as sent (stamped with the
    vehicle clock) and positions as received, which ``companion identify
    PATH.tlog`` fits.
    """

    def __init__(self, sysid: int, cfg: CompanionConfig, tlog_path: str, axis: str, step_m: float,
                 before_s: float = 3.0, after_s: float = 15.0) -> None:
        Path(tlog_path).unlink(missing_ok=True)  # one step test per file (the daemon's own tlog appends)
        super().__init__(sysid, cfg, tlog_path=tlog_path, join_team=False)
        if axis not in ("north", "east"):
            raise ValueError(f"axis must be 'north' or 'east', got {axis!r}")
        self.axis, self.step_m, self.before_s, self.after_s = axis, step_m, before_s, after_s
        self.done = False

    def _load_controller(self) -> None:
        pass

    async def _hands_off(self, stop: asyncio.Event) -> None:
        """A step test that cannot go on ends (exit 1) instead of waiting for a signal."""
        log.error("step test cannot go on (phase %s)", self.phase.value)
        stop.set()
        raise _Stop

    async def _wait_vehicle_s(self, duration_s: float, stop: asyncio.Event) -> bool:
        """Wait ``duration_s`` of vehicle time; False if the vehicle left OFFBOARD first."""
        t0 = self.vehicle_time_s
        await self._until(lambda: self.vehicle_time_s - t0 >= duration_s or not self._in_offboard(), stop)
        return self._in_offboard()

    async def _mission(self, stop: asyncio.Event) -> None:
        self._set_phase(Phase.STEP_TEST, f"{self.step_m:+g} m on {self.axis} after {self.before_s:g} s, then {self.after_s:g} s")
        assert self.setpoint is not None
        n, e, d = self.setpoint
        if not await self._wait_vehicle_s(self.before_s, stop):
            return
        self.setpoint = (n + self.step_m, e, d) if self.axis == "north" else (n, e + self.step_m, d)
        log.info("step: setpoint %s %+g m", self.axis, self.step_m)
        if not await self._wait_vehicle_s(self.after_s, stop):
            return
        log.info("step test complete")
        self.done = True
        stop.set()
