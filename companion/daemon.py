"""The per-vehicle daemon: vehicle link + team bus + control core.

Clock.  The control clock is the vehicle's own ``time_boot_ms`` from
LOCAL_POSITION_NED.  Each position sample that crosses the next control
deadline (every ``control.mpc.dt_s``) runs one control step and one share on
the team bus.  Each sample that crosses the next stream deadline (every
1/``setpoint_rate_hz``) sends the current setpoint.  So the daemon behaves
the same at any emulator ``--speedup``, and when telemetry stops, setpoints
stop too: the autopilot's own offboard-loss failover then holds the vehicle.

Autopilot.  The HEARTBEAT's ``autopilot`` field picks a profile
(``companion.autopilots``: PX4 OFFBOARD or ArduCopter GUIDED); every mode
number sent comes from it.  An unknown autopilot gets no mode, arming or any other
command (before its first HEARTBEAT is read, the daemon may ask for one with
REQUEST_MESSAGE, which every autopilot understands and which carries no mode).

Engagement, each step logged, each mode change confirmed from HEARTBEAT (never
from the ACK alone), each command retried a bounded number of times:

    wait_vehicle -> wait_position (SET_MESSAGE_INTERVAL, re-asked while absent)
      [-> wait_origin: GPS_GLOBAL_ORIGIN, for a latitude/longitude target]
      -> prestream (PX4: hold setpoints) -> request_mode (OFFBOARD or GUIDED)
      -> arm -> climb (ArduCopter: NAV_TAKEOFF first) -> encircle
    (engage: manual waits for the pilot to select the mode and arm instead)

A vehicle found armed, airborne and in the control mode (a restarted daemon)
is re-attached with a hold-here setpoint and no arming or climb.

While encircling:

* telemetry lost (no position for ``telemetry_timeout_s`` of wall time):
  stop commanding (no setpoint is sent on stale data); when it returns, fly
  on if the vehicle is still in the control mode, re-engage if it failed over
  to its hold mode while we were blind, otherwise treat it as an override.
* the vehicle left the control mode (the pilot or a GCS): stop sending
  setpoints; then ``after_override``: hands_off (default), wait_pilot or
  reengage.

SIGINT/SIGTERM: hold at the current position, ask for the profile's hold mode
(AUTO.LOITER / LOITER), exit 0.
"""

from __future__ import annotations

import asyncio
import dataclasses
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

from companion import autopilots, geo
from companion.config import CompanionConfig, expand_address
from companion.control.model import HorizontalState
from companion.control.polar import SingularPolarState, to_polar
from companion.link import codec
from companion.link.codec import M, Codec, CommandAck, GpsOrigin, Heartbeat, LocalPosition, StatusText, TeamShare
from companion.link.transport import Link, TeamBus, TlogWriter, UdpLink, make_link
from companion.sdnotify import ControlHealth, Notifier
from companion.team import TeamTable

log = logging.getLogger(__name__)

_RESULT_NAMES = {v: k.removeprefix("MAV_RESULT_") for k, v in vars(M).items() if k.startswith("MAV_RESULT_") and isinstance(v, int)}
AIRBORNE_M = 0.3  # armed and this high above the local origin: flying (no arming or takeoff needed)
_CONFIRMED_BY_HEARTBEAT = (M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM)
_TICK_S = 0.1  # wall-clock conditions (telemetry staleness) are checked at least this often
LINK_ID_VEHICLE, LINK_ID_TEAM = 0, 1  # MAVLink 2 signing link ids of the daemon's two links
# Vehicle-link messages dropped by the daemon itself (counted in ``stats``, shown in the status line).
_VEHICLE_DROPS = ("position_other_sysid", "position_out_of_order", "heartbeat_not_autopilot", "ack_not_ours")


class Phase(enum.Enum):
    WAIT_VEHICLE = "wait_vehicle"
    WAIT_POSITION = "wait_position"
    WAIT_ORIGIN = "wait_origin"
    PRESTREAM = "prestream"
    REQUEST_MODE = "request_mode"  # the profile's control mode: OFFBOARD, GUIDED
    WAIT_PILOT = "wait_pilot"
    ARM = "arm"
    CLIMB = "climb"
    ENCIRCLE = "encircle"
    STEP_TEST = "step_test"
    TELEMETRY_LOST = "telemetry_lost"  # no position: not commanding
    PILOT = "pilot"  # the vehicle left the control mode: the pilot has it
    REFUSED = "refused"  # unknown autopilot, or engagement gave up: hands off
    STOPPING = "stopping"


class _Stop(Exception):
    """The stop event fired while waiting."""


class _AutopilotChanged(Exception):
    """The vehicle's HEARTBEAT changed autopilot after the profile was picked: its modes cannot be read."""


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
        # MAVLink 2 signing per link (a key from the config, or none); each link its own link id.
        self.codec = Codec(sysid, codec.MAV_COMP_ID_ONBOARD_COMPUTER, cfg.vehicle_key, LINK_ID_VEHICLE)
        self.bus_codec = Codec(sysid, codec.MAV_COMP_ID_ONBOARD_COMPUTER, cfg.team_key, LINK_ID_TEAM)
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
        self.profile: autopilots.Profile | None = None
        self._autopilot_changed = False  # a HEARTBEAT with another autopilot after the profile was picked
        self._hold_tracking = False  # the hold setpoint follows the vehicle while it is not in the control mode
        self._target_placed = False  # a lat/lon target has been put into the local frame
        self._reengage_now = False  # after_override: reengage has waited its delay: take the vehicle back once
        self.origin: GpsOrigin | None = None
        self.mission = cfg.mission  # its target converted to the local frame when given as lat/lon
        self.position: LocalPosition | None = None
        self._last_position_wall = -math.inf
        self.vehicle_time_s: float | None = None
        self.vehicle_time_ms: int | None = None  # exact, for deadlines and stamps
        self.setpoint: tuple[float, float, float] | None = None  # north_m, east_m, down_m
        self.trajectory = None  # the trajectory interface: the reference sampled at each send while encircling
        self._last_sent: tuple[int, float, float] | None = None  # (vehicle ms, north_m, east_m) of the last setpoint sent
        self.interface: str = "position" if cfg.vehicle.interface == "auto" else cfg.vehicle.interface  # auto: set from the profile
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
        # systemd (Type=notify, WatchdogSec=): a no-op when not started by systemd.
        self.notifier = Notifier()
        self.control_health = ControlHealth(bound_ms=max(10 * self.dt_ms, 1000))  # vehicle ms without a tick

    # -- sending -------------------------------------------------------------

    def _send(self, frame: bytes) -> None:
        assert self.link is not None
        if self.link.send(frame) and self.tlog is not None:
            self.tlog.write(frame)

    def _command(self, command: int, *params: float) -> None:
        self._send(self.codec.command_long(self.sysid, codec.MAV_COMP_ID_AUTOPILOT1, command, *params))
        self.stats[f"cmd_{command}_sent"] += 1

    def _send_setpoint(self) -> None:
        """Send what is commanded now: a hold or the controller's setpoint, or a sample of its trajectory.

        The guards act here, on exactly what is sent: a setpoint of the controller moves at most
        ``max_setpoint_speed_m_s`` from the one sent before, and every setpoint stays within
        ``max_setpoint_offset_m`` of the vehicle; when either acts, the feed-forward is dropped
        (it would describe a motion the clipped position does not have).
        """
        if self.setpoint is None or self.vehicle_time_s is None:
            return
        n, e, d = self.setpoint
        vn = ve = an = ae = 0.0
        from_controller = self.phase is Phase.ENCIRCLE
        if from_controller and self.trajectory is not None:
            ref = self.trajectory.at(self.vehicle_time_s + self.cfg.control.trajectory.lead_s)
            n, e, vn, ve, an, ae = ref.north_m, ref.east_m, ref.vn_m_s, ref.ve_m_s, ref.an_m_s2, ref.ae_m_s2
        gn, ge = n, e
        if from_controller:
            gn, ge = self._slewed(gn, ge)
        gn, ge = self._bounded(self.position, gn, ge)
        if (gn, ge) != (n, e):
            n, e, vn, ve, an, ae = gn, ge, 0.0, 0.0, 0.0, 0.0
        self._last_sent = (self.vehicle_time_ms, n, e)
        if self.interface == "trajectory":
            mask = codec.TYPE_MASK_POSITION_VELOCITY_ACCEL
        else:
            mask = self.profile.type_mask if self.profile is not None else codec.TYPE_MASK_POSITION
        self._send(self.codec.position_target(self.vehicle_time_ms, self.sysid, codec.MAV_COMP_ID_AUTOPILOT1, n, e, d,
                                              vn, ve, 0.0, type_mask=mask, an_m_s2=an, ae_m_s2=ae))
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
                if msg.target_system in (0, self.sysid) and msg.sysid == self.sysid:
                    self.acks[msg.command] = msg.result
                    self._changed.set()
                    if msg.command in _CONFIRMED_BY_HEARTBEAT and msg.result == M.MAV_RESULT_ACCEPTED and self.profile is not None:
                        # The ACK proves nothing; the HEARTBEAT does, and comes at 1 Hz: ask for
                        # one now instead of waiting up to a second for the next (at most 4/s,
                        # so forged ACKs cannot turn into a command flood).
                        self._request_heartbeat(min_interval_s=0.25)
                else:
                    self.stats["ack_not_ours"] += 1
            elif isinstance(msg, GpsOrigin):
                self._on_origin(msg)
            elif isinstance(msg, StatusText):
                if msg.sysid == self.sysid:
                    # printable only: a newline or escape in the text must not forge log lines
                    log.info("vehicle says: %s", "".join(c if c.isprintable() else "?" for c in msg.text))

    def _on_heartbeat(self, hb: Heartbeat) -> None:
        if hb.sysid != self.sysid or hb.autopilot == M.MAV_AUTOPILOT_INVALID or hb.mav_type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER):
            # another system, or not the flight controller (GCS, companion, camera, gimbal...
            # send MAV_AUTOPILOT_INVALID): its custom_mode says nothing about the vehicle's mode
            self.stats["heartbeat_not_autopilot"] += 1
            return
        prev = self.heartbeat
        if prev is not None and hb.compid != prev.compid:
            self.stats["heartbeat_other_component"] += 1  # only the first autopilot component speaks for the vehicle
            return
        if self.profile is not None and hb.autopilot != self.profile.autopilot_id:
            # never re-read the vehicle's modes with another autopilot's numbers
            self.stats["heartbeat_autopilot_changed"] += 1
            if not self._autopilot_changed:
                self._autopilot_changed = True
                log.error("vehicle HEARTBEAT now says autopilot %d, not %s (%d): its modes can no longer be read; "
                          "stopping setpoints, hands off", hb.autopilot, self.profile.name, self.profile.autopilot_id)
                self.setpoint = None
                self._changed.set()
            return
        self.heartbeat = hb
        if isinstance(self.link, UdpLink):
            self.link.pin_peer()  # this datagram came from the flight controller
        if prev is None:
            log.info("vehicle %d: heartbeat, autopilot %d, type %d", hb.sysid, hb.autopilot, hb.mav_type)
        elif prev.custom_mode != hb.custom_mode or prev.armed != hb.armed:
            log.info("vehicle mode %s, %s", self._mode_name(hb), "armed" if hb.armed else "disarmed")
        self._changed.set()

    def _mode_name(self, hb: Heartbeat | None) -> str:
        return "unknown" if hb is None else autopilots.mode_name(hb.autopilot, hb.custom_mode)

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
        self._last_position_wall = time.monotonic()
        if self._hold_tracking and self.setpoint is not None and not self._in_control_mode():
            # waiting to be given the vehicle (prestream, mode request, the pilot): the hold
            # setpoint stays on it, so entering the control mode never pulls it back
            self.setpoint = (pos.north_m, pos.east_m, self.setpoint[2])
        self.vehicle_time_ms = t_ms
        self.vehicle_time_s = t_ms / 1000.0
        self._changed.set()
        if self.heartbeat is None and self.stats["heartbeat_requests"] < self.cfg.vehicle.command_retries:
            if self._request_heartbeat():
                self.stats["heartbeat_requests"] += 1
        if self._next_control_ms is None or t_ms >= self._next_control_ms:
            self._control_tick(t_ms, pos)
        if self._next_stream_ms is None or t_ms >= self._next_stream_ms:
            nxt = self._next_stream_ms
            self._next_stream_ms = nxt + self.stream_ms if nxt is not None and t_ms - nxt < self.stream_ms else t_ms + self.stream_ms
            self._send_setpoint()

    def _request_heartbeat(self, min_interval_s: float = 1.0) -> bool:
        """Ask for a HEARTBEAT (none yet, or to confirm a mode change), at most once per ``min_interval_s``.

        MAV_CMD_REQUEST_MESSAGE is common to every autopilot; no mode number is involved.
        """
        now = time.monotonic()
        if now - self._heartbeat_requested_wall >= min_interval_s:
            self._heartbeat_requested_wall = now
            self._command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HEARTBEAT)
            return True
        return False

    def _on_bus_data(self, data: bytes, stream: bool) -> None:
        for msg in self.bus_codec.decode(data):
            if not isinstance(msg, TeamShare):
                self.team.dropped["not_a_share"] += 1  # nothing else belongs on the team bus
            elif self.vehicle_time_s is None:
                self.team.dropped["no_clock_yet"] += 1
            else:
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
        tgt = self.mission.target
        p = None  # nothing true to share while a lat/lon target is not placed in our frame yet
        # Only a vehicle that encircles is a teammate: one climbing, waiting, or flown by its pilot
        # would be spaced around as if it circled with the team.
        if self.phase is Phase.ENCIRCLE and (not tgt.geodetic or self._target_placed):
            try:
                p = to_polar(own.north_m, own.east_m, own.vn_m_s, own.ve_m_s, tgt.north_m, tgt.east_m,
                             min_radius_m=self.cfg.control.min_radius_m)
            except SingularPolarState:
                pass
        share = None if p is None else (p.angle_rad, p.rate_rad_s, p.radius_m)
        mates = self.team.fresh(t)
        if self.phase is Phase.ENCIRCLE and self.controller is not None:
            try:
                out = self.controller.step(own, mates, t)
            except Exception:  # never leave the vehicle without a setpoint
                log.exception("control step failed: holding position")
                self.stats["control_errors"] += 1
                self.trajectory = None
                self.setpoint = (pos.north_m, pos.east_m, -self.cfg.vehicle.altitude_m)
                out = None
            if out is not None:
                self.last_output = out
                self.trajectory = out.trajectory  # sampled at every send until the next step
                self.setpoint = (out.setpoint_north_m, out.setpoint_east_m, -self.cfg.vehicle.altitude_m)
                if out.share is not None and p is not None:
                    share = out.share  # the trajectory interface: where the vehicle is, without the EKF's noise
        if share is not None and self.bus is not None:
            self.bus.send(self.bus_codec.team_share(self.cfg.team.name, t_ms * 1000, *share))
        self.tick_cpu_us_max = max(self.tick_cpu_us_max, (time.thread_time_ns() - cpu0) / 1000.0)

    def _slewed(self, n: float, e: float) -> tuple[float, float]:
        """Move the setpoint at most ``max_setpoint_speed_m_s`` from the one sent before (a guard, counted).

        In steady flight the setpoint moves at about the vehicle's speed and this never acts;
        it smooths the hand-over from a hold setpoint to the controller (engaging, re-attaching
        after a restart, re-engaging), where the first MPC setpoints would otherwise jump.  A
        setpoint sent longer than a control period ago (before a gap) is no reference.
        """
        if self._last_sent is None or self.vehicle_time_ms is None:
            return n, e
        t_ms, pn, pe = self._last_sent
        elapsed_ms = self.vehicle_time_ms - t_ms
        if not 0 <= elapsed_ms <= self.dt_ms:
            return n, e
        step = self.cfg.vehicle.max_setpoint_speed_m_s * elapsed_ms / 1000.0
        d = math.hypot(n - pn, e - pe)
        if d > step:
            self.stats["setpoint_slew_limited"] += 1
            return pn + (n - pn) * step / d, pe + (e - pe) * step / d
        return n, e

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
        """Wait (wall time) until ``pred()``; False on timeout; raises _Stop when stopping.

        ``pred`` is evaluated on every received message and at least every
        ``_TICK_S`` (for wall-clock conditions such as telemetry staleness).
        """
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
            wait_s = _TICK_S if remaining is None else min(remaining, _TICK_S)
            try:
                await asyncio.wait({waiter, stopper}, timeout=wait_s, return_when=asyncio.FIRST_COMPLETED)
            finally:
                waiter.cancel()
                stopper.cancel()

    def _hold_here(self, down_m: float | None = None, track: bool = False) -> None:
        """Hold setpoint at the vehicle; with ``track`` it follows the vehicle until the control mode is entered."""
        p = self.position
        assert p is not None
        self.setpoint = (p.north_m, p.east_m, p.down_m if down_m is None else down_m)
        self._hold_tracking = track

    def _in_control_mode(self) -> bool:
        """In the profile's control mode (PX4 OFFBOARD, ArduCopter GUIDED)."""
        hb, pr = self.heartbeat, self.profile
        return hb is not None and pr is not None and not self._autopilot_changed and pr.in_control_mode(hb.custom_mode)

    def _armed(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.armed)

    def _airborne(self) -> bool:
        return self._armed() and self.position is not None and -self.position.down_m >= AIRBORNE_M

    def _telemetry_stale(self) -> bool:
        return time.monotonic() - self._last_position_wall > self.cfg.vehicle.telemetry_timeout_s

    async def _confirmed(self, what: str, command: int, params: tuple[float, ...], pred: Callable[[], bool], stop: asyncio.Event,
                         attempts: int | None = None, evidence: str = "heartbeat") -> bool:
        """Send a command until HEARTBEAT (or telemetry: ``evidence``) shows its effect; bounded retries; the ACK is only logged."""
        v = self.cfg.vehicle
        attempts = attempts or v.command_retries
        for attempt in range(1, attempts + 1):
            if self._autopilot_changed:
                raise _AutopilotChanged
            if pred():
                return True
            log.info("%s (attempt %d/%d)", what, attempt, attempts)
            self.acks.pop(command, None)
            self._command(command, *params)
            if await self._until(pred, stop, v.command_retry_interval_s):
                log.info("%s: confirmed by %s", what, evidence)
                return True
            ack = self.acks.get(command)
            log.warning("%s: %s does not show it yet (ACK: %s)", what, evidence, "none" if ack is None else _RESULT_NAMES.get(ack, str(ack)))
        log.error("%s: not confirmed after %d attempts", what, attempts)
        return False

    def _pick_profile(self) -> str:
        """The profile for the vehicle's HEARTBEAT; '' or why there is none."""
        hb = self.heartbeat
        assert hb is not None
        prof, why = autopilots.profile_for(hb.autopilot, hb.mav_type)
        want = self.cfg.vehicle.autopilot
        if prof is not None and want != "detect" and prof.name != want:
            prof, why = None, f"configured vehicle.autopilot: {want}, but the HEARTBEAT says {prof.name}"
        self.profile = prof
        if prof is not None and self.cfg.vehicle.interface == "auto":
            self.interface = prof.default_interface
        return why

    async def _engage(self, stop: asyncio.Event) -> None:
        self._set_phase(Phase.WAIT_VEHICLE)
        await self._until(lambda: self.heartbeat is not None, stop)
        why = self._pick_profile()
        if self.profile is None:
            self._set_phase(Phase.REFUSED, f"{why}; sending no commands")
            await self._hands_off(stop)
        pr = self.profile
        log.info("autopilot profile %s: control mode %s, hold mode %s; %s setpoints%s", pr.name, pr.control_mode_name, pr.hold_mode_name,
                 self.interface, " (position + velocity + acceleration)" if self.interface == "trajectory" else "")
        self._set_phase(Phase.WAIT_POSITION)
        await self._request_position_stream(stop)
        if self.cfg.mission.target.geodetic:
            await self._resolve_target(stop)
        try:
            while True:
                if not await self._take_control(stop):
                    continue
                why = await self._mission(stop)
                if stop.is_set():
                    raise _Stop
                if why == "telemetry_lost" and await self._telemetry_lost(stop):
                    continue
                await self._after_override(stop)
        except _AutopilotChanged:
            self.setpoint = None
            self._set_phase(Phase.REFUSED, "the vehicle's HEARTBEAT changed autopilot; sending no commands")
            await self._hands_off(stop)

    async def _request_position_stream(self, stop: asyncio.Event) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED, then wait for the stream.

        An autopilot that accepted the request (ACK) but sends nothing yet has no EKF origin:
        ArduPilot sends no local position before (25-40 s after boot at speedup 1, after a GPS
        fix).  That is a normal state, said once and then every ``stream_wait_report_s``; only
        after ``stream_wait_warn_s`` without a position does it become a warning.  No answer at
        all (or a refusal) is re-asked a bounded number of times, and then it is an error: the
        request does not reach the autopilot, or the link is not its companion port.
        """
        v = self.cfg.vehicle
        interval_us = round(1e6 / v.position_rate_hz)
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        attempts, accepted_at, next_report, warned, gave_up = 0, None, 0.0, False, False
        has_position = lambda: self.position is not None  # noqa: E731
        while True:
            ack = self.acks.get(M.MAV_CMD_SET_MESSAGE_INTERVAL)
            if accepted_at is None and ack == M.MAV_RESULT_ACCEPTED:
                accepted_at = loop.time()
                log.info("the autopilot accepted the LOCAL_POSITION_NED stream (%g Hz); waiting for its EKF to have an "
                         "origin (no local position before it: ArduPilot needs a GPS fix, 25-40 s after boot)", v.position_rate_hz)
                next_report = accepted_at + v.stream_wait_report_s
            if accepted_at is None and not gave_up:
                if attempts == v.command_retries:
                    gave_up = True
                    self.stats["position_stream_missing"] += 1
                    log.error("no LOCAL_POSITION_NED and %s after %d requests: the request does not reach the autopilot, "
                              "or this is not its companion link; nothing engaged, listening for positions",
                              "no answer" if ack is None else f"ACK {_RESULT_NAMES.get(ack, str(ack))}", attempts)
                else:
                    if attempts:
                        self.stats["position_stream_missing"] += 1
                        log.warning("no LOCAL_POSITION_NED %g s after asking and %s (attempt %d/%d): asking again", v.stream_timeout_s,
                                    "no answer" if ack is None else f"ACK {_RESULT_NAMES.get(ack, str(ack))}", attempts, v.command_retries)
                    attempts += 1
                    self.acks.pop(M.MAV_CMD_SET_MESSAGE_INTERVAL, None)
                    self._command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, interval_us)
            if await self._until(has_position, stop, v.stream_timeout_s):
                if accepted_at is not None or attempts > 1:
                    log.info("LOCAL_POSITION_NED arriving, %.1f s after the first request", loop.time() - t0)
                return
            now = loop.time()
            if accepted_at is not None and now >= next_report:
                waited = now - accepted_at
                next_report = now + v.stream_wait_report_s
                if waited >= v.stream_wait_warn_s and not warned:
                    warned = True
                    log.warning("still no LOCAL_POSITION_NED %.0f s after the autopilot accepted the stream: check its GPS fix "
                                "and EKF (a vehicle indoors or without GPS never has an origin); nothing engaged", waited)
                elif not warned:
                    log.info("waiting for the EKF origin: no local position yet, %.0f s after the stream was accepted", waited)

    async def _resolve_target(self, stop: asyncio.Event) -> None:
        """A geodetic target: ask for GPS_GLOBAL_ORIGIN until it comes; the target is then known locally."""
        v = self.cfg.vehicle
        self._set_phase(Phase.WAIT_ORIGIN, "the target is given as latitude/longitude")
        self._place_target()  # an origin heard before the profile was known; later ones: _on_origin
        for attempt in range(1, v.command_retries + 1):
            if self._target_placed:
                return
            log.info("asking for GPS_GLOBAL_ORIGIN (attempt %d/%d)", attempt, v.command_retries)
            self._command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
            if await self._until(lambda: self._target_placed, stop, v.command_retry_interval_s):
                return
            self.stats["origin_missing"] += 1
        log.error("no GPS_GLOBAL_ORIGIN after %d requests: the lat/lon target cannot be placed; "
                  "nothing engaged, listening for one", v.command_retries)
        await self._until(lambda: self._target_placed, stop)

    def _on_origin(self, o: GpsOrigin) -> None:
        if o.sysid != self.sysid or self.origin == o:
            return
        if self.origin is not None:
            log.warning("vehicle EKF origin moved: %.7f, %.7f -> %.7f, %.7f", self.origin.lat_deg, self.origin.lon_deg, o.lat_deg, o.lon_deg)
        self.origin = o
        self._place_target()
        self._changed.set()

    def _place_target(self) -> None:
        """A lat/lon target in this vehicle's local frame, with its autopilot's own projection."""
        o, tgt, pr = self.origin, self.cfg.mission.target, self.profile
        if o is None or pr is None or not tgt.geodetic:
            return
        n, e = geo.PROJECTIONS[pr.projection].forward(o.lat_deg, o.lon_deg, tgt.lat_deg, tgt.lon_deg)
        self.mission = dataclasses.replace(self.cfg.mission, target=dataclasses.replace(tgt, north_m=n, east_m=e))
        if self.controller is not None:
            self.controller.mission = self.mission
        self._target_placed = True
        log.info("target %.7f, %.7f is %.2f m north, %.2f m east of this vehicle's origin %.7f, %.7f (%s projection)",
                 tgt.lat_deg, tgt.lon_deg, n, e, o.lat_deg, o.lon_deg, pr.projection)

    async def _take_control(self, stop: asyncio.Event) -> bool:
        """From whatever the vehicle is doing, reach: control mode, armed, at altitude.

        Returns False to start over (the vehicle left the control mode while
        climbing and the override policy allows another try); hands off when
        engagement fails.
        """
        v, pr = self.cfg.vehicle, self.profile
        assert pr is not None and self.position is not None
        if self._in_control_mode() and self._airborne():
            # a restarted daemon: the vehicle still flies the last setpoints (ArduPilot), or
            # PX4 has not failed over yet.  Hold here (no jump) and fly on.
            log.info("re-attaching: vehicle already in %s, armed, airborne at %.2f m", pr.control_mode_name, -self.position.down_m)
            self._hold_here()
            self._load_controller()
        else:
            if self._autopilot_changed:
                raise _AutopilotChanged
            mode = self.heartbeat.custom_mode
            if self._airborne() or self.stats["overrides"]:
                # Someone else has (or had) the vehicle.  Take it only from our own failover
                # (PX4's hold after our setpoints stopped) or when after_override says so;
                # never out of a return or a landing, never re-arm what the pilot disarmed.
                ours = pr.failover_mode_name is not None and pr.in_hold_mode(mode) and self._airborne()
                if pr.in_failsafe_mode(mode) or not self._armed():
                    why = "returning or landing" if pr.in_failsafe_mode(mode) else "disarmed after an override"
                    self._set_phase(Phase.PILOT, f"vehicle {why} ({self._mode_name(self.heartbeat)}): not taking it; hands off")
                    await self._hands_off(stop)
                if not ours and not self._reengage_now:
                    await self._after_override(stop)
                    return False
                self._reengage_now = False
                log.info("vehicle armed and airborne in %s: taking it back", self._mode_name(self.heartbeat))
                self._load_controller()  # no climb to hide the load behind
            if pr.needs_prestream:
                # PX4 accepts OFFBOARD only after a setpoint stream (also when the pilot selects it);
                # hold-here setpoints are harmless outside OFFBOARD
                self._hold_here(track=True)
                start = self.vehicle_time_s
                self._set_phase(Phase.PRESTREAM, f"hold setpoints for {v.prestream_s:g} s")
                mode0 = self.heartbeat.custom_mode
                await self._until(lambda: self.vehicle_time_s - start >= v.prestream_s or self.heartbeat.custom_mode != mode0, stop)
                if v.engage == "auto" and self.heartbeat.custom_mode != mode0 and not self._in_control_mode():
                    await self._after_override(stop)  # the pilot (or a GCS) changed the mode meanwhile
                    return False
        if v.engage == "manual" and not (self._in_control_mode() and self._armed()):
            self._set_phase(Phase.WAIT_PILOT, f"engage: manual; waiting for the pilot to select {pr.control_mode_name} and arm")
            await self._until(lambda: (self._in_control_mode() and self._armed()), stop)
        elif v.engage == "auto":
            self._set_phase(Phase.REQUEST_MODE, f"{pr.control_mode_name} ({pr.name})")
            mode0 = self.heartbeat.custom_mode
            changed = lambda: self.heartbeat.custom_mode != mode0  # noqa: E731
            entered = await self._confirmed(f"request {pr.control_mode_name}", M.MAV_CMD_DO_SET_MODE, pr.control_mode_params,
                                            lambda: self._in_control_mode() or changed(), stop)
            if entered and not self._in_control_mode():
                await self._after_override(stop)  # another mode was selected meanwhile: not ours to override
                return False
            if not entered:
                self.setpoint = None
                self._set_phase(Phase.REFUSED, f"vehicle would not enter {pr.control_mode_name}; hands off")
                await self._hands_off(stop)
            if not self._armed():
                self._set_phase(Phase.ARM)
                armed = await self._confirmed("arm", M.MAV_CMD_COMPONENT_ARM_DISARM, (1,),
                                              lambda: self._armed() or not self._in_control_mode(), stop,
                                              attempts=max(v.command_retries, pr.min_arm_attempts))
                if armed and not self._in_control_mode():
                    await self._after_override(stop)  # the pilot left the mode while we were arming
                    return False
                if not armed:
                    self.setpoint = None
                    self._set_phase(Phase.REFUSED, "vehicle would not arm; hands off")
                    await self._hands_off(stop)
        # Load the control core now (needed at encircle): where many daemons start at
        # once it then does not compete with their first setpoints.
        self._load_controller()
        return await self._climb(stop)

    async def _climb(self, stop: asyncio.Event) -> bool:
        v, pr = self.cfg.vehicle, self.profile
        at_alt = lambda: abs(self.position.down_m + v.altitude_m) <= v.climb_tolerance_m  # noqa: E731
        t_climb = self.vehicle_time_s
        self._set_phase(Phase.CLIMB, f"to {v.altitude_m:g} m")
        if pr.takeoff_command and not self._airborne():
            # ArduCopter: no targets until NAV_TAKEOFF has lifted it (targets would not move it)
            self.setpoint = None
            ok = await self._confirmed(f"take off to {v.altitude_m:g} m", M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, math.nan, math.nan, v.altitude_m),
                                       lambda: self._airborne() or not self._in_control_mode(), stop, evidence="altitude")
            if not ok and self._in_control_mode():
                self._set_phase(Phase.REFUSED, "vehicle would not take off; hands off")
                await self._hands_off(stop)
        if self._in_control_mode():
            self._hold_here(-v.altitude_m)
            await self._until(
                lambda: at_alt() or not self._in_control_mode() or self.vehicle_time_s - t_climb > v.climb_timeout_s
                or self._telemetry_stale(), stop
            )
            if self._telemetry_stale():
                if await self._telemetry_lost(stop):
                    return False  # start over from what the vehicle does now
                await self._after_override(stop)
                return False
            if self._in_control_mode() and not at_alt():
                log.warning("climb: altitude not reached in %g s (at %.2f m); going on anyway", v.climb_timeout_s, -self.position.down_m)
        if not self._in_control_mode():
            self._set_phase(Phase.PILOT, f"vehicle left {pr.control_mode_name} ({self._mode_name(self.heartbeat)}) while climbing")
            self.setpoint = None
            await self._after_override(stop)
            return False
        return True

    async def _telemetry_lost(self, stop: asyncio.Event) -> bool:
        """No position for ``telemetry_timeout_s``: stop commanding; True to re-engage when it is back."""
        v, pr = self.cfg.vehicle, self.profile
        self.setpoint = None  # nothing is sent on stale data, and nothing stale when it returns
        self.stats["telemetry_lost"] += 1
        self._set_phase(Phase.TELEMETRY_LOST, f"no position for {v.telemetry_timeout_s:g} s: not commanding; "
                        + ("the vehicle's offboard-loss failover holds it" if pr.failover_mode_name else "the vehicle holds its last target"))
        t0 = time.monotonic()
        await self._until(lambda: not self._telemetry_stale(), stop)
        log.info("telemetry back after %.1f s; vehicle %s, %s", time.monotonic() - t0, self._mode_name(self.heartbeat),
                 "armed" if self._armed() else "disarmed")
        if self._in_control_mode() and self._armed():
            return True
        hb = self.heartbeat
        if self._armed() and pr.failover_mode_name and hb is not None and pr.in_hold_mode(hb.custom_mode):
            log.info("vehicle failed over to %s while we could not see it (our setpoints stopped): re-engaging", pr.failover_mode_name)
            return True
        log.warning("vehicle is in %s after the telemetry loss: taken as an override", self._mode_name(hb))
        return False

    async def _after_override(self, stop: asyncio.Event) -> None:
        """The vehicle left the control mode while we could see it: the pilot (or a GCS) has it."""
        v, pr = self.cfg.vehicle, self.profile
        self.setpoint = None
        self.stats["overrides"] += 1
        mode = self._mode_name(self.heartbeat)
        if v.after_override == "hands_off":
            self._set_phase(Phase.PILOT, f"vehicle left {pr.control_mode_name} ({mode}): not fighting the pilot, hands off")
            await self._hands_off(stop)
        if v.after_override == "wait_pilot":
            self._hold_here(track=True)
            self._set_phase(Phase.PILOT, f"vehicle left {pr.control_mode_name} ({mode}); flying again when the pilot selects it")
            await self._until(lambda: (self._in_control_mode() and self._armed()), stop)
            return
        if self.stats["reengagements"] >= v.reengage_max:
            self._set_phase(Phase.PILOT, f"vehicle left {pr.control_mode_name} ({mode}); re-engaged {v.reengage_max} times already: hands off")
            await self._hands_off(stop)
        self._set_phase(Phase.PILOT, f"vehicle left {pr.control_mode_name} ({mode}); re-engaging in {v.reengage_delay_s:g} s (after_override: reengage)")
        await self._until(lambda: False, stop, v.reengage_delay_s)
        self.stats["reengagements"] += 1
        self._reengage_now = True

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
            from companion.control.controller import make_controller

            return make_controller(self.interface, self.sysid, self.mission, self.cfg.model, self.cfg.control)

        self._controller_task = asyncio.ensure_future(asyncio.to_thread(build))

    async def _mission(self, stop: asyncio.Event) -> str:
        """What to fly once engaged; returns why it ended: 'left_mode' or 'telemetry_lost'."""
        assert self._controller_task is not None
        if not self._controller_task.done():
            log.info("waiting for the control core to load")
        if self.controller is None:
            self.controller = await self._controller_task
            self.controller.mission = self.mission
            # Everything loaded so far lives for the whole flight: keep it out of the
            # cyclic GC, whose full passes over it took ~10 ms in the loop thread.
            gc.freeze()
        self.controller.reset()  # no estimate carried over from before a gap
        self.trajectory = None
        self._set_phase(Phase.ENCIRCLE)
        await self._until(lambda: not self._in_control_mode() or self._telemetry_stale(), stop)
        return "left_mode" if not self._in_control_mode() else "telemetry_lost"

    async def _shutdown(self) -> None:
        """Hold where we are, then hand the vehicle to the profile's hold mode (confirmed) before exiting."""
        was = self.phase
        self._set_phase(Phase.STOPPING)
        pr = self.profile
        if (pr is None or self._autopilot_changed or self.position is None
                or was in (Phase.PILOT, Phase.REFUSED, Phase.TELEMETRY_LOST) or not self._in_control_mode()):
            return
        self._hold_here()
        self._send_setpoint()
        never = asyncio.Event()
        t0 = self.vehicle_time_s
        try:
            await self._until(lambda: self.vehicle_time_s - t0 >= 0.3, never, 1.0)
            for attempt in range(3):
                self._command(M.MAV_CMD_DO_SET_MODE, *pr.hold_mode_params)
                if await self._until(lambda: not self._in_control_mode(), never, 0.5):
                    log.info("vehicle holding in %s", self._mode_name(self.heartbeat))
                    return
        except _Stop:
            pass
        log.warning("vehicle did not confirm %s; %s", pr.hold_mode_name,
                    "its offboard-loss failover will hold it" if pr.failover_mode_name else "it holds the last (hold-here) target")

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

    async def _notify_loop(self, stop: asyncio.Event) -> None:
        """STATUS= on phase changes; WATCHDOG=1 every WatchdogSec/2 while the control path is alive.

        It runs on the event loop that runs the control ticks, so a blocked loop
        stops the pings by itself; ``control_health`` stops them when telemetry
        arrives but control ticks do not follow.
        """
        n = self.notifier
        ping_every_s = None if n.watchdog_interval_s is None else n.watchdog_interval_s / 2
        loop = asyncio.get_running_loop()
        next_ping = loop.time()
        status = None
        withheld = False
        while not stop.is_set():
            t = self.vehicle_time_s
            text = f"phase {self.phase.value}, team {self.team.size(t) if t is not None else 1}"
            if text != status:
                n.notify(f"STATUS={text}")
                status = text
            now = loop.time()
            if ping_every_s is not None and now >= next_ping:
                next_ping = max(next_ping + ping_every_s, now)
                if self.control_health.check(self.vehicle_time_ms, self.stats["control_ticks"]):
                    n.notify("WATCHDOG=1")
                    self.stats["watchdog_pings"] += 1
                    if withheld:
                        log.warning("control ticks running again: watchdog pings resumed")
                    withheld = False
                else:
                    self.stats["watchdog_withheld"] += 1
                    if not withheld:
                        log.error("telemetry arrives but no control tick for %d ms of vehicle time: "
                                  "withholding the watchdog ping (systemd will restart the service)", self.control_health.bound_ms)
                    withheld = True
            wait_s = 0.5 if ping_every_s is None else max(0.0, min(0.5, next_ping - loop.time()))
            try:
                async with asyncio.timeout(wait_s):
                    await stop.wait()
            except TimeoutError:
                pass

    def status_line(self) -> str:
        out, t = self.last_output, self.vehicle_time_s
        n = self.team.size(t) if t is not None else 1
        parts = [f"phase {self.phase.value}", f"team {n}"]
        if out is not None and out.polar is not None:
            p, nb = out.polar, out.neighbours
            parts.append(f"r {p.radius_m:.3f} m rate {p.rate_rad_s:.4f} rad/s")
            if nb is not None and nb.n_vehicles > 1:
                parts.append(f"gaps ahead {nb.gap_ahead_rad:.3f} behind {nb.gap_behind_rad:.3f} rad")
            if out.trajectory is not None:
                parts.append(f"tracking offset radial {out.offset_radial_m:+.3f} along {out.offset_along_m:+.3f} "
                             f"north {out.offset_north_m:+.3f} east {out.offset_east_m:+.3f} m")
            elif self.cfg.control.disturbance_observer.enabled:
                parts.append(f"disturbance radial {out.disturbance_radial_m_s2:+.3f} tangential {out.disturbance_tangential_m_s2:+.3f} m/s^2")
        drops = dict(self.team.dropped)
        drops |= {f"vehicle_{k}": v for k, v in self.codec.rx_errors.items()}
        drops |= {f"vehicle_{k}": self.stats[k] for k in _VEHICLE_DROPS if self.stats[k]}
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
            "bus_faults": self.bus.fault_counts() if self.bus is not None else {},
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
            self.bus = TeamBus(t.broadcast_address, t.port, self._on_bus_data, t.bind_address, t.faults, lambda: self.vehicle_time_s)
            await self.bus.open()
            log.info("companion %d: vehicle link %s (%s), team %r on %s:%d (%s)", self.sysid, self.url, _signing(self.codec),
                     t.name, t.broadcast_address, t.port, _signing(self.bus_codec))
        else:
            log.info("companion %d: vehicle link %s (%s; not joining the team)", self.sysid, self.url, _signing(self.codec))
        if self.notifier.enabled:
            self.notifier.notify("READY=1", f"STATUS=phase {self.phase.value}")
            wd = self.notifier.watchdog_interval_s
            log.info("systemd notified: ready%s", f"; watchdog {wd:g} s, pinged every {wd / 2:g} s" if wd else "")
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._heartbeat_loop(stop), name="heartbeat")
                tg.create_task(self._status_loop(stop), name="status")
                if self.notifier.enabled:
                    tg.create_task(self._notify_loop(stop), name="sd_notify")
                failure: BaseException | None = None
                try:
                    await self._engage(stop)
                except _Stop:
                    pass
                except Exception as exc:  # a bug must still leave the vehicle holding
                    log.exception("engagement failed: holding the vehicle, then exiting 1")
                    failure = exc
                self.notifier.notify("STOPPING=1", "STATUS=stopping: handing the vehicle to hold")
                await self._shutdown()
                stop.set()
                if failure is not None:
                    raise failure
        finally:
            self.notifier.close()
            self.link.close()
            if self.bus is not None:
                self.bus.close()
            if self.tlog is not None:
                self.tlog.close()
            print("companion stats " + json.dumps(self.final_stats()), file=sys.stderr, flush=True)


def _signing(cd: Codec) -> str:
    if cd.signing_key is None:
        return "unsigned"
    from companion.link.signing import fingerprint

    return f"signed, key {fingerprint(cd.signing_key)}"


class StepTest(Daemon):  # flies no encirclement: never loads the control core
    """``companion steptest``: engage, hold, step each axis in turn, record, hand back to hold.

    ``axis`` is ``north``, ``east`` or ``both``.  Both: hold ``before_s``,
    step north by ``step_m`` and record ``after_s``, then step east by
    ``step_m`` (north staying where it is) and record ``after_s`` more, all in
    one flight and one tlog.  (A second run would have to take the vehicle
    back from the hold mode the first left it in, which ArduCopter's LOITER
    rightly forbids: the daemon reads it as the pilot's mode.)

    The record is the daemon's tlog: setpoints as sent (stamped with the
    vehicle clock) and positions as received, which ``companion identify
    PATH.tlog`` fits.
    """

    AXES = {"north": ("north",), "east": ("east",), "both": ("north", "east")}  # what ``axis`` steps, in order

    def __init__(self, sysid: int, cfg: CompanionConfig, tlog_path: str, axis: str, step_m: float,
                 before_s: float = 3.0, after_s: float = 15.0) -> None:
        if axis not in self.AXES:
            raise ValueError(f"axis must be one of {', '.join(self.AXES)}, got {axis!r}")
        Path(tlog_path).unlink(missing_ok=True)  # one step test per file (the daemon's own tlog appends)
        super().__init__(sysid, cfg, tlog_path=tlog_path, join_team=False)
        self.axis, self.step_m, self.before_s, self.after_s = axis, step_m, before_s, after_s
        self.steps_done: list[str] = []  # the axes stepped and recorded for after_s, in order
        self.done = False
        # What identify fits is the response to a position step: the position interface's
        # setpoints, whatever the config flies otherwise.
        self.interface = "position"

    def _pick_profile(self) -> str:
        why = super()._pick_profile()
        self.interface = "position"
        return why

    def _load_controller(self) -> None:
        pass

    async def _hands_off(self, stop: asyncio.Event) -> None:
        """A step test that cannot go on ends (exit 1) instead of waiting for a signal."""
        log.error("step test cannot go on (phase %s)", self.phase.value)
        stop.set()
        raise _Stop

    async def _wait_vehicle_s(self, duration_s: float, stop: asyncio.Event) -> bool:
        """Wait ``duration_s`` of vehicle time; False if the vehicle left the control mode first."""
        t0 = self.vehicle_time_s
        await self._until(lambda: self.vehicle_time_s - t0 >= duration_s or not self._in_control_mode(), stop)
        return self._in_control_mode()

    async def _mission(self, stop: asyncio.Event) -> str:
        axes = self.AXES[self.axis]
        self._set_phase(Phase.STEP_TEST, f"{self.step_m:+g} m on {' then '.join(axes)} after {self.before_s:g} s, "
                        f"{self.after_s:g} s each")
        assert self.setpoint is not None
        if not await self._wait_vehicle_s(self.before_s, stop):
            return "left_mode"
        for axis in axes:
            n, e, d = self.setpoint  # the previous step stays where it is
            self.setpoint = (n + self.step_m, e, d) if axis == "north" else (n, e + self.step_m, d)
            log.info("step: setpoint %s %+g m at vehicle time %.2f s", axis, self.step_m, self.vehicle_time_s)
            if not await self._wait_vehicle_s(self.after_s, stop):
                return "left_mode"
            self.steps_done.append(axis)
        log.info("step test complete: %s recorded", ", ".join(self.steps_done))
        self.done = True
        stop.set()
        return "done"
