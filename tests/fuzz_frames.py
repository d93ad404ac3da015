"""Hostile MAVLink datagrams, seeded: what no flight controller, teammate or daemon may act on.

Each generator call returns one ``Hostile(category, data)``: one UDP datagram for one kind of
target, built so that a correct receiver must drop it (and count why).  Nothing here is a
plausible forgery (a finite, in-range position of the right vehicle, say): without signing
that is indistinguishable from the real thing, and signing is another issue.

Targets and what they get:

* ``vehicle_link(sysid)``: the daemon's vehicle link, as if its flight controller (or a router
  on that link) had sent it.
* ``team_bus()``: the team's broadcast port.
* ``emulator(sysid)``: the emulated vehicle's sockets (offboard or GCS side).

Categories (``CATEGORIES``): random bytes of many lengths (0 and > 280 included), valid
MAVLink 2 frames cut at every length, bit-flipped frames (checked to fail the CRC), frames
with a valid CRC but hostile content (NaN, +-inf, 1e38, huge time stamps, wrong sysid or
target, the daemon's own identity, absurd teammate values, wrong team name), MAVLink 1 frames
of such content, unknown message ids, several frames in one datagram, and floods.

pymavlink's generated dialect is the encoder (as in ``companion.link.codec``); where it
refuses (NaN bit patterns of our choosing, unknown ids, raw payloads) frames are built by
hand with the same CRC (``frame_v2``).
"""

from __future__ import annotations

import math
import random
import struct
from dataclasses import dataclass

from companion.link.codec import MAV_COMP_ID_AUTOPILOT1, MAV_COMP_ID_ONBOARD_COMPUTER, M, mavlink

NAN, INF = math.nan, math.inf
NON_FINITE = (NAN, INF, -INF)
# Raw float32 bit patterns that decode to NaN or inf (quiet, signalling, negative, all ones).
NON_FINITE_BITS = (0x7FC00000, 0x7F800001, 0xFFC00000, 0xFFFFFFFF, 0x7F800000, 0xFF800000, 0x7FBFFFFF)
HUGE = (1e38, -1e38, 3.4e38, -3.4e38, 1e20, -1e20, 1e7, -2e6)  # beyond any local position (and float32-encodable)
HUGE_SPEED = (1e38, -1e38, 1e20, 1e5, -5e3)
U32_STAMPS = (0, 1, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF)
U64_STAMPS = (0, 1, 2**63 - 1, 2**63, 2**64 - 1)

CATEGORIES = (
    "random_bytes", "truncated", "bitflip", "mavlink1", "unknown_msgid", "multi_frame",
    "non_finite", "out_of_range", "wrong_sysid", "own_identity", "wrong_target",
    "wrong_team", "other_message", "unsupported_command", "bad_frame", "log_injection", "flood",
)
# A line a STATUSTEXT must not be able to forge in the daemon's log.
FORGED_LOG_LINE = "phase encircle -> pilot: FORGED"

RANDOM_LENGTHS = (0, 1, 2, 3, 5, 8, 9, 10, 11, 12, 13, 17, 20, 21, 50, 100, 200, 255, 263, 279, 280, 281, 300, 512, 1000, 1472, 4096)


@dataclass(frozen=True)
class Hostile:
    category: str
    data: bytes


def frame_v2(msgid: int, payload: bytes, sysid: int = 1, compid: int = 1, seq: int = 0,
             crc_extra: int | None = None, incompat: int = 0) -> bytes:
    """A MAVLink 2 frame built by hand (no trailing-zero trim, any id, any payload)."""
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), incompat, 0, seq & 0xFF, sysid & 0xFF, compid & 0xFF,
                      msgid & 0xFFFF, (msgid >> 16) & 0xFF)
    extra = mavlink.mavlink_map[msgid].crc_extra if crc_extra is None else crc_extra
    crc = mavlink.x25crc(hdr[1:] + payload)
    crc.accumulate(bytes([extra]))
    return hdr + payload + struct.pack("<H", crc.crc)


def crc_valid(data: bytes) -> bool:
    """Would a parser accept the first frame of ``data`` (magic, length, known id, CRC)?"""
    if len(data) >= 8 and data[0] == 0xFE:  # MAVLink 1
        n = data[1]
        msgid, end = data[5], 6 + data[1]
        hdr_payload = data[1:end]
    elif len(data) >= 12 and data[0] == 0xFD:
        n = data[1]
        msgid, end = data[7] | data[8] << 8 | data[9] << 16, 10 + data[1]
        hdr_payload = data[1:end]
    else:
        return False
    if len(data) < end + 2 or msgid not in mavlink.mavlink_map or n > 255:
        return False
    crc = mavlink.x25crc(hdr_payload)
    crc.accumulate(bytes([mavlink.mavlink_map[msgid].crc_extra]))
    return struct.unpack_from("<H", data, end)[0] == crc.crc


class HostileFrames:
    """Seeded source of hostile datagrams for a team ``sysids`` named ``team``."""

    def __init__(self, seed: int, sysids: tuple[int, ...] = (1, 2, 3), team: str = "encircle") -> None:
        self.rng = random.Random(seed)
        self.sysids, self.team = tuple(sysids), team
        self._seed = seed
        self._mavs: dict[tuple[int, int], mavlink.MAVLink] = {}
        # truncation walks every length of every template in turn, per target
        self._templates: dict[tuple[str, int], list[bytes]] = {}
        self._cuts: dict[tuple[str, int], tuple[int, int]] = {}

    # -- building blocks ------------------------------------------------------

    def _mav(self, sysid: int, compid: int) -> mavlink.MAVLink:
        key = (sysid & 0xFF, compid & 0xFF)
        if key not in self._mavs:
            self._mavs[key] = mavlink.MAVLink(None, srcSystem=key[0], srcComponent=key[1])
        return self._mavs[key]

    def _pack(self, msg, sysid: int, compid: int, v1: bool = False) -> bytes:
        return msg.pack(self._mav(sysid, compid), force_mavlink1=v1)

    def _other_sysid(self, *not_these: int) -> int:
        """Another system id; never 0, which as a *target* means everybody."""
        while True:
            s = self.rng.choice((4, 5, 7, 42, 100, 200, 254, 255, 1 + self.rng.randrange(255)))
            if s not in not_these:
                return s

    def _f(self) -> float:
        """A plausible float (the hostile part of a frame is elsewhere)."""
        return self.rng.uniform(-5.0, 5.0)

    def _nf_payload32(self, t_ms: int, n_floats: int, tail: bytes = b"") -> bytes:
        """uint32 stamp + float32s with hand-picked non-finite bit patterns in some of them."""
        words = [struct.pack("<f", self._f()) for _ in range(n_floats)]
        for i in self.rng.sample(range(n_floats), self.rng.randint(1, n_floats)):
            words[i] = struct.pack("<I", self.rng.choice(NON_FINITE_BITS))
        return struct.pack("<I", t_ms) + b"".join(words) + tail

    # -- hostile content for the daemon's vehicle link ---------------------------------

    def _position(self, sysid: int, values: list[float], t_ms: int | None = None, v1: bool = False) -> bytes:
        t = self.rng.choice(U32_STAMPS + (self.rng.randrange(2**32),)) if t_ms is None else t_ms
        return self._pack(mavlink.MAVLink_local_position_ned_message(t, *values), sysid, MAV_COMP_ID_AUTOPILOT1, v1)

    def position_non_finite(self, sysid: int, v1: bool = False) -> bytes:
        if not v1 and self.rng.random() < 0.3:
            return frame_v2(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self._nf_payload32(self.rng.randrange(2**32), 6), sysid)
        vals = [self._f() for _ in range(6)]
        for i in self.rng.sample(range(6), self.rng.randint(1, 6)):
            vals[i] = self.rng.choice(NON_FINITE)
        return self._position(sysid, vals, v1=v1)

    def position_out_of_range(self, sysid: int, v1: bool = False) -> bytes:
        vals = [self._f() for _ in range(6)]
        for i in self.rng.sample(range(6), self.rng.randint(1, 3)):
            vals[i] = self.rng.choice(HUGE if i < 3 else HUGE_SPEED)
        return self._position(sysid, vals, v1=v1)

    def vehicle_content(self, sysid: int, v1: bool = False) -> Hostile:
        """A CRC-valid frame whose content the daemon of ``sysid`` must drop."""
        r = self.rng.random()
        other = self._other_sysid(sysid)
        if r < 0.22:
            return Hostile("non_finite", self.position_non_finite(sysid, v1))
        if r < 0.40:
            if self.rng.random() < 0.8:
                return Hostile("out_of_range", self.position_out_of_range(sysid, v1))
            lat, lon = self.rng.choice(((91.0, 0.0), (-90.5, 10.0), (0.0, 181.0), (214.7, -214.7)))
            msg = mavlink.MAVLink_gps_global_origin_message(round(lat * 1e7), round(lon * 1e7), 0, 0)
            return Hostile("out_of_range", self._pack(msg, sysid, MAV_COMP_ID_AUTOPILOT1, v1))
        if r < 0.62:  # another system on the link: its position (any value at all) or heartbeat
            if self.rng.random() < 0.5:
                vals = [self.rng.choice((self._f(), 1e38, NAN, 0.0)) for _ in range(6)]
                if self.rng.random() < 0.5:
                    vals = [self._f() for _ in range(6)]  # perfectly plausible: just not ours
                return Hostile("wrong_sysid", self._position(other, vals, v1=v1))
            msg = mavlink.MAVLink_heartbeat_message(self.rng.randrange(256), self.rng.randrange(256), self.rng.randrange(256),
                                                    self.rng.randrange(2**32), self.rng.randrange(256), 3)
            return Hostile("wrong_sysid", self._pack(msg, other, self.rng.randrange(256), v1))
        if r < 0.80:  # our own identity: the daemon's heartbeat echoed, a GCS or companion of our sysid
            kind = self.rng.choice((M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_TYPE_GCS))
            ap = self.rng.choice((M.MAV_AUTOPILOT_INVALID, M.MAV_AUTOPILOT_PX4)) if kind != M.MAV_TYPE_ONBOARD_CONTROLLER else M.MAV_AUTOPILOT_INVALID
            msg = mavlink.MAVLink_heartbeat_message(kind, ap, self.rng.randrange(256), self.rng.randrange(2**32), 4, 3)
            return Hostile("own_identity", self._pack(msg, sysid, self.rng.choice((MAV_COMP_ID_ONBOARD_COMPUTER, 190)), v1))
        if r < 0.92:  # an ACK for someone else
            tgt = self._other_sysid(sysid)  # (never 0: an ACK to everybody would be ours)
            msg = mavlink.MAVLink_command_ack_message(self.rng.choice((176, 400, 512, 511, self.rng.randrange(65536))),
                                                      self.rng.randrange(256), 0, 0, tgt, self.rng.randrange(256))
            return Hostile("wrong_target", self._pack(msg, self.rng.choice((sysid, other)), MAV_COMP_ID_AUTOPILOT1, v1))
        # a STATUSTEXT trying to forge a log line (logged, sanitized: not a rejection)
        text = self.rng.choice(("\n", "\r\n", "\x1b[2K\r")) + FORGED_LOG_LINE
        msg = mavlink.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, text.encode("ascii")[:50])
        return Hostile("log_injection", self._pack(msg, sysid, MAV_COMP_ID_AUTOPILOT1, v1))

    # -- hostile content for the team bus ---------------------------------------------

    def _share(self, sysid: int, name: bytes, t_us: int, x: float, y: float, z: float, v1: bool = False,
               rest: tuple[float, float, float, float] = (0.0, 2.0, 0.0, 1.0), array_id: int = 1) -> bytes:
        """A share (DEBUG_FLOAT_ARRAY): angle x, rate y, radius z; rest = radial speed, height, climb, flags."""
        if v1:  # MAVLink 1 cannot carry it (id 350): the old share, DEBUG_VECT, which nothing reads now
            return self._pack(mavlink.MAVLink_debug_vect_message(name, t_us, x, y, z), sysid, MAV_COMP_ID_ONBOARD_COMPUTER, v1)
        data = [x, y, z, *rest] + [0.0] * 51
        return self._pack(mavlink.MAVLink_debug_float_array_message(t_us, name, array_id, data), sysid, MAV_COMP_ID_ONBOARD_COMPUTER, v1)

    def _stamp64(self) -> int:
        return self.rng.choice(U64_STAMPS + (self.rng.randrange(2**64),))

    def absurd_share(self, sysid: int, v1: bool = False) -> bytes:
        """Team name right, values absurd: angle beyond 2pi, rate beyond 10 rad/s, radius < 0 or huge."""
        x, y, z = self.rng.uniform(0, 6.28), self.rng.uniform(-0.3, 0.3), self.rng.uniform(1, 3)
        rest = [0.0, 2.0, 0.0]  # radial speed, height, climb
        which = self.rng.randrange(4)
        if which == 0:
            x = self.rng.choice((7.0, -7.0, 1e5, 1e38, -3.4e38, 100.0))
        elif which == 1:
            y = self.rng.choice((11.0, -50.0, 1e38, -1e20))
        elif which == 2:
            z = self.rng.choice((-0.001, -2.0, 1e5, 1e38, -1e38))
        else:
            rest[self.rng.randrange(3)] = self.rng.choice((-1e5, 1e38, -3.4e38, 2e4))  # beyond speed and height alike
        return self._share(sysid, self.team.encode(), self._stamp64(), x, y, z, v1, rest=(*rest, 1.0))

    def non_finite_share(self, sysid: int, v1: bool = False) -> bytes:
        if not v1 and self.rng.random() < 0.3:  # raw bits: every NaN and infinity pattern, in the first six data slots
            # (the seventh, the flags, is its own check: share_bad_flags)
            head = struct.pack("<QH", self._stamp64(), 1) + self.team.encode().ljust(10, b"\0")
            data = b"".join(struct.pack("<I", self.rng.choice(NON_FINITE_BITS)) if self.rng.random() < 0.5 else struct.pack("<f", self._f())
                            for _ in range(6))
            if all(math.isfinite(v) for k, v in enumerate(struct.unpack("<6f", data)) if k != 4):  # a NaN height alone: "not known"
                data = struct.pack("<I", NON_FINITE_BITS[0]) + data[4:]
            return frame_v2(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, head + data + struct.pack("<f", 1.0), sysid, MAV_COMP_ID_ONBOARD_COMPUTER)
        vals = [self.rng.uniform(0, 6), 0.15, 2.0, 0.0, 2.0, 0.0]
        for i in self.rng.sample(range(6), self.rng.randint(1, 3)):
            vals[i] = self.rng.choice(NON_FINITE) if i != 4 else math.inf * self.rng.choice((1, -1))  # a NaN height: not known
        return self._share(sysid, self.team.encode(), self._stamp64(), *vals[:3], v1=v1, rest=(vals[3], vals[4], vals[5], 1.0))

    def bus_content(self, v1: bool = False) -> Hostile:
        r = self.rng.random()
        mate = self.rng.choice(self.sysids + (4, 9, 250))
        if r < 0.22:
            return Hostile("non_finite", self.non_finite_share(mate, v1))
        if r < 0.44:
            return Hostile("out_of_range", self.absurd_share(mate, v1))
        if r < 0.56:  # a team member's own sysid with garbage: own echo to it, absurd to the others
            s = self.rng.choice(self.sysids)
            return Hostile("own_identity", self.absurd_share(s, v1) if self.rng.random() < 0.5 else self.non_finite_share(s, v1))
        if r < 0.82:  # another team (or a mangled name): plausible values, not ours
            name = self.rng.choice((b"", b"encircl", b"ENCIRCLE", b"encircle2", b"\xff\xfe\x00", b"encircle\x01",
                                    b"other", bytes(self.rng.randrange(1, 256) for _ in range(10))))
            if name.split(b"\0")[0] == self.team.encode():
                name = b"x" + name
            return Hostile("wrong_team", self._share(mate, name[:10], self._stamp64(), self.rng.uniform(0, 6), 0.15, 2.0, v1))
        # messages that have no business on the team bus
        pos = self.position_non_finite(mate, v1=True) if v1 else self._position(mate, [self._f() for _ in range(6)])
        msg = mavlink.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, 0, 4, 3)
        return Hostile("other_message", self.rng.choice((pos, self._pack(msg, mate, 1, v1))))

    # -- hostile content for the emulated vehicle ---------------------------------------

    def _setpoint(self, src: int, target: int, values: list[float], frame: int = 1, mask: int = 0x0DF8, v1: bool = False) -> bytes:
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            self.rng.randrange(2**32), target, 1, frame, mask, *values[:6], 0.0, 0.0, 0.0, 0.0, 0.0)
        return self._pack(msg, src, MAV_COMP_ID_ONBOARD_COMPUTER, v1)

    def emulator_content(self, sysid: int, v1: bool = False) -> Hostile:
        r = self.rng.random()
        src = self.rng.choice((sysid, 255, self._other_sysid()))
        if r < 0.3:  # for this vehicle (or broadcast), NaN/inf in a used field
            vals = [self._f(), self._f(), -2.0, 0.0, 0.0, 0.0]
            for i in self.rng.sample(range(5), self.rng.randint(1, 5)):
                vals[i] = self.rng.choice(NON_FINITE)
            return Hostile("non_finite", self._setpoint(src, self.rng.choice((sysid, 0)), vals, v1=v1))
        if r < 0.6:  # for another vehicle: setpoints anywhere, mode changes, disarm
            tgt = self._other_sysid(sysid)
            if self.rng.random() < 0.5:
                vals = [self.rng.choice((self._f(), 1e38, -3.4e38, NAN)) for _ in range(6)]
                return Hostile("wrong_target", self._setpoint(src, tgt, vals, v1=v1))
            cmd = self.rng.choice((M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_LAND, M.MAV_CMD_SET_MESSAGE_INTERVAL))
            params = [self.rng.choice((0.0, 1.0, 21196.0, NAN, INF, 1e38)) for _ in range(7)]
            msg = mavlink.MAVLink_command_long_message(tgt, 1, cmd, 0, *params)
            return Hostile("wrong_target", self._pack(msg, src, 190, v1))
        if r < 0.8:  # for this vehicle, a command it does not know, params non-finite
            cmd = self.rng.choice((0, 1, 60000, 65535, 31000, 2600))
            params = [self.rng.choice((NAN, INF, -INF, 1e38, 0.0)) for _ in range(7)]
            msg = mavlink.MAVLink_command_long_message(sysid, 1, cmd, self.rng.randrange(256), *params)
            return Hostile("unsupported_command", self._pack(msg, src, 190, v1))
        # for this vehicle, finite, but in a frame or type mask it does not fly
        vals = [self.rng.choice((self._f(), 1e38, -1e38)) for _ in range(6)]
        if self.rng.random() < 0.5:
            return Hostile("bad_frame", self._setpoint(src, sysid, vals, frame=self.rng.choice((0, 5, 8, 12, 255)), v1=v1))
        # (not 0: nothing ignored is position + velocity + acceleration + yaw, which both autopilots fly;
        # 0x0007 is velocity + acceleration without a position, which the emulator does not)
        return Hostile("bad_frame", self._setpoint(src, sysid, vals, mask=self.rng.choice((0x0007, 0x0FFF, 0b110111000111, 0xFFFF)), v1=v1))

    # -- corruption of any frame -------------------------------------------------------

    def templates(self, kind: str, sysid: int) -> list[bytes]:
        """Well-formed frames a target would take as they are (cut or flipped, it must not)."""
        key = (kind, sysid)
        if key not in self._templates:
            if kind == "vehicle":
                t = [self._position(sysid, [2.0, 0.5, -2.0, 0.1, 0.3, 0.0], 123_456),
                     self._pack(mavlink.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, 0, 4, 3), sysid, 1),
                     self._pack(mavlink.MAVLink_command_ack_message(176, 0, 0, 0, sysid, 191), sysid, 1),
                     self._pack(mavlink.MAVLink_gps_global_origin_message(473977420, 85455940, 488000, 0), sysid, 1)]
            elif kind == "bus":
                t = [self._share(s, self.team.encode(), 123_456_789, 1.0, 0.15, 2.0) for s in self.sysids]
            else:
                t = [self._setpoint(sysid, sysid, [40.0, -40.0, -2.0, 0.0, 0.0, 0.0]),
                     self._pack(mavlink.MAVLink_command_long_message(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0), sysid, 191)]
            self._templates[key] = t
        return self._templates[key]

    def truncated(self, kind: str, sysid: int) -> bytes:
        """The next template cut at the next length (1 .. len-1): every length of every template in turn."""
        key = (kind, sysid)
        templates = self.templates(kind, sysid)
        i, cut = self._cuts.get(key, (0, 1))
        frame = templates[i % len(templates)]
        self._cuts[key] = (i, cut + 1) if cut + 1 < len(frame) else (i + 1, 1)
        return frame[:cut]

    def bitflip(self, kind: str, sysid: int) -> bytes:
        frame = bytearray(self.rng.choice(self.templates(kind, sysid)))
        while True:
            flipped = bytearray(frame)
            for _ in range(self.rng.randint(1, 3)):
                i = self.rng.randrange(len(flipped))
                flipped[i] ^= 1 << self.rng.randrange(8)
            if not crc_valid(bytes(flipped)):
                return bytes(flipped)

    def random_bytes(self) -> bytes:
        n = self.rng.choice(RANDOM_LENGTHS)
        data = bytearray(self.rng.randbytes(n))
        if n and self.rng.random() < 0.4:
            data[0] = self.rng.choice((0xFD, 0xFE))  # look like the start of a frame
        if n > 40 and self.rng.random() < 0.2:
            for _ in range(self.rng.randint(1, 8)):  # and contain more frame starts
                data[self.rng.randrange(n)] = 0xFD
        return bytes(data)

    def unknown_msgid(self, sysid: int) -> bytes:
        if self.rng.random() < 0.3:  # a known id with the wrong CRC_EXTRA: a dialect mismatch
            msgid = self.rng.choice((0, 32, 84, 250, 76))
            extra = (mavlink.mavlink_map[msgid].crc_extra + self.rng.randint(1, 255)) % 256
        else:
            while True:
                msgid = self.rng.choice((self.rng.randrange(2**24), 10000 + self.rng.randrange(1000), 0xFFFFFF, 1, 2, 3))
                if msgid not in mavlink.mavlink_map:
                    break
            extra = self.rng.randrange(256)
        payload = self.rng.randbytes(self.rng.randint(1, 255))
        return frame_v2(msgid, payload, sysid, self.rng.randrange(256), self.rng.randrange(256), crc_extra=extra)

    # -- per target ---------------------------------------------------------------------

    def _corrupt(self, kind: str, sysid: int, content) -> Hostile:
        r = self.rng.random()
        if r < 0.18:
            return Hostile("random_bytes", self.random_bytes())
        if r < 0.36:
            return Hostile("truncated", self.truncated(kind, sysid))
        if r < 0.52:
            return Hostile("bitflip", self.bitflip(kind, sysid))
        if r < 0.60:
            v1 = content(v1=True)
            if self.rng.random() < 0.3:  # a MAVLink 1 frame cut short
                return Hostile("mavlink1", v1.data[: self.rng.randrange(1, len(v1.data))])
            return Hostile("mavlink1", v1.data)
        if r < 0.68:
            return Hostile("unknown_msgid", self.unknown_msgid(sysid))
        if r < 0.76:
            parts = []
            for _ in range(self.rng.randint(2, 6)):
                q = self.rng.random()
                parts.append(content().data if q < 0.5 else self.unknown_msgid(sysid) if q < 0.7
                             else self.bitflip(kind, sysid) if q < 0.85 else self.rng.randbytes(self.rng.randint(1, 30)))
            if self.rng.random() < 0.3:
                parts.append(self.truncated(kind, sysid))
            return Hostile("multi_frame", b"".join(parts))
        return content()

    def vehicle_link(self, sysid: int) -> Hostile:
        return self._corrupt("vehicle", sysid, lambda v1=False: self.vehicle_content(sysid, v1))

    def team_bus(self) -> Hostile:
        return self._corrupt("bus", self.rng.choice(self.sysids), self.bus_content)

    def emulator(self, sysid: int) -> Hostile:
        return self._corrupt("emulator", sysid, lambda v1=False: self.emulator_content(sysid, v1))

    def flood(self, kind: str, sysid: int, n: int) -> list[bytes]:
        """``n`` small hostile frames of one kind, to be sent as fast as the socket takes them."""
        if kind == "vehicle":  # another system's heartbeats: counted heartbeat_not_autopilot
            msg = mavlink.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, 0, 4, 3)
            return [self._pack(msg, self._other_sysid(sysid), 1) for _ in range(n)]
        if kind == "bus":  # another team's shares: counted other_team
            return [self._share(self.rng.choice(self.sysids), b"flood", k, 1.0, 0.15, 2.0) for k in range(n)]
        return [self._setpoint(255, self._other_sysid(sysid), [1e38, 1e38, 1e38, 0, 0, 0]) for _ in range(n)]  # setpoint_wrong_target
