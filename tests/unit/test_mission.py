"""The live mission, pure: checking an update, the team's ordering, transitions, a followed target."""

from __future__ import annotations

import dataclasses
import math

import pytest

from companion.control.settings import FollowSettings, Mission, SeparationSettings, Target
from companion.mission import Blend, Change, Fix, MissionSpec, MissionTrack, Refused, blend_duration_s, from_config, propose

CFG = Mission(radius_m=2.0, rate_rad_s=0.15)
SEP = SeparationSettings()


def _propose(change: Change, current: MissionSpec | None = None, n: int = 3, config: Mission = CFG, to_local=None) -> MissionSpec:
    return propose(current or from_config(config), change, 7, config, SEP, n, to_local)


def test_an_update_is_the_next_sequence_from_this_vehicle_and_keeps_the_rest():
    spec = _propose(Change(radius_m=3.0))
    assert (spec.seq, spec.origin_sysid, spec.radius_m, spec.rate_rad_s, spec.target) == (1, 7, 3.0, 0.15, CFG.target)
    spec2 = _propose(Change(rate_rad_s=-0.1), spec)
    assert (spec2.seq, spec2.radius_m, spec2.rate_rad_s) == (2, 3.0, -0.1)


@pytest.mark.parametrize("change, field, words", [
    (Change(radius_m=0.5), "radius", "mission.limits [1, 30] m"),
    (Change(radius_m=31.0), "radius", "mission.limits [1, 30] m"),
    (Change(radius_m=math.nan), "radius", "finite"),
    (Change(rate_rad_s=-0.6), "rate", "rate_max_rad_s 0.5"),
    (Change(radius_m=10.0, rate_rad_s=0.4), "rate", "speed_max_m_s 3"),
    (Change(target=Target(north_m=600.0)), "target", "target_max_distance_m 500"),
    (Change(target=Target(lat_deg=47.0, lon_deg=8.0)), "target", "GPS origin"),
    (Change(follow_sysid=9), "follow", "GPS origin"),
    (Change(), "update", "no change"),
])
def test_an_update_outside_the_bounds_is_refused_saying_why(change, field, words):
    with pytest.raises(Refused) as exc:
        _propose(change)
    assert exc.value.field == field and words in str(exc.value)


def test_a_radius_too_small_for_the_team_heard_is_refused_with_the_radius_needed():
    with pytest.raises(Refused, match="a radius of at least"):
        _propose(Change(radius_m=1.0), n=8)
    assert _propose(Change(radius_m=1.0), n=2).radius_m == 1.0


def test_newest_wins_by_sequence_then_by_origin():
    a, b = MissionSpec(4, 2, CFG.target, 2.0, 0.1), MissionSpec(4, 3, CFG.target, 3.0, 0.1)
    assert b.newer_than(a) and not a.newer_than(b) and not a.newer_than(a)
    assert MissionSpec(5, 1, CFG.target, 2.0, 0.1).newer_than(b)


def _trace(track: MissionTrack, t0: float, t1: float, dt: float = 0.01):
    out = []
    t = t0
    while t <= t1 + 1e-9:
        now = track.at(t)
        out.append((t, now))
        t += dt
    return out


def _speeds(trace):
    pos = [(now.mission.target.north_m, now.mission.target.east_m) for _, now in trace]
    dt = trace[1][0] - trace[0][0]
    v = [((b[0] - a[0]) / dt, (b[1] - a[1]) / dt) for a, b in zip(pos, pos[1:])]
    acc = [math.hypot(b[0] - a[0], b[1] - a[1]) / dt for a, b in zip(v, v[1:])]
    return [math.hypot(*x) for x in v], acc


def test_a_retarget_moves_the_centre_smoothly_within_the_transition_limits():
    track = MissionTrack(CFG)
    track.at(0.0)
    spec = _propose(Change(target=Target(north_m=10.0)))
    track.set(spec, 5.0)
    trace = _trace(track, 5.0, 40.0)
    speeds, accels = _speeds(trace)
    tr = CFG.transition
    assert max(speeds) <= tr.target_speed_m_s * 1.01 and max(speeds) > 0.5 * tr.target_speed_m_s
    assert max(accels) <= tr.target_accel_m_s2 * 1.05
    first, last = trace[0][1].mission.target, trace[-1][1].mission.target
    assert (first.north_m, first.east_m) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert (last.north_m, last.east_m) == (10.0, 0.0) and not trace[-1][1].transition
    # the reported velocity is the centre's (the controllers' feed-forward)
    mid = trace[len(trace) // 8][1]
    assert mid.transition and mid.motion.vn_m_s > 0.1


def test_radius_and_rate_changes_ramp_within_their_limits():
    track = MissionTrack(CFG)
    s1 = _propose(Change(radius_m=3.0))
    track.set(s1, 0.0)
    trace = _trace(track, 0.0, 30.0)
    r = [now.mission.radius_m for _, now in trace]
    assert r[0] == pytest.approx(2.0) and r[-1] == 3.0
    assert max(abs(b - a) / 0.01 for a, b in zip(r, r[1:])) <= CFG.transition.radius_speed_m_s * 1.01
    track.set(_propose(Change(rate_rad_s=-0.1), s1), 30.0)
    trace = _trace(track, 30.0, 60.0)
    w = [now.mission.rate_rad_s for _, now in trace]
    assert w[0] == pytest.approx(0.15) and w[-1] == -0.1
    assert max(abs(b - a) / 0.01 for a, b in zip(w, w[1:])) <= CFG.transition.rate_accel_rad_s2 * 1.01


def test_a_new_mission_in_the_middle_of_a_transition_keeps_the_centre_moving_continuously():
    track = MissionTrack(CFG)
    s1 = _propose(Change(target=Target(north_m=10.0)))
    track.set(s1, 0.0)
    before = track.at(4.0)
    track.set(_propose(Change(target=Target(east_m=-10.0)), s1), 4.0)
    after = track.at(4.0)
    assert after.mission.target.north_m == pytest.approx(before.mission.target.north_m, abs=1e-9)
    assert after.motion.vn_m_s == pytest.approx(before.motion.vn_m_s, abs=1e-9)
    speeds, _ = _speeds(_trace(track, 4.0, 60.0))
    assert max(speeds) <= CFG.transition.target_speed_m_s + abs(before.motion.vn_m_s) + 0.01
    end = track.at(60.0).mission.target
    assert (end.north_m, end.east_m) == (0.0, -10.0)


FOLLOW = dataclasses.replace(CFG, follow=FollowSettings(sysid=200, timeout_s=2.0))


def _line(t: float) -> tuple[float, float]:
    return 0.3 * t, 0.0


@pytest.mark.parametrize("with_velocity", [True, False])
def test_a_followed_target_is_extrapolated_between_fixes(with_velocity):
    track = MissionTrack(FOLLOW, to_local=lambda lat, lon: (0.0, 0.0))
    first = track.at(0.0)
    assert not first.stale and (first.mission.target.north_m, first.mission.target.east_m) == (0.0, 0.0)  # not heard yet: the configured target
    for k in range(0, 60):  # 5 Hz for 12 s
        t = 0.2 * k
        n, e = _line(t)
        track.on_fix(Fix(t, n, e, 0.3 if with_velocity else None, 0.0 if with_velocity else None))
    now = track.at(11.9)  # between fixes, after the first fix's blend is done
    assert not now.stale and not now.transition
    assert now.mission.target.north_m == pytest.approx(0.3 * 11.9, abs=0.01)
    assert now.motion.vn_m_s == pytest.approx(0.3, abs=0.01)


def test_a_stale_target_with_hold_circle_stops_smoothly_where_it_was_extrapolated_to():
    track = MissionTrack(FOLLOW, to_local=lambda lat, lon: (0.0, 0.0))
    for k in range(0, 50):
        t = 0.2 * k
        track.on_fix(Fix(t, *_line(t), 0.3, 0.0))
    trace = _trace(track, 9.8, 40.0)
    speeds, accels = _speeds(trace)
    assert trace[0][1].motion.vn_m_s == pytest.approx(0.3)
    assert any(now.stale for _, now in trace) and not any(now.hold for _, now in trace)
    assert max(accels) <= FOLLOW.transition.target_accel_m_s2 * 1.05
    assert speeds[-1] < 1e-6 and trace[-1][1].motion.vn_m_s == 0.0
    # it stopped about where the last fix (9.8 s) extrapolated to at the timeout, plus the blend's run-out
    assert 0.3 * 9.8 + 0.3 * 2.0 - 0.01 <= trace[-1][1].mission.target.north_m <= 0.3 * 9.8 + 0.3 * 2.0 + 1.0


def test_a_stale_target_with_stop_says_hold_and_a_fresh_fix_flies_again():
    cfg = dataclasses.replace(FOLLOW, follow=dataclasses.replace(FOLLOW.follow, on_stale="stop"))
    track = MissionTrack(cfg, to_local=lambda lat, lon: (0.0, 0.0))
    assert not track.at(0.0).hold and track.at(2.5).hold  # not heard within the timeout: stale
    track.on_fix(Fix(1.0, 5.0, 0.0, 0.3, 0.0))
    assert not track.at(1.1).hold
    assert track.at(3.5).hold
    track.on_fix(Fix(4.0, 6.0, 0.0, 0.3, 0.0))
    now = track.at(4.0)
    assert not now.hold and now.mission.target.north_m == pytest.approx(6.0)


def test_blend_durations_keep_speed_and_acceleration():
    T = blend_duration_s((10.0, 0.0), (0.0, 0.0), 1.0, 0.5)
    b = Blend(0.0, T, 10.0, 0.0)
    assert max(abs(b.at(i * T / 200)[1]) for i in range(201)) <= 1.0 + 1e-9
    assert max(abs(b.at(i * T / 200)[2]) for i in range(201)) <= 0.5 + 1e-9
    assert blend_duration_s((0.0,), (0.0,), 1.0, 1.0) == 0.0


def test_two_messages_of_the_same_instant_are_one_fix_not_a_reorder():
    track = MissionTrack(FOLLOW, to_local=lambda lat, lon: (0.0, 0.0))
    assert track.on_fix(Fix(1.0, 5.0, 0.0))  # GLOBAL_POSITION_INT without velocity, say
    assert track.on_fix(Fix(1.0, 5.01, 0.0, 0.3, 0.0))  # FOLLOW_TARGET, same arrival instant, with velocity
    assert not track.on_fix(Fix(0.9, 4.9, 0.0))  # older: dropped
    assert track.track.last.north_m == 5.01 and track.track.vn == 0.3 and track.track.dropped == 1


def test_a_target_faster_than_follow_max_speed_is_not_chased():
    track = MissionTrack(FOLLOW, to_local=lambda lat, lon: (0.0, 0.0))
    for k in range(10):
        track.on_fix(Fix(0.2 * k, 0.5 * 0.2 * k, 0.0, 0.5, 0.0))
    assert not track.at(1.9).stale
    for k in range(10, 20):
        track.on_fix(Fix(0.2 * k, 3.0 * 0.2 * k, 0.0, 3.0, 0.0))  # 3 m/s: above follow.max_speed_m_s (2)
    now = track.at(3.9)
    assert now.stale and not now.hold
    trace = _trace(track, 3.9, 40.0)
    assert all(now.motion.vn_m_s >= -1e-9 for _, now in trace)  # slows to a stop, never comes back
    _, accels = _speeds(trace)
    assert max(accels) <= FOLLOW.transition.target_accel_m_s2 * 1.05
    assert trace[-1][1].motion.vn_m_s == 0.0  # its motion stopped: the team circles where the chase ended


def test_after_the_vehicle_clock_restarts_the_mission_is_flown_without_old_times():
    track = MissionTrack(FOLLOW, to_local=lambda lat, lon: (0.0, 0.0))
    for k in range(1, 50):
        track.on_fix(Fix(100.0 + 0.2 * k, 30.0 + 0.06 * k, 0.0, 0.3, 0.0))
    track.set(_propose(Change(radius_m=3.0), track.spec, config=FOLLOW, to_local=lambda lat, lon: (0.0, 0.0)), 110.0)  # under way
    track.clock_restarted()
    assert track.on_fix(Fix(1.0, 40.0, 0.0, 0.3, 0.0))  # not "older than the last fix"
    now = track.at(1.0)
    assert now.mission.radius_m == 3.0 and not now.transition
    assert now.mission.target.north_m == pytest.approx(40.0)


def test_a_vehicle_may_not_be_asked_to_follow_itself():
    with pytest.raises(Refused, match="cannot follow itself"):
        _propose(Change(follow_sysid=7), to_local=lambda lat, lon: (0.0, 0.0))  # _propose proposes as system 7
