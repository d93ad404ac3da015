"""A GPS glitch on one vehicle of three: it says so, climbs out of the layer, and its teammates keep clear.

On the fake-clock bench (tests/bench.py: real daemons, real emulated ArduCopters, real MAVLink
bytes), a team of three on the shipped 2 m circle.  Vehicle 1's GPS reads 3 m off for 5 s
(``EmulatedVehicle.glitch_m``: its EKF takes the offset within about a second, as ArduCopter
SITL's does, and the autopilot, flying its estimate, moves the vehicle 3 m the other way in
truth, here straight at teammate 2) and then right again.  The emulated autopilot reports its
EKF's horizontal innovation in EKF_STATUS_REPORT as ArduCopter does (0.72 on the step).  The real
glitch, on ArduCopter SITL, is in tests/integration/test_sitl.py.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import pytest

from companion.control.settings import EstimateSettings
from tests.bench import CFG, Bench, run

GLITCH_M = 3.0
GLITCH_S = 5.0


@pytest.fixture
def log(caplog):
    caplog.set_level(logging.INFO)
    return lambda: "\n".join(f"{r.levelname} {r.name}: {r.getMessage()}" for r in caplog.records)


def on_circle(deg: float, radius_m: float = 2.0) -> tuple[float, float]:
    return radius_m * math.cos(math.radians(deg)), radius_m * math.sin(math.radians(deg))


def angle_deg(b: Bench, s: int) -> float:
    st = b.vehicles[s].vehicle.state
    return math.degrees(math.atan2(st.east_m, st.north_m)) % 360.0


def spread(b: Bench) -> bool:
    """Re-formed: each on the circle within 5 cm and the gaps within 3 degrees of 120."""
    angles = sorted(angle_deg(b, s) for s in (1, 2, 3))
    gaps = [(angles[(k + 1) % 3] - angles[k]) % 360.0 for k in range(3)]
    radii = [math.hypot(b.vehicles[s].vehicle.state.north_m, b.vehicles[s].vehicle.state.east_m) for s in (1, 2, 3)]
    return all(abs(g - 120.0) < 3.0 for g in gaps) and all(abs(r - 2.0) < 0.05 for r in radii)


def glitch_at_teammate_2(b: Bench, ahead_s: float = 4.5) -> tuple[float, float]:
    """The GPS offset that moves vehicle 1, in truth, 3 m along the line to teammate 2 as the two
    will be ``ahead_s`` from now (the emulated plant has followed its estimate by then): flown
    blind, 1 comes within 0.6 m of 2 (``test_without_...``)."""
    def ahead(s: int) -> tuple[float, float]:
        st = b.vehicles[s].vehicle.state
        w = (st.north_m * st.ve_m_s - st.east_m * st.vn_m_s) / (st.north_m ** 2 + st.east_m ** 2)
        c, si = math.cos(w * ahead_s), math.sin(w * ahead_s)
        return c * st.north_m - si * st.east_m, si * st.north_m + c * st.east_m
    (n1, e1), (n2, e2) = ahead(1), ahead(2)
    d = math.hypot(n2 - n1, e2 - e1)
    return -GLITCH_M * (n2 - n1) / d, -GLITCH_M * (e2 - e1) / d


def fly_the_glitch(b: Bench, cfg) -> dict:
    async def scenario(b: Bench):
        for s, deg in ((1, 0), (2, 120), (3, 240)):
            b.add_vehicle(s, *on_circle(deg), autopilot="ardupilot")
        ds = {s: b.add_daemon(s, cfg) for s in (1, 2, 3)}
        await b.run_until(lambda: all(d.phase.value == "encircle" for d in ds.values()), 90, "three engaged")
        await b.run_until(lambda: spread(b), 60, "three spread")
        await b.run_for(5)
        b.closest = (math.inf, 0.0, (0, 0))
        v1 = b.vehicles[1].vehicle
        n_sent = len(b.sent[1].setpoints())
        v1.glitch_m = glitch_at_teammate_2(b)
        t_on = b.clock.now()
        heard_doubt, top = False, 0.0
        while b.clock.now() - t_on < GLITCH_S:
            await b.step()
            r1 = [r for r in ds[2].team.fresh(ds[2].vehicle_time_s) if r.sysid == 1]
            heard_doubt |= bool(r1 and r1[0].in_doubt)
            top = max(top, -v1.down_m)
        off_truth_m = math.hypot(v1.state.north_m - v1.estimate.north_m, v1.state.east_m - v1.estimate.east_m)
        v1.glitch_m = (0.0, 0.0)
        reform_s = await b.run_until(lambda: spread(b) and not ds[1].loop.in_doubt and ds[1].loop.estimate.layer_up_m == 0.0,
                                     60, "the team re-formed after the glitch")
        await b.run_for(10)
        sps = [sp for _, sp in b.sent[1].setpoints()[n_sent - 1:]]
        steps = [math.dist((p.north_m, p.east_m, p.down_m), (q.north_m, q.east_m, q.down_m)) for p, q in zip(sps, sps[1:])]
        out.update(bench=b, t_on=t_on, closest=b.closest, heard_doubt=heard_doubt, top_m=top, off_truth_m=off_truth_m, reform_s=reform_s,
                   max_step_m=max(steps), daemon_max_step_m=ds[1].loop.guard.max_step_m, doubts=ds[1].stats["estimate_doubts"], phases=[d.phase.value for d in ds.values()])
    out: dict = {}
    run(scenario)
    return out


def test_a_gps_glitch_is_shared_flown_above_the_circle_and_kept_clear_of(log):
    r = fly_the_glitch(Bench(), CFG)
    print(r)
    assert r["off_truth_m"] > 2.5  # the glitch is real: the vehicle went 3 m off in truth while its estimate held
    assert r["doubts"] >= 1 and r["heard_doubt"]  # it knew, and said so on the bus
    assert "horizontal estimate in doubt" in log() and "horizontal position innovation" in log()
    assert r["top_m"] > 2.0 + 1.5 + 0.3  # it climbed out of its teammates' layer (vertical_clearance_m 1.5)
    assert r["closest"][0] >= 1.0, r["closest"]  # never two vehicles within 1 m in 3D, in truth
    assert r["max_step_m"] < 0.5 and r["daemon_max_step_m"] < 0.5  # no setpoint step over 0.5 m (the height is ramped)
    assert "teammate 1: its horizontal estimate is in doubt" in log() and "teammate 1: its horizontal estimate is good again" in log()
    assert r["reform_s"] <= 20.0  # re-formed within 20 s after the glitch ended
    assert r["phases"] == ["encircle"] * 3


def test_without_the_estimators_word_the_same_glitch_flies_into_a_teammate():
    """The same glitch with the doubt turned off (thresholds no estimator reaches): the test above could fail."""
    blind = dataclasses.replace(CFG, control=dataclasses.replace(CFG.control, estimate=EstimateSettings(
        max_pos_horiz_innovation=1e6, max_position_jump_m=1e6)))
    r = fly_the_glitch(Bench(), blind)
    print(r)
    assert r["doubts"] == 0 and not r["heard_doubt"]
    assert r["closest"][0] < 1.0, r["closest"]
