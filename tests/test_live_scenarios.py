"""Live-mission scenarios in process (``companion simulate``'s loop: the daemon's control loop, guards and
``MissionTrack``, the Qball plants): scripted changes and a moving target, judged against where the target
truly is.  After each change the team must re-form (``companion.lab.report.reform_times``: every vehicle
within 0.05 m of the radius, 0.01 rad/s of the rate and 0.05 rad of 2pi/N, for good); the times are
printed, and only held to a generous sanity bound."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.lab import report, simulate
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
    return f"worst after {rep.requirements.after_s:g} s: radius {worst[0]:.4f} m, rate {worst[1]:.5f} rad/s, gap {worst[2]:.4f} rad; re-formed in {times}"


def test_retarget_sequence_radius_rate_and_a_10_m_retarget_each_re_formed():
    sc = load_scenario(SCENARIOS / "case2-retarget.yaml")
    res, series, rep = fly(sc)
    assert [a.change.via for a in res.applied] == [1, 2, 3] and all(a.accepted for a in res.applied)
    assert [a.spec.seq for a in res.applied] == [1, 2, 3]
    assert_reformed(rep, 3)
    assert_within(rep)
    assert rep.passed  # and the scenario's own, tighter, in-process bounds
    ref = series.reference
    assert (ref.radius_m[-1], ref.rate_rad_s[-1], ref.north_m[-1], ref.east_m[-1]) == (3.0, -0.1, 10.0, 0.0)
    print("case2-retarget in process: " + figures(rep))


def test_an_update_lost_to_one_vehicle_is_caught_up_from_a_re_broadcast():
    """Vehicle 3 hears nothing on the team bus from 29.5 s to 32.3 s: it misses the radius change sent to
    vehicle 1 at 30 s (and its teammates' shares: they leave its formation for a while), takes it from the
    first re-broadcast it hears (33 s: team.mission_share_s after the change), and the team re-forms."""
    sc = load_scenario(SCENARIOS / "case2-retarget.yaml")
    v = list(sc.vehicles)
    v[2] = dataclasses.replace(v[2], team_bus_rx=LinkFaults(blackouts=(Blackout(29.5, 32.3),)))
    sc = dataclasses.replace(sc, vehicles=tuple(v))
    res, series, rep = fly(sc)
    assert res.taken[1][0] == res.taken[2][0] == (1, 30.0)
    assert res.taken[3][0] == (1, pytest.approx(33.0))
    assert_reformed(rep, 3)
    assert_within(rep)
    clean = fly(load_scenario(SCENARIOS / "case2-retarget.yaml"))[2]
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
