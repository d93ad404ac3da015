"""Time FastMpc.solve alone, on the MPC inputs of a real closed-loop run (hex6, cells on), with the free
optimum (-P^-1 q when it keeps every bound: OSQP not called) and with OSQP on every step.

The full control step (benchmarks/control_step.py) is noisy on a shared host (93-164 us for the same
code, run to run); the solve alone, replayed from the same recorded inputs, is steady.

    python benchmarks/mpc_solve.py

Prints each variant's median and 90th percentile [us], twice, and the share of free solves.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import numpy as np  # noqa: E402

import control_step as cs  # noqa: E402
from companion.control import mpc as M  # noqa: E402
from companion.control.controller import EncirclementController  # noqa: E402
sc, steps = cs.recorded_steps("hex6", 60.0)
calls = []
orig = M.FastMpc.solve


def rec(self, x0, ref, d=None, cell=None):
    calls.append((self, np.array(x0), ref, None if d is None else np.array(d), cell))
    return orig(self, x0, ref, d, cell)


M.FastMpc.solve = rec  # record what the controllers ask, once
ctrls = {v.sysid: EncirclementController(v.sysid, sc.mission, sc.model, sc.control, None) for v in sc.vehicles}
for (s, own, mates, t) in steps[:2400]:
    ctrls[s].step(own, mates, t)
M.FastMpc.solve = orig
print(f"{len(calls)} MPC solves recorded (hex6, 60 s)")


def run(disable_free: bool) -> tuple[float, float, float]:
    objs: dict[int, M.FastMpc] = {}
    ts = []
    for (o, x0, ref, d, cell) in calls:
        f = objs.get(id(o))
        if f is None:
            f = objs[id(o)] = M.FastMpc(o.problem.settings, o.problem.violation_weight, free_optimum=not disable_free)
        t0 = time.perf_counter_ns(); f.solve(x0, ref, d, cell); ts.append((time.perf_counter_ns()-t0)/1000)
    free = sum(f.free_solves for f in objs.values()) / sum(f.solves for f in objs.values())
    return float(np.median(ts)), float(np.percentile(ts, 90)), free


for _ in range(2):
    for name, off in (("free optimum + OSQP", False), ("OSQP every step", True)):
        med, p90, free = run(off)
        print(f"{name:20s} median {med:6.1f} us  p90 {p90:6.1f} us  free solves {100 * free:5.1f} %")
