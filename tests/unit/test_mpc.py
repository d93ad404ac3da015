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
        a, b = fast.solve(x0, ref), ref_mpc.solve(x0, ref)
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
