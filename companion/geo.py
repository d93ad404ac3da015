"""Latitude/longitude <-> local NED, the way each autopilot does it.  Pure.

A vehicle's LOCAL_POSITION_NED is its autopilot's projection of its GPS
position about its EKF origin (GPS_GLOBAL_ORIGIN).  To put a target given as
latitude/longitude into that frame the daemon uses *the same projection*:
then the vehicle is at the target's local coordinates exactly when its GPS
reads the target's latitude/longitude, whatever the projection's own error
against the true geometry.  The autopilots differ:

* PX4 (``MapProjection::project``): azimuthal equidistant on a sphere of
  radius 6,371,000 m.
* ArduPilot (``Location::get_distance_NE``): equirectangular on a sphere of
  6,378,100 m (LOCATION_SCALING_FACTOR), longitude scaled by the cosine of
  the *mean* latitude of the two points.

What remains:

* GPS_GLOBAL_ORIGIN carries 1e-7 degree (about 1.1 cm): each vehicle's copy
  of the target is off by up to ~1 cm.
* Each projection's scale differs from the true (WGS-84) one by up to ~0.3 %
  (a sphere for an ellipsoid), so an orbit of 2 m radius is up to ~6 mm off in
  true metres; and azimuths away from the origin turn by well under 1e-3 rad
  within a few km.  Both are far below the formation's tolerances.
* Vehicles whose origins lie far apart (tens of km) are no longer on one
  tangent plane; the angles they share stay consistent to the projections'
  azimuth error, fine for a team within a few km.

``to_ned``/``from_ned`` (WGS-84 radii of curvature at the origin) are the
generic local frame for scenarios and judging; ``PROJECTIONS`` holds the
autopilots' own.  Altitude is carried through unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Callable

from companion.bounds import Range

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3
PX4_EARTH_RADIUS_M = 6371000.0  # CONSTANTS_RADIUS_OF_EARTH
ARDUPILOT_LOCATION_SCALING_FACTOR = 0.011131884502145034  # metres per 1e-7 degree (RADIUS_OF_EARTH 6378100 m)


def _wrap_deg(d: float) -> float:
    """Into [-180, 180]; exact for what is already there."""
    return d if -180.0 <= d <= 180.0 else (d + 180.0) % 360.0 - 180.0


def radii_m(lat_deg: float) -> tuple[float, float]:
    """(meridian radius, prime-vertical radius) at ``lat_deg``."""
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - WGS84_E2 * s * s)
    return WGS84_A_M * (1.0 - WGS84_E2) / w**3, WGS84_A_M / w


def to_ned(origin_lat_deg: float, origin_lon_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(north_m, east_m) of a point relative to an origin: the generic frame (WGS-84 radii at the origin)."""
    rm, rn = radii_m(origin_lat_deg)
    return math.radians(lat_deg - origin_lat_deg) * rm, math.radians(_wrap_deg(lon_deg - origin_lon_deg)) * rn * math.cos(math.radians(origin_lat_deg))


def from_ned(origin_lat_deg: float, origin_lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """(lat_deg, lon_deg) of a point ``north_m``/``east_m`` from an origin (inverse of :func:`to_ned`)."""
    rm, rn = radii_m(origin_lat_deg)
    return (origin_lat_deg + math.degrees(north_m / rm),
            _wrap_deg(origin_lon_deg + math.degrees(east_m / (rn * math.cos(math.radians(origin_lat_deg))))))


def px4_project(origin_lat_deg: float, origin_lon_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """PX4's MapProjection::project: azimuthal equidistant, spherical earth."""
    lat0, lat = math.radians(origin_lat_deg), math.radians(lat_deg)
    dlon = math.radians(_wrap_deg(lon_deg - origin_lon_deg))
    s0, c0, s, c, cd = math.sin(lat0), math.cos(lat0), math.sin(lat), math.cos(lat), math.cos(dlon)
    arg = max(-1.0, min(1.0, s0 * s + c0 * c * cd))
    ang = math.acos(arg)
    k = ang / math.sin(ang) if ang > 0 else 1.0
    return k * (c0 * s - s0 * c * cd) * PX4_EARTH_RADIUS_M, k * c * math.sin(dlon) * PX4_EARTH_RADIUS_M


def px4_reproject(origin_lat_deg: float, origin_lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """PX4's MapProjection::reproject (inverse of :func:`px4_project`)."""
    lat0 = math.radians(origin_lat_deg)
    x, y = north_m / PX4_EARTH_RADIUS_M, east_m / PX4_EARTH_RADIUS_M
    ang = math.hypot(x, y)
    if ang == 0:
        return origin_lat_deg, origin_lon_deg
    sa, ca = math.sin(ang), math.cos(ang)
    lat = math.asin(ca * math.sin(lat0) + x * sa * math.cos(lat0) / ang)
    lon = math.radians(origin_lon_deg) + math.atan2(y * sa, ang * math.cos(lat0) * ca - x * math.sin(lat0) * sa)
    return math.degrees(lat), _wrap_deg(math.degrees(lon))


def ardupilot_project(origin_lat_deg: float, origin_lon_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """ArduPilot's Location::get_distance_NE: equirectangular, longitude scaled at the mean latitude."""
    m_per_deg = ARDUPILOT_LOCATION_SCALING_FACTOR * 1e7
    scale = max(math.cos(math.radians((origin_lat_deg + lat_deg) / 2.0)), 0.01)
    return (lat_deg - origin_lat_deg) * m_per_deg, _wrap_deg(lon_deg - origin_lon_deg) * m_per_deg * scale


def ardupilot_reproject(origin_lat_deg: float, origin_lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """The point whose :func:`ardupilot_project` is (north_m, east_m)."""
    m_per_deg = ARDUPILOT_LOCATION_SCALING_FACTOR * 1e7
    lat = origin_lat_deg + north_m / m_per_deg
    scale = max(math.cos(math.radians((origin_lat_deg + lat) / 2.0)), 0.01)
    return lat, _wrap_deg(origin_lon_deg + east_m / (m_per_deg * scale))


@dataclass(frozen=True)
class Projection:
    name: str
    forward: Callable[[float, float, float, float], tuple[float, float]]  # (origin lat, lon, lat, lon) -> (north_m, east_m)
    inverse: Callable[[float, float, float, float], tuple[float, float]]  # (origin lat, lon, north_m, east_m) -> (lat, lon)


PROJECTIONS = {
    "generic": Projection("generic", to_ned, from_ned),
    "px4": Projection("px4", px4_project, px4_reproject),
    "ardupilot": Projection("ardupilot", ardupilot_project, ardupilot_reproject),
}


@dataclass(frozen=True)
class GeoPoint:
    """A geodetic point, e.g. the EKF origin of a local frame (default: PX4 SITL's home)."""

    lat_deg: Annotated[float, Range(ge=-90.0, le=90.0)] = 47.397742
    lon_deg: Annotated[float, Range(ge=-180.0, le=180.0)] = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"{self.lat_deg}, {self.lon_deg}: expected latitude in [-90, 90] and longitude in [-180, 180] degrees")

    def offset(self, north_m: float, east_m: float, projection: str = "generic") -> "GeoPoint":
        """The point ``north_m``/``east_m`` from this one (same altitude), in ``projection``."""
        return GeoPoint(*PROJECTIONS[projection].inverse(self.lat_deg, self.lon_deg, north_m, east_m), self.alt_m)

    def ned_of(self, other: "GeoPoint", projection: str = "generic") -> tuple[float, float]:
        """(north_m, east_m) of ``other`` in the local frame anchored here, in ``projection``."""
        return PROJECTIONS[projection].forward(self.lat_deg, self.lon_deg, other.lat_deg, other.lon_deg)
