"""Convergence metrics, the per-vehicle table, the CSV and the paper-style plot.

Works on any run laid on one time grid (the in-process simulation, or a
networked swarm's telemetry resampled), so every entry point judges runs the
same way.

The judge measures every vehicle against a ``Reference``: where the target
truly is at each sample (its position and velocity: the radius is taken from
it, the angular rate from the velocity relative to it) and the radius and rate
the mission asks for then.  For a fixed target and a fixed mission that is the
mission's target, radius and rate at every sample.  A run that changes its
mission (``companion.lab.live``) also gets, per change, its **time to re-form**:
from the change (the moment the ground station's update reached its vehicle)
until every vehicle is within ``REFORM`` of the new mission (radius within
0.05 m of the target's true position, angular rate within 0.01 rad/s, every gap
within 0.05 rad of 2pi/N) and stays there for good, that is up to the next
change or the end of the run; "never" when it is not there at the end of that
interval.  The transition the daemons fly (``mission.transition``) is part of
it: a 10 m retarget takes the seconds the circle needs to move.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from companion.lab.scenario import Requirements
from companion.control.controller import Mission
from companion.control.formation import TWO_PI, Member, lyapunov, ring_gaps

CSV_COLUMNS = ("t_s", "sysid", "north_m", "east_m", "vn_m_s", "ve_m_s")

# Re-formed after a mission change: every vehicle this close to the new mission, for good.
REFORM = Requirements(after_s=0.0, radius_tol_m=0.05, rate_tol_rad_s=0.01, gap_tol_rad=0.05)


@dataclass(frozen=True)
class Reference:
    """Where the team must be at each sample of a run (see the module docstring); arrays of (T,)."""

    north_m: np.ndarray  # the target's true position
    east_m: np.ndarray
    vn_m_s: np.ndarray  # ... and velocity
    ve_m_s: np.ndarray
    radius_m: np.ndarray  # the mission's radius and rate in force
    rate_rad_s: np.ndarray
    changes: tuple[tuple[float, str], ...] = ()  # (run time, what) of each mission change

    @staticmethod
    def fixed(mission: Mission, n: int) -> "Reference":
        full = lambda x: np.full(n, float(x))  # noqa: E731
        return Reference(full(mission.target.north_m), full(mission.target.east_m), full(0.0), full(0.0),
                         full(mission.radius_m), full(mission.rate_rad_s))


@dataclass(frozen=True)
class TeamSeries:
    """Polar quantities of every vehicle over time, about the reference's target."""

    t_s: np.ndarray  # (T,)
    sysids: tuple[int, ...]
    radius_m: np.ndarray  # (V, T)
    angle_rad: np.ndarray  # (V, T), wrapped to [0, 2pi)
    rate_rad_s: np.ndarray  # (V, T): relative to the target's motion
    gap_ahead_rad: np.ndarray  # (V, T): angle forward (+angle) to the next vehicle
    lyapunov: np.ndarray  # (T,): eq. (16)
    reference: Reference  # what the team was asked for at each sample


def team_series(t_s: np.ndarray, states: Mapping[int, np.ndarray], mission: Mission, reference: Reference | None = None) -> TeamSeries:
    """The team about ``reference``'s target (default: the mission's fixed target, radius and rate)."""
    ref = Reference.fixed(mission, len(t_s)) if reference is None else reference
    sysids = tuple(states)
    px = np.array([states[s][:, 0] - ref.north_m for s in sysids])
    py = np.array([states[s][:, 1] - ref.east_m for s in sysids])
    vx = np.array([states[s][:, 2] - ref.vn_m_s for s in sysids])
    vy = np.array([states[s][:, 3] - ref.ve_m_s for s in sysids])
    r = np.hypot(px, py)
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where(r > 1e-9, (px * vy - py * vx) / np.maximum(r, 1e-9) ** 2, 0.0)
    ang = np.mod(np.arctan2(py, px), TWO_PI)
    gaps = np.empty_like(ang)
    lyap = np.empty(len(t_s))
    for k in range(len(t_s)):
        members = [Member(s, float(ang[i, k])) for i, s in enumerate(sysids)]
        for m, g in ring_gaps(members):
            gaps[sysids.index(m.sysid), k] = g
        lyap[k] = lyapunov([float(a) for a in ang[:, k]])
    return TeamSeries(np.asarray(t_s), sysids, r, ang, rate, gaps, lyap, ref)


def _errors(series: TeamSeries) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """|radius error|, |rate error|, |gap error| per vehicle and sample (V, T), against the reference."""
    ref = series.reference
    n = len(series.sysids)
    e_r = np.abs(series.radius_m - ref.radius_m)
    e_w = np.abs(series.rate_rad_s - ref.rate_rad_s)
    e_g = np.abs(series.gap_ahead_rad - TWO_PI / n) if n > 1 else np.zeros_like(e_r)
    return e_r, e_w, e_g


def settled_after(t_s: np.ndarray, ok: np.ndarray, start_s: float, end_s: float) -> float | None:
    """The time to re-form, from ``start_s`` [s]: until ``ok`` holds at every sample (``t_s``, sorted)
    from then up to ``end_s``, for good; None when it does not hold at the last sample before
    ``end_s`` (or there is none).  The one definition: ``reform_times`` here and
    ``companion.lab.sitl`` (whose errors come from other samples) both use it."""
    idx = np.nonzero((t_s >= start_s) & (t_s < end_s))[0]
    if idx.size == 0 or not ok[idx[-1]]:
        return None
    bad = idx[~ok[idx]]
    return 0.0 if bad.size == 0 else float(t_s[bad[-1] + 1] - start_s)


def reform_times(series: TeamSeries, bounds: Requirements = REFORM) -> tuple[float | None, ...]:
    """Per mission change of the reference, its time to re-form [s] (module docstring), None: never."""
    e_r, e_w, e_g = _errors(series)
    ok = np.all((e_r <= bounds.radius_tol_m) & (e_w <= bounds.rate_tol_rad_s) & (e_g <= bounds.gap_tol_rad), axis=0)
    starts = [c for c, _ in series.reference.changes]
    ends = starts[1:] + [math.inf]
    return tuple(settled_after(series.t_s, ok, c, end) for c, end in zip(starts, ends))


def forming_up(t_s: np.ndarray, states: Mapping[int, np.ndarray], mission: Mission, steady_s: float = 60.0) -> dict:
    """How a team formed up on a fixed mission, from its first horizontal motion (any vehicle over
    5 cm/s, truth): ``settle_s`` until every vehicle stays within ``REFORM`` (and ``radius_s``,
    ``rate_s``, ``gap_s``: each error alone; None: not by the end), ``overshoot_m`` (how far a vehicle
    that started off the circle went past it, to the other side) and the worst errors over the last
    ``steady_s`` (``steady_*``).  ``benchmarks/forming_up.py`` prints them."""
    series = team_series(t_s, states, mission)
    e_r, e_w, e_g = _errors(series)
    t = series.t_s
    speed = np.max([np.hypot(a[:, 2], a[:, 3]) for a in states.values()], axis=0)
    moving = np.nonzero(speed > 0.05)[0]
    t0 = float(t[moving[0]]) if moving.size else float(t[0])
    b = REFORM
    ok_r, ok_w, ok_g = (np.all(e <= tol, axis=0) for e, tol in ((e_r, b.radius_tol_m), (e_w, b.rate_tol_rad_s), (e_g, b.gap_tol_rad)))
    over = 0.0
    for i in range(len(series.sysids)):
        e0 = float(series.radius_m[i, 0] - mission.radius_m)
        if abs(e0) > b.radius_tol_m:
            over = max(over, float(np.max(-math.copysign(1.0, e0) * (series.radius_m[i] - mission.radius_m))))
    tail = t >= t[-1] - steady_s

    def since(ok: np.ndarray) -> float | None:
        s = settled_after(t, ok, t0, math.inf)
        return None if s is None else round(s, 3)

    return {
        "settle_s": since(ok_r & ok_w & ok_g), "radius_s": since(ok_r), "rate_s": since(ok_w), "gap_s": since(ok_g),
        "first_motion_s": t0, "overshoot_m": round(over, 4),
        "steady_radius_m": round(float(e_r[:, tail].max()), 4), "steady_rate_rad_s": round(float(e_w[:, tail].max()), 4),
        "steady_gap_rad": round(float(e_g[:, tail].max()), 4),
    }


@dataclass(frozen=True)
class VehicleMetrics:
    sysid: int
    final_radius_error_m: float
    final_rate_error_rad_s: float
    final_gap_error_rad: float
    max_radius_error_m: float  # worst for t >= requirements.after_s
    max_rate_error_rad_s: float
    max_gap_error_rad: float
    settling_time_s: float | None  # from then on all three errors stay within tolerance
    peak_u_radial_m_s2: float
    peak_u_angular_rad_s2: float
    peak_accel_m_s2: float
    passed: bool


@dataclass(frozen=True)
class RunReport:
    vehicles: tuple[VehicleMetrics, ...]
    requirements: Requirements
    limits_ok: bool
    lyapunov_initial: float
    lyapunov_final: float
    limits_checked: bool = True
    reform_s: tuple[float | None, ...] = ()  # per mission change (series.reference.changes)
    changes: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        return self.limits_ok and all(v.passed for v in self.vehicles)


def evaluate(
    series: TeamSeries,
    mission: Mission,  # (unused: the series' reference is what the run was asked for)
    req: Requirements,
    inputs: Mapping[int, np.ndarray] | None = None,
    accel_cmd: Mapping[int, np.ndarray] | None = None,
    u_limits: tuple[float, float] | None = None,
) -> RunReport:
    late = series.t_s >= req.after_s
    out = []
    limits_ok = True
    errors = _errors(series)
    for i, s in enumerate(series.sysids):
        e_r, e_w, e_g = (e[i] for e in errors)
        ok_t = (e_r <= req.radius_tol_m) & (e_w <= req.rate_tol_rad_s) & (e_g <= req.gap_tol_rad)
        bad = np.nonzero(~ok_t)[0]
        if bad.size == 0:
            settle: float | None = float(series.t_s[0])
        elif bad[-1] + 1 < len(series.t_s):
            settle = float(series.t_s[bad[-1] + 1])
        else:
            settle = None
        if inputs is not None:  # what the controllers commanded, where the runner saw it
            pu1, pu2 = float(np.max(np.abs(inputs[s][:, 0]))), float(np.max(np.abs(inputs[s][:, 1])))
        else:
            pu1 = pu2 = math.nan
        if u_limits is not None and (pu1 > u_limits[0] + 1e-12 or pu2 > u_limits[1] + 1e-12):
            limits_ok = False
        peak_acc = float(np.max(accel_cmd[s])) if accel_cmd is not None else math.nan
        passed = bool(np.any(late) and np.all(ok_t[late]))
        out.append(
            VehicleMetrics(
                s, float(e_r[-1]), float(e_w[-1]), float(e_g[-1]),
                float(np.max(e_r[late])) if np.any(late) else math.nan,
                float(np.max(e_w[late])) if np.any(late) else math.nan,
                float(np.max(e_g[late])) if np.any(late) else math.nan,
                settle, pu1, pu2, peak_acc, passed,
            )
        )
    return RunReport(tuple(out), req, limits_ok, float(series.lyapunov[0]), float(series.lyapunov[-1]), u_limits is not None,
                     reform_times(series), tuple(what for _, what in series.reference.changes))


def format_table(rep: RunReport, mission: Mission) -> str:
    req = rep.requirements
    n = len(rep.vehicles)
    head = (
        f"R_D = {mission.radius_m:g} m, rate_D = {mission.rate_rad_s:g} rad/s, gap_D = 2pi/{n} = {TWO_PI / n:.4f} rad; "
        f"bounds for t >= {req.after_s:g} s: |r-R_D| <= {req.radius_tol_m:g} m, "
        f"|rate-rate_D| <= {req.rate_tol_rad_s:g} rad/s, |gap-gap_D| <= {req.gap_tol_rad:g} rad"
    )
    cols = (
        f"{'sysid':>5} {'r err final':>11} {'r err max':>10} {'rate err final':>14} {'rate err max':>12} "
        f"{'gap err final':>13} {'gap err max':>11} {'settle s':>8} {'|u1| peak':>9} {'|u2| peak':>9} "
        f"{'|a| peak':>8} {'ok':>3}"
    )
    rows = [head, cols]
    for v in rep.vehicles:
        settle = f"{v.settling_time_s:8.1f}" if v.settling_time_s is not None else f"{'never':>8}"
        peaks = " ".join(f"{x:{w}.{d}f}" if math.isfinite(x) else f"{'-':>{w}}" for x, w, d in (
            (v.peak_u_radial_m_s2, 9, 4), (v.peak_u_angular_rad_s2, 9, 4), (v.peak_accel_m_s2, 8, 3)))
        rows.append(
            f"{v.sysid:>5} {v.final_radius_error_m:11.5f} {v.max_radius_error_m:10.5f} "
            f"{v.final_rate_error_rad_s:14.6f} {v.max_rate_error_rad_s:12.6f} "
            f"{v.final_gap_error_rad:13.5f} {v.max_gap_error_rad:11.5f} {settle} {peaks} "
            f"{'yes' if v.passed else 'NO':>3}"
        )
    if rep.changes:
        b = REFORM
        rows.append(f"time to re-form after each change: until every vehicle is within {b.radius_tol_m:g} m of the radius about the "
                    f"target's true position, {b.rate_tol_rad_s:g} rad/s of the rate and {b.gap_tol_rad:g} rad of 2pi/N, "
                    "for good (up to the next change or the end)")
        for what, t in zip(rep.changes, rep.reform_s):
            rows.append(f"  {what}: " + ("never" if t is None else f"re-formed in {t:.1f} s"))
    rows.append(
        f"Lyapunov V (eq. 16): {rep.lyapunov_initial:.4g} -> {rep.lyapunov_final:.4g}; "
        + (f"input limits {'respected' if rep.limits_ok else 'EXCEEDED'}; " if rep.limits_checked else "")
        + f"requirements {'MET' if rep.passed else 'NOT MET'}"
    )
    return "\n".join(rows)


def write_csv(path: str | Path, t_s: np.ndarray, states: Mapping[int, np.ndarray]) -> None:
    """One row per vehicle per sample: ``t_s,sysid,north_m,east_m,vn_m_s,ve_m_s``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for k, t in enumerate(t_s):
            for s, arr in states.items():
                w.writerow((f"{t:.3f}", s, *(f"{x:.6f}" for x in arr[k])))


def plot(path: str | Path, series: TeamSeries, states: Mapping[int, np.ndarray], title: str) -> None:
    """One PNG in the spirit of the paper's Figs. 3-8 (the circle about the reference's target at the end; a
    moving target's path dashed; the mission changes as vertical lines)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(2, 2, figsize=(12, 9))
    ref = series.reference
    th = np.linspace(0, TWO_PI, 361)
    a = ax[0, 0]
    a.plot(ref.east_m[-1] + ref.radius_m[-1] * np.sin(th), ref.north_m[-1] + ref.radius_m[-1] * np.cos(th), "k:", lw=1, label="R_D")
    points = np.unique(np.column_stack([ref.north_m, ref.east_m]), axis=0)
    if len(points) > 10:  # a moving target
        a.plot(ref.east_m, ref.north_m, color="orange", lw=1.5, ls="--", label="target's path")
    elif len(points) > 1:  # retargeted: where it was before
        a.plot(points[:, 1], points[:, 0], "D", mfc="none", color="orange", ms=9, label="earlier targets")
    for i, s in enumerate(series.sysids):
        st = states[s]
        (line,) = a.plot(st[:, 1], st[:, 0], lw=1, label=f"UAV {s}")
        a.plot(st[0, 1], st[0, 0], "o", color=line.get_color(), ms=5)
        a.plot(st[-1, 1], st[-1, 0], "D", color=line.get_color(), ms=7)
    a.plot(ref.east_m[-1], ref.north_m[-1], "D", color="orange", ms=9, label="target (end)" if len(points) > 1 else "target")
    a.set_xlabel("east [m]")
    a.set_ylabel("north [m]")
    a.set_aspect("equal")
    a.set_title("trajectories (o start, diamond end)")
    a.legend(fontsize=8, loc="best")
    a = ax[0, 1]
    for i, s in enumerate(series.sysids):
        a.plot(series.t_s, series.radius_m[i], lw=1, label=f"UAV {s}")
    a.plot(series.t_s, ref.radius_m, color="k", ls=":", lw=1)
    a.set_xlabel("t [s]")
    a.set_ylabel("radius about the target [m]")
    a.set_title("radius of encirclement")
    a = ax[1, 0]
    for i, s in enumerate(series.sysids):
        a.plot(series.t_s, series.rate_rad_s[i], lw=1, label=f"UAV {s}")
    a.plot(series.t_s, ref.rate_rad_s, color="k", ls=":", lw=1)
    a.set_xlabel("t [s]")
    a.set_ylabel("angular rate about the target [rad/s]")
    a.set_title("angular rate")
    a = ax[1, 1]
    for i, s in enumerate(series.sysids):
        a.plot(series.t_s, series.gap_ahead_rad[i], lw=1, label=f"UAV {s} -> next")
    if len(series.sysids) > 1:
        a.axhline(TWO_PI / len(series.sysids), color="k", ls=":", lw=1)
    a.set_xlabel("t [s]")
    a.set_ylabel("separation to next vehicle [rad]")
    a.set_title("angular separation")
    a.legend(fontsize=8)
    for a in (ax[0, 1], ax[1, 0], ax[1, 1]):
        for t, _ in ref.changes:
            a.axvline(t, color="grey", ls="--", lw=0.8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
