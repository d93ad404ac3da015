"""The ``sim-vehicle`` command.

    sim-vehicle --sysid N [--config PATH] [--start NORTH_M,EAST_M] [--speedup K] [--seed S]
                [--offboard HOST:PORT] [--gcs HOST:PORT|off] [--world FILE] [--signing-key PATH]
                [--autopilot px4|ardupilot] [--plant qball|cascaded] [--origin LAT,LON[,ALT]] [--model MODEL.yaml]
                [--wind N,E[,GUST_STD]] [--faults K=V,...] [--uplink-faults K=V,...] [--downlink-faults K=V,...]
    sim-vehicle --step-response [--config PATH] [--step-m 1] [--csv PATH]

The first runs one emulated vehicle (the Qball model, or with ``--plant cascaded`` a
PX4/ArduCopter-like cascaded position controller flying on a noisy estimate) as a
PX4- or ArduCopter-like MAVLink vehicle until
SIGINT/SIGTERM (exit 0; a final stats line goes to stderr).  The second
prints the configured model's step response per axis (the numbers
documented in ``configs/qball.yaml``) and can write it as a step-test CSV.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import gc
import logging
import math
import os
import signal
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "sim_vehicle.yaml"


def _step_response(args, model) -> int:
    import numpy as np

    from companion.control.model import step_characteristics, step_response
    from companion.stepdata import AxisRecord, write_csv

    records = {}
    for name in ("north", "east"):
        ax = model.axis(name)
        c = step_characteristics(ax, args.step_m)
        print(
            f"{name}: wn {ax.natural_frequency_rad_s:.3f} rad/s, zeta {ax.damping_ratio:.3f}, static gain {ax.static_gain:.3f}; "
            f"{args.step_m:g} m step: rise (10-90%) {c.rise_time_s:.2f} s, overshoot {c.overshoot_pct:.1f} %, "
            f"2% settling {c.settling_time_s:.1f} s, final {c.final_value_m:.3f} m"
        )
        # 1 s at rest, then the step: the record a step test produces.
        t, x = step_response(ax, args.step_m, 15.0, 0.02)
        pre = np.arange(-50, 0) * 0.02
        records[name] = AxisRecord(
            np.concatenate([pre, t]) + 1.0,
            np.concatenate([np.zeros(pre.size), np.full_like(t, args.step_m)]),
            np.concatenate([np.zeros(pre.size), x]),
        )
    if args.csv:
        write_csv(args.csv, records)
        print(f"wrote {args.csv}")
    return 0


async def _serve(server) -> None:
    from sim_vehicle.server import print_final_stats

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await server.open()
    gc.freeze()  # module objects live for the whole run: keep full GC passes off the physics loop
    try:
        await server.run(stop)
    finally:
        server.close()
        print_final_stats(server)


def _with_fault_flags(cfg, args, parse):
    """The config's ``faults``, replaced per direction by --faults, then --uplink-/--downlink-faults."""
    f = cfg.settings.faults
    uplink, downlink = f.uplink, f.downlink
    if args.faults is not None:
        uplink = downlink = parse(args.faults, "--faults")
    if args.uplink_faults is not None:
        uplink = parse(args.uplink_faults, "--uplink-faults")
    if args.downlink_faults is not None:
        downlink = parse(args.downlink_faults, "--downlink-faults")
    faults = dataclasses.replace(f, uplink=uplink, downlink=downlink)
    if faults.uplink.active or faults.downlink.active:
        logging.getLogger("sim_vehicle").warning("offboard link faults injected: uplink %s, downlink %s",
                                                 faults.uplink.to_flag(), faults.downlink.to_flag())
    return dataclasses.replace(cfg, settings=dataclasses.replace(cfg.settings, faults=faults))


def main(argv: list[str] | None = None) -> int:
    from companion.config import ConfigError, expand_address, load_model, parse_faults_flag, parse_host_port
    from companion.geo import GeoPoint
    from companion.link.signing import load_key
    from sim_vehicle.config import load_sim_vehicle

    p = argparse.ArgumentParser(prog="sim-vehicle", description="Emulated quadrotor (Qball-X4 model or a cascaded position controller) speaking MAVLink like PX4 or ArduCopter.")
    p.add_argument("--sysid", type=int, help="MAVLink system id (1-255)")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="sim-vehicle YAML (default: configs/sim_vehicle.yaml)")
    p.add_argument("--start", default="0,0", help="start position NORTH_M,EAST_M in the local frame (default 0,0; write --start=-1,2 for negatives)")
    p.add_argument("--speedup", type=float, default=1.0, help="emulator clock rate relative to wall time")
    p.add_argument("--seed", type=int, default=0, help="seed of the disturbance and estimator noise")
    p.add_argument("--offboard", default=None, help="offboard endpoint HOST:PORT (default from the config: 127.0.0.1:14540+N-1)")
    p.add_argument("--gcs", default=None, help="ground-station endpoint HOST:PORT, or 'off'")
    p.add_argument("--world", default=None, help="shared world-clock file: emulators of one swarm keep one clock (see server.WorldClock)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default=None,
                   help="personality on the wire (default from the config: px4)")
    p.add_argument("--plant", choices=("qball", "cascaded"), default=None,
                   help="horizontal plant (default from the config: cascaded): the Qball model, or a cascaded PX4/ArduCopter-like "
                        "position controller on a noisy estimate (sim_vehicle.cascaded; its offboard link then carries the "
                        "estimate, the GCS link the truth)")
    p.add_argument("--origin", default=None, help="EKF origin LAT_DEG,LON_DEG[,ALT_M] of the local frame (default from the config)")
    faults_help = ("loss_pct, latency_ms, jitter_ms, duplicate_pct, reorder_pct, reorder_hold_ms, seed, blackout=START_S:END_S "
                   "(repeatable); times in emulator time; 'none' for a clean link")
    p.add_argument("--faults", default=None, metavar="K=V,...",
                   help=f"fault injection on both directions of the offboard link, replacing the config's: {faults_help}")
    p.add_argument("--uplink-faults", default=None, metavar="K=V,...", help="companion -> vehicle only (replaces --faults for it)")
    p.add_argument("--downlink-faults", default=None, metavar="K=V,...", help="vehicle -> companion only (replaces --faults for it)")
    p.add_argument("--signing-key", type=Path, default=None,
                   help="MAVLink 2 signing on the offboard link: a 32-byte key file, mode 0600 (companion keygen PATH)")
    p.add_argument("--model", type=Path, default=None,
                   help="the airframe's model file (a1, a0, b per axis), replacing the config's: e.g. a model the daemon does not know (mismatch)")
    p.add_argument("--wind", default=None, metavar="N,E[,GUST_STD]",
                   help="constant wind as accelerations NORTH_M_S2,EAST_M_S2, optionally Gauss-Markov gusts of GUST_STD_M_S2, replacing the config's")
    p.add_argument("--ack-mode-not-taken", nargs="?", type=int, const=-1, default=0, metavar="N",
                   help="fault: ACK mode changes as accepted but do not take them (seen on real autopilots); "
                        "with N, only the first N (the N+1st is taken)")
    p.add_argument("--step-response", action="store_true", help="print the model's step response and exit")
    p.add_argument("--step-m", type=float, default=1.0)
    p.add_argument("--csv", type=Path, default=None, help="with --step-response: write t_s,axis,setpoint_m,position_m")
    p.add_argument("-v", "--verbose", action="count", default=0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose > 1 else logging.INFO if args.verbose else logging.WARNING,
                        stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        if args.step_response:
            # accepts a model file or a sim-vehicle file
            try:
                model = load_model(args.config)
            except ConfigError:
                model = load_sim_vehicle(args.config).model
            return _step_response(args, model)
        if args.sysid is None or not 1 <= args.sysid <= 255:
            p.error("--sysid N (1-255) is required")
        if not (args.speedup > 0):
            p.error("--speedup must be > 0")
        cfg = load_sim_vehicle(args.config)
        try:
            north, east = (float(v) for v in args.start.split(","))
        except ValueError:
            p.error(f"--start: expected NORTH_M,EAST_M, got {args.start!r}")
        offboard = parse_host_port(args.offboard or expand_address(cfg.offboard_remote, args.sysid, cfg.source, "sim_vehicle.offboard_remote"), "--offboard", "")
        gcs_text = args.gcs if args.gcs is not None else cfg.gcs_remote
        gcs = None if gcs_text in (None, "off") else parse_host_port(gcs_text, "--gcs", "")
        cfg = _with_fault_flags(cfg, args, parse_faults_flag)
        settings = cfg.settings
        model = cfg.model if args.model is None else load_model(args.model)
        if args.wind is not None:
            try:
                w = [float(v) for v in args.wind.split(",")]
                if len(w) not in (2, 3) or not all(math.isfinite(v) for v in w) or (len(w) == 3 and w[2] < 0):
                    raise ValueError
            except ValueError:
                p.error(f"--wind: expected NORTH_M_S2,EAST_M_S2[,GUST_STD_M_S2] (finite, gust std >= 0), got {args.wind!r}")
            settings = dataclasses.replace(settings, disturbance=dataclasses.replace(
                settings.disturbance, constant_north_m_s2=w[0], constant_east_m_s2=w[1],
                gust_std_m_s2=w[2] if len(w) == 3 else settings.disturbance.gust_std_m_s2))
        if args.autopilot is not None:
            settings = dataclasses.replace(settings, autopilot=args.autopilot)
        if args.plant is not None:
            settings = dataclasses.replace(settings, plant=args.plant)
        if args.origin is not None:
            try:
                vals = [float(v) for v in args.origin.split(",")]
                if len(vals) not in (2, 3):
                    raise ValueError("expected 2 or 3 numbers")
                settings = dataclasses.replace(settings, origin=GeoPoint(*vals))
            except ValueError as exc:
                p.error(f"--origin: expected LAT_DEG,LON_DEG[,ALT_M], got {args.origin!r} ({exc})")
        key = None if args.signing_key is None else load_key(args.signing_key, "--signing-key", "")
    except ConfigError as exc:
        print(f"sim-vehicle: config error: {exc}", file=sys.stderr)
        return 2
    from companion.control.model import HorizontalState
    from sim_vehicle.server import Endpoints, SimVehicleServer

    server = SimVehicleServer(args.sysid, model, HorizontalState(north, east, 0.0, 0.0), Endpoints(offboard, gcs),
                              settings, args.speedup, args.seed, world=args.world, signing_key=key)
    server.autopilot.ignore_mode_changes = math.inf if args.ack_mode_not_taken < 0 else args.ack_mode_not_taken
    asyncio.run(_serve(server))
    return 0


if __name__ == "__main__":
    sys.exit(main())
