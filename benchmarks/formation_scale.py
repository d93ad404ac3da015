"""Settling time and minimum separation against the team size, for both formation laws.

In process (``companion simulate``'s loop, the Qball plant and the position
interface of a scenario that names neither, as a new user's would), for
N = 3, 6, 12, 20, 40 and each law (``slots``, the default; ``ring``, the
paper's), at two geometries:

* fixed: a 10 m circle, random starts at least 1.5 m apart between 4 and 18 m
  from the target (the issue's);
* scaled: the radius that keeps evenly spaced neighbours 2.5 m apart,
  R = 1.25 / sin(pi / N), starts between 0.4 R and 1.8 R, 1.5 m apart.

Settled: every vehicle stays inside 5 cm of the radius, 10 mrad/s of the rate
and 50 mrad of 2 pi / N from then on (the issue's, the networked bounds).  The
minimum separation is the smallest distance between any two vehicles over
the whole run, sampled every control period (0.1 s); the mean rate error is
the largest |team mean rate - rate_D| after settling.  A run that has not
settled by its end is reported as "> duration".

Over MAVLink (``companion swarm``: one sim-vehicle and one daemon process per
vehicle, real UDP, on this machine) for N = 3, 6, 12 at the fixed geometry,
each law, one draw of the starts per N; the time counts from the moment the
last vehicle is engaged, judged on the GCS stream; the daemons' missed
control deadlines are reported beside it.

    python benchmarks/formation_scale.py [--n 3 6 12 20 40] [--seeds 1 2 3 4] [--laws slots ring]
        [--geometries fixed scaled] [--plant qball|cascaded] [--swarm-n 3 6 12] [--swarm-speedup 1]
        [--no-swarm] [--no-in-process] [--plot out/formation_scale.png] [--json PATH]

``--plant cascaded`` flies the PX4/ArduCopter-like plant on its noisy estimate with the trajectory
interface (what real users fly), judged on the truth by case2-cascaded's bounds (8 cm, 20 mrad/s,
60 mrad): 5 cm is within that plant's own estimator error.

Last line: JSON {"in_process": [...], "swarm": [...]}.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from companion.lab import report, simulate  # noqa: E402
from companion.lab.scenario import Requirements, load_scenario, random_starts, with_team  # noqa: E402

TOL = Requirements(after_s=0.0, radius_tol_m=0.05, rate_tol_rad_s=0.01, gap_tol_rad=0.05)
# The cascaded autopilot flies on a noisy estimate: 5 cm is within its own estimator error (docs/status.md,
# "Known limits"), so those runs are judged by case2-cascaded's bounds.
TOL_CASCADED = Requirements(after_s=0.0, radius_tol_m=0.08, rate_tol_rad_s=0.02, gap_tol_rad=0.06)
FIXED_RADIUS_M = 10.0
SCALED_SPACING_M = 2.5
MIN_START_DISTANCE_M = 1.5
DURATION_S = {"slots": 120.0, "ring": 600.0}  # the ring law takes minutes for large teams


def geometry(kind: str, n: int) -> tuple[float, float, float]:
    """(circle radius, nearest and farthest start) for ``kind`` ("fixed" or "scaled")."""
    if kind == "fixed":
        return FIXED_RADIUS_M, 4.0, 18.0
    r = 0.5 * SCALED_SPACING_M / math.sin(math.pi / n)
    return r, 0.4 * r, 1.8 * r


def team(law: str, kind: str, n: int, seed: int, duration_s: float, plant: str = "qball"):
    base = load_scenario(REPO / "configs" / "scenarios" / "case2.yaml")
    radius, lo, hi = geometry(kind, n)
    control = dataclasses.replace(base.control, formation_law=law)
    return with_team(base, random_starts(n, lo, hi, MIN_START_DISTANCE_M, seed), radius, duration_s=duration_s, control=control,
                     plant=plant, interface="position" if plant == "qball" else "trajectory")


def judge(t_s: np.ndarray, states: dict, mission, tol: Requirements = TOL) -> dict:
    series = report.team_series(t_s, states, mission)
    rep = report.evaluate(series, mission, tol)
    times = [v.settling_time_s for v in rep.vehicles]
    settle = None if None in times else max(times)
    pos = np.array([states[s][:, :2] for s in states])
    i, j = np.triu_indices(len(pos), 1)
    dmin = float(np.linalg.norm(pos[i] - pos[j], axis=2).min())
    mean_rate = series.rate_rad_s.mean(axis=0)
    after = series.t_s >= (settle if settle is not None else series.t_s[-1])
    return {
        "settle_s": None if settle is None else round(settle, 1),
        "min_separation_m": round(dmin, 3),
        "mean_rate_error_rad_s": float(f"{np.max(np.abs(mean_rate[after] - mission.rate_rad_s)):.2e}"),
    }


def in_process(laws, ns, seeds, geometries=("fixed", "scaled"), plant: str = "qball") -> list[dict]:
    rows = []
    tol = TOL if plant == "qball" else TOL_CASCADED
    for law in laws:
        for kind in geometries:
            for n in ns:
                for seed in seeds:
                    sc = team(law, kind, n, seed, DURATION_S[law], plant)
                    t0 = time.perf_counter()
                    res = simulate.run(sc)
                    wall = time.perf_counter() - t0
                    events = {}
                    for e in res.events.values():
                        for k, v in e.items():
                            events[k] = events.get(k, 0) + v
                    row = {"law": law, "geometry": kind, "n": n, "seed": seed, "plant": plant, "radius_m": round(sc.mission.radius_m, 2),
                           "duration_s": sc.duration_s, **judge(res.t_s, res.states, sc.mission, tol),
                           "events": events, "wall_s": round(wall, 1)}
                    rows.append(row)
                    print(f"  {law:5} {kind:6} N={n:2} seed {seed}: R {row['radius_m']:5.2f} m, settled "
                          f"{row['settle_s'] if row['settle_s'] is not None else '> %g' % sc.duration_s} s, min separation "
                          f"{row['min_separation_m']:.3f} m, mean rate error {row['mean_rate_error_rad_s']:.1e} rad/s "
                          f"({wall:.1f} s wall)", flush=True)
    return rows


def free_block(n: int) -> int:
    sys.path.insert(0, str(REPO / "tests" / "integration"))
    from harness import free_udp_ports  # the tests' helper: n consecutive free ports

    return free_udp_ports(n)


def swarm(laws, ns, speedup: float, seed: int, duration_s: float, tmp: Path) -> list[dict]:
    rows = []
    for law in laws:
        for n in ns:
            sc = team(law, "fixed", n, seed, duration_s)
            data = yaml.safe_load((REPO / "configs" / "scenarios" / "case2.yaml").read_text())
            data.update(name=f"scale-{law}-{n}", duration_s=duration_s, model=str(REPO / "configs" / "qball.yaml"),
                        control={"formation_law": law})
            data["mission"]["radius_m"] = sc.mission.radius_m
            data["vehicles"] = [{"sysid": v.sysid, "start": {"north_m": v.start.north_m, "east_m": v.start.east_m}} for v in sc.vehicles]
            data["requirements"]["after_s"] = data["swarm_requirements"]["after_s"] = duration_s / 2
            path = tmp / f"{data['name']}.yaml"
            path.write_text(yaml.safe_dump(data, sort_keys=False))
            base = free_block(n + 4)
            logs, csv_path = tmp / f"logs-{law}-{n}", tmp / f"{law}-{n}.csv"
            t0 = time.monotonic()
            r = subprocess.run([sys.executable, "-m", "companion", "swarm", str(path), "--speedup", str(speedup),
                                "--base-port", str(base), "--gcs-port", str(base + n + 1), "--bus-port", str(base + n + 2),
                                "--csv", str(csv_path), "--log-dir", str(logs)],
                               capture_output=True, text=True, timeout=duration_s / speedup + 300)
            wall = time.monotonic() - t0
            if not csv_path.exists():
                print(f"  swarm {law} N={n}: no CSV (exit {r.returncode}): {r.stderr[-600:]}", flush=True)
                rows.append({"law": law, "n": n, "error": r.stderr[-600:]})
                continue
            t_s, states = read_csv(csv_path)
            stats = json.loads((logs / "stats.json").read_text())
            ticks = sum(st["stats"].get("control_ticks", 0) for st in stats if st["process"].startswith("companion"))
            missed = sum(st["stats"].get("missed_deadlines", 0) for st in stats if st["process"].startswith("companion"))
            row = {"law": law, "n": n, "seed": seed, "speedup": speedup, "duration_s": duration_s, **judge(t_s, states, sc.mission),
                   "missed_deadlines_pct": round(100.0 * missed / max(ticks, 1), 2), "exit": r.returncode, "wall_s": round(wall, 1)}
            rows.append(row)
            print(f"  swarm {law:5} N={n:2}: settled {row['settle_s'] if row['settle_s'] is not None else '> %g' % duration_s} s, "
                  f"min separation {row['min_separation_m']:.3f} m, mean rate error {row['mean_rate_error_rad_s']:.1e} rad/s, "
                  f"missed deadlines {row['missed_deadlines_pct']} % ({wall:.0f} s wall, exit {r.returncode})", flush=True)
    return rows


def read_csv(path: Path):
    rows = list(csv.DictReader(path.open()))
    sysids = sorted({int(r["sysid"]) for r in rows})
    t = np.array(sorted({float(r["t_s"]) for r in rows}))
    states = {s: np.array([[float(r[k]) for k in ("north_m", "east_m", "vn_m_s", "ve_m_s")] for r in rows if int(r["sysid"]) == s])
              for s in sysids}
    return t, states


def summary(rows: list[dict]) -> list[str]:
    """One line per (law, geometry, N): median and range of the settling times, the smallest separation."""
    out = []
    keys = sorted({(r["law"], r["geometry"], r["n"]) for r in rows}, key=lambda k: (k[0] != "slots", k[1], k[2]))
    for law, kind, n in keys:
        rs = [r for r in rows if (r["law"], r["geometry"], r["n"]) == (law, kind, n)]
        st = [r["settle_s"] if r["settle_s"] is not None else math.inf for r in rs]
        fmt = lambda x: f"> {rs[0]['duration_s']:g}" if math.isinf(x) else f"{x:.1f}"  # noqa: E731
        out.append(f"| {law} | {kind} (R {rs[0]['radius_m']:g} m) | {n} | {fmt(statistics.median(st))} | {fmt(min(st))}-{fmt(max(st))} | "
                   f"{min(r['min_separation_m'] for r in rs):.2f} | {max(r['mean_rate_error_rad_s'] for r in rs):.0e} |")
    return out


def plot(path: Path, rows: list[dict], swarm_rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
    for a, kind in zip(ax, ("fixed", "scaled")):
        for law, style in (("slots", "o-"), ("ring", "s--")):
            ns = sorted({r["n"] for r in rows if r["law"] == law and r["geometry"] == kind})
            if not ns:
                continue
            med, lo, hi = [], [], []
            for n in ns:
                st = [r["settle_s"] if r["settle_s"] is not None else r["duration_s"] for r in rows
                      if (r["law"], r["geometry"], r["n"]) == (law, kind, n)]
                med.append(statistics.median(st))
                lo.append(min(st))
                hi.append(max(st))
            a.errorbar(ns, med, yerr=[np.subtract(med, lo), np.subtract(hi, med)], fmt=style, capsize=3,
                       label=f"{law} law, in process (median, range)")
        if kind == "fixed":
            for law, style in (("slots", "D"), ("ring", "x")):
                sw = [r for r in swarm_rows if r.get("law") == law and "settle_s" in r]
                if sw:
                    a.plot([r["n"] for r in sw], [r["settle_s"] if r["settle_s"] is not None else r["duration_s"] for r in sw],
                           style, ms=9, label=f"{law} law, companion swarm")
        # what the radial speed limit alone takes: the farthest start's distance to the circle at 0.5 m/s
        ns_all = np.array([3, 6, 12, 20, 40])
        transit = [max(abs(geometry(kind, int(n))[2] - geometry(kind, int(n))[0]), abs(geometry(kind, int(n))[0] - geometry(kind, int(n))[1])) / 0.5
                   for n in ns_all]
        a.plot(ns_all, transit, ":", color="grey", label="radial transit from the farthest possible start at 0.5 m/s")
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xticks([3, 6, 12, 20, 40])
        a.set_xticklabels(["3", "6", "12", "20", "40"])
        a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        a.set_xlabel("vehicles N")
        a.set_title("10 m circle, starts 4-18 m" if kind == "fixed" else "neighbours 2.5 m apart (R = 1.25/sin(pi/N))")
        a.grid(True, which="both", alpha=0.3)
    ax[0].set_ylabel("settling time [s] (5 cm, 10 mrad/s, 50 mrad)")
    ax[0].legend(fontsize=8)
    fig.suptitle("Formation settling time against team size (runs not settled plotted at their duration)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[3, 6, 12, 20, 40])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--laws", nargs="+", default=["slots", "ring"], choices=["slots", "ring"])
    ap.add_argument("--geometries", nargs="+", default=["fixed", "scaled"], choices=["fixed", "scaled"])
    ap.add_argument("--plant", default="qball", choices=["qball", "cascaded"],
                    help="in process: qball (position interface, the default scenario's) or cascaded (trajectory interface)")
    ap.add_argument("--swarm-n", type=int, nargs="+", default=[3, 6, 12])
    ap.add_argument("--swarm-speedup", type=float, default=1.0)
    ap.add_argument("--swarm-duration-s", type=float, nargs=2, default=[60.0, 200.0], metavar=("SLOTS", "RING"))
    ap.add_argument("--no-swarm", action="store_true")
    ap.add_argument("--no-in-process", action="store_true")
    ap.add_argument("--plot", type=Path, default=REPO / "out" / "formation_scale.png")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--load", type=Path, default=None, help="take the runs not made now from this JSON (a previous --json)")
    args = ap.parse_args()
    print(f"python {platform.python_version()} on {platform.machine()}, {os.cpu_count()} cores, load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}", flush=True)
    rows = []
    if not args.no_in_process:
        what = "Qball plant, position interface" if args.plant == "qball" else "cascaded autopilot, trajectory interface, judged on the truth"
        print(f"in process (companion simulate's loop; {what}):", flush=True)
        rows = in_process(args.laws, args.n, args.seeds, args.geometries, args.plant)
        print("| law | geometry | N | settled, median [s] | range [s] | min separation [m] | mean rate error [rad/s] |")
        print("|---|---|---|---|---|---|---|")
        for line in summary(rows):
            print(line)
    swarm_rows = []
    if not args.no_swarm:
        print(f"companion swarm (speedup {args.swarm_speedup:g}, starts of seed {args.seeds[0]}):", flush=True)
        with tempfile.TemporaryDirectory(prefix="formation-scale-") as tmp:
            for law, dur in zip(("slots", "ring"), args.swarm_duration_s):
                if law in args.laws:
                    swarm_rows += swarm([law], args.swarm_n, args.swarm_speedup, args.seeds[0], dur, Path(tmp))
    if args.load is not None:
        old = json.loads(args.load.read_text())
        rows = rows or old["in_process"]
        swarm_rows = swarm_rows or old["swarm"]
    if rows:
        plot(args.plot, rows, swarm_rows)
        print(f"wrote {args.plot}")
    result = {"in_process": rows, "swarm": swarm_rows}
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
