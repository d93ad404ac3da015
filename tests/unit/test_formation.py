import math
import random

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from companion.control.formation import FormingUp, Member, Ring, desired_rate, lyapunov, neighbours, ring_gaps

TWO_PI = 2 * math.pi


def evenly_spaced_team(n: int) -> list[Member]:
    """n vehicles exactly 2 pi / n apart from a random offset, their sysids shuffled (seeded by n)."""
    rng = random.Random(n)
    offset = rng.uniform(0, TWO_PI)
    ids = list(range(1, n + 1))
    rng.shuffle(ids)
    return [Member(ids[k], offset + k * TWO_PI / n, 0.15) for k in range(n)]


@pytest.mark.parametrize("n", range(2, 13))
def test_equal_spacing_is_an_equilibrium(n):
    team = evenly_spaced_team(n)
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


# -- the slot law ------------------------------------------------------------------------------

from companion.control.formation import slot_errors, slots  # noqa: E402


@pytest.mark.parametrize("n", [1, 2, 3, 7, 20, 40])
def test_slots_equal_spacing_is_an_equilibrium(n):
    team = evenly_spaced_team(n)
    for me in team:
        sl = slots(me, team, gain_per_s=0.5, max_correction_rad_s=0.15)
        assert sl.n_vehicles == n
        assert sl.error_rad == pytest.approx(0.0, abs=1e-12)
        assert sl.correction_rad_s == pytest.approx(0.0, abs=1e-12)
        assert sl.slot_rate_rad_s == pytest.approx(0.15)


@given(st.lists(st.floats(-10, 10), min_size=1, max_size=40), st.floats(0.05, 3.0), st.floats(0.01, 1.0))
def test_slot_corrections_sum_to_zero_and_respect_the_limit_for_any_n(angles, gain, limit):
    """The mean desired rate stays the mission's for any N: every vehicle derives the same slots and
    the same scale, so the corrections sum to zero even when the largest is limited."""
    team = [Member(i + 1, a) for i, a in enumerate(angles)]
    sls = [slots(m, team, gain, limit) for m in team]
    assert sum(s.correction_rad_s for s in sls) == pytest.approx(0.0, abs=1e-9)
    assert max(abs(s.correction_rad_s) for s in sls) <= limit + 1e-12
    assert len({round(s.scale, 12) for s in sls}) == 1  # one scale, computed alike by everyone
    errors = [e for _, e in slot_errors(team)]
    assert sum(errors) == pytest.approx(0.0, abs=1e-9)


@given(st.lists(st.floats(0, TWO_PI, exclude_max=True), min_size=2, max_size=30, unique=True), st.floats(-20, 20))
def test_slot_errors_are_the_gaps_errors_accumulated_and_do_not_depend_on_where_angle_zero_is(angles, turn):
    """e_(k+1) - e_k = 2 pi/N - gap_k, and turning the whole team (so that some vehicle crosses the
    angle 0 and the sort starts elsewhere) leaves every vehicle's error as it was."""
    ordered = sorted(angles)
    gaps = [b - a for a, b in zip(ordered, ordered[1:])] + [ordered[0] + TWO_PI - ordered[-1]]
    assume(min(gaps) > 1e-6)  # ties go by sysid: an exact tie may flip when turned
    team = [Member(i + 1, a) for i, a in enumerate(angles)]
    n = len(team)
    errors = dict((m.sysid, e) for m, e in slot_errors(team))
    ring = ring_gaps(team)
    for k, (m, gap) in enumerate(ring):
        nxt = ring[(k + 1) % n][0]
        assert errors[nxt.sysid] - errors[m.sysid] == pytest.approx(TWO_PI / n - gap, abs=1e-9)
    turned = dict((m.sysid, e) for m, e in slot_errors([Member(m.sysid, m.angle_rad + turn) for m in team]))
    for s in errors:
        assert turned[s] == pytest.approx(errors[s], abs=1e-7)


def test_slots_are_the_rotation_that_moves_the_team_least():
    team = [Member(1, 0.1), Member(2, 1.9), Member(3, 4.4)]
    errors = [e for _, e in slot_errors(team)]
    best = sum(e * e for e in errors)
    for phi in [k * 0.001 for k in range(-3000, 3000)]:  # every other rotation of the same (ordered) slots
        moved = [phi + TWO_PI * k / 3 - m.angle_rad for k, m in enumerate(team)]
        assert sum(e * e for e in moved) >= best - 1e-12


def test_slots_alone_is_a_plain_orbit_and_own_echoes_are_ignored():
    me = Member(4, 1.0, 0.1)
    alone = slots(me, [], 0.5, 0.2)
    assert (alone.n_vehicles, alone.error_rad, alone.correction_rad_s) == (1, 0.0, 0.0)
    assert slots(me, [Member(4, 3.0), Member(2, 1.0 + math.pi)], 0.5, 0.2).n_vehicles == 2


def test_slots_push_coincident_vehicles_apart_deterministically():
    a, b = Member(1, 1.0), Member(2, 1.0)
    ra, rb = slots(a, [b], 0.5, 1.0).correction_rad_s, slots(b, [a], 0.5, 1.0).correction_rad_s
    assert ra < 0.0 < rb and ra == pytest.approx(-rb)  # sysid 1 falls back, sysid 2 moves ahead


def _fly_kinematic(law, n, seed, seconds=200.0, dt=0.1):
    """Vehicles that fly exactly the rate their law asks for: (time every gap is within 0.05 rad of 2pi/N,
    the smallest gap seen, the mean rate's largest deviation from the mission's)."""
    rng = random.Random(seed)
    angles = {s: rng.uniform(0, TWO_PI) for s in range(1, n + 1)}
    rate_d, settled, smallest, worst_mean = 0.15, None, TWO_PI, 0.0
    for k in range(int(seconds / dt)):
        team = [Member(s, a) for s, a in angles.items()]
        if law == "slots":
            rates = {m.sysid: rate_d + slots(m, team, 0.5, 0.15).correction_rad_s for m in team}
        else:
            rates = {m.sysid: desired_rate(rate_d, 0.5, neighbours(m, team)) for m in team}
        worst_mean = max(worst_mean, abs(sum(rates.values()) / n - rate_d))
        gaps = [g for _, g in ring_gaps(team)]
        smallest = min(smallest, min(gaps))
        if max(abs(g - TWO_PI / n) for g in gaps) <= 0.05:
            settled = k * dt if settled is None else settled
        else:
            settled = None
        angles = {s: a + rates[s] * dt for s, a in angles.items()}
    return settled, smallest, worst_mean


def test_with_ideal_tracking_the_slot_law_settles_as_fast_for_forty_vehicles_as_for_three():
    """Every slot error decays at the same rate whatever N is; the ring law's slowest mode does not."""
    for seed in (1, 2):
        t3, _, mean3 = _fly_kinematic("slots", 3, seed)
        t40, smallest40, mean40 = _fly_kinematic("slots", 40, seed)
        assert t3 is not None and t40 is not None
        assert t40 <= 1.5 * max(t3, 5.0), (t3, t40)
        assert max(mean3, mean40) <= 1e-9  # the mean rate is the mission's throughout
        assert smallest40 > 0.0  # no gap ever closed: the order was kept
        ring40, _, _ = _fly_kinematic("ring", 40, seed)
        assert ring40 is None or ring40 > 4 * t40, (ring40, t40)


def test_with_ideal_tracking_each_gap_moves_monotonically_to_its_share():
    """e' = -s gain e for every vehicle: each gap goes from where it started to 2pi/N without overshoot."""
    rng = random.Random(5)
    n, dt = 12, 0.05
    angles = {s: rng.uniform(0, TWO_PI) for s in range(1, n + 1)}
    start = {m.sysid: g for m, g in ring_gaps([Member(s, a) for s, a in angles.items()])}
    for _ in range(1500):
        team = [Member(s, a) for s, a in angles.items()]
        for m, g in ring_gaps(team):
            lo, hi = sorted((start[m.sysid], TWO_PI / n))
            assert lo - 1e-9 <= g <= hi + 1e-9
        angles = {m.sysid: m.angle_rad + (0.15 + slots(m, team, 0.5, 0.15).correction_rad_s) * dt for m in team}


def test_a_vehicle_crossing_the_circle_is_given_a_slot_and_the_team_holds_the_gap_there():
    """Pinned (out of the formation, crossing the circle): N + P slots, placed so that the pinned one
    sits in its slot, moving at its rate; the flying ones' errors are to those slots."""
    import math as _m

    from companion.control.formation import Ring

    # 2 and 3 at 100 and 200 degrees, a vehicle coming down onto the circle at 0 degrees, still
    r2 = Ring(2, _m.radians(100.0), 0.15, [(3, _m.radians(200.0), 0.15)], pinned=[(1, 0.0, 0.0)]).slots(0.5, 10.0)
    r3 = Ring(3, _m.radians(200.0), 0.15, [(2, _m.radians(100.0), 0.15)], pinned=[(1, 0.0, 0.0)]).slots(0.5, 10.0)
    assert r2.n_vehicles == r3.n_vehicles == 3
    assert _m.degrees(r2.error_rad) == pytest.approx(20.0) and _m.degrees(r3.error_rad) == pytest.approx(40.0)  # to 120, 240
    assert r2.slot_rate_rad_s == 0.0  # the slots hold still with it
    # without it the two would space by their own mean: 150 and 330
    free = Ring(2, _m.radians(100.0), 0.15, [(3, _m.radians(200.0), 0.15)]).slots(0.5, 10.0)
    assert free.n_vehicles == 2 and _m.degrees(free.error_rad) == pytest.approx(-40.0)


def test_forming_up_takes_the_forming_gain_until_the_team_is_formed_and_only_a_disruption_brings_it_back():
    """``FormingUp``: the forming gain from the start, eased to the steady one over the last stretch
    (twice the exit error down to it), latched off within the exit error; formed, errors between exit
    and enter keep the steady gain (the shares' noise does not switch it); over enter, forming again."""
    f = FormingUp(0.5, 1.5, enter_rad=0.1, exit_rad=0.02)
    assert f(0.5) == 1.5 and f(0.04) == 1.5  # forming, from the start
    assert f(0.03) == pytest.approx(1.0)  # eased: half way between 0.04 and 0.02
    assert f(0.019) == 0.5 and not f.forming  # formed
    for e in (0.03, 0.05, 0.099, 0.01):
        assert f(e) == 0.5 and not f.forming  # noise within enter: still formed
    assert f(0.2) == 1.5 and f.forming  # a disruption (a teammate joined, the mission changed)
    assert FormingUp(0.5, 1.5, 0.1, 0.02)(math.nan) == 1.5  # a NaN error: not taken as formed


@given(st.lists(st.floats(-10, 10), min_size=2, max_size=20))
def test_with_the_forming_gain_the_slot_corrections_still_sum_to_zero(angles):
    """Every vehicle's ``FormingUp`` sees the same largest slot error, so all take one gain."""
    team = [Member(i + 1, a) for i, a in enumerate(angles)]
    sls = []
    for m in team:
        ring = Ring.of(m, [t for t in team if t.sysid != m.sysid])
        sls.append(ring.slots(0.5, 10.0, FormingUp(0.5, 1.5, 0.1, 0.02)))
    assert sum(s.correction_rad_s for s in sls) == pytest.approx(0.0, abs=1e-9)
