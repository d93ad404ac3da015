"""Live-mission scenarios in process (``companion simulate``'s loop: the daemon's control loop, guards and
``MissionTrack``, the Qball plants): scripted changes and a moving target, judged against where the target
truly is.  After each change the team must re-form (``companion.lab.report.reform_times``: every vehicle
within 0.05 m of the radius, 0.01 rad/s of the rate and 0.05 rad of 2pi/N, for good); the times are
printed, and only held to a generous sanity bound."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
import yaml

from companion.lab import report, simulate
from companion.errors import ConfigError
from companion.lab.scenario import load_scenario
from companion.link.impair import Blackout, LinkFaults
from tests.conftest import SCENARIOS

BOUNDS = report.REFORM  # 0.05 m, 0.01 rad/s, 0.05 rad
REFORM_SANITY_S = 60.0


def fly(sc):
    res = simulate.run(sc)
    series, rep, end = simulate.judge(res)
    print(report.format_table(rep, end))
    return res, series, rep


@functools.lru_cache(maxsize=None)  # a run is read, never changed: the tests share them
def flown(name: str):
    return fly(load_scenario(SCENARIOS / f"{name}.yaml"))


def assert_reformed(rep, n_changes: int) -> None:
    """Every change accepted and re-formed after (the bounds then held up to the next change or the end)."""
    assert len(rep.reform_s) == n_changes
    for what, t in zip(rep.changes, rep.reform_s):
        assert t is not None and t < REFORM_SANITY_S, (what, t)


def assert_within(rep, bounds=BOUNDS) -> None:
    """Over the judged window (the scenario's ``requirements.after_s`` on)."""
    for v in rep.vehicles:
        assert v.max_radius_error_m <= bounds.radius_tol_m, v
        assert v.max_rate_error_rad_s <= bounds.rate_tol_rad_s, v
        assert v.max_gap_error_rad <= bounds.gap_tol_rad, v


def figures(rep) -> str:
    worst = (max(v.max_radius_error_m for v in rep.vehicles), max(v.max_rate_error_rad_s for v in rep.vehicles),
             max(v.max_gap_error_rad for v in rep.vehicles))
    times = ", ".join("never" if t is None else f"{t:.1f} s" for t in rep.reform_s)
    return (f"worst after {rep.requirements.after_s:g} s: radius {worst[0]:.4f} m, rate {worst[1]:.5f} rad/s, gap {worst[2]:.4f} rad"
            + (f"; re-formed in {times}" if times else ""))


def test_retarget_sequence_radius_rate_and_a_10_m_retarget_each_re_formed():
    res, series, rep = flown("case2-retarget")
    assert [a.change.via for a in res.applied] == [1, 2, 3] and all(a.accepted for a in res.applied)
    assert [a.spec.seq for a in res.applied] == [1, 2, 3]
    assert_reformed(rep, 3)
    assert_within(rep)
    assert rep.passed  # and the scenario's own, tighter, in-process bounds
    ref = series.reference
    assert (ref.radius_m[-1], ref.rate_rad_s[-1], ref.north_m[-1], ref.east_m[-1]) == (3.0, -0.1, 10.0, 0.0)
    print("case2-retarget in process: " + figures(rep))


def test_an_update_lost_to_one_vehicle_is_caught_up_from_a_re_broadcast():
    """Vehicle 3 hears nothing on the team bus from 19.5 s to 22.3 s: it misses the radius change sent to
    vehicle 1 at 20 s (and its teammates' shares: they leave its formation for a while), takes it from the
    first re-broadcast it hears (23 s: team.mission_share_s after the change), and the team re-forms."""
    sc = load_scenario(SCENARIOS / "case2-retarget.yaml")
    v = list(sc.vehicles)
    v[2] = dataclasses.replace(v[2], team_bus_rx=LinkFaults(blackouts=(Blackout(19.5, 22.3),)))
    sc = dataclasses.replace(sc, vehicles=tuple(v))
    res, series, rep = fly(sc)
    assert res.taken[1][0] == res.taken[2][0] == (1, 20.0)
    assert res.taken[3][0] == (1, pytest.approx(23.0))
    assert_reformed(rep, 3)
    assert_within(rep)
    clean = flown("case2-retarget")[2]
    assert rep.reform_s[0] > clean.reform_s[0]  # the late vehicle delayed the team's re-forming
    print(f"update lost to vehicle 3 in process: {figures(rep)} (without the blackout the first took {clean.reform_s[0]:.1f} s)")


def test_reform_time_is_when_the_bounds_hold_for_good():
    """The definition on a made-up run: in bounds from 3 s, out at 5 s, in again from 6 s until the next change."""
    t = np.arange(0.0, 20.0, 0.5)
    off = np.where((t < 13.0) | ((t >= 15.0) & (t < 16.0)), 1.0, 0.0)  # radius 1 m off before 13 s and at 15-16 s
    ref = report.Reference(*(np.zeros_like(t) for _ in range(4)), np.full_like(t, 2.0), np.full_like(t, 0.1),
                           changes=((10.0, "a"), (18.0, "b")))
    states = {1: np.column_stack([2.0 + off, np.zeros_like(t), np.zeros_like(t), 0.2 + 0.1 * off])}
    series = report.team_series(t, states, None, ref)
    assert report.reform_times(series) == (6.0, 0.0)
    never = report.team_series(t, {1: np.column_stack([np.full_like(t, 3.0), *(np.zeros_like(t) for _ in range(3))])}, None, ref)
    assert report.reform_times(never) == (None, None)


@pytest.mark.parametrize("name", ["case2-moving-line", "case2-moving-circle"])
def test_a_moving_target_is_encircled_where_it_truly_is(name):
    """FOLLOW_TARGET at 5 Hz of a line (0.3 m/s) or a circle (0.3 m/s, 0.018 m/s^2): radius, rate (relative
    to the target's motion) and gaps about the target's true position, from when the scenario judges on."""
    res, series, rep = flown(name)
    assert not rep.changes and res.last_fix_s >= res.t_s[-1] - 0.2  # heard to the end
    ref = series.reference
    travelled = float(np.sum(np.hypot(np.diff(ref.north_m), np.diff(ref.east_m))))
    assert travelled > 30.0  # the target really went somewhere: 0.3 m/s
    assert_within(rep)
    assert rep.passed  # the scenario's own in-process bounds (the paper's: 0.02 m, 0.005 rad/s, 0.02 rad)
    print(f"{name} in process: {figures(rep)}; the target moved {travelled:.1f} m")


def test_a_stale_target_is_circled_where_it_was_extrapolated_to():
    """The beacon goes silent at 50 s (last fix 49.8 s); 3 s later the target is stale and the team, on
    hold_circle, re-forms about the last fix extrapolated over the timeout and brought to rest (0.3 m/s at
    most 0.5 m/s^2, over a second: 0.15 m more), and stays there."""
    res, series, rep = flown("case2-stale-target")
    assert res.last_fix_s == pytest.approx(49.8)
    (what,) = rep.changes
    assert "stale" in what
    ref = series.reference
    late = series.t_s > 53.0
    assert np.all(ref.north_m[late] == pytest.approx(0.3 * (49.8 + 3.0) + 0.15)) and np.all(ref.vn_m_s[late] == 0.0)
    assert_reformed(rep, 1)
    assert_within(rep)
    print(f"case2-stale-target in process: {figures(rep)}")


def test_following_starts_and_stops_by_mission_changes(tmp_path):
    """``follow_from_start: false``: the team circles the fixed target until DO_FOLLOW 200 at 20 s, follows
    the moving one, and DO_FOLLOW 0 at 70 s leaves it circling where the target was then."""
    data = yaml.safe_load((SCENARIOS / "case2-moving-line.yaml").read_text())
    data["model"], data["control"] = str(SCENARIOS.parent / "qball.yaml"), str(SCENARIOS.parent / "control.yaml")
    data["target_motion"]["follow_from_start"] = False
    data["mission_changes"] = [{"at_s": 20, "follow": 200, "via": 2}, {"at_s": 70, "follow": 0, "via": 3}]
    data["requirements"]["after_s"] = 100
    path = tmp_path / "follow.yaml"
    path.write_text(yaml.safe_dump(data))
    res, series, rep = fly(load_scenario(path))
    assert [a.spec.follow_sysid for a in res.applied] == [200, None]
    stop = res.applied[1].spec.target
    there = load_scenario(path).target_motion.path.at(70.0)
    assert math.dist((stop.north_m, stop.east_m), (there.north_m, there.east_m)) < 0.05  # where the target was
    assert_reformed(rep, 2)
    assert_within(rep)
    print(f"follow by mission changes in process: {figures(rep)}")


BAD = [
    ({"mission_changes": [{"at_s": 10, "radius_m": 40.0}]}, "mission_changes[0].radius_m", "mission.limits"),
    ({"mission_changes": [{"at_s": 10, "rate_rad_s": 0.15, "radius_m": 25.0}]}, "mission_changes[0].rate_rad_s", "speed_max_m_s"),
    ({"mission_changes": [{"at_s": 10, "radius_m": 3.0, "via": 7}]}, "mission_changes[0].via", "one of the vehicles"),
    ({"mission_changes": [{"at_s": 10, "radius": 3.0}]}, "mission_changes[0].radius", "unknown key"),
    ({"mission_changes": [{"at_s": 10, "follow": 201}]}, "mission_changes[0].follow", "nothing beacons"),
    ({"mission_changes": [{"at_s": 30, "radius_m": 3.0}, {"at_s": 20, "radius_m": 2.5}]}, "mission_changes[1].at_s", "time order"),
    ({"target_motion": {"path": {"kind": "spiral"}}}, "target_motion.path.kind", "expected one of"),
    ({"target_motion": {"path": {"kind": "circle", "radius_m": 0.0}}}, "target_motion.path", "radius > 0"),
    ({"target_motion": {"path": {"kind": "line"}, "sysid": 2}}, "target_motion.sysid", "team's vehicles"),
    ({"target_motion": {"path": {"kind": "line"}, "stop_at_s": 500}}, "target_motion.stop_at_s", "before duration_s"),
    ({"target_motion": {"path": {"kind": "line"}, "rate": 5}}, "target_motion.rate", "unknown key"),
]


@pytest.mark.parametrize("extra,key,why", BAD, ids=[k for _, k, _ in BAD])
def test_a_bad_live_mission_script_is_refused_at_load_naming_file_and_key(tmp_path, extra, key, why):
    data = yaml.safe_load((SCENARIOS / "case2.yaml").read_text())
    data["model"], data["control"] = str(SCENARIOS.parent / "qball.yaml"), str(SCENARIOS.parent / "control.yaml")
    data.update(extra)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as exc:
        load_scenario(path)
    assert f"{path}: {key}: " in str(exc.value) and why in str(exc.value), str(exc.value)
