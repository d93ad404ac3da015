"""Minimum separation in closed loop (for-loops, no network): adversarial starts, both formation laws,
both setpoint interfaces; the distance between every two vehicles measured on their trajectories
(the truth: on the cascaded plant the controllers only see the autopilots' noisy estimates)."""

import dataclasses
import math

import numpy as np
import pytest

from companion.lab import report, simulate
from companion.config import ConfigError
from companion.lab.scenario import Requirements, Start, load_scenario, random_starts, with_team
from tests.conftest import SCENARIOS

RADIUS_M = 10.0
MIN_SEPARATION_M = 1.0  # the default (mission.min_separation_m)


def polar(r, deg):
    return Start(radius_m=r, angle_deg=deg)


# Each set of starts respects the separation, and brings two vehicles within it on its way
# without the cells (test_without_the_cells_the_same_starts_come_closer).
CASES = {
    # two at the same bearing, 1.4 m apart radially, in a team of 13 already on the circle
    "same_bearing": [polar(9.3, 0), polar(10.7, 0)] + [polar(10, 360 * k / 12 + 10) for k in range(1, 12)],
    # one inside the circle, 1.4 m in front of a teammate's path when the team closes up
    "inside_crossing": [polar(10, 360 * k / 19) for k in range(19)] + [polar(8.64, -1.7)],
    # two 1.02 m apart (the separation is 1 m) in a team of 21
    "almost_coincident": [polar(10, 360 * k / 19 + 180 / 19) for k in range(19)]
    + [Start(north_m=10.062, east_m=-0.381), Start(north_m=11.082, east_m=-0.385)],
    # the geometry: 20 random starts 1.5 m apart, 4-18 m from the target
    "random20": list(random_starts(20, 4.0, 18.0, 1.5, seed=1)),
}


# 30 s of flight: in every case above, on both laws and plants, the closest approach comes in the first
# 13 s (the ring law's random20, the slowest to spread, at 12.2-12.9 s; the rest within 2 s), and from
# 25 s to 40 s no two came closer than 1.345 m (measured when the runs were 40 s long).
DURATION_S = 30.0


def team(case, law="slots", plant="qball", duration_s=DURATION_S, min_separation_m=MIN_SEPARATION_M):
    base = load_scenario(SCENARIOS / "case2.yaml")
    control = dataclasses.replace(base.control, formation_law=law)
    sc = with_team(base, CASES[case], RADIUS_M, duration_s=duration_s, control=control, plant=plant,
                   interface="position" if plant == "qball" else "trajectory")
    return dataclasses.replace(sc, mission=dataclasses.replace(sc.mission, min_separation_m=min_separation_m))


def distances(res):
    """(every pair's distance over time, (V*(V-1)/2, T)), from the recorded (true) positions."""
    pos = np.array([res.states[s][:, :2] for s in res.states])
    i, j = np.triu_indices(len(pos), 1)
    return np.linalg.norm(pos[i] - pos[j], axis=2)


def start_distance(sc):
    pts = [v.start.position(sc.mission.target) for v in sc.vehicles]
    return min(math.dist(p, q) for k, p in enumerate(pts) for q in pts[k + 1:])


@pytest.mark.parametrize("plant", ["qball", "cascaded"], ids=["position-interface", "trajectory-interface"])
@pytest.mark.parametrize("law", ["slots", "ring"])
@pytest.mark.parametrize("case", list(CASES))
def test_no_two_vehicles_come_closer_than_the_minimum_separation(case, law, plant):
    sc = team(case, law, plant)
    assert start_distance(sc) >= MIN_SEPARATION_M
    res = simulate.run(sc)
    d = distances(res)
    assert d.min() >= MIN_SEPARATION_M, (case, law, plant, float(d.min()))
    for s in res.modes:
        assert res.modes[s].get("mpc", 0) == len(res.t_s) - 1  # no fallback input, no escape


@pytest.mark.parametrize(("case", "law"), [("same_bearing", "ring"), ("inside_crossing", "ring"),
                                           ("almost_coincident", "ring"), ("almost_coincident", "slots"),
                                           ("random20", "ring")])
def test_without_the_cells_the_same_starts_come_closer(case, law):
    """The control experiment: with mission.min_separation_m 0 nothing keeps them apart (the test above has teeth)."""
    res = simulate.run(team(case, law, min_separation_m=0.0))
    assert distances(res).min() < MIN_SEPARATION_M


@pytest.mark.parametrize("plant", ["qball", "cascaded"], ids=["position-interface", "trajectory-interface"])
def test_two_vehicles_started_too_close_move_apart_and_never_closer(plant):
    """Starts that do not respect the separation (0.3 m): the cells cannot be kept at first; the two move apart
    as fast as the limits allow, and the team forms up."""
    base = load_scenario(SCENARIOS / "case2.yaml")
    starts = [polar(10, 0), Start(north_m=10.3, east_m=0.0), polar(10, 180)]
    sc = with_team(base, starts, RADIUS_M, duration_s=60.0, plant=plant, interface="position" if plant == "qball" else "trajectory")
    res = simulate.run(sc)
    d = distances(res)[0]  # vehicles 1 and 2
    assert d.min() >= 0.3 - 0.01
    apart = np.nonzero(d >= MIN_SEPARATION_M)[0]
    assert apart.size and res.t_s[apart[0]] <= 3.0  # apart within 3 s
    assert np.all(d[apart[0]:] >= MIN_SEPARATION_M)  # and then never closer
    assert any(ev.get("cell_entered", 0) > 0 for ev in res.events.values())
    series = report.team_series(res.t_s, res.states, sc.mission)
    rep = report.evaluate(series, sc.mission, Requirements(after_s=40.0, radius_tol_m=0.08, rate_tol_rad_s=0.02, gap_tol_rad=0.06))
    assert rep.passed


def test_a_circle_too_small_for_the_team_is_refused_at_start_naming_the_numbers(tmp_path):
    import yaml

    data = yaml.safe_load((SCENARIOS / "case2.yaml").read_text())
    data["model"], data["control"] = str(SCENARIOS.parent / "qball.yaml"), str(SCENARIOS.parent / "control.yaml")
    data["mission"]["radius_m"] = 5.0
    data["vehicles"] = [{"sysid": i + 1, "start": {"radius_m": 5.0, "angle_deg": 9 * i}} for i in range(40)]
    p = tmp_path / "tight.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        load_scenario(p)
    assert err.value.key == "mission.radius_m"
    assert "40 vehicles on a 5 m circle are 0.785 m apart" in err.value.message and "at least 8.922 m" in err.value.message
    data["mission"]["min_separation_m"] = 0.0  # no separation asked: flown
    p.write_text(yaml.safe_dump(data))
    assert len(load_scenario(p).vehicles) == 40
