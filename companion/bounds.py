"""Valid ranges of settings, written next to their fields.  Pure: no I/O, no numpy.

A settings dataclass says what its config loader must accept in the field's annotation::

    @dataclass(frozen=True)
    class MpcLimits:
        u_radial_m_s2: Positive = 1.0                       # > 0
        dt_s: Annotated[float, Range(gt=0.0, le=1.0)] = 0.1  # 0 < dt_s <= 1

``companion.config.build`` reads the ``Range`` from ``Annotated`` and names the file, the key
and the range when a value is outside it (``expected a number > 0 and <= 1, got 2.0``).  The
annotation is the field's type for everything else: an ``Annotated[float, ...]`` is a float.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated


@dataclass(frozen=True)
class Range:
    """Bounds on a number: ``gt``/``ge`` below, ``lt``/``le`` above (None: unbounded there)."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None

    def contains(self, value: float) -> bool:
        return not ((self.gt is not None and value <= self.gt) or (self.ge is not None and value < self.ge)
                    or (self.lt is not None and value >= self.lt) or (self.le is not None and value > self.le))

    def describe(self, kind: str) -> str:
        """``kind`` and its bounds, e.g. ``a number > 0 and <= 1``."""
        parts = [f"{op} {v:g}" for op, v in ((">", self.gt), (">=", self.ge), ("<", self.lt), ("<=", self.le)) if v is not None]
        return f"{kind} " + " and ".join(parts) if parts else kind


POSITIVE = Range(gt=0.0)
NONNEG = Range(ge=0.0)
PERCENT = Range(ge=0.0, le=100.0)

Positive = Annotated[float, POSITIVE]
NonNeg = Annotated[float, NONNEG]
Percent = Annotated[float, PERCENT]
