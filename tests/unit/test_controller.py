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


def test_on_the_orbit_about_a_moving_target_both_interfaces_see_the_orbit_and_add_its_motion():
    """2 m north of a target moving at (0.2, -0.1) m/s, accelerating at (0.05, 0.02) m/s^2, with the orbit's
    0.3 m/s east on top of the target's velocity: the relative state is the orbit, nothing to correct,
    and what the vehicle is asked for is the centripetal acceleration plus the target's."""
    from companion.control.settings import TargetMotion
    from companion.control.trajectory import TrajectoryController
    from sim_vehicle.dynamics import Plant

    motion = TargetMotion(0.2, -0.1, 0.05, 0.02)
    m = Mission(Target(5.0, -3.0), radius_m=2.0, rate_rad_s=0.15)
    own = HorizontalState(7.0, -3.0, 0.2, 0.2)
    want_an, want_ae = -2.0 * 0.15**2 + 0.05, 0.02
    outs = []
    for c in (EncirclementController(1, m, MODEL), TrajectoryController(1, m)):
        c.target_motion = motion
        out = c.step(own, [], 0.0)
        assert out.mode == "mpc"
        assert (out.polar.radius_m, out.polar.radial_speed_m_s, out.polar.rate_rad_s) == pytest.approx((2.0, 0.0, 0.15), abs=1e-12)
        assert abs(out.u_radial_m_s2) < 1e-5 and abs(out.u_angular_rad_s2) < 1e-5
        outs.append(out)
    pos, traj = outs
    # the position setpoint held for a period changes the vehicle's velocity by that acceleration
    after = Plant(MODEL, own).step(pos.setpoint_north_m, pos.setpoint_east_m, 0.1)
    assert ((after.vn_m_s - own.vn_m_s) / 0.1, (after.ve_m_s - own.ve_m_s) / 0.1) == pytest.approx((want_an, want_ae), abs=1e-4)
    # the trajectory's sample is the vehicle's own absolute state, the target's motion included
    ref = traj.trajectory.at(0.0)
    assert (ref.north_m, ref.east_m, ref.vn_m_s, ref.ve_m_s) == pytest.approx((7.0, -3.0, 0.2, 0.2), abs=1e-9)
    assert (ref.an_m_s2, ref.ae_m_s2) == pytest.approx((want_an, want_ae), abs=1e-4)


# -- formation_reference: the one place both interfaces take the formation and the cell from ------

import dataclasses  # noqa: E402

from companion.control.step import formation_reference, forming_up  # noqa: E402
from companion.control.trajectory import TrajectoryController  # noqa: E402

# four vehicles (at three the slot law's rate is eq. (20)'s: both are the same linear map of the gaps)
MATES = [TeammateReport(2, 0.4, 0.15, 2.0, 0.0), TeammateReport(3, 2.0, 0.15, 2.0, 0.0), TeammateReport(4, 4.0, 0.15, 2.0, 0.0)]


@pytest.mark.parametrize("law", ["slots", "ring"])
def test_both_interfaces_fly_the_law_the_settings_name(law):
    s = dataclasses.replace(ControllerSettings(), formation_law=law)
    m = Mission(radius_m=2.0, rate_rad_s=0.15)
    want = formation_reference(1, 0.0, 0.3 / 2.0, MATES, 0.0, m, s, 2.0, forming_up(s))  # as a controller's first step: forming
    own = HorizontalState(2.0, 0.0, 0.0, 0.3)
    for c in (EncirclementController(1, m, MODEL, s), TrajectoryController(1, m, s)):
        out = c.step(own, MATES, 0.0)
        assert out.rate_ref_rad_s == pytest.approx(want.rate_rad_s)
    slots = formation_reference(1, 0.0, 0.15, MATES, 0.0, m, dataclasses.replace(s, formation_law="slots"), 2.0)
    ring = formation_reference(1, 0.0, 0.15, MATES, 0.0, m, dataclasses.replace(s, formation_law="ring"), 2.0)
    assert slots.rate_rad_s != pytest.approx(ring.rate_rad_s)  # the two laws differ off the equilibrium
    assert slots.cell is not None and slots.cell.sysids == (2, 3, 4)  # nearest first, all within reach


def test_a_vehicle_crossing_the_circle_gets_a_slot_only_while_the_team_can_follow_its_angle():
    """Out of the formation near the circle (a pilot flying it): its angle turning slowly it is given
    a slot (the team holds a gap at its rate); faster than a gap moving ``slots.gap_max_speed_m_s``
    along the circle (flown across, its angle swinging round) it is only gone round: the team goes on at the mission's rate, not
    whirled after it (the failing ArduCopter SITL run: 2.6 m/s along the circle, 0.93 m from it)."""
    m = Mission(radius_m=2.0, rate_rad_s=0.15)
    s = ControllerSettings()
    mates = [TeammateReport(2, 2 * math.pi / 3, 0.15, 2.0, 0.0), TeammateReport(3, 4 * math.pi / 3, 0.15, 2.0, 0.0)]

    def pilot(rate_rad_s: float) -> TeammateReport:
        return TeammateReport(4, math.pi / 3, rate_rad_s, 1.5, 0.0, in_formation=False, up_m=2.0)

    free = formation_reference(1, 0.0, 0.15, mates, 0.0, m, s, 2.0)
    assert free.neighbours.n_vehicles == 3 and free.rate_rad_s == pytest.approx(0.15)  # evenly spread already
    slow = formation_reference(1, 0.0, 0.15, [*mates, pilot(0.05)], 0.0, m, s, 2.0)
    assert slow.neighbour_rate_rad_s == pytest.approx(0.05)  # its slot: the gap moves with it
    assert slow.rate_rad_s != pytest.approx(0.15)
    limit = s.slots.gap_max_speed_m_s / 2.0  # the rate of a gap moving at that speed along the 2 m circle
    fast = formation_reference(1, 0.0, 0.15, [*mates, pilot(limit * 1.01)], 0.0, m, s, 2.0)
    assert fast.rate_rad_s == pytest.approx(0.15) and fast.neighbour_rate_rad_s == pytest.approx(0.15)
    assert fast.cell is not None and 4 in fast.cell.sysids  # still gone round


def test_a_team_too_large_for_the_circle_flies_the_smallest_circle_that_holds_it_and_counts_it():
    """A daemon learns N in flight: 40 heard on a 5 m circle (0.78 m apart) would break the separation."""
    m = Mission(radius_m=5.0, rate_rad_s=0.15, min_separation_m=1.0)
    mates = [TeammateReport(k, 2 * math.pi * k / 40, 0.15, 8.922, 0.0) for k in range(2, 41)]
    fr = formation_reference(1, 0.0, 0.15, mates, 0.0, m, ControllerSettings(), 8.922)
    assert fr.circle_widened and fr.radius_m == pytest.approx(8.922, abs=1e-3)
    c = EncirclementController(1, m, MODEL)
    c.step(HorizontalState(8.922, 0.0, 0.0, 0.15 * 8.922), mates, 0.0)
    assert c.events["circle_widened"] == 1
    alone = formation_reference(1, 0.0, 0.15, mates[:19:2], 0.0, m, ControllerSettings(), 5.0)
    assert not alone.circle_widened and alone.radius_m == 5.0
