"""The ``companion`` command.

    companion --sysid N [--config PATH] [--tlog PATH] [--state-dir DIR]   the per-vehicle daemon
    companion swarm SCENARIO.yaml [--speedup K] [--autopilot px4|ardupilot|mixed] [--team-signing] [--csv PATH] [--plot PATH]
    companion simulate SCENARIO.yaml [--duration-s S] [--csv PATH] [--plot PATH]
    companion steptest --sysid N [--axis both|north|east] [--step-m 1] --tlog PATH [--config PATH]
    companion identify DATA.csv|STEP.tlog [MORE ...] [--base MODEL.yaml] [--output MODEL.yaml]
    companion keygen PATH [--force]                          a MAVLink 2 signing key (mode 0600)
    companion mission --url URL [--sysid N] [--target LAT,LON | --target-ned N,E] [--radius M] [--rate RAD_S]
                      [--follow SYSID|0] [--show] [--key FILE] [--timeout S]   a live mission update
    companion beacon [--sysid 200] [--to URL|HOST:PORT] [--path fixed|line:VN,VE|circle:R,RATE] ...   a moving target (lab)

Exit codes: 0 success, 1 the run did not meet its scenario's requirements (mission: an update
was refused), 2 bad configuration, data or usage (one clear message, no traceback; mission: no
answer).
This is the only module that configures logging.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import os
import sys
from datetime import datetime, timezone
from pathlib import Path

from companion import paths

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: threads only cost

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _setup_logging(verbose: int) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose > 1 else logging.INFO if verbose else logging.WARNING,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


DEFAULT_CONFIG = paths.DEFAULT_CONFIG


def _run_until_signal(daemon) -> None:
    """asyncio.run(daemon.run()) with SIGINT/SIGTERM asking it to stop: the first gracefully, the next forced."""
    import asyncio
    import signal

    async def main() -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, daemon.request_stop)
        await daemon.run()

    asyncio.run(main())


def _run_daemon(args: argparse.Namespace) -> int:
    from companion.config import load_companion
    from companion.daemon import Daemon

    if not 1 <= args.sysid <= 255:
        raise _Usage(f"--sysid: expected 1-255, got {args.sysid}")
    cfg = load_companion(args.config)
    if args.state_dir is not None:
        if not str(args.state_dir):
            raise _Usage("--state-dir: expected a directory (systemd's ${STATE_DIRECTORY} was empty?)")
        cfg = dataclasses.replace(cfg, state_dir=str(args.state_dir))
    if args.open_loop:
        ctl = cfg.control
        cfg = dataclasses.replace(cfg, control=dataclasses.replace(ctl, trajectory=dataclasses.replace(ctl.trajectory, open_loop=True)))
    daemon = Daemon(args.sysid, cfg, tlog_path=str(args.tlog) if args.tlog else None)
    _run_until_signal(daemon)
    return EXIT_OK


def _cmd_simulate(args: argparse.Namespace) -> int:
    from companion.lab import live, report, simulate
    from companion.lab.scenario import load_scenario

    sc = load_scenario(args.scenario)
    if args.duration_s is not None and not args.duration_s > 0:
        raise _Usage("--duration-s: expected a positive number of seconds")
    res = simulate.run(sc, duration_s=args.duration_s)
    series, rep, end = simulate.judge(res)
    duration = float(res.t_s[-1])
    print(f"scenario {sc.name}: {len(sc.vehicles)} vehicles, {duration:g} s simulated, control period {sc.control.mpc.dt_s:g} s")
    if any(live.team_bus_rx(sc, v).blackouts for v in sc.vehicles):
        print("faults: in-process only the team bus's blackouts (the rest applies to companion swarm)")
    elif sc.faults.active:
        print("faults: not simulated in-process (they apply to companion swarm)")
    print(report.format_table(rep, end))
    events = {s: e for s, e in res.events.items() if e}
    if events:
        print(f"controller events: {events}")
    if args.csv:
        report.write_csv(args.csv, res.t_s, res.states)
        print(f"wrote {args.csv}")
    if args.plot:
        report.plot(args.plot, series, res.states, f"{sc.name}: {sc.description.strip()}"[:110])
        print(f"wrote {args.plot}")
    return EXIT_OK if rep.passed else EXIT_FAILED


def _cmd_swarm(args: argparse.Namespace) -> int:
    from companion.lab import swarm
    from companion.lab.scenario import load_scenario

    sc = load_scenario(args.scenario)
    if not args.speedup > 0:
        raise _Usage("--speedup: expected a number > 0")
    opts = swarm.SwarmOptions(
        speedup=args.speedup,
        duration_s=args.duration_s,
        base_port=args.base_port,
        gcs_port=args.gcs_port,
        bus_port=args.bus_port,
        gcs_link_base_port=args.gcs_link_base_port,
        log_dir=args.log_dir or Path("out") / f"swarm-{sc.name}",
        tolerance_scale=args.tolerance_scale,
        autopilot=args.autopilot,
        team_signing=args.team_signing,
        engage_timeout_s=swarm.ENGAGE_TIMEOUT_S if args.engage_timeout_s is None else args.engage_timeout_s,
    )
    return swarm.run(sc, opts, csv_path=args.csv, plot_path=args.plot)


def _name_values(option: str, items: list[str]) -> tuple[tuple[str, float], ...]:
    """``NAME=NUMBER`` items (autopilot parameters) as (name, value) pairs; a bad one is a usage error."""
    out = []
    for item in items:
        name, eq, value = item.partition("=")
        try:
            out.append((name.strip(), float(value)))
        except ValueError:
            raise _Usage(f"{option}: expected NAME=NUMBER, got {item!r}") from None
        if not eq or not name.strip() or len(name.strip()) > 16:
            raise _Usage(f"{option}: expected NAME=NUMBER (a parameter name of at most 16 characters), got {item!r}")
    return tuple(out)


def _cmd_sitl(args: argparse.Namespace) -> int:
    from companion.lab import sitl

    if args.isolate:
        argv = [sys.executable, "-m", "companion"] + [a for a in sys.argv[1:] if a != "--isolate"]
        os.execvp("unshare", sitl.isolate_argv(argv))
    try:
        events = tuple(sitl.Event.parse(e) for e in args.event)
    except ValueError as exc:
        raise _Usage(f"--event: {exc}") from None
    params, boot_params = _name_values("--param", args.param), _name_values("--boot-param", args.boot_param)
    if boot_params and args.kind != "px4":
        raise _Usage("--boot-param: PX4 only (given to px4-sih as PX4_PARAM_<NAME>); use --param for ArduCopter")
    if args.floor and (args.vehicles not in (None, 1) or args.newcomer is not None):
        raise _Usage("--floor: one vehicle alone (no --vehicles N > 1, no --newcomer)")
    opts = sitl.SitlOptions(
        kind=args.kind, config=args.config_file or paths.REPO / "configs" / "sitl" / ("arducopter.yaml" if args.kind == "arducopter" else "px4-sih.yaml"),
        starts=args.starts, duration_s=args.duration_s, judge_s=args.judge_s, speedup=args.speedup,
        first_instance=args.first_instance, stock=args.stock, log_dir=args.log_dir or Path("out") / f"sitl-{args.kind}",
        autopilots_dir=args.autopilots, events=events, n_vehicles=1 if args.floor else args.vehicles, params=params, beacon=args.beacon,
        boot_params=boot_params, launcher_tuning=args.launcher_tuning, newcomer=args.newcomer,
        daemon_args=("--open-loop",) if args.floor else (),
    )
    try:
        return sitl.main(opts, json_path=args.json)
    except sitl.SitlUnavailable as exc:
        raise _Usage(str(exc)) from None


def _cmd_steptest(args: argparse.Namespace) -> int:
    from companion.config import load_companion
    from companion.daemon import Daemon
    from companion.steptest import StepTestMission

    if not 1 <= args.sysid <= 255:
        raise _Usage(f"--sysid: expected 1-255, got {args.sysid}")
    if not (abs(args.step_m) > 0 and abs(args.step_m) <= 10):
        raise _Usage("--step-m: expected a non-zero step of at most 10 m")
    for flag, value in (("--before-s", args.before_s), ("--after-s", args.after_s)):
        if not (value > 0 and value <= 600):
            raise _Usage(f"{flag}: expected a number of seconds > 0 and <= 600, got {value:g}")
    cfg = load_companion(args.config)
    test = StepTestMission(args.axis, args.step_m, args.before_s, args.after_s)
    args.tlog.unlink(missing_ok=True)  # one step test per file (the daemon's own tlog appends)
    daemon = Daemon(args.sysid, cfg, tlog_path=str(args.tlog), join_team=False, mission=test)
    _run_until_signal(daemon)
    if not test.done:
        got = f"recorded: {', '.join(test.steps_done)}" if test.steps_done else "no step recorded"
        print(f"companion: step test not completed (phase {daemon.phase.value}; {got}); {args.tlog} holds what was recorded",
              file=sys.stderr)
        return EXIT_FAILED
    base = "" if args.axis == "both" else " --base MODEL.yaml"
    print(f"step test ({', '.join(test.steps_done)}) recorded to {args.tlog}; fit it with: "
          f"companion identify {args.tlog}{base} -o MODEL.yaml", file=sys.stderr)
    return EXIT_OK


def _delay_summary(fit) -> str:
    """The loop's delay of an axis fit (``companion.control.identify.AxisFit``), in one line."""
    from companion.control.identify import DELAY_MATTERS_FIT_POINTS

    dl, md = fit.delay, fit.delay.model
    verdict = "matters" if fit.delay_matters else "negligible"
    limit = ", the longest tried: it may be longer" if dl.at_limit else ""
    return (f"loop delay {dl.delay_s:.3f} s ({dl.delay_samples} samples{limit}): fit {fit.fit_percent:.1f} % without it, "
            f"{dl.fit_percent:.1f} % with it ({fit.delay_gain_points:+.2f} points: {verdict}, threshold {DELAY_MATTERS_FIT_POINTS:g}); "
            f"fitted with it a1 = {md.a1_per_s:.4f}, a0 = {md.a0_per_s2:.4f}, b = {md.b_per_s2:.4f}")


def _cmd_identify(args: argparse.Namespace) -> int:
    from companion import stepdata
    from companion.config import load_model, model_to_yaml
    from companion.control.identify import DELAY_MATTERS_FIT_POINTS, MAX_DELAY_S, IdentificationError, fit_axis
    from companion.control.model import VehicleModel

    records: dict = {}
    for path in args.data:  # one steptest tlog with both axes, or one per axis
        for axis, rec in (stepdata.read_tlog(path) if path.suffix == ".tlog" else stepdata.read_csv(path)).items():
            if axis in records:
                raise _Usage(f"{path}: axis {axis!r} is also in an earlier file; give each axis once")
            records[axis] = rec
    base = load_model(args.base) if args.base else None
    axes, notes = {}, []
    for name in stepdata.AXES:
        if name in records:
            rec = records[name]
            try:
                fit = fit_axis(rec.t_s, rec.setpoint_m, rec.position_m)
            except IdentificationError as exc:
                raise _Usage(f"axis {name}: {exc}") from None
            m = fit.model
            print(
                f"{name}: a1 = {m.a1_per_s:.4f} 1/s, a0 = {m.a0_per_s2:.4f} 1/s^2, b = {m.b_per_s2:.4f} 1/s^2 "
                f"(static gain {m.static_gain:.3f}, damping {m.damping_ratio:.3f}); "
                f"fit {fit.fit_percent:.1f} %, rms residual {fit.rms_residual_m:.4f} m, {fit.n_samples} samples at {fit.dt_s:.4f} s",
                file=sys.stderr,
            )
            print(f"{name}: {_delay_summary(fit)}", file=sys.stderr)
            axes[name] = m
            notes.append(f"{name}: a1 {m.a1_per_s:.4f}, a0 {m.a0_per_s2:.4f}, b {m.b_per_s2:.4f}: fit {fit.fit_percent:.1f} % "
                         f"(rms residual {fit.rms_residual_m:.4f} m, {fit.n_samples} samples at {fit.dt_s:.4f} s);")
            notes.append(f"  {_delay_summary(fit)}.")
        elif base is not None:
            axes[name] = base.axis(name)
            print(f"{name}: no samples, kept from {args.base}", file=sys.stderr)
            notes.append(f"{name}: no samples; kept from {args.base}.")
        else:
            raise _Usage(f"{' '.join(map(str, args.data))}: no samples for axis {name!r}; "
                         "record it too (steptest --axis both, or one file per axis), or pass --base MODEL.yaml to keep that axis")
    model = VehicleModel(north=axes["north"], east=axes["east"])
    header = "\n".join([
        f"Identified by `companion identify {' '.join(map(str, args.data))}` on {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC.",
        "xddot = -a1*xdot - a0*x + b*Xd per axis (see configs/qball.yaml), fitted with no delay: the controller models none.",
        f"Loop delay: the best tau in 0..{MAX_DELAY_S:g} s (at the sample period) of xddot = -a1*xdot - a0*x + b*Xd(t - tau);",
        f"it matters when it raises the fit, 100*(1 - |residual|/|x - mean(x)|), by more than {DELAY_MATTERS_FIT_POINTS:g} percentage point.",
        *notes,
    ])
    text = model_to_yaml(model, header)
    if args.output:
        Path(args.output).write_text(text, encoding="utf-8")
        print(f"wrote {args.output}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return EXIT_OK


def _cmd_keygen(args: argparse.Namespace) -> int:
    from companion.link.signing import fingerprint, write_key

    try:
        key = write_key(args.path, force=args.force)
    except FileExistsError:
        raise _Usage(f"{args.path}: exists; not replacing a key (pass --force to replace it)") from None
    print(f"wrote {args.path}: 32-byte MAVLink 2 signing key, mode 0600, fingerprint {fingerprint(key)}")
    return EXIT_OK


def _load_key_arg(path: Path | None) -> bytes | None:
    from companion.errors import ConfigError
    from companion.link.signing import load_key

    if path is None:
        return None
    try:
        return load_key(path, "--key", "")
    except ConfigError as exc:
        raise _Usage(str(exc)) from None


def _cmd_mission(args: argparse.Namespace) -> int:
    import asyncio

    from companion import mission_client as mc

    key = _load_key_arg(args.key)
    update = None
    if args.target is not None or args.radius is not None or args.rate is not None or args.follow is not None:
        try:
            update = mc.MissionUpdate(args.target, args.radius, args.rate, args.follow)
        except ValueError as exc:
            raise _Usage(f"mission: {exc}") from None
    elif not args.show:
        raise _Usage("mission: nothing to do: give --target/--target-ned, --radius, --rate, --follow or --show")

    async def run() -> int:
        code = mc.EXIT_ACCEPTED
        if update is not None:
            result = await mc.send_update(args.url, update, sysid=args.target_sysid, key=key, timeout_s=args.timeout,
                                          on_outcome=lambda o: print(o.line(), flush=True))
            code = result.exit_code
        if args.show:
            try:
                params = await mc.read_params(args.url, sysid=args.target_sysid, key=key, timeout_s=args.timeout)
            except mc.NoAnswer as exc:
                print(f"parameters: no answer ({exc})", flush=True)
                return mc.EXIT_NO_ANSWER
            for p in params.values():
                print(f"{p.param_id} = {mc.format_value(p.value, p.param_type)}", flush=True)
            count = next(iter(params.values())).param_count
            if len(params) < count:
                print(f"parameters: only {len(params)} of {count} answered", flush=True)
                return mc.EXIT_NO_ANSWER
        return code

    return asyncio.run(run())


def _cmd_beacon(args: argparse.Namespace) -> int:
    from companion.geo import GeoPoint
    from companion.lab import beacon

    try:
        opts = beacon.BeaconOptions(
            path=beacon.TargetPath.parse(args.path, args.start), origin=args.origin or GeoPoint(), sysid=args.beacon_sysid, to=args.to,
            rate_hz=args.rate_hz, message=args.message, duration_s=args.duration, stop_after_s=args.stop_after,
            key=_load_key_arg(args.key), world=None if args.world is None else str(args.world),
        )
        b = beacon.Beacon(opts)
    except ValueError as exc:  # LinkError too
        raise _Usage(f"beacon: {exc}") from None
    _run_until_signal(b)
    return EXIT_OK


class _Usage(Exception):
    pass


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _positive(text: str) -> float:
    v = _finite(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _int_in(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = lo - 1
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer {lo}-{hi}, got {text!r}")
        return v

    parse.__name__ = f"integer {lo}-{hi}"
    return parse


def _pair(text: str, what: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise argparse.ArgumentTypeError("")
        return _finite(parts[0]), _finite(parts[1])
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected {what} (two finite numbers, comma-separated), got {text!r}") from None


def _geo_point(text: str):
    from companion.geo import GeoPoint

    parts = text.split(",")
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f"expected LAT,LON[,ALT] (degrees, metres), got {text!r}")
    p = _lat_lon(",".join(parts[:2]))
    if len(parts) == 2:
        return GeoPoint(p.lat_deg, p.lon_deg)
    try:
        return GeoPoint(p.lat_deg, p.lon_deg, _finite(parts[2]))
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON[,ALT] with a finite altitude in metres, got {text!r}") from None


def _lat_lon(text: str):
    from companion.link.codec import LatLon

    lat, lon = _pair(text, "LAT,LON in degrees")
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"expected a latitude in [-90, 90] and a longitude in [-180, 180], got {text!r}")
    return LatLon(lat, lon)


def _north_east(text: str):
    from companion.link.codec import NorthEast

    north, east = _pair(text, "NORTH,EAST in metres")
    if max(abs(north), abs(east)) >= 2e5:
        raise argparse.ArgumentTypeError(f"expected metres within 200 km of the local origin, got {text!r}")
    return NorthEast(north, east)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion", description="Decentralized multi-UAV dynamic encirclement companion.")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output on stderr (-vv for debug)")
    p.add_argument("--sysid", type=int, default=None, help="run the daemon for the vehicle with this MAVLink system id")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="daemon config (default: configs/companion.yaml)")
    p.add_argument("--tlog", type=Path, default=None, help="record the vehicle link to this .tlog")
    p.add_argument("--state-dir", default=None,
                   help="keep the last mission flown here (mission.json), flown again after a restart (overrides state_dir)")
    p.add_argument("--open-loop", action="store_true",
                   help="the autopilot's floor: fly the ideal circle with no feedback, one vehicle alone "
                        "(control.trajectory.open_loop; trajectory interface only)")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser("simulate", help="run a scenario in-process (N controllers, N emulated plants)")
    s.add_argument("scenario", type=Path, help="scenario YAML, e.g. configs/scenarios/case2.yaml")
    s.add_argument("--duration-s", type=float, default=None, help="override the scenario's duration")
    s.add_argument("--csv", type=Path, default=None, help="write t_s,sysid,north_m,east_m,vn_m_s,ve_m_s per vehicle per step")
    s.add_argument("--plot", type=Path, default=None, help="write a PNG: trajectories, radius, rate, separations")
    s.set_defaults(func=_cmd_simulate)

    w = sub.add_parser("swarm", help="run a scenario as separate sim-vehicle + companion processes over MAVLink/UDP")
    w.add_argument("scenario", type=Path)
    w.add_argument("--speedup", type=_positive, default=4.0, help="emulator clock rate relative to wall time (default 4)")
    w.add_argument("--duration-s", type=float, default=None, help="override the scenario's duration (after engagement)")
    w.add_argument("--csv", type=Path, default=None)
    w.add_argument("--plot", type=Path, default=None)
    w.add_argument("--base-port", type=int, default=14540, help="offboard port of sysid 1 (sysid N: base + N - 1)")
    w.add_argument("--gcs-port", type=int, default=None, help="ground-station port the vehicles stream to (default 14550)")
    w.add_argument("--bus-port", type=int, default=14660, help="team broadcast port")
    w.add_argument("--gcs-link-base-port", type=int, default=14600,
                   help="the daemons' GCS links, where mission changes are sent (sysid N: base + N - 1)")
    w.add_argument("--log-dir", type=Path, default=None, help="process logs and generated configs (default out/swarm-NAME)")
    w.add_argument("--tolerance-scale", type=float, default=1.0, help="judge with the scenario's bounds times this")
    w.add_argument("--autopilot", choices=("px4", "ardupilot", "mixed"), default=None,
                   help="what the emulated vehicles speak (mixed: alternating PX4 and ArduCopter; default: the scenario's autopilot key)")
    w.add_argument("--engage-timeout-s", type=_positive, default=None,
                   help="how long every vehicle has to be up, in OFFBOARD and at altitude: wall seconds x speedup "
                        "(emulator seconds while the emulators keep pace; default: companion.lab.swarm.ENGAGE_TIMEOUT_S, 60)")
    w.add_argument("--team-signing", action="store_true", help="sign the team bus (MAVLink 2) with a fresh key in the log dir")
    w.set_defaults(func=_cmd_swarm)


    q = sub.add_parser("sitl", help="fly real ArduCopter SITL or PX4 SIH vehicles with the daemons, judged from ground truth")
    q.add_argument("kind", choices=paths.SITL_KINDS)
    q.add_argument("--config", type=Path, default=None, dest="config_file", help="every daemon's config (default configs/sitl/KIND.yaml)")
    q.add_argument("--starts", type=Path, default=paths.REPO / "configs" / "scenarios" / "case2.yaml", help="scenario whose vehicles' starts are used")
    q.add_argument("--vehicles", type=int, default=None, help="fly only the first N vehicles of the starts")
    q.add_argument("--newcomer", default=None, metavar="NORTH,EAST", type=lambda t: _pair(t, "NORTH,EAST in metres about the target"),
                   help="one more vehicle, home at NORTH,EAST m about the target; its daemon starts only at a start event")
    q.add_argument("--duration-s", type=float, default=180.0, help="run time after engagement (vehicle seconds)")
    q.add_argument("--judge-s", type=float, default=80.0, help="judge the last this many seconds")
    q.add_argument("--speedup", type=float, default=4.0, help="ArduCopter SITL speed-up (PX4 SIH runs in real time)")
    q.add_argument("--first-instance", type=int, default=0, help="SITL instance of the first vehicle (sysid = instance + 1)")
    q.add_argument("--stock", action="store_true", help="PX4: the launcher's --stock (PX4's default parameters)")
    q.add_argument("--autopilots", type=Path, default=paths.DEFAULT_AUTOPILOTS, help="folder with the SITL launchers")
    q.add_argument("--event", action="append", default=[],
                   help="T:ACTION:SYSID[:ARG]: kill, start, mode (e.g. 60:mode:1:LOITER), rc:R,P,T,Y|0 (the pilot's sticks), "
                        "param:NAME=VALUE (set on the autopilot, e.g. 65:param:1:SIM_GPS1_GLTCH_X=2.7e-5, a 3 m GPS glitch), "
                        "or a live mission update to that daemon: radius:M, rate:RAD_S, target:NORTH,EAST (m about the target), "
                        "follow:SYSID (e.g. 60:radius:1:3)")
    q.add_argument("--beacon", default=None, metavar="PATH",
                   help="a moving target (sysid 200) from engagement on: line:VN,VE or circle:RADIUS_M,RATE_RAD_S; follow it with an event T:follow:SYSID:200")
    q.add_argument("--param", action="append", default=[], help="NAME=VALUE: set an autopilot parameter over the ground-station link after boot")
    q.add_argument("--boot-param", action="append", default=[],
                   help="PX4: NAME=VALUE given to the launcher (PX4_PARAM_NAME), set before its modules start (e.g. EKF2_DELAY_MAX)")
    q.add_argument("--floor", action="store_true",
                   help="the autopilot's own floor: the first vehicle alone, its daemon flying the ideal circle "
                        "open loop (--open-loop), judged as the team is")
    q.add_argument("--launcher-tuning", action="store_true",
                   help="PX4: only the launcher's own tuning, without the companion's SIH estimator settings (sitl.PX4_SIH_TUNING)")
    q.add_argument("--log-dir", type=Path, default=None)
    q.add_argument("--json", type=Path, default=None, help="write the result here (default LOG_DIR/result.json)")
    q.add_argument("--isolate", action="store_true", help="run in a network namespace of its own (unshare -n)")
    q.set_defaults(func=_cmd_sitl)

    st = sub.add_parser("steptest", help="fly a position step on each axis in turn (or on one) and record it to a tlog")
    st.add_argument("--sysid", type=int, required=True, dest="sysid")
    st.add_argument("--axis", choices=("both", "north", "east"), default="both",
                    help="both (default): step north, record, then step east, record, in one flight; or one axis")
    st.add_argument("--step-m", type=float, default=1.0, help="step size on each axis stepped [m]")
    st.add_argument("--tlog", type=Path, required=True, dest="tlog")
    st.add_argument("--config", type=Path, default=DEFAULT_CONFIG, dest="config")
    st.add_argument("--before-s", type=float, default=3.0, help="hold before the step (vehicle time)")
    st.add_argument("--after-s", type=float, default=15.0, help="record after each step (vehicle time)")
    st.set_defaults(func=_cmd_steptest)

    i = sub.add_parser("identify", help="fit the per-axis second-order model from step-test data")
    i.add_argument("data", type=Path, nargs="+", help="CSV with columns t_s,axis,setpoint_m,position_m, or a steptest .tlog (both axes, or one per file)")
    i.add_argument("--base", type=Path, default=None, help="model YAML supplying any axis the data lacks")
    i.add_argument("-o", "--output", type=Path, default=None, help="model YAML to write (default: stdout)")
    i.set_defaults(func=_cmd_identify)

    m = sub.add_parser("mission", help="change the team's mission in flight, through one companion (live mission update)")
    m.add_argument("--url", required=True, help="MAVLink link to the companion, e.g. udpout:127.0.0.1:14600")
    m.add_argument("--sysid", type=_int_in(1, 255), default=1, dest="target_sysid", metavar="N",
                   help="the vehicle whose companion (component 191) gets the update (default 1)")
    where = m.add_mutually_exclusive_group()
    where.add_argument("--target", type=_lat_lon, default=None, metavar="LAT,LON", help="a new target, latitude,longitude [deg]")
    where.add_argument("--target-ned", type=_north_east, default=None, dest="target", metavar="NORTH,EAST",
                       help="a new target in the local frame [m]")
    m.add_argument("--radius", type=_positive, default=None, metavar="M", help="circle radius [m]")
    m.add_argument("--rate", type=_finite, default=None, metavar="RAD_S", help="angular speed [rad/s], positive clockwise seen from above")
    m.add_argument("--follow", type=_int_in(0, 255), default=None, metavar="SYSID", help="follow this MAVLink system (0: stop following)")
    m.add_argument("--show", action="store_true", help="list the companion's parameters (after any update)")
    m.add_argument("--key", type=Path, default=None, metavar="FILE", help="sign with this 32-byte MAVLink 2 key file (mode 0600)")
    m.add_argument("--timeout", type=_positive, default=3.0, metavar="S", help="per request: give up after this many seconds (default 3)")
    m.set_defaults(func=_cmd_mission)

    b = sub.add_parser("beacon", help="lab: a moving target (GLOBAL_POSITION_INT / FOLLOW_TARGET of a scripted path)")
    b.add_argument("--sysid", type=_int_in(1, 255), default=200, dest="beacon_sysid", metavar="N", help="the target's MAVLink sysid (default 200)")
    b.add_argument("--to", default="127.255.255.255:14660", metavar="URL|HOST:PORT",
                   help="a MAVLink URL (udpout:HOST:PORT, ...) or a UDP address, broadcast allowed (default the team bus, 127.255.255.255:14660)")
    b.add_argument("--path", default="fixed", metavar="SPEC", help="fixed, line:VN,VE [m/s] or circle:RADIUS_M,RATE_RAD_S (about the start)")
    b.add_argument("--origin", type=_geo_point, default=None, metavar="LAT,LON[,ALT]",
                   help="the local frame's origin (default the launchers' home 47.397742,8.545594, 488 m)")
    b.add_argument("--start", type=lambda t: _pair(t, "NORTH,EAST in metres"), default=(0.0, 0.0), metavar="NORTH,EAST",
                   help="where the path starts, metres from the origin (default 0,0)")
    b.add_argument("--rate-hz", type=_positive, default=5.0, help="fixes per second (default 5)")
    b.add_argument("--message", choices=("global", "follow", "both"), default="follow",
                   help="GLOBAL_POSITION_INT, FOLLOW_TARGET (default: position, velocity, acceleration) or both")
    b.add_argument("--duration", type=_positive, default=None, metavar="S", help="exit after this many seconds (default: run until stopped)")
    b.add_argument("--stop-after", type=_positive, default=None, metavar="S", help="go silent after this many seconds (a stale target)")
    b.add_argument("--key", type=Path, default=None, metavar="FILE", help="sign with this 32-byte MAVLink 2 key file (mode 0600)")
    b.add_argument("--world", type=Path, default=None, metavar="FILE",
                   help="run on the world clock of emulated vehicles (sim-vehicle --world FILE): their time and speed-up")
    b.set_defaults(func=_cmd_beacon)

    k = sub.add_parser("keygen", help="write a fresh 32-byte MAVLink 2 signing key (mode 0600)")
    k.add_argument("path", type=Path, help="key file to create, e.g. /etc/companion/team.key")
    k.add_argument("--force", action="store_true", help="replace an existing file")
    k.set_defaults(func=_cmd_keygen)
    return p


# Options whose value may start with "-" (a southern latitude, a western longitude, a negative
# rate): argparse would take "-33.9,151.2" or "-1e-3" for an option.
_SIGNED_VALUE_OPTIONS = frozenset(("--target", "--target-ned", "--rate", "--origin", "--start", "--path"))


def _negative_values_attached(argv: list[str]) -> list[str]:
    """``--target -33.9,151.2`` as ``--target=-33.9,151.2``, so argparse reads it as the value."""
    out: list[str] = []
    for arg in argv:
        if out and out[-1] in _SIGNED_VALUE_OPTIONS and len(arg) > 1 and arg[0] == "-" and (arg[1].isdigit() or arg[1] == "."):
            out[-1] = f"{out[-1]}={arg}"
        else:
            out.append(arg)
    return out


def main(argv: list[str] | None = None) -> int:
    from companion.config import ConfigError
    from companion.link.transport import LinkError
    from companion.stepdata import DataError

    parser = build_parser()
    args = parser.parse_args(_negative_values_attached(sys.argv[1:] if argv is None else argv))
    daemon = args.command is None and args.sysid is not None
    # a daemon (and a step test, which flies like one) logs its state changes by default
    _setup_logging(args.verbose + (1 if daemon or args.command in ("steptest", "beacon") else 0))
    if args.command is None and not daemon:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        return _run_daemon(args) if daemon else args.func(args)
    except ConfigError as exc:
        print(f"companion: config error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (DataError, LinkError, _Usage) as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
    except OSError as exc:  # e.g. the vehicle port is taken, the serial device is missing
        print(f"companion: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
