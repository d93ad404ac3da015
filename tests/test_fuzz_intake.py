"""Fuzz of everything the daemon takes in, without sockets: Codec.decode, TeamTable.on_share and
the daemon's position and team intake, fed hostile datagrams (tests/fuzz_frames.py) and
hypothesis-made bytes and values.

Properties: nothing raises; nothing non-finite or out of range comes out of the codec or the
team table; nothing hostile reaches the controller; every setpoint sent is finite and within
``vehicle.max_setpoint_offset_m`` of the vehicle; every rejection is counted and named in the
status line.
"""

from __future__ import annotations

import math
import struct
from collections import Counter

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import autopilots
from companion.config import load_companion
from companion.control.interfaces import make_controller
from companion.daemon import Daemon, Phase
from companion.link import codec
from companion.link.codec import (
    MAX_LOCAL_POSITION_M, MAX_LOCAL_SPEED_M_S, TEAM_MISSION_MAX_SEQ, M, Codec, FollowTarget, GlobalPosition, GpsOrigin,
    Heartbeat, LatLon, LocalPosition, ParamSet, ParamValue, PositionTarget, TeamMission, TeamShare,
)
from companion.team import MAX_ANGLE_RAD, MAX_RADIUS_M, MAX_RATE_RAD_S, TeamTable
from tests.conftest import CONFIGS
from tests.fuzz_frames import FORGED_LOG_LINE, HostileFrames, crc_valid, frame_v2

SYSID = 1
CFG = load_companion(CONFIGS / "companion.yaml")
LIMIT_M = CFG.vehicle.max_setpoint_offset_m

float32s = st.floats(width=32, allow_nan=True, allow_infinity=True)
any_floats = st.one_of(float32s, st.sampled_from([math.nan, math.inf, -math.inf, 1e38, -3.4e38, 1e7, -1e6, 1e6, 1e3, -1e3, 0.0, -0.0, 5e-45]))


def position_ok(p: LocalPosition) -> bool:
    return (all(math.isfinite(v) for v in (p.north_m, p.east_m, p.down_m, p.vn_m_s, p.ve_m_s, p.vd_m_s))
            and max(abs(p.north_m), abs(p.east_m), abs(p.down_m)) <= MAX_LOCAL_POSITION_M
            and max(abs(p.vn_m_s), abs(p.ve_m_s), abs(p.vd_m_s)) <= MAX_LOCAL_SPEED_M_S)


def share_ok(angle: float, rate: float, radius: float) -> bool:
    return (all(math.isfinite(v) for v in (angle, rate, radius)) and abs(angle) <= MAX_ANGLE_RAD
            and abs(rate) <= MAX_RATE_RAD_S and 0.0 <= radius <= MAX_RADIUS_M)


def check_decoded(msgs: list) -> None:
    for m in msgs:
        if isinstance(m, LocalPosition):
            assert position_ok(m), m
        elif isinstance(m, (GpsOrigin, GlobalPosition)):
            assert -90 <= m.lat_deg <= 90 and -180 <= m.lon_deg <= 180, m
        elif isinstance(m, FollowTarget):
            assert m.lat_deg is None or (-90 <= m.lat_deg <= 90 and -180 <= m.lon_deg <= 180), m
            assert all(math.isfinite(v) for v in (m.vel_ned_m_s or ()) + (m.acc_ned_m_s2 or ())), m
        elif isinstance(m, (ParamSet, ParamValue)):
            assert math.isfinite(m.value), m
        elif isinstance(m, TeamMission):
            assert math.isfinite(m.rate_rad_s) and m.radius_m > 0 and 0 <= m.seq <= TEAM_MISSION_MAX_SEQ, m
            assert 1 <= m.origin_sysid <= 255 and 0 <= m.follow_sysid <= 255, m
            if isinstance(m.target, LatLon):
                assert -90 <= m.target.lat_deg <= 90 and -180 <= m.target.lon_deg <= 180, m


# -- the codec ------------------------------------------------------------------------


@settings(max_examples=900)
@given(st.binary(max_size=700))
def test_decode_of_arbitrary_bytes_never_raises_and_counts(data):
    c = Codec(SYSID, 191)
    msgs = c.decode(data)
    check_decoded(msgs)
    if data and not msgs:
        assert sum(c.rx_errors.values()) >= 1  # nothing silently lost


@settings(max_examples=900)
@given(st.binary(min_size=1, max_size=300), st.integers(0, 2**24 - 1), st.integers(0, 255), st.integers(0, 255))
def test_decode_of_crc_valid_frames_with_any_payload(payload, msgid, sysid, incompat):
    """A correct CRC on any payload of any id (with any flags): typed output is still sane."""
    if msgid not in codec.mavlink.mavlink_map:
        frame = frame_v2(msgid, payload, sysid, crc_extra=msgid & 0xFF, incompat=incompat)
    else:
        frame = frame_v2(msgid, payload, sysid, incompat=incompat)
    c = Codec(SYSID, 191)
    check_decoded(c.decode(frame))
    c.decode_stream(frame[:7])
    check_decoded(c.decode_stream(frame[7:]))


@settings(max_examples=900)
@given(st.integers(0, 2**32 - 1), st.lists(any_floats, min_size=6, max_size=6))
def test_local_position_values_out_of_the_codec_are_finite_and_in_range(t_ms, vals):
    frame = Codec(SYSID, 1).local_position(t_ms, *vals)
    c = Codec(SYSID, 191)
    msgs = c.decode(frame)
    decoded = struct.unpack("<6f", struct.pack("<6f", *vals))
    sane = all(math.isfinite(v) for v in decoded) and max(map(abs, decoded[:3])) <= MAX_LOCAL_POSITION_M \
        and max(map(abs, decoded[3:])) <= MAX_LOCAL_SPEED_M_S
    assert len(msgs) == (1 if sane else 0)
    check_decoded(msgs)
    if not sane:
        assert c.rx_errors["non_finite"] + c.rx_errors["position_out_of_range"] == 1


int32s = st.one_of(st.integers(-2**31, 2**31 - 1), st.sampled_from([2**31 - 1, -2**31, 0, 900000000, -1800000000, 900000001]))


@settings(max_examples=900)
@given(st.integers(0, 255), st.lists(any_floats, min_size=4, max_size=4), int32s, int32s, st.integers(0, 255))
def test_team_missions_out_of_the_codec_are_sane_or_counted(frame_kind, params, x, y, current):
    """Any COMMAND_INT MAV_CMD_USER_1 to (0, 0): a sane TeamMission, or nothing and one reason counted."""
    frame = Codec(2, 191).command_int(0, 0, M.MAV_CMD_USER_1, frame_kind, *params, x, y, 0.0, current=current)
    c = Codec(SYSID, 191)
    msgs = c.decode(frame)
    check_decoded(msgs)
    assert len(msgs) + sum(c.rx_errors.values()) == 1 and all(k.startswith("mission_") for k in c.rx_errors)


@settings(max_examples=600)
@given(st.integers(0, 255), int32s, int32s, st.lists(any_floats, min_size=7, max_size=7))
def test_follow_targets_out_of_the_codec_are_sane_or_counted(caps, lat, lon, vals):
    b = Codec(200, 1)
    frame = b._pack(b.mav.follow_target_encode(1, caps, lat, lon, vals[0], vals[1:4], vals[4:7], [1, 0, 0, 0], [0] * 3, [0] * 3, 0))
    c = Codec(SYSID, 191)
    msgs = c.decode(frame)
    check_decoded(msgs)
    assert len(msgs) + sum(c.rx_errors.values()) == 1


def test_every_hostile_frame_is_malformed_or_carries_content_to_drop():
    """The generator's own promise, checked: bit flips fail the CRC; truncation walks every length."""
    g = HostileFrames(7)
    for _ in range(3000):
        for kind, sysid in (("vehicle", 2), ("bus", 1), ("emulator", 3)):
            assert not crc_valid(g.bitflip(kind, sysid))
    g = HostileFrames(7)
    first = g.templates("vehicle", 2)[0]
    cuts = [g.truncated("vehicle", 2) for _ in range(len(first) - 1)]
    assert cuts == [first[:k] for k in range(1, len(first))]
    c = Codec(2, 191)
    assert all(c.decode(x) == [] for x in cuts) and c.rx_errors["truncated"] == len(cuts)


# -- the team table -------------------------------------------------------------------


@settings(max_examples=1200)
@given(st.integers(0, 255), st.sampled_from(["encircle", "other", "", "encircl", "encircle\x01"]),
       st.integers(0, 2**64 - 1), any_floats, any_floats, any_floats, st.floats(0, 1e4))
def test_team_table_keeps_only_finite_in_range_shares(sysid, team, t_us, angle, rate, radius, now_s):
    t = TeamTable(SYSID, "encircle", 1.0)
    t.on_share(TeamShare(2, "encircle", 1000, 1.0, 0.15, 2.0), now_s)
    ok = t.on_share(TeamShare(sysid, team, t_us, angle, rate, radius), now_s)
    assert ok == (team == "encircle" and sysid != SYSID and share_ok(angle, rate, radius)
                  and not (sysid == 2 and 0 <= 1000 - t_us <= 1_000_000))
    assert t.accepted + sum(t.dropped.values()) == 2
    for r in t.fresh(now_s):
        assert share_ok(r.angle_rad, r.rate_rad_s, r.radius_m)


# -- the daemon's intake --------------------------------------------------------------


class RecordingLink:
    """Stands in for the transport: what the daemon sends is decoded, nothing goes on a wire."""

    def __init__(self, vehicle=None) -> None:
        self.codec = Codec(SYSID, 1)
        self.setpoints: list[tuple[PositionTarget, LocalPosition | None]] = []  # with the vehicle's position when sent
        self.frames = 0
        self.vehicle = vehicle  # the daemon, whose position is read at each send

    def send(self, data: bytes) -> bool:
        self.frames += 1
        at = None if self.vehicle is None else self.vehicle.session.position
        self.setpoints += [(m, at) for m in self.codec.decode(data) if isinstance(m, PositionTarget)]
        return True


class Flight:
    """A daemon encircling (OFFBOARD, armed), fed a genuine vehicle and two genuine teammates."""

    def __init__(self, interface: str = "position") -> None:
        self.d = d = Daemon(SYSID, CFG)
        d.link, d.bus = RecordingLink(d), RecordingLink()
        self.fc = Codec(SYSID, 1)
        self.mates = {s: Codec(s, 191) for s in (2, 3)}
        hb = Heartbeat(SYSID, 1, M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 129, codec.px4_custom_mode(codec.PX4_MAIN_OFFBOARD), 4)
        d.session.heartbeat = hb
        d.session.profile, _ = autopilots.profile_for(hb.autopilot, hb.mav_type)
        d.loop.interface = interface
        d.loop.position_mask = d.session.profile.type_mask
        d.loop.controller = make_controller(interface, SYSID, d.loop.mission, CFG.model, CFG.control)
        d.engagement.set_phase(Phase.ENCIRCLE)
        self.controller_inputs = 0
        step = d.loop.controller.step

        def checked_step(own, mates, now_s):
            # (recorded, not raised: the daemon catches what a control step raises)
            if not (own.is_finite() and max(abs(own.north_m), abs(own.east_m)) <= MAX_LOCAL_POSITION_M
                    and max(abs(own.vn_m_s), abs(own.ve_m_s)) <= MAX_LOCAL_SPEED_M_S):
                self.bad_inputs.append(own)
            self.bad_inputs += [r for r in mates if not share_ok(r.angle_rad, r.rate_rad_s, r.radius_m)]
            self.controller_inputs += 1
            self.control_position = own
            return step(own, mates, now_s)

        d.loop.controller.step = checked_step
        self.t_ms = 9_980  # the first tick, at 10 s, brings the teammates
        self.genuine: LocalPosition | None = None
        self.control_position = None  # what the last control step was given
        self.bad_inputs: list = []

    def tick(self) -> None:
        """20 ms of flight: one genuine position; every 100 ms a share from each teammate."""
        self.t_ms += 20
        t = self.t_ms / 1000
        a, w = 0.15 * t, 0.15
        n, e = 2 * math.cos(a), 2 * math.sin(a)
        self.d._on_vehicle_data(self.fc.local_position(self.t_ms, n, e, -2.0, -2 * w * math.sin(a), 2 * w * math.cos(a), 0.0), False)
        self.genuine = self.d.session.position
        if self.t_ms % 100 == 0:
            for s, c in self.mates.items():
                self.d._on_bus_data(c.team_share("encircle", self.t_ms * 1000 + s, (a + 2.0944 * (s - 1)) % (2 * math.pi), 0.15, 2.0), False)

    def check_setpoints(self) -> None:
        """Finite, and within the limit of the vehicle's position when it was sent (the guards
        act on what is sent, against the latest position accepted)."""
        for sp, g in self.d.link.setpoints:
            assert all(math.isfinite(v) for v in (sp.north_m, sp.east_m, sp.down_m, sp.vn_m_s, sp.ve_m_s, sp.an_m_s2, sp.ae_m_s2))
            assert g is not None and position_ok(g)
            f32 = 2.5e-7 * max(abs(g.north_m), abs(g.east_m), 1.0)  # the wire carries float32
            assert math.hypot(sp.north_m - g.north_m, sp.east_m - g.east_m) <= LIMIT_M + f32
        self.d.link.setpoints.clear()
        assert not self.bad_inputs and not self.d.stats["control_errors"]


@pytest.mark.parametrize("interface", ["position", "trajectory"])
def test_hostile_datagrams_never_reach_the_controller_nor_move_a_setpoint(caplog, interface):
    f, g = Flight(interface), HostileFrames(2024)
    d = f.d
    sent = Counter()
    for k in range(1500):
        f.tick()
        for _ in range(4):
            h = g.vehicle_link(SYSID)
            sent["vehicle_" + h.category] += 1
            d._on_vehicle_data(h.data, False)
            assert d.session.position is f.genuine and d.session.heartbeat.custom_mode == codec.px4_custom_mode(codec.PX4_MAIN_OFFBOARD)
            h = g.team_bus()
            sent["bus_" + h.category] += 1
            d._on_bus_data(h.data, False)
        f.check_setpoints()
        fresh = d.team.fresh(d.vehicle_time_s)
        assert {r.sysid for r in fresh} == {2, 3} and all(r.radius_m == 2.0 and r.rate_rad_s == pytest.approx(0.15) for r in fresh)
    assert f.controller_inputs == 300 and d.stats["setpoints_sent"] == 600  # 30 s at 10 Hz and 20 Hz
    assert d.stats["setpoint_clipped"] == 0 and d.stats["setpoint_non_finite"] == 0
    assert d.loop.last_output.mode == "mpc"
    # the solver never failed, and the trajectory's reference never had to restart (its one start is the engagement)
    assert dict(d.loop.controller.events) == ({} if interface == "position" else {"reference_start": 1})
    # every hostile category was counted somewhere, by name, and the status line shows it
    rx, team = d.codec.rx_errors, d.team.dropped
    for key in ("truncated", "bad_crc", "bad_data", "unknown_message", "non_finite", "position_out_of_range", "origin_out_of_range"):
        assert rx[key] > 0, key
    for key in ("position_other_sysid", "heartbeat_not_autopilot", "ack_not_ours"):
        assert d.stats[key] > 0, key
    for key in ("non_finite", "out_of_range", "own_echo", "other_team", "not_a_share"):
        assert team[key] > 0, key
    assert d.bus_codec.rx_errors["truncated"] > 0 and d.bus_codec.rx_errors["bad_crc"] > 0
    line = d.status_line()
    for key in ("vehicle_truncated", "vehicle_position_out_of_range", "vehicle_position_other_sysid", "vehicle_heartbeat_not_autopilot",
                "vehicle_ack_not_ours", "bus_bad_crc", "non_finite=", "out_of_range=", "other_team=", "not_a_share="):
        assert key in line, (key, line)
    # a STATUSTEXT could not forge a log line
    assert sent["vehicle_log_injection"] > 0
    assert not any(r.getMessage().startswith(FORGED_LOG_LINE) or "\n" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("interface", ["position", "trajectory"])
def test_any_position_of_our_vehicle_is_sane_at_the_controller_and_the_setpoint_stays_near(interface):
    f = Flight(interface)
    f.tick()

    @settings(max_examples=900)
    @given(st.lists(any_floats, min_size=6, max_size=6), st.integers(0, 2**32 - 1), st.booleans())
    def fly(vals, t_ms, in_order):
        t = f.t_ms + 20 if in_order else t_ms
        before = f.d.session.position
        f.d._on_vehicle_data(f.fc.local_position(t, *vals), False)
        if f.d.session.position is not before:  # accepted: then it is the vehicle's position
            f.genuine = f.d.session.position
            assert position_ok(f.genuine)
            f.t_ms = f.genuine.time_boot_ms
        f.check_setpoints()
        f.tick()
        f.check_setpoints()

    fly()
    assert f.controller_inputs > 100
