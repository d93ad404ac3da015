import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from companion.control.feedback_lin import fl_setpoint, polar_accel
from companion.control.model import AxisModel, HorizontalState, VehicleModel
from companion.control.polar import SingularPolarState, from_polar, to_polar, wrap_2pi, wrap_pi
from companion.control.settings import TargetMotion
from sim_vehicle.dynamics import Plant

coef = st.floats(0.3, 4.0)
models = st.builds(VehicleModel, st.builds(AxisModel, coef, coef, coef), st.builds(AxisModel, coef, coef, coef))
pos = st.floats(-20.0, 20.0)
vel = st.floats(-3.0, 3.0)
u1s = st.floats(-3.0, 3.0)
u2s = st.floats(-2.0, 2.0)


@given(models, pos, pos, vel, vel, pos, pos, u1s, u2s)
def test_fl_is_exact(model, n, e, vn, ve, tn, te, u1, u2):
    assume(math.hypot(n - tn, e - te) > 0.05)
    p = to_polar(n, e, vn, ve, tn, te)
    sp_n, sp_e = fl_setpoint(model, n, e, vn, ve, p, u1, u2)
    rdd, thdd = polar_accel(model, n, e, vn, ve, sp_n, sp_e, tn, te)
    assert rdd == pytest.approx(u1, abs=1e-9)
    assert thdd == pytest.approx(u2, abs=1e-9)


@given(models, pos, pos, vel, vel, pos, pos, vel, vel, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), u1s, u2s)
def test_fl_about_a_moving_target_is_exact(model, n, e, vn, ve, tn, te, tvn, tve, tan, tae, u1, u2):
    """The polar state relative to the target (velocity v - v_T), the target's acceleration added: the
    relative motion about the moving target follows (u1, u2) exactly."""
    assume(math.hypot(n - tn, e - te) > 0.05)
    motion = TargetMotion(tvn, tve, tan, tae)
    p = to_polar(n, e, vn - tvn, ve - tve, tn, te)
    sp_n, sp_e = fl_setpoint(model, n, e, vn, ve, p, u1, u2, target_motion=motion)
    rdd, thdd = polar_accel(model, n, e, vn, ve, sp_n, sp_e, tn, te, motion)
    assert rdd == pytest.approx(u1, abs=1e-9)
    assert thdd == pytest.approx(u2, abs=1e-9)
    # the target's motion is what makes the difference: ignored, the same inputs ask for other setpoints
    if math.hypot(tan, tae) > 0.1:
        assert (sp_n, sp_e) != pytest.approx(fl_setpoint(model, n, e, vn, ve, p, u1, u2), abs=1e-6)


@given(models, pos, pos, vel, vel, u1s, u2s, st.floats(0.01, 0.2))
def test_sampled_fl_gives_the_requested_mean_acceleration(model, n, e, vn, ve, u1, u2, hold_s):
    """With hold_s, holding the setpoint for hold_s changes the velocity by a*hold_s exactly."""
    assume(math.hypot(n, e) > 0.05)
    p = to_polar(n, e, vn, ve)
    from companion.control.feedback_lin import cartesian_accel

    an, ae = cartesian_accel(p, u1, u2)
    sp_n, sp_e = fl_setpoint(model, n, e, vn, ve, p, u1, u2, hold_s=hold_s)
    plant = Plant(model, HorizontalState(n, e, vn, ve))
    after = plant.step(sp_n, sp_e, hold_s)
    assert (after.vn_m_s - vn) / hold_s == pytest.approx(an, abs=1e-8)
    assert (after.ve_m_s - ve) / hold_s == pytest.approx(ae, abs=1e-8)


def test_sampled_fl_tends_to_the_continuous_map():
    model = VehicleModel(AxisModel(1.23, 1.23, 1.23), AxisModel(1.3, 1.2, 1.2))
    p = to_polar(1.5, -0.7, 0.2, 0.3)
    cont = fl_setpoint(model, 1.5, -0.7, 0.2, 0.3, p, 0.4, -0.1)
    held = fl_setpoint(model, 1.5, -0.7, 0.2, 0.3, p, 0.4, -0.1, hold_s=1e-6)
    assert np.allclose(cont, held, atol=1e-5)


@given(pos, pos, vel, vel, pos, pos)
def test_polar_round_trip(n, e, vn, ve, tn, te):
    assume(math.hypot(n - tn, e - te) > 1e-3)
    p = to_polar(n, e, vn, ve, tn, te)
    assert 0.0 <= p.angle_rad < 2 * math.pi
    assert np.allclose(from_polar(p, tn, te), (n, e, vn, ve), atol=1e-9)


def test_angle_convention_north_zero_east_positive():
    assert to_polar(1.0, 0.0, 0.0, 0.0).angle_rad == pytest.approx(0.0)
    assert to_polar(0.0, 1.0, 0.0, 0.0).angle_rad == pytest.approx(math.pi / 2)
    # moving east while north of the target: angle increasing
    assert to_polar(2.0, 0.0, 0.0, 0.3).rate_rad_s == pytest.approx(0.15)


@pytest.mark.parametrize("n,e", [(0.0, 0.0), (1e-9, 0.0), (float("nan"), 0.0)])
def test_singular_or_invalid_position_raises(n, e):
    with pytest.raises(SingularPolarState):
        to_polar(n, e, 0.0, 0.0, min_radius_m=1e-6)


def test_wraps():
    assert wrap_2pi(-0.1) == pytest.approx(2 * math.pi - 0.1)
    assert wrap_2pi(2 * math.pi) == 0.0
    assert wrap_pi(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
