"""Latitude/longitude <-> a local NED frame, flat-earth.  Pure.

Used to put a target given as latitude/longitude into each vehicle's own
local frame, whose origin is the vehicle's EKF origin (GPS_GLOBAL_ORIGIN).

The conversion is the local tangent-plane approximation with the WGS-84
meridian and prime-vertical radii of curvature at the origin's latitude.
Its error grows with the square of the distance ``d`` from the origin: the
neglected curvature terms are of order ``d**2 / R`` in position (R ~ 6.4e6 m),
so about 0.16 mm at 100 m, 16 mm at 1 km and 1.6 m at 10 km.  For a team
whose EKF origins and target are within 1 km of each other, each vehicle's
copy of the target is off by at most ~2 cm, and the angles the vehicles share
(measured from north in frames whose north axes differ by the meridian
convergence, ~1.5e-4 rad per km of east-west separation at 47 deg) agree to
well under the formation's tolerance.  Beyond ~5 km use a proper geodetic
library.  Altitude is carried through unchanged (down = origin alt - alt).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


def radii_m(lat_deg: float) -> tuple[float, float]:
    """(meridian radius, prime-vertical radius) at ``lat_deg``."""
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - WGS84_E2 * s * s)
    return WGS84_A_M * (1.0 - WGS84_E2) / w**3, WGS84_A_M / w


def to_ned(origin_lat_deg: float, origin_lon_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(north_m, east_m) of a point relative to an origin."""
    rm, rn = radii_m(origin_lat_deg)
    dlon = (lon_deg - origin_lon_deg + 180.0) % 360.0 - 180.0
    return math.radians(lat_deg - origin_lat_deg) * rm, math.radians(dlon) * rn * math.cos(math.radians(origin_lat_deg))


def from_ned(origin_lat_deg: float, origin_lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """(lat_deg, lon_deg) of a point ``north_m``/``east_m`` from an origin (inverse of :func:`to_ned`)."""
    rm, rn = radii_m(origin_lat_deg)
    return (origin_lat_deg + math.degrees(north_m / rm),
            origin_lon_deg + math.degrees(east_m / (rn * math.cos(math.radians(origin_lat_deg)))))


@dataclass(frozen=True)
class GeoPoint:
    """A geodetic point, e.g. the EKF origin of a local frame (default: PX4 SITL's home)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        if not (-90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"{self.lat_deg}, {self.lon_deg}: expected latitude in [-90, 90] and longitude in [-180, 180] degrees")

    def offset(self, north_m: float, east_m: float) -> "GeoPoint":
        """The point ``north_m``/``east_m`` from this one (same altitude)."""
        return GeoPoint(*from_ned(self.lat_deg, self.lon_deg, north_m, east_m), self.alt_m)

    def ned_of(self, other: "GeoPoint") -> tuple[float, float]:
        """(north_m, east_m) of ``other`` in the local frame anchored here."""
        return to_ned(self.lat_deg, self.lon_deg, other.lat_deg, other.lon_deg)
