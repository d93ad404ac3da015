"""The engagement policy: from whatever the vehicle is doing to flying the mission, and back.

Every step is logged, every mode change and arming is confirmed from HEARTBEAT (never from the
ACK alone; ``VehicleSession.confirmed``), every command is retried a bounded number of times::

    wait_vehicle -> wait_position (SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED)
      [-> wait_origin: GPS_GLOBAL_ORIGIN, for a latitude/longitude target]
      -> prestream (PX4: hold setpoints) -> request_mode (OFFBOARD or GUIDED)
      -> arm -> climb (ArduCopter: NAV_TAKEOFF first) -> the mission (encircle, or a step test)
    (engage: manual waits for the pilot to select the mode and arm instead)

The start-up before taking the vehicle (the position stream, the GPS origin and the target placed
in this vehicle's frame) is ``companion.startup``.

Each step returns an ``Outcome`` to one loop (``Engagement.run``): ENGAGED (fly the mission),
OVERRIDDEN (the vehicle left the control mode while we could see it: ``after_override``), LOST
(no position for ``telemetry_timeout_s``), RETRY (start over from what the vehicle does now),
HANDS_OFF (refused, or the pilot has it: nothing more to command) or DONE.  A vehicle found
armed, airborne and in the control mode (a restarted daemon) is re-attached with a hold-here
setpoint and no arming or climb; one airborne in another mode is taken back only from the
profile's own failover mode, never out of a return or a landing, never re-armed after a pilot
disarmed it.

Time is the injected ``Clock`` (through the session's waits): the policy runs the same on a fake
clock in tests.  The mission is a strategy (``EncircleMission``, ``companion.steptest``): what
the daemon flies once engaged, what setpoint interface it needs, whether hands-off ends the run.
"""

from __future__ import annotations

import asyncio
import enum
import gc
import logging
import math
from typing import TYPE_CHECKING, Callable, Protocol

from companion.config import CompanionConfig
from companion.control.estimate import EstimatorReport
from companion.control_loop import ControlLoop, Setpoint
from companion.link.codec import M
from companion.startup import place_target, request_position_stream, resolve_origin
from companion.vehicle import AutopilotChanged, Stopped, VehicleSession

if TYPE_CHECKING:  # the control core is imported while the vehicle climbs (EncircleMission.prepare)
    from companion.control.controller import EncirclementController
    from companion.control.trajectory import TrajectoryController

log = logging.getLogger(__name__)

TAKEOFF_HOLD_ARMED_S = 8.0  # armed on the ground, a take-off waits for a teammate above at most this long [s]

HEARTBEAT_AFTER_GAP_S = 2.0  # after a telemetry gap, wait this long (wall) for a fresh HEARTBEAT before deciding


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


class Outcome(enum.Enum):
    ENGAGED = "engaged"  # in the control mode, armed, at altitude: fly the mission
    OVERRIDDEN = "overridden"  # the vehicle left the control mode while we could see it
    LOST = "telemetry_lost"  # no position for telemetry_timeout_s
    RETRY = "retry"  # start over from what the vehicle does now
    HANDS_OFF = "hands_off"  # refused, or the pilot has the vehicle: nothing more to command
    DONE = "done"  # the mission is complete (a step test)


class Mission(Protocol):
    """What the daemon flies once engaged (a strategy of the engagement)."""

    name: str  # for the log: "encirclement", "step test"
    ends_on_hands_off: bool  # True: a run that cannot go on ends (a step test), False: wait to be stopped

    def interface(self, engagement: "Engagement") -> str: ...

    def prepare(self, engagement: "Engagement") -> None:
        """Called while engaging (climbing): load what flying needs without holding the loop up."""

    async def fly(self, engagement: "Engagement") -> Outcome: ...


class EncircleMission:
    """Encircle with the team: the control core flies the vehicle until it leaves the mode or goes silent."""

    name = "encirclement"
    ends_on_hands_off = False

    def __init__(self, load_in_thread: bool = True) -> None:
        self._controller_task: asyncio.Future[EncirclementController | TrajectoryController] | None = None
        self.load_in_thread = load_in_thread  # False: build it inline (a fake-clock test: deterministic)

    def interface(self, eng: "Engagement") -> str:
        want, pr = eng.cfg.vehicle.interface, eng.session.profile
        assert pr is not None  # asked once the profile is picked (Engagement._prepare)
        return pr.default_interface if want == "auto" else want

    def prepare(self, eng: "Engagement") -> None:
        """Import and build the control core in a thread while the climb setpoints stream.

        The event loop keeps running (the import releases the GIL every few ms), so the
        first setpoint does not wait for numpy/osqp and the prestream keeps its rate.
        """
        if self._controller_task is not None:
            return
        loop, cfg, sysid = eng.loop, eng.cfg, eng.session.sysid

        def build() -> EncirclementController | TrajectoryController:
            from companion.control.interfaces import make_controller

            return make_controller(loop.interface, sysid, loop.mission, cfg.model, cfg.control)

        if self.load_in_thread:
            self._controller_task = asyncio.ensure_future(asyncio.to_thread(build))
        else:
            self._controller_task = asyncio.get_running_loop().create_future()
            self._controller_task.set_result(build())

    async def fly(self, eng: "Engagement") -> Outcome:
        s, loop = eng.session, eng.loop
        self.prepare(eng)
        if loop.controller is None:
            task = self._controller_task
            assert task is not None  # prepare() made it
            if not task.done():
                log.info("waiting for the control core to load")
            loop.controller = await task
            loop.controller.mission = loop.mission
            # Everything loaded so far lives for the whole flight: keep it out of the cyclic GC,
            # whose full passes over it took ~10 ms in the loop thread.
            gc.freeze()
        loop.controller.reset()  # no estimate carried over from before a gap
        loop.trajectory = None
        eng.set_phase(Phase.ENCIRCLE)
        await s.until(lambda: not s.in_control_mode() or s.telemetry_stale())
        return Outcome.OVERRIDDEN if not s.in_control_mode() else Outcome.LOST


class Engagement:
    def __init__(self, cfg: CompanionConfig, session: VehicleSession, loop: ControlLoop, mission: Mission,
                 send_setpoint: Callable[[Setpoint], None]) -> None:
        self.cfg = cfg
        self.session = session
        self.loop = loop
        self.mission = mission
        self.send_setpoint = send_setpoint
        self.stats = session.stats
        self.phase = Phase.WAIT_VEHICLE
        self._reengage_now = False  # after_override: reengage has waited its delay: take the vehicle back once
        self.on_phase: Callable[[Phase, Phase, str], None] | None = None  # (old, new, why) on each change
        session.on_origin = lambda o: place_target(session, loop, cfg.mission.target)
        session.on_autopilot_changed = loop.clear
        session.on_estimator = lambda m: loop.on_estimator_report(EstimatorReport(m.flags, m.pos_horiz_innovation))

    def set_phase(self, phase: Phase, why: str = "") -> None:
        if phase is not self.phase:
            old, self.phase = self.phase, phase
            log.info("phase %s -> %s%s", old.value, phase.value, f": {why}" if why else "")
            if self.on_phase is not None:
                self.on_phase(old, phase, why)
        self.loop.encircling = phase is Phase.ENCIRCLE

    # -- the one loop ------------------------------------------------------------

    async def run(self) -> Outcome:
        """Engage, fly the mission, and handle what ends it, until hands-off or done (raises Stopped when stopped)."""
        outcome = await self._prepare()
        try:
            while outcome not in (Outcome.HANDS_OFF, Outcome.DONE):
                if outcome is Outcome.RETRY:
                    outcome = await self._take_control()
                elif outcome is Outcome.ENGAGED:
                    outcome = await self.mission.fly(self)
                elif outcome is Outcome.LOST:
                    outcome = await self._telemetry_lost()
                elif outcome is Outcome.OVERRIDDEN:
                    outcome = await self._after_override()
        except AutopilotChanged:
            self.loop.clear()
            self.set_phase(Phase.REFUSED, "the vehicle's HEARTBEAT changed autopilot; sending no commands")
            outcome = Outcome.HANDS_OFF
        return outcome

    async def _prepare(self) -> Outcome:
        s, loop = self.session, self.loop
        self.set_phase(Phase.WAIT_VEHICLE)
        await s.until(lambda: s.heartbeat is not None)
        why = s.pick_profile()
        if s.profile is None:
            self.set_phase(Phase.REFUSED, f"{why}; sending no commands")
            return Outcome.HANDS_OFF
        pr = s.profile
        loop.interface = self.mission.interface(self)
        loop.position_mask = pr.type_mask
        log.info("autopilot profile %s: control mode %s, hold mode %s; %s setpoints%s", pr.name, pr.control_mode_name, pr.hold_mode_name,
                 loop.interface, " (position + velocity + acceleration)" if loop.interface == "trajectory" else "")
        if self.cfg.control.trajectory.open_loop:
            log.warning("open loop (control.trajectory.open_loop): %s", "flying the ideal circle with no feedback, alone; "
                        "with a teammate heard the closed loop is flown" if loop.interface == "trajectory"
                        else f"ignored on the {loop.interface} interface (trajectory only)")
        self.set_phase(Phase.WAIT_POSITION)
        await request_position_stream(s, self.cfg.vehicle)
        s.want_estimator_reports()  # and again from the status loop while none come
        m = self.cfg.mission
        if m.target.geodetic or m.follow.sysid is not None:
            self.set_phase(Phase.WAIT_ORIGIN, "the target is given as latitude/longitude" if m.target.geodetic
                           else "the target to follow comes as latitude/longitude")
            await resolve_origin(s, self.cfg.vehicle, loop, m.target)
        elif s.origin is None:  # not needed to start; a live update to a lat/lon target (or to follow) will need it
            s.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        return Outcome.RETRY

    # -- taking the vehicle ----------------------------------------------------------

    async def _take_control(self) -> Outcome:
        """From whatever the vehicle is doing, reach: control mode, armed, at altitude."""
        s, loop, v, pr = self.session, self.loop, self.cfg.vehicle, self.session.profile
        assert pr is not None and s.position is not None and s.heartbeat is not None
        if s.in_control_mode() and s.airborne():
            # a restarted daemon: the vehicle still flies the last setpoints (ArduPilot), or
            # PX4 has not failed over yet.  Hold here (no jump) and fly on.
            log.info("re-attaching: vehicle already in %s, armed, airborne at %.2f m", pr.control_mode_name, -s.position.down_m)
            loop.hold(s.position)
            self.mission.prepare(self)
        else:
            if s.autopilot_changed:
                raise AutopilotChanged
            mode = s.heartbeat.custom_mode
            if s.airborne() or self.stats["overrides"]:
                # Someone else has (or had) the vehicle.  Take it only from our own failover
                # (PX4's hold after our setpoints stopped) or when after_override says so;
                # never out of a return or a landing, never re-arm what the pilot disarmed.
                ours = pr.failover_mode_name is not None and pr.in_hold_mode(mode) and s.airborne()
                if pr.in_failsafe_mode(mode) or not s.armed():
                    why = "returning or landing" if pr.in_failsafe_mode(mode) else "disarmed after an override"
                    self.set_phase(Phase.PILOT, f"vehicle {why} ({s.mode_name()}): not taking it; hands off")
                    return Outcome.HANDS_OFF
                if not ours and not self._reengage_now:
                    return Outcome.OVERRIDDEN
                self._reengage_now = False
                log.info("vehicle armed and airborne in %s: taking it back", s.mode_name())
                self.mission.prepare(self)  # no climb to hide the load behind
            if pr.needs_prestream:
                # PX4 accepts OFFBOARD only after a setpoint stream (also when the pilot selects it);
                # hold-here setpoints are harmless outside OFFBOARD
                loop.hold(s.position, track=True)
                start = s.vehicle_time_known_s()
                self.set_phase(Phase.PRESTREAM, f"hold setpoints for {v.prestream_s:g} s")
                mode0 = s.heartbeat.custom_mode
                await s.until(lambda: s.vehicle_time_known_s() - start >= v.prestream_s
                              or (s.heartbeat is not None and s.heartbeat.custom_mode != mode0))
                if v.engage == "auto" and s.heartbeat.custom_mode != mode0 and not s.in_control_mode():
                    return Outcome.OVERRIDDEN  # the pilot (or a GCS) changed the mode meanwhile
        if v.engage == "manual" and not (s.in_control_mode() and s.armed()):
            self.set_phase(Phase.WAIT_PILOT, f"engage: manual; waiting for the pilot to select {pr.control_mode_name} and arm")
            await s.until(lambda: s.in_control_mode() and s.armed())
        elif v.engage == "auto":
            self.set_phase(Phase.REQUEST_MODE, f"{pr.control_mode_name} ({pr.name})")
            mode0 = s.heartbeat.custom_mode
            entered = await s.confirmed(f"request {pr.control_mode_name}", M.MAV_CMD_DO_SET_MODE, pr.control_mode_params,
                                        lambda: s.in_control_mode() or (s.heartbeat is not None and s.heartbeat.custom_mode != mode0))
            if entered and not s.in_control_mode():
                return Outcome.OVERRIDDEN  # another mode was selected meanwhile: not ours to override
            if not entered:
                loop.clear()
                self.set_phase(Phase.REFUSED, f"vehicle would not enter {pr.control_mode_name}; hands off")
                return Outcome.HANDS_OFF
            if not s.armed() and not s.airborne():
                await self._clear_to_take_off()
                if not s.in_control_mode():
                    return Outcome.OVERRIDDEN  # the pilot took it meanwhile
            if not s.armed():
                self.set_phase(Phase.ARM)
                armed = await s.confirmed("arm", M.MAV_CMD_COMPONENT_ARM_DISARM, (1,), lambda: s.armed() or not s.in_control_mode(),
                                          attempts=max(v.command_retries, pr.min_arm_attempts))
                if armed and not s.in_control_mode():
                    return Outcome.OVERRIDDEN  # the pilot left the mode while we were arming
                if not armed:
                    loop.clear()
                    self.set_phase(Phase.REFUSED, "vehicle would not arm; hands off")
                    return Outcome.HANDS_OFF
        # Load the control core now (needed at encircle): where many daemons start at
        # once it then does not compete with their first setpoints.
        self.mission.prepare(self)
        return await self._climb()

    async def _clear_to_take_off(self, max_s: float | None = None) -> None:
        """On the ground, before arming and again before climbing: wait while a teammate is near
        above (``ControlLoop.traffic_above``) or the vehicle's horizontal estimate is in doubt
        (``ControlLoop.in_doubt``), at most ``max_s`` (None: until clear).

        A newcomer that climbs under a passing teammate becomes an obstacle already inside that
        teammate's cell; waiting until it has passed costs seconds (the circle moves on).  Armed,
        the wait is bounded (``TAKEOFF_HOLD_ARMED_S``: ArduCopter disarms after DISARM_DELAY,
        10 s) and then the climb goes ahead, with a warning: the teammates' cells still keep
        clear of it, from closer than they should.  The wait ends also when the vehicle leaves
        the control mode (the pilot)."""
        s = self.session
        first = self._take_off_blocked()
        if first is None:
            return
        self.stats["takeoff_held"] += 1
        t0 = s.vehicle_time_known_s()
        log.info("take-off held: %s", first)
        if await s.until(lambda: self._take_off_blocked() is None or not s.in_control_mode(), max_s):
            log.info("take-off clear after %.1f s", s.vehicle_time_known_s() - t0)
        else:
            self.stats["takeoff_not_clear"] += 1
            log.warning("take-off still not clear after %.1f s armed (%s): climbing anyway (teammates keep clear of it)",
                        max_s, self._take_off_blocked())

    def _take_off_blocked(self) -> str | None:
        """Why the vehicle must not take off now, or None: its estimate is in doubt, or a teammate is near above."""
        s, loop = self.session, self.loop
        if loop.in_doubt:
            return f"its horizontal estimate is in doubt ({loop.estimate.reason})"
        near = loop.traffic_above(s.position) if s.position is not None else None
        if near is None:
            return None
        sysid, dist = near
        return f"teammate {sysid} is {dist:.2f} m away horizontally, in the layer this vehicle climbs to"

    async def _climb(self) -> Outcome:
        s, loop, v, pr = self.session, self.loop, self.cfg.vehicle, self.session.profile
        assert pr is not None and s.position is not None  # from _take_control
        at_alt = lambda: s.position is not None and abs(s.position.down_m + v.altitude_m) <= v.climb_tolerance_m  # noqa: E731
        t_climb = s.vehicle_time_known_s()
        self.set_phase(Phase.CLIMB, f"to {v.altitude_m:g} m")
        if not s.airborne():
            await self._clear_to_take_off(TAKEOFF_HOLD_ARMED_S)
        if pr.takeoff_command and not s.airborne():
            # ArduCopter: no targets until NAV_TAKEOFF has lifted it (targets would not move it)
            loop.clear()
            ok = await s.confirmed(f"take off to {v.altitude_m:g} m", M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, math.nan, math.nan, math.nan, v.altitude_m),
                                   lambda: s.airborne() or not s.in_control_mode(), evidence="altitude")
            if not ok and s.in_control_mode():
                self.set_phase(Phase.REFUSED, "vehicle would not take off; hands off")
                return Outcome.HANDS_OFF
        if s.in_control_mode():
            loop.hold(s.position, -v.altitude_m)
            await s.until(lambda: at_alt() or not s.in_control_mode() or s.vehicle_time_known_s() - t_climb > v.climb_timeout_s
                          or s.telemetry_stale())
            if s.telemetry_stale():
                return Outcome.LOST
            if s.in_control_mode() and not at_alt():
                log.warning("climb: altitude not reached in %g s (at %.2f m); going on anyway", v.climb_timeout_s, -s.position.down_m)
        if not s.in_control_mode():
            self.set_phase(Phase.PILOT, f"vehicle left {pr.control_mode_name} ({s.mode_name()}) while climbing")
            loop.clear()
            return Outcome.OVERRIDDEN
        return Outcome.ENGAGED

    # -- when it ends ------------------------------------------------------------------

    async def _telemetry_lost(self) -> Outcome:
        """No position for ``telemetry_timeout_s``: stop commanding; RETRY when it is back and ours to fly again."""
        s, v, pr, clock = self.session, self.cfg.vehicle, self.session.profile, self.session.clock
        assert pr is not None  # telemetry is lost only after engaging (the profile picked)
        self.loop.clear()  # nothing is sent on stale data, and nothing stale when it returns
        self.stats["telemetry_lost"] += 1
        self.set_phase(Phase.TELEMETRY_LOST, f"no position for {v.telemetry_timeout_s:g} s: not commanding; "
                       + ("the vehicle's offboard-loss failover holds it" if pr.failover_mode_name else "the vehicle holds its last target"))
        t0 = clock.now()
        await s.until(lambda: not s.telemetry_stale())
        t_back = clock.now()
        # What the vehicle did meanwhile is in a HEARTBEAT sent after the gap, not in the last one
        # before it (a downlink blackout hides a failover): ask for one and wait for it, bounded.
        s.request_heartbeat(min_interval_s=0.0)
        if not await s.until(lambda: s.heartbeat_wall >= t_back, HEARTBEAT_AFTER_GAP_S):
            log.warning("no HEARTBEAT %g s after the telemetry came back: deciding on the last one (%s)", HEARTBEAT_AFTER_GAP_S, s.mode_name())
        log.info("telemetry back after %.1f s; vehicle %s, %s", t_back - t0, s.mode_name(), "armed" if s.armed() else "disarmed")
        if s.in_control_mode() and s.armed():
            return Outcome.RETRY
        hb = s.heartbeat
        if s.armed() and pr.failover_mode_name and hb is not None and pr.in_hold_mode(hb.custom_mode):
            log.info("vehicle failed over to %s while we could not see it (our setpoints stopped): re-engaging", pr.failover_mode_name)
            return Outcome.RETRY
        log.warning("vehicle is in %s after the telemetry loss: taken as an override", s.mode_name())
        return Outcome.OVERRIDDEN

    async def _after_override(self) -> Outcome:
        """The vehicle left the control mode while we could see it: the pilot (or a GCS) has it."""
        s, v, pr = self.session, self.cfg.vehicle, self.session.profile
        assert pr is not None and s.position is not None  # an override is seen only after engaging (the profile picked)
        self.loop.clear()
        self.stats["overrides"] += 1
        mode = s.mode_name()
        if v.after_override == "hands_off":
            self.set_phase(Phase.PILOT, f"vehicle left {pr.control_mode_name} ({mode}): not fighting the pilot, hands off")
            return Outcome.HANDS_OFF
        if v.after_override == "wait_pilot":
            self.loop.hold(s.position, track=True)
            self.set_phase(Phase.PILOT, f"vehicle left {pr.control_mode_name} ({mode}); flying again when the pilot selects it")
            await s.until(lambda: s.in_control_mode() and s.armed())
            return Outcome.RETRY
        if self.stats["reengagements"] >= v.reengage_max:
            self.set_phase(Phase.PILOT, f"vehicle left {pr.control_mode_name} ({mode}); re-engaged {v.reengage_max} times already: hands off")
            return Outcome.HANDS_OFF
        self.set_phase(Phase.PILOT, f"vehicle left {pr.control_mode_name} ({mode}); re-engaging in {v.reengage_delay_s:g} s (after_override: reengage)")
        await s.until(lambda: False, v.reengage_delay_s)
        self.stats["reengagements"] += 1
        self._reengage_now = True
        return Outcome.RETRY

    async def hand_back(self, abort: asyncio.Event) -> None:
        """Stopping: hold where we are, then hand the vehicle to the profile's hold mode (confirmed).

        Waits at most ~2.5 s of the clock; ``abort`` (a second signal) ends it at once.  Nothing is
        sent to a vehicle the pilot has, one refused, or one we cannot see.
        """
        s, loop, pr = self.session, self.loop, self.session.profile
        was = self.phase
        self.set_phase(Phase.STOPPING)
        if (pr is None or s.autopilot_changed or s.position is None
                or was in (Phase.PILOT, Phase.REFUSED, Phase.TELEMETRY_LOST) or not s.in_control_mode()):
            return
        loop.hold(s.position)
        sp = loop.setpoint_now(s.position)
        if sp is not None:
            self.send_setpoint(sp)
        t0 = s.vehicle_time_known_s()
        stop, s.stop = s.stop, abort  # wait on the abort flag now: the stop flag is set already
        try:
            await s.until(lambda: s.vehicle_time_known_s() - t0 >= 0.3, 1.0)
            for _ in range(3):
                s.command(M.MAV_CMD_DO_SET_MODE, *pr.hold_mode_params)
                if await s.until(lambda: not s.in_control_mode(), 0.5):
                    log.info("vehicle holding in %s", s.mode_name())
                    return
        except Stopped:
            log.warning("stop forced: not waiting for %s", pr.hold_mode_name)
        finally:
            s.stop = stop
        log.warning("vehicle did not confirm %s; %s", pr.hold_mode_name,
                    "its offboard-loss failover will hold it" if pr.failover_mode_name else "it holds the last (hold-here) target")
