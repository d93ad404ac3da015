"""The team bus: each vehicle's share (DEBUG_VECT) and the team's mission (a COMMAND_INT).

Team bus message
----------------
One DEBUG_FLOAT_ARRAY per control cycle, from (sysid, component 191), from
the vehicle's first position sample to its last, in the formation or not
(a vehicle taking off, handed to its pilot, returning or landed shares
too, so its teammates keep their distance from where it really is):
``name`` = team name (<= 10 chars), ``time_usec`` = sender's control clock
(its vehicle's boot time) in microseconds, ``array_id`` = the share's
format (``SHARE_FORMAT`` = 1; any other is dropped), ``data`` =

    [0] angle around the target [rad]      [1] angular rate [rad/s]
    [2] radius [m]                          [3] radial speed [m/s]
    [4] height above the vehicle's own local origin, up [m] (NaN: not known)
    [5] climb rate, up [m/s]                [6] flags (an integer: SHARE_*)

all about the target and relative to its motion.  ``SHARE_IN_FORMATION``:
the vehicle flies the circle with the team (only such a share is spaced
around by the formation law; every share is kept clear of by the
separation cells).  ``SHARE_IN_DOUBT``: the vehicle's own horizontal
estimate is in doubt (its estimator reported trouble, or its position
jumped: ``companion.control.estimate``), so where it says it is may be
metres off; its height (barometric) still holds.  DEBUG_FLOAT_ARRAY is a common-dialect message every
router and GCS passes through, carries the whole share atomically (MAVLink 2
trims its trailing zeros: 48 bytes of payload) and is addressed by name, so
several teams can share one network.  A share whose flags are not an integer
in 0..255 or whose format is not ``SHARE_FORMAT`` is dropped and counted
(``share_bad_flags``, ``share_bad_format``); ranges are checked by the
teammate table (``companion.team``).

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
counted (``mission_*``).  Its COMMAND_INT is told from a command by
``is_team_mission`` (``companion.link.messages.commands`` decodes COMMAND_INT).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.link.messages.base import Decoder, EncoderBase, M, field_text, finite
from companion.link.messages.points import MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED, LatLon, NorthEast, xy_location, xy_of

TEAM_MISSION_COMMAND = M.MAV_CMD_USER_1  # 31010
SHARE_FORMAT = 1  # DEBUG_FLOAT_ARRAY.array_id of a share (module docstring)
SHARE_IN_FORMATION = 1  # flags: the sender flies the circle with the team
SHARE_IN_DOUBT = 2  # flags: the sender's horizontal position estimate is in doubt
_FLAGS_MAX = 255
# data[] slots of a share
_ANGLE, _RATE, _RADIUS, _RADIAL_SPEED, _UP, _CLIMB, _FLAGS = range(7)
TEAM_MISSION_MAX_SEQ = 2**24 - 1  # a float32 param holds every integer up to here exactly


@dataclass(frozen=True)
class TeamShare:
    """One teammate's share on the team bus (DEBUG_FLOAT_ARRAY, see module docstring)."""

    sysid: int
    team: str
    time_usec: int
    angle_rad: float
    rate_rad_s: float
    radius_m: float
    radial_speed_m_s: float = 0.0
    up_m: float | None = None  # height above its local origin; None: not known (an obstacle at every height)
    climb_m_s: float = 0.0
    in_formation: bool = True
    in_doubt: bool = False  # its horizontal estimate is in doubt (SHARE_IN_DOUBT)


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


def is_team_mission(m) -> bool:
    """Is this COMMAND_INT the team bus mission (``MAV_CMD_USER_1`` to system 0, component 0)?"""
    return m.command == TEAM_MISSION_COMMAND and m.target_system == 0 and m.target_component == 0


def decode_team_mission(src: int, comp: int, m) -> TeamMission | str:
    """A teammate's COMMAND_INT MAV_CMD_USER_1 (module docstring), or why it is garbage."""
    if not finite(m.param1, m.param2, m.param3, m.param4):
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


def _decode_share(src: int, comp: int, m) -> TeamShare | str:
    """A teammate's DEBUG_FLOAT_ARRAY share (module docstring), or why it is garbage."""
    if m.array_id != SHARE_FORMAT:
        return "share_bad_format"
    d = m.data
    flags = d[_FLAGS]
    if not (math.isfinite(flags) and flags.is_integer() and 0 <= flags <= _FLAGS_MAX):
        return "share_bad_flags"
    up = d[_UP]
    return TeamShare(src, field_text(m.name), m.time_usec, d[_ANGLE], d[_RATE], d[_RADIUS],
                     d[_RADIAL_SPEED], None if math.isnan(up) else up, d[_CLIMB],
                     bool(int(flags) & SHARE_IN_FORMATION), bool(int(flags) & SHARE_IN_DOUBT))


DECODERS: dict[str, Decoder] = {
    "DEBUG_FLOAT_ARRAY": _decode_share,
}


class TeamEncoders(EncoderBase):
    def team_share(self, team: str, time_usec: int, angle_rad: float, rate_rad_s: float, radius_m: float, *,
                   radial_speed_m_s: float = 0.0, up_m: float | None = None, climb_m_s: float = 0.0,
                   in_formation: bool = True, in_doubt: bool = False) -> bytes:
        """A share (module docstring); ``up_m`` None goes out as NaN: the height is not known."""
        data = [0.0] * 58
        data[_ANGLE], data[_RATE], data[_RADIUS] = angle_rad, rate_rad_s, radius_m
        data[_RADIAL_SPEED], data[_CLIMB] = radial_speed_m_s, climb_m_s
        data[_UP] = math.nan if up_m is None else up_m
        data[_FLAGS] = float((SHARE_IN_FORMATION if in_formation else 0) | (SHARE_IN_DOUBT if in_doubt else 0))
        return self._pack(self.mav.debug_float_array_encode(time_usec, team.encode("ascii")[:10], SHARE_FORMAT, data))

    def team_mission(self, *, seq: int, origin_sysid: int, radius_m: float, rate_rad_s: float, follow_sysid: int,
                     target: LatLon | NorthEast) -> bytes:
        """The team bus mission (module docstring); ``ValueError`` for one a teammate would drop."""
        if not (isinstance(seq, int) and 0 <= seq <= TEAM_MISSION_MAX_SEQ):
            raise ValueError(f"mission seq must be an integer in 0..{TEAM_MISSION_MAX_SEQ}, got {seq!r}")
        if not (1 <= origin_sysid <= 255 and 0 <= follow_sysid <= 255):
            raise ValueError(f"origin sysid must be 1-255 and follow sysid 0-255, got {origin_sysid}, {follow_sysid}")
        if not (finite(radius_m, rate_rad_s) and radius_m > 0):
            raise ValueError(f"mission radius must be > 0 and rate finite, got {radius_m!r}, {rate_rad_s!r}")
        frame, x, y = xy_of(target)
        # COMMAND_INT: target 0/0, current = the origin, autocontinue 0, z 0
        return self._pack(self.mav.command_int_encode(0, 0, frame, TEAM_MISSION_COMMAND, origin_sysid, 0,
                                                      radius_m, rate_rad_s, float(follow_sysid), float(seq), x, y, 0.0))
