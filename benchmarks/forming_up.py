"""How fast the team forms up: Case 2 on held-out PX4-like vehicles, the shipped config against a reactive law.

The vehicles are the cascaded emulator (``sim_vehicle.cascaded``: position P -> velocity PID,
speed and tilt limits, attitude lag, latency, a noisy estimate) with PX4's default gains, not the
ArduCopter defaults the project's scenarios use: held out from the tuning
(``configs/scenarios/case2-px4-like.yaml``, which says what they are).  Both
teams fly the trajectory interface (position + velocity + acceleration) through the daemon's own
control loop and its guards (``companion.lab.simulate``, in process, judged on the truth), from
Case 2's starts (r = 2, 1.5, 2.5 m at 0, 150, 210 deg), the vehicles in the air and at rest: the
clock starts at the first horizontal motion, as a run from the ground counts it after the climb.

* **ours**: the shipped ``configs/control.yaml`` (``TrajectoryController``: LMPC on the polar
  double integrator, the slot law, the separation cells).
* **reactive**: ``ReactiveLaw`` below, ~40 lines: a reference that turns at the mission's rate plus
  a slot correction and closes on the circle at a radial speed proportional to the error, each
  reached through a first-order lag; no prediction, no cells.

Per team: the settle time (from then on every vehicle within 5 cm of the circle, 10 mrad/s of
the rate and 50 mrad of the even gap: ``companion.lab.report.REFORM``), the overshoot (how far a
vehicle that started off the circle went past it, to the other side), and the steady precision
(the worst errors over the last 60 s).  Also the time each error alone took, so a slow one shows.

    python benchmarks/forming_up.py [--seeds 3] [--duration-s 90]

Last line: JSON {"ours": {...}, "reactive": {...}} with settle_s (per seed and max), overshoot_m,
and the steady errors.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from companion.control import formation  # noqa: E402
from companion.control.step import ControlOutput, PolarSegment, polar_about_target  # noqa: E402
from companion.control.polar import SingularPolarState  # noqa: E402
from companion.control.settings import FIXED_TARGET  # noqa: E402
from companion.lab import report, simulate  # noqa: E402
from companion.lab.scenario import load_scenario  # noqa: E402

SCENARIO = REPO / "configs" / "scenarios" / "case2-px4-like.yaml"  # the held-out vehicles (its comments)


class ReactiveLaw:
    """The comparison: a reactive law on the trajectory interface (module docstring)."""

    RADIAL_GAIN_PER_S, RADIAL_SPEED_M_S = 1.2, 1.0  # rdot* = -k (r - R), within +-v
    SLOT_GAIN_PER_S, SLOT_SPEED_M_S = 1.0, 1.5  # thdot* = w_D + k x slot error, within +-v / R
    LAG_S, ACCEL_M_S2, ANGULAR_RAD_S2 = 0.3, 2.0, 1.0  # rdot, thdot reach their targets so, within these

    def __init__(self, sysid: int, mission) -> None:
        self.sysid, self.mission, self.ref = sysid, mission, None
        self.target_motion = FIXED_TARGET  # the control loop's, with ``mission``, before each step
        self.events: dict[str, int] = {}

    def step(self, own, teammates, now_s: float) -> ControlOutput:
        m = self.mission
        try:
            polar = polar_about_target(own, m, self.target_motion, 0.1)
        except SingularPolarState:
            raise RuntimeError("the reactive law does not start on the target") from None
        if self.ref is None:
            r, th, rd, w = polar.radius_m, polar.angle_rad, polar.radial_speed_m_s, polar.rate_rad_s
        else:
            r, th, rd, w = self.ref.polar_at(now_s)
        mates = [(t.sysid, t.angle_rad + t.rate_rad_s * (now_s - t.stamp_s), t.rate_rad_s) for t in teammates]
        ring = formation.Ring(self.sysid, th, w, mates)
        sl = ring.slots(self.SLOT_GAIN_PER_S, self.SLOT_SPEED_M_S / m.radius_m)
        rd_goal = max(-self.RADIAL_SPEED_M_S, min(self.RADIAL_SPEED_M_S, -self.RADIAL_GAIN_PER_S * (r - m.radius_m)))
        w_goal = m.rate_rad_s + sl.correction_rad_s
        u1 = max(-self.ACCEL_M_S2, min(self.ACCEL_M_S2, (rd_goal - rd) / self.LAG_S))
        u2 = max(-self.ANGULAR_RAD_S2, min(self.ANGULAR_RAD_S2, (w_goal - w) / self.LAG_S))
        self.ref = seg = PolarSegment(now_s, m.target.north_m, m.target.east_m, r, th % (2 * math.pi), rd, w, u1, u2)
        here = seg.at(now_s)
        return ControlOutput(here.north_m, here.east_m, u1, u2, polar, ring.neighbours(), w_goal, mode="reactive",
                             status="ok", trajectory=seg, share=(th % (2 * math.pi), w, r))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3, help="estimator and disturbance seeds per team")
    ap.add_argument("--duration-s", type=float, default=90.0)
    args = ap.parse_args()
    base = load_scenario(SCENARIO)
    out: dict[str, dict] = {}
    for name in ("ours", "reactive"):
        runs = []
        for seed in range(args.seeds):
            sc = dataclasses.replace(base, seed=seed)
            factory = None if name == "ours" else (lambda s, sc=sc: ReactiveLaw(s, sc.mission))
            res = simulate.run(sc, duration_s=args.duration_s, controller_factory=factory)
            runs.append(report.forming_up(res.t_s, res.states, sc.mission))
        for r in runs:
            fmt = lambda v: "never" if v is None else f"{v:.1f} s"  # noqa: E731
            print(f"{name:9s} settle {fmt(r['settle_s']):>7} (radius {fmt(r['radius_s'])}, rate {fmt(r['rate_s'])}, gap {fmt(r['gap_s'])})"
                  f"  overshoot {100 * r['overshoot_m']:.1f} cm  steady {1000 * r['steady_radius_m']:.1f} mm"
                  f" / {1000 * r['steady_rate_rad_s']:.1f} mrad/s / {1000 * r['steady_gap_rad']:.1f} mrad")
        settles = [r["settle_s"] for r in runs]
        out[name] = {
            "settle_s": settles, "settle_s_max": None if None in settles else max(settles),
            "overshoot_m_max": max(r["overshoot_m"] for r in runs),
            "steady_radius_m_max": max(r["steady_radius_m"] for r in runs),
            "steady_rate_rad_s_max": max(r["steady_rate_rad_s"] for r in runs),
            "steady_gap_rad_max": max(r["steady_gap_rad"] for r in runs),
        }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
