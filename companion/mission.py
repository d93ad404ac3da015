"""Live missions: what the team flies now, how an update is checked and agreed, how the team moves to it.

Pure: no sockets, clocks or logging; times are the daemon's control clock (its vehicle's
boot time, seconds), as for the team table.

The mission the team agrees on
------------------------------
``MissionSpec`` is one mission: the target (latitude/longitude, or north/east in the team's
shared local frame), the radius, the signed rate and, optionally, a system to follow.  It
carries a sequence number and the system id of the vehicle that first accepted it (its
*origin*).  Sequence 0 is the configuration's and is never sent: every vehicle starts from
its own file.  An update from a ground station makes the mission ``current.seq + 1`` with
this vehicle as its origin; every vehicle re-broadcasts the mission it flies on the team
bus, and the newest one wins by ``(seq, origin_sysid)``.  Two ground stations changing the
mission at once, on two vehicles, make two missions with the same sequence number: the one
from the higher system id wins on every vehicle.  A vehicle that missed an update hears it
again in the next re-broadcast.

Checking an update
------------------
``propose`` applies a ``Change`` (what the update asks; the rest kept) to the current
mission and checks the result against the configuration's ``mission.limits`` and the
separation the team needs: a ``Refused`` names the value, the bound and why, and nothing of
the update is applied.  A mission heard from a teammate is checked the same way
(``check``): a teammate whose configuration allows more cannot make this vehicle fly
outside its own bounds.

Moving to it
------------
``MissionTrack.at(t)`` is the mission to fly at ``t``: where the target is (a fixed point,
or a followed system's last fix extrapolated with its velocity), its velocity and
acceleration (``TargetMotion``: the controllers' feed-forward), the radius and the rate.  A
new mission does not jump: the circle's centre, radius and rate each move from where they
are to the new values along a cubic (Hermite) blend whose duration keeps its speed and
acceleration within ``mission.transition``.  The team keeps circling, spaced, while its
circle moves, so a 10 m retarget is a moving target for a few seconds.  A followed target
unheard for ``follow.timeout_s`` (or faster than ``follow.max_speed_m_s``) is stale:
``hold_circle`` brings its motion smoothly to a stop where it was extrapolated to; ``stop`` tells the caller to stop encircling (and hold)
until the target is heard again.  Until a newly followed target's first fix the team circles the
mission's target (where it was), and a target not heard within ``follow.timeout_s`` of being
followed is stale too.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

from companion.control.settings import FIXED_TARGET, Mission, SeparationSettings, Target, TargetMotion

ToLocal = Callable[[float, float], "tuple[float, float]"]  # (lat_deg, lon_deg) -> (north_m, east_m), this vehicle's frame (and back)

MAX_SEQ = 2**24 - 1  # the team bus carries the sequence number as a float32: exact up to here


class Refused(ValueError):
    """An update (or a teammate's mission) this vehicle will not fly; the message says why."""

    def __init__(self, field: str, why: str) -> None:
        super().__init__(f"{field}: {why}")
        self.field = field
        self.why = why


@dataclass(frozen=True)
class MissionSpec:
    """One mission of the team (see the module docstring)."""

    seq: int
    origin_sysid: int
    target: Target  # geodetic (lat/lon), or north/east in the team's shared local frame
    radius_m: float
    rate_rad_s: float
    follow_sysid: int | None = None  # follow this system's position; ``target`` is then where to start from

    def newer_than(self, other: "MissionSpec") -> bool:
        return (self.seq, self.origin_sysid) > (other.seq, other.origin_sysid)

    def same_mission(self, other: "MissionSpec") -> bool:
        """The same values (sequence and origin aside)."""
        return (self.target, self.radius_m, self.rate_rad_s, self.follow_sysid) == (
            other.target, other.radius_m, other.rate_rad_s, other.follow_sysid)

    def describe(self) -> str:
        t = self.target
        where = f"{t.lat_deg:.7f}, {t.lon_deg:.7f}" if t.geodetic else f"north {t.north_m:.2f} m, east {t.east_m:.2f} m"
        follow = f", following system {self.follow_sysid}" if self.follow_sysid else ""
        return (f"mission {self.seq} (from {self.origin_sysid}): r {self.radius_m:g} m, rate {self.rate_rad_s:+g} rad/s "
                f"about {where}{follow}")


def from_config(mission: Mission) -> MissionSpec:
    """Sequence 0: the configuration's mission."""
    return MissionSpec(0, 0, mission.target, mission.radius_m, mission.rate_rad_s, mission.follow.sysid)


@dataclass(frozen=True)
class Change:
    """What one update asks for; None keeps the current value.  ``follow_sysid`` 0 stops following."""

    radius_m: float | None = None
    rate_rad_s: float | None = None
    target: Target | None = None
    follow_sysid: int | None = None

    @property
    def empty(self) -> bool:
        return self == Change()


def check(spec: MissionSpec, config: Mission, separation: SeparationSettings, n_vehicles: int,
          to_local: ToLocal | None, own_sysid: int | None = None) -> None:
    """Raise ``Refused`` if ``spec`` is outside this vehicle's bounds (``config.limits``), cannot hold the team,
    or asks vehicle ``own_sysid`` to follow itself."""
    lim = config.limits
    r, w = spec.radius_m, spec.rate_rad_s
    if not (isinstance(r, (int, float)) and math.isfinite(r)):
        raise Refused("radius", f"expected a finite number, got {r!r}")
    if not (isinstance(w, (int, float)) and math.isfinite(w)):
        raise Refused("rate", f"expected a finite number, got {w!r}")
    if not lim.radius_min_m <= r <= lim.radius_max_m:
        raise Refused("radius", f"{r:g} m is outside mission.limits [{lim.radius_min_m:g}, {lim.radius_max_m:g}] m")
    if abs(w) > lim.rate_max_rad_s:
        raise Refused("rate", f"|{w:g}| rad/s is above mission.limits.rate_max_rad_s {lim.rate_max_rad_s:g} rad/s")
    if r * abs(w) > lim.speed_max_m_s:
        raise Refused("rate", f"{r:g} m x {abs(w):g} rad/s = {r * abs(w):.3f} m/s along the circle is above "
                              f"mission.limits.speed_max_m_s {lim.speed_max_m_s:g} m/s")
    if spec.follow_sysid is not None and not 1 <= spec.follow_sysid <= 255:
        raise Refused("follow", f"expected a system id 1-255 (0: stop following), got {spec.follow_sysid}")
    if own_sysid is not None and spec.follow_sysid == own_sysid:
        raise Refused("follow", f"a vehicle cannot follow itself (system {own_sysid})")
    from companion.control import separation as sep  # numpy-free

    why = sep.mission_infeasible(dataclasses.replace(config, radius_m=r), n_vehicles, separation)
    if why is not None:
        raise Refused("radius", why)
    t = spec.target
    if t.geodetic and to_local is None:
        raise Refused("target", "a latitude/longitude target needs this vehicle's GPS origin, which it has not heard")
    if spec.follow_sysid is not None and to_local is None:
        raise Refused("follow", "following a system needs this vehicle's GPS origin (its position comes as latitude/longitude)")
    if t.geodetic or config.target.geodetic:
        if to_local is None:
            raise Refused("target", "the fence (mission.limits.target_max_distance_m) about a latitude/longitude target "
                                    "needs this vehicle's GPS origin")
    d = distance_from_config_m(t, config, to_local)
    if d > lim.target_max_distance_m:
        raise Refused("target", f"{d:.1f} m from the configured target, farther than mission.limits.target_max_distance_m "
                                f"{lim.target_max_distance_m:g} m")


def local_of(target: Target, to_local: ToLocal | None) -> tuple[float, float]:
    """(north_m, east_m) of a target in this vehicle's frame (a local target is already)."""
    if target.lat_deg is not None and target.lon_deg is not None:  # geodetic
        if to_local is None:
            raise Refused("target", "a latitude/longitude target needs this vehicle's GPS origin")
        return to_local(target.lat_deg, target.lon_deg)
    return target.north_m, target.east_m


def distance_from_config_m(point: Target, config: Mission, to_local: ToLocal | None) -> float:
    n, e = local_of(point, to_local)
    cn, ce = local_of(config.target, to_local)
    return math.hypot(n - cn, e - ce)


def propose(current: MissionSpec, change: Change, own_sysid: int, config: Mission, separation: SeparationSettings,
            n_vehicles: int, to_local: ToLocal | None) -> MissionSpec:
    """The mission after ``change``, as ``current.seq + 1`` from this vehicle; ``Refused`` if it may not be flown."""
    if change.empty:
        raise Refused("update", "asks for no change")
    if current.seq >= MAX_SEQ:
        raise Refused("update", f"the mission sequence reached {MAX_SEQ}: restart the team's daemons")
    follow = current.follow_sysid
    if change.follow_sysid is not None:
        follow = None if change.follow_sysid == 0 else change.follow_sysid
    spec = MissionSpec(
        current.seq + 1, own_sysid,
        change.target if change.target is not None else current.target,
        current.radius_m if change.radius_m is None else change.radius_m,
        current.rate_rad_s if change.rate_rad_s is None else change.rate_rad_s,
        follow,
    )
    check(spec, config, separation, n_vehicles, to_local, own_sysid)
    return spec


# ---------------------------------------------------------------------------
# Transitions
# ---------------------------------------------------------------------------


def _hermite(s: float) -> tuple[float, float, float, float, float, float]:
    """h00, h10 and their first and second derivatives in s (from value/slope at 0 to 0/0 at 1)."""
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, 12 * s - 6, 6 * s - 4)


@dataclass(frozen=True)
class Blend:
    """An offset decaying from (``value``, ``slope``) at ``t0_s`` to (0, 0) at ``t0_s + duration_s``: a cubic Hermite."""

    t0_s: float
    duration_s: float
    value: float
    slope: float  # per second

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(offset, its rate, its second derivative) at ``t_s``."""
        T = self.duration_s
        if T <= 0.0 or t_s >= self.t0_s + T:
            return 0.0, 0.0, 0.0
        s = max(t_s - self.t0_s, 0.0) / T
        h00, h10, d00, d10, dd00, dd10 = _hermite(s)
        v, m = self.value, self.slope * T
        return v * h00 + m * h10, (v * d00 + m * d10) / T, (v * dd00 + m * dd10) / (T * T)

    @property
    def done_s(self) -> float:
        return self.t0_s + self.duration_s


def blend_duration_s(distances: tuple[float, ...], slopes: tuple[float, ...], speed_max: float, accel_max: float,
                     minimum_s: float = 1.0) -> float:
    """The shortest duration (10 % steps from ``minimum_s``) whose blends of every axis keep the combined
    speed within ``speed_max`` and acceleration within ``accel_max`` (checked on a grid).

    ``distances``/``slopes``: per axis (e.g. north and east), the offset and its rate at the start.
    """
    if all(d == 0.0 for d in distances) and all(v == 0.0 for v in slopes):
        return 0.0
    T = minimum_s
    grid = [i / 40 for i in range(41)]
    for _ in range(200):
        ok = True
        for s in grid:
            _, _, d00, d10, dd00, dd10 = _hermite(s)
            speed = math.sqrt(sum(((v * d00 + m * T * d10) / T) ** 2 for v, m in zip(distances, slopes)))
            accel = math.sqrt(sum(((v * dd00 + m * T * dd10) / (T * T)) ** 2 for v, m in zip(distances, slopes)))
            # the blend must not add more speed than it started with plus the limit
            if speed > (speed_max + math.hypot(*slopes)) * (1 + 1e-9) or accel > accel_max * (1 + 1e-9):
                ok = False
                break
        if ok:
            return T
        T *= 1.1
    return T


# ---------------------------------------------------------------------------
# A moving target
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Fix:
    """One position of the followed system, in this vehicle's local frame, stamped on arrival."""

    t_s: float
    north_m: float
    east_m: float
    vn_m_s: float | None = None  # None: the message carried no velocity
    ve_m_s: float | None = None
    an_m_s2: float | None = None
    ae_m_s2: float | None = None


class TargetTrack:
    """The followed target from its fixes: extrapolated between them, its velocity (and acceleration) known or estimated."""

    def __init__(self, timeout_s: float, velocity_time_constant_s: float) -> None:
        self.timeout_s = timeout_s
        self.tau_s = velocity_time_constant_s
        self.last: Fix | None = None
        self.vn = self.ve = self.an = self.ae = 0.0
        self.fixes = 0
        self.dropped = 0  # out of order

    def on_fix(self, fix: Fix) -> bool:
        last = self.last
        if last is not None and fix.t_s < last.t_s:
            self.dropped += 1
            return False
        if last is not None and fix.t_s == last.t_s:  # a second message of the same instant (GLOBAL_POSITION_INT and
            # FOLLOW_TARGET from one beacon): its position, and what it carries; the rates estimated before stay
            self.last = fix
            if fix.vn_m_s is not None and fix.ve_m_s is not None:
                self.vn, self.ve = fix.vn_m_s, fix.ve_m_s
            if fix.an_m_s2 is not None and fix.ae_m_s2 is not None:
                self.an, self.ae = fix.an_m_s2, fix.ae_m_s2
            self.fixes += 1
            return True
        dt = None if last is None or fix.t_s - last.t_s > self.timeout_s else fix.t_s - last.t_s

        def rate(given, estimate, now, before) -> tuple[float, float]:
            """What the message gives, else the low-passed difference of successive values (0 without a recent fix)."""
            if given[0] is not None and given[1] is not None:
                return given
            if dt is None:
                return 0.0, 0.0
            k = min(dt / self.tau_s, 1.0)
            return estimate[0] + k * ((now[0] - before[0]) / dt - estimate[0]), estimate[1] + k * ((now[1] - before[1]) / dt - estimate[1])

        before = (last.north_m, last.east_m) if last is not None else (0.0, 0.0)
        vn, ve = rate((fix.vn_m_s, fix.ve_m_s), (self.vn, self.ve), (fix.north_m, fix.east_m), before)
        an, ae = rate((fix.an_m_s2, fix.ae_m_s2), (self.an, self.ae), (vn, ve), (self.vn, self.ve))
        self.vn, self.ve, self.an, self.ae = vn, ve, an, ae
        self.last = fix
        self.fixes += 1
        return True

    def fresh(self, t_s: float) -> bool:
        return self.last is not None and t_s - self.last.t_s <= self.timeout_s

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.vn, self.ve)

    def at(self, t_s: float) -> tuple[float, float, float, float, float, float] | None:
        """(north_m, east_m, vn, ve, an, ae) extrapolated to ``t_s`` (velocity and acceleration held), or None if never heard."""
        f = self.last
        if f is None:
            return None
        tau = min(max(t_s - f.t_s, 0.0), self.timeout_s)
        vn, ve = self.vn + self.an * tau, self.ve + self.ae * tau
        return (f.north_m + self.vn * tau + 0.5 * self.an * tau * tau, f.east_m + self.ve * tau + 0.5 * self.ae * tau * tau,
                vn, ve, self.an, self.ae)


# ---------------------------------------------------------------------------
# The mission to fly now
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Now:
    """The mission to fly at one instant (``MissionTrack.at``)."""

    mission: Mission  # the configuration's, with the target where it is now (local frame), the radius and rate now
    motion: TargetMotion  # the target's velocity and acceleration now (the feed-forward)
    spec: MissionSpec
    stale: bool = False  # the followed target is stale
    hold: bool = False  # stop encircling and hold (a stale target with follow.on_stale: stop)
    transition: bool = False  # still moving from the previous mission


class MissionTrack:
    """The mission at any time: the spec flown, the blends from the previous one, the followed target."""

    def __init__(self, config: Mission, to_local: ToLocal | None = None, to_geodetic: ToLocal | None = None) -> None:
        self.config = config
        self.to_local = to_local
        self.to_geodetic = to_geodetic
        self.spec = from_config(config)
        self.track = TargetTrack(config.follow.timeout_s, config.follow.velocity_time_constant_s)
        self._blends: tuple[Blend, Blend, Blend, Blend] | None = None  # north, east, radius, rate
        self._frozen: tuple[float, float] | None = None  # a stale target's stop point (hold_circle)
        self._was_stale = config.follow.sysid is not None  # a followed target not heard yet: its first fix blends onto it
        self._follow_since: float | None = None  # following since (a target not heard this long after is stale)
        self._last_at_s = -math.inf  # the latest time asked for (at)
        # The Mission ``at`` last built, with the (config, n, e, r, w) it was built from: asked twice a
        # tick (the simulator, the control step), and for a fixed circle the same every tick.
        self._placed_mission: tuple[Mission, float, float, float, float, Mission] | None = None
        self.placed = not (config.target.geodetic or config.follow.sysid is not None)  # a local fixed target needs nothing

    # -- inputs ----------------------------------------------------------------

    def set_origin(self, to_local: ToLocal, to_geodetic: ToLocal | None = None) -> None:
        """This vehicle's frame is known (GPS origin): geodetic targets and fixes can be placed."""
        self.to_local, self.to_geodetic = to_local, to_geodetic
        self.placed = True

    def clock_restarted(self) -> None:
        """The vehicle's clock went back (a reboot): times kept on the old clock mean nothing on the new one.
        The spec stays; its transition ends at once and the followed target is waited for again."""
        self._blends = None
        self.track = TargetTrack(self.config.follow.timeout_s, self.config.follow.velocity_time_constant_s)
        self._frozen = self._follow_since = None
        self._was_stale = self.spec.follow_sysid is not None
        self._last_at_s = -math.inf

    def restore(self, spec: MissionSpec) -> None:
        """Fly ``spec`` from the start instead of the configuration's mission (a mission saved before a
        restart: nothing was flown before it, so no transition).  A latitude/longitude target or a followed
        system waits for the GPS origin, as the configuration's would."""
        self.spec = spec
        self._blends = self._frozen = self._follow_since = None
        self.track = TargetTrack(self.config.follow.timeout_s, self.config.follow.velocity_time_constant_s)
        self._was_stale = spec.follow_sysid is not None
        self.placed = self.to_local is not None or not (spec.target.geodetic or spec.follow_sysid is not None)

    def set(self, spec: MissionSpec, t_s: float) -> None:
        """Fly ``spec`` from ``t_s`` on, moving smoothly from the mission flown until now."""
        before = self.at(t_s) if self.placed else None
        old_follow = self.spec.follow_sysid
        self.spec = spec
        if spec.follow_sysid != old_follow:
            self.track = TargetTrack(self.config.follow.timeout_s, self.config.follow.velocity_time_constant_s)
            self._frozen = None
            self._was_stale = spec.follow_sysid is not None  # not heard yet: its first fix blends the circle onto it
            self._follow_since = t_s
        if before is None:
            self._blends = None
            return
        self._start_blend(before, t_s)

    def on_fix(self, fix: Fix) -> bool:
        """A position of the followed system (already in this vehicle's frame)."""
        t = fix.t_s
        before = self.at(t) if self.placed and (self._was_stale or self.track.last is None) else None
        if not self.track.on_fix(fix):
            return False
        if before is not None and not before.hold:  # first fix or back from stale: blend from where the circle was
            self._frozen = None
            self._start_blend(before, t)
        self._frozen = None
        return True

    # -- output ----------------------------------------------------------------

    def _commanded(self, t_s: float) -> tuple[float, float, float, float, float, float, bool, bool]:
        """Where the spec puts the centre now, before blending: (n, e, vn, ve, an, ae, stale, hold)."""
        spec = self.spec
        if spec.follow_sysid is None:
            n, e = local_of(spec.target, self.to_local)
            return n, e, 0.0, 0.0, 0.0, 0.0, False, False
        x = self.track.at(t_s)
        if x is None:  # not heard yet: circle the spec's target meanwhile; stale once unheard for the timeout
            if self._follow_since is None:
                self._follow_since = t_s
            n, e = local_of(spec.target, self.to_local)
            stale = t_s - self._follow_since > self.track.timeout_s
            return n, e, 0.0, 0.0, 0.0, 0.0, stale, stale and self.config.follow.on_stale == "stop"
        if self.track.fresh(t_s) and self.track.speed_m_s <= self.config.follow.max_speed_m_s:
            return (*x, False, False)
        # stale
        if self.config.follow.on_stale == "stop":
            return x[0], x[1], 0.0, 0.0, 0.0, 0.0, True, True
        if self._frozen is None:  # bring its motion to a stop where it was extrapolated to
            self._frozen = (x[0], x[1])
        return self._frozen[0], self._frozen[1], 0.0, 0.0, 0.0, 0.0, True, False

    def at(self, t_s: float) -> Now:
        """The mission at ``t_s`` (the target placed in this vehicle's frame).

        Times only go forward here: a call earlier than the one before is answered at the later
        time (the stale/fresh decisions and a stop point are taken once, in order)."""
        t_s = self._last_at_s = max(t_s, self._last_at_s)
        n, e, vn, ve, an, ae, stale, hold = self._commanded(t_s)
        if stale and not self._was_stale and not hold and self.track.last is not None:
            # just went stale (unheard, or too fast): stop its motion from that instant, at a constant
            # deceleration within the transition's, where that brings it
            self._was_stale = True
            t_stale = min(self.track.last.t_s + self.track.timeout_s, t_s)
            live = self._blended(t_stale, *self._track_state(t_stale))
            ln, le, lvn, lve = live[0][:4]
            stop_s = max(math.hypot(lvn, lve) / self.config.transition.target_accel_m_s2, 1.0)
            self._frozen = n, e = ln + 0.5 * lvn * stop_s, le + 0.5 * lve * stop_s
            self._start_blend_from(live, t_stale, n, e, 0.0, 0.0, stop_s)
        self._was_stale = stale
        (n, e, vn, ve, an, ae), r, w, moving = self._blended(t_s, n, e, vn, ve, an, ae)
        m = self._placed(n, e, r, w)
        motion = FIXED_TARGET if (vn, ve, an, ae) == (0.0, 0.0, 0.0, 0.0) else TargetMotion(vn, ve, an, ae)
        return Now(m, motion, self.spec, stale, hold, moving)

    def _placed(self, n: float, e: float, r: float, w: float) -> Mission:
        """The config with the target at (n, e) in this frame and the circle (r, w): the one built last when unchanged."""
        last = self._placed_mission
        if last is not None and last[0] is self.config and last[1:5] == (n, e, r, w):
            return last[5]
        m = dataclasses.replace(self.config, target=dataclasses.replace(self.config.target, north_m=n, east_m=e,
                                                                          lat_deg=None, lon_deg=None),
                                radius_m=r, rate_rad_s=w)
        self._placed_mission = (self.config, n, e, r, w, m)
        return m

    def _track_state(self, t_s: float) -> tuple[float, float, float, float, float, float]:
        x = self.track.at(t_s)
        assert x is not None
        return x

    def _blended(self, t_s: float, n: float, e: float, vn: float, ve: float, an: float, ae: float):
        r, w = self.spec.radius_m, self.spec.rate_rad_s
        moving = False
        if self._blends is not None:
            bn, be, br, bw = self._blends
            on, ovn, oan = bn.at(t_s)
            oe, ove, oae = be.at(t_s)
            n, e, vn, ve, an, ae = n + on, e + oe, vn + ovn, ve + ove, an + oan, ae + oae
            r += br.at(t_s)[0]
            w += bw.at(t_s)[0]
            moving = t_s < max(b.done_s for b in self._blends)
            if not moving:
                self._blends = None
        return (n, e, vn, ve, an, ae), r, w, moving

    def _start_blend(self, before: Now, t_s: float) -> None:
        n, e, vn, ve, _, _, _, _ = self._commanded(t_s)
        self._start_blend_from(((before.mission.target.north_m, before.mission.target.east_m, before.motion.vn_m_s,
                                 before.motion.ve_m_s, 0.0, 0.0), before.mission.radius_m, before.mission.rate_rad_s, False),
                               t_s, n, e, vn, ve)

    def _start_blend_from(self, live, t_s: float, n: float, e: float, vn: float, ve: float, duration_s: float | None = None) -> None:
        """Blend from the ``live`` state (what ``_blended`` gave) to the commanded centre (n, e, vn, ve) and the spec
        (the centre's blend over ``duration_s`` when given, else the shortest within the transition's limits)."""
        (ln, le, lvn, lve, _, _), lr, lw, _ = live
        # slopes of the scalar blends now (a transition interrupted by another keeps its motion)
        sr = sw = 0.0
        if self._blends is not None:
            _, _, br, bw = self._blends
            sr, sw = br.at(t_s)[1], bw.at(t_s)[1]
        tr = self.config.transition
        dn, de, dvn, dve = ln - n, le - e, lvn - vn, lve - ve
        T_xy = duration_s if duration_s is not None else blend_duration_s((dn, de), (dvn, dve), tr.target_speed_m_s, tr.target_accel_m_s2)
        dr, dw = lr - self.spec.radius_m, lw - self.spec.rate_rad_s
        T_r = blend_duration_s((dr,), (sr,), tr.radius_speed_m_s, tr.radius_speed_m_s)  # full speed within a second
        T_w = blend_duration_s((dw,), (sw,), tr.rate_accel_rad_s2, tr.rate_accel_rad_s2)
        self._blends = (Blend(t_s, T_xy, dn, dvn), Blend(t_s, T_xy, de, dve), Blend(t_s, T_r, dr, sr), Blend(t_s, T_w, dw, sw))
