"""The separation cells (companion.control.separation), the active-set QP and the MPC that keeps a cell."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control import qp, separation
from companion.control.mpc import R, RDOT, THETA, THETADOT, FastMpc, MpcReference, MpcSettings
from companion.control.mpc_cvxpy import ReferenceMpc
from companion.control.settings import Mission, SeparationSettings, TeammateReport

SEP = SeparationSettings()
MISSION = Mission(radius_m=10.0, rate_rad_s=0.15, min_separation_m=1.0)
D_C = MISSION.min_separation_m + SEP.margin_m


def xy(r, th):
    return r * math.cos(th), r * math.sin(th)


def cell_of(sysid, r, th, rate, mates, now=0.0, mission=MISSION, sep=SEP):
    return separation.cell(sysid, th, r, rate, mates, now, mission, sep, 1.0)


def test_two_cells_are_mirror_images_the_separation_plus_margin_apart():
    """Each keeps (d - D_c)/2 of room towards the other: moving up to it, the two stay D_c apart."""
    pa, pb = (10.0, 0.3), (10.8, 0.45)  # polar: (r, angle), 1.8 m apart
    ca = cell_of(1, *pa, 0.1, [TeammateReport(2, pb[1], 0.2, pb[0], 0.0)])
    cb = cell_of(2, *pb, 0.2, [TeammateReport(1, pa[1], 0.1, pa[0], 0.0)])
    d = math.dist(xy(*pa), xy(*pb))
    assert ca.room_m == cb.room_m == pytest.approx(((d - D_C) / 2,))
    assert ca.rate_rad_s == cb.rate_rad_s == pytest.approx((0.15,))  # the pair's mean rate: both turn their half-planes alike
    # each one's normal, in the local frame, points at the other
    for (r, th), c, (r2, th2) in ((pa, ca, pb), (pb, cb, pa)):
        n = (c.radial[0] * math.cos(th) - c.along[0] * math.sin(th), c.radial[0] * math.sin(th) + c.along[0] * math.cos(th))
        to = np.subtract(xy(r2, th2), xy(r, th))
        assert n == pytest.approx(tuple(to / np.linalg.norm(to)))
    # both moved by their full room along their normals: exactly D_c apart
    moved_a = np.add(xy(*pa), ca.room_m[0] * (np.subtract(xy(*pb), xy(*pa)) / d))
    moved_b = np.add(xy(*pb), cb.room_m[0] * (np.subtract(xy(*pa), xy(*pb)) / d))
    assert math.dist(moved_a, moved_b) == pytest.approx(D_C)


def test_only_the_nearest_teammates_within_reach_are_in_the_cell_and_an_old_share_leaves_less_room():
    mates = [TeammateReport(10 + k, 0.05 * k, 0.15, 10.0, 0.0) for k in range(1, 12)]
    c = cell_of(1, 10.0, 0.0, 0.15, mates, now=0.0)
    assert c.sysids == tuple(range(11, 11 + SEP.max_neighbours))  # nearest first
    assert all(d < D_C + SEP.reach_m for d in c.distance_m)
    far = cell_of(1, 10.0, 0.0, 0.15, [TeammateReport(2, 1.0, 0.15, 10.0, 0.0)])  # 9.6 m away
    assert far is None
    fresh = cell_of(1, 10.0, 0.0, 0.15, [TeammateReport(2, 0.2, 0.0, 10.0, 0.0)], now=0.0)
    old = cell_of(1, 10.0, 0.0, 0.15, [TeammateReport(2, 0.2, 0.0, 10.0, -0.4)], now=0.0)
    assert old.room_m[0] == pytest.approx(fresh.room_m[0] - SEP.uncertainty_m_s * 0.4)


def test_a_lost_teammate_is_a_fixed_obstacle_where_it_was_last_heard_and_out_of_the_formation():
    """Its daemon stopped, its vehicle holds: the cell neither moves it on by its last rate nor turns
    about the target with it, and it is as uncertain as a share just gone stale (not ever more)."""
    from companion.control.step import formation_reference
    from companion.control.settings import ControllerSettings
    from companion.link.codec import TeamShare
    from companion.team import TeamTable

    table = TeamTable(1, "encircle", stale_after_s=1.0, lost_obstacle_s=60.0)
    assert table.on_share(TeamShare(2, "encircle", 1_000_000, 0.2, 0.15, 10.0), now_s=0.0)
    assert [m.sysid for m in table.fresh(0.5)] == [2] and table.lost(0.5) == []
    assert table.fresh(30.0) == [] and [m.sysid for m in table.lost(30.0)] == [2] and table.lost(30.0)[0].lost
    assert table.lost(61.5) == []  # lost_obstacle_s after it went stale: forgotten
    lost = table.lost(30.0)
    c = cell_of(1, 10.0, 0.0, 0.15, lost, now=30.0)
    d = math.dist(xy(10.0, 0.0), xy(10.0, 0.2))  # where it was heard, not 30 s x 0.15 rad/s on
    assert c.distance_m == pytest.approx((d,))
    assert c.rate_rad_s == (0.0,)  # the half-plane stays put
    assert c.room_m == pytest.approx(((d - D_C) / 2 - SEP.uncertainty_m_s * SEP.lost_uncertainty_s,))
    fr = formation_reference(1, 0.0, 0.15, lost, 30.0, MISSION, ControllerSettings(), 10.0)
    assert fr.neighbours.n_vehicles == 1 and fr.rate_rad_s == pytest.approx(MISSION.rate_rad_s)  # alone in the formation
    assert fr.cell is not None and fr.cell.sysids == (2,)  # but kept clear of


def out_of_formation(sysid, r, th, stamp=0.0, vr=0.0, rate=0.0, up=2.0, climb=0.0):
    return TeammateReport(sysid, th, rate, r, stamp, in_formation=False, radial_speed_m_s=vr, up_m=up, climb_m_s=climb)


def test_a_teammate_out_of_the_formation_gives_no_way_the_vehicle_keeps_the_whole_distance():
    """It does not keep a cell: all of d - D_c is this vehicle's room, and its half-plane does not turn."""
    pa, pb = (10.0, 0.3), (10.8, 0.45)
    d = math.dist(xy(*pa), xy(*pb))
    c = cell_of(1, *pa, 0.1, [out_of_formation(2, pb[0], pb[1])])
    assert c.room_m == pytest.approx((d - D_C,)) and c.rate_rad_s == (0.0,) and c.closing_m_s == ()
    # in the formation the same teammate would share the room and turn with the pair
    mate = cell_of(1, *pa, 0.1, [TeammateReport(2, pb[1], 0.2, pb[0], 0.0)])
    assert mate.room_m == pytest.approx(((d - D_C) / 2,)) and mate.rate_rad_s == pytest.approx((0.15,))


def test_one_coming_at_the_vehicle_closes_its_half_plane_and_is_constrained_from_farther():
    """Moving at 3 m/s straight at the vehicle: closing 3 m/s; moving away: 0; reach grows by closing x lookahead."""
    here = (10.0, 0.0)
    # 2 m inside of the vehicle along the radius, coming outwards at it (radial speed +3), then going in
    coming = cell_of(1, *here, 0.15, [out_of_formation(2, 8.0, 0.0, vr=3.0)])
    going = cell_of(1, *here, 0.15, [out_of_formation(2, 8.0, 0.0, vr=-3.0)])
    assert coming.closing_m_s == pytest.approx((3.0,)) and going.closing_m_s == ()
    assert coming.radial == pytest.approx((-1.0,))  # the half-plane faces the teammate, inwards
    # its share is 0.5 s old: moved on 1.5 m along its velocity, 0.5 m away now
    old = cell_of(1, *here, 0.15, [out_of_formation(2, 8.0, 0.0, stamp=-0.5, vr=3.0)])
    assert old.distance_m == pytest.approx((0.5,))
    assert old.room_m == pytest.approx((0.5 - D_C - SEP.uncertainty_m_s * 0.5,))
    # 8 m away is beyond reach (D_c + reach_m = 4.2 m) when still, within it at 3 m/s (8 - 3 x 2 s lookahead)
    assert cell_of(1, *here, 0.15, [out_of_formation(2, 2.0, 0.0)]) is None
    assert cell_of(1, *here, 0.15, [out_of_formation(2, 2.0, 0.0, vr=3.0)]).sysids == (2,)


def test_the_layer_keeps_teammates_out_of_the_formation_near_this_height_and_every_one_below():
    """``in_layer``: one higher by vertical_clearance_m (1.5 m) plus its climb rate x
    obstacle_lookahead_s (2 s) is flown under; one at or below this vehicle is always gone round
    (a LAND of this vehicle would come down on it)."""
    def layer(up, climb=0.0, **kw):
        return separation.in_layer(2.0, out_of_formation(2, 10.0, 0.0, up=up, climb=climb, **kw), 0.0, SEP, 1.0)
    assert layer(2.0) and layer(0.6) and layer(3.4)
    assert not layer(12.0)  # gone up to its return altitude: flown under
    assert layer(0.0) and layer(-5.0)  # landed on the circle (or below this vehicle's ground): gone round, never flown over
    assert layer(0.0, climb=0.5)  # taking off from under the circle
    assert layer(8.0, climb=-3.0) and not layer(9.0, climb=-2.0)  # coming down: 6 < 1.5 + 6; 7 = 1.5 + 4 + 1.5 > 5.5
    assert layer(None)  # a height not known: in every layer
    for t in (TeammateReport(2, 0.0, 0.15, 10.0, 0.0, up_m=12.0),  # in the formation: at every height
              TeammateReport(2, 0.0, 0.15, 10.0, 0.0, lost=True, in_formation=False, up_m=12.0)):  # lost: may do anything
        assert separation.in_layer(2.0, t, 0.0, SEP, 1.0)
    # its height moved on by its climb to now, for at most max_extrapolation_s: 1 m above, 0.9 m after 20 s at -0.1 m/s
    flat = SeparationSettings(vertical_clearance_m=1.0, obstacle_lookahead_s=0.0)
    assert not separation.in_layer(2.0, out_of_formation(2, 10.0, 0.0, up=3.0, stamp=-20.0), 0.0, flat, 1.0)
    assert separation.in_layer(2.0, out_of_formation(2, 10.0, 0.0, up=3.0, climb=-0.1, stamp=-20.0), 0.0, flat, 1.0)


def test_coincident_vehicles_split_along_the_radius_by_sysid():
    a = cell_of(1, 10.0, 0.5, 0.15, [TeammateReport(2, 0.5, 0.15, 10.0, 0.0)])
    b = cell_of(2, 10.0, 0.5, 0.15, [TeammateReport(1, 0.5, 0.15, 10.0, 0.0)])
    assert a.radial == (1.0,) and b.radial == (-1.0,)  # 1 keeps inward of the bisector, 2 outward
    assert a.room_m[0] == b.room_m[0] == pytest.approx(-D_C / 2)  # both already too close


def test_no_separation_no_cell():
    assert cell_of(1, 10.0, 0.0, 0.15, [TeammateReport(2, 0.01, 0.15, 10.0, 0.0)], mission=Mission(radius_m=10.0, min_separation_m=0.0)) is None


def test_a_circle_too_small_for_the_team_is_named_with_its_numbers_and_a_daemon_flies_a_wider_one():
    m = Mission(radius_m=5.0, min_separation_m=1.0)
    why = separation.mission_infeasible(m, 40, SEP)
    assert "40 vehicles on a 5 m circle are 0.785 m apart" in why and "1.4 m" in why and "8.922 m" in why
    assert separation.mission_infeasible(m, 20, SEP) is None  # 1.56 m apart
    assert separation.circle_radius_m(m, 20, SEP) == 5.0
    wide = separation.circle_radius_m(m, 40, SEP)
    assert separation.circle_spacing_m(wide, 40) == pytest.approx(separation.spacing_needed_m(m, SEP))
    assert separation.mission_infeasible(Mission(radius_m=0.1, min_separation_m=0.0), 40, SEP) is None


# -- the QP -------------------------------------------------------------------------------------


def brute_force_qp(h, g, a, b):
    import cvxpy as cp

    x = cp.Variable(len(g))
    cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, h) + g @ x), [a @ x <= b]).solve(solver="CLARABEL")
    return x.value


@settings(deadline=None, max_examples=60)
@given(st.integers(0, 10_000))
def test_active_set_finds_the_optimum_of_random_qps(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 8)), int(rng.integers(1, 30))
    l = rng.normal(size=(n, n))
    h = l @ l.T + 0.1 * np.eye(n)
    g = rng.normal(size=n) * 10
    a = rng.normal(size=(m, n))
    x0 = rng.normal(size=n)
    b = a @ x0 + rng.uniform(0, 1, m) * (rng.uniform(size=m) < 0.7)  # x0 feasible, some rows tight there
    tight = [i for i in np.nonzero(np.isclose(a @ x0, b))[0]][:1]  # one tight row is surely independent
    x, status = qp.active_set(h, g, a, b, x0, tight)
    assert status == "solved"
    assert np.max(a @ x - b) <= 1e-9
    ref = brute_force_qp(h, g, a, b)
    cost = lambda z: 0.5 * z @ h @ z + g @ z  # noqa: E731
    assert cost(x) <= cost(ref) + 1e-6 * (1 + abs(cost(ref)))


def test_active_set_at_a_degenerate_vertex_more_rows_active_than_variables():
    """A vehicle held still against a teammate: its cell's rows for every step are tight at once."""
    h, g = np.eye(2), np.array([-5.0, -5.0])
    a = np.array([[1.0, 0.0], [1.0, 1e-9], [1.0, -1e-9], [2.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    b = np.array([1.0, 1.0, 1.0, 2.0, 1.0, 1.0])
    x, status = qp.active_set(h, g, a, b, np.zeros(2), [])
    assert status == "solved"
    assert x == pytest.approx([1.0, 1.0], abs=1e-6)


# -- the MPC with a cell ---------------------------------------------------------------------


def random_cell(rng, k, r0):
    """Half of them with teammates out of the formation coming at the vehicle (``closing_m_s``)."""
    ang = rng.uniform(0, 2 * np.pi, k)
    closing = tuple(rng.uniform(0.0, 1.5, k) * (rng.random(k) < 0.5)) if rng.random() < 0.5 else ()
    return separation.Cell(r0, tuple(np.cos(ang)), tuple(np.sin(ang)), tuple(rng.uniform(-0.2, 0.3, k)),
                           tuple(rng.uniform(-0.3, 0.5, k)), tuple(range(2, 2 + k)), tuple(np.ones(k)), closing)


def test_the_quick_check_that_a_plan_keeps_its_cell_agrees_with_the_cell_rows():
    """``cell_kept`` (one matvec, the solver's hot path) says what the rows ``cell_rows`` builds say."""
    pr = FastMpc(MpcSettings()).problem
    rng = np.random.default_rng(7)
    kept = 0
    for _ in range(400):
        x0 = np.array([rng.uniform(1, 12), rng.uniform(0, 6.28), rng.uniform(-0.6, 0.6), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1)])
        w = rng.uniform(-0.3, 0.3)
        cell = random_cell(rng, int(rng.integers(1, SEP.max_neighbours + 1)), x0[R])
        plan = rng.uniform(-0.3, 0.3, pr.n_z)
        coef, cap = pr.cell_rows(x0, w, cell)
        over = float(np.max(coef @ plan - cap))
        if abs(over - 1e-9) > 1e-12:  # not on the threshold itself, where rounding decides
            assert pr.cell_kept(x0, w, cell, plan) == (over <= 1e-9)
            kept += over <= 1e-9
    assert 40 <= kept <= 360  # both answers were tested
    bad = separation.Cell(2.0, (1.0,), (0.0,), (0.0,), (math.inf,), (2,), (1.0,))
    assert pr.cell_rows(x0, 0.0, bad) is None and not pr.cell_kept(x0, 0.0, bad, plan)  # not finite: not kept


def test_the_fast_path_with_a_cell_matches_the_cvxpy_reference():
    fast, ref = FastMpc(MpcSettings()), ReferenceMpc(MpcSettings(), cells=SEP.max_neighbours)
    plain = FastMpc(MpcSettings())
    rng = np.random.default_rng(3)
    worst, changed, entered = 0.0, 0, 0
    for i in range(150):
        x0 = np.array([rng.uniform(1, 12), rng.uniform(0, 6.28), rng.uniform(-0.6, 0.6), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1)])
        mref = MpcReference(rng.uniform(1, 12), rng.uniform(-0.3, 0.4), rng.uniform(-0.3, 0.3))
        d = rng.uniform(-0.3, 0.3, 2) if i % 2 else None
        cell = random_cell(rng, int(rng.integers(1, SEP.max_neighbours + 1)), x0[R])
        a, b, c = fast.solve(x0, mref, d, cell), ref.solve(x0, mref, d, cell), plain.solve(x0, mref, d)
        assert a.ok and b.ok
        worst = max(worst, abs(a.u_radial_m_s2 - b.u_radial_m_s2), abs(a.u_angular_rad_s2 - b.u_angular_rad_s2),
                    abs(a.cell_violation_m - b.cell_violation_m))
        changed += abs(a.u_radial_m_s2 - c.u_radial_m_s2) + abs(a.u_angular_rad_s2 - c.u_angular_rad_s2) > 1e-3
        entered += a.cell_violation_m > 1e-6
    assert worst <= 1e-4
    assert changed >= 30 and entered >= 30  # the cells acted, and some could not be kept
    assert not fast.failures


def predicted(fast, x0):
    pr = fast.problem
    return pr.phi @ x0 + np.einsum("kij,j->ki", pr.gam, fast.last_plan)  # (Np, 5); lam w is 0 for r, theta


def test_the_room_from_one_coming_at_the_vehicle_is_less_the_distance_lost_speeding_up_to_it():
    """closing^2 / (2 a) less room from the start, a = escape_m_s2 (the MPC's input limit); none without it."""
    mate = [out_of_formation(2, 7.0, 0.0, vr=1.5)]  # 3 m inside, coming out at 1.5 m/s
    plain = cell_of(1, 10.0, 0.0, 0.15, mate)
    early = separation.cell(1, 0.0, 10.0, 0.15, mate, 0.0, MISSION, SEP, 1.0, escape_m_s2=1.0)
    assert plain.room_m == pytest.approx((3.0 - D_C,))
    assert early.room_m == pytest.approx((3.0 - D_C - 1.5 ** 2 / 2.0,)) and early.closing_m_s == plain.closing_m_s
    still = separation.cell(1, 0.0, 10.0, 0.15, [out_of_formation(2, 7.0, 0.0)], 0.0, MISSION, SEP, 1.0, escape_m_s2=1.0)
    assert still.room_m == plain.room_m  # nothing coming: nothing to speed up to


def flown_at(speed_m_s: float, heading_deg: float, share_age_s: float = 0.1) -> float:
    """Closest approach [m] of a trajectory vehicle circling at 2 m (flying its reference exactly) and a
    teammate out of the formation (a pilot) flown straight at ``speed_m_s`` and ``heading_deg`` (from
    north) through the point where the vehicle would be 5 m later; its shares ``share_age_s`` old."""
    from companion.control.model import HorizontalState
    from companion.control.settings import ControllerSettings
    from companion.control.trajectory import TrajectoryController

    m = Mission(radius_m=2.0, rate_rad_s=0.15, min_separation_m=1.0)
    c = TrajectoryController(1, m, ControllerSettings())
    own = HorizontalState(2.0, 0.0, 0.0, 0.3)
    t_hit, dt = 5.0 / speed_m_s, c.dt_s
    h = math.radians(heading_deg)
    v = speed_m_s * np.array([math.cos(h), math.sin(h)])
    start = 2.0 * np.array([math.cos(0.15 * t_hit), math.sin(0.15 * t_hit)]) - v * t_hit
    closest = math.inf
    for k in range(int((t_hit + 4.0) / dt)):
        t = k * dt
        p = start + v * max(t - share_age_s, 0.0)
        r = float(np.hypot(*p))
        er = p / r
        mate = TeammateReport(2, math.atan2(p[1], p[0]), float(v @ (-er[1], er[0])) / r, r, t - share_age_s,
                              in_formation=False, radial_speed_m_s=float(v @ er), up_m=2.0)
        out = c.step(own, [mate], t)
        assert out.trajectory is not None, (speed_m_s, heading_deg, t)  # never driven onto the target
        ref = out.trajectory.at(t + dt)
        own = HorizontalState(ref.north_m, ref.east_m, ref.vn_m_s, ref.ve_m_s)
        closest = min(closest, math.dist((own.north_m, own.east_m), start + v * (t + dt)))
    return closest


@pytest.mark.parametrize("speed_m_s", [0.5, 1.0])
def test_a_vehicle_gets_out_of_the_way_of_a_teammate_flown_straight_at_it_from_any_side(speed_m_s):
    """From 12 headings: never within D_c (1.2 m) plus 0.1 m.  Without the room's closing^2 / 2a the
    plan saw the cell close only over its 0.8 s horizon, too late: 1.27 m at 0.5 and at 1 m/s (1.35
    and 1.47 m with it), and at 1.5 m/s 0.42 m (0.79 m with it: faster than that, head-on, is what
    the cells do not cover, ``companion.control.separation``)."""
    closest = min(flown_at(speed_m_s, h) for h in range(0, 360, 30))
    print(f"{speed_m_s} m/s: closest {closest:.2f} m")
    assert closest >= 1.3


def test_the_plan_keeps_its_cell_over_the_horizon_and_brakes_for_it_in_time():
    """A vehicle on the circle at 1.5 m/s closing on a teammate 1.5 m ahead that circles at the mission rate
    minus 0.2 rad/s: the plan slows so that no predicted step leaves the cell (the plain plan would)."""
    fast, plain = FastMpc(MpcSettings()), FastMpc(MpcSettings())
    r0, th0 = 10.0, 0.0
    mate = TeammateReport(2, 0.15, -0.05, 10.0, 0.0)  # 1.5 m ahead along the circle, slower
    cell = cell_of(1, r0, th0, 0.15, [mate])
    x0 = np.array([r0, th0, 0.0, 0.15, 0.0])
    ref = MpcReference(10.0, 0.3, 0.15)  # the formation asks it to go faster still
    sol = fast.solve(x0, ref, None, cell)
    assert sol.ok and sol.cell_violation_m == 0.0
    for k, x in enumerate(predicted(fast, x0)):
        t = (k + 1) * 0.1
        dr, dth = x[R] - r0, x[THETA] - th0 - cell.rate_rad_s[0] * t
        assert cell.radial[0] * dr + cell.along[0] * r0 * dth <= cell.room_m[0] + 1e-6
    plain.solve(x0, ref)
    x_end = predicted(plain, x0)[-1]
    assert cell.along[0] * r0 * (x_end[THETA] - th0 - cell.rate_rad_s[0] * 0.8) > cell.room_m[0]  # it would have left
    assert sol.u_angular_rad_s2 < plain.solve(x0, ref).u_angular_rad_s2


def test_a_vehicle_too_close_already_moves_away_instead_of_failing():
    fast = FastMpc(MpcSettings())
    cell = cell_of(1, 10.0, 0.0, 0.15, [TeammateReport(2, 0.0, 0.15, 10.5, 0.0)])  # 0.5 m outside it
    assert cell.room_m[0] < 0
    x0 = np.array([10.0, 0.0, 0.0, 0.15, 0.0])
    sol = fast.solve(x0, MpcReference(10.0, 0.15, 0.15), None, cell)
    assert sol.ok and sol.cell_violation_m > 0.0
    # inwards, away from the teammate, as hard as the limit allows: one slack per teammate is the worst
    # step's violation, the first step's here, and only the first input lessens it
    assert sol.u_radial_m_s2 == pytest.approx(-MpcSettings().limits.u_radial_m_s2)
    assert sol.cell_violation_m == pytest.approx(-cell.room_m[0] - 0.005, abs=1e-6)
    assert np.all(predicted(fast, x0)[:, R] < 10.0)
