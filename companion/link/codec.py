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
"""

from __future__ import annotations

import hashlib
import hmac
import math
import os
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
class Command:
    """COMMAND_LONG (or COMMAND_INT, its params 5-6 scaled back to degrees/metres)."""

    sysid: int
    compid: int
    target_system: int
    target_component: int
    command: int
    params: tuple[float, float, float, float, float, float, float]
    confirmation: int = 0


@dataclass(frozen=True)
class CommandAck:
    sysid: int
    compid: int
    command: int
    result: int
    target_system: int
    target_component: int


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
    sysid: int
    compid: int
    severity: int
    text: str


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


def _finite(*vals: float) -> bool:
    return all(math.isfinite(v) for v in vals)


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
            from pymavlink.dialects.v20 import ardupilotmega as d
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
            reason = self._signature_problem(m.get_msgbuf())
            if reason is not None:
                self.rx_errors[reason] += 1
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
                return GlobalPosition(src, m.time_boot_ms, m.lat / 1e7, m.lon / 1e7, m.relative_alt / 1000.0, m.vx / 100.0, m.vy / 100.0)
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
                return Command(
                    src, comp, m.target_system, m.target_component, m.command,
                    (m.param1, m.param2, m.param3, m.param4, m.x / 1e7, m.y / 1e7, m.z),
                )
            if name == "COMMAND_ACK":
                return CommandAck(src, comp, m.command, m.result, m.target_system, m.target_component)
            if name == "GPS_GLOBAL_ORIGIN":
                lat, lon = m.latitude / 1e7, m.longitude / 1e7
                if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                    self.rx_errors["origin_out_of_range"] += 1
                    return None
                return GpsOrigin(src, lat, lon, m.altitude / 1000.0)
            if name == "STATUSTEXT":
                text = m.text if isinstance(m.text, str) else bytes(m.text).split(b"\0")[0].decode("ascii", "replace")
                return StatusText(src, comp, m.severity, text.rstrip("\0"))
            if name == "DEBUG_VECT":
                team = m.name if isinstance(m.name, str) else bytes(m.name).split(b"\0")[0].decode("ascii", "replace")
                return TeamShare(src, team.rstrip("\0"), m.time_usec, m.x, m.y, m.z)
        except (AttributeError, ValueError, UnicodeDecodeError):
            self.rx_errors["malformed"] += 1
            return None
        return Other(src, comp, name, m)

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

    def command_long(self, target_system: int, target_component: int, command: int, *params: float, confirmation: int = 0) -> bytes:
        p = list(params) + [0.0] * (7 - len(params))
        return self._pack(self.mav.command_long_encode(target_system, target_component, command, confirmation, *p[:7]))

    def command_ack(self, command: int, result: int, target_system: int = 0, target_component: int = 0) -> bytes:
        return self._pack(self.mav.command_ack_encode(command, result, 0, 0, target_system, target_component))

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
