"""A daemon killed mid-flight and started again: how long until it flies the vehicle again.

One ``sim-vehicle`` (real time, ``--speedup 1``) and one ``companion``
daemon; once it encircles, ``--restarts`` times: SIGKILL the daemon, wait
``--down-s`` (a crash plus systemd's RestartSec), start it again and time,
from the spawn (wall clock):

  * first setpoint: the restarted daemon's "first setpoint sent" log line;
  * encircle: its "-> encircle" line (the vehicle is flying the controller
    again: for PX4 after a hold-setpoint prestream and OFFBOARD confirmed
    from HEARTBEAT, since PX4 fails over to AUTO.LOITER 1 s after the old
    daemon's last setpoint; for ArduCopter straight away, it still flies
    GUIDED towards the last target).

It also reports the largest setpoint step of the restarted daemons (from
their tlogs) against the vehicle.max_setpoint_speed_m_s guard (0.2 m per
control period).  Target (issue 4): re-attached within 3 s.

    python benchmarks/reattach.py [--autopilot px4|ardupilot] [--restarts 5] [--down-s 1.5]
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import socket
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from companion import processes  # noqa: E402
from companion.config import companion_yaml  # noqa: E402
from companion.stepdata import setpoint_steps  # noqa: E402


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def log_time(path: Path, pattern: str, after: float, timeout_s: float) -> float:
    """Wall time (epoch) of the first log line matching ``pattern`` stamped after ``after``."""
    deadline = time.time() + timeout_s
    rx = re.compile(pattern)
    while time.time() < deadline:
        for line in path.read_text(errors="replace").splitlines():
            if rx.search(line):
                stamp = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
                if stamp >= after:
                    return stamp
        time.sleep(0.02)
    raise SystemExit(f"timed out waiting for {pattern!r} in {path}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    ap.add_argument("--restarts", type=int, default=5)
    ap.add_argument("--down-s", type=float, default=1.5, help="wall seconds between the kill and the restart")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="reattach-"))
    vport, bus = free_port(), free_port()
    cfg = tmp / "companion.yaml"
    cfg.write_text(companion_yaml(f"udpin:127.0.0.1:{vport}", bus, model=str(REPO / "configs/qball.yaml"),
                                  control=str(REPO / "configs/control.yaml")))
    def spawn(name, *argv):
        return processes.spawn([sys.executable, *argv], tmp / f"{name}.log", cwd=REPO)

    vehicle = spawn("vehicle", "-m", "sim_vehicle", "--sysid", "1", "--offboard", f"127.0.0.1:{vport}", "--gcs", "off",
                    "--autopilot", args.autopilot, "--start=2.0,0.0")
    results = []
    daemon = None
    try:
        t0 = time.time()
        daemon = spawn("daemon-0", "-m", "companion", "--sysid", "1", "--config", str(cfg), "-v")
        log_time(tmp / "daemon-0.log", r"-> encircle", t0, 90)
        time.sleep(5.0)  # some encircling first
        for k in range(1, args.restarts + 1):
            daemon.send_signal(signal.SIGKILL)
            daemon.wait()
            time.sleep(args.down_s)
            t_spawn = time.time()
            daemon = spawn(f"daemon-{k}", "-m", "companion", "--sysid", "1", "--config", str(cfg), "-v",
                           "--tlog", str(tmp / f"daemon-{k}.tlog"))
            path = tmp / f"daemon-{k}.log"
            t_sp = log_time(path, r"first setpoint sent", t_spawn, 30)
            t_enc = log_time(path, r"-> encircle", t_spawn, 30)
            time.sleep(6.0)
            results.append({"first_setpoint_s": round(t_sp - t_spawn, 3), "encircle_s": round(t_enc - t_spawn, 3)})
            print(f"restart {k}: first setpoint {t_sp - t_spawn:.2f} s, encircling {t_enc - t_spawn:.2f} s after the spawn", flush=True)
    finally:
        if daemon is not None:
            daemon.send_signal(signal.SIGTERM)
            daemon.wait(timeout=15)
        vehicle.send_signal(signal.SIGTERM)
        vehicle.wait(timeout=15)
    # each restarted daemon's first 5 s (100 setpoints at 20 Hz): the take-over, not the final SIGTERM hold
    jumps = [setpoint_steps(tmp / f"daemon-{k}.tlog", count=100) for k in range(1, args.restarts + 1)]
    steps = [j["max_step_m"] for j in jumps]
    enc = [r["encircle_s"] for r in results]
    fsp = [r["first_setpoint_s"] for r in results]
    print(f"\nautopilot {args.autopilot}, {args.restarts} restarts after {args.down_s:g} s down, speedup 1")
    print(f"first setpoint after the spawn: median {statistics.median(fsp):.2f} s, max {max(fsp):.2f} s")
    print(f"encircling after the spawn:     median {statistics.median(enc):.2f} s, max {max(enc):.2f} s (target <= 3 s)")
    print(f"largest setpoint step in a restarted daemon's first 5 s: {max(steps):.3f} m (guard 0.200 m per control period); "
          f"first setpoint {max(j['first_offset_m'] for j in jumps):.3f} m from the vehicle at most")
    print(json.dumps({"autopilot": args.autopilot, "restarts": results, "max_step_m": round(max(steps), 4), "logs": str(tmp)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
