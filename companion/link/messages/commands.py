"""Commands: COMMAND_LONG, COMMAND_INT and COMMAND_ACK; the live missions' DO_ORBIT and DO_FOLLOW.

A ground station (``companion mission``: sysid 255, component 190) changes
the team's mission through component 191 of any one vehicle's sysid; that
daemon shares the update with its teammates (the team bus mission,
``companion.link.messages.team``).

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

A COMMAND_INT ``MAV_CMD_USER_1`` to system 0, component 0 is not a command
but the team bus mission (``TeamMission``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.link.messages import team
from companion.link.messages.base import Decoder, EncoderBase, M
from companion.link.messages.points import DEG_E7, LatLon, NorthEast, xy_location

# Live missions (module docstring).
GCS_SYSID = 255
MAV_COMP_ID_MISSIONPLANNER = M.MAV_COMP_ID_MISSIONPLANNER  # 190
MAV_CMD_DO_ORBIT = M.MAV_CMD_DO_ORBIT  # 34
MAV_CMD_DO_FOLLOW = M.MAV_CMD_DO_FOLLOW  # 32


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
        assert self.x is not None and self.y is not None  # a COMMAND_INT's frame, x and y come together (its decoder)
        return xy_location(self.frame, self.x, self.y)


@dataclass(frozen=True)
class CommandAck:
    sysid: int
    compid: int
    command: int
    result: int
    target_system: int
    target_component: int
    result_param2: int = 0  # live missions: the mission sequence number an accepted update became (0: not said)


def _command_long(src: int, comp: int, m) -> Command:
    return Command(
        src, comp, m.target_system, m.target_component, m.command,
        (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7), m.confirmation,
    )


def _command_int(src: int, comp: int, m) -> object:
    if team.is_team_mission(m):
        return team.decode_team_mission(src, comp, m)
    return Command(
        src, comp, m.target_system, m.target_component, m.command,
        (m.param1, m.param2, m.param3, m.param4, m.x / DEG_E7, m.y / DEG_E7, m.z), frame=m.frame, x=m.x, y=m.y,
    )


DECODERS: dict[str, Decoder] = {
    "COMMAND_LONG": _command_long,
    "COMMAND_INT": _command_int,
    "COMMAND_ACK": lambda src, comp, m: CommandAck(src, comp, m.command, m.result, m.target_system, m.target_component, m.result_param2),
}


class CommandEncoders(EncoderBase):
    def command_long(self, target_system: int, target_component: int, command: int, *params: float, confirmation: int = 0) -> bytes:
        p = list(params) + [0.0] * (7 - len(params))
        return self._pack(self.mav.command_long_encode(target_system, target_component, command, confirmation, *p[:7]))

    def rc_override(self, target_system: int, pwm_us: tuple[int, ...]) -> bytes:
        """RC_CHANNELS_OVERRIDE, channels 1.. as given (0: released to the radio; a ground station's, never the daemon's)."""
        ch = list(pwm_us)[:18] + [0] * (18 - min(len(pwm_us), 18))
        return self._pack(self.mav.rc_channels_override_encode(target_system, 1, *ch))

    def command_ack(self, command: int, result: int, target_system: int = 0, target_component: int = 0, result_param2: int = 0) -> bytes:
        return self._pack(self.mav.command_ack_encode(command, result, 0, result_param2, target_system, target_component))

    def command_int(self, target_system: int, target_component: int, command: int, frame: int,
                    param1: float = 0.0, param2: float = 0.0, param3: float = 0.0, param4: float = 0.0,
                    x: int = 0, y: int = 0, z: float = 0.0, current: int = 0, autocontinue: int = 0) -> bytes:
        return self._pack(self.mav.command_int_encode(target_system, target_component, frame, command, current, autocontinue,
                                                      param1, param2, param3, param4, x, y, z))
