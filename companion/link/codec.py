"""MAVLink 2 <-> typed values.  Pure: bytes in, dataclasses out, and back.

This is the one place for the wire format.  ``Codec`` frames, parses, signs and checks
signatures, counts what it drops, and hands each message to its family's decoder; the
families (``companion.link.messages``: their messages, dataclasses, decoders, encoders and
wire format) are re-exported here, so callers import everything from this module.  It wraps
pymavlink's generated ``common`` dialect as a codec only (no ``mavutil`` connections).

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

Message families
----------------
* *Team bus message* and *Team bus mission*: ``companion.link.messages.team``.
* *Live missions* (GCS or script -> companion): the parameters,
  ``companion.link.messages.params``; DO_ORBIT and DO_FOLLOW,
  ``companion.link.messages.commands``; the moving target's FOLLOW_TARGET and
  GLOBAL_POSITION_INT, ``companion.link.messages.position``; the update shared
  with the team, the team bus mission.
* Positions, setpoints and their type masks: ``companion.link.messages.position``.
* HEARTBEAT and the autopilots' modes, STATUSTEXT, TIMESYNC: ``companion.link.messages.system``.
* MAVLink FTP (FILE_TRANSFER_PROTOCOL), which the companion answers with a NAK (it has no
  files: a ground station then asks for the parameters by PARAM_REQUEST_LIST at once):
  ``companion.link.messages.ftp``.

Any other well-formed message is passed on as ``Other``.
"""

from __future__ import annotations

import hashlib
import hmac
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable

from companion.link.messages import DECODERS, Encoders
from companion.link.messages.base import M, mavlink  # noqa: F401 (re-exported)
from companion.link.messages.commands import (  # noqa: F401 (re-exported)
    GCS_SYSID, MAV_CMD_DO_FOLLOW, MAV_CMD_DO_ORBIT, MAV_COMP_ID_MISSIONPLANNER, Command, CommandAck,
)
from companion.link.messages.estimator import MAVLINK_MSG_ID_EKF_STATUS_REPORT, EkfStatus  # noqa: F401 (re-exported)
from companion.link.messages.ftp import (  # noqa: F401 (re-exported)
    FTP_ACK, FTP_DATA_LEN, FTP_ERR_EOF, FTP_ERR_FAIL, FTP_ERR_FAIL_ERRNO, FTP_ERR_FILE_EXISTS, FTP_ERR_FILE_NOT_FOUND,
    FTP_ERR_FILE_PROTECTED, FTP_ERR_INVALID_DATA_SIZE, FTP_ERR_INVALID_SESSION, FTP_ERR_NO_SESSIONS_AVAILABLE, FTP_ERR_NONE,
    FTP_ERR_UNKNOWN_COMMAND, FTP_HEADER_LEN, FTP_NAK, FTP_OP_BURST_READ_FILE, FTP_OP_CALC_FILE_CRC32, FTP_OP_CREATE_DIRECTORY,
    FTP_OP_CREATE_FILE, FTP_OP_LIST_DIRECTORY, FTP_OP_NONE, FTP_OP_OPEN_FILE_RO, FTP_OP_OPEN_FILE_WO, FTP_OP_READ_FILE,
    FTP_OP_REMOVE_DIRECTORY, FTP_OP_REMOVE_FILE, FTP_OP_RENAME, FTP_OP_RESET_SESSIONS, FTP_OP_TERMINATE_SESSION,
    FTP_OP_TRUNCATE_FILE, FTP_OP_WRITE_FILE, FTP_PAYLOAD_LEN, FtpMessage,
)
from companion.link.messages.params import (  # noqa: F401 (re-exported)
    MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, MISSION_PARAMS, PARAM_ENC_FOLLOW, PARAM_ENC_MIS_SEQ, PARAM_ENC_RADIUS,
    PARAM_ENC_RATE, ParamError, ParamRequestList, ParamRequestRead, ParamSet, ParamSpec, ParamValue,
)
from companion.link.messages.points import (  # noqa: F401 (re-exported)
    DEG_E7, GLOBAL_FRAMES, INT32_MAX, LOCAL_E4, MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED, LatLon, NorthEast, xy_location, xy_of,
)
from companion.link.messages.position import (  # noqa: F401 (re-exported)
    FOLLOW_HAS_ACCELERATION, FOLLOW_HAS_POSITION, FOLLOW_HAS_VELOCITY, FORCE_SETPOINT, IGNORE_ACCEL, IGNORE_AX, IGNORE_AY,
    IGNORE_AZ, IGNORE_VELOCITY, IGNORE_VX, IGNORE_VY, IGNORE_VZ, IGNORE_X, IGNORE_Y, IGNORE_YAW, IGNORE_YAW_RATE, IGNORE_Z,
    MAX_LOCAL_POSITION_M, MAX_LOCAL_SPEED_M_S, MAX_TARGET_ACCEL_M_S2, TYPE_MASK_POSITION, TYPE_MASK_POSITION_VELOCITY,
    TYPE_MASK_POSITION_VELOCITY_ACCEL, FollowTarget, GlobalPosition, GpsOrigin, LocalPosition, PositionTarget, TrueState,
)
from companion.link.messages.system import (  # noqa: F401 (re-exported)
    MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, MAV_COMP_ID_AUTOPILOT1, MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED, PX4_AUTO_LAND, PX4_AUTO_LOITER, PX4_AUTO_MISSION,
    PX4_AUTO_READY, PX4_AUTO_RTL, PX4_AUTO_TAKEOFF, PX4_MAIN_ACRO, PX4_MAIN_ALTCTL, PX4_MAIN_AUTO, PX4_MAIN_MANUAL,
    PX4_MAIN_OFFBOARD, PX4_MAIN_POSCTL, Heartbeat, StatusText, Timesync, px4_custom_mode, px4_main_mode, px4_mode_name,
    px4_sub_mode,
)
from companion.link.messages.team import (  # noqa: F401 (re-exported)
    SHARE_FORMAT, SHARE_IN_DOUBT, SHARE_IN_FORMATION, TEAM_MISSION_COMMAND, TEAM_MISSION_MAX_SEQ, TeamMission, TeamShare,
)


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


class Codec(Encoders):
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
        decoder = DECODERS.get(name)
        if decoder is None:
            return Other(src, comp, name, m)
        try:
            typed = decoder(src, comp, m)
        except (AttributeError, ValueError, UnicodeDecodeError):
            self.rx_errors["malformed"] += 1
            return None
        if isinstance(typed, str):  # the family's reason to drop it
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

    # -- encoding: the families' encoders (``Encoders``) pack with this ------

    def _pack(self, msg) -> bytes:
        tx = self._tx
        if self.signing_key is not None:
            # Follow the wall clock (so a restarted sender starts past everything it sent
            # before), and never repeat a timestamp (pymavlink adds 1 per signed frame).
            tx.signing.timestamp = max(tx.signing.timestamp, signing_timestamp(self._clock()))
        frame = msg.pack(tx)
        tx.seq = (tx.seq + 1) & 0xFF
        return frame
