"""Parameters: PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET, PARAM_VALUE, PARAM_ERROR.

The companion's parameters (``MISSION_PARAMS``; every answer a PARAM_VALUE, every refusal a
PARAM_ERROR with a ``MAV_PARAM_ERROR_*`` and a STATUSTEXT saying why):

* ``ENC_RADIUS`` REAL32 [m], the circle's radius (> 0);
* ``ENC_RATE`` REAL32 [rad/s], signed: positive is clockwise seen from above
  (the polar angle ``atan2(east, north)`` grows);
* ``ENC_FOLLOW`` INT32, the sysid whose FOLLOW_TARGET / GLOBAL_POSITION_INT
  the team circles (0: the fixed target);
* ``ENC_MIS_SEQ`` INT32, read-only: the mission's sequence number.

Integer parameters travel as the float of their value (the "C cast" of
ArduPilot, exact below 2^24).  A received integer parameter whose float is
not integral (a subnormal or NaN pattern) is read bytewise (PX4's encoding):
``ParamSet.value``/``ParamValue.value`` are the number meant either way.  A
REAL32 value that is not finite is dropped and counted (``non_finite``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from companion.link.messages.base import Decoder, EncoderBase, M, field_text

MAV_PARAM_TYPE_REAL32 = M.MAV_PARAM_TYPE_REAL32  # 9
MAV_PARAM_TYPE_INT32 = M.MAV_PARAM_TYPE_INT32  # 6


@dataclass(frozen=True)
class ParamSpec:
    name: str
    param_type: int
    read_only: bool = False


PARAM_ENC_RADIUS, PARAM_ENC_RATE, PARAM_ENC_FOLLOW, PARAM_ENC_MIS_SEQ = "ENC_RADIUS", "ENC_RATE", "ENC_FOLLOW", "ENC_MIS_SEQ"
# The companion's parameters, in their param_index order.
MISSION_PARAMS = (
    ParamSpec(PARAM_ENC_RADIUS, MAV_PARAM_TYPE_REAL32),
    ParamSpec(PARAM_ENC_RATE, MAV_PARAM_TYPE_REAL32),
    ParamSpec(PARAM_ENC_FOLLOW, MAV_PARAM_TYPE_INT32),
    ParamSpec(PARAM_ENC_MIS_SEQ, MAV_PARAM_TYPE_INT32, read_only=True),
)
# Integer parameter types and their bytes when a float carries them bytewise (PX4).
_PARAM_INT_FORMATS = {
    M.MAV_PARAM_TYPE_UINT8: "<B", M.MAV_PARAM_TYPE_INT8: "<b", M.MAV_PARAM_TYPE_UINT16: "<H",
    M.MAV_PARAM_TYPE_INT16: "<h", M.MAV_PARAM_TYPE_UINT32: "<I", M.MAV_PARAM_TYPE_INT32: "<i",
}


@dataclass(frozen=True)
class ParamRequestList:
    sysid: int
    compid: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class ParamRequestRead:
    """PARAM_REQUEST_READ: by ``param_index``, or by ``param_id`` when the index is -1."""

    sysid: int
    compid: int
    target_system: int
    target_component: int
    param_id: str
    param_index: int


@dataclass(frozen=True)
class ParamSet:
    """PARAM_SET; ``value`` is the number meant (integer types: C cast or bytewise, module docstring)."""

    sysid: int
    compid: int
    target_system: int
    target_component: int
    param_id: str
    value: float
    param_type: int


@dataclass(frozen=True)
class ParamValue:
    sysid: int
    compid: int
    param_id: str
    value: float
    param_type: int
    param_count: int
    param_index: int


@dataclass(frozen=True)
class ParamError:
    """PARAM_ERROR: a parameter request refused (``error``: a MAV_PARAM_ERROR_*)."""

    sysid: int
    compid: int
    target_system: int
    target_component: int
    param_id: str
    param_index: int
    error: int


def _param_number(value: float, param_type: int) -> float | None:
    """The number a PARAM_SET/PARAM_VALUE float carries (module docstring); None: not a number."""
    fmt = _PARAM_INT_FORMATS.get(param_type)
    if fmt is None:
        return value if math.isfinite(value) else None
    if math.isfinite(value) and float(value).is_integer():
        return float(value)  # C cast
    raw = struct.pack("<f", value)  # bytewise: the integer's bytes in the float's place
    return float(struct.unpack_from(fmt, raw)[0])


def _param_id(name: str) -> bytes:
    raw = name.encode("ascii")
    if len(raw) > 16:
        raise ValueError(f"parameter id {name!r}: at most 16 characters")
    return raw


def _param_set(src: int, comp: int, m) -> ParamSet | str:
    value = _param_number(m.param_value, m.param_type)
    if value is None:
        return "non_finite"
    return ParamSet(src, comp, m.target_system, m.target_component, field_text(m.param_id), value, m.param_type)


def _param_value(src: int, comp: int, m) -> ParamValue | str:
    value = _param_number(m.param_value, m.param_type)
    if value is None:
        return "non_finite"
    return ParamValue(src, comp, field_text(m.param_id), value, m.param_type, m.param_count, m.param_index)


DECODERS: dict[str, Decoder] = {
    "PARAM_SET": _param_set,
    "PARAM_VALUE": _param_value,
    "PARAM_REQUEST_READ": lambda src, comp, m: ParamRequestRead(
        src, comp, m.target_system, m.target_component, field_text(m.param_id), m.param_index),
    "PARAM_REQUEST_LIST": lambda src, comp, m: ParamRequestList(src, comp, m.target_system, m.target_component),
    "PARAM_ERROR": lambda src, comp, m: ParamError(
        src, comp, m.target_system, m.target_component, field_text(m.param_id), m.param_index, m.error),
}


class ParamEncoders(EncoderBase):
    def param_request_list(self, target_system: int, target_component: int) -> bytes:
        return self._pack(self.mav.param_request_list_encode(target_system, target_component))

    def param_request_read(self, target_system: int, target_component: int, param_id: str = "", param_index: int = -1) -> bytes:
        return self._pack(self.mav.param_request_read_encode(target_system, target_component, _param_id(param_id), param_index))

    def param_set(self, target_system: int, target_component: int, param_id: str, value: float, param_type: int) -> bytes:
        return self._pack(self.mav.param_set_encode(target_system, target_component, _param_id(param_id), float(value), param_type))

    def param_value(self, param_id: str, value: float, param_type: int, param_count: int, param_index: int) -> bytes:
        """PARAM_VALUE; an integer type's value goes as the float of the integer (C cast, module docstring)."""
        return self._pack(self.mav.param_value_encode(_param_id(param_id), float(value), param_type, param_count, param_index))

    def param_error(self, target_system: int, target_component: int, param_id: str, param_index: int, error: int) -> bytes:
        return self._pack(self.mav.param_error_encode(target_system, target_component, _param_id(param_id), param_index, error))
