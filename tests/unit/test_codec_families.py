"""The codec's message families (companion.link.messages): each one registered, re-exported, and its
frames the bytes they were when the codec was split into families (the wire format must not move)."""

from __future__ import annotations

import ast
import hashlib
import importlib
import inspect
import math
from pathlib import Path

import pytest

from companion.link import codec, messages
from companion.link.codec import Codec, NorthEast
from companion.link.messages.base import EncoderBase

MESSAGES = Path(messages.__file__).parent
NOT_FAMILIES = {"__init__", "base", "points"}  # what the families share
KEY = bytes(range(32))


def family_modules() -> list[str]:
    return sorted(p.stem for p in MESSAGES.glob("*.py") if p.stem not in NOT_FAMILIES)


def test_every_module_of_the_package_is_a_registered_family_with_its_encoders_on_the_codec():
    assert sorted(f.__name__.rpartition(".")[2] for f in messages.FAMILIES) == family_modules()
    for name in family_modules():
        module = importlib.import_module(f"companion.link.messages.{name}")
        assert isinstance(module.DECODERS, dict), name
        encoders = [c for c in vars(module).values()
                    if inspect.isclass(c) and issubclass(c, EncoderBase) and c is not EncoderBase and c.__module__ == module.__name__]
        assert len(encoders) == 1, (name, encoders)
        assert encoders[0] in Codec.__mro__, f"{encoders[0].__name__} is not among messages.Encoders' bases"


def test_no_message_is_decoded_by_two_families():
    claimed = [n for f in messages.FAMILIES for n in f.DECODERS]
    assert len(claimed) == len(set(claimed)) == len(messages.DECODERS)


@pytest.mark.parametrize("name", sorted(family_modules() + ["points"]))
def test_what_a_family_defines_is_importable_from_the_codec(name):
    """Callers import the wire format from companion.link.codec only."""
    module = importlib.import_module(f"companion.link.messages.{name}")
    tree = ast.parse(Path(module.__file__).read_text())
    defined = set()
    for node in tree.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            defined.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                defined |= {n.id for n in ast.walk(target) if isinstance(n, ast.Name)}
    public = {n for n in defined if not n.startswith("_") and n != "DECODERS" and not n.endswith("Encoders")}
    public -= {"is_team_mission", "decode_team_mission"}  # the commands family's, for a COMMAND_INT that is the team mission
    missing = sorted(n for n in public if getattr(codec, n, None) is not getattr(module, n))
    assert missing == []


# Each encoder's frame below: the first 16 hex digits of its SHA-256, as the codec made it before the split.
PINNED = {
    "heartbeat": "0ed8012379f686c5",
    "sys_status": "587da93921b6eb62",
    "autopilot_version": "e587602e55f73b99",
    "timesync": "27666a95e01f2ccf",
    "statustext": "0fad6664a91931f8",
    "statustexts": "4768cf5634e9cccc",
    "local_position": "2aed5403b582b262",
    "position_target": "06afc037fce49063",
    "global_position": "d8b6a0d3b68e2e02",
    "follow_target": "4fa5bab43cfae1cd",
    "home_position": "74eccbedbe5e93f9",
    "gps_global_origin": "fedb93b78c8a4839",
    "command_long": "e24084f8a211c392",
    "command_int": "4fa3ebd4498d2479",
    "command_ack": "0b986af0fee4ab75",
    "param_request_list": "ced311f74c7a6e80",
    "param_request_read": "a86642b243f2d363",
    "param_set": "648d5a58a308d10d",
    "param_value": "56d6d12bf03bb489",
    "param_error": "2063d11ec5c9b108",
    "team_mission": "1533d9906fe17187",
    # added after the split: as when they were added
    "rc_override": "7ff7ee7ed1f8cae0",  # the lab's pilot (companion sitl's rc event)
    "team_share": "4148450530776f06",  # the share became a DEBUG_FLOAT_ARRAY with height and flags (issue 19)
    "ftp": "cfeae48e026a2a98",
    "ftp_nak": "413e4bd43502a600",
    "ekf_status": "9b82479123e19381",  # ArduPilot's EKF_STATUS_REPORT, defined on the common dialect (issue 19, item 2)
}


def fresh() -> Codec:
    """A signed codec at a fixed wall-clock time: every frame it packs first is the same bytes."""
    return Codec(7, 191, KEY, link_id=3, clock=lambda: 1.7e9)


def frames() -> dict[str, bytes]:
    return {
        "heartbeat": fresh().heartbeat(2, 12, 129, codec.px4_custom_mode(codec.PX4_MAIN_OFFBOARD), 4),
        "sys_status": fresh().sys_status(42),
        "autopilot_version": fresh().autopilot_version(0xFFFF, 1234),
        "timesync": fresh().timesync(987654321, 123456789),
        "statustext": fresh().statustext("hello"),
        "statustexts": b"".join(fresh().statustexts("y" * 100, 3)),
        "local_position": fresh().local_position(2**33 + 5, 1.5, -2.25, -3.0, 0.1, 0.2, 0.3),
        "position_target": fresh().position_target(1234, 1, 1, 1.0, 2.0, -3.0, 0.5, 0.6, 0.7,
                                                   codec.TYPE_MASK_POSITION_VELOCITY_ACCEL, 0.01, 0.02, 0.03),
        "global_position": fresh().global_position(1000, 47.39, 8.54, 500.0, 10.0, 1.0, -400.0, 0.1, heading_deg=-45.0),
        "follow_target": fresh().follow_target(777, 47.39, 8.54, 12.0, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3)),
        "home_position": fresh().home_position(473977420, 85455940, 488000, 1.0, 2.0, 3.0),
        "gps_global_origin": fresh().gps_global_origin(47.39, 8.54, 488.0, 5),
        "command_long": fresh().command_long(1, 191, codec.MAV_CMD_DO_ORBIT, 2.0, 0.5, 0, 0, math.nan, math.nan, confirmation=2),
        "command_int": fresh().command_int(1, 191, codec.MAV_CMD_DO_ORBIT, codec.MAV_FRAME_GLOBAL, 2.0, 0.3, 0, 0, 473977420, 85455940),
        "command_ack": fresh().command_ack(codec.MAV_CMD_DO_ORBIT, 0, 255, 190, 7),
        "rc_override": fresh().rc_override(1, (1500, 1420, 1500, 1500)),
        "param_request_list": fresh().param_request_list(1, 191),
        "param_request_read": fresh().param_request_read(1, 191, "ENC_RADIUS"),
        "param_set": fresh().param_set(1, 191, "ENC_FOLLOW", 3, codec.MAV_PARAM_TYPE_INT32),
        "param_value": fresh().param_value("ENC_RADIUS", 2.5, codec.MAV_PARAM_TYPE_REAL32, 4, 0),
        "param_error": fresh().param_error(255, 190, "ENC_MIS_SEQ", 3, 4),
        "team_share": fresh().team_share("encircle", 10**12, 1.0, 0.15, 2.0, radial_speed_m_s=-0.25, up_m=2.0,
                                         climb_m_s=0.5, in_formation=False),
        "team_mission": fresh().team_mission(seq=5, origin_sysid=2, radius_m=3.0, rate_rad_s=-0.2, follow_sysid=9,
                                             target=NorthEast(1.25, -3.5)),
        "ftp": fresh().ftp(7, 191, 41, codec.FTP_OP_OPEN_FILE_RO, b"@PARAM/param.pck", session=3),
        "ekf_status": fresh().ekf_status(831, 0.72, 0.1, 0.01),
        "ftp_nak": fresh().ftp_nak(codec.FtpMessage(255, 190, 0, 7, 191, 41, 3, codec.FTP_OP_OPEN_FILE_RO, 0, 0, 0, b"@PARAM/param.pck"),
                                   codec.FTP_ERR_UNKNOWN_COMMAND),
    }


def encoder_methods() -> set[str]:
    return {name for cls in messages.Encoders.__mro__ if cls.__module__.startswith("companion.link.messages.")
            for name, v in vars(cls).items() if inspect.isfunction(v) and not name.startswith("_")}


def test_every_encoder_has_its_frame_pinned():
    """A new encoder (a new family's) adds its frame to ``frames`` and its digest to ``PINNED``."""
    assert set(frames()) == set(PINNED) == encoder_methods()


def test_every_encoder_sends_the_bytes_it_did_before_the_split():
    got = {name: hashlib.sha256(frame).hexdigest()[:16] for name, frame in frames().items()}
    assert {n: d for n, d in got.items() if d != PINNED.get(n)} == {}


def test_ekf_status_report_on_the_common_dialect_is_ardupilotmegas_message_byte_for_byte():
    """The one ardupilotmega message the companion defines itself (``messages.estimator``): the
    frame is what pymavlink's own ardupilotmega dialect packs, and each side decodes the other's."""
    from pymavlink.dialects.v20 import ardupilotmega as apm

    ours = fresh().ekf_status(831, 0.72, 0.1, 0.01)
    theirs = fresh()._pack(apm.MAVLink_ekf_status_report_message(831, 0.1, 0.72, 0.01, 0.0, 0.0))
    assert ours == theirs
    for dialect in ("common", "ardupilotmega"):
        (got,) = Codec(1, 191, KEY, clock=lambda: 1.7e9, dialect=dialect).decode(ours)
        assert isinstance(got, codec.EkfStatus)
        assert (got.flags, round(got.pos_horiz_innovation, 5), round(got.velocity_innovation, 5)) == (831, 0.72, 0.1)
