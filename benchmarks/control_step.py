"""Time one full control step (polar + formation + LMPC + FL), fast path vs cvxpy; and the
trajectory interface's step (offset estimate + formation + LMPC on the reference).

The inputs are the states and shares of a real closed-loop run (Case 2 and
the 6-vehicle scenario), replayed in order per vehicle so warm starting is
exercised as in flight.  Both controllers see identical inputs; the applied
inputs (u1, u2) are compared.  The controllers run with the shipped
settings, so the disturbance observer is on and both MPCs get its estimate.

    python benchmarks/control_step.py [--steps N]

Last line: JSON with fast_step_us_median, fast_step_us_p99,
cvxpy_step_us_median, cvxpy_step_us_p99, speedup (cvxpy median / fast median, both from this run),
max_abs_diff, cells_on (the fraction of steps with a separation cell), trajectory_step_us_median,
trajectory_step_us_p99.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from companion.lab import simulate  # noqa: E402
from companion.lab.scenario import load_scenario  # noqa: E402
from companion.control.controller import EncirclementController, TeammateReport  # noqa: E402
from companion.control.model import HorizontalState  # noqa: E402
from companion.control.mpc_cvxpy import ReferenceMpc  # noqa: E402
from companion.control.polar import to_polar  # noqa: E402
from companion.control.step import formation_reference  # noqa: E402


def recorded_steps(scenario_name: str, duration_s: float):
    """(sysid, own state, teammate reports, t) for every vehicle and step of a run."""
    sc = load_scenario(REPO / "configs" / "scenarios" / f"{scenario_name}.yaml")
    res = simulate.run(sc, duration_s=duration_s)
    tgt = sc.mission.target
    steps = []
    for k, t in enumerate(res.t_s[:-1]):
        shares = {}
        for s, arr in res.states.items():  # Python floats, as the daemon's decoder hands them over
            p = to_polar(*map(float, arr[k]), tgt.north_m, tgt.east_m)
            shares[s] = TeammateReport(s, p.angle_rad, p.rate_rad_s, p.radius_m, float(t))
        for s, arr in res.states.items():
            steps.append((s, HorizontalState(*map(float, arr[k])), [r for o, r in shares.items() if o != s], float(t)))
    return sc, steps


def time_controllers(sc, steps, mpc_factory):
    ctrls = {v.sysid: EncirclementController(v.sysid, sc.mission, sc.model, sc.control,
                                             mpc_factory(sc.control.mpc) if mpc_factory else None)
             for v in sc.vehicles}
    times = np.empty(len(steps))
    outs = np.empty((len(steps), 2))
    polars = []
    clock = time.perf_counter_ns
    for i, (s, own, mates, t) in enumerate(steps):
        c = ctrls[s]
        t0 = clock()
        out = c.step(own, mates, t)
        times[i] = (clock() - t0) / 1000.0
        outs[i] = (out.u_radial_m_s2, out.u_angular_rad_s2)
        polars.append(out.polar)
    return times, outs, polars


def cells_on(sc, steps, outs_polar) -> np.ndarray:
    """Whether each step had a separation cell (computed again, outside the timing)."""
    on = np.zeros(len(steps), dtype=bool)
    for i, ((s, own, mates, t), p) in enumerate(zip(steps, outs_polar)):
        if p is not None:
            fr = formation_reference(s, p.angle_rad, p.rate_rad_s, mates, t, sc.mission, sc.control, p.radius_m)
            on[i] = fr.cell is not None
    return on


def time_trajectory(sc, steps):
    from companion.control.trajectory import TrajectoryController

    ctrls = {v.sysid: TrajectoryController(v.sysid, sc.mission, sc.control) for v in sc.vehicles}
    times = np.empty(len(steps))
    clock = time.perf_counter_ns
    for i, (s, own, mates, t) in enumerate(steps):
        t0 = clock()
        ctrls[s].step(own, mates, t)
        times[i] = (clock() - t0) / 1000.0
    return times


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2400, help="steps per scenario (>= 2000 in all)")
    args = ap.parse_args()
    all_fast, all_ref, all_traj, all_cells, worst = [], [], [], [], 0.0
    print(f"python {platform.python_version()} on {platform.machine()}, {os.cpu_count()} cores")
    for name in ("case2", "hex6"):
        sc, steps = recorded_steps(name, 120.0)
        steps = steps[: args.steps]
        time_controllers(sc, steps[:200], None)  # warm up imports and caches
        fast_t, fast_u, polars = time_controllers(sc, steps, None)
        on = cells_on(sc, steps, polars)
        all_cells.append(on)
        ref_t, ref_u, _ = time_controllers(sc, steps, lambda s: ReferenceMpc(s, cells=sc.control.separation.max_neighbours))
        time_trajectory(sc, steps[:200])
        traj_t = time_trajectory(sc, steps)
        all_traj.append(traj_t)
        diff = float(np.max(np.abs(fast_u - ref_u)))
        worst = max(worst, diff)
        all_fast.append(fast_t)
        all_ref.append(ref_t)
        print(
            f"{name}: {len(steps)} steps ({on.mean():.0%} with a cell)  fast median {np.median(fast_t):.1f} us "
            f"p99 {np.percentile(fast_t, 99):.1f} us  cvxpy median {np.median(ref_t):.1f} us "
            f"({np.median(ref_t) / np.median(fast_t):.1f}x)  max |du| {diff:.2e}  "
            f"trajectory median {np.median(traj_t):.1f} us p99 {np.percentile(traj_t, 99):.1f} us"
        )
    fast = np.concatenate(all_fast)
    ref = np.concatenate(all_ref)
    result = {
        "fast_step_us_median": round(float(np.median(fast)), 2),
        "fast_step_us_p99": round(float(np.percentile(fast, 99)), 2),
        "cvxpy_step_us_median": round(float(np.median(ref)), 2),
        "cvxpy_step_us_p99": round(float(np.percentile(ref, 99)), 2),
        "speedup": round(float(np.median(ref) / np.median(fast)), 1),
        "max_abs_diff": float(f"{worst:.3e}"),
        "cells_on": round(float(np.concatenate(all_cells).mean()), 3),
        "trajectory_step_us_median": round(float(np.median(np.concatenate(all_traj))), 2),
        "trajectory_step_us_p99": round(float(np.percentile(np.concatenate(all_traj), 99)), 2),
        "steps": int(fast.size),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
