import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import load_model
from companion.control.model import AxisModel, HorizontalState, VehicleModel, step_characteristics
from sim_vehicle.disturbance import NormalPairs
from sim_vehicle.dynamics import Disturbance, Plant
from tests.conftest import CONFIGS

axis_params = st.builds(
    AxisModel,
    st.floats(0.2, 5.0),
    st.floats(0.2, 5.0),
    st.floats(0.2, 5.0),
)


def rk4_axis(ax: AxisModel, x, v, sp, d, dt, n=2000):
    h = dt / n

    def f(s):
        return np.array([s[1], -ax.a1_per_s * s[1] - ax.a0_per_s2 * s[0] + ax.b_per_s2 * sp + d])

    s = np.array([x, v], dtype=float)
    for _ in range(n):
        k1 = f(s)
        k2 = f(s + h / 2 * k1)
        k3 = f(s + h / 2 * k2)
        k4 = f(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


@given(axis_params, st.floats(0.001, 0.5), st.floats(-3, 3), st.floats(-1, 1), st.floats(-3, 3), st.floats(-1, 1))
def test_zoh_discretization_matches_fine_integration(ax, dt, x, v, sp, d):
    disc = ax.discretize(dt)
    got = disc.ad @ np.array([x, v]) + disc.bd * sp + disc.ed * d
    want = rk4_axis(ax, x, v, sp, d, dt, n=200)
    assert np.allclose(got, want, atol=1e-9, rtol=1e-9)


def test_step_is_exact_for_any_dt():
    model = load_model(CONFIGS / "qball.yaml")
    start = HorizontalState(0.3, -0.2, 0.1, 0.05)
    once = Plant(model, start)
    many = Plant(model, start)
    once.step(1.0, -2.0, 0.1)
    for _ in range(10):
        many.step(1.0, -2.0, 0.01)
    a, b = once.state, many.state
    assert math.isclose(a.north_m, b.north_m, abs_tol=1e-12)
    assert math.isclose(a.east_m, b.east_m, abs_tol=1e-12)
    assert math.isclose(a.vn_m_s, b.vn_m_s, abs_tol=1e-12)
    assert math.isclose(a.ve_m_s, b.ve_m_s, abs_tol=1e-12)


def test_settles_at_setpoint_scaled_by_static_gain():
    model = VehicleModel(AxisModel(1.2, 1.0, 1.5), AxisModel(1.0, 2.0, 2.0))
    p = Plant(model, HorizontalState(0, 0, 0, 0))
    for _ in range(600):
        p.step(1.0, 1.0, 0.1)
    assert math.isclose(p.state.north_m, 1.5, abs_tol=1e-6)
    assert math.isclose(p.state.east_m, 1.0, abs_tol=1e-6)


def test_constant_wind_offsets_the_steady_state_by_d_over_a0():
    model = load_model(CONFIGS / "qball.yaml")
    p = Plant(model, HorizontalState(0, 0, 0, 0), Disturbance(constant_north_m_s2=0.3, constant_east_m_s2=-0.2))
    for _ in range(1000):
        p.step(0.0, 0.0, 0.1)
    assert math.isclose(p.state.north_m, 0.3 / model.north.a0_per_s2, abs_tol=1e-6)
    assert math.isclose(p.state.east_m, -0.2 / model.east.a0_per_s2, abs_tol=1e-6)


def _noisy_run(seed):
    model = load_model(CONFIGS / "qball.yaml")
    dist = Disturbance(gust_std_m_s2=0.1, gust_tau_s=1.0, noise_std_m_s2=0.05)
    p = Plant(model, HorizontalState(0, 0, 0, 0), dist, seed=seed)
    return [p.step(0.0, 0.0, 0.05) for _ in range(200)]


def test_noise_is_reproducible_from_the_seed():
    assert _noisy_run(7) == _noisy_run(7)
    assert _noisy_run(7) != _noisy_run(8)


def test_gust_has_the_configured_spread():
    model = load_model(CONFIGS / "qball.yaml")
    p = Plant(model, HorizontalState(0, 0, 0, 0), Disturbance(gust_std_m_s2=0.2, gust_tau_s=0.5), seed=3)
    samples = []
    for _ in range(20000):
        p.step(0.0, 0.0, 0.05)
        samples.append(p.last_disturbance_m_s2[0])
    assert 0.17 < float(np.std(samples)) < 0.23


def test_normals_drawn_in_blocks_are_the_ones_drawn_two_at_a_time():
    """The plants draw their noise through ``NormalPairs`` (blocks of 512): a run is the same run
    as when each pair was drawn on its own, so seeds keep their meaning across the change."""
    pairs, rng = NormalPairs(np.random.default_rng(11)), np.random.default_rng(11)
    for _ in range(3 * NormalPairs.BLOCK // 2 + 7):  # across block boundaries
        assert pairs.pair() == tuple(rng.standard_normal(2).tolist())


def test_non_finite_setpoint_is_refused():
    model = load_model(CONFIGS / "qball.yaml")
    p = Plant(model, HorizontalState(0, 0, 0, 0))
    with pytest.raises(ValueError):
        p.step(float("nan"), 0.0, 0.1)
    assert p.state == HorizontalState(0, 0, 0, 0)


def test_shipped_model_step_response_is_as_documented():
    model = load_model(CONFIGS / "qball.yaml")
    n = step_characteristics(model.north)
    e = step_characteristics(model.east)
    assert n.rise_time_s == pytest.approx(1.58, abs=0.01)
    assert n.overshoot_pct == pytest.approx(12.3, abs=0.1)
    assert n.settling_time_s == pytest.approx(5.3, abs=0.05)
    assert e.rise_time_s == pytest.approx(1.68, abs=0.01)
    assert e.overshoot_pct == pytest.approx(9.9, abs=0.1)
    assert e.settling_time_s == pytest.approx(5.4, abs=0.05)
