"""Closed-loop runs of the pure core (a for-loop over step calls, no network)."""

import dataclasses

import numpy as np
import pytest

from companion.lab import report, simulate
from companion.lab.scenario import Requirements, Start, VehicleSpec, load_scenario, random_starts, with_team
from companion.control.mpc_cvxpy import ReferenceMpc
from sim_vehicle.dynamics import Disturbance
from tests.conftest import SCENARIOS

MODERATE_NOISE = Disturbance(noise_std_m_s2=0.05, gust_std_m_s2=0.02, gust_tau_s=2.0)


def judge(sc, res, req: Requirements):
    series = report.team_series(res.t_s, res.states, sc.mission)
    lim = sc.control.mpc.limits
    rep = report.evaluate(series, sc.mission, req, res.inputs, res.accel_cmd, (lim.u_radial_m_s2, lim.u_angular_rad_s2))
    return series, rep


def assert_bounds(rep, req):
    for v in rep.vehicles:
        assert v.max_radius_error_m <= req.radius_tol_m, v
        assert v.max_rate_error_rad_s <= req.rate_tol_rad_s, v
        assert v.max_gap_error_rad <= req.gap_tol_rad, v
    assert rep.limits_ok
    assert rep.passed


@pytest.mark.parametrize("name", ["case1", "case2", "hex6", "case1-paper", "case2-paper"])
def test_noise_free_meets_the_paper_bounds(name):
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    req = Requirements(after_s=60.0, radius_tol_m=0.02, rate_tol_rad_s=0.005, gap_tol_rad=0.02)
    assert sc.requirements == req  # the shipped scenario asks for exactly the paper's bounds
    res = simulate.run(sc)
    assert res.t_s[-1] == pytest.approx(120.0)
    series, rep = judge(sc, res, req)
    assert_bounds(rep, req)
    lim = sc.control.mpc.limits
    for s in res.inputs:
        assert np.max(np.abs(res.inputs[s][:, 0])) <= lim.u_radial_m_s2
        assert np.max(np.abs(res.inputs[s][:, 1])) <= lim.u_angular_rad_s2
        assert res.modes[s] == {"mpc": len(res.t_s) - 1}  # no fallback was needed
    if series.lyapunov[0] > 1e-6:  # case1 starts evenly spread: V(0) = 0
        assert series.lyapunov[-1] < 0.01 * series.lyapunov[0]
        assert np.max(series.lyapunov[series.t_s >= 60]) < 0.01 * series.lyapunov[0]


@pytest.mark.parametrize("name", ["case1", "case2", "hex6"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_moderate_noise_meets_five_times_looser_bounds(name, seed):
    sc = dataclasses.replace(load_scenario(SCENARIOS / f"{name}.yaml"), seed=seed)
    res = simulate.run(sc, disturbance=MODERATE_NOISE)
    req = sc.requirements.scaled(5.0)
    _, rep = judge(sc, res, req)
    assert_bounds(rep, req)


def test_lyapunov_falls_along_the_run():
    sc = load_scenario(SCENARIOS / "hex6.yaml")
    series, _ = judge(sc, simulate.run(sc, duration_s=60), sc.requirements)
    v = series.lyapunov
    assert v[0] > 0.5
    # sampled every 5 s, V never grows back
    samples = v[:: int(round(5 / sc.control.mpc.dt_s))]
    assert np.all(np.diff(samples) <= 1e-9)
    assert v[-1] < 0.01 * v[0]


def test_one_vehicle_flies_a_plain_orbit():
    sc = load_scenario(SCENARIOS / "case2.yaml")
    sc = dataclasses.replace(sc, vehicles=(VehicleSpec(7, Start(radius_m=3.0, angle_deg=45.0)),))
    res = simulate.run(sc)
    _, rep = judge(sc, res, sc.requirements)
    assert_bounds(rep, sc.requirements)


def test_converges_with_delayed_shares():
    sc = load_scenario(SCENARIOS / "case2.yaml")
    sc = dataclasses.replace(sc, team=dataclasses.replace(sc.team, share_delay_s=0.3))
    _, rep = judge(sc, simulate.run(sc), sc.requirements)
    assert_bounds(rep, sc.requirements)


def test_start_on_the_target_escapes_and_joins():
    sc = load_scenario(SCENARIOS / "case2.yaml")
    vehicles = sc.vehicles[:2] + (VehicleSpec(3, Start(north_m=0.0, east_m=0.0)),)
    sc = dataclasses.replace(sc, vehicles=vehicles)
    res = simulate.run(sc)
    assert res.modes[3].get("singular", 0) >= 1
    _, rep = judge(sc, res, sc.requirements)
    assert_bounds(rep, sc.requirements)


def test_cvxpy_reference_flies_the_same_trajectory():
    sc = load_scenario(SCENARIOS / "case2.yaml")
    fast = simulate.run(sc, duration_s=10.0)
    ref = simulate.run(sc, duration_s=10.0, mpc_factory=lambda s: ReferenceMpc(s, cells=sc.control.separation.max_neighbours))
    for s in fast.states:
        assert np.max(np.abs(fast.states[s] - ref.states[s])) < 1e-4


# -- offset-free tracking: a wrong model and a steady wind ----------------------------


def mismatch_scenario(plant: str, observer: bool):
    """case2-mismatch.yaml, optionally with another 20 % plant error, with the observer on or off."""
    sc = load_scenario(SCENARIOS / "case2-mismatch.yaml")
    if plant == "all+20%":
        sc = dataclasses.replace(sc, plant_model=sc.model.scaled(1.2))
    elif plant == "all-20%":
        sc = dataclasses.replace(sc, plant_model=sc.model.scaled(0.8))
    obs = dataclasses.replace(sc.control.disturbance_observer, enabled=observer)
    return dataclasses.replace(sc, control=dataclasses.replace(sc.control, disturbance_observer=obs))


def test_the_mismatch_scenario_is_case2_with_a_20_percent_wrong_model_and_wind():
    sc, clean = load_scenario(SCENARIOS / "case2-mismatch.yaml"), load_scenario(SCENARIOS / "case2.yaml")
    assert (sc.requirements, sc.swarm_requirements) == (clean.requirements, clean.swarm_requirements)
    assert (sc.vehicles, sc.mission, sc.model, sc.control) == (clean.vehicles, clean.mission, clean.model, clean.control)
    for axis, factor in (("north", 1.2), ("east", 0.8)):
        want, got = sc.model.axis(axis), sc.plant_model.axis(axis)
        assert (got.a1_per_s, got.a0_per_s2, got.b_per_s2) == pytest.approx(
            (want.a1_per_s * factor, want.a0_per_s2 * factor, want.b_per_s2 * factor))
    d = sc.disturbance
    assert 0.1 <= np.hypot(d.constant_north_m_s2, d.constant_east_m_s2) <= 0.2
    assert sc.control.disturbance_observer.enabled  # the default


@pytest.mark.parametrize("plant", ["north+20%,east-20%", "all+20%", "all-20%"])
def test_with_the_observer_mismatch_and_wind_meet_the_clean_bounds(plant):
    sc = mismatch_scenario(plant, observer=True)
    res = simulate.run(sc)
    _, rep = judge(sc, res, sc.requirements)
    assert_bounds(rep, sc.requirements)
    for s in res.modes:
        assert res.modes[s] == {"mpc": len(res.t_s) - 1}
        assert not res.events[s]  # no restarts, no failed solves


@pytest.mark.parametrize("plant", ["north+20%,east-20%", "all+20%", "all-20%"])
def test_without_the_observer_the_same_run_keeps_an_offset(plant):
    """The control for the test above: the offset is real, and it is the observer that removes it."""
    sc = mismatch_scenario(plant, observer=False)
    res = simulate.run(sc)
    series, rep = judge(sc, res, sc.requirements)
    assert not rep.passed
    last_orbit = series.t_s >= sc.duration_s - 2 * np.pi / sc.mission.rate_rad_s  # the last 42 s
    for row in np.abs(series.radius_m[:, last_orbit] - sc.mission.radius_m):
        assert row.max() > 2 * sc.requirements.radius_tol_m  # still there at the end: not a transient (5.2-9 cm)


def test_on_vehicles_like_the_real_stacks_the_trajectory_interface_meets_what_the_position_path_misses():
    """case2-cascaded: the cascaded autopilot (PX4/ArduCopter-like loops, limits, latency, a noisy
    estimate).  The trajectory interface meets the scenario's bounds on the truth; the paper's
    position interface on the same vehicles misses them (it inverts a model they do not follow)."""
    sc = load_scenario(SCENARIOS / "case2-cascaded.yaml")
    assert (sc.plant, sc.interface) == ("cascaded", "trajectory")
    res = simulate.run(sc)
    _, rep = judge(sc, res, sc.requirements)
    assert_bounds(rep, sc.requirements)
    assert all(ev == {"reference_start": 1} for ev in res.events.values()), res.events
    position = dataclasses.replace(sc, interface="position")
    _, rep_p = judge(position, simulate.run(position), sc.requirements)
    assert not rep_p.passed
    assert max(v.max_rate_error_rad_s for v in rep_p.vehicles) > 3 * max(v.max_rate_error_rad_s for v in rep.vehicles)


def test_on_held_out_px4_like_vehicles_the_team_forms_up_in_seconds_without_overshooting_the_circle():
    """case2-px4-like (PX4's default gains, not the project's): from the first motion every vehicle is
    within 5 cm / 10 mrad/s / 50 mrad for good after at most 5 s (measured 3.4-5.0 s over six seeds,
    ``benchmarks/forming_up.py``; 6.6 s before the slot law's forming gain), none went more than 5 cm
    past the circle, and formed the team holds the scenario's bounds."""
    sc = load_scenario(SCENARIOS / "case2-px4-like.yaml")
    assert (sc.plant, sc.interface) == ("cascaded", "trajectory")
    res = simulate.run(sc)
    fig = report.forming_up(res.t_s, res.states, sc.mission)
    assert fig["settle_s"] is not None and fig["settle_s"] <= 5.0, fig
    assert fig["overshoot_m"] <= 0.05, fig
    _, rep = judge(sc, res, sc.requirements)
    assert_bounds(rep, sc.requirements)


# -- the formation law at scale ---------------------------------------------------------------------

SCALE_TOL = Requirements(after_s=0.0, radius_tol_m=0.05, rate_tol_rad_s=0.01, gap_tol_rad=0.05)  # the issue's


def settle_time(sc):
    """When every vehicle is inside 5 cm / 10 mrad/s / 50 mrad for good (None: not by the end), and the run."""
    res = simulate.run(sc)
    rep = report.evaluate(report.team_series(res.t_s, res.states, sc.mission), sc.mission, SCALE_TOL)
    times = [v.settling_time_s for v in rep.vehicles]
    return (None if None in times else max(times)), res


def test_twenty_vehicles_spread_about_as_fast_as_three_at_the_same_geometry():
    """The issue's geometry: a 10 m circle, random starts 1.5 m apart between 4 and 18 m.  With the slot
    law twenty settle within 1.5 times the time three take (median of four draws of the starts; the rest
    is the radial transit of the farthest start, at the MPC's 0.5 m/s); the ring law does not in 40 s.
    (Twenty settled in 16.2-17.8 s, three in 7.4-16.7 s: 40 s leaves 22 s of settled flight judged.)"""
    import statistics

    base = load_scenario(SCENARIOS / "case2.yaml")
    assert base.control.formation_law == "slots"  # the default
    times = {}
    for n in (3, 20):
        times[n] = []
        for seed in (1, 2, 3, 4):
            t, res = settle_time(with_team(base, random_starts(n, 4.0, 18.0, 1.5, seed), 10.0, duration_s=40.0))
            assert t is not None, (n, seed)
            times[n].append(t)
            if n == 20:  # settled, the team circles at the mission's rate
                series = report.team_series(res.t_s, res.states, base.mission)
                after = series.t_s >= t
                assert np.max(np.abs(series.rate_rad_s[:, after].mean(axis=0) - base.mission.rate_rad_s)) <= 1e-3
    assert statistics.median(times[20]) <= 1.5 * statistics.median(times[3]), times
    ring = dataclasses.replace(base.control, formation_law="ring")
    t_ring, _ = settle_time(with_team(base, random_starts(20, 4.0, 18.0, 1.5, 1), 10.0, duration_s=40.0, control=ring))
    assert t_ring is None
