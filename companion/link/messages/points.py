"""A horizontal point as COMMAND_INT's x/y carry it (DO_ORBIT's centre, the team bus mission's target).

In a global frame (``GLOBAL_FRAMES``) x/y are latitude/longitude in degE7; in
``MAV_FRAME_LOCAL_NED`` north/east in m*1e4 (MAVLink's COMMAND_INT scaling for local frames);
x = y = INT32_MAX: no point given.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.link.messages.base import M, finite, lat_lon_ok

MAV_FRAME_LOCAL_NED = M.MAV_FRAME_LOCAL_NED  # 1
MAV_FRAME_GLOBAL = M.MAV_FRAME_GLOBAL  # 0
GLOBAL_FRAMES = frozenset((
    M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
))
INT32_MAX = 0x7FFFFFFF  # COMMAND_INT x = y = INT32_MAX: no position given (DO_ORBIT: keep the centre)
DEG_E7 = 1e7  # COMMAND_INT x/y in a global frame: degrees * 1e7
LOCAL_E4 = 1e4  # COMMAND_INT x/y in a local frame: metres * 1e4


@dataclass(frozen=True)
class LatLon:
    """A horizontal point given as latitude/longitude [deg]."""

    lat_deg: float
    lon_deg: float


@dataclass(frozen=True)
class NorthEast:
    """A horizontal point in the local NED frame [m]."""

    north_m: float
    east_m: float


def xy_location(frame: int, x: int, y: int) -> LatLon | NorthEast | None:
    """A COMMAND_INT's x/y in ``frame``: lat/lon (global frames), north/east (MAV_FRAME_LOCAL_NED),
    None (x = y = INT32_MAX); ``ValueError`` saying why for anything else."""
    if x == INT32_MAX and y == INT32_MAX:
        return None
    if frame in GLOBAL_FRAMES:
        lat, lon = x / DEG_E7, y / DEG_E7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ValueError(f"latitude/longitude {lat:.7f}, {lon:.7f} out of range")
        return LatLon(lat, lon)
    if frame == MAV_FRAME_LOCAL_NED:
        return NorthEast(x / LOCAL_E4, y / LOCAL_E4)
    raise ValueError(f"frame {frame} not supported (a global frame, or MAV_FRAME_LOCAL_NED)")


def xy_of(point: LatLon | NorthEast) -> tuple[int, int, int]:
    """(frame, x, y) of a COMMAND_INT for ``point`` (inverse of :func:`xy_location`); ``ValueError``
    for one out of range."""
    if isinstance(point, LatLon):
        if not lat_lon_ok(point.lat_deg, point.lon_deg):
            raise ValueError(f"latitude/longitude {point.lat_deg}, {point.lon_deg} out of range")
        return MAV_FRAME_GLOBAL, round(point.lat_deg * DEG_E7), round(point.lon_deg * DEG_E7)
    if not finite(point.north_m, point.east_m):
        raise ValueError(f"north/east {point.north_m}, {point.east_m} not finite")
    x, y = round(point.north_m * LOCAL_E4), round(point.east_m * LOCAL_E4)
    if max(abs(x), abs(y)) >= INT32_MAX:
        raise ValueError(f"north/east {point.north_m}, {point.east_m}: beyond COMMAND_INT's +-{INT32_MAX / LOCAL_E4:.0f} m")
    return MAV_FRAME_LOCAL_NED, x, y
