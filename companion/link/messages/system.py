"""A system's identity and status: HEARTBEAT (with the autopilots' modes), STATUSTEXT, SYS_STATUS,
AUTOPILOT_VERSION, and TIMESYNC (the link's delay, ``companion.link.latency``)."""

from __future__ import annotations

from dataclasses import dataclass

from companion.link.messages.base import Decoder, EncoderBase, M, field_text

# Identity of an onboard computer.
MAV_COMP_ID_ONBOARD_COMPUTER = M.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
MAV_COMP_ID_AUTOPILOT1 = M.MAV_COMP_ID_AUTOPILOT1  # 1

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
class Timesync:
    """TIMESYNC: a request (``tc1_ns`` 0) or a reply (``tc1_ns``: the replier's clock when it got the
    request, ns; ``ts1_ns``: the request's own stamp, echoed)."""

    sysid: int
    compid: int
    tc1_ns: int
    ts1_ns: int


DECODERS: dict[str, Decoder] = {
    "HEARTBEAT": lambda src, comp, m: Heartbeat(src, comp, m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status),
    "STATUSTEXT": lambda src, comp, m: StatusText(
        src, comp, m.severity, field_text(m.text), getattr(m, "id", 0) or 0, getattr(m, "chunk_seq", 0) or 0),
    "TIMESYNC": lambda src, comp, m: Timesync(src, comp, m.tc1, m.ts1),
}


class SystemEncoders(EncoderBase):
    _text_id = 0  # the last chunked STATUSTEXT's id (the codec's own from its first chunked text on)

    def heartbeat(self, mav_type: int, autopilot: int, base_mode: int = 0, custom_mode: int = 0, system_status: int = M.MAV_STATE_ACTIVE) -> bytes:
        return self._pack(self.mav.heartbeat_encode(mav_type, autopilot, base_mode, custom_mode, system_status))

    def timesync(self, tc1_ns: int, ts1_ns: int) -> bytes:
        """TIMESYNC: ``tc1_ns`` 0 asks the peer to answer with its clock; a reply echoes ``ts1_ns``."""
        return self._pack(self.mav.timesync_encode(tc1_ns, ts1_ns))

    def sys_status(self, battery_remaining: int = 100) -> bytes:
        sensors = M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
        return self._pack(self.mav.sys_status_encode(sensors, sensors, sensors, 100, 12600, -1, battery_remaining, 0, 0, 0, 0, 0, 0))

    def autopilot_version(self, capabilities: int, uid: int) -> bytes:
        return self._pack(
            self.mav.autopilot_version_encode(capabilities, 0x010E0000, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, uid)
        )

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
