"""The live-mission wire format (companion.link.codec's docstring): parameters, DO_ORBIT/DO_FOLLOW,
the moving target's messages and the team bus mission, through real bytes; every rejection counted."""

from __future__ import annotations

import math
import struct

import pytest

from companion.link.codec import (
    GCS_SYSID, INT32_MAX, MAV_CMD_DO_FOLLOW, MAV_CMD_DO_ORBIT, MAV_COMP_ID_MISSIONPLANNER, MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, MISSION_PARAMS, TEAM_MISSION_COMMAND, TEAM_MISSION_MAX_SEQ, Codec,
    Command, CommandAck, FollowTarget, GlobalPosition, LatLon, M, NorthEast, ParamError, ParamRequestList,
    ParamRequestRead, ParamSet, ParamValue, TeamMission, xy_location, xy_of,
)

KEY = bytes(range(32))
NAN = math.nan
COMP = MAV_COMP_ID_ONBOARD_COMPUTER


def gcs(key: bytes | None = None) -> Codec:
    return Codec(GCS_SYSID, MAV_COMP_ID_MISSIONPLANNER, key)


def one(rx: Codec, frame: bytes):
    msgs = rx.decode(frame)
    assert len(msgs) == 1 and not rx.rx_errors, (msgs, rx.rx_errors)
    return msgs[0]


def f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


# -- parameters -------------------------------------------------------------------------


def test_the_parameter_table():
    assert [(p.name, p.param_type, p.read_only) for p in MISSION_PARAMS] == [
        ("ENC_RADIUS", MAV_PARAM_TYPE_REAL32, False), ("ENC_RATE", MAV_PARAM_TYPE_REAL32, False),
        ("ENC_FOLLOW", MAV_PARAM_TYPE_INT32, False), ("ENC_MIS_SEQ", MAV_PARAM_TYPE_INT32, True),
    ]
    assert all(len(p.name) <= 16 for p in MISSION_PARAMS)


def test_parameter_messages_round_trip():
    g, c = gcs(), Codec(3, COMP)
    assert one(c, g.param_request_list(3, COMP)) == ParamRequestList(GCS_SYSID, MAV_COMP_ID_MISSIONPLANNER, 3, COMP)
    assert one(c, g.param_request_read(3, COMP, "ENC_RATE")) == ParamRequestRead(GCS_SYSID, 190, 3, COMP, "ENC_RATE", -1)
    assert one(c, g.param_request_read(3, COMP, param_index=2)) == ParamRequestRead(GCS_SYSID, 190, 3, COMP, "", 2)
    assert one(c, g.param_set(3, COMP, "ENC_RATE", -0.15, MAV_PARAM_TYPE_REAL32)) == \
        ParamSet(GCS_SYSID, 190, 3, COMP, "ENC_RATE", f32(-0.15), MAV_PARAM_TYPE_REAL32)
    assert one(c, g.param_set(3, COMP, "ENC_FOLLOW", 200, MAV_PARAM_TYPE_INT32)).value == 200.0
    assert one(g, c.param_value("ENC_MIS_SEQ", 12345, MAV_PARAM_TYPE_INT32, 4, 3)) == \
        ParamValue(3, COMP, "ENC_MIS_SEQ", 12345.0, MAV_PARAM_TYPE_INT32, 4, 3)
    assert one(g, c.param_error(GCS_SYSID, 190, "ENC_MIS_SEQ", -1, M.MAV_PARAM_ERROR_READ_ONLY)) == \
        ParamError(3, COMP, GCS_SYSID, 190, "ENC_MIS_SEQ", -1, M.MAV_PARAM_ERROR_READ_ONLY)
    # a 16-character id fills the field without a NUL, and still comes back whole
    assert one(g, c.param_value("A" * 16, 1.0, MAV_PARAM_TYPE_REAL32, 1, 0)).param_id == "A" * 16
    with pytest.raises(ValueError):
        c.param_value("A" * 17, 1.0, MAV_PARAM_TYPE_REAL32, 1, 0)


@pytest.mark.parametrize("n", [0, 1, 7, 255, 2**20, -3])
def test_an_integer_parameter_sent_bytewise_reads_as_the_integer(n):
    """PX4-style bytewise encoding: the int32's bytes in the float's place (a subnormal, or NaN for -3)."""
    bytewise = struct.unpack("<f", struct.pack("<i", n))[0]
    c = Codec(3, COMP)
    assert one(c, gcs().param_set(3, COMP, "ENC_FOLLOW", bytewise, MAV_PARAM_TYPE_INT32)).value == n
    assert one(c, Codec(4, COMP).param_value("ENC_MIS_SEQ", bytewise, MAV_PARAM_TYPE_INT32, 4, 3)).value == n


@pytest.mark.parametrize("bad", [NAN, math.inf, -math.inf])
def test_a_non_finite_real_parameter_is_dropped_and_counted(bad):
    c = Codec(3, COMP)
    assert c.decode(gcs().param_set(3, COMP, "ENC_RADIUS", bad, MAV_PARAM_TYPE_REAL32)) == []
    assert c.decode(Codec(4, COMP).param_value("ENC_RATE", bad, MAV_PARAM_TYPE_REAL32, 4, 1)) == []
    assert c.rx_errors == {"non_finite": 2}


# -- commands ---------------------------------------------------------------------------


def test_command_int_carries_its_frame_and_raw_xy_and_keeps_the_scaled_params():
    cmd = one(Codec(3, COMP), gcs().command_int(3, COMP, MAV_CMD_DO_ORBIT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                 -5.0, 0.75, NAN, NAN, 473977420, 85455940, NAN))
    assert isinstance(cmd, Command) and (cmd.frame, cmd.x, cmd.y) == (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 473977420, 85455940)
    assert cmd.params[:2] == (-5.0, 0.75) and math.isnan(cmd.params[2]) and math.isnan(cmd.params[6])
    assert cmd.params[4:6] == (47.397742, 8.545594)  # what the users of params always got
    assert cmd.location() == LatLon(47.397742, 8.545594)


@pytest.mark.parametrize("frame", [0, 3, 5, 6, 10, 11])
def test_every_global_frame_reads_x_y_as_degrees_e7(frame):
    assert xy_location(frame, -337000000, -1799999999) == LatLon(-33.7, -179.9999999)


def test_local_ned_reads_x_y_as_metres_e4_and_int32_max_keeps_the_centre():
    cmd = one(Codec(3, COMP), gcs().command_int(3, COMP, MAV_CMD_DO_ORBIT, M.MAV_FRAME_LOCAL_NED, 3.0, NAN, x=12345, y=-2500000))
    assert cmd.location() == NorthEast(1.2345, -250.0)
    assert xy_location(M.MAV_FRAME_LOCAL_NED, INT32_MAX, INT32_MAX) is None
    assert xy_location(M.MAV_FRAME_GLOBAL, INT32_MAX, INT32_MAX) is None
    assert xy_of(NorthEast(1.2345, -250.0)) == (M.MAV_FRAME_LOCAL_NED, 12345, -2500000)
    assert xy_of(LatLon(47.397742, 8.545594)) == (M.MAV_FRAME_GLOBAL, 473977420, 85455940)


@pytest.mark.parametrize("frame, x, y, reason", [
    (M.MAV_FRAME_LOCAL_ENU, 0, 0, "frame 4 not supported"),
    (M.MAV_FRAME_LOCAL_OFFSET_NED, 0, 0, "frame 7 not supported"),
    (M.MAV_FRAME_BODY_FRD, 0, 0, "frame 12 not supported"),
    (M.MAV_FRAME_GLOBAL, 900000001, 0, "out of range"),
    (M.MAV_FRAME_GLOBAL_INT, 0, -1800000001, "out of range"),
])
def test_an_unreadable_location_says_why(frame, x, y, reason):
    cmd = one(Codec(3, COMP), gcs().command_int(3, COMP, MAV_CMD_DO_ORBIT, frame, 3.0, x=x, y=y))
    with pytest.raises(ValueError, match=reason):
        cmd.location()


def test_command_long_orbit_only_without_a_centre_and_do_follow():
    c, g = Codec(3, COMP), gcs()
    orbit = one(c, g.command_long(3, COMP, MAV_CMD_DO_ORBIT, 4.0, 1.0, NAN, NAN, NAN, NAN, NAN, confirmation=2))
    assert orbit.frame is None and orbit.confirmation == 2 and orbit.location() is None
    with pytest.raises(ValueError, match="COMMAND_INT"):
        one(c, g.command_long(3, COMP, MAV_CMD_DO_ORBIT, 4.0, 1.0, NAN, NAN, 47.4, 8.5, NAN)).location()
    follow = one(c, g.command_long(3, COMP, MAV_CMD_DO_FOLLOW, 200))
    assert (follow.command, follow.params[0]) == (MAV_CMD_DO_FOLLOW, 200.0)
    follow_int = one(c, g.command_int(3, COMP, MAV_CMD_DO_FOLLOW, M.MAV_FRAME_GLOBAL, 0.0))
    assert (follow_int.command, follow_int.params[0], follow_int.frame) == (MAV_CMD_DO_FOLLOW, 0.0, 0)


def test_command_ack_carries_result_param2():
    ack = one(gcs(), Codec(3, COMP).command_ack(MAV_CMD_DO_ORBIT, M.MAV_RESULT_ACCEPTED, GCS_SYSID, 190, result_param2=42))
    assert ack == CommandAck(3, COMP, MAV_CMD_DO_ORBIT, M.MAV_RESULT_ACCEPTED, GCS_SYSID, 190, 42)


def test_a_user_1_command_addressed_to_a_vehicle_is_a_command_not_a_team_mission():
    cmd = one(Codec(3, COMP), gcs().command_int(3, COMP, TEAM_MISSION_COMMAND, 0, 2.0, 0.1, 0.0, 1.0, 0, 0, current=1))
    assert isinstance(cmd, Command) and cmd.command == TEAM_MISSION_COMMAND


# -- the moving target ------------------------------------------------------------------


def test_follow_target_round_trip_with_what_it_claims():
    b, c = Codec(200, 1), Codec(3, COMP)
    full = one(c, b.follow_target(123456, 47.3977, 8.5456, 510.5, (1.0, -2.0, 0.5), (0.1, 0.2, 0.0)))
    assert full == FollowTarget(200, 1, 123456, 7, 47.3977, 8.5456, 510.5, (1.0, -2.0, 0.5),
                                (f32(0.1), f32(0.2), 0.0))
    pos_only = one(c, b.follow_target(5, 47.3977, 8.5456, NAN))
    assert (pos_only.est_capabilities, pos_only.alt_m, pos_only.vel_ned_m_s, pos_only.acc_ned_m_s2) == (1, None, None, None)


def test_follow_target_garbage_is_dropped_and_counted():
    b, c = Codec(200, 1), Codec(3, COMP)
    assert c.decode(b.follow_target(5, 91.0, 8.5, 0.0)) == []
    assert c.decode(b.follow_target(5, 47.0, 8.5, 0.0, (NAN, 0.0, 0.0))) == []
    assert c.decode(b.follow_target(5, 47.0, 8.5, 0.0, (0.0, 0.0, 0.0), (0.0, 1e6, 0.0))) == []
    assert c.rx_errors == {"follow_target_out_of_range": 2, "non_finite": 1}
    # garbage in the fields it does not claim is ignored (and not handed on)
    raw = b.mav.follow_target_encode(6, 1, 470000000, 85000000, 0.0, [NAN] * 3, [math.inf] * 3, [1, 0, 0, 0], [0] * 3, [0] * 3, 0)
    assert one(Codec(3, COMP), b._pack(raw)).vel_ned_m_s is None


def test_global_position_round_trip_and_out_of_range_dropped():
    b, c = Codec(200, 1), Codec(3, COMP)
    assert one(c, b.global_position(777, 47.3977421, 8.5455938, 500.0, 12.0, 1.23, -4.56, 0.5)) == \
        GlobalPosition(200, 777, 47.3977421, 8.5455938, 12.0, 1.23, -4.56)
    raw = b.mav.global_position_int_encode(1, 2147483647, 0, 0, 0, 0, 0, 0, 65535)
    assert c.decode(b._pack(raw)) == [] and c.rx_errors == {"global_position_out_of_range": 1}


# -- the team bus mission ---------------------------------------------------------------


@pytest.mark.parametrize("target", [LatLon(47.397742, 8.545594), LatLon(-90.0, 180.0), NorthEast(-12.5, 30.0001), NorthEast(0.0, 0.0)])
def test_team_mission_round_trip(target):
    tx, rx = Codec(2, COMP), Codec(1, COMP)
    frame = tx.team_mission(seq=TEAM_MISSION_MAX_SEQ, origin_sysid=7, radius_m=3.5, rate_rad_s=-0.2, follow_sysid=0, target=target)
    m = one(rx, frame)
    assert m == TeamMission(2, TEAM_MISSION_MAX_SEQ, 7, 3.5, f32(-0.2), 0, target)
    assert m.geodetic == isinstance(target, LatLon) and m.key == (TEAM_MISSION_MAX_SEQ, 7)
    assert one(rx, tx.team_mission(seq=0, origin_sysid=2, radius_m=1.0, rate_rad_s=0.0, follow_sysid=255, target=target)).follow_sysid == 255


def test_newest_seq_then_origin_wins():
    a = TeamMission(1, 5, 3, 2.0, 0.1, 0, NorthEast(0, 0))
    b = TeamMission(2, 5, 4, 2.0, 0.1, 0, NorthEast(0, 0))
    c = TeamMission(3, 6, 1, 2.0, 0.1, 0, NorthEast(0, 0))
    assert max([a, b, c], key=lambda m: m.key) is c and max([a, b], key=lambda m: m.key) is b


GOOD = dict(frame=0, p1=2.0, p2=0.15, p3=0.0, p4=3.0, x=473977420, y=85455940, current=1)


@pytest.mark.parametrize("change, reason", [
    (dict(p1=NAN), "mission_non_finite"),
    (dict(p2=math.inf), "mission_non_finite"),
    (dict(p3=-math.inf), "mission_non_finite"),
    (dict(p4=NAN), "mission_non_finite"),
    (dict(frame=3), "mission_bad_frame"),
    (dict(frame=5), "mission_bad_frame"),
    (dict(frame=7), "mission_bad_frame"),
    (dict(p1=0.0), "mission_bad_radius"),
    (dict(p1=-2.0), "mission_bad_radius"),
    (dict(p4=1.5), "mission_bad_seq"),
    (dict(p4=-1.0), "mission_bad_seq"),
    (dict(p4=float(2**24)), "mission_bad_seq"),
    (dict(p4=1e30), "mission_bad_seq"),
    (dict(p3=2.5), "mission_bad_follow"),
    (dict(p3=256.0), "mission_bad_follow"),
    (dict(p3=-1.0), "mission_bad_follow"),
    (dict(current=0), "mission_bad_origin"),
    (dict(x=900000001), "mission_out_of_range"),
    (dict(y=-1800000001), "mission_out_of_range"),
    (dict(x=INT32_MAX, y=INT32_MAX), "mission_out_of_range"),
    (dict(frame=1, x=INT32_MAX, y=INT32_MAX), "mission_out_of_range"),
])
def test_team_mission_garbage_is_dropped_and_counted_never_raised(change, reason):
    v = {**GOOD, **change}
    tx, rx = Codec(2, COMP), Codec(1, COMP)
    assert isinstance(one(Codec(1, COMP), tx.command_int(0, 0, TEAM_MISSION_COMMAND, GOOD["frame"], GOOD["p1"], GOOD["p2"], GOOD["p3"],
                                                          GOOD["p4"], GOOD["x"], GOOD["y"], current=1)), TeamMission)
    frame = tx.command_int(0, 0, TEAM_MISSION_COMMAND, v["frame"], v["p1"], v["p2"], v["p3"], v["p4"], v["x"], v["y"], current=v["current"])
    assert rx.decode(frame) == []
    assert rx.rx_errors == {reason: 1}


@pytest.mark.parametrize("kw", [
    dict(seq=-1), dict(seq=2**24), dict(seq=1.0), dict(origin_sysid=0), dict(origin_sysid=256), dict(follow_sysid=256),
    dict(radius_m=0.0), dict(radius_m=NAN), dict(rate_rad_s=math.inf), dict(target=LatLon(91.0, 0.0)),
    dict(target=NorthEast(NAN, 0.0)), dict(target=NorthEast(0.0, 3e5)),
])
def test_the_encoder_refuses_a_mission_teammates_would_drop(kw):
    args = dict(seq=1, origin_sysid=1, radius_m=2.0, rate_rad_s=0.1, follow_sysid=0, target=NorthEast(0.0, 0.0)) | kw
    with pytest.raises(ValueError):
        Codec(1, COMP).team_mission(**args)


def test_team_mission_signing_is_enforced():
    frame = Codec(2, COMP, KEY).team_mission(seq=1, origin_sysid=2, radius_m=2.0, rate_rad_s=0.1, follow_sysid=0, target=NorthEast(1.0, 2.0))
    rx = Codec(1, COMP, KEY)
    assert isinstance(one(rx, frame), TeamMission)
    unsigned = Codec(2, COMP).team_mission(seq=1, origin_sysid=2, radius_m=2.0, rate_rad_s=0.1, follow_sysid=0, target=NorthEast(1.0, 2.0))
    wrong = Codec(2, COMP, bytes(range(1, 33))).team_mission(seq=1, origin_sysid=2, radius_m=2.0, rate_rad_s=0.1, follow_sysid=0,
                                                              target=NorthEast(1.0, 2.0))
    assert rx.decode(unsigned) == [] and rx.decode(wrong) == [] and rx.decode(frame) == []  # the last one: a replay
    assert rx.rx_errors == {"unsigned": 1, "bad_signature": 1, "replay": 1}


def test_a_long_statustext_goes_in_chunks_and_comes_back_whole():
    from companion.link.codec import Codec, StatusText
    from companion.mission_client import _hear

    tx, rx = Codec(1, 191), Codec(255, 190)
    text = "refused: radius: 100 m is outside mission.limits [1, 30] m, and then some more words to pass 100"
    frames = tx.statustexts(text)
    assert len(frames) == 2
    msgs = [m for f in frames for m in rx.decode(f)]
    assert all(isinstance(m, StatusText) and m.id == msgs[0].id != 0 for m in msgs) and [m.chunk_seq for m in msgs] == [0, 1]
    heard: list[str] = []
    for m in msgs:
        _hear(heard, m)
    assert heard == [text]
    assert len(tx.statustexts("x" * 100)) == 3  # a last chunk of exactly 50 is followed by an empty one
    (short,) = [m for f in tx.statustexts("short") for m in rx.decode(f)]
    assert (short.text, short.id) == ("short", 0)
