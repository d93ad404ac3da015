"""The MAVLink messages the companion speaks, one module a family; ``companion.link.codec`` frames them.

Each family module holds, for its messages: the wire format (its docstring), the typed
dataclasses, ``DECODERS`` (message name -> decoder: ``(sysid, compid, message)`` -> the typed
message, or the reason it is dropped, counted) and an encoder mixin (``<Family>Encoders``: methods
that build a message with ``self.mav`` and return ``self._pack(message)``, the frame).
``companion.link.messages.base`` is what they share.

* ``system``    HEARTBEAT (and the autopilots' modes), STATUSTEXT, SYS_STATUS, AUTOPILOT_VERSION, TIMESYNC
* ``position``  LOCAL_POSITION_NED, SET_POSITION_TARGET_LOCAL_NED, GLOBAL_POSITION_INT, GPS_GLOBAL_ORIGIN,
                HOME_POSITION, FOLLOW_TARGET, a simulator's ground truth (HIL_STATE_QUATERNION, SIMSTATE, SIM_STATE)
* ``commands``  COMMAND_LONG, COMMAND_INT, COMMAND_ACK (the live missions' DO_ORBIT, DO_FOLLOW)
* ``params``    PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET, PARAM_VALUE, PARAM_ERROR
* ``team``      the team bus: DEBUG_FLOAT_ARRAY shares, the team mission (a COMMAND_INT)
* ``ftp``       FILE_TRANSFER_PROTOCOL (MAVLink FTP): requests, and the NAK of a component without files
* ``estimator`` EKF_STATUS_REPORT (ArduPilot's, defined here on the common dialect)
* ``points``    (not a family) a point as COMMAND_INT's x/y carry it

Adding a family (say MAVLink FTP, FILE_TRANSFER_PROTOCOL):

1. a module here (``ftp.py``) with its docstring, dataclasses, ``DECODERS`` and one
   ``FtpEncoders(EncoderBase)``;
2. the module in ``FAMILIES`` and ``ftp.FtpEncoders`` among ``Encoders``' bases, below;
3. its public names re-exported by ``companion.link.codec`` (callers import from there);
4. each new encoder's frame and digest in tests/unit/test_codec_families.py (``frames``, ``PINNED``).

That test fails until all four are done.  A message no family decodes reaches callers as
``companion.link.codec.Other``.
"""

from __future__ import annotations

from companion.link.messages import commands, estimator, ftp, params, position, system, team
from companion.link.messages.base import Decoder

FAMILIES = (system, position, commands, params, team, ftp, estimator)


def _decoders() -> dict[str, Decoder]:
    table: dict[str, Decoder] = {}
    for family in FAMILIES:
        for name, decoder in family.DECODERS.items():
            if name in table:
                raise ValueError(f"{name} is decoded by two families ({family.__name__} and another)")
            table[name] = decoder
    return table


# Every family's decoders, by message name (a name not here is ``companion.link.codec.Other``).
DECODERS = _decoders()


class Encoders(system.SystemEncoders, position.PositionEncoders, commands.CommandEncoders, params.ParamEncoders,
               team.TeamEncoders, ftp.FtpEncoders, estimator.EstimatorEncoders):
    """Every family's encoders: the methods ``Codec`` sends with."""
