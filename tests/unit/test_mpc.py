import dataclasses

import numpy as np
import pytest

from companion.control.mpc import (
    RDOT,
    FastMpc,
    MpcLimits,
    MpcProblem,
    MpcReference,
    MpcSettings,
    SolverSettings,
)
from companion.control.mpc_cvxpy import ReferenceMpc


def random_case(rng):
    x0 = np.array(
        [
            rng.uniform(0.3, 5.0),  # r
            rng.uniform(0, 2 * np.pi),  # theta
            rng.uniform(-0.9, 0.9),  # rdot (beyond the 0.5 limit sometimes)
            rng.uniform(-0.8, 0.8),  # thdot
            rng.uniform(-1.5, 1.5),  # sep
        ]
    )
    ref = MpcReference(rng.uniform(1.0, 3.0), rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4))
    return x0, ref


def random_disturbance(rng, limits):
    """[d1, d2] up to 60 % of the input limits, or none for a third of the cases."""
    if rng.uniform() < 1 / 3:
        return np.zeros(2)
    return rng.uniform(-0.6, 0.6, size=2) * [limits.u_radial_m_s2, limits.u_angular_rad_s2]


@pytest.mark.parametrize(
    "settings",
    [
        MpcSettings(),
        MpcSettings(dt_s=0.05, horizon=12, control_horizon=3),
        MpcSettings(limits=MpcLimits(u_radial_m_s2=0.3, u_angular_rad_s2=0.1, radial_speed_m_s=0.2)),
    ],
    ids=["default", "longer-horizon", "tight-limits"],
)
def test_fast_path_matches_cvxpy_reference(settings):
    fast, ref_mpc = FastMpc(settings), ReferenceMpc(settings)
    rng = np.random.default_rng(42)
    lim = settings.limits
    worst = 0.0
    active = 0
    n = 300
    for _ in range(n):
        x0, ref = random_case(rng)
        d = random_disturbance(rng, lim)
        a, b = fast.solve(x0, ref, d), ref_mpc.solve(x0, ref, d)
        assert a.ok and b.ok, (a, b)
        worst = max(worst, abs(a.u_radial_m_s2 - b.u_radial_m_s2), abs(a.u_angular_rad_s2 - b.u_angular_rad_s2))
        if abs(a.u_radial_m_s2) >= lim.u_radial_m_s2 - 1e-6 or abs(a.u_angular_rad_s2) >= lim.u_angular_rad_s2 - 1e-6:
            active += 1
        assert abs(a.u_radial_m_s2) <= lim.u_radial_m_s2
        assert abs(a.u_angular_rad_s2) <= lim.u_angular_rad_s2
    assert worst <= 1e-4
    # The comparison must have exercised active constraints, not only the interior.
    assert active >= n // 10
    assert not fast.failures
    # both ways to the optimum were taken: the free one (-P^-1 q, every bound kept) and OSQP
    assert 0 < fast.free_solves < fast.solves


def test_the_free_optimum_is_taken_only_when_it_keeps_every_bound_and_is_what_osqp_finds():
    """In steady flight the unconstrained optimum keeps every bound: OSQP is not called, and the input
    is the one OSQP converges to (within its tolerance).  A state that needs a saturated input goes to
    OSQP, warm-started from the free steps before it."""
    fast, osqp_only = FastMpc(MpcSettings()), FastMpc(MpcSettings(), free_optimum=False)  # OSQP every step
    rng = np.random.default_rng(11)
    worst = 0.0
    for k in range(200):
        x0 = np.array([2.0 + rng.normal(0, 0.02), 0.01 * k, rng.normal(0, 0.02), 0.15 + rng.normal(0, 0.005), 0.0])
        if k % 50 == 49:
            x0[0] = 6.0  # far off the circle: saturated
        ref = MpcReference(2.0, 0.15, 0.15)
        a, b = fast.solve(x0, ref), osqp_only.solve(x0, ref)
        assert a.ok and b.ok
        worst = max(worst, abs(a.u_radial_m_s2 - b.u_radial_m_s2), abs(a.u_angular_rad_s2 - b.u_angular_rad_s2))
    assert worst <= 1e-5
    assert fast.free_solves == 196 and osqp_only.free_solves == 0  # the four far-off states went to OSQP
    assert not fast.failures and not osqp_only.failures


def test_radial_speed_constraint_holds_over_the_horizon():
    s = MpcSettings()
    fast = FastMpc(s)
    pr = fast.problem
    # far outside and approaching fast: the optimizer would like to exceed rd_max
    x0 = np.array([5.0, 0.0, -0.45, 0.15, 0.0])
    sol = fast.solve(x0, MpcReference(2.0, 0.15, 0.15))
    assert sol.ok
    # the solver's whole plan, predicted forward: rdot stays within the limit
    rd = pr.gam[:, RDOT, :] @ fast.last_plan + pr.phi[:, RDOT, :] @ x0
    assert np.all(np.abs(rd) <= s.limits.radial_speed_m_s + 1e-5)
    # and the limit is active: without it the plan would approach faster
    unconstrained = FastMpc(MpcSettings(limits=MpcLimits(radial_speed_m_s=10.0)))
    unconstrained.solve(x0, MpcReference(2.0, 0.15, 0.15))
    rd_free = pr.gam[:, RDOT, :] @ unconstrained.last_plan + pr.phi[:, RDOT, :] @ x0
    assert rd_free.min() < -s.limits.radial_speed_m_s - 0.01


def test_measured_radial_speed_beyond_the_limit_stays_feasible():
    fast = FastMpc(MpcSettings())
    x0 = np.array([2.0, 0.0, 0.9, 0.15, 0.0])  # 0.9 m/s outward, limit 0.5
    sol = fast.solve(x0, MpcReference(2.0, 0.15, 0.15))
    assert sol.ok
    assert sol.u_radial_m_s2 == pytest.approx(-1.0)  # full deceleration
    bound = fast.problem.radial_speed_bound(0.9)
    assert bound[0] == pytest.approx(0.8) and bound[-1] == pytest.approx(0.5)


def test_the_extension_called_directly_and_the_public_api_give_the_same_answers():
    """FastMpc calls OSQP's extension object when the wrapper has it (osqp 1.x), else the public API:
    the same applied inputs, statuses and failures either way (the absurd state included)."""
    direct, public = FastMpc(MpcSettings()), FastMpc(MpcSettings())
    assert direct._ext is not None
    public._ext = None
    rng = np.random.default_rng(5)
    lim = MpcSettings().limits
    for i in range(200):
        x0, ref = random_case(rng)
        if i == 100:
            x0 = np.array([1e30, 1.0, 0.0, 0.0, 0.0])  # fails: both reset their warm start alike
        d = random_disturbance(rng, lim)
        a, b = direct.solve(x0, ref, d), public.solve(x0, ref, d)
        assert (a.u_radial_m_s2, a.u_angular_rad_s2, a.ok, a.status) == (b.u_radial_m_s2, b.u_angular_rad_s2, b.ok, b.status)
    assert direct.failures == public.failures and sum(direct.failures.values()) >= 1


def test_failed_solve_gives_a_safe_output_and_is_counted():
    s = MpcSettings(solver=SolverSettings(max_iter=1))
    fast = FastMpc(s)
    x0 = np.array([3.0, 0.0, 0.4, 0.0, 1.0])
    sol = fast.solve(x0, MpcReference(2.0, 0.15, 0.15))
    assert not sol.ok
    assert sol.status == "maximum_iterations_reached"
    assert fast.failures["maximum_iterations_reached"] == 1
    assert sol.u_radial_m_s2 == pytest.approx(-0.4)  # brake radial motion
    assert sol.u_angular_rad_s2 == 0.0


def test_non_finite_state_is_a_counted_failure_not_an_exception():
    fast = FastMpc(MpcSettings())
    sol = fast.solve(np.array([np.nan, 0, 0, 0, 0]), MpcReference(2.0, 0.15, 0.15))
    assert not sol.ok and fast.failures["non_finite_input"] == 1
    assert np.isfinite(sol.u_radial_m_s2) and np.isfinite(sol.u_angular_rad_s2)
    # and the solver still works afterwards
    assert fast.solve(np.array([2.0, 0, 0, 0.15, 0]), MpcReference(2.0, 0.15, 0.15)).ok


@pytest.mark.parametrize("absurd", [[1e20, 0.0, 1e20, 1e20, 0.0], [2.0, 0.0, 1e20, 0.0, 0.0], [1e30, 1.0, 0.0, 0.0, 0.0]])
def test_a_failed_solve_on_an_absurd_state_does_not_poison_the_next_ones(absurd):
    """Found by the fuzz test: one finite but absurd state (a 1e20 m position) failed to solve,
    and every later solve, warm-started from its duals, failed too (the controller stayed on
    the fallback for good). A failure now resets the primal and dual warm start."""
    fast = FastMpc(MpcSettings())
    x0, ref = np.array([2.0, 0.0, 0.0, 0.3, 0.0]), MpcReference(2.0, 0.15, 0.15)
    assert fast.solve(x0, ref).ok
    assert not fast.solve(np.array(absurd), ref).ok
    assert all(fast.solve(x0, ref).ok for _ in range(20))


def test_equilibrium_needs_no_input():
    fast = FastMpc(MpcSettings())
    sol = fast.solve(np.array([2.0, 1.0, 0.0, 0.15, 0.0]), MpcReference(2.0, 0.15, 0.15))
    assert sol.ok
    assert abs(sol.u_radial_m_s2) < 1e-6 and abs(sol.u_angular_rad_s2) < 1e-6


@pytest.mark.parametrize("d", [(0.3, -0.2), (-0.6, 0.1)])
def test_on_the_orbit_the_applied_input_cancels_the_disturbance(d):
    fast = FastMpc(MpcSettings())
    sol = fast.solve(np.array([2.0, 1.0, 0.0, 0.15, 0.0]), MpcReference(2.0, 0.15, 0.15), np.array(d))
    assert sol.ok
    assert (sol.u_radial_m_s2, sol.u_angular_rad_s2) == pytest.approx((-d[0], -d[1]), abs=1e-6)


def test_the_limits_bound_the_applied_input_not_the_net_one():
    s = MpcSettings()
    lim = s.limits
    fast, ref_mpc = FastMpc(s), ReferenceMpc(s)
    x0 = np.array([3.0, 0.0, 0.0, 0.15, 0.0])  # 1 m outside: wants to accelerate inwards hard
    d = np.array([-0.4, 0.0])  # already pulled inwards
    free = fast.solve(x0, MpcReference(2.0, 0.15, 0.15))
    assert free.u_radial_m_s2 == pytest.approx(-lim.u_radial_m_s2)
    a, b = fast.solve(x0, MpcReference(2.0, 0.15, 0.15), d), ref_mpc.solve(x0, MpcReference(2.0, 0.15, 0.15), d)
    assert a.u_radial_m_s2 == pytest.approx(b.u_radial_m_s2, abs=1e-5)
    # the plan's net input stays within [d - u_max, d + u_max], the applied one within the limit
    v = fast.last_plan
    assert np.all(v[0::2] >= d[0] - lim.u_radial_m_s2 - 1e-6)
    assert -lim.u_radial_m_s2 <= a.u_radial_m_s2 <= lim.u_radial_m_s2
    # with the disturbance helping, less applied input is needed than without
    assert a.u_radial_m_s2 > free.u_radial_m_s2


def test_relaxed_radial_speed_bound_decelerates_at_the_net_limit():
    pr = MpcProblem(MpcSettings())
    plain, against = pr.radial_speed_bound(0.9), pr.radial_speed_bound(0.9, -0.5)
    assert plain[0] == pytest.approx(0.9 - 0.1 * 1.0)
    assert against[0] == pytest.approx(0.9 - 0.1 * 0.5)  # only 0.5 m/s^2 of net deceleration left
    assert pr.radial_speed_bound(0.9, 2.0)[-1] == pytest.approx(0.9)  # none left: hold the measured speed
    fast = FastMpc(MpcSettings())
    sol = fast.solve(np.array([2.0, 0.0, 0.9, 0.15, 0.0]), MpcReference(2.0, 0.15, 0.15), np.array([0.5, 0.0]))
    assert sol.ok and sol.u_radial_m_s2 == pytest.approx(-1.0)


def test_a_relaxed_radial_speed_bound_does_not_stick():
    used, fresh = MpcProblem(MpcSettings()), MpcProblem(MpcSettings())
    ref, d = MpcReference(2.0, 0.15, 0.15), np.array([0.1, -0.05])
    used.vectors(np.array([2.0, 0.0, 0.9, 0.15, 0.0]), ref, d)  # beyond the limit: relaxed
    x0 = np.array([2.0, 0.0, 0.1, 0.15, 0.0])
    after = [v.copy() for v in used.vectors(x0, ref, d)]
    for got, want in zip(after, fresh.vectors(x0, ref, d)):
        assert np.array_equal(got, want)


def test_failed_solve_with_a_disturbance_brakes_net_within_the_limits():
    s = MpcSettings(solver=SolverSettings(max_iter=1))
    pr = FastMpc(s).problem
    sol = pr.safe_output(np.array([3.0, 0.0, 0.4, 0.0, 1.0]), "x", np.array([0.3, 0.2]))
    assert sol.u_radial_m_s2 == pytest.approx(-0.7)  # brake the 0.4 m/s and cancel 0.3 m/s^2
    assert sol.u_angular_rad_s2 == pytest.approx(-0.2)  # keep the rate: cancel d2
    sol = pr.safe_output(np.array([3.0, 0.0, 0.9, 0.0, 1.0]), "x", np.array([0.5, 2.0]))
    assert (sol.u_radial_m_s2, sol.u_angular_rad_s2) == (-s.limits.u_radial_m_s2, -s.limits.u_angular_rad_s2)
    sol = pr.safe_output(np.array([3.0, 0.0, 0.4, 0.0, 1.0]), "x", np.array([np.nan, 0.2]))
    assert (sol.u_radial_m_s2, sol.u_angular_rad_s2) == (pytest.approx(-0.4), 0.0)  # garbage estimate ignored
    # non-finite disturbance into the fast path: counted failure, defined output
    fast = FastMpc(MpcSettings())
    sol = fast.solve(np.array([2.0, 0.0, 0.0, 0.15, 0.0]), MpcReference(2.0, 0.15, 0.15), np.array([np.inf, 0.0]))
    assert not sol.ok and fast.failures["non_finite_input"] == 1
    assert np.isfinite(sol.u_radial_m_s2) and np.isfinite(sol.u_angular_rad_s2)


def test_control_horizon_longer_than_horizon_is_rejected():
    with pytest.raises(ValueError, match="control_horizon"):
        MpcSettings(horizon=3, control_horizon=4)


def test_problem_layout_is_named():
    pr = MpcProblem(MpcSettings(horizon=8, control_horizon=2))
    assert pr.n_z == 4
    assert pr.rows_input == slice(0, 4)
    assert pr.rows_radial_speed == slice(4, 12)
    assert pr.a.shape == (12, 4)
    assert pr.move(1) == slice(2, 4)
    assert dataclasses.is_dataclass(pr.settings)
