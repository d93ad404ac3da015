"""Step-test records for ``companion identify``.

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

import numpy as np

COLUMNS = ("t_s", "axis", "setpoint_m", "position_m")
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
