"""The control loop: what happens at each position sample, on the vehicle's clock.  No I/O.

``ControlLoop.on_position(pos, ...)`` is called with every LOCAL_POSITION_NED of the vehicle,
in order.  A sample that crosses the next control deadline (every ``control.mpc.dt_s``) runs one
control step and yields one share for the team bus; one that crosses the next stream deadline
(every 1/``setpoint_rate_hz``) yields the setpoint to send.  Deadlines are integer vehicle
milliseconds (no float drift against ``time_boot_ms``), so the loop behaves the same at any
emulator speed-up, and when telemetry stops, setpoints stop too.

What is commanded is a hold (``hold``: at the vehicle, optionally following it until it is in
the control mode), the controller's position setpoint, or a sample of its trajectory taken at
the send's vehicle time.  The guards act on exactly what is sent: in a hand-over from a hold to
the controller, the jump from the setpoint sent before is blended out at
``max_setpoint_speed_m_s``, and every setpoint stays within ``max_setpoint_offset_m`` of the
vehicle; when either acts, the feed-forward is dropped (it would describe a motion the clipped
position does not have).  Both counted.

The daemon sends what ``on_position`` returns; ``companion simulate`` runs the same loop
against its in-process plants, so in-process results are the daemon's.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING

from companion.config import CompanionConfig
from companion.control import separation
from companion.control.estimate import EstimateHealth, EstimatorReport
from companion.control.model import HorizontalState
from companion.control.settings import Mission, Target, TargetMotion, TeammateReport
from companion.control.polar import SingularPolarState, to_polar
from companion.link import codec
from companion.link.codec import LocalPosition
from companion.mission import MissionSpec, MissionTrack, Now, ToLocal
from companion.team import MAX_RATE_RAD_S, TeamTable

if TYPE_CHECKING:  # the control core (numpy, the MPC) is loaded by the engagement, once engaged: not for the first setpoint
    from companion.control.controller import EncirclementController
    from companion.control.step import ControlOutput, PolarSegment
    from companion.control.trajectory import TrajectoryController

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED to send (local NED; feed-forward 0 where there is none)."""

    time_boot_ms: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    an_m_s2: float
    ae_m_s2: float
    type_mask: int


@dataclass(frozen=True)
class Share:
    """One share for the team bus: where this vehicle is about the target, in the formation or not."""

    time_boot_ms: int
    angle_rad: float
    rate_rad_s: float
    radius_m: float
    radial_speed_m_s: float = 0.0
    up_m: float | None = None  # height above this vehicle's local origin
    climb_m_s: float = 0.0
    in_formation: bool = True  # flies the circle with the team (else: only an obstacle to it)
    in_doubt: bool = False  # its horizontal estimate is in doubt (companion.control.estimate)


class ControlLoop:
    def __init__(self, sysid: int, cfg: CompanionConfig, team: TeamTable, stats: Counter[str] | None = None) -> None:
        self.sysid = sysid
        self.cfg = cfg
        self.team = team
        self.stats: Counter[str] = stats if stats is not None else Counter()
        self.dt_ms = int(round(cfg.control.mpc.dt_s * 1000))
        self.stream_ms = int(round(1000.0 / cfg.vehicle.setpoint_rate_hz))
        # The live mission (companion.mission): the spec the team agreed on, its transitions and a
        # followed target; what to fly at each control tick is ``live.at(t)``.
        self.live = MissionTrack(cfg.mission)
        self.now: Now | None = None  # the mission at the last control tick
        self._target_hold = False  # holding because the followed target is stale (follow.on_stale: stop) or unheard
        # teammate sysid -> its last fresh share and the tick it was fresh at (t, target, motion): where it
        # was last, worked out only once it is lost (``_teammates``)
        self._last_seen: dict[int, tuple[TeammateReport, float, Target, TargetMotion]] = {}
        self._last_good: dict[int, TeammateReport] = {}  # teammate sysid -> its last share in the formation not in doubt
        self.controller: EncirclementController | TrajectoryController | None = None  # the control core, loaded by the engagement once the vehicle is engaged
        self.interface = "position"  # what the controller's setpoints are: position | trajectory
        self.position_mask = codec.TYPE_MASK_POSITION  # the autopilot profile's position-only mask
        self._encircling = False  # the controller flies the vehicle (else: holds)
        self.guard = SetpointGuard(cfg.vehicle.max_setpoint_speed_m_s, cfg.vehicle.max_setpoint_offset_m, self.dt_ms, self.stats)
        self.setpoint: tuple[float, float, float] | None = None  # north_m, east_m, down_m; None: send nothing
        self.trajectory: PolarSegment | None = None  # the trajectory interface's reference, sampled at each send while encircling
        self.link_delay_s: float | None = None  # the vehicle link's measured delay (the daemon's), None: not known
        self.hold_tracking = False  # the hold setpoint follows the vehicle while it is not in the control mode
        self.last_output: ControlOutput | None = None
        self._next_control_ms: int | None = None
        self._next_stream_ms: int | None = None
        # Is the vehicle's own horizontal estimate in doubt (companion.control.estimate)?  While it is,
        # the vehicle flies its slot estimate.layer_up_m above the circle.
        self.estimate = EstimateHealth(cfg.control.estimate)
        self._t_s = 0.0  # the last sample's vehicle time

    # -- what is commanded -------------------------------------------------------

    @property
    def encircling(self) -> bool:
        return self._encircling

    @encircling.setter
    def encircling(self, on: bool) -> None:
        if on and not self._encircling:
            self.guard.hand_over()
        self._encircling = on

    def hold(self, pos: LocalPosition, down_m: float | None = None, track: bool = False) -> None:
        """Hold at the vehicle; with ``track`` the hold follows it until it is in the control mode."""
        self.setpoint = (pos.north_m, pos.east_m, pos.down_m if down_m is None else down_m)
        self.trajectory = None
        self.hold_tracking = track

    def clear(self) -> None:
        """Send nothing (stale telemetry, a pilot, a refusal): the autopilot's own behaviour takes over."""
        self.setpoint = None
        self.trajectory = None

    def reset_deadlines(self) -> None:
        """The vehicle's clock went back (a reboot): start the deadlines again from its next sample."""
        self._next_control_ms = self._next_stream_ms = None
        self.estimate.restart()
        self.team.clear()  # their arrival stamps are on the old clock
        self.live.clock_restarted()  # so are the mission's transition and the followed target's fixes

    @property
    def target_placed(self) -> bool:
        """The mission's target is known in this vehicle's frame (a lat/lon one needs the GPS origin)."""
        return self.live.placed

    @property
    def mission(self) -> Mission:
        """The mission to fly now (the configuration's with the live target, radius and rate)."""
        return self.now.mission if self.now is not None else self.cfg.mission

    def set_origin(self, to_local: ToLocal, to_geodetic: ToLocal | None = None) -> None:
        """This vehicle's GPS origin is known (``Engagement``): lat/lon targets and fixes can be placed."""
        self.live.set_origin(to_local, to_geodetic)

    def fly_spec(self, spec: MissionSpec, t_s: float) -> None:
        """Fly a new mission from ``t_s`` (vehicle time), moving to it smoothly."""
        self.live.set(spec, t_s)

    # -- the vehicle's own estimate -----------------------------------------------

    @property
    def in_doubt(self) -> bool:
        """The vehicle's horizontal estimate is in doubt now (at its last sample)."""
        return self.estimate.in_doubt(self._t_s)

    def on_estimator_report(self, report: EstimatorReport) -> None:
        """The autopilot's report on its estimate (EKF_STATUS_REPORT), as of the last sample."""
        if self.estimate.on_report(self._t_s, report) is not None:
            self.stats["estimate_bad_reports"] += 1
        self._doubt_changed()

    def _doubt_changed(self) -> None:
        change = self.estimate.changed(self._t_s)
        if change is not None:
            self.stats["estimate_doubts"] += change
            self.guard.hand_over()  # the estimate jumps: what the controller says next is blended in
            if self.controller is not None:
                self.controller.estimate_in_doubt(change)  # not to learn its jumps
            log.warning("horizontal estimate %s at t %.2f s%s", "in doubt" if change else "good again", self._t_s,
                        f" ({self.estimate.reason}): sharing it, flying above the circle" if change else ": back to the circle")

    def _flight_up_m(self) -> float:
        """The height to fly at: the circle's, or above it while the estimate is in doubt."""
        return self.cfg.vehicle.altitude_m + self.estimate.layer_up_m

    # -- per position sample -----------------------------------------------------

    def on_position(self, pos: LocalPosition, in_control_mode: bool) -> tuple[Share | None, Setpoint | None]:
        """The share (control deadline crossed) and the setpoint (stream deadline crossed) this sample brings."""
        if self.hold_tracking and self.setpoint is not None and not in_control_mode:
            # waiting to be given the vehicle (prestream, mode request, the pilot): the hold
            # setpoint stays on it, so entering the control mode never pulls it back
            self.setpoint = (pos.north_m, pos.east_m, self.setpoint[2])
        t_ms = pos.time_boot_ms
        self._t_s = t_ms / 1000.0
        if self.estimate.on_position(self._t_s, pos.north_m, pos.east_m, pos.vn_m_s, pos.ve_m_s) is not None:
            self.stats["estimate_jumps"] += 1
        self._doubt_changed()
        share = sp = None
        if self._next_control_ms is None or t_ms >= self._next_control_ms:
            share = self._control_tick(t_ms, pos)
        if self._next_stream_ms is None or t_ms >= self._next_stream_ms:
            nxt = self._next_stream_ms
            self._next_stream_ms = nxt + self.stream_ms if nxt is not None and t_ms - nxt < self.stream_ms else t_ms + self.stream_ms
            sp = self.setpoint_now(pos)
        return share, sp

    def _control_tick(self, t_ms: int, pos: LocalPosition) -> Share | None:
        nxt = self._next_control_ms
        late_ms = None if nxt is None else t_ms - nxt
        if late_ms is not None and late_ms > self.dt_ms // 2:
            self.stats["missed_deadlines"] += max(1, late_ms // self.dt_ms)
        self._next_control_ms = nxt + self.dt_ms if nxt is not None and t_ms - nxt < self.dt_ms else t_ms + self.dt_ms
        t = t_ms / 1000.0
        self.stats["control_ticks"] += 1
        own = HorizontalState(pos.north_m, pos.east_m, pos.vn_m_s, pos.ve_m_s)
        # Nothing true to share while a lat/lon target is not placed in our frame yet; from then on,
        # every tick shares where the vehicle is, in the formation or not (module docstring).
        now = self.now = self.live.at(t) if self.target_placed else None
        if now is None:
            return None
        self.estimate.step_layer(t, self.dt_ms / 1000.0, self.encircling)
        if not self.encircling or self._hold_for_target(now, pos):
            return self._presence(t_ms, pos, now)  # climbing, waiting, flown by its pilot, held: only an obstacle
        tgt, mo = now.mission.target, now.motion
        try:  # about the target, relative to its motion
            p = to_polar(own.north_m, own.east_m, own.vn_m_s - mo.vn_m_s, own.ve_m_s - mo.ve_m_s, tgt.north_m, tgt.east_m,
                         min_radius_m=self.cfg.control.min_radius_m)
        except SingularPolarState:
            p = None
        share = None if p is None else Share(t_ms, p.angle_rad, p.rate_rad_s, p.radius_m, p.radial_speed_m_s,
                                             -pos.down_m, -pos.vd_m_s, in_doubt=self.in_doubt)
        if self.controller is not None:
            self.controller.mission, self.controller.target_motion = now.mission, now.motion
            if self.cfg.control.disturbance_observer.measured_delay:
                self.controller.input_delay_s = self.link_delay_s or 0.0  # its observer's (the trajectory interface has none)
            resets = self.controller.events.get("reference_reset", 0)
            try:
                out = self.controller.step(own, self._teammates(t, now, -pos.down_m), t)
            except Exception:  # never leave the vehicle without a setpoint
                log.exception("control step failed: holding position")
                self.stats["control_errors"] += 1
                self.controller.reset()  # what it learnt (the inputs applied, the estimates) is not what is flown now
                self.trajectory = None
                self.setpoint = (pos.north_m, pos.east_m, -self._flight_up_m())
                out = None
            if self.controller.events.get("reference_reset", 0) != resets:
                self.guard.hand_over()  # the reference restarts at the vehicle: blended in, not a step
            if out is not None:
                self.last_output = out
                self.trajectory = out.trajectory  # sampled at every send until the next step
                self.setpoint = (out.setpoint_north_m, out.setpoint_east_m, -self._flight_up_m())
                if out.share is not None and share is not None:
                    # the trajectory interface: where the vehicle is, without the EKF's noise
                    share = dataclasses.replace(share, angle_rad=out.share[0], rate_rad_s=out.share[1], radius_m=out.share[2])
        # on the escape from the target (inside min_radius_m): not on the circle, only an obstacle
        return share if share is not None else self._presence(t_ms, pos, now)

    def _presence(self, t_ms: int, pos: LocalPosition, now: Now) -> Share:
        """Where the vehicle is about the target, out of the formation: what its teammates keep clear of."""
        tgt, mo = now.mission.target, now.motion
        try:  # about the target, relative to its motion, however close to it
            p = to_polar(pos.north_m, pos.east_m, pos.vn_m_s - mo.vn_m_s, pos.ve_m_s - mo.ve_m_s, tgt.north_m, tgt.east_m)
        except SingularPolarState:  # on the target: no angle; still a position
            return Share(t_ms, 0.0, 0.0, math.hypot(pos.north_m - tgt.north_m, pos.east_m - tgt.east_m), 0.0,
                         -pos.down_m, -pos.vd_m_s, in_formation=False, in_doubt=self.in_doubt)
        # within the teammates' range (companion.team): next to the target a vehicle out of the formation
        # would otherwise have an angular rate no circling vehicle has, and be dropped
        rate = max(-MAX_RATE_RAD_S, min(MAX_RATE_RAD_S, p.rate_rad_s))
        return Share(t_ms, p.angle_rad, rate, p.radius_m, p.radial_speed_m_s, -pos.down_m, -pos.vd_m_s, in_formation=False,
                     in_doubt=self.in_doubt)

    def _teammates(self, t: float, now: Now, own_up_m: float) -> list:
        """The fresh teammates, and the lost ones where their vehicles hold; of those out of the
        formation only the ones within this vehicle's layer (``separation.in_layer``).

        Shares are about the target; a lost teammate's vehicle holds still on the ground, not
        with the target.  So where each teammate last was is kept as a point in this vehicle's
        frame, and a lost one is given to the cells about where the target is now (for a fixed
        target: the same as its last share).
        """
        fresh = [vouched(r, t, self._last_good) for r in self.team.fresh(t)]
        tgt, mo = now.mission.target, now.motion
        seen = self._last_seen
        for r in fresh:
            seen[r.sysid] = (r, t, tgt, mo)
        lost = []
        for r in self.team.lost(t):
            last = seen.get(r.sysid)
            if last is not None:  # where it was when it last shared: about the target as it was then
                fr, ft, ftgt, fmo = last
                age = ft - fr.stamp_s
                pn = ftgt.north_m - fmo.vn_m_s * age + fr.radius_m * math.cos(fr.angle_rad)
                pe = ftgt.east_m - fmo.ve_m_s * age + fr.radius_m * math.sin(fr.angle_rad)
                dn, de = pn - tgt.north_m, pe - tgt.east_m
                r = dataclasses.replace(r, angle_rad=math.atan2(de, dn) % (2 * math.pi), radius_m=math.hypot(dn, de))
            lost.append(r)
        sep, cap = self.cfg.control.separation, self.cfg.control.max_extrapolation_s
        out = []
        for r in fresh + lost:
            if separation.in_layer(own_up_m, r, t, sep, cap):
                out.append(r)
            elif r.in_formation:  # one above or below that flies in the formation (in doubt, in its own layer) is still spaced around
                out.append(dataclasses.replace(r, obstacle=False))
        return out

    def traffic_above(self, pos: LocalPosition) -> tuple[int, float] | None:
        """A teammate (sysid, horizontal metres) too near above or beside a vehicle about to take off.

        Within ``separation.spacing_needed_m`` horizontally and in the layer it will climb to
        (``vehicle.altitude_m``; one in the formation or lost, at any height): its cells would
        start inside the newcomer's once that climbs, too late for the teammate to get out of the
        way.  None when clear, or when where the teammates are is not known (no target placed).
        """
        now = self.now
        if now is None:
            return None
        t = pos.time_boot_ms / 1000.0
        clear = separation.spacing_needed_m(now.mission, self.cfg.control.separation)
        tgt = now.mission.target
        dn, de = pos.north_m - tgt.north_m, pos.east_m - tgt.east_m
        near = [(math.hypot(r.radius_m * math.cos(r.angle_rad) - dn, r.radius_m * math.sin(r.angle_rad) - de), r.sysid)
                for r in self._teammates(t, now, self.cfg.vehicle.altitude_m) if r.obstacle]
        close = [(d, s) for d, s in near if not d >= clear]
        if not close:
            return None
        d, s = min(close)
        return s, d

    def _hold_for_target(self, now: Now, pos: LocalPosition) -> bool:
        """Hold where the vehicle is while the mission says so (a stale followed target, ``follow.on_stale: stop``)."""
        if now.hold:
            if not self._target_hold:
                self._target_hold = True
                self.stats["target_hold"] += 1
                self.trajectory = None
                self.setpoint = (pos.north_m, pos.east_m, -self._flight_up_m())
            return True
        if self._target_hold:  # the target is back: fly again, from the hold (the hand-over guard blends)
            self._target_hold = False
            self.guard.hand_over()
            if self.controller is not None:
                self.controller.reset()
        return False

    def setpoint_now(self, pos: LocalPosition) -> Setpoint | None:
        """What to send now, guarded; None when nothing is commanded."""
        if self.setpoint is None:
            return None
        n, e, d = self.setpoint
        vn = ve = an = ae = 0.0
        t_ms = pos.time_boot_ms
        if self.encircling and self.trajectory is not None:
            ref = self.trajectory.at(t_ms / 1000.0 + self.cfg.control.trajectory.lead_s)
            n, e, vn, ve, an, ae = ref.north_m, ref.east_m, ref.vn_m_s, ref.ve_m_s, ref.an_m_s2, ref.ae_m_s2
        gn, ge = n, e
        if self.encircling:
            gn, ge = self.guard.slewed(t_ms, gn, ge)
        gn, ge = self.guard.bounded(pos, gn, ge)
        if (gn, ge) != (n, e):
            n, e, vn, ve, an, ae = gn, ge, 0.0, 0.0, 0.0, 0.0
        self.guard.sent(t_ms, n, e, d, self.encircling)
        mask = codec.TYPE_MASK_POSITION_VELOCITY_ACCEL if self.interface == "trajectory" else self.position_mask
        return Setpoint(t_ms, n, e, d, vn, ve, an, ae, mask)


def vouched(r: TeammateReport, t: float, last_good: dict[int, TeammateReport]) -> TeammateReport:
    """A teammate in the formation whose estimate is in doubt is spaced around where its last good
    share (kept in ``last_good``), flown on at its rate, puts it (its slot): its estimate wanders
    with the glitch, and the team would chase it.  Its height is its own (barometric)."""
    if not r.in_doubt:
        if r.in_formation:
            last_good[r.sysid] = r
        return r
    g = last_good.get(r.sysid)
    if g is None or not r.in_formation:
        return r
    return dataclasses.replace(r, angle_rad=(g.angle_rad + g.rate_rad_s * (t - g.stamp_s)) % (2 * math.pi),
                               rate_rad_s=g.rate_rad_s, radius_m=g.radius_m, radial_speed_m_s=0.0, stamp_s=t)


class SetpointGuard:
    """The guards on what is sent (module docstring): the hand-over blend and the offset bound, both counted."""

    def __init__(self, max_speed_m_s: float, max_offset_m: float, dt_ms: int, stats: Counter[str]) -> None:
        self.max_speed_m_s, self.max_offset_m, self.dt_ms, self.stats = max_speed_m_s, max_offset_m, dt_ms, stats
        self._handing_over = False  # from a hold to the controller: blended until its setpoints are caught up
        self._blend: tuple[float, float, int] | None = None  # the hand-over's offset (north_m, east_m) and when
        self.last_sent: tuple[int, float, float] | None = None  # (vehicle ms, north_m, east_m)
        self._last_down_m = 0.0
        self.max_step_m = 0.0  # the largest step (3D) between two setpoints sent in a row while encircling

    def sent(self, t_ms: int, n: float, e: float, d: float, encircling: bool) -> None:
        """What was sent (the blend's reference; the largest step)."""
        last = self.last_sent
        if encircling and last is not None and t_ms - last[0] <= 2 * self.dt_ms:
            self.max_step_m = max(self.max_step_m, math.dist((n, e, d), (last[1], last[2], self._last_down_m)))
        self.last_sent, self._last_down_m = (t_ms, n, e), d

    def hand_over(self) -> None:
        """From a hold to the controller: blend the next setpoints in from the one sent before."""
        self._handing_over, self._blend = True, None

    def slewed(self, t_ms: int, n: float, e: float) -> tuple[float, float]:
        """In a hand-over from a hold, blend from the setpoint sent before into the controller's (counted).

        Engaging, re-attaching after a restart or re-engaging after a pilot, the first controller
        setpoint can be far from the hold.  The jump is kept as an offset added to the
        controller's setpoints, shrinking at ``max_setpoint_speed_m_s``; the guard stands down
        when it is gone.  The controller's own motion passes through at once: limiting it
        instead (the setpoint itself at most that fast) delayed the MPC's feedback.  In steady
        flight that made the team oscillate through 20 % loss and 50 ms latency, and in a long
        transit (the position interface's setpoint jumps by what the MPC's input changes) it
        never caught up: twenty vehicles 4-18 m from a 10 m circle, one still 5.5 m off after
        60 s.  A setpoint sent longer than a control period ago (before a gap) is no reference.
        """
        if not self._handing_over:
            return n, e
        if self._blend is None:  # the hand-over's first controller setpoint
            last = self.last_sent
            if last is None or not 0 <= t_ms - last[0] <= self.dt_ms:
                self._handing_over = False
                return n, e
            self._blend = (last[1] - n, last[2] - e, last[0])
        off_n, off_e, from_ms = self._blend
        step = self.max_speed_m_s * max(t_ms - from_ms, 0) / 1000.0
        d = math.hypot(off_n, off_e)
        if d <= step:
            self._handing_over, self._blend = False, None
            return n, e
        keep = (d - step) / d
        self._blend = (off_n * keep, off_e * keep, t_ms)
        self.stats["setpoint_slew_limited"] += 1
        return n + off_n * keep, e + off_e * keep

    def bounded(self, pos: LocalPosition, n: float, e: float) -> tuple[float, float]:
        """Clip a setpoint to ``max_setpoint_offset_m`` from the vehicle (a guard, counted)."""
        lim = self.max_offset_m
        dn, de = n - pos.north_m, e - pos.east_m
        d = math.hypot(dn, de)
        if not math.isfinite(d):
            self.stats["setpoint_non_finite"] += 1
            return pos.north_m, pos.east_m
        if d > lim:
            self.stats["setpoint_clipped"] += 1
            return pos.north_m + dn * lim / d, pos.east_m + de * lim / d
        return n, e
