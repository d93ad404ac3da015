import math

import pytest

from companion.control.controller import ControllerSettings, EncirclementController, Mission, Target, TeammateReport
from companion.control.model import AxisModel, HorizontalState, VehicleModel

MODEL = VehicleModel(AxisModel(1.23, 1.23, 1.23), AxisModel(1.3, 1.2, 1.2))


def test_on_the_target_it_steers_radially_out_and_counts_it():
    c = EncirclementController(1, Mission(Target(1.0, 2.0), 2.0, 0.15), MODEL)
    out = c.step(HorizontalState(1.0, 2.0, 0.0, 0.0), [], 0.0)
    assert out.mode == "singular"
    assert (out.setpoint_north_m, out.setpoint_east_m) == pytest.approx((3.0, 2.0))
    out = c.step(HorizontalState(1.0, 2.05, 0.0, 0.0), [], 0.1)  # inside min_radius, east of it
    assert (out.setpoint_north_m, out.setpoint_east_m) == pytest.approx((1.0, 4.0))
    assert c.events["singular"] == 2


def test_non_finite_state_is_refused():
    c = EncirclementController(1, Mission(), MODEL)
    with pytest.raises(ValueError):
        c.step(HorizontalState(float("inf"), 0, 0, 0), [], 0.0)


def test_teammate_angles_are_extrapolated_to_now():
    c = EncirclementController(1, Mission(), MODEL)
    own = HorizontalState(2.0, 0.0, 0.0, 0.3)
    # teammate shared angle pi at t=0 with rate 0.2; at t=0.5 it is at pi + 0.1
    out = c.step(own, [TeammateReport(2, math.pi, 0.2, 2.0, 0.0)], 0.5)
    assert out.neighbours.gap_ahead_rad == pytest.approx(math.pi + 0.1)
    # extrapolation is capped at max_extrapolation_s (1 s)
    out = c.step(own, [TeammateReport(2, math.pi, 0.2, 2.0, 0.0)], 10.0)
    assert out.neighbours.gap_ahead_rad == pytest.approx(math.pi + 0.2)


def test_output_on_the_orbit_is_the_orbit():
    c = EncirclementController(1, Mission(radius_m=2.0, rate_rad_s=0.15), MODEL, ControllerSettings())
    out = c.step(HorizontalState(2.0, 0.0, 0.0, 0.3), [], 0.0)
    assert out.mode == "mpc"
    assert abs(out.u_radial_m_s2) < 1e-5 and abs(out.u_angular_rad_s2) < 1e-5
    assert out.rate_ref_rad_s == pytest.approx(0.15)
