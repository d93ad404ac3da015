import math
import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.control.formation import Member, desired_rate, lyapunov, neighbours, ring_gaps

TWO_PI = 2 * math.pi


@pytest.mark.parametrize("n", range(2, 13))
def test_equal_spacing_is_an_equilibrium(n):
    rng = random.Random(n)
    offset = rng.uniform(0, TWO_PI)
    ids = list(range(1, n + 1))
    rng.shuffle(ids)
    team = [Member(ids[k], offset + k * TWO_PI / n, 0.15) for k in range(n)]
    for me in team:
        nb = neighbours(me, team)
        assert nb.n_vehicles == n
        assert nb.gap_ahead_rad == pytest.approx(TWO_PI / n, abs=1e-12)
        assert nb.separation_error_rad == pytest.approx(0.0, abs=1e-12)
        assert desired_rate(0.15, 1.0, nb) == pytest.approx(0.15, abs=1e-12)
    assert lyapunov([m.angle_rad for m in team]) == pytest.approx(0.0, abs=1e-20)


@given(st.lists(st.floats(-10, 10), min_size=1, max_size=12), st.floats(-0.5, 0.5), st.floats(0.0, 3.0))
def test_mean_desired_rate_is_the_team_rate_for_any_n(angles, rate_d, gain):
    team = [Member(i + 1, a) for i, a in enumerate(angles)]
    rates = [desired_rate(rate_d, gain, neighbours(m, team)) for m in team]
    assert sum(rates) / len(rates) == pytest.approx(rate_d, abs=1e-9)
    gaps = [g for _, g in ring_gaps(team)]
    assert all(g >= 0 for g in gaps)
    assert sum(gaps) == pytest.approx(TWO_PI, abs=1e-9)


def test_equals_paper_eq20_at_n3():
    team = [Member(1, 0.0), Member(2, 2.0), Member(3, 4.5)]
    for me in team:
        nb = neighbours(me, team)
        theta_lead_minus_lag = nb.gap_ahead_rad - nb.gap_behind_rad
        eq20 = (3 * 0.15 + 0.7 * theta_lead_minus_lag) / 3
        assert desired_rate(0.15, 0.7, nb) == pytest.approx(eq20)


def test_alone_is_a_plain_orbit():
    me = Member(4, 1.0, 0.1)
    nb = neighbours(me, [])
    assert nb.n_vehicles == 1
    assert nb.gap_ahead_rad == pytest.approx(TWO_PI)
    assert desired_rate(0.15, 2.0, nb) == 0.15


def test_own_echo_is_ignored():
    me = Member(1, 0.0)
    nb = neighbours(me, [Member(1, 3.0), Member(2, math.pi)])
    assert nb.n_vehicles == 2


def test_coincident_vehicles_are_pushed_apart_deterministically():
    a, b = Member(1, 1.0), Member(2, 1.0)
    ra = desired_rate(0.15, 1.0, neighbours(a, [b]))
    rb = desired_rate(0.15, 1.0, neighbours(b, [a]))
    assert ra < 0.15 < rb  # sysid 1 falls back, sysid 2 moves ahead


def test_speeds_up_when_the_gap_ahead_is_larger():
    team = [Member(1, 0.0), Member(2, 0.5), Member(3, 3.0)]
    nb = neighbours(team[1], team)  # ahead gap 2.5, behind gap 0.5
    assert nb.ahead_sysid == 3 and nb.behind_sysid == 1
    assert desired_rate(0.15, 1.0, nb) > 0.15


def test_lyapunov_matches_eq16():
    angles = [0.0, 1.0, 2.5]
    gaps = [1.0, 1.5, TWO_PI - 2.5]
    assert lyapunov(angles) == pytest.approx(0.5 * sum((g - TWO_PI / 3) ** 2 for g in gaps))
