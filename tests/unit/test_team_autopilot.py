"""Pure pieces without sockets: the teammate table and the emulated PX4's rules."""

import math

from companion.link import codec
from companion.link.codec import M, PositionTarget, TeamShare
from companion.team import TeamTable
from sim_vehicle.autopilot import LOITER, OFFBOARD, OffboardRules, Px4Autopilot, Target3D


def share(sysid, usec, angle=1.0, rate=0.15, radius=2.0, team="encircle"):
    return TeamShare(sysid, team, usec, angle, rate, radius)


def test_team_table_accepts_teammates_and_counts_every_rejection():
    t = TeamTable(own_sysid=1, team_name="encircle", stale_after_s=1.0)
    assert t.on_share(share(2, 1_000_000), now_s=10.0)
    assert not t.on_share(share(1, 1_000_000), 10.0)  # own echo
    assert not t.on_share(share(3, 1, team="other"), 10.0)
    assert not t.on_share(share(3, 1, angle=math.nan), 10.0)
    assert not t.on_share(share(3, 1, radius=-1.0), 10.0)
    assert not t.on_share(share(3, 1, rate=50.0), 10.0)
    assert not t.on_share(share(3, 1, angle=7.0), 10.0)  # shared angles are wrapped: 7 rad is garbage
    assert not t.on_share(share(2, 1_000_000), 10.1)  # replay (same timestamp)
    assert not t.on_share(share(2, 900_000), 10.1)  # reordered
    assert t.on_share(share(2, 1_100_000), 10.1)
    assert dict(t.dropped) == {"own_echo": 1, "other_team": 1, "non_finite": 1, "out_of_range": 3, "out_of_order": 2}
    assert t.size(10.1) == 2 and [r.sysid for r in t.fresh(10.1)] == [2]
    # the share is stamped with its arrival on our clock
    assert t.fresh(10.1)[0].stamp_s == 10.1


def test_a_share_out_of_the_formation_carries_its_height_and_speeds_over_the_wire():
    """DEBUG_FLOAT_ARRAY, real bytes: what a vehicle on its way home shares, and what the table keeps of it."""
    tx, rx = codec.Codec(2, 191), codec.Codec(1, 191)
    frame = tx.team_share("encircle", 5_000_000, 1.25, -0.4, 2.5, radial_speed_m_s=1.5, up_m=7.25, climb_m_s=-1.5,
                          in_formation=False)
    (msg,) = rx.decode(frame)
    assert (msg.in_formation, msg.up_m, msg.climb_m_s, msg.radial_speed_m_s) == (False, 7.25, -1.5, 1.5)
    t = TeamTable(1, "encircle", stale_after_s=1.0)
    assert t.on_share(msg, 10.0)
    (r,) = t.fresh(10.0)
    assert (r.in_formation, r.up_m, r.climb_m_s, r.radial_speed_m_s, r.radius_m) == (False, 7.25, -1.5, 1.5, 2.5)
    # a height not known (NaN on the wire): None, an obstacle at every height
    (msg,) = rx.decode(tx.team_share("encircle", 5_100_000, 1.25, -0.4, 2.5))
    assert msg.up_m is None and msg.in_formation


def test_a_share_with_bad_flags_or_format_or_speeds_is_dropped_and_counted():
    from pymavlink.dialects.v20 import common as mavlink

    tx, rx = codec.Codec(2, 191), codec.Codec(1, 191)
    mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)

    def raw(array_id, flags):
        return mavlink.MAVLink_debug_float_array_message(1, b"encircle", array_id, [1.0, 0.1, 2.0, 0, 2.0, 0, flags] + [0.0] * 51).pack(mav)
    assert rx.decode(raw(1, 1.5)) == [] and rx.decode(raw(1, math.nan)) == [] and rx.decode(raw(1, 256.0)) == []
    assert rx.decode(raw(7, 1.0)) == []
    assert rx.rx_errors == {"share_bad_flags": 3, "share_bad_format": 1}
    assert len(rx.decode(raw(1, 3.0))) == 1  # a flag bit this version does not know: read for the ones it does
    t = TeamTable(1, "encircle", stale_after_s=1.0)
    for k, kw in enumerate(({"up_m": math.inf}, {"climb_m_s": math.nan}, {"radial_speed_m_s": 101.0}, {"up_m": -2e4})):
        (msg,) = rx.decode(tx.team_share("encircle", 1000 + k, 1.0, 0.1, 2.0, **kw))
        assert not t.on_share(msg, 10.0)
    assert dict(t.dropped) == {"non_finite": 2, "out_of_range": 2}


def test_team_table_takes_either_angle_convention_as_sent_in_float32():
    import numpy as np

    t = TeamTable(1, "encircle", stale_after_s=1.0)
    assert t.on_share(share(2, 1, angle=float(np.float32(2 * math.pi))), 10.0)  # [0, 2pi), rounded up by float32
    assert t.on_share(share(3, 1, angle=-math.pi), 10.0)  # [-pi, pi)
    assert not t.dropped


def test_team_table_ages_out_and_accepts_a_restarted_sender():
    t = TeamTable(1, "encircle", stale_after_s=1.0)
    t.on_share(share(2, 50_000_000), 10.0)
    t.on_share(share(3, 50_000_000), 10.0)
    t.on_share(share(3, 50_100_000), 10.9)
    assert t.size(10.95) == 3
    assert t.size(11.5) == 2  # sysid 2 unheard for 1.5 s: stale
    assert [r.sysid for r in t.fresh(11.5)] == [3]
    # sysid 2's clock restarted (far back): taken as a restart, not a replay
    assert t.on_share(share(2, 1_000), 12.0)
    t.clear()
    assert t.size(12.0) == 1


def sp(t_ms, mask=codec.TYPE_MASK_POSITION, frame=codec.MAV_FRAME_LOCAL_NED):
    return PositionTarget(1, 1, t_ms, frame, mask, 1.0, 2.0, -2.0, 0.5, 0.0, 0.0)


def test_offboard_rule_stream_and_failover():
    ap = Px4Autopilot(OffboardRules(min_stream_rate_hz=2.0, min_stream_duration_s=1.0, loss_timeout_s=1.0))
    here = Target3D(0.0, 0.0, 0.0)
    assert ap.custom_mode == LOITER and not ap.armed
    assert ap.set_mode(0.0, 1, 6, 0, here) == M.MAV_RESULT_DENIED  # no stream
    for k in range(10):  # 0.0 .. 0.9 s at 10 Hz: not yet 1 s
        ap.on_setpoint(k * 0.1, sp(k * 100))
    assert ap.set_mode(0.9, 1, 6, 0, here) == M.MAV_RESULT_DENIED
    ap.on_setpoint(1.0, sp(1000))
    assert ap.set_mode(1.0, 1, 6, 0, here) == M.MAV_RESULT_ACCEPTED and ap.custom_mode == OFFBOARD
    assert ap.target() is None  # disarmed: nothing tracked
    ap.arm(1.0, True, False, landed=True)
    assert ap.target() == Target3D(1.0, 2.0, -2.0, 0.0, 0.0)  # position-only mask: no feed-forward
    ap.tick(1.9, here, False)
    assert ap.custom_mode == OFFBOARD
    ap.tick(2.01, Target3D(3.0, 4.0, -2.0), False)  # 1.01 s without setpoints
    assert ap.custom_mode == LOITER and ap.target() == Target3D(3.0, 4.0, -2.0)
    assert ap.events["offboard_lost_failover"] == 1


def test_setpoint_masks_and_frames():
    ap = Px4Autopilot()
    assert ap.on_setpoint(0.0, sp(0, mask=codec.TYPE_MASK_POSITION_VELOCITY))
    assert ap.offboard_target.vn_m_s == 0.5  # velocity feed-forward used
    assert not ap.on_setpoint(0.0, sp(0, mask=0b110111000111))  # velocity only: unsupported
    assert not ap.on_setpoint(0.0, sp(0, frame=M.MAV_FRAME_BODY_NED))
    assert ap.events["setpoint_unsupported_mask"] == 1 and ap.events["setpoint_bad_frame"] == 1


def test_no_disarm_in_the_air_unless_forced_and_acked_not_taken():
    ap = Px4Autopilot()
    ap.arm(0.0, True, False, landed=True)
    assert ap.arm(1.0, False, False, landed=False) == M.MAV_RESULT_DENIED and ap.armed
    assert ap.arm(1.0, False, True, landed=False) == M.MAV_RESULT_ACCEPTED and not ap.armed
    ap.ignore_mode_changes = math.inf
    assert ap.set_mode(0.0, 1, codec.PX4_MAIN_POSCTL, 0, Target3D(0, 0, 0)) == M.MAV_RESULT_ACCEPTED
    assert ap.custom_mode == LOITER
    assert ap.set_mode(0.0, 1, 42, 0, Target3D(0, 0, 0)) == M.MAV_RESULT_UNSUPPORTED


def test_arducopter_rules_guided_arm_takeoff_and_targets_that_never_time_out():
    from sim_vehicle.autopilot import COPTER_GUIDED, COPTER_LAND, COPTER_RTL, COPTER_STABILIZE, ArduCopterAutopilot, ArduCopterRules

    ap = ArduCopterAutopilot(ArduCopterRules(ekf_settle_s=3.0, arm_ready_s=3.0, disarm_delay_s=10.0))
    ground = Target3D(1.0, 1.0, 0.0)
    assert ap.autopilot_id == M.MAV_AUTOPILOT_ARDUPILOTMEGA and ap.custom_mode == COPTER_STABILIZE
    assert not ap.streams_by_default and not ap.has_position_estimate(2.9)
    assert ap.request_mode(0.0, 1, COPTER_GUIDED, 0, ground) == M.MAV_RESULT_ACCEPTED and ap.in_control_mode
    assert ap.arm(1.0, True, False, landed=True) == M.MAV_RESULT_FAILED  # "Need Position Estimate"
    assert ap.arm(3.0, True, False, landed=True) == M.MAV_RESULT_ACCEPTED
    assert not ap.on_setpoint(3.1, sp(3100))  # on the ground: targets do not move it
    assert ap.events["setpoint_before_takeoff"] == 1
    assert ap.takeoff(3.2, 2.0, ground, landed=True) == M.MAV_RESULT_ACCEPTED
    assert ap.target() == Target3D(1.0, 1.0, -2.0)
    ap.tick(5.0, Target3D(1.0, 1.0, -1.95), landed=False)
    assert ap.airborne_guided and ap.events["takeoff_complete"] == 1
    assert ap.on_setpoint(5.1, sp(5100, mask=codec.TYPE_MASK_POSITION | codec.FORCE_SETPOINT))  # 0x0FF8
    ap.tick(500.0, Target3D(1.0, 2.0, -2.0), landed=False)  # no setpoints for minutes: no failover
    assert ap.in_control_mode and ap.target() == Target3D(1.0, 2.0, -2.0)
    # PX4's OFFBOARD number is RTL here: as ArduCopter's, it climbs to RTL_ALT where it is, flies home
    # (where it took off) at that height, and lands there
    assert ap.request_mode(501.0, 1, 6, 0, Target3D(1.0, 2.0, -2.0)) == M.MAV_RESULT_ACCEPTED
    assert ap.custom_mode == COPTER_RTL and ap.mode_requests[-1] == (501.0, 1, 6, 0)
    assert ap.target() == Target3D(1.0, 2.0, -12.0)
    ap.tick(505.0, Target3D(1.0, 2.0, -6.0), landed=False)
    assert ap.target() == Target3D(1.0, 2.0, -12.0)  # still climbing
    ap.tick(511.0, Target3D(1.0, 2.0, -11.8), landed=False)
    assert ap.target() == Target3D(1.0, 1.0, -12.0)  # up: home at that height
    ap.tick(515.0, Target3D(1.05, 1.0, -12.0), landed=False)
    assert ap.custom_mode == COPTER_LAND
    ap.tick(515.1, Target3D(1.05, 1.0, -11.0), landed=False)
    assert ap.target() == Target3D(1.05, 1.0, -10.5)  # landing at about LAND_SPEED (0.5 m/s)
    ap.tick(540.0, Target3D(1.05, 1.0, 0.0), landed=True)
    assert not ap.armed


def test_arducopter_disarms_when_left_armed_on_the_ground():
    from sim_vehicle.autopilot import COPTER_GUIDED, ArduCopterAutopilot, ArduCopterRules

    ap = ArduCopterAutopilot(ArduCopterRules(ekf_settle_s=0.0, arm_ready_s=0.0, disarm_delay_s=10.0))
    ground = Target3D(0.0, 0.0, 0.0)
    ap.request_mode(0.0, 1, COPTER_GUIDED, 0, ground)
    ap.arm(0.0, True, False, landed=True)
    ap.tick(9.9, ground, landed=True)
    assert ap.armed
    ap.tick(10.0, ground, landed=True)
    assert not ap.armed and ap.events["auto_disarm_on_ground"] == 1
    assert ap.request_mode(11.0, 1, 42, 0, ground) == M.MAV_RESULT_FAILED  # not a Copter mode


def test_daemon_profiles_never_share_mode_numbers():
    from companion import autopilots

    px4, ardu = autopilots.PX4, autopilots.ARDUCOPTER
    assert autopilots.profile_for(M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_QUADROTOR)[0] is px4
    assert autopilots.profile_for(M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_TYPE_HEXAROTOR)[0] is ardu
    p, why = autopilots.profile_for(M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_TYPE_FIXED_WING)
    assert p is None and "not a copter" in why
    p, why = autopilots.profile_for(M.MAV_AUTOPILOT_GENERIC, M.MAV_TYPE_QUADROTOR)
    assert p is None and "no profile" in why
    assert px4.control_mode_params == (1.0, 6, 0) and ardu.control_mode_params == (1.0, 4, 0)
    assert px4.in_control_mode(codec.px4_custom_mode(codec.PX4_MAIN_OFFBOARD)) and not px4.in_control_mode(4)
    assert ardu.in_control_mode(4) and not ardu.in_control_mode(codec.px4_custom_mode(codec.PX4_MAIN_OFFBOARD))
    assert ardu.mode_name(6) == "RTL" and px4.mode_name(codec.px4_custom_mode(4, 3)) == "AUTO.LOITER"


def test_flat_earth_conversion_round_trip_and_error_scale():
    from companion import geo

    lat0, lon0 = 47.397742, 8.545594
    n, e = geo.to_ned(lat0, lon0, *geo.from_ned(lat0, lon0, 123.4, -56.7))
    assert abs(n - 123.4) < 1e-9 and abs(e + 56.7) < 1e-9
    # one arc-second of latitude is ~30.9 m here; of longitude ~20.9 m
    n, e = geo.to_ned(lat0, lon0, lat0 + 1 / 3600, lon0 + 1 / 3600)
    assert abs(n - 30.87) < 0.05 and abs(e - 20.94) < 0.05
    # across the antimeridian
    assert geo.to_ned(0.0, 179.9999, 0.0, -179.9999)[1] > 0


def test_the_autopilots_own_projections():
    from companion import autopilots, geo

    lat0, lon0 = 47.397742, 8.545594
    # ArduPilot: 1e-7 degree is LOCATION_SCALING_FACTOR metres; longitude at the mean latitude
    n, e = geo.ardupilot_project(lat0, lon0, lat0 + 1e-7, lon0)
    assert abs(n - 0.011131884502145034) < 1e-9 and e == 0.0  # float: lat0 + 1e-7 - lat0 is not exactly 1e-7
    lat1 = lat0 + 0.01
    n, e = geo.ardupilot_project(lat0, lon0, lat1, lon0 + 0.01)
    assert abs(e - 0.01 * 1e7 * 0.011131884502145034 * math.cos(math.radians((lat0 + lat1) / 2))) < 1e-6
    # PX4: azimuthal equidistant: the distance from the origin is the great-circle distance on
    # PX4's sphere, and the direction is the initial bearing
    lat, lon = 47.41, 8.52
    n, e = geo.px4_project(lat0, lon0, lat, lon)
    p1, p2, dl = math.radians(lat0), math.radians(lat), math.radians(lon - lon0)
    hav = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    assert abs(math.hypot(n, e) - 2 * geo.PX4_EARTH_RADIUS_M * math.asin(math.sqrt(hav))) < 1e-6
    bearing = math.atan2(math.sin(dl) * math.cos(p2), math.cos(p1) * math.sin(p2) - math.sin(p1) * math.cos(p2) * math.cos(dl))
    assert abs(math.atan2(e, n) - bearing) < 1e-12
    # every projection inverts exactly; each profile names one
    for proj in geo.PROJECTIONS.values():
        for north, east in ((250.0, -75.0), (-3000.0, 1200.0)):
            assert max(abs(a - b) for a, b in zip(proj.forward(lat0, lon0, *proj.inverse(lat0, lon0, north, east)), (north, east))) < 1e-6
    assert {p.projection for p in autopilots.PROFILES.values()} == {"px4", "ardupilot"} <= set(geo.PROJECTIONS)
