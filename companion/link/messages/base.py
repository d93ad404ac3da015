"""What every message family is built on: the pymavlink dialect, the decoder and encoder shapes, field helpers.

A family's decoder is a function ``(sysid, compid, message) -> typed value``, or a string: the
reason the message is dropped, which the codec counts in ``Codec.rx_errors``.  An
``AttributeError``, ``ValueError`` or ``UnicodeDecodeError`` it raises is counted as
``malformed``.  A family's encoders are methods of a mixin on ``EncoderBase``: each builds a
message with ``self.mav`` and returns ``self._pack(message)``, the frame (numbered and signed by
the codec).
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

M = mavlink  # constants: M.MAV_CMD_..., M.MAV_RESULT_...

# (sysid, compid, pymavlink message) -> the typed message, or why it is dropped (counted)
Decoder = Callable[[int, int, Any], object]


class EncoderBase:
    """What a family's encoders use of the codec (``companion.link.codec.Codec`` provides both)."""

    mav: Any  # builds messages (``mav.<name>_encode``)

    def _pack(self, msg: Any) -> bytes:
        """``msg`` as one frame: numbered, signed when the link is."""
        raise NotImplementedError


def finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


def lat_lon_ok(lat_deg: float, lon_deg: float) -> bool:
    return -90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0


def field_text(field: str | bytes) -> str:
    """A char[] field as text: up to its first NUL, non-ASCII replaced."""
    text = field if isinstance(field, str) else bytes(field).split(b"\0")[0].decode("ascii", "replace")
    return text.split("\0")[0]
