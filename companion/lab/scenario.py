"""Scenario files: a team, its start, the mission and what a run must achieve.

Loaded with the same rules as every config (``companion.config``): validated
once, unknown keys rejected, errors naming file and key.  Used by
``companion simulate`` and ``companion swarm``; the daemon never needs it.

A scenario may also script a live mission (issue 11):

* ``target_motion``: a moving target, a beacon (``companion beacon``) flying a
  ``companion.lab.beacon.TargetPath`` (``path: {kind: line|circle|fixed,
  start_north_m, start_east_m, vn_m_s, ve_m_s, radius_m, rate_rad_s}``, metres
  about the common origin) as MAVLink system ``sysid``, sending ``message``
  (FOLLOW_TARGET: ``follow``, GLOBAL_POSITION_INT: ``global``, or ``both``) at
  ``rate_hz`` until ``stop_at_s`` (then silent: a stale target).  Its clock is
  the vehicles': ``companion simulate`` starts engaged at 0, ``companion swarm``
  runs the beacon on its emulators' world clock, which starts a few seconds
  before engagement.  The daemons follow it from the start
  (``mission.follow.sysid``), unless ``follow_from_start: false`` leaves that
  to a mission change (``follow: SYSID``).
* ``mission_changes``: updates a ground station sends during the run, each at
  ``at_s`` (run time: 0 is the moment the team is engaged) to one vehicle
  (``via``, default the first), which shares it with the team:
  ``{at_s: 40, radius_m: 3.0, via: 1}``, ``{at_s: 80, rate_rad_s: -0.1}``,
  ``{at_s: 120, target: {north_m: 10, east_m: 0}}``, ``{at_s: 160, follow: 200}``
  (``follow: 0`` stops following: the team circles where the target is then).
  Each is checked at load as the daemon checks it (``companion.mission.propose``,
  against ``mission.limits`` and the separation the team needs), in order: one
  the daemon would refuse is refused here, naming it.
* ``vehicles[i].team_bus_rx``: that vehicle's team-bus receive side, in place
  of ``faults.team_bus``, e.g. a blackout around a change so that it misses
  the update and catches up from a re-broadcast (``companion simulate`` applies
  its blackouts to the shares and the mission it hears; ``companion swarm``
  gives it to that daemon as ``team.faults.rx``, whose blackouts are on the
  vehicle clock: the emulator's, which starts a few seconds before engagement).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from companion.bounds import NonNeg, Positive, Range
from companion.config import ConfigError, build, read_yaml, section_or_file
from companion.control import separation
from companion.control.model import VehicleModel
from companion.control.settings import ControllerSettings, Mission, Target
from companion.geo import GeoPoint
from companion.lab.beacon import DEFAULT_SYSID, TargetPath
from companion.link.impair import LinkFaults, VehicleLinkFaults
from companion.mission import Change, MissionSpec, Refused, from_config, propose
from sim_vehicle.cascaded import CascadedSettings
from sim_vehicle.dynamics import Disturbance


@dataclass(frozen=True)
class Start:
    """A start position: Cartesian (north_m, east_m) or polar about the target (radius_m, angle_deg)."""

    north_m: float | None = None
    east_m: float | None = None
    radius_m: float | None = None
    angle_deg: float | None = None
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0

    def __post_init__(self) -> None:
        cart = self.north_m is not None or self.east_m is not None
        polar = self.radius_m is not None or self.angle_deg is not None
        if cart == polar:
            raise ValueError("give either north_m and east_m, or radius_m and angle_deg")
        if cart and (self.north_m is None or self.east_m is None):
            raise ValueError("give both north_m and east_m")
        if polar and (self.radius_m is None or self.angle_deg is None):
            raise ValueError("give both radius_m and angle_deg")
        if self.radius_m is not None and self.radius_m < 0:  # (polar)
            raise ValueError("radius_m must be >= 0")

    def position(self, target: Target) -> tuple[float, float]:
        if self.north_m is not None and self.east_m is not None:
            return self.north_m, self.east_m
        assert self.radius_m is not None and self.angle_deg is not None  # __post_init__: Cartesian or polar, both given
        a = math.radians(self.angle_deg)
        return target.north_m + self.radius_m * math.cos(a), target.east_m + self.radius_m * math.sin(a)


@dataclass(frozen=True)
class Offset:
    north_m: float = 0.0
    east_m: float = 0.0


Autopilot = Literal["px4", "ardupilot"]
PlantKind = Literal["qball", "cascaded"]


@dataclass(frozen=True)
class VehicleSpec:
    sysid: Annotated[int, Range(ge=1, le=255)]
    start: Start  # in the scenario's common frame
    autopilot: Autopilot | None = None  # default: the scenario's
    # Where this vehicle's EKF origin is, from the common frame's origin (GPS vehicles
    # do not share one local frame); its local positions are offset by this.
    origin_offset: Offset = field(default_factory=Offset)
    # This vehicle's team-bus receive side, in place of faults.team_bus (see the module docstring).
    team_bus_rx: LinkFaults | None = None


@dataclass(frozen=True)
class TargetMotionSpec:
    """A moving target (``target_motion``): see the module docstring."""

    path: TargetPath
    sysid: Annotated[int, Range(ge=1, le=255)] = DEFAULT_SYSID
    message: Literal["follow", "global", "both"] = "follow"
    rate_hz: Annotated[float, Range(gt=0.0, le=100.0)] = 5.0
    stop_at_s: Positive | None = None  # the beacon goes silent (a stale target)
    follow_from_start: bool = True  # the daemons' mission.follow.sysid; false: a mission change starts following

    def fix_times(self, until_s: float) -> "list[float]":
        """When the beacon sends, on its clock, up to ``until_s``: every 1/rate_hz from 0, none from ``stop_at_s``."""
        end = until_s if self.stop_at_s is None else min(until_s, self.stop_at_s - 1e-9)
        return [k / self.rate_hz for k in range(int(end * self.rate_hz + 1e-9) + 1)]


@dataclass(frozen=True)
class MissionChangeSpec:
    """One scripted live update (``mission_changes[i]``); None keeps the current value."""

    at_s: NonNeg  # run time (0: the team engaged)
    radius_m: Positive | None = None
    rate_rad_s: float | None = None
    target: Target | None = None  # north_m/east_m in the common frame, or lat_deg/lon_deg
    follow: Annotated[int, Range(ge=0, le=255)] | None = None  # a system to follow; 0: stop following
    via: Annotated[int, Range(ge=1, le=255)] | None = None  # the vehicle whose ground station sends it (default: the first)

    def change(self) -> Change:
        return Change(self.radius_m, self.rate_rad_s, self.target, self.follow)

    def describe(self) -> str:
        parts = []
        if self.radius_m is not None:
            parts.append(f"radius {self.radius_m:g} m")
        if self.rate_rad_s is not None:
            parts.append(f"rate {self.rate_rad_s:+g} rad/s")
        if self.target is not None:
            t = self.target
            parts.append(f"target {t.lat_deg:.7f}, {t.lon_deg:.7f}" if t.geodetic else f"target N {t.north_m:g} E {t.east_m:g} m")
        if self.follow is not None:
            parts.append(f"follow {self.follow}" if self.follow else "stop following")
        return f"t {self.at_s:g} s via {self.via}: " + ", ".join(parts)


@dataclass(frozen=True)
class TeamSettings:
    share_delay_s: NonNeg = 0.0  # age of a teammate's shared angle when it is used


@dataclass(frozen=True)
class ScenarioFaults:
    """Fault injection for ``companion swarm`` (``simulate`` ignores it), times in vehicle time.

    ``vehicle_link`` goes to every emulator (its offboard link), ``team_bus`` to
    every daemon's receive side: on a broadcast medium each receiver loses and
    delays on its own.  The swarm gives each vehicle its own seed.
    """

    vehicle_link: VehicleLinkFaults = field(default_factory=VehicleLinkFaults)
    team_bus: LinkFaults = field(default_factory=LinkFaults)

    @property
    def active(self) -> bool:
        return self.vehicle_link.uplink.active or self.vehicle_link.downlink.active or self.team_bus.active


@dataclass(frozen=True)
class Requirements:
    """What a run must achieve for t >= after_s (checked by simulate and swarm)."""

    after_s: NonNeg = 60.0
    radius_tol_m: Positive = 0.02
    rate_tol_rad_s: Positive = 0.005
    gap_tol_rad: Positive = 0.02

    def scaled(self, factor: float) -> "Requirements":
        return Requirements(self.after_s, self.radius_tol_m * factor, self.rate_tol_rad_s * factor, self.gap_tol_rad * factor)

    def for_duration(self, duration_s: float, scenario_duration_s: float) -> "Requirements":
        """The same share of a shortened (or lengthened) run: after_s scales with the duration."""
        return dataclasses.replace(self, after_s=self.after_s * duration_s / scenario_duration_s)


# What a run through real processes and sockets must achieve: the loop then
# carries transport latency, scheduling jitter and the emulators' clock slips.
NETWORKED_REQUIREMENTS = Requirements(after_s=60.0, radius_tol_m=0.05, rate_tol_rad_s=0.01, gap_tol_rad=0.05)


@dataclass(frozen=True)
class _ScenarioFile:
    """Schema of a scenario file (model/control as a path or inline)."""

    name: str
    vehicles: tuple[VehicleSpec, ...]
    duration_s: Positive = 120.0  # the run's length from engagement [s]
    description: str = ""
    model: Any = None
    plant_model: Any = None
    control: Any = None
    mission: Mission = field(default_factory=Mission)
    team: TeamSettings = field(default_factory=TeamSettings)
    disturbance: Disturbance = field(default_factory=Disturbance)
    faults: ScenarioFaults = field(default_factory=ScenarioFaults)
    seed: int = 0
    requirements: Requirements = field(default_factory=Requirements)
    swarm_requirements: Requirements = field(default_factory=lambda: NETWORKED_REQUIREMENTS)
    autopilot: Autopilot = "px4"  # what the emulated vehicles speak (companion swarm)
    origin: GeoPoint = field(default_factory=GeoPoint)  # geodetic origin of the common frame
    # The emulated vehicles' horizontal plant (companion swarm; simulate always flies the
    # Qball model): qball, or cascaded (a PX4/ArduCopter-like position controller on a noisy
    # estimate), with `cascaded:` overriding any of sim_vehicle.cascaded.CascadedSettings.
    plant: PlantKind = "qball"
    cascaded: CascadedSettings = field(default_factory=CascadedSettings)
    # What the daemons send (vehicle.interface, companion swarm): position (the paper's FL path),
    # trajectory (position + velocity + acceleration), or default: the one that fits the plant
    # (position for the Qball model, trajectory for the cascaded autopilot).
    interface: Literal["position", "trajectory"] | None = None
    target_motion: TargetMotionSpec | None = None
    mission_changes: tuple[MissionChangeSpec, ...] = ()


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    model: VehicleModel  # what the controllers believe
    plant_model: VehicleModel  # what the emulated vehicles are
    control: ControllerSettings
    mission: Mission
    vehicles: tuple[VehicleSpec, ...]
    team: TeamSettings
    disturbance: Disturbance
    faults: ScenarioFaults  # companion swarm only
    seed: int
    requirements: Requirements  # in-process (companion simulate)
    swarm_requirements: Requirements  # over MAVLink/UDP between processes (companion swarm)
    source: str
    autopilot: Autopilot = "px4"
    origin: GeoPoint = field(default_factory=GeoPoint)
    plant: PlantKind = "qball"  # companion swarm only
    cascaded: CascadedSettings = field(default_factory=CascadedSettings)
    interface: Literal["position", "trajectory"] = "position"  # the daemons' vehicle.interface (companion swarm)
    mission_changes: tuple[MissionChangeSpec, ...] = ()  # in time order, each with its via
    target_motion: TargetMotionSpec | None = None

    def autopilot_of(self, v: VehicleSpec) -> str:
        return v.autopilot or self.autopilot

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """A latitude/longitude in the common frame (about ``origin``)."""
        return self.origin.ned_of(GeoPoint(lat_deg, lon_deg))

    def to_geodetic(self, north_m: float, east_m: float) -> tuple[float, float]:
        p = self.origin.offset(north_m, east_m)
        return p.lat_deg, p.lon_deg


DEFAULT_MODEL = "../qball.yaml"
DEFAULT_CONTROL = "../control.yaml"


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    raw = build(_ScenarioFile, read_yaml(path), path)
    if not raw.vehicles:
        raise ConfigError(path, "vehicles", "expected at least one vehicle")
    seen: set[int] = set()
    for i, v in enumerate(raw.vehicles):
        if v.sysid in seen:
            raise ConfigError(path, f"vehicles[{i}].sysid", f"duplicate sysid {v.sysid}")
        seen.add(v.sysid)
    for key in ("requirements", "swarm_requirements"):
        after = getattr(raw, key).after_s
        if after >= raw.duration_s:
            raise ConfigError(path, f"{key}.after_s", f"expected a time before duration_s ({raw.duration_s:g} s), got {after:g}")
    model = section_or_file(raw.model if raw.model is not None else DEFAULT_MODEL, path, path, "model", VehicleModel, "model")
    plant = model if raw.plant_model is None else section_or_file(raw.plant_model, path, path, "plant_model", VehicleModel, "model")
    control = section_or_file(raw.control if raw.control is not None else DEFAULT_CONTROL, path, path, "control", ControllerSettings, "control")
    mission = raw.mission
    why = separation.mission_infeasible(mission, len(raw.vehicles), control.separation)
    if why is not None:  # the team cannot keep its separation on this circle: refuse now, not in flight
        raise ConfigError(path, "mission.radius_m", why)
    if mission.target.geodetic:  # placed in the common frame (simulate, judging); each daemon places it in its own
        n, e = raw.origin.ned_of(GeoPoint(mission.target.lat_deg, mission.target.lon_deg))
        mission = dataclasses.replace(mission, target=dataclasses.replace(mission.target, north_m=n, east_m=e))
    mission = _with_target_motion(raw, path, mission)
    changes = _checked_changes(raw, path, mission, control)
    return Scenario(
        name=raw.name,
        description=raw.description,
        duration_s=raw.duration_s,
        model=model,
        plant_model=plant,
        control=control,
        mission=mission,
        vehicles=raw.vehicles,
        team=raw.team,
        disturbance=raw.disturbance,
        faults=raw.faults,
        seed=raw.seed,
        requirements=raw.requirements,
        swarm_requirements=raw.swarm_requirements,
        source=str(path),
        autopilot=raw.autopilot,
        origin=raw.origin,
        plant=raw.plant,
        cascaded=raw.cascaded,
        interface=raw.interface or ("position" if raw.plant == "qball" else "trajectory"),
        mission_changes=changes,
        target_motion=raw.target_motion,
    )


def _with_target_motion(raw: _ScenarioFile, path: Path, mission: Mission) -> Mission:
    """The mission with the moving target followed from the start (``follow_from_start``), checked."""
    tm = raw.target_motion
    follow = mission.follow.sysid
    if tm is None:
        if follow is not None:
            raise ConfigError(path, "mission.follow.sysid", f"nothing to follow: give target_motion (a beacon as system {follow})")
        return mission
    if tm.sysid in (v.sysid for v in raw.vehicles):
        raise ConfigError(path, "target_motion.sysid", f"system {tm.sysid} is one of the team's vehicles")
    if tm.stop_at_s is not None:
        if tm.stop_at_s >= raw.duration_s:
            raise ConfigError(path, "target_motion.stop_at_s", f"expected a time before duration_s ({raw.duration_s:g} s), got {tm.stop_at_s:g}")
        if mission.follow.on_stale == "stop":
            raise ConfigError(path, "target_motion.stop_at_s", "a stale target with mission.follow.on_stale: stop leaves no circle "
                                                              "to judge the team by; the lab's stale scenarios use hold_circle")
    if not tm.follow_from_start:
        if follow is not None:
            raise ConfigError(path, "mission.follow.sysid", "target_motion.follow_from_start is false: leave it null (a mission change follows)")
        return mission
    if follow is not None and follow != tm.sysid:
        raise ConfigError(path, "mission.follow.sysid", f"expected the beacon's system {tm.sysid} (target_motion.sysid), got {follow}")
    return dataclasses.replace(mission, follow=dataclasses.replace(mission.follow, sysid=tm.sysid))


def propose_change(current: MissionSpec, c: MissionChangeSpec, mission: Mission, separation, n_vehicles: int, to_local,
                   target_now: tuple[float, float] | None) -> MissionSpec:
    """The mission the daemon on ``c.via`` makes of change ``c`` (``companion.mission.propose``; ``Refused`` if
    it would not): stopping to follow (``follow: 0``) circles where the followed target is now, ``target_now``
    (north_m, east_m), as ``companion.operator.MissionDesk`` does."""
    if c.via is None:
        raise ValueError(f"{c.describe()}: no via (the scenario's checked mission changes all have one)")
    change = c.change()
    if c.follow == 0 and current.follow_sysid is not None and target_now is not None:
        change = dataclasses.replace(change, target=Target(north_m=target_now[0], east_m=target_now[1]))
    return propose(current, change, c.via, mission, separation, n_vehicles, to_local)


# Refused.field (companion.mission) -> the key of a mission change that asked for it
_CHANGE_KEYS = {"radius": "radius_m", "rate": "rate_rad_s", "target": "target", "follow": "follow"}


def _checked_changes(raw: _ScenarioFile, path: Path, mission: Mission, control: ControllerSettings) -> tuple[MissionChangeSpec, ...]:
    """The scripted changes with their ``via``, each checked in turn as the daemon would check it."""
    sysids = [v.sysid for v in raw.vehicles]
    origin = raw.origin
    to_local = lambda lat, lon: origin.ned_of(GeoPoint(lat, lon))  # noqa: E731
    spec: MissionSpec = from_config(mission)
    out = []
    before = 0.0
    for i, c in enumerate(raw.mission_changes):
        key = f"mission_changes[{i}]"
        if c.via is None:
            c = dataclasses.replace(c, via=sysids[0])
        elif c.via not in sysids:
            raise ConfigError(path, f"{key}.via", f"expected the sysid of one of the vehicles ({', '.join(map(str, sysids))}), got {c.via}")
        if c.at_s >= raw.duration_s:
            raise ConfigError(path, f"{key}.at_s", f"expected a time before duration_s ({raw.duration_s:g} s), got {c.at_s:g}")
        if c.at_s < before:
            raise ConfigError(path, f"{key}.at_s", f"expected the changes in time order: {c.at_s:g} s is before the one before it ({before:g} s)")
        before = c.at_s
        tm = raw.target_motion
        if c.follow:
            if c.follow in sysids:
                raise ConfigError(path, f"{key}.follow", f"system {c.follow} is one of the team's vehicles")
            if tm is None or c.follow != tm.sysid:
                raise ConfigError(path, f"{key}.follow", f"nothing beacons as system {c.follow} (target_motion.sysid)")
        here = tm.path.at(c.at_s)[:2] if tm is not None else None
        try:
            spec = propose_change(spec, c, mission, control.separation, len(sysids), to_local, here)
        except Refused as exc:
            raise ConfigError(path, f"{key}.{_CHANGE_KEYS[exc.field]}" if exc.field in _CHANGE_KEYS else key,
                              f"the daemon would refuse it: {exc}") from None
        out.append(c)
    return tuple(out)




def random_starts(n: int, r_min_m: float, r_max_m: float, min_distance_m: float, seed: int) -> tuple[Start, ...]:
    """n Cartesian starts about the origin, radius uniform in [r_min_m, r_max_m] and bearing uniform,
    each at least ``min_distance_m`` from the others (drawn again until it is); the same for a seed."""
    import random

    rng = random.Random(seed)
    points: list[tuple[float, float]] = []
    for _ in range(100_000):
        if len(points) == n:
            break
        r, a = rng.uniform(r_min_m, r_max_m), rng.uniform(0.0, 2.0 * math.pi)
        p = (r * math.cos(a), r * math.sin(a))
        if all(math.dist(p, q) >= min_distance_m for q in points):
            points.append(p)
    else:
        raise ValueError(f"cannot place {n} starts {min_distance_m} m apart between {r_min_m} and {r_max_m} m")
    return tuple(Start(north_m=n_, east_m=e) for n_, e in points)


def with_team(sc: Scenario, starts, radius_m: float | None = None, **changes: Any) -> Scenario:
    """``sc`` flown by a team of len(starts) (sysids 1..N; starts relative to the target), on a circle of
    ``radius_m`` (default: the scenario's); ``changes`` replace other scenario fields (duration_s, plant, ...).
    Refused like a scenario file whose circle cannot hold the team."""
    tgt = sc.mission.target
    vehicles = tuple(
        VehicleSpec(i + 1, Start(north_m=tgt.north_m + s.position(Target())[0], east_m=tgt.east_m + s.position(Target())[1]))
        for i, s in enumerate(starts)
    )
    mission = sc.mission if radius_m is None else dataclasses.replace(sc.mission, radius_m=radius_m)
    out = dataclasses.replace(sc, vehicles=vehicles, mission=mission, **changes)
    why = separation.mission_infeasible(out.mission, len(vehicles), out.control.separation)
    if why is not None:
        raise ValueError(why)
    return out
