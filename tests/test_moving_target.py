"""Encircling a moving target: in-process closed loops of both interfaces (plain for-loops, no network).

Three vehicles from the Case 2 starts (relative to where the target starts), each its own
controller and plant: the position interface on the Qball model (``configs/qball.yaml``), the
trajectory interface on the cascaded autopilot (``sim_vehicle.cascaded``, its default gains and
limits).  Before every step each controller is given the target where it is now (``mission``) and
its velocity and acceleration (``target_motion``), as its caller does in flight; the team shares
angles, rates and radii about the moving target.  Judged on the truth, relative to the target.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import numpy as np
import pytest

from companion.control.controller import EncirclementController
from companion.control.model import HorizontalState
from companion.control.polar import TWO_PI
from companion.control.settings import FIXED_TARGET, ControllerSettings, DisturbanceObserverSettings, Target, TargetMotion, TeammateReport
from companion.control.step import polar_about_target
from companion.control.trajectory import TrajectoryController
from companion.lab import report
from companion.lab.scenario import load_scenario
from sim_vehicle.cascaded import CascadedPlant, CascadedSettings, EstimatorNoise, HorizontalTarget
from sim_vehicle.dynamics import Plant
from tests.conftest import SCENARIOS

CASE2 = load_scenario(SCENARIOS / "case2.yaml")  # the starts, the Qball model, configs/control.yaml, R 2 m at 0.15 rad/s
# The default cascaded autopilot with a perfect estimate: its estimator's wander alone leaves more
# than the bounds below on a fixed target (configs/scenarios/case2-cascaded.yaml), and it is not
# what is tested here.
CASCADED = dataclasses.replace(CascadedSettings(), estimator=EstimatorNoise(0.0, 10.0, 0.0, 0.0, 0.0, 60.0))
STREAM_S = 0.05  # the setpoint stream (vehicle.setpoint_rate_hz 20): the trajectory is sampled at each send
SETTLED_S = 60.0  # judged over the last 30 s of a 90 s run

# A target path: t -> (north_m, east_m, its motion then).
TargetPath = Callable[[float], tuple[float, float, TargetMotion]]


def fixed(t: float) -> tuple[float, float, TargetMotion]:
    return 3.0, -1.0, FIXED_TARGET


LINE_HEADING = math.radians(60.0)  # both axes move (the Qball's differ)


def line(t: float) -> tuple[float, float, TargetMotion]:
    """0.3 m/s in a straight line."""
    vn, ve = 0.3 * math.cos(LINE_HEADING), 0.3 * math.sin(LINE_HEADING)
    return 3.0 + vn * t, -1.0 + ve * t, TargetMotion(vn, ve, 0.0, 0.0)


def circle(t: float) -> tuple[float, float, TargetMotion]:
    """Round a 5 m circle at 0.06 rad/s: 0.3 m/s, and 0.018 m/s^2 towards its centre."""
    rho, w = 5.0, 0.06
    c, s = math.cos(w * t), math.sin(w * t)
    return (rho * c, rho * s, TargetMotion(-rho * w * s, rho * w * c, -rho * w * w * c, -rho * w * w * s))


@dataclasses.dataclass(frozen=True)
class Flight:
    t_s: np.ndarray
    relative: dict[int, np.ndarray]  # sysid -> (T, 4): the truth relative to the target (north_m, east_m, vn_m_s, ve_m_s)
    controllers: dict


@functools.lru_cache(maxsize=None)  # a flight is read, never changed: the tests share them
def fly(interface: str, path: TargetPath, seconds: float = 90.0, feed_forward: str = "full", set_motion: bool = True,
        autopilot: CascadedSettings = CASCADED, control: ControllerSettings = CASE2.control) -> Flight:
    """The closed loop.  ``feed_forward``: what ``target_motion`` is told, "full" (the target's motion),
    "velocity" (its acceleration left out) or "none" (FIXED_TARGET while the target moves).
    ``set_motion=False``: ``target_motion`` is never assigned (the controllers' default).  ``autopilot``:
    the cascaded plant's settings (the trajectory interface)."""
    sc, dt = dataclasses.replace(CASE2, control=control), control.mpc.dt_s
    n0, e0, _ = path(0.0)
    ctrls, plants = {}, {}
    for i, v in enumerate(sc.vehicles):
        rn, re = v.start.position(Target())
        start = HorizontalState(n0 + rn, e0 + re, v.start.vn_m_s, v.start.ve_m_s)
        if interface == "position":
            ctrls[v.sysid] = EncirclementController(v.sysid, sc.mission, sc.model, sc.control)
            plants[v.sysid] = Plant(sc.model, start, seed=i)
        else:
            ctrls[v.sysid] = TrajectoryController(v.sysid, sc.mission, sc.control)
            plants[v.sysid] = CascadedPlant(autopilot, start, seed=i)
    n_steps = int(round(seconds / dt))
    rel = {s: np.empty((n_steps, 4)) for s in ctrls}
    shares: dict[int, TeammateReport] = {}
    for k in range(n_steps):
        t = k * dt
        tn, te, motion = path(t)
        mission = dataclasses.replace(sc.mission, target=Target(tn, te))
        for s, c in ctrls.items():
            c.mission = mission
            if set_motion:
                c.target_motion = told(motion, feed_forward)
            st = plants[s].state
            rel[s][k] = (st.north_m - tn, st.east_m - te, st.vn_m_s - motion.vn_m_s, st.ve_m_s - motion.ve_m_s)
        if interface == "position":  # each shares its measured polar state about the target, as it knows the target
            shares = {s: _share(s, plants[s].estimate, c, t) for s, c in ctrls.items()}
        after = {}
        for s, c in ctrls.items():
            out = c.step(plants[s].estimate, [r for o, r in shares.items() if o != s], t)
            assert out.mode == "mpc", (s, t, out.mode, out.status)
            if interface == "position":
                plants[s].step(out.setpoint_north_m, out.setpoint_east_m, dt)
            else:  # what it shares is its estimate of where its vehicle is, seen by the next step
                after[s] = TeammateReport(s, *out.share, t)
                for j in range(int(round(dt / STREAM_S))):
                    r = out.trajectory.at(t + j * STREAM_S)
                    plants[s].step(HorizontalTarget(r.north_m, r.east_m, r.vn_m_s, r.ve_m_s, r.an_m_s2, r.ae_m_s2), STREAM_S)
        if interface != "position":
            shares = after
    return Flight(np.arange(n_steps) * dt, rel, ctrls)


def told(motion: TargetMotion, feed_forward: str) -> TargetMotion:
    if feed_forward == "full":
        return motion
    if feed_forward == "velocity":
        return dataclasses.replace(motion, an_m_s2=0.0, ae_m_s2=0.0)
    assert feed_forward == "none"
    return FIXED_TARGET


def _share(sysid: int, own: HorizontalState, ctrl, t_s: float) -> TeammateReport:
    p = polar_about_target(own, ctrl.mission, ctrl.target_motion, 1e-6)
    return TeammateReport(sysid, p.angle_rad, p.rate_rad_s, p.radius_m, t_s)


def errors(flight: Flight, after_s: float = SETTLED_S) -> tuple[float, float, float]:
    """The worst radius [m], rate [rad/s] and gap [rad] errors about the target from ``after_s`` on."""
    series = report.team_series(flight.t_s, flight.relative, dataclasses.replace(CASE2.mission, target=Target()))
    late = series.t_s >= after_s
    m = CASE2.mission
    return (
        float(np.max(np.abs(series.radius_m[:, late] - m.radius_m))),
        float(np.max(np.abs(series.rate_rad_s[:, late] - m.rate_rad_s))),
        float(np.max(np.abs(series.gap_ahead_rad[:, late] - TWO_PI / len(series.sysids)))),
    )


BOUNDS = (0.05, 0.01, 0.05)  # radius [m], rate [rad/s], gap [rad]: what the team must hold about a moving target
INTERFACES = ("position", "trajectory")  # on the Qball model; on the cascaded autopilot


# Recorded at 32952fb, before the controllers knew of a moving target: where the vehicles are 20 s
# into the fixed-target flight (north_m, east_m relative to the target), mid-transient, so any change
# of what a fixed target is flown shows.  A deliberate change of the control law records them again:
# last when the slot law got its forming gain and the MPC its radius weights 4 / 3 (forming up).
BEFORE_MOVING_TARGETS = {
    "position": {1: (-1.923258657, 0.548471), 2: (0.486646418, -1.9398183), 3: (1.436617334, 1.39134388)},
    "trajectory": {1: (-1.928711068, 0.529724785), 2: (0.505238521, -1.932754369), 3: (1.418683391, 1.403982271)},
}


@pytest.mark.parametrize("interface", INTERFACES)
def test_a_fixed_target_is_flown_exactly_as_before_moving_targets(interface):
    explicit = fly(interface, fixed, seconds=20.0)  # target_motion = FIXED_TARGET before every step
    default = fly(interface, fixed, seconds=20.0, set_motion=False)  # never assigned
    for s in explicit.relative:
        assert np.array_equal(explicit.relative[s], default.relative[s])
        assert tuple(explicit.relative[s][-1, :2]) == pytest.approx(BEFORE_MOVING_TARGETS[interface][s], abs=1e-6)


@pytest.mark.parametrize("path", [line, circle], ids=["line", "circle"])
@pytest.mark.parametrize("interface", INTERFACES)
def test_a_moving_target_is_encircled_evenly_spaced_at_the_missions_radius_and_rate(interface, path):
    """Measured (radius m, rate rad/s, gap rad): position 6.4e-4, 1.5e-4, 5.0e-4 (line), 6.5e-4, 1.5e-4,
    5.1e-4 (circle); trajectory 6.5e-4, 4.3e-5, 2.4e-4 (line), 2.2e-3, 1.3e-4, 2.0e-3 (circle)."""
    got = errors(fly(interface, path))
    assert all(e <= b for e, b in zip(got, BOUNDS)), got
    assert all(c.events.get("singular", 0) == 0 for c in fly(interface, path).controllers.values())


@pytest.mark.parametrize("path", [line, circle], ids=["line", "circle"])
@pytest.mark.parametrize("interface", INTERFACES)
def test_without_the_targets_motion_the_team_trails_it(interface, path):
    """The same flights with ``target_motion`` left at FIXED_TARGET: the team circles a point it is
    always behind (measured: 0.43 m of radius error and 0.2 rad of gap error on the position interface,
    the slot law at its forming gain all along; 0.6 rad before it)."""
    with_ff, without = errors(fly(interface, path)), errors(fly(interface, path, feed_forward="none"))
    assert without[0] > 4 * BOUNDS[0] and without[2] > 3 * BOUNDS[2], without
    assert without[0] > 50 * with_ff[0] and without[2] > 50 * with_ff[2], (with_ff, without)


@pytest.mark.parametrize("interface", INTERFACES)
def test_the_targets_acceleration_is_fed_forward_too(interface):
    """Round the circle the target accelerates at 0.018 m/s^2 towards its centre.  Left out of
    ``target_motion`` (its velocity given), the radius error grows (measured: position 0.013 m against
    6.6e-4 m, trajectory 0.012 m against 2.2e-3 m).  The position interface's disturbance observer would
    cancel the missing term as a disturbance, so it is off here: what is tested is the FL's a_T."""
    off = dataclasses.replace(CASE2.control, disturbance_observer=DisturbanceObserverSettings(enabled=False))
    full = errors(fly(interface, circle, control=off))
    velocity_only = errors(fly(interface, circle, feed_forward="velocity", control=off))
    assert all(e <= b for e, b in zip(full, BOUNDS)), full
    assert velocity_only[0] > 3 * full[0], (full, velocity_only)


@pytest.mark.parametrize("path", [line, circle], ids=["line", "circle"])
def test_on_the_autopilots_noisy_estimate_a_moving_target_is_flown_as_well_as_a_fixed_one(path):
    """The default cascaded autopilot, its estimator's wander included (what case2-cascaded flies):
    the moving target adds nothing that shows above that noise (measured: 0.055 m, 0.0093 rad/s,
    0.041 rad fixed; 0.055, 0.0093, 0.041 line; 0.053, 0.0094, 0.041 circle)."""
    noisy = CascadedSettings()
    req = load_scenario(SCENARIOS / "case2-cascaded.yaml").requirements
    base = errors(fly("trajectory", fixed, autopilot=noisy))
    got = errors(fly("trajectory", path, autopilot=noisy))
    assert all(e <= b for e, b in zip(got, (req.radius_tol_m, req.rate_tol_rad_s, req.gap_tol_rad))), got
    assert all(e <= 1.2 * b for e, b in zip(got, base)), (base, got)
