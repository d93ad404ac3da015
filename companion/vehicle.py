"""One vehicle as the daemon knows it: what its flight controller says, and how to ask it things.

``VehicleSession`` takes the vehicle link's bytes (``on_data``) and keeps the latest of what
matters: the flight controller's HEARTBEAT (only the first autopilot component of our sysid
speaks for the vehicle; a changed ``autopilot`` stops every command), its LOCAL_POSITION_NED
(in order, on its own clock ``time_boot_ms``), its EKF origin, the ACKs (logged, never
trusted).  What is malformed or not from its flight controller is counted and dropped
(``VEHICLE_DROPS``); any other message goes to ``on_other`` (the daemon's mission desk: a
ground station's requests the autopilot routes here), and the autopilot's other streams are
ignored.  It pins the flight controller as the link's
peer on its first HEARTBEAT, picks the autopilot profile from it, and sends commands: one at a
time, or ``confirmed`` -- re-sent a bounded number of times until the HEARTBEAT (or the
telemetry) shows their effect.

The wall clock (telemetry staleness, retry intervals, rate limits) is the injected ``Clock``;
the vehicle's own clock is ``time_boot_ms``.  No sockets: the daemon gives it a ``transmit``
callable and wires ``on_position`` / ``on_origin`` / ``on_reboot`` to the control loop.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections import Counter
from typing import Callable

from companion import autopilots
from companion.clock import Clock
from companion.config import VehicleLinkSettings
from companion.link import codec
from companion.link.codec import M, Codec, CommandAck, EkfStatus, GpsOrigin, Heartbeat, LocalPosition, StatusText, Timesync
from companion.link.latency import LinkDelay

log = logging.getLogger(__name__)

ESTIMATOR_REPORT_HZ = 5.0  # EKF_STATUS_REPORT asked for at this rate (ArduPilot: a 3 m GPS glitch shows on the first one)

AIRBORNE_M = 0.3  # armed and this high above the local origin: flying (no arming or takeoff needed)
TICK_S = 0.1  # wall-clock conditions (telemetry staleness) are checked at least this often
_CONFIRMED_BY_HEARTBEAT = (M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM)
RESULT_NAMES = {v: k.removeprefix("MAV_RESULT_") for k, v in vars(M).items() if k.startswith("MAV_RESULT_") and isinstance(v, int)}
# Vehicle-link messages dropped by the session itself (counted in ``stats``, shown in the status line).
VEHICLE_DROPS = ("position_other_sysid", "position_out_of_order", "heartbeat_not_autopilot", "ack_not_ours",
                 "timesync_not_autopilot")


class Stopped(Exception):
    """The stop flag was set while waiting."""


class AutopilotChanged(Exception):
    """The vehicle's HEARTBEAT changed autopilot after the profile was picked: its modes cannot be read."""


def ack_name(result: int | None) -> str:
    return "none" if result is None else RESULT_NAMES.get(result, str(result))


class VehicleSession:
    def __init__(self, sysid: int, settings: VehicleLinkSettings, codec_: Codec, transmit: Callable[[bytes], None],
                 clock: Clock, stop: asyncio.Event, stats: Counter[str] | None = None) -> None:
        self.sysid = sysid
        self.settings = settings
        self.codec = codec_
        self.transmit = transmit
        self.clock = clock
        self.stop = stop
        self.stats: Counter[str] = stats if stats is not None else Counter()
        self.changed = asyncio.Event()  # set on every state change: what waits re-checks its condition
        self.heartbeat: Heartbeat | None = None
        self.heartbeat_wall = -math.inf  # when the flight controller's last HEARTBEAT came (the clock)
        self.profile: autopilots.Profile | None = None
        self.autopilot_changed = False  # a HEARTBEAT with another autopilot after the profile was picked
        self.position: LocalPosition | None = None
        self.last_position_wall = -math.inf
        self.vehicle_time_ms: int | None = None  # exact, for deadlines and stamps
        self.origin: GpsOrigin | None = None
        self.acks: dict[int, int] = {}  # last COMMAND_ACK result per command (logged, never trusted)
        self.estimator_wall = -math.inf  # when the autopilot's last estimator report came (the clock)
        # From a position sample to the vehicle acting on what was computed from it (TIMESYNC).
        self.link_delay = LinkDelay()
        self._heartbeat_requested_wall = -math.inf
        # wired by the daemon
        self.pin_peer: Callable[[], None] | None = None  # the link's: this datagram came from the flight controller
        self.on_position: Callable[[LocalPosition], None] | None = None
        self.on_origin: Callable[[GpsOrigin], None] | None = None
        self.on_estimator: Callable[[EkfStatus], None] | None = None  # the autopilot's EKF_STATUS_REPORT
        # Every other message on the vehicle link (a ground station's, routed by the autopilot); what it returns is not used.
        self.on_other: Callable[[object], object] | None = None
        self.on_reboot: Callable[[], None] | None = None  # the vehicle's clock went back
        self.on_autopilot_changed: Callable[[], None] | None = None

    @property
    def vehicle_time_s(self) -> float | None:
        return None if self.vehicle_time_ms is None else self.vehicle_time_ms / 1000.0

    def vehicle_time_known_s(self) -> float:
        """``vehicle_time_s`` once a position came (the engagement's waits): from then on it is never None again."""
        t = self.vehicle_time_s
        if t is None:
            raise RuntimeError("no LOCAL_POSITION_NED yet: the vehicle's clock is not known")
        return t

    # -- sending ---------------------------------------------------------------

    def command(self, command: int, *params: float) -> None:
        self.transmit(self.codec.command_long(self.sysid, codec.MAV_COMP_ID_AUTOPILOT1, command, *params))
        self.stats[f"cmd_{command}_sent"] += 1

    def request_heartbeat(self, min_interval_s: float = 1.0) -> bool:
        """Ask for a HEARTBEAT (none yet, or to confirm a mode change), at most once per ``min_interval_s``.

        MAV_CMD_REQUEST_MESSAGE is common to every autopilot; no mode number is involved.
        """
        now = self.clock.now()
        if now - self._heartbeat_requested_wall >= min_interval_s:
            self._heartbeat_requested_wall = now
            self.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HEARTBEAT)
            return True
        return False

    def want_estimator_reports(self) -> bool:
        """Ask for the autopilot's estimator reports (its profile's ``estimator_report_id``) at
        ``ESTIMATOR_REPORT_HZ``, unless one came within the last second; True when asked."""
        pr = self.profile
        if pr is None or pr.estimator_report_id is None or self.clock.now() - self.estimator_wall < 1.0:
            return False
        self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, pr.estimator_report_id, round(1e6 / ESTIMATOR_REPORT_HZ))
        self.stats["estimator_reports_requested"] += 1
        return True

    def request_timesync(self, sample_ms: int) -> None:
        """After the setpoint computed from the sample ``sample_ms``: measure the link's delay (at most 1/s).

        TIMESYNC is answered by PX4 and ArduPilot alike (``companion.link.latency``).
        """
        ts1 = self.link_delay.request(sample_ms)
        if ts1 is not None:
            self.transmit(self.codec.timesync(0, ts1))
            self.stats["timesync_sent"] += 1

    # -- receiving -------------------------------------------------------------

    def on_data(self, data: bytes, stream: bool = False) -> None:
        for msg in (self.codec.decode_stream(data) if stream else self.codec.decode(data)):
            if isinstance(msg, LocalPosition):
                self._on_position(msg)
            elif isinstance(msg, Heartbeat):
                self._on_heartbeat(msg)
            elif isinstance(msg, CommandAck):
                self._on_ack(msg)
            elif isinstance(msg, Timesync):
                # a reply from our flight controller (another component's clock is not the vehicle's);
                # its own requests (tc1 0) want nothing from us
                hb = self.heartbeat
                if msg.sysid == self.sysid and msg.tc1_ns != 0 and hb is not None and msg.compid == hb.compid:
                    self.link_delay.on_reply(msg.tc1_ns, msg.ts1_ns)
                elif msg.tc1_ns != 0:
                    self.stats["timesync_not_autopilot"] += 1
            elif isinstance(msg, GpsOrigin):
                if msg.sysid == self.sysid and self.origin != msg:
                    if self.origin is not None:
                        log.warning("vehicle EKF origin moved: %.7f, %.7f -> %.7f, %.7f", self.origin.lat_deg, self.origin.lon_deg,
                                    msg.lat_deg, msg.lon_deg)
                    self.origin = msg
                    if self.on_origin is not None:
                        self.on_origin(msg)
                    self.changed.set()
            elif isinstance(msg, EkfStatus):
                if msg.sysid == self.sysid and self.heartbeat is not None and msg.compid == self.heartbeat.compid:
                    self.estimator_wall = self.clock.now()
                    self.stats["ekf_status_reports"] += 1
                    if self.on_estimator is not None:
                        self.on_estimator(msg)
                else:
                    self.stats["ekf_status_not_autopilot"] += 1
            elif isinstance(msg, StatusText):
                if msg.sysid == self.sysid:
                    # printable only: a newline or escape in the text must not forge log lines
                    log.info("vehicle says: %s", "".join(c if c.isprintable() else "?" for c in msg.text))
            elif self.on_other is not None:
                self.on_other(msg)

    def _on_ack(self, msg: CommandAck) -> None:
        if not (msg.target_system in (0, self.sysid) and msg.sysid == self.sysid):
            self.stats["ack_not_ours"] += 1
            return
        self.acks[msg.command] = msg.result
        self.changed.set()
        if msg.command in _CONFIRMED_BY_HEARTBEAT and msg.result == M.MAV_RESULT_ACCEPTED and self.profile is not None:
            # The ACK proves nothing; the HEARTBEAT does, and comes at 1 Hz: ask for one now
            # instead of waiting up to a second for the next (at most 4/s, so forged ACKs cannot
            # turn into a command flood).
            self.request_heartbeat(min_interval_s=0.25)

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
            if not self.autopilot_changed:
                self.autopilot_changed = True
                log.error("vehicle HEARTBEAT now says autopilot %d, not %s (%d): its modes can no longer be read; "
                          "stopping setpoints, hands off", hb.autopilot, self.profile.name, self.profile.autopilot_id)
                if self.on_autopilot_changed is not None:
                    self.on_autopilot_changed()
                self.changed.set()
            return
        self.heartbeat = hb
        self.heartbeat_wall = self.clock.now()
        if self.pin_peer is not None:
            self.pin_peer()
        if prev is None:
            log.info("vehicle %d: heartbeat, autopilot %d, type %d", hb.sysid, hb.autopilot, hb.mav_type)
        elif prev.custom_mode != hb.custom_mode or prev.armed != hb.armed:
            log.info("vehicle mode %s, %s", self.mode_name(), "armed" if hb.armed else "disarmed")
        self.changed.set()

    def _on_position(self, pos: LocalPosition) -> None:
        if pos.sysid != self.sysid:
            self.stats["position_other_sysid"] += 1
            return
        t_ms = pos.time_boot_ms
        if self.vehicle_time_ms is not None:
            if t_ms < self.vehicle_time_ms - 1000:
                log.warning("vehicle clock went back %.1f s -> %.1f s: vehicle rebooted?", self.vehicle_time_ms / 1000, t_ms / 1000)
                self.link_delay.restart()
                if self.on_reboot is not None:
                    self.on_reboot()
            elif t_ms <= self.vehicle_time_ms:
                self.stats["position_out_of_order"] += 1
                return
        self.position = pos
        self.last_position_wall = self.clock.now()
        self.vehicle_time_ms = t_ms
        self.changed.set()
        if self.heartbeat is None and self.stats["heartbeat_requests"] < self.settings.command_retries:
            if self.request_heartbeat():
                self.stats["heartbeat_requests"] += 1
        if self.on_position is not None:
            self.on_position(pos)

    # -- what the vehicle is doing ----------------------------------------------

    def mode_name(self, hb: Heartbeat | None = None) -> str:
        hb = hb or self.heartbeat
        return "unknown" if hb is None else autopilots.mode_name(hb.autopilot, hb.custom_mode)

    def in_control_mode(self) -> bool:
        """In the profile's control mode (PX4 OFFBOARD, ArduCopter GUIDED)."""
        hb, pr = self.heartbeat, self.profile
        return hb is not None and pr is not None and not self.autopilot_changed and pr.in_control_mode(hb.custom_mode)

    def armed(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.armed)

    def airborne(self) -> bool:
        return self.armed() and self.position is not None and -self.position.down_m >= AIRBORNE_M

    def telemetry_stale(self) -> bool:
        return self.clock.now() - self.last_position_wall > self.settings.telemetry_timeout_s

    def pick_profile(self) -> str:
        """The profile for the vehicle's HEARTBEAT; '' or why there is none."""
        hb = self.heartbeat
        assert hb is not None
        prof, why = autopilots.profile_for(hb.autopilot, hb.mav_type)
        want = self.settings.autopilot
        if prof is not None and want != "detect" and prof.name != want:
            why = f"configured vehicle.autopilot: {want}, but the HEARTBEAT says {prof.name}"
            prof = None
        self.profile = prof
        return why

    # -- waiting ---------------------------------------------------------------

    async def until(self, pred: Callable[[], bool], timeout_s: float | None = None) -> bool:
        """Wait (wall time, the injected clock) until ``pred()``; False on timeout; raises Stopped.

        ``pred`` is evaluated on every state change and at least every ``TICK_S`` (for
        wall-clock conditions such as telemetry staleness).
        """
        deadline = None if timeout_s is None else self.clock.now() + timeout_s
        while True:
            if self.stop.is_set():
                raise Stopped
            if pred():
                return True
            remaining = None if deadline is None else deadline - self.clock.now()
            if remaining is not None and remaining <= 0:
                return False
            self.changed.clear()
            await self.clock.wait_any((self.changed, self.stop), TICK_S if remaining is None else min(remaining, TICK_S))

    async def confirmed(self, what: str, command: int, params: tuple[float, ...], pred: Callable[[], bool],
                        attempts: int | None = None, evidence: str = "heartbeat") -> bool:
        """Send a command until HEARTBEAT (or telemetry: ``evidence``) shows its effect; bounded retries; the ACK is only logged."""
        v = self.settings
        attempts = attempts or v.command_retries
        for attempt in range(1, attempts + 1):
            if self.autopilot_changed:
                raise AutopilotChanged
            if pred():
                return True
            log.info("%s (attempt %d/%d)", what, attempt, attempts)
            self.acks.pop(command, None)
            self.command(command, *params)
            if await self.until(pred, v.command_retry_interval_s):
                log.info("%s: confirmed by %s", what, evidence)
                return True
            log.warning("%s: %s does not show it yet (ACK: %s)", what, evidence, ack_name(self.acks.get(command)))
        log.error("%s: not confirmed after %d attempts", what, attempts)
        return False
