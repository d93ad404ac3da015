"""The autopilot's word on its own estimate: ArduPilot's EKF_STATUS_REPORT (id 193).

EKF_STATUS_REPORT is an ardupilotmega message; the companion speaks the common dialect (the
ardupilotmega module alone costs ~50 ms to import, at every daemon's start).  So this module
defines that one message on the common dialect (the fields, wire order and CRC extra 71 of
ardupilotmega.xml) and adds it to common's message table, where id 193 is unused: pymavlink then
checks its CRC like any other.  ``EkfStatus`` carries the flags and the innovations (ArduPilot
reports the square roots of its test ratios as "variances"); a non-finite one is dropped and
counted (``non_finite``).  What the companion makes of it: ``companion.control.estimate``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from companion.link.messages.base import Decoder, EncoderBase, finite, mavlink

MAVLINK_MSG_ID_EKF_STATUS_REPORT = 193


class _EkfStatusReportMessage(mavlink.MAVLink_message):
    """EKF_STATUS_REPORT as ardupilotmega.xml defines it."""

    id = MAVLINK_MSG_ID_EKF_STATUS_REPORT
    msgname = "EKF_STATUS_REPORT"
    fieldnames = ["flags", "velocity_variance", "pos_horiz_variance", "pos_vert_variance", "compass_variance",
                  "terrain_alt_variance", "airspeed_variance"]
    ordered_fieldnames = ["velocity_variance", "pos_horiz_variance", "pos_vert_variance", "compass_variance",
                          "terrain_alt_variance", "flags", "airspeed_variance"]
    fieldtypes = ["uint16_t", "float", "float", "float", "float", "float", "float"]
    fielddisplays_by_name: dict[str, str] = {"flags": "bitmask"}
    fieldenums_by_name: dict[str, str] = {}
    fieldunits_by_name: dict[str, str] = {}
    native_format = bytearray(b"<fffffHf")
    orders = [5, 0, 1, 2, 3, 4, 6]
    lengths = [1, 1, 1, 1, 1, 1, 1]
    array_lengths = [0, 0, 0, 0, 0, 0, 0]
    crc_extra = 71
    unpacker = struct.Struct("<fffffHf")
    instance_field = None
    instance_offset = -1

    def __init__(self, flags: int, velocity_variance: float, pos_horiz_variance: float, pos_vert_variance: float,
                 compass_variance: float, terrain_alt_variance: float, airspeed_variance: float = 0.0) -> None:
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = self.instance_field
        self._instance_offset = self.instance_offset
        self.flags = flags
        self.velocity_variance = velocity_variance
        self.pos_horiz_variance = pos_horiz_variance
        self.pos_vert_variance = pos_vert_variance
        self.compass_variance = compass_variance
        self.terrain_alt_variance = terrain_alt_variance
        self.airspeed_variance = airspeed_variance

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(
            self.velocity_variance, self.pos_horiz_variance, self.pos_vert_variance, self.compass_variance,
            self.terrain_alt_variance, self.flags, self.airspeed_variance), force_mavlink1=force_mavlink1)


# common.xml leaves 193 free; another dialect's own class (ardupilotmega) is left as it is
mavlink.mavlink_map.setdefault(MAVLINK_MSG_ID_EKF_STATUS_REPORT, _EkfStatusReportMessage)


@dataclass(frozen=True)
class EkfStatus:
    """EKF_STATUS_REPORT: the EKF's flags (EKF_STATUS_FLAGS) and its innovations (square roots of test ratios)."""

    sysid: int
    compid: int
    flags: int
    velocity_innovation: float
    pos_horiz_innovation: float
    pos_vert_innovation: float


def _ekf_status(src: int, comp: int, m) -> EkfStatus | str:
    if not finite(m.velocity_variance, m.pos_horiz_variance, m.pos_vert_variance):
        return "non_finite"
    return EkfStatus(src, comp, int(m.flags), m.velocity_variance, m.pos_horiz_variance, m.pos_vert_variance)


DECODERS: dict[str, Decoder] = {
    "EKF_STATUS_REPORT": _ekf_status,
}


class EstimatorEncoders(EncoderBase):
    def ekf_status(self, flags: int, pos_horiz_innovation: float, velocity_innovation: float = 0.0,
                   pos_vert_innovation: float = 0.0) -> bytes:
        """EKF_STATUS_REPORT (an emulated ArduPilot's, a test's)."""
        return self._pack(_EkfStatusReportMessage(flags & 0xFFFF, velocity_innovation, pos_horiz_innovation,
                                                            pos_vert_innovation, 0.0, 0.0))
