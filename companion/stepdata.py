"""Step-test records for ``companion identify``: a CSV, or the tlog of ``companion steptest``.

CSV format (header required, one sample per row, any order, both axes may be
mixed in one file)::

    t_s,axis,setpoint_m,position_m
    0.00,north,0.0,0.001
    0.02,north,1.0,0.002
    ...

``t_s``: sample time [s] on any clock; ``axis``: ``north`` or ``east`` (local
NED); ``setpoint_m``: the position setpoint in force at that time [m];
``position_m``: the measured position on that axis [m].
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

COLUMNS = ("t_s", "axis", "setpoint_m", "position_m")
MIN_STEP_M = 0.05  # in a tlog, an axis counts as stepped when its setpoint jumps at least this much at once
HOLD_BEFORE_S = 3.0  # in a tlog, an axis's record starts this long before its step (the steady hold)
AXES = ("north", "east")


class DataError(ValueError):
    """Bad input data; ``str()`` names the file and line."""


@dataclass(frozen=True)
class AxisRecord:
    t_s: np.ndarray
    setpoint_m: np.ndarray
    position_m: np.ndarray


def read_csv(path: str | Path) -> dict[str, AxisRecord]:
    path = Path(path)
    try:
        fh = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc.strerror or exc}") from None
    rows: dict[str, list[tuple[float, float, float]]] = {a: [] for a in AXES}
    with fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != COLUMNS:
            raise DataError(f"{path}: line 1: expected header {','.join(COLUMNS)}, got {','.join(header or [])!r}")
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != 4:
                raise DataError(f"{path}: line {lineno}: expected 4 fields, got {len(row)}")
            axis = row[1].strip()
            if axis not in AXES:
                raise DataError(f"{path}: line {lineno}: axis: expected 'north' or 'east', got {axis!r}")
            try:
                t, sp, x = (float(row[0]), float(row[2]), float(row[3]))
            except ValueError:
                raise DataError(f"{path}: line {lineno}: expected numbers in t_s, setpoint_m, position_m") from None
            if not all(math.isfinite(v) for v in (t, sp, x)):
                raise DataError(f"{path}: line {lineno}: non-finite value")
            rows[axis].append((t, sp, x))
    import numpy as np

    out = {}
    for axis, vals in rows.items():
        if vals:
            arr = np.array(vals)
            out[axis] = AxisRecord(arr[:, 0], arr[:, 1], arr[:, 2])
    if not out:
        raise DataError(f"{path}: no samples")
    return out


def write_csv(path: str | Path, records: dict[str, AxisRecord]) -> None:
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for axis, rec in records.items():
            for t, sp, x in zip(rec.t_s, rec.setpoint_m, rec.position_m):
                w.writerow((f"{t:.6f}", axis, f"{sp:.6f}", f"{x:.6f}"))


def read_tlog(path: str | Path, sysid: int | None = None) -> dict[str, AxisRecord]:
    """Setpoints sent and positions received, per axis, from a step test's .tlog.

    Times are the vehicle's clock: LOCAL_POSITION_NED.time_boot_ms for
    positions, and SET_POSITION_TARGET_LOCAL_NED.time_boot_ms, which the
    daemon stamps with the vehicle time of the sample it answered, for
    setpoints; so the record is independent of any emulator speed-up.  Each
    position sample is paired with the setpoint in force at its time.  An
    axis counts as stepped when its setpoint jumps at once by at least
    ``MIN_STEP_M`` and a quarter of the largest jump in the record; the
    others are left out (nothing was stepped on them).

    A record may hold one step per axis (``steptest --axis both``: north,
    then east).  Each axis's record runs from ``HOLD_BEFORE_S`` before its
    step (the steady hold, never before the previous step) up to the next
    step on another axis, or to the end: so each axis sees only its own step,
    as if it had been flown alone, and no coupling from the other step is
    taken for its dynamics.
    """
    import os

    import numpy as np

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        mlog = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    except Exception as exc:  # pymavlink raises various types on unreadable files
        raise DataError(f"{path}: cannot read as a tlog: {exc}") from None
    sp_t, sp_n, sp_e, pos_t, pos_n, pos_e = [], [], [], [], [], []
    while True:
        try:
            m = mlog.recv_match(type=["SET_POSITION_TARGET_LOCAL_NED", "LOCAL_POSITION_NED"])
        except Exception:
            break
        if m is None:
            break
        if sysid is not None and (m.target_system if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" else m.get_srcSystem()) != sysid:
            continue
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            sp_t.append(m.time_boot_ms / 1000.0)
            sp_n.append(m.x)
            sp_e.append(m.y)
        else:
            pos_t.append(m.time_boot_ms / 1000.0)
            pos_n.append(m.x)
            pos_e.append(m.y)
    mlog.close()
    if not sp_t or not pos_t:
        raise DataError(f"{path}: needs both SET_POSITION_TARGET_LOCAL_NED and LOCAL_POSITION_NED "
                        f"(found {len(sp_t)} and {len(pos_t)})")
    st = np.array(sp_t)
    order = np.argsort(st, kind="stable")
    st = st[order]
    pt = np.array(pos_t)
    idx = np.searchsorted(st, pt, side="right") - 1
    valid = idx >= 0  # positions before the first setpoint have no setpoint in force
    axes = (("north", np.array(sp_n)[order], np.array(pos_n)), ("east", np.array(sp_e)[order], np.array(pos_e)))
    biggest = max(float(np.max(np.abs(np.diff(sp)), initial=0.0)) for _, sp, _ in axes)
    steps = []  # (time of the step, axis, setpoints, positions), in time order
    for axis, sp, pos in axes:
        jumps = np.abs(np.diff(sp))
        if jumps.size == 0 or jumps.max() < max(MIN_STEP_M, 0.25 * biggest):
            # not stepped: hold points re-read along the way (at the climb, at the
            # final hand-back to hold) move by millimetres to centimetres
            continue
        steps.append((float(st[int(np.argmax(jumps)) + 1]), axis, sp, pos))
    if not steps:
        raise DataError(f"{path}: no axis was stepped (the setpoint never changes)")
    steps.sort(key=lambda s: s[0])
    out = {}
    for i, (step_t, axis, sp, pos) in enumerate(steps):
        start = step_t - HOLD_BEFORE_S if i == 0 else max(step_t - HOLD_BEFORE_S, steps[i - 1][0])
        end = steps[i + 1][0] if i + 1 < len(steps) else math.inf
        keep = valid & (pt >= start) & (pt < end)
        out[axis] = AxisRecord(pt[keep], sp[idx[keep]], pos[keep])
    return out


def setpoint_steps(path: str | Path, count: int | None = None) -> dict[str, float]:
    """How smoothly a daemon's setpoints moved, from its tlog (its first ``count`` setpoints).

    ``first_offset_m``: the first setpoint's horizontal distance from the last position
    received before it (a daemon taking over a flying vehicle must start where it is);
    ``max_step_m``: the largest horizontal change from one setpoint to the next.
    """
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path), dialect="common")
    pos, first, prev, max_step, n = None, math.nan, None, 0.0, 0
    while (m := mlog.recv_match(type=["LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED"])) is not None:
        if m.get_type() == "LOCAL_POSITION_NED":
            pos = (m.x, m.y)
            continue
        sp = (m.x, m.y)
        if prev is None and pos is not None:
            first = math.dist(sp, pos)
        if prev is not None:
            max_step = max(max_step, math.dist(sp, prev))
        prev = sp
        n += 1
        if count is not None and n >= count:
            break
    return {"first_offset_m": first, "max_step_m": max_step, "setpoints": n}
