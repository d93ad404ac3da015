"""Positions and setpoints: LOCAL_POSITION_NED, SET_POSITION_TARGET_LOCAL_NED (and its type masks),
GLOBAL_POSITION_INT, GPS_GLOBAL_ORIGIN, HOME_POSITION, FOLLOW_TARGET, and a simulator's ground truth
(HIL_STATE_QUATERNION, SIM_STATE, SIMSTATE).

A LOCAL_POSITION_NED that is not finite, or beyond ``MAX_LOCAL_POSITION_M`` / ``MAX_LOCAL_SPEED_M_S``,
is dropped and counted (``non_finite``, ``position_out_of_range``).

Moving target: FOLLOW_TARGET (``FollowTarget``: position, velocity and
acceleration each only when its ``est_capabilities`` bit is set) or
GLOBAL_POSITION_INT (``GlobalPosition``) from the followed sysid; a
latitude/longitude out of range or a non-finite value it claims is dropped
and counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.link.messages.base import Decoder, EncoderBase, finite, lat_lon_ok
from companion.link.messages.points import DEG_E7, MAV_FRAME_LOCAL_NED

# SET_POSITION_TARGET_LOCAL_NED type_mask: a set bit means IGNORE that field.
IGNORE_X, IGNORE_Y, IGNORE_Z = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
FORCE_SETPOINT = 512
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048
IGNORE_VELOCITY = IGNORE_VX | IGNORE_VY | IGNORE_VZ
IGNORE_ACCEL = IGNORE_AX | IGNORE_AY | IGNORE_AZ
TYPE_MASK_POSITION = IGNORE_VELOCITY | IGNORE_ACCEL | IGNORE_YAW | IGNORE_YAW_RATE  # 0x0DF8
TYPE_MASK_POSITION_VELOCITY = IGNORE_ACCEL | IGNORE_YAW | IGNORE_YAW_RATE  # 0x0DC0
# Position + velocity + acceleration (yaw and yaw rate ignored): both PX4 and ArduCopter use the
# velocity and acceleration as feed-forward to their own position loops.
TYPE_MASK_POSITION_VELOCITY_ACCEL = IGNORE_YAW | IGNORE_YAW_RATE  # 0x0C00

# FOLLOW_TARGET.est_capabilities
FOLLOW_HAS_POSITION, FOLLOW_HAS_VELOCITY, FOLLOW_HAS_ACCELERATION = 1, 2, 4

# LOCAL_POSITION_NED beyond these is garbage, not a vehicle: dropped and counted.  (1000 km from
# the local origin, where float32 still resolves 6 cm; 1000 m/s.)  A 1e20 m position reached
# the controller before, and a setpoint 1e20 m away the vehicle.
MAX_LOCAL_POSITION_M = 1e6
MAX_LOCAL_SPEED_M_S = 1e3
MAX_TARGET_ACCEL_M_S2 = 1e3  # FOLLOW_TARGET's acceleration beyond this is garbage too (100 g)


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED: the vehicle's position and velocity in its local NED frame."""

    sysid: int
    time_boot_ms: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float


@dataclass(frozen=True)
class PositionTarget:
    """SET_POSITION_TARGET_LOCAL_NED as received (fields ignored per type_mask are still carried)."""

    sysid: int
    target_system: int
    time_boot_ms: int
    frame: int
    type_mask: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    an_m_s2: float = 0.0
    ae_m_s2: float = 0.0
    ad_m_s2: float = 0.0


@dataclass(frozen=True)
class GpsOrigin:
    """GPS_GLOBAL_ORIGIN: the geodetic point the vehicle's local NED frame is anchored at."""

    sysid: int
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT: the autopilot's own (EKF) geodetic position estimate."""

    sysid: int
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    relative_alt_m: float  # above home
    vn_m_s: float
    ve_m_s: float


@dataclass(frozen=True)
class FollowTarget:
    """FOLLOW_TARGET: a moving target's fix.  Each part is None unless ``est_capabilities`` claims it."""

    sysid: int
    compid: int
    timestamp_ms: int
    est_capabilities: int
    lat_deg: float | None
    lon_deg: float | None
    alt_m: float | None  # None also when not finite (the team flies its own altitude)
    vel_ned_m_s: tuple[float, float, float] | None
    acc_ned_m_s2: tuple[float, float, float] | None


@dataclass(frozen=True)
class TrueState:
    """A simulator's ground truth, not the estimate: SIM_STATE (ArduPilot SITL: position, altitude and
    velocity; no timestamp: ``time_usec`` is None), SIMSTATE (ArduPilot SITL, ardupilotmega dialect:
    the position alone, it has no altitude) or HIL_STATE_QUATERNION (PX4 SIH's display link).
    A part the message does not give (or gives non-finite) is None."""

    sysid: int
    time_usec: int | None
    lat_deg: float
    lon_deg: float
    vn_m_s: float | None = None
    ve_m_s: float | None = None
    alt_m: float | None = None  # altitude AMSL [m]


def _local_position(src: int, comp: int, m) -> LocalPosition | str:
    if not finite(m.x, m.y, m.z, m.vx, m.vy, m.vz):
        return "non_finite"
    if max(abs(m.x), abs(m.y), abs(m.z)) > MAX_LOCAL_POSITION_M or max(abs(m.vx), abs(m.vy), abs(m.vz)) > MAX_LOCAL_SPEED_M_S:
        return "position_out_of_range"
    return LocalPosition(src, m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz)


def _position_target(src: int, comp: int, m) -> PositionTarget:
    return PositionTarget(
        src, m.target_system, m.time_boot_ms, m.coordinate_frame, m.type_mask,
        m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz,
    )


def _global_position(src: int, comp: int, m) -> GlobalPosition | str:
    if not lat_lon_ok(m.lat / DEG_E7, m.lon / DEG_E7):
        return "global_position_out_of_range"
    return GlobalPosition(src, m.time_boot_ms, m.lat / DEG_E7, m.lon / DEG_E7, m.relative_alt / 1000.0, m.vx / 100.0, m.vy / 100.0)


def _follow_target(src: int, comp: int, m) -> FollowTarget | str:
    caps = m.est_capabilities
    lat = lon = alt = vel = acc = None
    if caps & FOLLOW_HAS_POSITION:
        lat, lon = m.lat / DEG_E7, m.lon / DEG_E7
        if not lat_lon_ok(lat, lon):
            return "follow_target_out_of_range"
        alt = m.alt if math.isfinite(m.alt) else None
    for bit, values, limit in ((FOLLOW_HAS_VELOCITY, m.vel, MAX_LOCAL_SPEED_M_S), (FOLLOW_HAS_ACCELERATION, m.acc, MAX_TARGET_ACCEL_M_S2)):
        if caps & bit:
            if not finite(*values):
                return "non_finite"
            if max(map(abs, values)) > limit:
                return "follow_target_out_of_range"
    if caps & FOLLOW_HAS_VELOCITY:
        vel = tuple(m.vel)
    if caps & FOLLOW_HAS_ACCELERATION:
        acc = tuple(m.acc)
    return FollowTarget(src, comp, m.timestamp, caps, lat, lon, alt, vel, acc)


def _sim_state(src: int, comp: int, m) -> TrueState | str:
    """SIM_STATE.  ArduPilot fills the int32 extensions ``lat_int``/``lon_int`` (degE7, as SIMSTATE's
    ``lat``/``lng``) and, against the spec's degrees, puts degE7 in the float ``lat``/``lon`` too (which
    float32 resolves to ~0.4 m only): the extensions when either is set, else the floats (degE7 when beyond
    a latitude/longitude's range).  ``alt`` is metres AMSL; ``vn``/``ve`` m/s."""
    if getattr(m, "lat_int", 0) or getattr(m, "lon_int", 0):
        lat, lon = m.lat_int / DEG_E7, m.lon_int / DEG_E7
    else:
        if not finite(m.lat, m.lon):
            return "non_finite"
        lat, lon = (m.lat / DEG_E7, m.lon / DEG_E7) if abs(m.lat) > 90.0 or abs(m.lon) > 180.0 else (m.lat, m.lon)
    if not lat_lon_ok(lat, lon):
        return "true_state_out_of_range"

    def opt(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    return TrueState(src, None, lat, lon, opt(m.vn), opt(m.ve), opt(m.alt))


def _gps_global_origin(src: int, comp: int, m) -> GpsOrigin | str:
    lat, lon = m.latitude / 1e7, m.longitude / 1e7
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        return "origin_out_of_range"
    return GpsOrigin(src, lat, lon, m.altitude / 1000.0)


DECODERS: dict[str, Decoder] = {
    "LOCAL_POSITION_NED": _local_position,
    "SET_POSITION_TARGET_LOCAL_NED": _position_target,
    "GLOBAL_POSITION_INT": _global_position,
    "FOLLOW_TARGET": _follow_target,
    "HIL_STATE_QUATERNION": lambda src, comp, m: TrueState(src, m.time_usec, m.lat / 1e7, m.lon / 1e7, m.vx / 100.0, m.vy / 100.0,
                                                           m.alt / 1000.0),
    "SIM_STATE": _sim_state,
    "SIMSTATE": lambda src, comp, m: TrueState(src, None, m.lat / 1e7, m.lng / 1e7),  # it has no altitude
    "GPS_GLOBAL_ORIGIN": _gps_global_origin,
}


class PositionEncoders(EncoderBase):
    def local_position(self, time_boot_ms: int, north_m: float, east_m: float, down_m: float, vn_m_s: float, ve_m_s: float, vd_m_s: float) -> bytes:
        return self._pack(self.mav.local_position_ned_encode(time_boot_ms & 0xFFFFFFFF, north_m, east_m, down_m, vn_m_s, ve_m_s, vd_m_s))

    def position_target(
        self, time_boot_ms: int, target_system: int, target_component: int,
        north_m: float, east_m: float, down_m: float,
        vn_m_s: float = 0.0, ve_m_s: float = 0.0, vd_m_s: float = 0.0,
        type_mask: int = TYPE_MASK_POSITION,
        an_m_s2: float = 0.0, ae_m_s2: float = 0.0, ad_m_s2: float = 0.0,
    ) -> bytes:
        return self._pack(
            self.mav.set_position_target_local_ned_encode(
                time_boot_ms & 0xFFFFFFFF, target_system, target_component, MAV_FRAME_LOCAL_NED, type_mask,
                north_m, east_m, down_m, vn_m_s, ve_m_s, vd_m_s, an_m_s2, ae_m_s2, ad_m_s2, 0.0, 0.0,
            )
        )

    def global_position(self, time_boot_ms: int, lat_deg: float, lon_deg: float, alt_m: float, relative_alt_m: float,
                        vn_m_s: float, ve_m_s: float, vd_m_s: float, heading_deg: float | None = None) -> bytes:
        """GLOBAL_POSITION_INT (velocities in cm/s, clamped to int16; heading unknown: None)."""
        def cm_s(v: float) -> int:
            return max(-32767, min(32767, round(v * 100.0)))

        hdg = 65535 if heading_deg is None else round(heading_deg % 360.0 * 100.0) % 36000
        return self._pack(self.mav.global_position_int_encode(
            time_boot_ms & 0xFFFFFFFF, round(lat_deg * DEG_E7), round(lon_deg * DEG_E7), round(alt_m * 1000.0),
            round(relative_alt_m * 1000.0), cm_s(vn_m_s), cm_s(ve_m_s), cm_s(vd_m_s), hdg,
        ))

    def follow_target(self, timestamp_ms: int, lat_deg: float, lon_deg: float, alt_m: float,
                      vel_ned_m_s: tuple[float, float, float] | None = None,
                      acc_ned_m_s2: tuple[float, float, float] | None = None) -> bytes:
        """FOLLOW_TARGET with a position, and a velocity/acceleration when given (``est_capabilities`` says which)."""
        caps = FOLLOW_HAS_POSITION | (FOLLOW_HAS_VELOCITY if vel_ned_m_s is not None else 0) \
            | (FOLLOW_HAS_ACCELERATION if acc_ned_m_s2 is not None else 0)
        return self._pack(self.mav.follow_target_encode(
            timestamp_ms, caps, round(lat_deg * DEG_E7), round(lon_deg * DEG_E7), alt_m,
            list(vel_ned_m_s or (0.0, 0.0, 0.0)), list(acc_ned_m_s2 or (0.0, 0.0, 0.0)),
            [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0,
        ))

    def home_position(self, lat_e7: int, lon_e7: int, alt_mm: int, north_m: float, east_m: float, down_m: float) -> bytes:
        return self._pack(
            self.mav.home_position_encode(lat_e7, lon_e7, alt_mm, north_m, east_m, down_m, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        )

    def gps_global_origin(self, lat_deg: float, lon_deg: float, alt_m: float, time_usec: int = 0) -> bytes:
        return self._pack(self.mav.gps_global_origin_encode(round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000), time_usec))
