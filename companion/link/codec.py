"""MAVLink 2 <-> typed values.  Pure: bytes in, dataclasses out, and back.

This is the one place for the wire format: message choice, type masks,
mode numbers, the team-bus message.  It wraps pymavlink's generated
``common`` dialect as a codec only (no ``mavutil`` connections).

Parsing is per datagram: a frame cut short at the end of a datagram is
counted (``truncated``) and dropped, never glued to the next datagram.
Every rejection is counted by reason in ``Codec.rx_errors``.

Signing (MAVLink 2 message signing)
-----------------------------------
A codec given a 32-byte key signs every frame it sends (link id
``link_id``, timestamp from the wall clock in 10 us units since
2015-01-01, strictly increasing) and accepts only frames signed with the
same key.  Rejections, counted by reason:

* ``unsigned``: no signature (MAVLink 1 frames included);
* ``bad_signature``: signed, but not with our key (or altered);
* ``replay``: a valid signature whose timestamp is not newer than the last
  one accepted on that (sysid, compid, link id) stream, or a stream we have
  not heard yet whose first timestamp is more than ``NEW_STREAM_MAX_AGE_S``
  older than our clock (frames recorded earlier and sent again).

The signature is checked before the timestamp is believed, so a forged
frame with a far-future timestamp cannot lock a genuine sender out (as
pymavlink's own check would let it: it records the timestamp first).  The
wall clock (injectable as ``clock``) is the only clock the codec reads.

Team bus message
----------------
One DEBUG_VECT per control cycle, from (sysid, component 191):
``name`` = team name (<= 10 chars), ``time_usec`` = sender's control clock
(its vehicle's boot time) in microseconds, ``x`` = angle around the target
[rad], ``y`` = angular rate [rad/s], ``z`` = radius [m].  DEBUG_VECT is a
standard common-dialect message every router and GCS passes through, carries
all four values atomically and is addressed by name, so several teams can
share one network.

Live missions (GCS or script -> companion)
------------------------------------------
A ground station (``companion mission``: sysid 255, component 190) changes
the team's mission through component 191 of any one vehicle's sysid; that
daemon shares the update with its teammates (*Team bus mission* below).

Parameters (``MISSION_PARAMS``; PARAM_REQUEST_LIST, PARAM_REQUEST_READ,
PARAM_SET; every answer a PARAM_VALUE, every refusal a PARAM_ERROR with a
``MAV_PARAM_ERROR_*`` and a STATUSTEXT saying why):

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

Commands (COMMAND_ACK answers each; a refusal also gets a STATUSTEXT; an
acceptance may carry in ``result_param2`` the mission sequence number the
update became, 0: not said):

* ``MAV_CMD_DO_ORBIT`` (34): param1 radius [m] (NaN: keep; its sign is the
  direction, positive clockwise), param2 the speed along the circle [m/s]
  (NaN: keep), x/y the centre.  COMMAND_INT: in a global frame
  (``GLOBAL_FRAMES``) x/y are lat/lon in degE7, in ``MAV_FRAME_LOCAL_NED``
  north/east in m*1e4 (MAVLink's COMMAND_INT scaling for local frames);
  x = y = INT32_MAX keeps the centre.  COMMAND_LONG only without a centre
  (params 5, 6 NaN).  ``Command.location()`` reads x/y by these rules.
* ``MAV_CMD_DO_FOLLOW`` (32), COMMAND_LONG or COMMAND_INT: param1 the sysid
  to follow, 0 to stop following.

Moving target: FOLLOW_TARGET (``FollowTarget``: position, velocity and
acceleration each only when its ``est_capabilities`` bit is set) or
GLOBAL_POSITION_INT (``GlobalPosition``) from the followed sysid; a
latitude/longitude out of range or a non-finite value it claims is dropped
and counted.

Team bus mission
----------------
The newest mission, shared on the team bus (signed like every bus frame
when the bus is): one COMMAND_INT, ``command`` = ``MAV_CMD_USER_1`` (31010),
``target_system`` = ``target_component`` = 0, ``frame`` ``MAV_FRAME_GLOBAL``
(0, x/y = lat/lon degE7) or ``MAV_FRAME_LOCAL_NED`` (1, x/y = north/east
m*1e4), param1 = radius [m] (> 0), param2 = rate [rad/s] (signed),
param3 = the followed sysid (0: none), param4 = the mission sequence number
(float32: an integer in 0..2^24-1), ``current`` = the sysid that first
accepted the update (its origin: of two missions the newest
``(seq, origin)`` wins), ``autocontinue`` = 0, z = 0.  Decoded as
``TeamMission``; anything else in such a frame (a non-finite number, a
latitude/longitude out of range, a sequence number or sysid that is not an
integer in range, another frame, a radius <= 0, origin 0) is dropped and
counted (``mission_*``).
"""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import struct
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

M = mavlink  # constants: M.MAV_CMD_..., M.MAV_RESULT_...

# Identity of an onboard computer.
MAV_COMP_ID_ONBOARD_COMPUTER = M.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
MAV_COMP_ID_AUTOPILOT1 = M.MAV_COMP_ID_AUTOPILOT1  # 1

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
MAV_FRAME_LOCAL_NED = M.MAV_FRAME_LOCAL_NED  # 1

# Autopilots, from HEARTBEAT.autopilot.
MAV_AUTOPILOT_PX4 = M.MAV_AUTOPILOT_PX4  # 12
MAV_AUTOPILOT_ARDUPILOTMEGA = M.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
MAV_MODE_FLAG_SAFETY_ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED  # 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1

# PX4 packs its main mode in bits 16-23 of custom_mode and the sub mode in 24-31.
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
PX4_AUTO_READY, PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_RTL, PX4_AUTO_LAND = 1, 2, 3, 4, 5, 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


def px4_main_mode(custom_mode: int) -> int:
    return (custom_mode >> 16) & 0xFF


def px4_sub_mode(custom_mode: int) -> int:
    return (custom_mode >> 24) & 0xFF


def px4_mode_name(custom_mode: int) -> str:
    main, sub = px4_main_mode(custom_mode), px4_sub_mode(custom_mode)
    names = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
    if main == PX4_MAIN_AUTO:
        return "AUTO." + {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}.get(sub, str(sub))
    return names.get(main, f"main{main}")


# Live missions (module docstring).
GCS_SYSID = 255
MAV_COMP_ID_MISSIONPLANNER = M.MAV_COMP_ID_MISSIONPLANNER  # 190
MAV_CMD_DO_ORBIT = M.MAV_CMD_DO_ORBIT  # 34
MAV_CMD_DO_FOLLOW = M.MAV_CMD_DO_FOLLOW  # 32
TEAM_MISSION_COMMAND = M.MAV_CMD_USER_1  # 31010
MAV_FRAME_GLOBAL = M.MAV_FRAME_GLOBAL  # 0
GLOBAL_FRAMES = frozenset((
    M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
))
INT32_MAX = 0x7FFFFFFF  # COMMAND_INT x = y = INT32_MAX: no position given (DO_ORBIT: keep the centre)
DEG_E7 = 1e7  # COMMAND_INT x/y in a global frame: degrees * 1e7
LOCAL_E4 = 1e4  # COMMAND_INT x/y in a local frame: metres * 1e4
TEAM_MISSION_MAX_SEQ = 2**24 - 1  # a float32 param holds every integer up to here exactly
MAV_PARAM_TYPE_REAL32 = M.MAV_PARAM_TYPE_REAL32  # 9
MAV_PARAM_TYPE_INT32 = M.MAV_PARAM_TYPE_INT32  # 6
# FOLLOW_TARGET.est_capabilities
FOLLOW_HAS_POSITION, FOLLOW_HAS_VELOCITY, FOLLOW_HAS_ACCELERATION = 1, 2, 4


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


# ---------------------------------------------------------------------------
# Typed messages
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Heartbeat:
    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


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
class LatLon:
    """A horizontal point given as latitude/longitude [deg]."""

    lat_deg: float
    lon_deg: float


@dataclass(frozen=True)
class NorthEast:
    """A horizontal point in the local NED frame [m]."""

    north_m: float
    east_m: float


@dataclass(frozen=True)
class Command:
    """COMMAND_LONG, or COMMAND_INT.

    For COMMAND_INT ``frame`` and the raw ``x``/``y`` are set (None for COMMAND_LONG), and
    params 5-6 are x/y divided by 1e7 whatever the frame (degrees in a global frame; for a
    local frame use :meth:`location`, which reads the frame).
    """

    sysid: int
    compid: int
    target_system: int
    target_component: int
    command: int
    params: tuple[float, float, float, float, float, float, float]
    confirmation: int = 0
    frame: int | None = None
    x: int | None = None
    y: int | None = None

    def location(self) -> LatLon | NorthEast | None:
        """The point x/y (params 5-6) give, by the rules in the module docstring; None: none given
        (COMMAND_INT x = y = INT32_MAX, COMMAND_LONG NaN, NaN).  ``ValueError`` (its message the
        reason, for a refusal) for one that cannot be read: another frame, out of range, or a
        COMMAND_LONG with a position (float32 degrees: metres of error)."""
        if self.frame is None:
            if math.isnan(self.params[4]) and math.isnan(self.params[5]):
                return None
            raise ValueError("a position needs COMMAND_INT (COMMAND_LONG: params 5 and 6 NaN)")
        assert self.x is not None and self.y is not None  # a COMMAND_INT's frame, x and y come together (Codec.decode)
        return xy_location(self.frame, self.x, self.y)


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


@dataclass(frozen=True)
class CommandAck:
    sysid: int
    compid: int
    command: int
    result: int
    target_system: int
    target_component: int
    result_param2: int = 0  # live missions: the mission sequence number an accepted update became (0: not said)


@dataclass(frozen=True)
class TeamShare:
    """One teammate's share on the team bus (DEBUG_VECT, see module docstring)."""

    sysid: int
    team: str
    time_usec: int
    angle_rad: float
    rate_rad_s: float
    radius_m: float


@dataclass(frozen=True)
class GpsOrigin:
    """GPS_GLOBAL_ORIGIN: the geodetic point the vehicle's local NED frame is anchored at."""

    sysid: int
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class StatusText:
    """STATUSTEXT; a text longer than 50 characters comes in chunks with the same non-zero ``id``
    (``chunk_seq`` 0, 1, ...; the last one shorter than 50: ``Codec.statustexts``)."""

    sysid: int
    compid: int
    severity: int
    text: str
    id: int = 0
    chunk_seq: int = 0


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


@dataclass(frozen=True)
class TeamMission:
    """The team's mission as a teammate shares it (module docstring, *Team bus mission*)."""

    sysid: int  # who sent this frame
    seq: int
    origin_sysid: int  # who first accepted the update
    radius_m: float
    rate_rad_s: float
    follow_sysid: int  # 0: the fixed target
    target: LatLon | NorthEast

    @property
    def geodetic(self) -> bool:
        return isinstance(self.target, LatLon)

    @property
    def key(self) -> tuple[int, int]:
        """Of two missions the one with the greater key is the newer."""
        return self.seq, self.origin_sysid


@dataclass(frozen=True)
class TrueState:
    """A simulator's ground truth, not the estimate: SIMSTATE (ArduPilot SITL; ardupilotmega dialect,
    no timestamp: ``time_usec`` is None) or HIL_STATE_QUATERNION (PX4 SIH's display link)."""

    sysid: int
    time_usec: int | None
    lat_deg: float
    lon_deg: float
    vn_m_s: float | None = None
    ve_m_s: float | None = None


@dataclass(frozen=True)
class Timesync:
    """TIMESYNC: a request (``tc1_ns`` 0) or a reply (``tc1_ns``: the replier's clock when it got the
    request, ns; ``ts1_ns``: the request's own stamp, echoed)."""

    sysid: int
    compid: int
    tc1_ns: int
    ts1_ns: int


@dataclass(frozen=True)
class Other:
    """Any other well-formed message: kept for logging, not interpreted."""

    sysid: int
    compid: int
    name: str
    msg: object


# MAVLink 2 signing: timestamps count 10 us units since 2015-01-01T00:00:00Z.
SIGNING_EPOCH_UNIX_S = 1420070400
SIGNING_TICKS_PER_S = 100_000
NEW_STREAM_MAX_AGE_S = 60.0  # the MAVLink guide's "one minute" for a stream we have not heard yet
SIGNING_KEY_BYTES = 32
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # link id (1) + timestamp (6) + signature (6)


def signing_timestamp(unix_s: float) -> int:
    """The MAVLink 2 signing timestamp for a wall-clock time."""
    return int((unix_s - SIGNING_EPOCH_UNIX_S) * SIGNING_TICKS_PER_S)


# LOCAL_POSITION_NED beyond these is garbage, not a vehicle: dropped and counted.  (1000 km from
# the local origin, where float32 still resolves 6 cm; 1000 m/s.)  A 1e20 m position reached
# the controller before, and a setpoint 1e20 m away the vehicle.
MAX_LOCAL_POSITION_M = 1e6
MAX_LOCAL_SPEED_M_S = 1e3
MAX_TARGET_ACCEL_M_S2 = 1e3  # FOLLOW_TARGET's acceleration beyond this is garbage too (100 g)


def _finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


def _lat_lon_ok(lat_deg: float, lon_deg: float) -> bool:
    return -90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0


def _text(field: str | bytes) -> str:
    """A char[] field as text: up to its first NUL, non-ASCII replaced."""
    text = field if isinstance(field, str) else bytes(field).split(b"\0")[0].decode("ascii", "replace")
    return text.split("\0")[0]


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


def xy_of(point: LatLon | NorthEast) -> tuple[int, int, int]:
    """(frame, x, y) of a COMMAND_INT for ``point`` (inverse of :func:`xy_location`); ``ValueError``
    for one out of range."""
    if isinstance(point, LatLon):
        if not _lat_lon_ok(point.lat_deg, point.lon_deg):
            raise ValueError(f"latitude/longitude {point.lat_deg}, {point.lon_deg} out of range")
        return MAV_FRAME_GLOBAL, round(point.lat_deg * DEG_E7), round(point.lon_deg * DEG_E7)
    if not _finite(point.north_m, point.east_m):
        raise ValueError(f"north/east {point.north_m}, {point.east_m} not finite")
    x, y = round(point.north_m * LOCAL_E4), round(point.east_m * LOCAL_E4)
    if max(abs(x), abs(y)) >= INT32_MAX:
        raise ValueError(f"north/east {point.north_m}, {point.east_m}: beyond COMMAND_INT's +-{INT32_MAX / LOCAL_E4:.0f} m")
    return MAV_FRAME_LOCAL_NED, x, y


def _follow_target(src: int, comp: int, m) -> FollowTarget | str:
    caps = m.est_capabilities
    lat = lon = alt = vel = acc = None
    if caps & FOLLOW_HAS_POSITION:
        lat, lon = m.lat / DEG_E7, m.lon / DEG_E7
        if not _lat_lon_ok(lat, lon):
            return "follow_target_out_of_range"
        alt = m.alt if math.isfinite(m.alt) else None
    for bit, values, limit in ((FOLLOW_HAS_VELOCITY, m.vel, MAX_LOCAL_SPEED_M_S), (FOLLOW_HAS_ACCELERATION, m.acc, MAX_TARGET_ACCEL_M_S2)):
        if caps & bit:
            if not _finite(*values):
                return "non_finite"
            if max(map(abs, values)) > limit:
                return "follow_target_out_of_range"
    if caps & FOLLOW_HAS_VELOCITY:
        vel = tuple(m.vel)
    if caps & FOLLOW_HAS_ACCELERATION:
        acc = tuple(m.acc)
    return FollowTarget(src, comp, m.timestamp, caps, lat, lon, alt, vel, acc)


def _team_mission(src: int, m) -> TeamMission | str:
    """A teammate's COMMAND_INT MAV_CMD_USER_1 (module docstring), or why it is garbage."""
    if not _finite(m.param1, m.param2, m.param3, m.param4):
        return "mission_non_finite"
    if m.frame not in (MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED):
        return "mission_bad_frame"
    if not m.param1 > 0.0:
        return "mission_bad_radius"
    seq, follow = m.param4, m.param3
    if not (seq.is_integer() and 0 <= seq <= TEAM_MISSION_MAX_SEQ):
        return "mission_bad_seq"
    if not (follow.is_integer() and 0 <= follow <= 255):
        return "mission_bad_follow"
    if m.current == 0:
        return "mission_bad_origin"
    try:
        target = xy_location(m.frame, m.x, m.y)
    except ValueError:
        return "mission_out_of_range"
    if target is None:
        return "mission_out_of_range"  # INT32_MAX: no target; a shared mission always has one
    return TeamMission(src, int(seq), m.current, m.param1, m.param2, int(follow), target)


class Codec:
    """One link's MAVLink 2 encoder/decoder (sequence numbers and parser state are per link)."""

    def __init__(self, sysid: int, compid: int, signing_key: bytes | None = None, link_id: int = 0,
                 clock: Callable[[], float] = time.time, dialect: str = "common") -> None:
        self.sysid, self.compid = sysid, compid
        # ``dialect="ardupilotmega"`` (a superset of common) only for lab tools that read ArduPilot's
        # own messages (SIMSTATE); the daemon speaks common.
        if dialect == "common":
            d = mavlink
        elif dialect == "ardupilotmega":
            from pymavlink.dialects.v20 import ardupilotmega

            d = ardupilotmega
        else:
            raise ValueError(f"unknown dialect {dialect!r}")
        # One pymavlink object parses (never given the key: we check signatures ourselves),
        # another packs (sequence numbers, outgoing signatures).
        self.mav = d.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self._tx = d.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if signing_key is not None and len(signing_key) != SIGNING_KEY_BYTES:
            raise ValueError(f"a MAVLink 2 signing key has {SIGNING_KEY_BYTES} bytes, got {len(signing_key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"link_id must be 0-255, got {link_id}")
        self.signing_key = signing_key
        self.link_id = link_id
        self._clock = clock
        self._streams: dict[tuple[int, int, int], int] = {}  # (sysid, compid, link id) -> last accepted timestamp
        if signing_key is not None:
            sg = self._tx.signing
            sg.secret_key, sg.link_id, sg.sign_outgoing = signing_key, link_id, True
            sg.timestamp = signing_timestamp(clock())
        self.rx_errors: Counter[str] = Counter()
        self.rx_messages = 0
        self._text_id = 0  # the last chunked STATUSTEXT's id
        # Called with the raw bytes of every well-formed frame received (tlog).
        self.on_frame: Callable[[bytes], None] | None = None

    # -- decoding ----------------------------------------------------------

    def decode(self, data: bytes) -> list[object]:
        """All messages in one datagram (or stream chunk), typed where we use them."""
        out: list[object] = []
        mav = self.mav
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception as exc:  # hostile bytes must never take the daemon down
            self.rx_errors[f"parse_{type(exc).__name__}"] += 1
            msgs = []
        if mav.buf_len() > 0:
            self.rx_errors["truncated"] += 1
        self._reset_parser()
        for m in msgs:
            typed = self._typed(m)
            if typed is not None:
                out.append(typed)
        self.rx_messages += len(out)
        return out

    def _record(self, m) -> None:
        if self.on_frame is not None:
            self.on_frame(bytes(m.get_msgbuf()))

    def decode_stream(self, data: bytes) -> list[object]:
        """Like ``decode`` but keeps a partial frame for the next chunk (serial, TCP)."""
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:
            self.rx_errors[f"parse_{type(exc).__name__}"] += 1
            self._reset_parser()
            msgs = []
        out = [t for t in (self._typed(m) for m in msgs) if t is not None]
        self.rx_messages += len(out)
        return out

    def _reset_parser(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def _typed(self, m) -> object | None:
        name = m.get_type()
        if name == "BAD_DATA":
            reason = str(getattr(m, "reason", "bad_data"))
            self.rx_errors["bad_crc" if "CRC" in reason else "bad_signature" if "signature" in reason.lower() else "bad_data"] += 1
            return None
        if self.signing_key is not None:
            problem = self._signature_problem(m.get_msgbuf())
            if problem is not None:
                self.rx_errors[problem] += 1
                return None
        if name == "UNKNOWN" or name.startswith("UNKNOWN"):
            self.rx_errors["unknown_message"] += 1
            return None
        src, comp = m.get_srcSystem(), m.get_srcComponent()
        self._record(m)
        try:
            if name == "HEARTBEAT":
                return Heartbeat(src, comp, m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status)
            if name == "LOCAL_POSITION_NED":
                if not _finite(m.x, m.y, m.z, m.vx, m.vy, m.vz):
                    self.rx_errors["non_finite"] += 1
                    return None
                if max(abs(m.x), abs(m.y), abs(m.z)) > MAX_LOCAL_POSITION_M or max(abs(m.vx), abs(m.vy), abs(m.vz)) > MAX_LOCAL_SPEED_M_S:
                    self.rx_errors["position_out_of_range"] += 1
                    return None
                return LocalPosition(src, m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz)
            if name == "SET_POSITION_TARGET_LOCAL_NED":
                return PositionTarget(
                    src, m.target_system, m.time_boot_ms, m.coordinate_frame, m.type_mask,
                    m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz,
                )
            if name == "GLOBAL_POSITION_INT":
                if not _lat_lon_ok(m.lat / DEG_E7, m.lon / DEG_E7):
                    self.rx_errors["global_position_out_of_range"] += 1
                    return None
                return GlobalPosition(src, m.time_boot_ms, m.lat / DEG_E7, m.lon / DEG_E7, m.relative_alt / 1000.0, m.vx / 100.0, m.vy / 100.0)
            if name == "FOLLOW_TARGET":
                return self._counted(_follow_target(src, comp, m))
            if name == "HIL_STATE_QUATERNION":
                return TrueState(src, m.time_usec, m.lat / 1e7, m.lon / 1e7, m.vx / 100.0, m.vy / 100.0)
            if name == "SIMSTATE":
                return TrueState(src, None, m.lat / 1e7, m.lng / 1e7)
            if name == "COMMAND_LONG":
                return Command(
                    src, comp, m.target_system, m.target_component, m.command,
                    (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7), m.confirmation,
                )
            if name == "COMMAND_INT":
                if m.command == TEAM_MISSION_COMMAND and m.target_system == 0 and m.target_component == 0:
                    return self._counted(_team_mission(src, m))
                return Command(
                    src, comp, m.target_system, m.target_component, m.command,
                    (m.param1, m.param2, m.param3, m.param4, m.x / DEG_E7, m.y / DEG_E7, m.z), frame=m.frame, x=m.x, y=m.y,
                )
            if name == "COMMAND_ACK":
                return CommandAck(src, comp, m.command, m.result, m.target_system, m.target_component, m.result_param2)
            if name == "PARAM_SET":
                value = _param_number(m.param_value, m.param_type)
                if value is None:
                    self.rx_errors["non_finite"] += 1
                    return None
                return ParamSet(src, comp, m.target_system, m.target_component, _text(m.param_id), value, m.param_type)
            if name == "PARAM_VALUE":
                value = _param_number(m.param_value, m.param_type)
                if value is None:
                    self.rx_errors["non_finite"] += 1
                    return None
                return ParamValue(src, comp, _text(m.param_id), value, m.param_type, m.param_count, m.param_index)
            if name == "PARAM_REQUEST_READ":
                return ParamRequestRead(src, comp, m.target_system, m.target_component, _text(m.param_id), m.param_index)
            if name == "PARAM_REQUEST_LIST":
                return ParamRequestList(src, comp, m.target_system, m.target_component)
            if name == "PARAM_ERROR":
                return ParamError(src, comp, m.target_system, m.target_component, _text(m.param_id), m.param_index, m.error)
            if name == "GPS_GLOBAL_ORIGIN":
                lat, lon = m.latitude / 1e7, m.longitude / 1e7
                if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                    self.rx_errors["origin_out_of_range"] += 1
                    return None
                return GpsOrigin(src, lat, lon, m.altitude / 1000.0)
            if name == "STATUSTEXT":
                return StatusText(src, comp, m.severity, _text(m.text), getattr(m, "id", 0) or 0, getattr(m, "chunk_seq", 0) or 0)
            if name == "TIMESYNC":
                return Timesync(src, comp, m.tc1, m.ts1)
            if name == "DEBUG_VECT":
                return TeamShare(src, _text(m.name), m.time_usec, m.x, m.y, m.z)
        except (AttributeError, ValueError, UnicodeDecodeError):
            self.rx_errors["malformed"] += 1
            return None
        return Other(src, comp, name, m)

    def _counted(self, typed: object | str) -> object | None:
        """``typed``, or None with its rejection (a reason string) counted."""
        if isinstance(typed, str):
            self.rx_errors[typed] += 1
            return None
        return typed

    def _signature_problem(self, frame: bytearray) -> str | None:
        """None if ``frame`` (CRC already good) is signed with our key and is new; else the reason."""
        assert self.signing_key is not None
        if (len(frame) < mavlink.HEADER_LEN_V2 + 2 + _SIGNATURE_LEN or frame[0] != mavlink.PROTOCOL_MARKER_V2
                or not frame[2] & mavlink.MAVLINK_IFLAG_SIGNED):
            return "unsigned"
        expected = hashlib.sha256(self.signing_key + bytes(frame[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(frame[-6:])):
            return "bad_signature"
        timestamp = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[5], frame[6], frame[-13])  # sysid, compid, link id
        last = self._streams.get(stream)
        if last is None:
            if timestamp < signing_timestamp(self._clock() - NEW_STREAM_MAX_AGE_S):
                return "replay"
        elif timestamp <= last:
            return "replay"
        self._streams[stream] = timestamp
        return None

    # -- encoding ----------------------------------------------------------

    def _pack(self, msg) -> bytes:
        tx = self._tx
        if self.signing_key is not None:
            # Follow the wall clock (so a restarted sender starts past everything it sent
            # before), and never repeat a timestamp (pymavlink adds 1 per signed frame).
            tx.signing.timestamp = max(tx.signing.timestamp, signing_timestamp(self._clock()))
        frame = msg.pack(tx)
        tx.seq = (tx.seq + 1) & 0xFF
        return frame

    def heartbeat(self, mav_type: int, autopilot: int, base_mode: int = 0, custom_mode: int = 0, system_status: int = M.MAV_STATE_ACTIVE) -> bytes:
        return self._pack(self.mav.heartbeat_encode(mav_type, autopilot, base_mode, custom_mode, system_status))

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

    def timesync(self, tc1_ns: int, ts1_ns: int) -> bytes:
        """TIMESYNC: ``tc1_ns`` 0 asks the peer to answer with its clock; a reply echoes ``ts1_ns``."""
        return self._pack(self.mav.timesync_encode(tc1_ns, ts1_ns))

    def command_long(self, target_system: int, target_component: int, command: int, *params: float, confirmation: int = 0) -> bytes:
        p = list(params) + [0.0] * (7 - len(params))
        return self._pack(self.mav.command_long_encode(target_system, target_component, command, confirmation, *p[:7]))

    def command_ack(self, command: int, result: int, target_system: int = 0, target_component: int = 0, result_param2: int = 0) -> bytes:
        return self._pack(self.mav.command_ack_encode(command, result, 0, result_param2, target_system, target_component))

    def command_int(self, target_system: int, target_component: int, command: int, frame: int,
                    param1: float = 0.0, param2: float = 0.0, param3: float = 0.0, param4: float = 0.0,
                    x: int = 0, y: int = 0, z: float = 0.0, current: int = 0, autocontinue: int = 0) -> bytes:
        return self._pack(self.mav.command_int_encode(target_system, target_component, frame, command, current, autocontinue,
                                                      param1, param2, param3, param4, x, y, z))

    def team_mission(self, *, seq: int, origin_sysid: int, radius_m: float, rate_rad_s: float, follow_sysid: int,
                     target: LatLon | NorthEast) -> bytes:
        """The team bus mission (module docstring); ``ValueError`` for one a teammate would drop."""
        if not (isinstance(seq, int) and 0 <= seq <= TEAM_MISSION_MAX_SEQ):
            raise ValueError(f"mission seq must be an integer in 0..{TEAM_MISSION_MAX_SEQ}, got {seq!r}")
        if not (1 <= origin_sysid <= 255 and 0 <= follow_sysid <= 255):
            raise ValueError(f"origin sysid must be 1-255 and follow sysid 0-255, got {origin_sysid}, {follow_sysid}")
        if not (_finite(radius_m, rate_rad_s) and radius_m > 0):
            raise ValueError(f"mission radius must be > 0 and rate finite, got {radius_m!r}, {rate_rad_s!r}")
        frame, x, y = xy_of(target)
        return self.command_int(0, 0, TEAM_MISSION_COMMAND, frame, radius_m, rate_rad_s, float(follow_sysid), float(seq),
                                x, y, 0.0, current=origin_sysid)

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

    def team_share(self, team: str, time_usec: int, angle_rad: float, rate_rad_s: float, radius_m: float) -> bytes:
        return self._pack(self.mav.debug_vect_encode(team.encode("ascii")[:10], time_usec, angle_rad, rate_rad_s, radius_m))

    def sys_status(self, battery_remaining: int = 100) -> bytes:
        sensors = M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
        return self._pack(self.mav.sys_status_encode(sensors, sensors, sensors, 100, 12600, -1, battery_remaining, 0, 0, 0, 0, 0, 0))

    def autopilot_version(self, capabilities: int, uid: int) -> bytes:
        return self._pack(
            self.mav.autopilot_version_encode(capabilities, 0x010E0000, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, uid)
        )

    def home_position(self, lat_e7: int, lon_e7: int, alt_mm: int, north_m: float, east_m: float, down_m: float) -> bytes:
        return self._pack(
            self.mav.home_position_encode(lat_e7, lon_e7, alt_mm, north_m, east_m, down_m, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        )

    def gps_global_origin(self, lat_deg: float, lon_deg: float, alt_m: float, time_usec: int = 0) -> bytes:
        return self._pack(self.mav.gps_global_origin_encode(round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000), time_usec))

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> bytes:
        return self._pack(self.mav.statustext_encode(severity, text.encode("ascii", "replace")[:50]))

    def statustexts(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> list[bytes]:
        """``text`` as STATUSTEXTs: one when it fits in 50 characters, else MAVLink 2 chunks (one id, chunk_seq
        0, 1, ...; a last chunk of exactly 50 is followed by an empty one, so the receiver knows it ended)."""
        data = text.encode("ascii", "replace")
        if len(data) <= 50:
            return [self.statustext(text, severity)]
        self._text_id = self._text_id % 0xFFFF + 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")
        return [self._pack(self.mav.statustext_encode(severity, c, self._text_id, k)) for k, c in enumerate(chunks)]
