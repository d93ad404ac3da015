"""The trajectory interface's pure core: the reference, its offset estimate, the closed loop (a for-loop)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.control.formation import TWO_PI, Member, ring_gaps
from companion.control.model import HorizontalState
from companion.control.settings import ControllerSettings, Mission, Target, TargetMotion, TeammateReport, TrajectorySettings
from companion.control.step import PolarSegment
from companion.control.trajectory import OffsetEstimator, TrajectoryController

MISSION = Mission(Target(0.0, 0.0), radius_m=2.0, rate_rad_s=0.15)
finite = st.floats(-5.0, 5.0, allow_nan=False)


@given(st.floats(0.2, 10.0), st.floats(0.0, 6.3), finite, st.floats(-1.0, 1.0), st.floats(-2.0, 2.0), st.floats(-1.0, 1.0),
       st.floats(0.0, 0.3))
def test_a_sample_is_exact_kinematics_position_velocity_acceleration_agree(r, th, rd, w, u1, u2, tau):
    seg = PolarSegment(10.0, 1.0, -2.0, r, th, rd, w, u1, u2)
    h = 1e-5
    a, b, c = seg.at(10.0 + tau - h), seg.at(10.0 + tau), seg.at(10.0 + tau + h)
    assert (c.north_m - a.north_m) / (2 * h) == pytest.approx(b.vn_m_s, abs=1e-6)
    assert (c.east_m - a.east_m) / (2 * h) == pytest.approx(b.ve_m_s, abs=1e-6)
    assert (c.vn_m_s - a.vn_m_s) / (2 * h) == pytest.approx(b.an_m_s2, abs=1e-5)
    assert (c.ve_m_s - a.ve_m_s) / (2 * h) == pytest.approx(b.ae_m_s2, abs=1e-5)
    rr, tt, rrd, ww = seg.polar_at(10.0 + tau)
    assert math.hypot(b.north_m - 1.0, b.east_m + 2.0) == pytest.approx(abs(rr), abs=1e-9)


@given(st.floats(0.2, 10.0), st.floats(0.0, 6.3), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0),
       st.builds(TargetMotion, finite, finite, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), st.floats(0.0, 0.3))
def test_a_segment_about_a_moving_target_is_the_fixed_one_carried_along_with_it(r, th, w, u1, u2, motion, tau):
    """Relative to the target nothing changes (polar_at); the sample gains the target's displacement,
    velocity and acceleration, and stays exact kinematics."""
    fixed = PolarSegment(10.0, 1.0, -2.0, r, th, 0.1, w, u1, u2)
    moving = dataclasses.replace(fixed, target_motion=motion)
    t = 10.0 + tau
    assert moving.polar_at(t) == fixed.polar_at(t)
    a, b = fixed.at(t), moving.at(t)
    m = motion
    assert b.north_m - a.north_m == pytest.approx(m.vn_m_s * tau + 0.5 * m.an_m_s2 * tau * tau, abs=1e-9)
    assert b.east_m - a.east_m == pytest.approx(m.ve_m_s * tau + 0.5 * m.ae_m_s2 * tau * tau, abs=1e-9)
    assert (b.vn_m_s - a.vn_m_s, b.ve_m_s - a.ve_m_s) == pytest.approx((m.vn_m_s + m.an_m_s2 * tau, m.ve_m_s + m.ae_m_s2 * tau), abs=1e-9)
    assert (b.an_m_s2 - a.an_m_s2, b.ae_m_s2 - a.ae_m_s2) == pytest.approx((m.an_m_s2, m.ae_m_s2), abs=1e-9)
    h = 1e-5
    lo, hi = moving.at(t - h), moving.at(t + h)
    assert ((hi.north_m - lo.north_m) / (2 * h), (hi.east_m - lo.east_m) / (2 * h)) == pytest.approx((b.vn_m_s, b.ve_m_s), abs=1e-6)
    assert ((hi.vn_m_s - lo.vn_m_s) / (2 * h), (hi.ve_m_s - lo.ve_m_s) / (2 * h)) == pytest.approx((b.an_m_s2, b.ae_m_s2), abs=1e-5)


def test_the_offset_estimator_tells_a_fixed_offset_from_one_that_turns_with_the_vehicle():
    """Around the circle: c = (0.10, -0.05) m fixed in the frame, d = (0.03, -0.04) m (radial, along)."""
    est = OffsetEstimator(2.0, 10.0, 0.5, 0.1)
    c, d = np.array([0.10, -0.05]), np.array([0.03, -0.04])
    rng = np.random.default_rng(1)
    for k in range(2000):  # 200 s at 10 Hz: 4.8 turns at 0.15 rad/s
        th = 0.15 * 0.1 * k
        rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
        y = c + rot @ d + rng.normal(0.0, 0.01, 2)
        est.update(y[0], y[1], th, 0.1)
    assert est.fixed_m == pytest.approx(tuple(c), abs=0.006)
    assert est.turning_m == pytest.approx(tuple(d), abs=0.006)


def test_the_offset_estimate_is_a_slow_filter_and_clamped():
    est = OffsetEstimator(2.0, 10.0, 0.5, 0.1)
    for _ in range(10):  # 1 s of a 5 m offset (a glitch): the estimate barely moves, and never beyond the clamp
        est.update(5.0, 0.0, 0.0, 0.1)
    assert 0.0 < math.hypot(*est.fixed_m) <= 0.5 and 0.0 < math.hypot(*est.turning_m) <= 0.5
    est.reset()
    assert est.fixed_m == (0.0, 0.0) and est.turning_m == (0.0, 0.0)


def fly_team(starts, seconds=90.0, noise_std_m=0.0, seed=0, offset=(0.0, 0.0), settings=ControllerSettings()):
    """N trajectory controllers, each vehicle following its reference (plus a fixed offset and noise);
    shares exchanged every step.  Returns times, per-vehicle positions, the controllers and the
    references sampled at each step."""
    rng = np.random.default_rng(seed)
    ctrls = {s: TrajectoryController(s, MISSION, settings) for s in starts}
    state = {s: HorizontalState(n, e, 0.0, 0.0) for s, (n, e) in starts.items()}
    shares: dict[int, TeammateReport] = {}
    dt = 0.1
    ts, pos, accel = [], {s: [] for s in starts}, {s: [] for s in starts}
    for k in range(int(seconds / dt)):
        t = k * dt
        mates = list(shares.values())
        new = {}
        for s, c in ctrls.items():
            own = state[s]
            if noise_std_m:
                dn, de = rng.normal(0.0, noise_std_m, 2)
                own = HorizontalState(own.north_m + dn, own.east_m + de, own.vn_m_s + rng.normal(0, noise_std_m), own.ve_m_s + rng.normal(0, noise_std_m))
            out = c.step(own, mates, t)
            a, r, rad = out.share
            new[s] = TeammateReport(s, a, r, rad, t)
            nxt = out.trajectory.at(t + dt)
            accel[s].append(out.trajectory.at(t))
            state[s] = HorizontalState(nxt.north_m + offset[0], nxt.east_m + offset[1], nxt.vn_m_s, nxt.ve_m_s)
            pos[s].append((state[s].north_m, state[s].east_m))
        shares = new
        ts.append(t + dt)
    return np.array(ts), {s: np.array(p) for s, p in pos.items()}, ctrls, accel


CASE2 = {1: (2.0, 0.0), 2: (1.5 * math.cos(5 * math.pi / 6), 1.5 * math.sin(5 * math.pi / 6)),
         3: (2.5 * math.cos(7 * math.pi / 6), 2.5 * math.sin(7 * math.pi / 6))}


def _errors(ts, pos, after_s):
    late = ts >= after_s
    r_err = max(float(np.max(np.abs(np.hypot(p[late, 0], p[late, 1]) - 2.0))) for p in pos.values())
    rates = []
    for p in pos.values():
        th = np.unwrap(np.arctan2(p[late, 1], p[late, 0]))
        rates.append(np.abs(np.diff(th) / 0.1 - 0.15).max())
    gap_err = 0.0
    for k in np.nonzero(late)[0]:
        ring = ring_gaps([Member(s, math.atan2(p[k, 1], p[k, 0])) for s, p in pos.items()])
        gap_err = max(gap_err, max(abs(g - TWO_PI / len(pos)) for _, g in ring))
    return r_err, max(rates), gap_err


def test_case2_on_the_reference_with_a_perfect_autopilot_meets_the_papers_bounds():
    ts, pos, ctrls, _ = fly_team(CASE2)
    r_err, rate_err, gap_err = _errors(ts, pos, 60.0)
    assert r_err < 0.005 and rate_err < 0.002 and gap_err < 0.01, (r_err, rate_err, gap_err)
    assert all(c.events == {"reference_start": 1} for c in ctrls.values())


def test_a_vehicle_that_keeps_a_fixed_offset_is_brought_onto_the_circle():
    """An autopilot that always sits 0.15 m north-east of its reference (wind it has not caught up
    with): the estimate learns it and the *vehicles* fly the circle, not their references."""
    ts, pos, ctrls, _ = fly_team(CASE2, seconds=150.0, offset=(0.1, 0.1))
    r_err, rate_err, gap_err = _errors(ts, pos, 100.0)
    assert r_err < 0.01 and gap_err < 0.02, (r_err, gap_err)
    for c in ctrls.values():
        assert c.offsets.offset_at(0.0) == pytest.approx((0.1, 0.1), abs=0.01)
    # without the estimate (clamped to 0) the same vehicles fly the offset circle
    no_estimate = ControllerSettings(trajectory=TrajectorySettings(max_offset_m=0.0))
    ts, pos, _, _ = fly_team(CASE2, seconds=150.0, offset=(0.1, 0.1), settings=no_estimate)
    assert _errors(ts, pos, 100.0)[0] > 0.1


def test_estimator_noise_does_not_reach_the_setpoints():
    """1 cm of position noise and 1 cm/s of velocity noise on what the controller reads: the
    reference it sends stays smooth (its commanded accelerations are those of a clean flight within
    a few cm/s^2), unlike an inversion of the noisy state would be."""
    _, _, _, clean = fly_team(CASE2, seconds=60.0)
    _, _, _, noisy = fly_team(CASE2, seconds=60.0, noise_std_m=0.01, seed=3)
    for s in CASE2:
        a_clean = np.array([(x.an_m_s2, x.ae_m_s2) for x in clean[s][300:]])
        a_noisy = np.array([(x.an_m_s2, x.ae_m_s2) for x in noisy[s][300:]])
        jitter = np.sqrt(np.mean(np.sum((a_noisy - a_clean) ** 2, axis=1)))
        assert jitter < 0.01, (s, jitter)  # m/s^2 (measured: 0.002); the centripetal acceleration itself is 0.045


def test_a_vehicle_that_cannot_follow_restarts_its_reference_from_where_it_is():
    c = TrajectoryController(1, MISSION, ControllerSettings())
    out = c.step(HorizontalState(2.0, 0.0, 0.0, 0.0), [], 0.0)
    assert c.events["reference_start"] == 1
    for k in range(1, 30):  # the vehicle stays put while its reference goes round
        out = c.step(HorizontalState(2.0, 0.0, 0.0, 0.0), [], 0.1 * k)
    assert c.events["reference_reset"] == 0  # 0.3 m/s for 3 s is less than reset_error_m away
    out = c.step(HorizontalState(5.0, 3.0, 0.0, 0.0), [], 3.0)  # a pilot moved it 3.6 m
    assert c.events["reference_reset"] == 1
    s = out.trajectory.at(3.0)
    assert (s.north_m, s.east_m) == pytest.approx((5.0, 3.0))
    out = c.step(HorizontalState(5.0, 3.0, 0.0, 0.0), [], 4.0)  # a gap longer than max_gap_s
    assert c.events["reference_restart"] == 1


def test_on_the_target_it_heads_out_with_a_position_setpoint():
    c = TrajectoryController(1, MISSION, ControllerSettings())
    out = c.step(HorizontalState(0.0, 0.0, 0.0, 0.0), [], 0.0)
    assert out.mode == "singular" and out.trajectory is None
    assert math.hypot(out.setpoint_north_m, out.setpoint_east_m) == pytest.approx(2.0)


def test_open_loop_flies_the_ideal_circle_whatever_is_measured_and_never_among_teammates():
    """``open_loop`` (the autopilot's floor): the mission's circle from the vehicle's first angle at the
    mission's rate, radius R_D, no input, whatever the vehicle does after; a teammate heard: the closed loop."""
    s = dataclasses.replace(ControllerSettings(), trajectory=dataclasses.replace(TrajectorySettings(), open_loop=True))
    c = TrajectoryController(1, MISSION, s)
    first = c.step(HorizontalState(0.0, 1.5, 0.0, 0.0), [], 10.0)  # 1.5 m east: angle pi/2, off the circle
    assert first.mode == "open_loop" and first.trajectory is not None
    assert (first.setpoint_north_m, first.setpoint_east_m) == pytest.approx((0.0, 2.0), abs=1e-9)
    later = c.step(HorizontalState(3.0, -1.0, 0.5, 0.5), [], 14.0)  # wherever it is measured now
    want = math.pi / 2 + 0.15 * 4.0
    ref = later.trajectory.at(14.0)
    assert (ref.north_m, ref.east_m) == pytest.approx((2.0 * math.cos(want), 2.0 * math.sin(want)), abs=1e-9)
    assert math.hypot(ref.vn_m_s, ref.ve_m_s) == pytest.approx(0.3) and math.hypot(ref.an_m_s2, ref.ae_m_s2) == pytest.approx(2.0 * 0.15 ** 2)
    mate = TeammateReport(2, math.pi, 0.15, 2.0, 14.0)
    closed = c.step(HorizontalState(3.0, -1.0, 0.5, 0.5), [mate], 14.1)
    assert closed.mode == "mpc" and c.events["open_loop_refused_team"] == 1
    again = c.step(HorizontalState(0.0, 2.0, 0.0, 0.3), [], 14.2)  # alone again: a new ideal circle from here
    assert again.mode == "open_loop" and (again.setpoint_north_m, again.setpoint_east_m) == pytest.approx((0.0, 2.0), abs=1e-9)
