"""``companion swarm``: the whole system on one machine, watched like a GCS.

Starts one ``sim-vehicle`` and one ``companion`` process per vehicle of a
scenario (separate OS processes, real UDP, real MAVLink 2), listens to the
vehicles' ground-station stream, prints live progress, and at the end
judges the run with the same metrics as ``companion simulate``.

Time: the emulators of one swarm share a world clock (``--world``, see
``sim_vehicle.server.WorldClock``): none runs more than two physics steps
ahead of the slowest, and one that starts late is waited for.  So every
sample's own ``time_boot_ms`` is already on the common clock, and the world
time is the slowest vehicle's latest sample.  The run's t = 0 is the moment
the last vehicle is engaged (OFFBOARD or GUIDED, armed, at altitude); it
then lasts the scenario's duration.

Autopilots: each emulator speaks PX4 or ArduCopter (scenario ``autopilot``,
per vehicle ``vehicles[i].autopilot``, or ``--autopilot px4|ardupilot|mixed``).
Plant: the scenario's ``plant`` (qball, or cascaded with its ``cascaded:``
settings) goes to every emulator. With the cascaded plant the daemons see the
autopilot's estimate; the judge listens to the GCS stream, the truth.
Frames: a vehicle with an ``origin_offset`` has its own EKF origin; the swarm
moves its positions into the common frame before judging.

Live missions (``companion.lab.live``): a scenario's ``target_motion`` starts a
``companion beacon`` on the emulators' world clock (``--world``), so its path
runs on the vehicles' time and speed-up; it sends on the team bus.  Each daemon
then has a GCS link (``gcs.url``, ``--gcs-link-base-port``) when the scenario
scripts ``mission_changes``: at each ``at_s`` after engagement (on the world
clock) the swarm sends the change to its vehicle's link with the mission CLI's
``send_update`` and records the answers.  The judge measures against the
target's true path (``TargetPath.at`` of the world time) and the missions the
accepted changes made, and reports the time to re-form after each.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import math
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from companion import autopilots, processes
from companion.lab import live, report
from companion.config import GCS_PORT_BASE, TeamBusSettings, companion_yaml, offboard_port
from companion.geo import GeoPoint
from companion.link.impair import LinkFaults
from companion.lab.scenario import MissionChangeSpec, Scenario, propose_change
from companion.link.codec import Codec, Heartbeat, LatLon, LocalPosition
from companion.mission import Refused, from_config
from companion.mission_client import MissionUpdate, UpdateResult, send_update
from companion.operator import point_of

log = logging.getLogger(__name__)

ENGAGE_TIMEOUT_S = 60.0  # emulator seconds for every vehicle to be up, in OFFBOARD and at altitude (the default)
# Keep flying a little past the judged window before stopping, so the shutdown
# (daemons handing the vehicles to hold) is well clear of the last judged sample.
TAIL_S = 1.0


@dataclass
class SwarmOptions:
    speedup: float = 4.0
    duration_s: float | None = None
    base_port: int = 14540
    gcs_port: int | None = None  # default 14550, or past the offboard range for > 10 vehicles
    bus_port: int = 14660
    gcs_link_base_port: int = GCS_PORT_BASE  # the daemons' GCS links (gcs.url), sysid N on base + N - 1: the mission changes go there
    bus_address: str = TeamBusSettings.broadcast_address  # the team bus: one host's; a subnet's across machines
    altitude_m: float = 2.0
    log_dir: Path = Path("out/swarm")
    progress_interval_s: float = 10.0  # emulator seconds
    tolerance_scale: float = 1.0
    autopilot: str | None = None  # px4 | ardupilot | mixed (alternating); default: the scenario's
    team_signing: bool = False  # sign the team bus with a fresh key written to log_dir/team.key
    # For every vehicle to be up, in OFFBOARD and at altitude: wall seconds x speedup (emulator seconds
    # while the emulators keep pace).
    engage_timeout_s: float = ENGAGE_TIMEOUT_S

    def __post_init__(self) -> None:
        for name in ("speedup", "engage_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SwarmOptions.{name}: expected a finite number > 0, got {v!r}")


@dataclass
class _Track:
    raw: list[tuple[float, tuple]] = field(default_factory=list)  # (time_boot_s, (n, e, vn, ve, down))
    heartbeat: Heartbeat | None = None


class _Gcs(asyncio.DatagramProtocol):
    """Listens to every vehicle's GCS stream; positions are put into the common frame.

    ``frames`` moves each vehicle's positions from its own local frame (its
    own EKF origin and autopilot projection) into the common one.
    """

    def __init__(self, t0: float, speedup: float, frames: "Frames | None" = None) -> None:
        self.t0, self.speedup = t0, speedup
        self.codec = Codec(255, 190)
        self.tracks: dict[int, _Track] = {}
        self.frames = frames

    def wall_emulated(self) -> float:
        """Wall time since start x speedup: only for time-outs."""
        return (time.monotonic() - self.t0) * self.speedup

    def world_time(self, sysids: list[int]) -> float | None:
        """The slowest vehicle's latest time_boot (the shared world clock), once all are heard."""
        latest = []
        for s in sysids:
            tr = self.tracks.get(s)
            if tr is None or not tr.raw:
                return None
            latest.append(tr.raw[-1][0])
        return min(latest)

    def datagram_received(self, data: bytes, addr) -> None:
        for m in self.codec.decode(data):
            if isinstance(m, Heartbeat):
                self.tracks.setdefault(m.sysid, _Track()).heartbeat = m
            elif isinstance(m, LocalPosition):
                tr = self.tracks.setdefault(m.sysid, _Track())
                n, e = (m.north_m, m.east_m) if self.frames is None else self.frames.to_common(m.sysid, m.north_m, m.east_m)
                tr.raw.append((m.time_boot_ms / 1000.0, (n, e, m.vn_m_s, m.ve_m_s, m.down_m)))

    def engaged(self, sysid: int, altitude_m: float) -> bool:
        tr = self.tracks.get(sysid)
        if tr is None or tr.heartbeat is None or not tr.raw:
            return False
        hb = tr.heartbeat
        prof = autopilots.PROFILES.get(hb.autopilot)
        return hb.armed and prof is not None and prof.in_control_mode(hb.custom_mode) and abs(tr.raw[-1][1][4] + altitude_m) < 0.2

    def series(self, sysid: int) -> tuple[np.ndarray, np.ndarray]:
        """(t on the world clock, states) of one vehicle, in time order, duplicates dropped."""
        tr = self.tracks[sysid]
        tb = np.array([b for b, _ in tr.raw])
        x = np.array([s for _, s in tr.raw])
        order = np.argsort(tb, kind="stable")
        tb, x = tb[order], x[order]
        keep = np.concatenate([[True], np.diff(tb) > 0])
        return tb[keep], x[keep]


def _plain(obj):
    return json.loads(json.dumps(dataclasses.asdict(obj)))


def autopilots_of(sc: Scenario, opts: SwarmOptions) -> dict[int, str]:
    """Each vehicle's autopilot: --autopilot (px4, ardupilot, or mixed: alternating), else the scenario's."""
    if opts.autopilot == "mixed":
        return {v.sysid: ("px4", "ardupilot")[i % 2] for i, v in enumerate(sc.vehicles)}
    return {v.sysid: opts.autopilot or sc.autopilot_of(v) for v in sc.vehicles}


def origin_of(sc: Scenario, v) -> GeoPoint:
    """The vehicle's EKF origin: the common frame's origin moved by its ``origin_offset``."""
    return sc.origin.offset(v.origin_offset.north_m, v.origin_offset.east_m)


class Frames:
    """Each vehicle's local frame against the scenario's common one.

    A lab scenario (no origin offsets, a local target) has one shared frame, taken as
    the truth.  Otherwise (GPS vehicles) an emulated vehicle's local frame is what its
    autopilot makes of GPS: its own projection (``companion.geo.PROJECTIONS``, PX4's or
    ArduPilot's) about its own origin, and the judge works in true metres.
    Positions go local -> latitude/longitude -> common (the generic projection about the
    scenario's origin).  Velocities are taken as they are: the frames' north axes differ by
    far less than 1e-3 rad over a team's extent.
    """

    def __init__(self, sc: Scenario, kinds: dict[int, str]) -> None:
        self.origin = sc.origin
        self.of = {v.sysid: (origin_of(sc, v), kinds[v.sysid]) for v in sc.vehicles}
        # A lab team (one shared frame, a local target): the local frames are the truth.  Not with a
        # beacon: its path is in the common frame's metres, sent as latitude/longitude, which each
        # vehicle's autopilot projects its own way (PX4's sphere is 0.3 % off the generic projection in
        # longitude here: 5 cm at 17 m east, more than the bound a moving-target run is judged by).
        self.trivial = not sc.mission.target.geodetic and sc.target_motion is None and all(
            (v.origin_offset.north_m, v.origin_offset.east_m) == (0.0, 0.0) for v in sc.vehicles)

    def to_common(self, sysid: int, north_m: float, east_m: float) -> tuple[float, float]:
        if self.trivial or sysid not in self.of:
            return north_m, east_m
        o, kind = self.of[sysid]
        return self.origin.ned_of(o.offset(north_m, east_m, kind))

    def to_local(self, sysid: int, north_m: float, east_m: float) -> tuple[float, float]:
        if self.trivial:
            return north_m, east_m
        o, kind = self.of[sysid]
        return o.ned_of(self.origin.offset(north_m, east_m), kind)


def gcs_link_port(sysid: int, opts: SwarmOptions) -> int:
    """The port of the daemon's GCS link (``gcs.url``), where a ground station sends it mission updates."""
    return offboard_port(sysid, opts.gcs_link_base_port)


def vehicle_faults(sc: Scenario, faults: LinkFaults, sysid: int) -> LinkFaults:
    """One vehicle's faults: its own random draws (the seed mixes scenario, faults and sysid)."""
    return dataclasses.replace(faults, seed=(sc.seed * 1000 + faults.seed) * 256 + sysid)


def write_configs(sc: Scenario, opts: SwarmOptions, gcs_port: int) -> tuple[dict[int, Path], Path]:
    """One daemon config per vehicle (its own link URL) and one sim-vehicle config."""
    opts.log_dir.mkdir(parents=True, exist_ok=True)
    team_key = None
    if opts.team_signing:
        from companion.link.signing import fingerprint, write_key

        team_key = "team.key"  # beside the configs, which name it relative to themselves
        key = write_key(opts.log_dir / team_key, force=True)
        print(f"team bus signed with a fresh key, fingerprint {fingerprint(key)} ({opts.log_dir / team_key})", flush=True)
    cpaths = {}
    kinds = autopilots_of(sc, opts)
    mission = _plain(sc.mission)
    if sc.mission.target.geodetic:
        # the daemons get the target as latitude/longitude only: each places it in its own frame
        mission["target"] = {"lat_deg": sc.mission.target.lat_deg, "lon_deg": sc.mission.target.lon_deg}
    for v in sc.vehicles:
        bus = live.team_bus_rx(sc, v)
        # the daemon waits in wall time: the scenario's vehicle-time latency / speedup
        team_faults = {"rx": _plain(vehicle_faults(sc, bus, v.sysid).time_scaled(opts.speedup))} if bus.active else None
        text = companion_yaml(
            f"udpin:127.0.0.1:{offboard_port(v.sysid, opts.base_port)}", opts.bus_port, broadcast_address=opts.bus_address,
            model=_plain(sc.model), control=_plain(sc.control), mission=mission,
            engage="auto", altitude_m=opts.altitude_m, autopilot=kinds[v.sysid], interface=sc.interface,
            team_faults=team_faults, team_signing_key_file=team_key,
            # a GCS link where the scripted mission changes are sent (none without: nothing else to bind)
            gcs={"url": f"udpin:127.0.0.1:{gcs_link_port(v.sysid, opts)}"} if sc.mission_changes else None,
        )
        cpaths[v.sysid] = opts.log_dir / f"companion-{v.sysid}.yaml"
        cpaths[v.sysid].write_text("# generated by companion swarm\n" + text)
    sim = {
        "sim_vehicle": {
            "model": _plain(sc.plant_model),
            "gcs_remote": f"127.0.0.1:{gcs_port}",
            "disturbance": _plain(sc.disturbance),
            "plant": sc.plant,
            **({"cascaded": _plain(sc.cascaded)} if sc.plant == "cascaded" else {}),
        }
    }
    spath = opts.log_dir / "sim_vehicle.yaml"
    spath.write_text("# generated by companion swarm\n" + yaml.safe_dump(sim, sort_keys=False))
    return cpaths, spath


class Swarm:
    def __init__(self, sc: Scenario, opts: SwarmOptions) -> None:
        self.sc, self.opts = sc, opts
        n = len(sc.vehicles)
        max_sysid = max(v.sysid for v in sc.vehicles)
        if opts.gcs_port is not None:
            self.gcs_port = opts.gcs_port
        else:
            self.gcs_port = 14550 if not (opts.base_port <= 14550 < opts.base_port + max_sysid) else opts.base_port + max_sysid + 10
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.n = n

    def _spawn(self, name: str, argv: list[str]) -> None:
        self.procs.append((name, processes.spawn(argv, self.opts.log_dir / f"{name}.log")))

    def commands(self, cpaths: dict[int, Path], spath: Path, world: Path | None, gcs_host: str = "127.0.0.1") -> list[tuple[int, str, list[str]]]:
        """(sysid, process name, argv) of every emulator, then every daemon.

        ``world``: the emulators' shared world clock file, or None for independent clocks
        (vehicles on different machines); ``gcs_host``: where the emulators stream telemetry.
        """
        sc, o = self.sc, self.opts
        kinds = autopilots_of(sc, o)
        frames = Frames(sc, kinds)
        out = []
        for idx, v in enumerate(sc.vehicles):
            ln, le = frames.to_local(v.sysid, *v.start.position(sc.mission.target))
            org = origin_of(sc, v)
            port = offboard_port(v.sysid, o.base_port)
            out.append((v.sysid, f"sim-vehicle-{v.sysid}", [
                sys.executable, "-m", "sim_vehicle", "--sysid", str(v.sysid), "--config", str(spath),
                f"--start={ln!r},{le!r}", "--speedup", repr(o.speedup), "--seed", str(sc.seed * 1000 + idx),
                "--offboard", f"127.0.0.1:{port}", "--gcs", f"{gcs_host}:{self.gcs_port}",
                *(("--world", str(world)) if world is not None else ()),
                "--autopilot", kinds[v.sysid], "--plant", sc.plant, f"--origin={org.lat_deg!r},{org.lon_deg!r},{org.alt_m!r}",
                *self._fault_flags(v.sysid),
            ]))
        for v in sc.vehicles:
            out.append((v.sysid, f"companion-{v.sysid}", [
                sys.executable, "-m", "companion", "--sysid", str(v.sysid), "--config", str(cpaths[v.sysid]),
            ]))
        tm = sc.target_motion
        if tm is not None:  # the moving target, on the team bus, on the vehicles' clock
            o_ = sc.origin
            out.append((tm.sysid, "beacon", [
                sys.executable, "-m", "companion", "-v", "beacon", "--sysid", str(tm.sysid), "--to", f"{o.bus_address}:{o.bus_port}",
                *tm.path.flags(), f"--origin={o_.lat_deg!r},{o_.lon_deg!r},{o_.alt_m!r}", "--rate-hz", repr(tm.rate_hz),
                "--message", tm.message, *(("--stop-after", repr(tm.stop_at_s)) if tm.stop_at_s is not None else ()),
                *(("--world", str(world)) if world is not None else ()),
            ]))
        return out

    def start(self, cpaths: dict[int, Path], spath: Path) -> None:
        world = self.opts.log_dir / "world.clock"
        world.unlink(missing_ok=True)
        for _, name, argv in self.commands(cpaths, spath, world):
            self._spawn(name, argv)

    def _fault_flags(self, sysid: int) -> list[str]:
        link = self.sc.faults.vehicle_link
        if not (link.uplink.active or link.downlink.active):
            return []
        return ["--uplink-faults", vehicle_faults(self.sc, link.uplink, sysid).to_flag(),
                "--downlink-faults", vehicle_faults(self.sc, link.downlink, sysid).to_flag()]

    def stop(self) -> None:
        """SIGTERM the daemons first (they hand the vehicles to hold), then the beacon and the vehicles."""
        for group in ("companion", "beacon", "sim-vehicle"):
            processes.stop(p for name, p in self.procs if name.startswith(group))

    def dead(self) -> list[str]:
        return [f"{name} (exit {p.returncode})" for name, p in self.procs if p.poll() is not None]


def _fmt_progress(t: float, gcs: _Gcs, sc: Scenario, sysids: list[int], target: tuple[float, float, float, float] | None = None) -> str:
    """One progress line: each vehicle's radius and rate about ``target`` (north, east, vn, ve; default the mission's)."""
    tn, te, tvn, tve = target if target is not None else (sc.mission.target.north_m, sc.mission.target.east_m, 0.0, 0.0)
    cells = []
    angles = {}
    for s in sysids:
        tr = gcs.tracks.get(s)
        if tr is None or not tr.raw:
            cells.append(f"{s}: -")
            continue
        n, e, vn, ve, _ = tr.raw[-1][1]
        px, py = n - tn, e - te
        r = math.hypot(px, py)
        rate = (px * (ve - tve) - py * (vn - tvn)) / (r * r) if r > 1e-6 else 0.0
        angles[s] = math.atan2(py, px)
        cells.append(f"{s}: r {r:5.2f} rate {rate:+.3f}")
    gaps = ""
    if len(angles) > 1:
        from companion.control.formation import Member, ring_gaps

        ring = ring_gaps([Member(s, a) for s, a in angles.items()])
        gaps = " gaps " + " ".join(f"{g:.2f}" for _, g in ring)
    return f"t {t:6.1f} s | " + " | ".join(cells) + gaps


async def _watch(sw: Swarm, gcs: _Gcs, on_engaged=None, target_at=None) -> tuple[float, float]:
    """Until every vehicle is engaged, then for the run's duration: (t_start, t_end) on the common clock.
    ``on_engaged(t_start)`` is called once, when the run starts; ``target_at(t_run)``: where the progress
    lines measure from (default the mission's target)."""
    sc, o = sw.sc, sw.opts
    sysids = [v.sysid for v in sc.vehicles]
    duration = sc.duration_s if o.duration_s is None else o.duration_s
    t_start: float | None = None
    next_progress = 0.0
    wall_step = min(0.2, 1.0 / o.speedup)
    while True:
        await asyncio.sleep(wall_step)
        dead = sw.dead()
        if dead:
            raise RuntimeError(f"process exited early: {', '.join(dead)}")
        t = gcs.world_time(sysids)
        if t_start is None:
            if t is not None and all(gcs.engaged(s, o.altitude_m) for s in sysids):
                t_start = t
                print(f"all {len(sysids)} vehicles engaged at t {t:.1f} s (world clock); running {duration:g} s", flush=True)
                next_progress = t_start
                if on_engaged is not None:
                    on_engaged(t_start)
            elif gcs.wall_emulated() > o.engage_timeout_s:
                missing = [s for s in sysids if not gcs.engaged(s, o.altitude_m)]
                raise RuntimeError(f"vehicles {missing} not engaged after {o.engage_timeout_s:g} s (see logs in {o.log_dir})")
            continue
        assert t is not None  # every vehicle was heard at t_start, and a track only grows
        if t >= next_progress and t <= t_start + duration:
            print(_fmt_progress(t - t_start, gcs, sc, sysids, None if target_at is None else target_at(t - t_start)), flush=True)
            next_progress += o.progress_interval_s
        if t >= t_start + duration + TAIL_S:
            return t_start, t_start + duration


class _Changes:
    """Sends the scenario's mission changes, each at its ``at_s`` after engagement (world clock), to its vehicle's
    GCS link, one after another, and keeps what became of each: (change, run time sent, result)."""

    def __init__(self, sw: Swarm, gcs: _Gcs) -> None:
        self.sw, self.gcs = sw, gcs
        self.sysids = [v.sysid for v in sw.sc.vehicles]
        self.sent: list[tuple[MissionChangeSpec, float, UpdateResult]] = []
        self.task: asyncio.Task | None = None
        self.t_start = 0.0  # world time of engagement (the run's t = 0)

    def start(self, t_start: float) -> None:
        self.t_start = t_start
        if self.sw.sc.mission_changes:
            self.task = asyncio.ensure_future(self._run(t_start))

    def truth(self) -> live.TargetTruth | None:
        """The followed target's (its beacon runs on the world clock: the path's t is the world's)."""
        sc = self.sw.sc
        return live.TargetTruth(sc, path_offset_s=self.t_start) if sc.target_motion is not None else None

    def target_at(self, t_s: float) -> tuple[float, float, float, float]:
        """Where the team is asked to circle at run time ``t_s``, by what was sent until now."""
        ref = live.reference(self.sw.sc, np.array([t_s]), self.applied(self.truth()), self.truth())
        return float(ref.north_m[0]), float(ref.east_m[0]), float(ref.vn_m_s[0]), float(ref.ve_m_s[0])

    async def _run(self, t_start: float) -> None:
        o = self.sw.opts
        for c in self.sw.sc.mission_changes:
            while (t := self.gcs.world_time(self.sysids)) is None or t < t_start + c.at_s:
                left_s = t_start + c.at_s - (t if t is not None else t_start)
                await asyncio.sleep(min(0.05, max(0.002, 0.5 * left_s / o.speedup)))
            via = c.via
            assert via is not None  # the scenario's checked mission changes all have one
            url = f"udpout:127.0.0.1:{gcs_link_port(via, o)}"
            result = await send_update(url, self._update(c), sysid=via)
            self.sent.append((c, t - t_start, result))
            print(f"t {t - t_start:6.1f} s | {c.describe()}: " + "; ".join(x.line() for x in result.outcomes), flush=True)

    def _update(self, c: MissionChangeSpec) -> MissionUpdate:
        """What a ground station sends for ``c``: a local target as north/east where every vehicle's frame is the
        common one, else as latitude/longitude."""
        target = None
        if c.target is not None:
            t = c.target
            if t.geodetic or Frames(self.sw.sc, autopilots_of(self.sw.sc, self.sw.opts)).trivial:
                target = point_of(t)
            else:
                target = LatLon(*self.sw.sc.to_geodetic(t.north_m, t.east_m))
        return MissionUpdate(target, c.radius_m, c.rate_rad_s, c.follow)

    def applied(self, truth: live.TargetTruth | None) -> list[live.Applied]:
        """The changes as the team took them: each accepted one made the mission its daemon proposes (the
        scenario's check, the same function; ``follow: 0`` circling where the target truly was then)."""
        sc = self.sw.sc
        spec = from_config(sc.mission)
        out = []
        for c, t, result in self.sent:
            outcome = "; ".join(x.line() for x in result.outcomes)
            if result.exit_code != 0:
                out.append(live.Applied(c, t, None, outcome))
                continue
            try:
                spec = propose_change(spec, c, sc.mission, sc.control.separation, len(sc.vehicles), sc.to_local,
                                      truth.at(t)[:2] if truth is not None else None)
            except Refused as exc:  # accepted by the daemon, not by the lab's reading of it: judged as it was
                out.append(live.Applied(c, t, None, f"{outcome} (the lab refuses it: {exc})"))
                continue
            out.append(live.Applied(c, t, spec, outcome))
        return out


def _resample(gcs: _Gcs, sysids: list[int], t_start: float, t_end: float, dt: float) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    grid = np.arange(t_start, t_end + 1e-9, dt)
    states = {}
    for s in sysids:
        t, x = gcs.series(s)
        states[s] = np.column_stack([np.interp(grid, t, x[:, k]) for k in range(4)])
    return grid - t_start, states


def _final_stats(sw: Swarm) -> list[dict]:
    out = []
    for name, _ in sw.procs:
        path = sw.opts.log_dir / f"{name}.log"
        try:
            for line in path.read_text(errors="replace").splitlines():
                for tag in ("companion stats ", "sim-vehicle stats "):
                    if line.startswith(tag):
                        out.append({"process": name} | json.loads(line[len(tag):]))
        except (OSError, ValueError):
            pass
    return out


def run(sc: Scenario, opts: SwarmOptions, csv_path: Path | None = None, plot_path: Path | None = None) -> int:
    sw = Swarm(sc, opts)
    cpaths, spath = write_configs(sc, opts, sw.gcs_port)
    sysids = [v.sysid for v in sc.vehicles]
    if sc.faults.active:
        f = sc.faults
        print(f"faults injected (vehicle time): vehicle uplink {f.vehicle_link.uplink.to_flag()}; "
              f"downlink {f.vehicle_link.downlink.to_flag()}; team bus {f.team_bus.to_flag()}", flush=True)

    changes: _Changes | None = None

    async def main() -> tuple[float, float, _Gcs]:
        nonlocal changes
        loop = asyncio.get_running_loop()
        gcs = _Gcs(time.monotonic(), opts.speedup, Frames(sc, autopilots_of(sc, opts)))
        changes = _Changes(sw, gcs)
        try:
            transport, _ = await loop.create_datagram_endpoint(lambda: gcs, local_addr=("127.0.0.1", sw.gcs_port))
        except OSError as exc:
            raise RuntimeError(f"cannot listen on the ground-station port 127.0.0.1:{sw.gcs_port}: {exc.strerror}") from None
        stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            sw.start(cpaths, spath)
            watch = asyncio.ensure_future(_watch(sw, gcs, changes.start, changes.target_at))
            stopper = asyncio.ensure_future(stop.wait())
            done, _ = await asyncio.wait({watch, stopper}, return_when=asyncio.FIRST_COMPLETED)
            if watch not in done:
                watch.cancel()
                raise RuntimeError("interrupted")
            t0, t1 = watch.result()
            return t0, t1, gcs
        finally:
            for t in asyncio.all_tasks():
                if t is not asyncio.current_task():
                    t.cancel()
            await loop.run_in_executor(None, sw.stop)
            transport.close()

    try:
        t0, t1, gcs = asyncio.run(main())
    except RuntimeError as exc:
        print(f"companion swarm: {exc}", file=sys.stderr)
        _print_log_tails(sw)
        return 1
    t_s, states = _resample(gcs, sysids, t0, t1, sc.control.mpc.dt_s)
    req = sc.swarm_requirements.for_duration(t1 - t0, sc.duration_s).scaled(opts.tolerance_scale)
    assert changes is not None  # main() made it
    truth = changes.truth()
    applied = changes.applied(truth)
    series, rep, end = live.judge(sc, t_s, states, req, applied, truth=truth)
    kinds = autopilots_of(sc, opts)
    print(f"scenario {sc.name}: {len(sysids)} vehicles over MAVLink/UDP ({', '.join(f'{s} {kinds[s]}' for s in sysids)}), "
          f"{t1 - t0:g} s after engagement, speedup {opts.speedup:g}")
    print(report.format_table(rep, end))
    stats = _final_stats(sw)
    for st in stats:
        if st["process"].startswith("companion"):
            s = st["stats"]
            print(f"  {st['process']}: ticks {s.get('control_ticks', 0)}, missed deadlines {s.get('missed_deadlines', 0)}, "
                  f"setpoints {s.get('setpoints_sent', 0)}, first setpoint {st.get('first_setpoint_s')} s, "
                  f"link delay {st.get('link_delay_ms')} ms, team drops {st.get('team_dropped', {})}"
                  + (f", bus rejections {st['bus_rx_errors']}" if st.get("bus_rx_errors") else ""))
    for line in fault_summary(stats):
        print("  " + line)
    changes_ok = True
    if sc.mission_changes:
        changes_ok = len(applied) == len(sc.mission_changes) and all(a.accepted for a in applied)
        missions = {st["process"]: st.get("mission", {}) for st in stats if st["process"].startswith("companion")}
        print(f"  mission changes: {sum(a.accepted for a in applied)} of {len(sc.mission_changes)} accepted; at the end "
              + ", ".join(f"{p} flies mission {m.get('seq')} (from {m.get('origin')})" for p, m in sorted(missions.items())))
    (opts.log_dir / "stats.json").write_text(json.dumps(stats, indent=1))
    if csv_path:
        report.write_csv(csv_path, t_s, states)
        print(f"wrote {csv_path}")
    if plot_path:
        report.plot(plot_path, series, states, f"{sc.name} over MAVLink (speedup {opts.speedup:g})")
        print(f"wrote {plot_path}")
    print(f"process logs in {opts.log_dir}")
    return 0 if rep.passed and changes_ok else 1


def fault_summary(stats: list[dict]) -> list[str]:
    """What the injected faults did, summed over the team, one line per link direction."""
    totals: dict[str, Counter] = {}
    for st in stats:
        links = {f"vehicle {k}": v for k, v in st.get("faults", {}).items()}
        links |= {f"team bus {k}": v for k, v in st.get("bus_faults", {}).items()}
        for name, counts in links.items():
            totals.setdefault(name, Counter()).update(counts)
    lines = []
    for name in sorted(totals):
        c = totals[name]
        n = c["submitted"]
        dropped = c["dropped_loss"] + c["dropped_blackout"]
        lines.append(
            f"faults, {name}: {n} datagrams, dropped {dropped} ({100.0 * dropped / max(n, 1):.1f} %; blackout {c['dropped_blackout']}), "
            f"delayed {c['delayed']}, duplicated {c['duplicated']}, held back {c['held_for_reorder']}, "
            f"delivered {c['delivered']} ({c['delivered_out_of_order']} out of order)"
        )
    return lines


def _print_log_tails(sw: Swarm) -> None:
    for name, _ in sw.procs:
        path = sw.opts.log_dir / f"{name}.log"
        try:
            lines = path.read_text(errors="replace").splitlines()[-5:]
        except OSError:
            continue
        print(f"--- {path} (last lines)", file=sys.stderr)
        for line in lines:
            print("    " + line, file=sys.stderr)
