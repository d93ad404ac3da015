"""The per-vehicle daemon: wires the vehicle link, the team bus and the control core, and owns the lifecycle.

The parts, each in its own module:

* ``companion.vehicle.VehicleSession``: the vehicle link's intake (the flight controller's
  HEARTBEAT, positions, ACKs, EKF origin; everything else counted and dropped), the peer it pins,
  and commands confirmed from HEARTBEAT;
* ``companion.control_loop.ControlLoop``: per position sample, on the vehicle's clock, the control
  step and its share, and the setpoint to send with every guard (no I/O: ``companion simulate``
  runs it too);
* ``companion.engagement.Engagement``: the policy from whatever the vehicle does to flying the
  mission, and what ends it, on an injected clock; its mission is a strategy (``EncircleMission``,
  or ``companion.steptest.StepTestMission``);
* ``companion.gcs.GroundStationLink``: the GCS link (a ground station's requests to the mission
  desk, this component's HEARTBEAT, the phase changes and refusals as STATUSTEXT);
* ``companion.status``: the status line and the final stats, read from all of them.

The daemon sends what they ask for, runs the periodic tasks (HEARTBEAT, the status line, the
systemd notifications and watchdog) in one TaskGroup beside the engagement, and stops as
uvicorn's server does: the first SIGINT/SIGTERM asks for a graceful stop (a hold at the current
position, then the profile's hold mode, AUTO.LOITER / LOITER, confirmed from HEARTBEAT, then exit
0); a second one forces it (no waiting for the hand-over: the autopilot's own failover holds the
vehicle).  An exception in the engagement still leaves the vehicle holding, then exits 1.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import sys
import time
from collections import Counter

from companion.clock import Clock, LoopClock
from companion.config import CompanionConfig, expand_address
from companion.control_loop import ControlLoop, Setpoint
from companion.engagement import EncircleMission, Engagement, Mission, Outcome, Phase  # noqa: F401 (Phase re-exported)
from companion.gcs import GroundStationLink
from companion.link import codec
from companion.link.codec import M, Codec, FollowTarget, GlobalPosition, LocalPosition, TeamMission, TeamShare
from companion.link.transport import Link, TeamBus, TlogWriter, UdpLink, make_link
from companion.mission_store import MissionStore
from companion.operator import MissionDesk
from companion.sdnotify import ControlHealth, Notifier
from companion.status import final_stats, status_line
from companion.team import TeamTable
from companion.vehicle import Stopped, VehicleSession

log = logging.getLogger(__name__)

LINK_ID_VEHICLE, LINK_ID_TEAM, LINK_ID_GCS = 0, 1, 2  # MAVLink 2 signing link ids of the daemon's links


def process_age_s() -> float:
    """Seconds since this process started (from /proc: imports and config loading included)."""
    try:
        with open("/proc/self/stat") as fh:
            start_ticks = int(fh.read().rsplit(")", 1)[1].split()[19])
        return time.clock_gettime(time.CLOCK_BOOTTIME) - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


class Daemon:
    def __init__(self, sysid: int, cfg: CompanionConfig, tlog_path: str | None = None, join_team: bool = True,
                 mission: Mission | None = None, clock: Clock | None = None) -> None:
        self.sysid = sysid
        self.cfg = cfg
        self.url = expand_address(cfg.vehicle.url, sysid, cfg.source, "vehicle.url")
        self.should_exit = asyncio.Event()  # the first signal: a graceful stop
        self.force_exit = asyncio.Event()  # the second: do not wait for the hand-over
        self.clock = clock or LoopClock()
        # MAVLink 2 signing per link (a key from the config, or none); each link its own link id.
        self.codec = Codec(sysid, codec.MAV_COMP_ID_ONBOARD_COMPUTER, cfg.vehicle_key, LINK_ID_VEHICLE)
        self.bus_codec = Codec(sysid, codec.MAV_COMP_ID_ONBOARD_COMPUTER, cfg.team_key, LINK_ID_TEAM)
        gcs_codec = Codec(sysid, codec.MAV_COMP_ID_ONBOARD_COMPUTER, cfg.gcs_key, LINK_ID_GCS)
        gcs_url = None if cfg.gcs.url is None else expand_address(cfg.gcs.url, sysid, cfg.source, "gcs.url")
        self.team = TeamTable(sysid, cfg.team.name, cfg.team.stale_after_s, cfg.team.lost_obstacle_s)
        self.join_team = join_team
        self.tlog = TlogWriter(tlog_path) if tlog_path else None
        if self.tlog is not None:
            self.codec.on_frame = self.tlog.write
        self.link: Link | None = None
        self.bus: TeamBus | None = None
        self.stats: Counter[str] = Counter()
        self.session = VehicleSession(sysid, cfg.vehicle, self.codec, self._send, self.clock, self.should_exit, self.stats)
        self.loop = ControlLoop(sysid, cfg, self.team, self.stats)
        self.mission = mission if mission is not None else EncircleMission()
        self.engagement = Engagement(cfg, self.session, self.loop, self.mission, self._send_setpoint)
        self.session.on_position = self._on_position
        self.session.on_reboot = self.loop.reset_deadlines
        # Live missions: a ground station's updates (GCS link, or routed by the autopilot), the team's agreement.
        self.desk = MissionDesk(sysid, self.loop, self.team, lambda: self.session.vehicle_time_s, cfg.team.mission_share_s)
        self.session.on_other = lambda msg: self.desk.on_message(msg, self.codec, self._send)
        # A ground station's own link: its requests to the desk; its message panel told the phase changes and refusals.
        self.gcs = GroundStationLink(gcs_url, gcs_codec, self.desk, lambda: self.phase, self.clock, self.stats)
        self.engagement.on_phase = self.gcs.on_phase
        self.desk.announce = self.gcs.on_refusal
        # The last mission flown, kept in the state directory (a team restarted keeps its mission).
        self.store: MissionStore | None = None
        if cfg.state_dir is not None:
            self.store = MissionStore(cfg.state_dir, sysid, cfg, self.desk.counts)
            saved = self.store.load()
            if saved is not None:
                self.desk.restore(saved, f"flying the mission saved in {self.store.path}")
            self.desk.on_flown = self.store.save
        self.tick_cpu_us_max = 0.0  # CPU time of the slowest control tick (preemption excluded)
        self._step_sample_ms: int | None = None  # the last control step's sample, until a setpoint carries its output
        self.first_setpoint_wall_s: float | None = None
        self.outcome: Outcome | None = None
        # systemd (Type=notify, WatchdogSec=): a no-op when not started by systemd.
        self.notifier = Notifier()
        self.control_health = ControlHealth(bound_ms=max(10 * self.loop.dt_ms, 1000))  # vehicle ms without a tick

    @property
    def phase(self) -> Phase:
        return self.engagement.phase

    @property
    def vehicle_time_s(self) -> float | None:
        return self.session.vehicle_time_s

    # -- what goes out ---------------------------------------------------------------

    def _send(self, frame: bytes) -> None:
        assert self.link is not None
        if self.link.send(frame) and self.tlog is not None:
            self.tlog.write(frame)

    def _send_setpoint(self, sp: Setpoint) -> None:
        self._send(self.codec.position_target(sp.time_boot_ms, self.sysid, codec.MAV_COMP_ID_AUTOPILOT1, sp.north_m, sp.east_m, sp.down_m,
                                              sp.vn_m_s, sp.ve_m_s, 0.0, type_mask=sp.type_mask, an_m_s2=sp.an_m_s2, ae_m_s2=sp.ae_m_s2))
        self.stats["setpoints_sent"] += 1
        if self.first_setpoint_wall_s is None:
            self.first_setpoint_wall_s = process_age_s()
            log.info("first setpoint sent %.2f s after the process started", self.first_setpoint_wall_s)

    # -- what comes in ---------------------------------------------------------------

    def _on_position(self, pos: LocalPosition) -> None:
        cpu0, ticks = time.thread_time_ns(), self.stats["control_ticks"]
        self.loop.link_delay_s = self.session.link_delay.delay_s
        share, sp = self.loop.on_position(pos, self.session.in_control_mode())
        if self.stats["control_ticks"] != ticks:
            self.tick_cpu_us_max = max(self.tick_cpu_us_max, (time.thread_time_ns() - cpu0) / 1000.0)
        if share is not None and self.bus is not None:
            self.bus.send(self.bus_codec.team_share(
                self.cfg.team.name, share.time_boot_ms * 1000, share.angle_rad, share.rate_rad_s, share.radius_m,
                radial_speed_m_s=share.radial_speed_m_s, up_m=share.up_m, climb_m_s=share.climb_m_s,
                in_formation=share.in_formation, in_doubt=share.in_doubt))
            self.stats["team_shares_sent"] += 1  # every control tick once the target is placed, in the formation or not
        if self.bus is not None and self.desk.share_due(pos.time_boot_ms / 1000.0):
            self.bus.send(self.desk.team_mission_frame(self.bus_codec))
        if self.stats["control_ticks"] != ticks:
            self._step_sample_ms = pos.time_boot_ms
        if sp is not None:
            self._send_setpoint(sp)
            if self._step_sample_ms is not None:  # the first setpoint of a new control step: how long until it acts
                self.session.request_timesync(self._step_sample_ms)
                self._step_sample_ms = None

    def _on_vehicle_data(self, data: bytes, stream: bool) -> None:
        self.session.on_data(data, stream)

    def _on_bus_data(self, data: bytes, stream: bool) -> None:
        t = self.session.vehicle_time_s
        for msg in self.bus_codec.decode(data):
            if t is None:
                self.team.dropped["no_clock_yet"] += 1
            elif isinstance(msg, TeamShare):
                self.team.on_share(msg, t)
            elif isinstance(msg, TeamMission):
                self.desk.on_team_mission(msg)
            elif isinstance(msg, (GlobalPosition, FollowTarget)) and self.desk.on_target_fix(msg):
                pass  # the followed target, heard on the team's network
            else:
                self.team.dropped["not_a_share"] += 1  # nothing else belongs on the team bus

    # -- periodic ------------------------------------------------------------------

    async def _every(self, interval_s: float) -> None:
        """Wait ``interval_s`` (the daemon's clock), or until stopping."""
        await self.clock.wait_any((self.should_exit,), interval_s)

    async def _heartbeat_loop(self) -> None:
        interval = 1.0 / self.cfg.vehicle.heartbeat_rate_hz
        while not self.should_exit.is_set():
            self._send(self.codec.heartbeat(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE))
            self.gcs.heartbeat()  # so a ground station sees this component
            await self._every(interval)

    async def _status_loop(self) -> None:
        while not self.should_exit.is_set():
            await self._every(self.cfg.status_interval_s)
            if self.should_exit.is_set():
                return
            if self.session.position is not None:
                self.session.want_estimator_reports()  # asked after the position stream; again if they stopped
            try:
                log.info("%s", self.status_line())
            except Exception:  # a reporting bug must never take the control loop down with it
                log.exception("status line failed")

    async def _notify_loop(self) -> None:
        """STATUS= on phase changes (until one is sent); WATCHDOG=1 every WatchdogSec/2 while the control path is alive.

        It runs on the event loop that runs the control ticks, so a blocked loop
        stops the pings by itself; ``control_health`` stops them when telemetry
        arrives but control ticks do not follow.
        """
        n = self.notifier
        ping_every_s = None if n.watchdog_interval_s is None else n.watchdog_interval_s / 2
        next_ping = self.clock.now()
        status = None
        withheld = False
        while not self.should_exit.is_set():
            t = self.vehicle_time_s
            text = f"phase {self.phase.value}, team {self.team.size(t) if t is not None else 1}"
            if text != status and n.notify(f"STATUS={text}"):
                status = text  # a STATUS not sent (the manager's queue full, EAGAIN) goes again next time
            now = self.clock.now()
            if ping_every_s is not None and now >= next_ping:
                next_ping = max(next_ping + ping_every_s, now)
                if self.control_health.check(self.session.vehicle_time_ms, self.stats["control_ticks"]):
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
            await self._every(0.5 if ping_every_s is None else max(0.0, min(0.5, next_ping - self.clock.now())))

    # -- reporting ---------------------------------------------------------------------

    def status_line(self) -> str:
        return status_line(self)

    def final_stats(self) -> dict:
        return final_stats(self)

    # -- lifecycle -------------------------------------------------------------------

    def request_stop(self) -> None:
        """A signal: the first asks for a graceful stop, the next forces it."""
        if self.should_exit.is_set():
            self.force_exit.set()
        self.should_exit.set()

    async def _fly(self) -> None:
        """The engagement until it is done, hands off (then wait to be stopped) or is stopped."""
        try:
            self.outcome = await self.engagement.run()
            if self.outcome is Outcome.HANDS_OFF:
                if self.mission.ends_on_hands_off:
                    log.error("%s cannot go on (phase %s)", self.mission.name, self.phase.value)
                    return
                await self.session.until(lambda: False)  # nothing more to command: wait to be stopped
        except Stopped:
            pass

    async def run(self, stop: asyncio.Event | None = None) -> None:
        """Run until stopped (``request_stop``, or ``stop`` set), the mission is done, or a step test ends."""
        if self.link is None:  # (a test bench gives its own)
            self.link = make_link(self.url, self._on_vehicle_data)
        await self.link.open()
        if isinstance(self.link, UdpLink):
            self.session.pin_peer = self.link.pin_peer  # the flight controller, on its first HEARTBEAT
        t = self.cfg.team
        if self.join_team:
            if self.bus is None:
                self.bus = TeamBus(t.broadcast_address, t.port, self._on_bus_data, t.bind_address, t.faults, lambda: self.vehicle_time_s)
            await self.bus.open()
            log.info("companion %d: vehicle link %s (%s), team %r on %s:%d (%s)", self.sysid, self.url, _signing(self.codec),
                     t.name, t.broadcast_address, t.port, _signing(self.bus_codec))
        else:
            log.info("companion %d: vehicle link %s (%s; not joining the team)", self.sysid, self.url, _signing(self.codec))
        if self.gcs.url is not None:
            await self.gcs.open()
            log.info("ground station link %s (%s)", self.gcs.url, _signing(self.gcs.codec))
        if self.notifier.enabled:
            self.notifier.notify("READY=1", f"STATUS=phase {self.phase.value}")
            wd = self.notifier.watchdog_interval_s
            log.info("systemd notified: ready%s", f"; watchdog {wd:g} s, pinged every {wd / 2:g} s" if wd else "")
        relay = asyncio.ensure_future(self._relay_stop(stop)) if stop is not None else None
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._heartbeat_loop(), name="heartbeat")
                tg.create_task(self._status_loop(), name="status")
                if self.notifier.enabled:
                    tg.create_task(self._notify_loop(), name="sd_notify")
                failure: BaseException | None = None
                try:
                    await self._fly()
                except Exception as exc:  # a bug must still leave the vehicle holding
                    log.exception("engagement failed: holding the vehicle, then exiting 1")
                    failure = exc
                self.notifier.notify("STOPPING=1", "STATUS=stopping: handing the vehicle to hold")
                self.should_exit.set()
                if not self.force_exit.is_set():
                    await self.engagement.hand_back(self.force_exit)
                if failure is not None:
                    raise failure
        finally:
            if relay is not None:
                relay.cancel()
            self.notifier.close()
            self.link.close()
            if self.bus is not None:
                self.bus.close()
            self.gcs.close()
            if self.tlog is not None:
                self.tlog.close()
            print("companion stats " + json.dumps(self.final_stats()), file=sys.stderr, flush=True)

    async def _relay_stop(self, stop: asyncio.Event) -> None:
        """An outside stop event (tests, embedding) works like the signals: first graceful, then forced."""
        await stop.wait()
        self.request_stop()


def _signing(cd: Codec) -> str:
    if cd.signing_key is None:
        return "unsigned"
    from companion.link.signing import fingerprint

    return f"signed, key {fingerprint(cd.signing_key)}"
