"""``companion sitl``: a team of real autopilot SITLs flown by our daemons, judged from ground truth.

The lab counterpart of ``companion swarm``, with the autopilots our users fly
instead of ``sim-vehicle``: one ArduCopter SITL (``arducopter-sitl``) or PX4
SITL with SIH (``px4-sih``) per vehicle, from the folder given by
``--autopilots`` (default ``../shared/autopilots``, see its README), and one
``companion --sysid N --config CONFIG`` daemon per vehicle, unchanged: the
daemons do everything (stream requests, mode, arming, take-off, encircle).

* Each vehicle starts on the ground at a start of a scenario (``--starts``,
  default Case 2), its home placed there around the config's latitude/longitude
  target, so each has its own EKF origin (its own local frame).
* The judge listens like a ground station, never to the daemons: ArduCopter's
  SERIAL0 (TCP 5760+10i) gives GLOBAL_POSITION_INT (the EKF) and SIM_STATE (the
  simulator's true position, altitude and velocity; SIMSTATE has no altitude);
  PX4 gives GLOBAL_POSITION_INT on its GCS link (UDP 14550) and its true state
  as HIL_STATE_QUATERNION on the SIH display link (UDP 19410+i).  Positions are
  put about the target in true metres, heights above each vehicle's home (the
  homes share ``HOME_ALT_M``, so the heights are in one frame).
* The run's t = 0 is when every vehicle is armed, in its control mode and at
  altitude; it lasts ``--duration-s`` (vehicle time) and the metrics are taken
  over the last ``--judge-s``.  The angular rate is the slope of a vehicle's
  angle over a 1 s window of its own clock (least squares over the samples in
  the window: a plain difference of two samples carries the 1e-7 degree
  quantization of the truth, ~1.1 cm, i.e. up to ~5 mrad/s at 2 m).  The gaps
  are taken at common instants of the judge's clock.
* Timed events (``--event T:ACTION:SYSID[:ARG]``, T in run seconds): ``kill``
  (SIGKILL the daemon), ``start`` (start it again), ``mode`` (the ground
  station asks the vehicle for a mode, e.g. ``mode:1:LOITER``: a pilot taking over), ``rc``
  (the ground station holds the sticks, ``rc:1:1500,1420,1500,1500``: roll, pitch, throttle, yaw
  in us, RC_CHANNELS_OVERRIDE re-sent every 0.2 s; ``rc:1:0`` gives them back to the radio);
  live mission updates to that daemon's GCS link (``gcs.url``, ``companion mission``'s
  requests): ``radius:M``, ``rate:RAD_S``, ``target:NORTH,EAST`` (metres about the
  configured target, sent as lat/lon) and ``follow:SYSID`` (0 stops following).
* ``--beacon PATH`` (``line:VN,VE``, ``circle:R,RATE``, as ``companion beacon``): a moving
  target from engagement on, FOLLOW_TARGET at 5 Hz of vehicle time on the team bus, sysid
  200, starting at the configured target; a ``follow:200`` event makes the team follow it.
  The judge then measures about where the target truly was, and each mission event gets the
  time the team took to re-form (``companion.lab.report.REFORM``, held until the next event).

Everything binds the autopilots' well-known ports; run it in a network
namespace of its own (``--isolate`` re-executes it under ``unshare -n`` with the
loopback up) when anything else might use them.  Several PX4 instances with the
same id cannot run on one machine at all (PX4 locks ``/tmp/px4_lock-i``):
``--first-instance`` moves the team.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from companion import autopilots, processes
from companion.config import load_companion
from companion.control.formation import TWO_PI, Member, ring_gaps
from companion.geo import GeoPoint
from companion.lab.report import REFORM, settled_after
from companion.paths import DEFAULT_AUTOPILOTS, REPO, SITL_KINDS
from companion.link.codec import M, Codec, GlobalPosition, Heartbeat, TrueState

if TYPE_CHECKING:
    from companion.lab.beacon import TargetPath

log = logging.getLogger(__name__)

LAUNCHER = {"arducopter": "arducopter-sitl", "px4": "px4-sih"}
HOME_ALT_M = 488.0  # the launchers' default home altitude
RATE_WINDOW_S = 1.0
MISSION_ACTIONS = ("radius", "rate", "target", "follow")
BEACON_SYSID, BEACON_RATE_HZ = 200, 5.0
# Re-formed after a mission event: every vehicle within report.REFORM (0.05 m, 0.01 rad/s, 0.05 rad) until
# the next one, for at least this long before the run's end [s].
REFORM_MIN_HELD_S = 5.0
GCS_SYSID, GCS_COMPID = 255, 190
# PX4 SIH, beyond the launcher's tuning (docs/autopilots.md, "PX4 SIH"), given at boot as PX4_PARAM_<NAME>
# (EKF2 sizes its buffers when it starts).  SIH's sensors have no delay (the airframe sets
# SENS_GPS0_DELAY 0; baro and magnetometer are 0 by default), so the fusion horizon need not trail
# the IMU by EKF2_DELAY_MAX's 200 ms (EKF2 raises it to the largest sensor delay: the airspeed
# sensor's 100 ms, which a quadrotor has none of), and the output predictor may follow the EKF
# closely (EKF2_TAU_VEL/POS, 0.25 s by default).  Measured: the team's worst radius and rate errors
# shrink by a third, their means by 40 %.  Not with --stock (PX4's defaults) nor --launcher-tuning.
PX4_SIH_TUNING: tuple[tuple[str, float], ...] = (
    ("EKF2_DELAY_MAX", 20.0), ("EKF2_ASP_DELAY", 0.0), ("EKF2_TAU_VEL", 0.05), ("EKF2_TAU_POS", 0.1))
ENGAGED_ALT_TOL_M = 0.2
# tracks.csv's columns after source,sysid: the series key of each (SitlRun.series, load_tracks)
TRACKS_CSV_COLUMNS = {"t_run_s": "t_run", "t_vehicle_s": "t_vehicle", "north_m": "north", "east_m": "east",
                      "vn_m_s": "vn", "ve_m_s": "ve", "up_m": "up"}
TRACK_COLUMNS = 7  # a Track row: wall, vehicle_s, north, east, vn, ve, up


class SitlUnavailable(RuntimeError):
    """The SITL folder (or a launcher in it) is missing: the reason, for a skip."""


@dataclass(frozen=True)
class Event:
    t_s: float  # run time (after engagement), vehicle seconds
    action: str  # kill | start | mode | rc | param | a mission action
    sysid: int
    arg: str = ""

    @staticmethod
    def parse(text: str) -> "Event":
        parts = text.split(":")
        if len(parts) not in (3, 4) or parts[1] not in ("kill", "start", "mode", "rc", "param", *MISSION_ACTIONS):
            raise ValueError(f"expected T:kill|start|mode|rc|param|{'|'.join(MISSION_ACTIONS)}:SYSID[:ARG], got {text!r}")
        ev = Event(float(parts[0]), parts[1], int(parts[2]), parts[3] if len(parts) == 4 else "")
        if ev.action == "mode" and not ev.arg:
            raise ValueError(f"{text!r}: a mode event names the mode, e.g. 60:mode:1:LOITER")
        if ev.action in MISSION_ACTIONS:
            ev.update(GeoPoint())  # raises for a bad argument
        if ev.action == "rc":
            ev.rc_pwm()  # raises for a bad argument
        if ev.action == "param":
            ev.param()  # raises for a bad argument
        return ev

    def param(self) -> tuple[str, float]:
        """A param event's NAME=VALUE (e.g. 65:param:1:SIM_GPS1_GLTCH_X=2.7e-5: a 3 m GPS glitch north)."""
        name, sep, value = self.arg.partition("=")
        try:
            v = float(value)
        except ValueError:
            v = math.nan
        if not sep or not name or len(name) > 16 or not math.isfinite(v):
            raise ValueError(f"{self.t_s:g}:param:{self.sysid}:{self.arg}: expected NAME=VALUE (a name of at most 16 characters)")
        return name, v

    def rc_pwm(self) -> tuple[int, ...]:
        """An rc event's sticks: ROLL,PITCH,THROTTLE,YAW in microseconds (1000-2000), or 0: released."""
        try:
            pwm = tuple(int(x) for x in self.arg.split(","))
        except ValueError:
            pwm = ()
        if pwm == (0,):
            return pwm
        if len(pwm) != 4 or not all(1000 <= p <= 2000 for p in pwm):
            raise ValueError(f"{self.t_s:g}:rc:{self.sysid}:{self.arg}: expected ROLL,PITCH,THROTTLE,YAW in 1000-2000 us, or 0")
        return pwm

    def update(self, target: GeoPoint):
        """The live-mission update of a mission event (its target ``NORTH,EAST`` metres about ``target``)."""
        from companion.link.codec import LatLon
        from companion.mission_client import MissionUpdate

        try:
            if self.action == "radius":
                return MissionUpdate(radius_m=float(self.arg))
            if self.action == "rate":
                return MissionUpdate(rate_rad_s=float(self.arg))
            if self.action == "follow":
                return MissionUpdate(follow_sysid=int(self.arg))
            n, e = (float(x) for x in self.arg.split(","))
        except ValueError as exc:
            raise ValueError(f"{self.t_s:g}:{self.action}:{self.sysid}:{self.arg}: {exc}") from None
        p = target.offset(n, e)
        return MissionUpdate(target=LatLon(p.lat_deg, p.lon_deg))


@dataclass
class SitlOptions:
    kind: str  # arducopter | px4
    config: Path  # every daemon's config
    starts: Path = REPO / "configs" / "scenarios" / "case2.yaml"  # the vehicles' starts (about the target)
    duration_s: float = 180.0
    judge_s: float = 80.0
    speedup: float = 4.0  # ArduCopter only (lockstep); PX4 SIH runs in real time
    first_instance: int = 0
    stock: bool = False  # PX4: the launcher's --stock (PX4's default parameters)
    log_dir: Path = Path("out/sitl")
    autopilots_dir: Path = DEFAULT_AUTOPILOTS
    events: tuple[Event, ...] = ()
    engage_timeout_s: float = 150.0  # vehicle seconds for every vehicle to be engaged
    daemon_args: tuple[str, ...] = ()
    # Autopilot parameters set over the ground-station link once it is up (PARAM_SET), e.g. to try
    # another tuning: ((name, value), ...).  The launchers' own tuning is the default.
    params: tuple[tuple[str, float], ...] = ()
    # PX4: parameters given to the launcher as PX4_PARAM_<NAME>, applied before its modules start,
    # after PX4_SIH_TUNING (unless ``launcher_tuning`` or ``stock``: the launcher's tuning alone).
    boot_params: tuple[tuple[str, float], ...] = ()
    launcher_tuning: bool = False
    n_vehicles: int | None = None  # default: every vehicle of the starts file
    beacon: str | None = None  # a moving target's path (companion.lab.beacon.TargetPath), from engagement on
    # One more vehicle, its home at (north_m, east_m) about the target: its SITL boots with the others,
    # its daemon only at a ``start`` event (a newcomer taking off while the team flies); the team is
    # engaged at t = 0 without it.
    newcomer: tuple[float, float] | None = None

    @property
    def px4_boot_params(self) -> tuple[tuple[str, float], ...]:
        """What PX4 gets at boot beyond the launcher's choice: the companion's SIH tuning, then ``boot_params``."""
        if self.kind != "px4":
            return ()
        return (() if self.stock or self.launcher_tuning else PX4_SIH_TUNING) + self.boot_params

    @property
    def clock_rate(self) -> float:
        """Vehicle seconds per wall second."""
        return self.speedup if self.kind == "arducopter" else 1.0


@dataclass
class Track:
    """What the judge heard from one vehicle."""

    # (wall, vehicle_s, north, east, vn, ve, up): up is the height above the vehicle's home [m] (truth: its
    # altitude less the home's; the EKF: GLOBAL_POSITION_INT's relative_alt); what the source does not give is NaN
    truth: list[tuple[float, float, float, float, float, float, float]] = field(default_factory=list)
    ekf: list[tuple[float, float, float, float, float, float, float]] = field(default_factory=list)
    heartbeat: Heartbeat | None = None
    relative_alt_m: float | None = None
    time_boot_s: float | None = None  # of the last time-stamped message
    modes: list[tuple[float, str, bool]] = field(default_factory=list)  # (wall, mode, armed) on every change
    last_truth_wall: float = -math.inf

    def mode(self) -> str | None:
        hb = self.heartbeat
        return None if hb is None else autopilots.mode_name(hb.autopilot, hb.custom_mode)


@dataclass(frozen=True)
class JudgedMission:
    """The mission from ``t_s`` (run time) on, as the judge measures it: the circle about ``centre``
    (metres about the configured target) or, ``follow``, about the beacon's true position."""

    t_s: float
    radius_m: float
    rate_rad_s: float
    centre: tuple[float, float] = (0.0, 0.0)
    follow: bool = False


def launcher(autopilots_dir: Path, kind: str) -> Path:
    path = Path(autopilots_dir) / LAUNCHER[kind]
    if not path.is_file() or not os.access(path, os.X_OK):
        raise SitlUnavailable(f"{path}: no {kind} SITL launcher (see ../shared/autopilots/README.md)")
    return path


class SitlRun:
    """One team: SITL processes, daemons, and the judge's links to every vehicle."""

    def __init__(self, opts: SitlOptions) -> None:
        from companion.lab.scenario import load_scenario

        if opts.kind not in SITL_KINDS:
            raise ValueError(f"kind must be one of {SITL_KINDS}, got {opts.kind!r}")
        self.opts = opts
        self.launcher = launcher(opts.autopilots_dir, opts.kind)
        self.cfg = load_companion(opts.config)
        tgt = self.cfg.mission.target
        if tgt.lat_deg is None or tgt.lon_deg is None:
            raise ValueError(f"{opts.config}: mission.target must be a lat_deg/lon_deg target: every SITL has its own local frame")
        self.target = GeoPoint(tgt.lat_deg, tgt.lon_deg, HOME_ALT_M)
        sc = load_scenario(opts.starts)
        vehicles = sc.vehicles[: opts.n_vehicles] if opts.n_vehicles else sc.vehicles
        self.sysids = [opts.first_instance + k + 1 for k in range(len(vehicles))]
        self.homes: dict[int, GeoPoint] = {}
        for s, v in zip(self.sysids, vehicles):
            n, e = v.start.position(dataclasses.replace(sc.mission.target, north_m=0.0, east_m=0.0))
            self.homes[s] = self.target.offset(n, e)
        self.newcomer: int | None = None  # its sysid (opts.newcomer): no daemon before its start event
        if opts.newcomer is not None:
            self.newcomer = self.sysids[-1] + 1
            self.sysids.append(self.newcomer)
            self.homes[self.newcomer] = self.target.offset(*opts.newcomer)
        self.tracks: dict[int, Track] = {s: Track() for s in self.sysids}
        self.sitl_procs: dict[int, subprocess.Popen] = {}
        self.daemon_procs: dict[int, subprocess.Popen] = {}
        self.daemon_starts: dict[int, int] = defaultdict(int)
        self.wall0 = time.monotonic()
        self.t_engaged_wall: float | None = None
        self.codecs: dict[int, Codec] = {}
        self._writers: dict[int, asyncio.StreamWriter] = {}
        self._udp: asyncio.DatagramTransport | None = None
        self._px4_gcs_addr: dict[int, tuple[str, int]] = {}
        self.event_log: list[dict] = []
        self._rc: dict[int, tuple[int, ...]] = {}  # sysid -> sticks held by the ground station (rc events)
        self._stop = asyncio.Event()  # the run is over (fly's)
        self._tasks: list[asyncio.Future] = []
        from companion.lab.beacon import TargetPath

        self.path = TargetPath.parse(opts.beacon) if opts.beacon else None
        # The mission the team is asked to fly, from each accepted update on (run time): the judge's.
        self.missions: list[JudgedMission] = [JudgedMission(-math.inf, self.cfg.mission.radius_m, self.cfg.mission.rate_rad_s)]

    # -- processes ------------------------------------------------------------

    def _spawn(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> subprocess.Popen:
        return processes.spawn(argv, self.opts.log_dir / f"{name}.log", env=env, append=True)  # a restarted daemon appends

    def start_sitls(self) -> None:
        o = self.opts
        work = o.log_dir / "sitl"
        work.mkdir(parents=True, exist_ok=True)
        for s in self.sysids:
            i, h = s - 1, self.homes[s]
            if o.kind == "arducopter":
                argv = [str(self.launcher), str(i), "--speedup", f"{o.speedup:g}", "--home", f"{h.lat_deg:.8f},{h.lon_deg:.8f},{h.alt_m:g},0", "--wipe"]
            else:
                argv = [str(self.launcher), str(i), "--home", f"{h.lat_deg:.8f},{h.lon_deg:.8f},{h.alt_m:g}", "--clean"]
                if o.stock:
                    argv.append("--stock")
            env = {"SITL_WORKDIR": str(work)} | {f"PX4_PARAM_{name}": f"{value:g}" for name, value in o.px4_boot_params}
            self.sitl_procs[s] = self._spawn(f"{o.kind}-{s}", argv, env=env)

    def start_daemon(self, sysid: int) -> None:
        self.daemon_starts[sysid] += 1
        argv = [sys.executable, "-m", "companion", "--sysid", str(sysid), "--config", str(self.opts.config),
                "--tlog", str(self.opts.log_dir / f"companion-{sysid}-{self.daemon_starts[sysid]}.tlog"),
                "--state-dir", str(self.opts.log_dir / f"state-{sysid}"), *self.opts.daemon_args]  # a restart finds its mission
        self.daemon_procs[sysid] = self._spawn(f"companion-{sysid}", argv)

    def kill_daemon(self, sysid: int) -> None:
        p = self.daemon_procs.get(sysid)
        if p is not None and p.poll() is None:
            p.kill()
            p.wait()

    def stop(self) -> None:
        """SIGTERM the daemons (they hand the vehicles to hold), then the autopilots."""
        for group in (self.daemon_procs, self.sitl_procs):
            processes.stop(group.values())

    def dead(self) -> list[str]:
        out = [f"{self.opts.kind}-{s} (exit {p.returncode})" for s, p in self.sitl_procs.items() if p.poll() is not None]
        return out

    # -- the judge's links ------------------------------------------------------

    def _on_message(self, sysid_hint: int | None, m: object) -> None:
        now = time.monotonic()
        sysid = getattr(m, "sysid", None)
        tr = self.tracks.get(sysid) if sysid is not None else None
        if tr is None:
            return
        if isinstance(m, Heartbeat):
            if m.mav_type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER) or m.autopilot == M.MAV_AUTOPILOT_INVALID:
                return
            prev = tr.heartbeat
            tr.heartbeat = m
            if prev is None or prev.custom_mode != m.custom_mode or prev.armed != m.armed:
                tr.modes.append((now, tr.mode() or "?", m.armed))
        elif isinstance(m, GlobalPosition):
            tr.time_boot_s = m.time_boot_ms / 1000.0
            tr.relative_alt_m = m.relative_alt_m
            n, e = self.target.ned_of(GeoPoint(m.lat_deg, m.lon_deg))
            tr.ekf.append((now, tr.time_boot_s, n, e, m.vn_m_s, m.ve_m_s, m.relative_alt_m))
        elif isinstance(m, TrueState):
            t: float | None
            if m.time_usec:
                t = m.time_usec / 1e6
            elif self.opts.kind == "arducopter":
                t = tr.time_boot_s  # SIM_STATE follows the GLOBAL_POSITION_INT of the same pass, on one TCP stream
            else:
                t = now  # SIH's display link stamps nothing (time_usec 0); PX4 SIH runs in real time
            if t is None:
                return
            n, e = self.target.ned_of(GeoPoint(m.lat_deg, m.lon_deg))
            up = math.nan if m.alt_m is None else m.alt_m - self.homes[m.sysid].alt_m
            tr.truth.append((now, t, n, e, math.nan if m.vn_m_s is None else m.vn_m_s, math.nan if m.ve_m_s is None else m.ve_m_s, up))
            tr.last_truth_wall = now

    async def _ardupilot_link(self, sysid: int, stop: asyncio.Event) -> None:
        """ArduCopter SERIAL0 (TCP 5760+10i): HEARTBEAT, GLOBAL_POSITION_INT, SIM_STATE."""
        port = 5760 + 10 * (sysid - 1)
        codec = Codec(GCS_SYSID, GCS_COMPID, dialect="ardupilotmega")
        self.codecs[sysid] = codec
        while not stop.is_set():
            try:
                reader, writer = await asyncio.open_connection("127.0.0.1", port)
            except OSError:
                await asyncio.sleep(0.2)
                continue
            self._writers[sysid] = writer
            asked = -math.inf
            try:
                while not stop.is_set():
                    tr = self.tracks[sysid]
                    now = time.monotonic()
                    if now - asked > 2.0 and (not tr.truth or now - tr.last_truth_wall > 1.0):
                        asked = now
                        # SIM_STATE, not SIMSTATE (ardupilotmega): the same true lat/lon (its degE7 lat_int/lon_int)
                        # and the altitude too; sent right after GLOBAL_POSITION_INT in the same pass
                        for msg_id in (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_SIM_STATE):
                            writer.write(codec.command_long(sysid, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 20000))
                        writer.write(codec.heartbeat(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID))
                    try:
                        data = await asyncio.wait_for(reader.read(65536), 0.5)
                    except TimeoutError:
                        continue
                    if not data:
                        break
                    for m in codec.decode_stream(data):
                        self._on_message(sysid, m)
            except (OSError, ConnectionError):
                pass
            finally:
                self._writers.pop(sysid, None)
                writer.close()

    async def _px4_links(self, stop: asyncio.Event) -> None:
        """PX4: the GCS link (UDP 14550, every instance) and each SIH display link (UDP 19410+i)."""
        loop = asyncio.get_running_loop()
        run = self

        class Proto(asyncio.DatagramProtocol):
            def __init__(self, codec: Codec) -> None:
                self.codec = codec

            def datagram_received(self, data: bytes, addr) -> None:
                for m in self.codec.decode(data):
                    if isinstance(m, (Heartbeat, GlobalPosition)) and getattr(m, "sysid", None) in run.tracks:
                        run._px4_gcs_addr[m.sysid] = addr
                    run._on_message(None, m)

        gcs_codec = Codec(GCS_SYSID, GCS_COMPID)
        self.codecs[0] = gcs_codec
        transports = []
        t, _ = await loop.create_datagram_endpoint(lambda: Proto(gcs_codec), local_addr=("127.0.0.1", 14550))
        self._udp = t
        transports.append(t)
        for s in self.sysids:
            tt, _ = await loop.create_datagram_endpoint(lambda: Proto(Codec(GCS_SYSID, GCS_COMPID)), local_addr=("127.0.0.1", 19410 + s - 1))
            transports.append(tt)
        asked: dict[int, float] = {}
        try:
            while not stop.is_set():
                now = time.monotonic()
                for s in self.sysids:
                    addr = self._px4_gcs_addr.get(s)
                    tr = self.tracks[s]
                    if addr is None:
                        continue
                    if now - asked.get(s, -math.inf) > 2.0:
                        asked[s] = now
                        self._udp.sendto(gcs_codec.heartbeat(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID), addr)
                        if not tr.ekf or now - tr.ekf[-1][0] > 1.0 or len(tr.ekf) < 10:
                            self._udp.sendto(gcs_codec.command_long(s, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                                    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20000), addr)
                try:
                    async with asyncio.timeout(0.5):
                        await stop.wait()
                except TimeoutError:
                    pass
        finally:
            for tt in transports:
                tt.close()

    def _send_to_vehicle(self, sysid: int, frame_of) -> bool:
        """Send a frame on vehicle ``sysid``'s ground-station link (``frame_of(codec)``); False if not up yet."""
        if self.opts.kind == "arducopter":
            w = self._writers.get(sysid)
            if w is None:
                return False
            w.write(frame_of(self.codecs[sysid]))
            return True
        addr = self._px4_gcs_addr.get(sysid)
        if addr is None or self._udp is None:
            return False
        self._udp.sendto(frame_of(self.codecs[0]), addr)
        return True

    def set_params(self) -> bool:
        """PARAM_SET every ``opts.params`` on every vehicle; True once all links took them."""
        ok = True
        for s in self.sysids:
            for name, value in self.opts.params:
                ok &= self._send_to_vehicle(s, lambda c: c.param_set(s, 1, name, value, M.MAV_PARAM_TYPE_REAL32))
        return ok

    def send_mode(self, sysid: int, mode: str) -> None:
        """The ground station asks vehicle ``sysid`` for ``mode`` (a pilot or operator taking over)."""
        hb = self.tracks[sysid].heartbeat
        if hb is None:
            raise RuntimeError(f"vehicle {sysid}: no HEARTBEAT yet, its autopilot is unknown")
        params = mode_params(hb.autopilot, mode)
        if self.opts.kind == "arducopter":
            w = self._writers.get(sysid)
            if w is None:
                raise RuntimeError(f"vehicle {sysid}: no ground-station link")
            w.write(self.codecs[sysid].command_long(sysid, 1, M.MAV_CMD_DO_SET_MODE, *params))
        else:
            addr = self._px4_gcs_addr.get(sysid)
            if addr is None or self._udp is None:
                raise RuntimeError(f"vehicle {sysid}: no ground-station link")
            self._udp.sendto(self.codecs[0].command_long(sysid, 1, M.MAV_CMD_DO_SET_MODE, *params), addr)

    # -- state -------------------------------------------------------------------

    def engaged(self, sysid: int) -> bool:
        tr = self.tracks[sysid]
        hb = tr.heartbeat
        if hb is None or tr.relative_alt_m is None:
            return False
        prof = autopilots.PROFILES.get(hb.autopilot)
        return (hb.armed and prof is not None and prof.in_control_mode(hb.custom_mode)
                and abs(tr.relative_alt_m - self.cfg.vehicle.altitude_m) < ENGAGED_ALT_TOL_M)

    def run_time(self, wall: float | None = None) -> float:
        """Run seconds (vehicle time, t = 0 at engagement) at a wall time of the judge."""
        assert self.t_engaged_wall is not None
        return ((time.monotonic() if wall is None else wall) - self.t_engaged_wall) * self.opts.clock_rate

    async def fly(self) -> None:
        """Start everything, wait for engagement, fly the run with its events, stop everything."""
        o = self.opts
        if o.log_dir.exists():
            shutil.rmtree(o.log_dir)
        o.log_dir.mkdir(parents=True)
        stop = self._stop
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        links = [asyncio.ensure_future(self._ardupilot_link(s, stop)) for s in self.sysids] if o.kind == "arducopter" else [
            asyncio.ensure_future(self._px4_links(stop))]
        if self.path is not None:
            links.append(asyncio.ensure_future(self._beacon(self.path, stop)))
        try:
            self.start_sitls()
            team = [s for s in self.sysids if s != self.newcomer]
            for s in team:
                self.start_daemon(s)
            print(f"{len(self.sysids)} {o.kind} SITL + {len(team)} daemons started (config {o.config}); waiting for engagement", flush=True)
            deadline = time.monotonic() + o.engage_timeout_s / o.clock_rate
            params_sent = 0
            while not all(self.engaged(s) for s in team):
                if o.params and params_sent < 3 and all(self.tracks[s].heartbeat for s in self.sysids) and self.set_params():
                    params_sent += 1
                if stop.is_set():
                    raise RuntimeError("interrupted")
                if time.monotonic() > deadline:
                    state = {s: (self.tracks[s].mode(), self.tracks[s].relative_alt_m) for s in team}
                    raise RuntimeError(f"not every vehicle engaged after {o.engage_timeout_s:g} s: {state} (logs in {o.log_dir})")
                if self.dead():
                    raise RuntimeError(f"exited early: {', '.join(self.dead())}")
                await asyncio.sleep(0.1)
            self.t_engaged_wall = time.monotonic()
            print(f"all engaged after {(self.t_engaged_wall - self.wall0) * o.clock_rate:.1f} s; flying {o.duration_s:g} s", flush=True)
            pending = sorted(o.events, key=lambda e: e.t_s)
            next_progress = 0.0
            while self.run_time() < o.duration_s:
                if stop.is_set():
                    raise RuntimeError("interrupted")
                if self.dead():
                    raise RuntimeError(f"exited early: {', '.join(self.dead())}")
                t = self.run_time()
                while pending and pending[0].t_s <= t:
                    self._do(pending.pop(0), t)
                if t >= next_progress:
                    print(self.progress_line(t), flush=True)
                    next_progress += 20.0
                await asyncio.sleep(0.05)
        finally:
            stop.set()
            await asyncio.gather(*links, *self._tasks, return_exceptions=True)
            await loop.run_in_executor(None, self.stop)

    def _do(self, ev: Event, t: float) -> None:
        print(f"t {t:6.1f} s: event {ev.action} {ev.sysid} {ev.arg}".rstrip(), flush=True)
        entry = {"t_s": t, "action": ev.action, "sysid": ev.sysid, "arg": ev.arg}
        self.event_log.append(entry)
        if ev.action == "kill":
            self.kill_daemon(ev.sysid)
        elif ev.action == "start":
            self.start_daemon(ev.sysid)
        elif ev.action == "mode":
            self.send_mode(ev.sysid, ev.arg)
        elif ev.action == "param":
            name, value = ev.param()
            if not self._send_to_vehicle(ev.sysid, lambda c: c.param_set(ev.sysid, 1, name, value, M.MAV_PARAM_TYPE_REAL32)):
                print(f"t {t:6.1f} s: vehicle {ev.sysid}: no ground-station link for {name}", flush=True)
        elif ev.action == "rc":
            pwm = ev.rc_pwm()
            if pwm == (0,):
                self._rc.pop(ev.sysid, None)
                self._send_to_vehicle(ev.sysid, lambda c: c.rc_override(ev.sysid, (0, 0, 0, 0)))  # back to the radio
            else:
                self._rc[ev.sysid] = pwm
                if not any(t.get_name() == "rc" for t in self._tasks if isinstance(t, asyncio.Task)):
                    self._tasks.append(asyncio.create_task(self._rc_loop(), name="rc"))
        else:
            self._tasks.append(asyncio.ensure_future(self._send_mission(ev, t, entry)))

    async def _rc_loop(self) -> None:
        """The held sticks (rc events), re-sent every 0.2 s of vehicle time (ArduCopter drops an override
        after RC_OVERRIDE_TIME, 3 s)."""
        while not self._stop.is_set():
            for s, pwm in list(self._rc.items()):
                self._send_to_vehicle(s, lambda c, s=s, pwm=pwm: c.rc_override(s, pwm))
            await asyncio.sleep(0.2 / self.opts.clock_rate)

    async def _send_mission(self, ev: Event, t: float, entry: dict) -> None:
        """A live mission update to daemon ``ev.sysid``'s GCS link; the mission judged from then on if accepted."""
        from companion.config import GCS_PORT_BASE, offboard_port
        from companion.mission_client import send_update

        url = f"udpout:127.0.0.1:{offboard_port(ev.sysid, GCS_PORT_BASE)}"
        res = await send_update(url, ev.update(self.target), sysid=ev.sysid)
        lines = [o.line() for o in res.outcomes]
        print(f"t {t:6.1f} s: {ev.action} {ev.arg} to {ev.sysid}: " + "; ".join(lines), flush=True)
        entry["outcomes"] = lines
        if res.exit_code == 0:
            m = self.missions[-1]
            if ev.action == "radius":
                m = dataclasses.replace(m, t_s=t, radius_m=float(ev.arg))
            elif ev.action == "rate":
                m = dataclasses.replace(m, t_s=t, rate_rad_s=float(ev.arg))
            elif ev.action == "target":
                n, e = (float(x) for x in ev.arg.split(","))
                m = dataclasses.replace(m, t_s=t, centre=(n, e), follow=False)
            else:
                m = dataclasses.replace(m, t_s=t, follow=int(ev.arg) == BEACON_SYSID and self.path is not None)
                if not m.follow and self.path is not None:  # stopped following: where the target was
                    f = self.path.at(t)
                    m = dataclasses.replace(m, centre=(f.north_m, f.east_m))
            self.missions.append(m)

    async def _beacon(self, path: TargetPath, stop: asyncio.Event) -> None:
        """The moving target: FOLLOW_TARGET on the team bus at BEACON_RATE_HZ of run (vehicle) time."""
        import socket

        from companion.lab.beacon import fix_frames

        cd = Codec(BEACON_SYSID, 1, self.cfg.team_key)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        to = (self.cfg.team.broadcast_address, self.cfg.team.port)
        k = 0
        try:
            while not stop.is_set():
                t = self.run_time() if self.t_engaged_wall is not None else None
                if t is not None and t >= k / BEACON_RATE_HZ:
                    for frame in fix_frames(cd, path, self.target, t, "follow"):
                        sock.sendto(frame, to)
                    k = int(t * BEACON_RATE_HZ) + 1
                await asyncio.sleep(0.2 / BEACON_RATE_HZ / self.opts.clock_rate)
        finally:
            sock.close()

    def progress_line(self, t: float) -> str:
        cells = []
        for s in self.sysids:
            tr = self.tracks[s]
            if not tr.truth:
                cells.append(f"{s}: -")
                continue
            _, _, n, e, _, _, up = tr.truth[-1]
            cells.append(f"{s}: r {math.hypot(n, e):5.2f} h {up:4.2f} {tr.mode()}")
        return f"t {t:6.1f} s | " + " | ".join(cells)

    # -- judging ---------------------------------------------------------------

    def series(self, sysid: int, source: str = "truth") -> dict[str, np.ndarray]:
        """One vehicle's samples: run time (judge clock, 0 at engagement), its own clock, north, east, vn, ve,
        up (height above its home; NaN where the source gave no altitude)."""
        rows = np.array(getattr(self.tracks[sysid], source) or np.zeros((0, TRACK_COLUMNS)), dtype=float).reshape(-1, TRACK_COLUMNS)
        wall, tv, n, e, vn, ve, up = rows.T
        t_run = destalled((wall - self.t_engaged_wall) * self.opts.clock_rate, tv)
        return {"t_run": t_run, "t_vehicle": tv, "north": n, "east": e, "vn": vn, "ve": ve, "up": up}

    def judge(self, source: str = "truth", window: tuple[float, float] | None = None, sysids: list[int] | None = None) -> dict:
        """Radius, rate and gap errors over ``window`` (run seconds; default the last judge_s), about the last mission."""
        o, m = self.opts, self.missions[-1]
        w = window if window is not None else (max(o.duration_s - o.judge_s, m.t_s, 0.0), o.duration_s)
        return judge({s: self._about(self.series(s, source), m) for s in (sysids or self.sysids)}, m.radius_m, m.rate_rad_s, w, source)

    def _about(self, ser: dict[str, np.ndarray], m: JudgedMission) -> dict[str, np.ndarray]:
        """A vehicle's samples about the centre of mission ``m`` (the beacon's true position when following)."""
        cn: np.ndarray | float
        ce: np.ndarray | float
        if m.follow:
            path = self.path
            assert path is not None  # a mission follows only with a beacon (a follow event without one does not)
            fixes = [path.at(t) for t in ser["t_run"]]
            cn, ce = np.array([f.north_m for f in fixes]), np.array([f.east_m for f in fixes])
        else:
            cn, ce = m.centre
        return {**ser, "north": ser["north"] - cn, "east": ser["east"] - ce}

    def reform_times(self, source: str = "truth") -> list[dict]:
        """Per accepted mission update: how long until the team held ``report.REFORM`` to the next update (or
        the run's end), for good (``report.settled_after``, on every sample), and the errors from then on;
        None if it never did, or held it for less than ``REFORM_MIN_HELD_S`` before the end."""
        out = []
        ends = [m.t_s for m in self.missions[2:]] + [self.opts.duration_s]
        for m, end in zip(self.missions[1:], ends):
            series = {s: self._about(self.series(s, source), m) for s in self.sysids}
            row: dict = {"t_s": m.t_s, "radius_m": m.radius_m, "rate_rad_s": m.rate_rad_s, "centre": m.centre,
                         "follow": m.follow, "reform_s": None}
            k = reform_time(series, m.radius_m, m.rate_rad_s, (m.t_s, end))
            if k is not None and end - (m.t_s + k) >= REFORM_MIN_HELD_S:
                rep = judge(series, m.radius_m, m.rate_rad_s, (m.t_s + k, end), source)
                row["reform_s"] = k
            else:  # the errors over the last 20 s before the next change
                rep = judge(series, m.radius_m, m.rate_rad_s, (max(m.t_s, end - 20.0), end), source)
            row.update(radius_err_max_m=rep["radius_err_max_m"], rate_err_max_rad_s=rep["rate_err_max_rad_s"],
                       gap_err_max_rad=rep["gap_err_max_rad"])
            out.append(row)
        return out

    def write_tracks(self, path: Path) -> None:
        with path.open("w") as fh:
            fh.write("source,sysid," + ",".join(TRACKS_CSV_COLUMNS) + "\n")
            for source in ("truth", "ekf"):
                for s in self.sysids:
                    ser = self.series(s, source)
                    for row in zip(*(ser[k] for k in TRACKS_CSV_COLUMNS.values())):
                        fh.write(f"{source},{s}," + ",".join(f"{v:.4f}" for v in row) + "\n")


def judge(series: dict[int, dict[str, np.ndarray]], radius_m: float, rate_rad_s: float, window: tuple[float, float],
          source: str = "truth") -> dict:
    """Radius, rate and gap errors of a team over ``window`` of run time, from each vehicle's samples
    (``t_run``, ``t_vehicle``, ``north``, ``east`` about the target, as ``SitlRun.series`` or
    ``load_tracks`` give them).  The rate is the slope of the angle over 1 s of the vehicle's own
    clock; the gaps are taken at common instants of run time, every 0.1 s."""
    t0, t1 = window
    out: dict = {"source": source, "window_s": [t0, t1], "vehicles": {}}
    angles_at: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for s, ser in series.items():
        p = polar_samples(ser, t0, t1)
        if isinstance(p, int):
            out["vehicles"][s] = {"samples": p}
            continue
        r, rate = p.radius_m, p.rate_rad_s
        out["vehicles"][s] = {
            "samples": int(p.t_run.size),
            "radius_err_max_m": float(np.max(np.abs(r - radius_m))),
            "radius_err_mean_m": float(np.mean(np.abs(r - radius_m))),
            "radius_mean_m": float(np.mean(r)),
            "rate_err_max_rad_s": float(np.max(np.abs(rate - rate_rad_s))) if rate.size else math.nan,
            "rate_err_rms_rad_s": float(np.sqrt(np.mean((rate - rate_rad_s) ** 2))) if rate.size else math.nan,
            "rate_mean_rad_s": float(np.mean(rate)) if rate.size else math.nan,
        }
        angles_at[s] = (p.t_run, p.angle_rad)
    if len(angles_at) == len(series) and len(series) > 1:
        grid, gap_err = gap_errors(angles_at, t0, t1)
        for s in series:
            out["vehicles"][s]["gap_err_max_rad"] = float(gap_err[s].max(initial=0.0))
            out["vehicles"][s]["gap_err_mean_rad"] = float(gap_err[s].sum()) / max(grid.size, 1)
    v = out["vehicles"].values()
    for key in ("radius_err_max_m", "rate_err_max_rad_s", "gap_err_max_rad", "radius_err_mean_m", "rate_err_rms_rad_s", "gap_err_mean_rad"):
        vals = [x[key] for x in v if key in x]
        out[key] = max(vals) if len(vals) == len(series) and vals else math.nan  # the worst vehicle
    return out


@dataclass(frozen=True)
class PolarSamples:
    """One vehicle's samples within a window, about the target: what ``judge`` and ``reform_time`` measure."""

    t_run: np.ndarray
    radius_m: np.ndarray
    angle_rad: np.ndarray  # unwrapped
    rate_t_run: np.ndarray  # the run time each 1 s rate window starts at
    rate_rad_s: np.ndarray  # the least-squares slope of the angle over 1 s of the vehicle's own clock


def polar_samples(ser: dict[str, np.ndarray], t0: float, t1: float) -> PolarSamples | int:
    """A vehicle's samples with run time in [t0, t1] as ``PolarSamples``, or their count when fewer than 10."""
    keep = (ser["t_run"] >= t0) & (ser["t_run"] <= t1)
    t_run, t_vehicle, n, e = ser["t_run"][keep], ser["t_vehicle"][keep], ser["north"][keep], ser["east"][keep]
    if n.size < 10:
        return int(n.size)
    ang = np.unwrap(np.arctan2(e, n))
    t_start, rate = window_slopes(t_vehicle, ang, RATE_WINDOW_S)
    return PolarSamples(t_run, np.hypot(n, e), ang, np.interp(t_start, t_vehicle, t_run), rate)


def gap_errors(angles_at: dict[int, tuple[np.ndarray, np.ndarray]], t0: float, t1: float) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """|gap ahead - 2pi/N| of every vehicle at common instants of run time, every 0.1 s of [t0, t1), from
    each vehicle's (t_run, unwrapped angle) samples: (the instants, {sysid: errors})."""
    grid = np.arange(t0, t1, 0.1)
    ang = {s: np.interp(grid, *angles_at[s]) for s in angles_at}
    gap_d = TWO_PI / len(angles_at)
    err = {s: np.zeros(grid.size) for s in angles_at}
    for k in range(grid.size):
        for mem, g in ring_gaps([Member(s, float(ang[s][k])) for s in angles_at]):
            err[mem.sysid][k] = abs(g - gap_d)
    return grid, err


def reform_time(series: dict[int, dict[str, np.ndarray]], radius_m: float, rate_rad_s: float,
                window: tuple[float, float]) -> float | None:
    """Run seconds from ``window[0]`` until every vehicle's radius, rate and gap errors stay within
    ``report.REFORM`` to ``window[1]``, each judged as ``judge`` takes it (radius per sample, rate per
    1 s window by its start, gaps on the 0.1 s grid) and timed by ``report.settled_after``; None: never."""
    t0, t1 = window
    b = REFORM
    streams: list[tuple[np.ndarray, np.ndarray]] = []
    angles_at = {}
    for s, ser in series.items():
        p = polar_samples(ser, t0, t1)
        if isinstance(p, int) or p.rate_rad_s.size == 0:
            return None
        streams.append((p.t_run, np.abs(p.radius_m - radius_m) <= b.radius_tol_m))
        streams.append((p.rate_t_run, np.abs(p.rate_rad_s - rate_rad_s) <= b.rate_tol_rad_s))
        angles_at[s] = (p.t_run, p.angle_rad)
    if len(series) > 1:
        grid, gap_err = gap_errors(angles_at, t0, t1)
        streams.append((grid, np.max(np.stack(list(gap_err.values())), axis=0) <= b.gap_tol_rad))
    times = [settled_after(t, ok, t0, t1 + 1e-9) for t, ok in streams]
    settled = [t for t in times if t is not None]
    return None if not times or len(settled) < len(times) else max(settled)


STALL_WINDOW_S = 4.0  # a sample's run time: its own clock plus the least arrival lag this close to it


def destalled(arrival_run_s: np.ndarray, t_vehicle_s: np.ndarray, window_s: float = STALL_WINDOW_S) -> np.ndarray:
    """Run times of one vehicle's samples without the recorder's stalls.

    A sample's run time is when it arrived (the one clock common to every vehicle).  When the
    recorder does not read its socket for a while (a loaded host), the samples queue and arrive
    in a burst: their arrival times bunch up although the vehicle's own clock is evenly spaced, and
    the gaps between vehicles jump (CI, ArduCopter SITL at speedup 4: a 70 ms stall, 281 ms of run
    time, one vehicle's gap error 0.053 rad against its usual 0.03).  So each sample's run time is
    its vehicle time plus the least arrival lag (arrival - vehicle time) of the samples within
    ``window_s / 2`` of its vehicle time: the lag of the samples that were not held up, which
    follows a vehicle clock that runs slower than asked (SITL under load).  A vehicle clock that
    goes back (a reboot) leaves the arrival times as they are.
    """
    arrival_run_s, t_vehicle_s = np.asarray(arrival_run_s, dtype=float), np.asarray(t_vehicle_s, dtype=float)
    n = arrival_run_s.size
    if n < 2 or not np.all(np.diff(t_vehicle_s) >= 0):
        return arrival_run_s
    lag = arrival_run_s - t_vehicle_s
    lo = np.searchsorted(t_vehicle_s, t_vehicle_s - window_s / 2, side="left")
    hi = np.searchsorted(t_vehicle_s, t_vehicle_s + window_s / 2, side="right")
    least = np.array([lag[a:b].min() for a, b in zip(lo, hi)])  # each window holds its own sample: never empty
    return t_vehicle_s + least


def load_tracks(path: Path) -> dict[str, dict[int, dict[str, np.ndarray]]]:
    """A ``tracks.csv`` back as {source: {sysid: series}} (the shape ``judge`` takes).  A file written
    before ``up_m`` was recorded loads with "up" NaN."""
    import csv

    rows: dict[tuple[str, int], list] = defaultdict(list)
    with Path(path).open() as fh:
        for r in csv.DictReader(fh):
            rows[(r["source"], int(r["sysid"]))].append([math.nan if k == "up_m" and not r.get(k) else float(r[k])
                                                          for k in TRACKS_CSV_COLUMNS])  # up_m: NaN in an older file
    out: dict[str, dict[int, dict[str, np.ndarray]]] = defaultdict(dict)
    for (source, s), vals in rows.items():
        a = np.array(vals, dtype=float).reshape(-1, len(TRACKS_CSV_COLUMNS))
        ser = {key: a[:, j] for j, key in enumerate(TRACKS_CSV_COLUMNS.values())}
        out[source][s] = {**ser, "t_run": destalled(ser["t_run"], ser["t_vehicle"])}
    return dict(out)


CLOSEST_MAX_GAP_S = 1.0  # closest_approach does not interpolate across a longer gap between a vehicle's samples


def _bridged(t: np.ndarray, grid: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Which instants of ``grid`` (within [t[0], t[-1]]) fall on a sample of the sorted ``t`` or between two
    samples at most ``max_gap_s`` apart."""
    i = np.searchsorted(t, grid, side="right")  # t[i-1] <= g < t[i]
    left = t[np.clip(i - 1, 0, t.size - 1)]
    right = t[np.clip(i, 0, t.size - 1)]
    on_sample = left == grid
    return on_sample | ((i < t.size) & (right - left <= max_gap_s))


def closest_approach(series: dict[int, dict[str, np.ndarray]], window: tuple[float, float] | None = None,
                     step_s: float = 0.1) -> dict:
    """How close the vehicles came to one another: every pair's positions (``north``, ``east`` and ``up``,
    as ``SitlRun.series`` or ``load_tracks`` give them) interpolated onto common instants of run time
    (multiples of ``step_s`` within ``window``, default all of it), where both have samples on either
    side (never extrapolated) no more than ``CLOSEST_MAX_GAP_S`` apart.  An instant where either height
    is NaN has no 3D distance; its horizontal one still counts.

    {"min_3d_m", "min_3d_pair" [a, b], "min_3d_t_run_s", "min_horizontal_m", "min_horizontal_pair",
    "min_horizontal_t_run_s", "vertical_at_min_horizontal_m" (|up a - up b| then), "pairs": one such
    row per pair ({"pair", "instants", the same keys without "_pair"})}; NaN (pair None) where no
    instant had the distance."""
    t0, t1 = window if window is not None else (-math.inf, math.inf)
    on: dict[int, dict[str, np.ndarray]] = {}
    for s in sorted(series):
        ser = series[s]
        t = np.asarray(ser["t_run"], dtype=float)
        order = np.argsort(t, kind="stable")
        up = ser.get("up")
        up = np.full(t.size, math.nan) if up is None else np.asarray(up, dtype=float)
        if t.size:
            on[s] = {"t": t[order], "north": np.asarray(ser["north"], dtype=float)[order],
                     "east": np.asarray(ser["east"], dtype=float)[order], "up": up[order]}
    nan_row = {"min_3d_m": math.nan, "min_3d_t_run_s": math.nan, "min_horizontal_m": math.nan,
               "min_horizontal_t_run_s": math.nan, "vertical_at_min_horizontal_m": math.nan}
    out: dict = {"min_3d_m": math.nan, "min_3d_pair": None, "min_3d_t_run_s": math.nan,
                 "min_horizontal_m": math.nan, "min_horizontal_pair": None, "min_horizontal_t_run_s": math.nan,
                 "vertical_at_min_horizontal_m": math.nan, "pairs": []}
    ids = sorted(on)
    for k, a in enumerate(ids):
        for b in ids[k + 1:]:
            A, B = on[a], on[b]
            lo, hi = max(A["t"][0], B["t"][0], t0), min(A["t"][-1], B["t"][-1], t1)
            row: dict = {"pair": [a, b], "instants": 0, **nan_row}
            out["pairs"].append(row)
            if lo > hi:
                continue
            grid = np.round(np.arange(math.ceil(lo / step_s - 1e-9), math.floor(hi / step_s + 1e-9) + 1) * step_s, 9)
            grid = grid[(grid >= lo) & (grid <= hi)]
            grid = grid[_bridged(A["t"], grid, CLOSEST_MAX_GAP_S) & _bridged(B["t"], grid, CLOSEST_MAX_GAP_S)]
            row["instants"] = int(grid.size)
            if not grid.size:
                continue
            d = {key: np.interp(grid, B["t"], B[key]) - np.interp(grid, A["t"], A[key]) for key in ("north", "east", "up")}
            horizontal = np.hypot(d["north"], d["east"])
            full = np.sqrt(horizontal ** 2 + d["up"] ** 2)  # NaN where either height is
            if np.isfinite(horizontal).any():
                j = int(np.nanargmin(horizontal))
                row.update(min_horizontal_m=float(horizontal[j]), min_horizontal_t_run_s=float(grid[j]),
                           vertical_at_min_horizontal_m=float(abs(d["up"][j])))
            if np.isfinite(full).any():
                j = int(np.nanargmin(full))
                row.update(min_3d_m=float(full[j]), min_3d_t_run_s=float(grid[j]))
            for kind in ("3d", "horizontal"):
                v, best = row[f"min_{kind}_m"], out[f"min_{kind}_m"]
                if math.isfinite(v) and (math.isnan(best) or v < best):  # a tie: the first pair
                    out.update({f"min_{kind}_m": v, f"min_{kind}_pair": [a, b], f"min_{kind}_t_run_s": row[f"min_{kind}_t_run_s"]})
                    if kind == "horizontal":
                        out["vertical_at_min_horizontal_m"] = row["vertical_at_min_horizontal_m"]
    return out


def format_closest(c: dict, source: str) -> str:
    """``closest_approach``'s figures in one line."""
    def at(kind: str) -> str:
        pair = c[f"min_{kind}_pair"]
        return "none" if pair is None else f"{c[f'min_{kind}_m']:.2f} m ({pair[0]}-{pair[1]} at {c[f'min_{kind}_t_run_s']:.1f} s)"
    vertical = "" if c["min_horizontal_pair"] is None else f", {c['vertical_at_min_horizontal_m']:.2f} m apart vertically then"
    return f"closest approach ({source}): 3D {at('3d')}, horizontal {at('horizontal')}{vertical}"


def window_slopes(t_s: np.ndarray, y: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(t_i, least-squares slope of y) for every window [t_i, t_i + window_s] that the samples span."""
    order = np.argsort(t_s, kind="stable")
    t, y = t_s[order], y[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, y = t[keep], y[keep]
    starts, out = [], []
    j = 0
    for i in range(t.size):
        while j < t.size and t[j] - t[i] <= window_s + 1e-9:
            j += 1
        if t[j - 1] - t[i] < 0.9 * window_s:
            break
        tw, yw = t[i:j] - t[i], y[i:j]
        tm = tw.mean()
        starts.append(t[i])
        out.append(float(np.sum((tw - tm) * (yw - yw.mean())) / np.sum((tw - tm) ** 2)))
    return np.array(starts), np.array(out)


def mode_params(autopilot: int, mode: str) -> tuple[float, float, float]:
    """DO_SET_MODE params for a mode name, in that autopilot's own numbers."""
    custom = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        numbers = {v: k for k, v in autopilots.COPTER_MODE_NAMES.items()}
        if mode not in numbers:
            raise ValueError(f"unknown ArduCopter mode {mode!r}")
        return custom, float(numbers[mode]), 0.0
    if autopilot == M.MAV_AUTOPILOT_PX4:
        from companion.link import codec

        table = {"POSCTL": (codec.PX4_MAIN_POSCTL, 0), "OFFBOARD": (codec.PX4_MAIN_OFFBOARD, 0),
                 "AUTO.LOITER": (codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LOITER), "AUTO.LAND": (codec.PX4_MAIN_AUTO, codec.PX4_AUTO_LAND),
                 "AUTO.RTL": (codec.PX4_MAIN_AUTO, codec.PX4_AUTO_RTL)}
        if mode not in table:
            raise ValueError(f"unknown PX4 mode {mode!r}")
        return custom, float(table[mode][0]), float(table[mode][1])
    raise ValueError(f"autopilot {autopilot} has no mode table")


def format_report(rep: dict, mission_rate: float) -> str:
    lines = [f"{rep['source']}, run {rep['window_s'][0]:g}-{rep['window_s'][1]:g} s:",
             "sysid  r err max  r err mean  rate err max  rate err rms  rate mean  gap err max  gap err mean  samples"]
    for s, v in rep["vehicles"].items():
        if "radius_err_max_m" not in v:
            lines.append(f"{s:5d}  (only {v['samples']} samples)")
            continue
        lines.append(f"{s:5d}  {v['radius_err_max_m']:9.4f}  {v['radius_err_mean_m']:10.4f}  {v['rate_err_max_rad_s']:12.4f}  "
                     f"{v['rate_err_rms_rad_s']:12.4f}  {v['rate_mean_rad_s']:9.4f}  {v.get('gap_err_max_rad', math.nan):11.4f}  "
                     f"{v.get('gap_err_mean_rad', math.nan):12.4f}  {v['samples']:7d}")
    lines.append(f"worst: radius {rep['radius_err_max_m']:.4f} m, rate {rep['rate_err_max_rad_s']:.4f} rad/s, gap {rep['gap_err_max_rad']:.4f} rad")
    return "\n".join(lines)


def isolate_argv(argv: list[str]) -> list[str]:
    """``argv`` run in a network namespace of its own with the loopback up (needs root or user namespaces)."""
    import shlex

    return ["unshare", "-n", "--", "sh", "-c", "ip link set lo up && exec " + " ".join(shlex.quote(a) for a in argv)]


def main(opts: SitlOptions, json_path: Path | None = None, csv_path: Path | None = None) -> int:
    run = SitlRun(opts)
    try:
        asyncio.run(run.fly())
    except RuntimeError as exc:
        print(f"companion sitl: {exc}", file=sys.stderr)
        ok = False
    else:
        ok = True
    result: dict = {"kind": opts.kind, "config": str(opts.config), "ok": ok, "sysids": run.sysids,
                    "stock": opts.stock, "boot_params": dict(opts.px4_boot_params), "params": dict(opts.params),
                    "events": run.event_log, "engaged": run.t_engaged_wall is not None,
                    "homes": {s: [h.lat_deg, h.lon_deg] for s, h in run.homes.items()},
                    "modes": {s: [((w - run.wall0) * opts.clock_rate, mode, armed) for w, mode, armed in tr.modes] for s, tr in run.tracks.items()}}
    if run.t_engaged_wall is not None:
        result["engaged_after_s"] = (run.t_engaged_wall - run.wall0) * opts.clock_rate
        result["mode_changes_run_s"] = {s: [(run.run_time(w), mode, armed) for w, mode, armed in tr.modes] for s, tr in run.tracks.items()}
        if ok:
            for source in ("truth", "ekf"):
                rep = run.judge(source)
                result[source] = rep
                print(format_report(rep, run.missions[-1].rate_rad_s))
                if len(run.missions) > 1:
                    result[f"reform_{source}"] = rows = run.reform_times(source)
                    for r in rows:
                        when = "never within the bounds" if r["reform_s"] is None else f"re-formed after {r['reform_s']:.1f} s"
                        print(f"  {source}: update at {r['t_s']:.0f} s (r {r['radius_m']:g} m, rate {r['rate_rad_s']:+g} rad/s"
                              f"{', following' if r['follow'] else ''}): {when}; then radius {r['radius_err_max_m']:.3f} m, "
                              f"rate {r['rate_err_max_rad_s']:.4f} rad/s, gaps {r['gap_err_max_rad']:.3f} rad")
        # how close the vehicles came, over the whole run after engagement (3D and horizontal)
        result["closest_approach"] = closest = {
            source: closest_approach({s: run.series(s, source) for s in run.sysids}, (0.0, math.inf)) for source in ("truth", "ekf")}
        print(format_closest(closest["truth"], "truth, run >= 0 s"))
        run.write_tracks(csv_path or opts.log_dir / "tracks.csv")
    (json_path or opts.log_dir / "result.json").write_text(json.dumps(result, indent=1))
    print(f"logs, tracks.csv and result.json in {opts.log_dir}")
    return 0 if ok else 1
