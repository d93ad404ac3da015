"""The ``sim-vehicle`` command.

    sim-vehicle --step-response [--config configs/qball.yaml] [--step-m 1] [--csv PATH]

prints the configured model's step response per axis (rise time, overshoot,
settling time), the numbers documented in ``configs/qball.yaml``, and can
write the sampled response as a step-test CSV for ``companion identify``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    from companion.config import ConfigError, load_model
    from companion.control.model import step_characteristics, step_response
    from companion.stepdata import AxisRecord, write_csv

    p = argparse.ArgumentParser(prog="sim-vehicle", description="Emulated Qball-X4 vehicle.")
    p.add_argument("--config", type=Path, default=Path("configs/qball.yaml"), help="model YAML")
    p.add_argument("--step-response", action="store_true", help="print the model's step response per axis")
    p.add_argument("--step-m", type=float, default=1.0)
    p.add_argument("--csv", type=Path, default=None, help="also write the sampled responses (t_s,axis,setpoint_m,position_m)")
    args = p.parse_args(argv)
    if not args.step_response:
        p.print_help(sys.stderr)
        return 2
    try:
        model = load_model(args.config)
    except ConfigError as exc:
        print(f"sim-vehicle: config error: {exc}", file=sys.stderr)
        return 2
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


if __name__ == "__main__":
    sys.exit(main())
