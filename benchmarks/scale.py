"""N sim-vehicles + N daemons on this machine: deadlines, CPU, memory, start-up.

For each N: start N ``sim-vehicle`` processes (GCS stream off) and N
``companion`` daemons (each on its own free UDP port, one team bus on a free
port, broadcast 127.255.255.255), wait until every daemon has reached its
encircle phase (read from the daemons' INFO logs, so this process listens to
no telemetry and adds no load), then run ``--duration-s`` wall seconds of
steady state while sampling each process's CPU (utime+stime from
/proc/PID/stat) and memory (VmRSS, VmHWM from /proc/PID/status).  Then
SIGTERM the daemons (they hand their vehicles to AUTO.LOITER), then the
vehicles, and parse the final ``companion stats`` / ``sim-vehicle stats``
lines.

The emulators are started first and the daemons only once every emulator is
up (a real autopilot runs before its companion starts), so the start-up
figures are the daemons' own, 20 of them starting at once on 2 cores.

Per N it prints
  * missed control deadlines: daemon ``missed_deadlines`` / ``control_ticks``
    (the daemon measures lateness on the vehicle clock of the arriving
    position, so it only sees gaps in the position stream, not its own
    scheduling lag), and as the external view the vehicles'
    ``setpoint_gaps_over_100ms`` per setpoint received, their largest
    setpoint gap and their clock slips (emulator time lost because the
    emulator process itself was not scheduled);
  * CPU % of one core per daemon (mean over the steady part; mean and max
    over daemons), plus the vehicles' and the whole machine's for context;
  * RSS per daemon (MiB; mean and max over daemons; and the peak, VmHWM);
  * time to the first setpoint: the daemon's own ``first_setpoint_s``
    (measured from its process start, from /proc, so interpreter start and
    imports are included) and, from outside, spawn -> the daemon's "first
    setpoint sent" log line;
next to the targets: N=20 with < 1 % missed deadlines, RSS <= 80 MB per
daemon, first setpoint <= 2 s.

Bytecode.  This machine sets PYTHONDONTWRITEBYTECODE=1, so nothing imported
from the source tree (companion/, sim_vehicle/) is ever cached as .pyc and
every child recompiles those modules at start.  The large third-party
modules (numpy, scipy, pymavlink's generated dialect) do have .pyc files
from pip install, so the effect is modest: a single ``import
companion.daemon`` measured 0.39-0.47 s without a cache vs 0.33 s with a
warm one.  It matters more at N=20, where 40 interpreters start at once on
2 cores and each recompile is CPU on the critical path to the first
setpoint.  A deployed daemon would have .pyc files, so by default
(``--bytecode cache``) the children run with PYTHONDONTWRITEBYTECODE removed
and PYTHONPYCACHEPREFIX pointing to a cache under the temp directory (the
source tree is not written to), warmed once before the first N;
``--bytecode env`` runs them with the environment as is.  The output says
which was used.

    python benchmarks/scale.py [--n 3 10 20] [--duration-s 30] [--speedup 1]

Takes per N about: start-up + engagement (~6-10 s at N=3) + duration + shutdown
(~1-2 s).  Last line: JSON {"results": {N: {...}}, "targets": {...}, ...}.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from companion.config import companion_yaml  # noqa: E402

from companion import processes  # noqa: E402

TARGETS = {"missed_deadline_share_max": 0.01, "rss_mb_max": 80.0, "first_setpoint_s_max": 2.0, "at_n": 20}
CLK_TCK = os.sysconf("SC_CLK_TCK")
RADIUS_M, RATE_RAD_S, ALTITUDE_M = 2.0, 0.15, 2.0
ENGAGE_TIMEOUT_S = 90.0  # wall, from the last spawn


class _Terminated(Exception):
    pass


def _on_sigterm(signum, frame):
    raise _Terminated()


def free_udp_ports(n: int) -> list[int]:
    """n distinct ports free right now (all held open until all are chosen)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_bus_port() -> int:
    while True:
        (port,) = free_udp_ports(1)
        try:  # the daemons bind 0.0.0.0:port: make sure that is free too
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("0.0.0.0", port))
            return port
        except OSError:
            continue


def cpu_ticks(pid: int) -> int | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()  # after "pid (comm) "
    return int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15)


def mem_kib(pid: int) -> dict[str, int]:
    out = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(("VmRSS:", "VmHWM:")):
                k, v = line.split(":", 1)
                out[k] = int(v.split()[0])
    except OSError:
        pass
    return out


def machine_busy() -> tuple[int, int]:
    """(busy, total) jiffies of all CPUs."""
    vals = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0)
    return sum(vals) - idle, sum(vals)


def log_time(line: str) -> float | None:
    """The epoch time of a logging line '2026-01-01 12:00:00,123 INFO ...'."""
    try:
        dt = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
    except ValueError:
        return None
    return dt.timestamp()


@dataclass
class Proc:
    name: str
    kind: str  # "companion" | "sim-vehicle"
    popen: subprocess.Popen
    log: Path
    spawned_epoch: float
    cpu: list[tuple[float, int]] = field(default_factory=list)  # (monotonic, ticks)
    rss_kib: list[int] = field(default_factory=list)
    hwm_kib: int = 0
    encircle_epoch: float | None = None
    ready_epoch: float | None = None  # the daemon's "vehicle link ..." line: imports done, sockets open
    first_sp_epoch: float | None = None
    final: dict | None = None
    rc: int | str | None = None

    def sample(self, now: float) -> None:
        t = cpu_ticks(self.popen.pid)
        if t is not None:
            self.cpu.append((now, t))
        m = mem_kib(self.popen.pid)
        if "VmRSS" in m:
            self.rss_kib.append(m["VmRSS"])
        self.hwm_kib = max(self.hwm_kib, m.get("VmHWM", 0))

    def cpu_pct(self) -> tuple[float, float]:
        """(mean over all samples, max over sample intervals) in % of one core."""
        if len(self.cpu) < 2:
            return math.nan, math.nan
        (t0, c0), (t1, c1) = self.cpu[0], self.cpu[-1]
        mean = 100.0 * (c1 - c0) / CLK_TCK / (t1 - t0)
        peak = max(100.0 * (b[1] - a[1]) / CLK_TCK / (b[0] - a[0]) for a, b in zip(self.cpu, self.cpu[1:]))
        return mean, peak


class Fleet:
    def __init__(self, n: int, work: Path, env: dict, speedup: float) -> None:
        self.n, self.work, self.env, self.speedup = n, work, env, speedup
        self.procs: list[Proc] = []

    def spawn(self, name: str, kind: str, argv: list[str]) -> Proc:
        log = self.work / f"{name}.log"
        p = processes.spawn(argv, log, env=self.env, cwd=REPO)
        pr = Proc(name, kind, p, log, time.time())
        self.procs.append(pr)
        return pr

    def of(self, kind: str) -> list[Proc]:
        return [p for p in self.procs if p.kind == kind]

    def start(self) -> None:
        ports = free_udp_ports(self.n)
        bus_port = free_bus_port()
        for k in range(self.n):
            sysid = k + 1
            cfg_text = companion_yaml(
                f"udpin:127.0.0.1:{ports[k]}", bus_port, engage="auto", altitude_m=ALTITUDE_M,
                mission={"target": {"north_m": 0.0, "east_m": 0.0}, "radius_m": RADIUS_M, "rate_rad_s": RATE_RAD_S},
                model=str(REPO / "configs" / "qball.yaml"), control=str(REPO / "configs" / "control.yaml"),
            )
            (self.work / f"companion-{sysid}.yaml").write_text(cfg_text)
        for k in range(self.n):  # vehicles first, as `companion swarm` does
            sysid = k + 1
            a = math.radians(0.8 * 360.0 * k / self.n + 10.0)  # uneven angles: the formation law has work to do
            # outside the circle, at least ~2 m apart (N=20: 1.99 m): vehicles laid out on the ground take off only
            # clear of their teammates (control_loop.traffic_above), as the daemons check
            r = 7.0 + 2.0 * ((k * 7) % self.n) / max(1, self.n - 1)
            self.spawn(f"sim-vehicle-{sysid}", "sim-vehicle", [
                sys.executable, "-m", "sim_vehicle", "--sysid", str(sysid), f"--start={r * math.cos(a)!r},{r * math.sin(a)!r}",
                "--speedup", repr(self.speedup), "--seed", str(k), "--offboard", f"127.0.0.1:{ports[k]}", "--gcs", "off",
                "--world", str(self.work / "world.clock"),  # one emulated world, as `companion swarm` runs it
                "-v",  # logs a line once its sockets are open
            ])
        # A real autopilot is running before its companion starts: wait until every
        # emulator is up, so the daemons' start-up is measured, not the emulators'.
        deadline = time.monotonic() + 60.0
        while not all(": offboard -> " in v.log.read_text(errors="replace") for v in self.of("sim-vehicle")):
            if time.monotonic() > deadline:
                raise RuntimeError("emulators did not come up within 60 s")
            time.sleep(0.05)
        self.vehicles_up_s = time.monotonic()
        for k in range(self.n):
            sysid = k + 1
            self.spawn(f"companion-{sysid}", "companion", [
                sys.executable, "-m", "companion", "--sysid", str(sysid), "--config", str(self.work / f"companion-{sysid}.yaml"),
            ])

    def scan_logs(self) -> None:
        for p in self.of("companion"):
            if p.encircle_epoch is not None:
                continue
            try:
                lines = p.log.read_text(errors="replace").splitlines()
            except OSError:
                continue
            for line in lines:
                if p.ready_epoch is None and ": vehicle link " in line:
                    p.ready_epoch = log_time(line)
                if p.first_sp_epoch is None and "first setpoint sent" in line:
                    p.first_sp_epoch = log_time(line)
                if "-> encircle" in line:
                    p.encircle_epoch = log_time(line)

    def dead(self) -> list[str]:
        return [f"{p.name} (exit {p.popen.returncode})" for p in self.procs if p.popen.poll() is not None]

    def stop(self) -> None:
        """SIGTERM the daemons first (they hand the vehicles to hold), then the vehicles; never leave one behind."""
        for kind in ("companion", "sim-vehicle"):
            group = self.of(kind)
            for p in group:
                if p.popen.poll() is None:
                    try:
                        p.popen.send_signal(signal.SIGTERM)
                    except ProcessLookupError:
                        pass
            deadline = time.monotonic() + 10.0
            for p in group:
                try:
                    p.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
                    p.rc = p.popen.returncode
                except subprocess.TimeoutExpired:
                    p.popen.kill()
                    p.popen.wait()
                    p.rc = "killed"

    def read_finals(self) -> None:
        for p in self.procs:
            tag = f"{p.kind} stats "
            try:
                for line in p.log.read_text(errors="replace").splitlines():
                    if line.startswith(tag):
                        p.final = json.loads(line[len(tag):])
            except (OSError, ValueError):
                pass


def _median(xs):
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return statistics.median(xs) if xs else None


def _max(xs):
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return max(xs) if xs else None


def _mean(xs):
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return statistics.fmean(xs) if xs else None


def _r(x, nd=3):
    return None if x is None else round(x, nd)


def run_n(n: int, args, env: dict, root: Path) -> dict:
    work = root / f"n{n}"
    work.mkdir(parents=True, exist_ok=True)
    fleet = Fleet(n, work, env, args.speedup)
    t0 = time.monotonic()
    engaged_at = None
    try:
        fleet.start()
        t_spawned = time.monotonic()
        print(f"N={n}: spawned {n} vehicles + {n} daemons in {t_spawned - t0:.2f} s; waiting for encircle", flush=True)
        daemons = fleet.of("companion")
        while True:
            time.sleep(0.25)
            fleet.scan_logs()
            dead = fleet.dead()
            if dead:
                raise RuntimeError(f"process exited early: {', '.join(dead)}")
            done = sum(p.encircle_epoch is not None for p in daemons)
            if done == n:
                engaged_at = time.monotonic()
                break
            if time.monotonic() - t_spawned > ENGAGE_TIMEOUT_S:
                print(f"N={n}: only {done}/{n} daemons in encircle after {ENGAGE_TIMEOUT_S:g} s; measuring anyway", flush=True)
                break
        if engaged_at is not None:
            print(f"N={n}: all in encircle {engaged_at - t0:.1f} s after the first spawn; steady run {args.duration_s:g} s", flush=True)
        # steady part: a few CPU/memory samples
        n_samples = max(3, min(10, int(args.duration_s // 2) + 1))
        interval = args.duration_s / (n_samples - 1)
        busy0 = machine_busy()
        t_start = time.monotonic()
        for i in range(n_samples):
            target = t_start + i * interval
            time.sleep(max(0.0, target - time.monotonic()))
            now = time.monotonic()
            for p in fleet.procs:
                p.sample(now)
            dead = fleet.dead()
            if dead:
                raise RuntimeError(f"process exited during the run: {', '.join(dead)}")
        busy1 = machine_busy()
        fleet.scan_logs()
    finally:
        t_stop = time.monotonic()
        fleet.stop()
        stop_s = time.monotonic() - t_stop
        fleet.read_finals()

    daemons, vehicles = fleet.of("companion"), fleet.of("sim-vehicle")
    dst = [p.final or {} for p in daemons]
    vst = [p.final or {} for p in vehicles]
    ticks = sum(s.get("stats", {}).get("control_ticks", 0) for s in dst)
    missed = sum(s.get("stats", {}).get("missed_deadlines", 0) for s in dst)
    sp_sent = sum(s.get("stats", {}).get("setpoints_sent", 0) for s in dst)
    sp_recv = sum(s.get("autopilot_events", {}).get("setpoints", 0) for s in vst)
    gaps = sum(s.get("stats", {}).get("setpoint_gaps_over_100ms", 0) for s in vst)
    cpu_d = [p.cpu_pct() for p in daemons]
    cpu_v = [p.cpu_pct() for p in vehicles]
    rss_d = [statistics.fmean(p.rss_kib) / 1024 if p.rss_kib else None for p in daemons]
    hwm_d = [p.hwm_kib / 1024 if p.hwm_kib else None for p in daemons]
    first_own = [s.get("first_setpoint_s") for s in dst]
    first_ext = [None if p.first_sp_epoch is None else p.first_sp_epoch - p.spawned_epoch for p in daemons]
    ready_ext = [None if p.ready_epoch is None else p.ready_epoch - p.spawned_epoch for p in daemons]
    enc_ext = [None if p.encircle_epoch is None else p.encircle_epoch - p.spawned_epoch for p in daemons]
    b, tot = busy1[0] - busy0[0], busy1[1] - busy0[1]
    res = {
        "n": n,
        "engaged": sum(p.encircle_epoch is not None for p in daemons),
        "steady_s": round(args.duration_s, 1),
        "control_ticks": ticks,
        "missed_deadlines": missed,
        "missed_deadline_share": _r(missed / ticks if ticks else None, 5),
        "missed_deadline_share_worst_daemon": _r(_max([
            s["stats"].get("missed_deadlines", 0) / s["stats"]["control_ticks"] for s in dst if s.get("stats", {}).get("control_ticks")
        ]), 5),
        "setpoints_sent": sp_sent,
        "vehicle_setpoints_received": sp_recv,
        "vehicle_setpoint_gaps_over_100ms": gaps,
        "vehicle_gap_share": _r(gaps / sp_recv if sp_recv else None, 5),
        "vehicle_max_setpoint_gap_s": _max([s.get("max_setpoint_gap_s") for s in vst]),
        "vehicle_clock_slips": sum(s.get("stats", {}).get("clock_slips", 0) for s in vst),
        "vehicle_clock_slip_s_max": _max([s.get("clock_slip_s") for s in vst]),
        "vehicle_clock_slip_armed_s_max": _max([s.get("clock_slip_armed_s") for s in vst]),
        "daemon_cpu_pct_mean": _r(_mean([c[0] for c in cpu_d]), 1),
        "daemon_cpu_pct_max": _r(_max([c[0] for c in cpu_d]), 1),
        "daemon_cpu_pct_peak_interval": _r(_max([c[1] for c in cpu_d]), 1),
        "vehicle_cpu_pct_mean": _r(_mean([c[0] for c in cpu_v]), 1),
        "machine_busy_pct_of_all_cores": _r(100.0 * b / tot if tot else None, 1),
        "daemon_rss_mb_mean": _r(_mean(rss_d), 1),
        "daemon_rss_mb_max": _r(_max(rss_d), 1),
        "daemon_rss_peak_mb_max": _r(_max(hwm_d), 1),
        "first_setpoint_s_max": _max(first_own),
        "first_setpoint_s_median": _r(_median(first_own)),
        "spawn_to_first_setpoint_s_max": _r(_max(first_ext)),
        "spawn_to_first_setpoint_s_median": _r(_median(first_ext)),
        "spawn_to_daemon_ready_s_max": _r(_max(ready_ext)),
        "spawn_to_daemon_ready_s_median": _r(_median(ready_ext)),
        "spawn_to_encircle_s_max": _r(_max(enc_ext)),
        "tick_cpu_us_max": _max([s.get("tick_cpu_us_max") for s in dst]),
        "daemon_exit_codes": sorted({str(p.rc) for p in daemons}),
        "vehicle_exit_codes": sorted({str(p.rc) for p in vehicles}),
        "shutdown_s": round(stop_s, 2),
        "wall_s": round(time.monotonic() - t0, 1),
    }
    return res


def _fmt(x, spec):
    return "-" if x is None else format(x, spec)


def report(r: dict) -> None:
    n = r["n"]
    ok = lambda c: "ok" if c else "NOT met"  # noqa: E731
    share = r["missed_deadline_share"]
    print(f"--- N = {n}: {r['engaged']}/{n} engaged, {r['steady_s']:g} s steady, {r['wall_s']:g} s wall in all")
    print(f"  missed control deadlines (daemon)  {r['missed_deadlines']}/{r['control_ticks']} = {_fmt(share and share * 100, '.3f')} %"
          f"  (worst daemon {_fmt(r['missed_deadline_share_worst_daemon'] and r['missed_deadline_share_worst_daemon'] * 100, '.3f')} %)"
          f"   target < {TARGETS['missed_deadline_share_max'] * 100:g} % at N={TARGETS['at_n']}: "
          f"{ok(share is not None and share < TARGETS['missed_deadline_share_max'])}")
    gs = r["vehicle_gap_share"]
    print(f"  vehicles: setpoint gaps > 100 ms   {r['vehicle_setpoint_gaps_over_100ms']}/{r['vehicle_setpoints_received']} = "
          f"{_fmt(gs and gs * 100, '.3f')} %, largest gap {_fmt(r['vehicle_max_setpoint_gap_s'], '.3f')} s; "
          f"clock slips {r['vehicle_clock_slips']}, worst {_fmt(r['vehicle_clock_slip_s_max'], '.3f')} s "
          f"({_fmt(r['vehicle_clock_slip_armed_s_max'], '.3f')} s armed)")
    print(f"  CPU per daemon (% of one core)     mean {_fmt(r['daemon_cpu_pct_mean'], '.1f')}, max {_fmt(r['daemon_cpu_pct_max'], '.1f')}"
          f" (peak interval {_fmt(r['daemon_cpu_pct_peak_interval'], '.1f')}); per vehicle mean {_fmt(r['vehicle_cpu_pct_mean'], '.1f')}; "
          f"machine {_fmt(r['machine_busy_pct_of_all_cores'], '.1f')} % of {os.cpu_count()} cores busy (incl. other users)")
    print(f"  RSS per daemon                     mean {_fmt(r['daemon_rss_mb_mean'], '.1f')} MiB, max {_fmt(r['daemon_rss_mb_max'], '.1f')} MiB"
          f" (peak VmHWM {_fmt(r['daemon_rss_peak_mb_max'], '.1f')})   target <= {TARGETS['rss_mb_max']:g} MB: "
          f"{ok(r['daemon_rss_peak_mb_max'] is not None and r['daemon_rss_peak_mb_max'] <= TARGETS['rss_mb_max'])}")
    fm = r["first_setpoint_s_max"]
    print(f"  first setpoint (daemon's own)      max {_fmt(fm, '.2f')} s, median {_fmt(r['first_setpoint_s_median'], '.2f')} s"
          f"   target <= {TARGETS['first_setpoint_s_max']:g} s: {ok(fm is not None and fm <= TARGETS['first_setpoint_s_max'])}")
    fe = r["spawn_to_first_setpoint_s_max"]
    print(f"  first setpoint from spawn          max {_fmt(fe, '.2f')} s, median {_fmt(r['spawn_to_first_setpoint_s_median'], '.2f')} s"
          f"   (incl. interpreter start + imports; target {ok(fe is not None and fe <= TARGETS['first_setpoint_s_max'])})")
    print(f"  spawn -> daemon ready (interpreter + imports + config, sockets open) max {_fmt(r['spawn_to_daemon_ready_s_max'], '.2f')} s, "
          f"median {_fmt(r['spawn_to_daemon_ready_s_median'], '.2f')} s")
    print(f"  spawn -> encircle max {_fmt(r['spawn_to_encircle_s_max'], '.2f')} s; tick_cpu_us_max {r['tick_cpu_us_max']}; "
          f"exit codes daemons {','.join(r['daemon_exit_codes'])} vehicles {','.join(r['vehicle_exit_codes'])}; "
          f"shutdown {r['shutdown_s']:.2f} s", flush=True)


def child_env(mode: str, root: Path) -> tuple[dict, str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    if mode == "env":
        return env, f"children inherit the environment (PYTHONDONTWRITEBYTECODE={os.environ.get('PYTHONDONTWRITEBYTECODE', 'unset')})"
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    cache = Path(tempfile.gettempdir()) / "encircle-bench-pycache"
    env["PYTHONPYCACHEPREFIX"] = str(cache)
    t = time.monotonic()
    subprocess.run([sys.executable, "-c", "import companion.cli, companion.daemon, sim_vehicle.cli, sim_vehicle.server"],
                   env=env, cwd=REPO, check=True, preexec_fn=processes.die_with_parent)
    return env, (f"children run with PYTHONDONTWRITEBYTECODE removed and PYTHONPYCACHEPREFIX={cache} "
                 f"(as a deployed daemon with .pyc files; cache warmed in {time.monotonic() - t:.2f} s)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[3, 10, 20], help="team sizes to run, one after the other")
    ap.add_argument("--duration-s", type=float, default=30.0, help="steady run after all daemons are in encircle (wall s)")
    ap.add_argument("--speedup", type=float, default=1.0, help="emulator clock rate (the daemons follow the vehicle clock)")
    ap.add_argument("--bytecode", choices=("cache", "env"), default="cache",
                    help="cache: children use a .pyc cache (deployed-like, default); env: inherit PYTHONDONTWRITEBYTECODE")
    ap.add_argument("--keep-logs", action="store_true", help="keep configs and process logs (path printed)")
    args = ap.parse_args()
    if any(n < 1 or n > 250 for n in args.n) or not args.duration_s > 0 or not args.speedup > 0:
        ap.error("--n in 1..250, --duration-s > 0, --speedup > 0")
    signal.signal(signal.SIGTERM, _on_sigterm)  # finally-blocks clean up on SIGTERM as on Ctrl-C
    t_all = time.monotonic()
    root = Path(tempfile.mkdtemp(prefix="bench-scale-"))
    results: dict[str, dict] = {}
    failed = False
    print(f"python {platform.python_version()}, {os.cpu_count()} cores, speedup {args.speedup:g}; logs in {root}", flush=True)
    try:
        env, how = child_env(args.bytecode, root)
        print(how, flush=True)
        for n in args.n:
            try:
                r = run_n(n, args, env, root)
            except RuntimeError as exc:
                failed = True
                print(f"N={n}: failed: {exc}", file=sys.stderr)
                for log in sorted((root / f"n{n}").glob("*.log")):
                    tail = log.read_text(errors="replace").splitlines()[-4:]
                    print(f"--- {log}\n" + "\n".join("    " + s for s in tail), file=sys.stderr)
                continue
            results[str(n)] = r
            report(r)
            bad = [c for c in r["daemon_exit_codes"] + r["vehicle_exit_codes"] if c != "0"]
            failed |= bool(bad) or r["engaged"] < n
    except (KeyboardInterrupt, _Terminated):
        failed = True
        print("interrupted: all processes stopped", file=sys.stderr)
    finally:
        if args.keep_logs or failed:
            print(f"logs kept in {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)
    print(f"total {time.monotonic() - t_all:.1f} s wall")
    print(json.dumps({"results": results, "targets": TARGETS, "bytecode": args.bytecode, "speedup": args.speedup,
                      "duration_s": args.duration_s}))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
