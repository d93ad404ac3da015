"""Wall time of `companion simulate configs/scenarios/case2.yaml`, end to end.

Runs the real command (a fresh interpreter each time, imports included)
several times and prints the median, plus the in-process loop alone.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main() -> None:
    scenario = REPO / "configs" / "scenarios" / "case2.yaml"
    walls = []
    for _ in range(5):
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "companion", "simulate", str(scenario)], capture_output=True, text=True)
        walls.append(time.perf_counter() - t0)
        if r.returncode != 0:
            sys.exit(f"simulate failed: {r.stdout}{r.stderr}")
    from companion.lab import simulate
    from companion.lab.scenario import load_scenario

    sc = load_scenario(scenario)
    loops = []
    for _ in range(5):
        t0 = time.perf_counter()
        simulate.run(sc)
        loops.append(time.perf_counter() - t0)
    steps = len(sc.vehicles) * round(sc.duration_s / sc.control.mpc.dt_s)
    print(f"companion simulate case2 (120 s simulated, {steps} controller steps): "
          f"median {statistics.median(walls):.2f} s wall end to end, {statistics.median(loops):.2f} s in the loop")
    print(json.dumps({"simulate_case2_wall_s_median": round(statistics.median(walls), 3),
                      "simulate_case2_loop_s_median": round(statistics.median(loops), 3)}))


if __name__ == "__main__":
    main()
