"""A vehicle that leaves the formation, or has not joined it yet, stays where its teammates see it, in 3D.

On the fake-clock bench (tests/bench.py: real daemons, real emulated ArduCopters, real MAVLink
bytes on a shared bus), a team of three ArduCopters on the shipped 2 m circle.  Every daemon
shares where its vehicle is from its first sample (companion/link/messages/team.py: height,
speeds, and whether it flies in the formation); a teammate out of the formation is an obstacle
to the cells where it is and where it is going, in the layer it is in
(companion.control.separation.in_layer).  ``Bench.closest`` is the smallest 3D distance between
two airborne vehicles over every physics step: the truth.
"""

from __future__ import annotations

import logging
import math

import pytest

from companion import autopilots
from companion.link.codec import M
from tests.bench import Bench, daemon_config, run

MIN_SEPARATION_M = daemon_config().mission.min_separation_m  # 1 m: the shipped default
RADIUS_M = daemon_config().mission.radius_m  # 2 m


@pytest.fixture
def log(caplog):
    caplog.set_level(logging.INFO)
    return lambda: "\n".join(f"{r.levelname} {r.name}: {r.getMessage()}" for r in caplog.records)


def on_circle(deg: float) -> tuple[float, float]:
    return RADIUS_M * math.cos(math.radians(deg)), RADIUS_M * math.sin(math.radians(deg))


def angle_deg(b: Bench, s: int) -> float:
    st = b.vehicles[s].vehicle.state
    return math.degrees(math.atan2(st.east_m, st.north_m)) % 360.0


def gap_deg(b: Bench, s1: int, s2: int) -> float:
    return (angle_deg(b, s2) - angle_deg(b, s1)) % 360.0


async def team_of_three(b: Bench) -> dict:
    for s, deg in ((1, 0), (2, 120), (3, 240)):
        b.add_vehicle(s, *on_circle(deg), autopilot="ardupilot")
    ds = {s: b.add_daemon(s) for s in (1, 2, 3)}
    await b.run_until(lambda: all(d.phase.value == "encircle" for d in ds.values()), 90, "three engaged")
    return ds


def test_a_vehicle_sent_home_by_rtl_is_kept_clear_of_on_its_way_up_across_and_down_onto_the_circle(log):
    """The issue's field case: RTL climbs to 12 m, flies home (its take-off point, on the circle) and
    lands there.  Its daemon hands off and goes on sharing, out of the formation; its teammates
    re-spread as two, hold a gap open for it while it climbs and descends through their layer, and
    go round it once it is down: never within 1 m in 3D, never over it."""
    async def scenario(b: Bench):
        ds = await team_of_three(b)
        await b.run_for(20)
        b.closest = (math.inf, 0.0, (0, 0))  # from here on: the take-offs are the next test's
        v1 = b.vehicles[1]
        b.gcs_command(1, M.MAV_CMD_DO_SET_MODE, 1, autopilots.COPTER_RTL)  # the pilot's switch
        await b.run_until(lambda: ds[1].phase.value == "pilot", 10, "daemon 1 to hand off")
        await b.run_until(lambda: v1.vehicle.down_m < -11.5, 30, "vehicle 1 up at its RTL height")
        # on its way down through the team's layer onto its home, the team holds a gap open there
        # (the slot law gives it a slot while it crosses: formation.Ring's pinned); before, 2 and 3
        # flew on until their cells stopped them, 1.36 m from it at the closest
        gap_m, t0 = math.inf, b.clock.now()
        while v1.autopilot.armed:
            assert b.clock.now() - t0 < 90, "vehicle 1 to land at its home and disarm"
            await b.step()
            if 0.3 < -v1.vehicle.down_m < 3.5:
                p1 = v1.vehicle.state
                gap_m = min(gap_m, *(math.hypot(b.vehicles[s].vehicle.state.north_m - p1.north_m,
                                                b.vehicles[s].vehicle.state.east_m - p1.east_m) for s in (2, 3)))
        assert gap_m > 2.5, gap_m
        home = v1.vehicle.state
        assert math.hypot(home.north_m - on_circle(0)[0], home.east_m - on_circle(0)[1]) < 0.3  # it landed on the circle
        # daemon 1 shared all the way, out of the formation: 2 and 3 heard it, with its height
        heard = ds[2].team.fresh(ds[2].vehicle_time_s)
        (r1,) = [r for r in heard if r.sysid == 1]
        assert not r1.in_formation and abs(r1.up_m) < 0.3
        assert ds[1].stats["team_shares_sent"] > 0
        # 2 and 3 fly the circle as two, round vehicle 1 where it sits, never over it (a LAND or a
        # failsafe would bring them down on it: the SITL test's LAND of vehicle 2 at 130 s did)
        await b.run_until(lambda: abs(gap_deg(b, 2, 3) - 180.0) < 5.0, 60, "2 and 3 re-spread to half a circle")
        over_m, t0 = math.inf, b.clock.now()
        while b.clock.now() - t0 < 2 * math.pi / 0.15:  # a lap: both pass vehicle 1 on the ground
            await b.step()
            over_m = min(over_m, *(math.hypot(b.vehicles[s].vehicle.state.north_m - home.north_m,
                                              b.vehicles[s].vehicle.state.east_m - home.east_m) for s in (2, 3)))
        assert over_m > 1.0, over_m
        for s in (2, 3):
            assert ds[s].phase.value == "encircle"
            st = b.vehicles[s].vehicle.state
            assert abs(math.hypot(st.north_m, st.east_m) - RADIUS_M) < 0.1
        assert b.closest[0] >= MIN_SEPARATION_M, b.closest
    run(scenario)


def test_a_newcomer_taking_off_under_the_circle_and_a_landing_teammate_are_kept_clear_of(log):
    """A fourth vehicle on the ground on the circle, its daemon started while the team flies: it
    shares from its first sample, climbs through the team's layer (an obstacle there), and joins;
    then vehicle 2 is switched to LAND in the formation and comes down through the layer.  Never
    two airborne vehicles within 1 m in 3D."""
    async def scenario(b: Bench):
        ds = await team_of_three(b)
        await b.run_for(20)
        b.closest = (math.inf, 0.0, (0, 0))
        b.add_vehicle(4, *on_circle(30), autopilot="ardupilot")  # where, without its shares, 2 came within 0.09 m
        ds[4] = b.add_daemon(4)
        await b.run_until(lambda: ds[4].stats["team_shares_sent"] > 0, 10, "the newcomer sharing from the ground")
        await b.run_until(lambda: ds[4].phase.value == "encircle", 90, "the newcomer engaged")
        # it shared every control tick from its first position on, climbing too
        assert ds[4].stats["team_shares_sent"] == ds[4].stats["control_ticks"]
        await b.run_until(lambda: all(abs(g - 90.0) < 5.0 for g in sorted_gaps(b, (1, 2, 3, 4))), 90, "four spread")
        b.gcs_command(2, M.MAV_CMD_DO_SET_MODE, 1, autopilots.COPTER_LAND)
        await b.run_until(lambda: not b.vehicles[2].autopilot.armed, 60, "vehicle 2 landed")
        await b.run_until(lambda: all(abs(g - 120.0) < 5.0 for g in sorted_gaps(b, (1, 3, 4))), 60, "three re-spread")
        await b.run_for(2 * math.pi / 0.15)
        assert b.closest[0] >= MIN_SEPARATION_M, b.closest
    run(scenario)


def sorted_gaps(b: Bench, sysids) -> list[float]:
    """The gaps between neighbours round the circle, whatever their order."""
    angles = sorted(angle_deg(b, s) for s in sysids)
    return [(angles[(k + 1) % len(angles)] - angles[k]) % 360.0 for k in range(len(angles))]


def test_a_newcomer_under_a_passing_teammate_holds_its_take_off_until_it_has_passed(log):
    """On the circle where teammate 2 passes overhead as the newcomer would climb (its shares
    alone left 0.96 m there: 2 was already inside the newcomer's cell when the climb began), the
    newcomer waits, armed at most 8 s, until 2 is a cell's spacing away."""
    async def scenario(b: Bench):
        ds = await team_of_three(b)
        await b.run_for(20)
        b.closest = (math.inf, 0.0, (0, 0))
        b.add_vehicle(4, *on_circle(0), autopilot="ardupilot")
        ds[4] = b.add_daemon(4)
        await b.run_until(lambda: ds[4].phase.value == "encircle", 90, "the newcomer engaged")
        assert "take-off held: teammate 2 is" in log() and "take-off clear after" in log()
        assert ds[4].stats["takeoff_held"] >= 1 and ds[4].stats["takeoff_not_clear"] == 0
        await b.run_for(10)
        assert b.closest[0] >= MIN_SEPARATION_M, b.closest
    run(scenario)
