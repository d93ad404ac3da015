"""The cascaded plant (sim_vehicle.cascaded): limits, feed-forward, estimator, seeds, type masks."""

import dataclasses
import math

import numpy as np
import pytest

from companion.control.model import HorizontalState
from companion.link import codec
from companion.link.codec import PositionTarget
from sim_vehicle.autopilot import ArduCopterAutopilot, ArduCopterRules, Px4Autopilot, Target3D, COPTER_GUIDED
from sim_vehicle.cascaded import (
    CascadedPlant,
    CascadedSettings,
    EstimatorNoise,
    HorizontalTarget,
    constrained_sum,
    sqrt_correction,
)
from sim_vehicle.disturbance import Disturbance

NO_NOISE = EstimatorNoise(position_gm_std_m=0.0, position_white_std_m=0.0, velocity_white_std_m_s=0.0, velocity_gm_std_m_s=0.0)
CLEAN = dataclasses.replace(CascadedSettings(), estimator=NO_NOISE)
REST = HorizontalState(0.0, 0.0, 0.0, 0.0)
R_M, RATE_RAD_S = 2.0, 0.15  # the paper's circle


def speed(v) -> float:
    return math.hypot(v[0], v[1])


def fly_step(settings, distance_m, duration_s, dt_s=0.01):
    """A step of ``distance_m`` north from rest; per step: (true state, v_sp, a_sp, true a)."""
    p = CascadedPlant(settings, REST, seed=1)
    out = []
    for _ in range(round(duration_s / dt_s)):
        st = p.step(HorizontalTarget(distance_m, 0.0), dt_s)
        out.append((st, speed(p.last_velocity_setpoint_m_s), speed(p.last_accel_setpoint_m_s2), speed(p.accel_m_s2)))
    return out


def test_a_long_step_is_flown_at_the_speed_and_acceleration_limits_and_no_faster():
    s = dataclasses.replace(CLEAN, max_speed_m_s=2.0, max_accel_m_s2=1.5, position_accel_m_s2=1.0)
    run = fly_step(s, 20.0, 30.0)
    v_sp = [r[1] for r in run]
    a_sp = [r[2] for r in run]
    a_true = [r[3] for r in run]
    v_true = [math.hypot(r[0].vn_m_s, r[0].ve_m_s) for r in run]
    # the setpoints reach their limits and never pass them
    assert max(v_sp) == pytest.approx(2.0, abs=1e-9) and max(a_sp) == pytest.approx(1.5, abs=1e-9)
    # the true acceleration lags a bounded command: bounded by it too (no disturbance here)
    assert max(a_true) <= 1.5 + 1e-9 and max(a_true) > 1.4
    # the airframe's speed overshoots its setpoint a little (inner-loop step response), not more
    assert 1.9 < max(v_true) < 2.0 * 1.1
    # cruise at the limit: 20 m at <= 2 m/s takes >= 10 s
    t_90 = next(k for k, r in enumerate(run) if r[0].north_m >= 18.0) * 0.01
    assert 9.0 < t_90 < 12.0
    final = run[-1][0]
    assert final.north_m == pytest.approx(20.0, abs=0.01) and abs(final.east_m) < 1e-9
    assert math.hypot(final.vn_m_s, final.ve_m_s) < 0.01


def test_a_short_step_is_linear_and_well_inside_the_limits():
    run = fly_step(CLEAN, 1.0, 15.0)
    assert max(r[1] for r in run) < 1.0 + 1e-9  # Kp * 1 m
    assert max(r[2] for r in run) < CLEAN.max_accel_m_s2
    overshoot = max(r[0].north_m for r in run) - 1.0
    assert 0.0 < overshoot < 0.2
    assert run[-1][0].north_m == pytest.approx(1.0, abs=0.005)


def test_sqrt_law_brakes_a_long_step_without_overshoot_where_a_linear_p_overshoots():
    sq = fly_step(dataclasses.replace(CLEAN, position_accel_m_s2=2.5), 20.0, 20.0)
    lin = fly_step(dataclasses.replace(CLEAN, position_accel_m_s2=0.0), 20.0, 20.0)
    assert max(r[0].north_m for r in sq) - 20.0 < 0.1
    assert max(r[0].north_m for r in lin) - 20.0 > 0.5


def test_sqrt_correction_and_constrained_sum():
    e = (3.0, 4.0)  # 5 m away
    assert np.allclose(sqrt_correction(*e, 1.0, 0.0, 0.0), e)  # no limit: linear
    v = sqrt_correction(*e, 1.0, 2.5, 0.0)  # linear up to 2.5 m, then sqrt(2 a (|e| - 1.25))
    assert math.hypot(*v) == pytest.approx(math.sqrt(2 * 2.5 * (5 - 1.25))) and v[1] / v[0] == pytest.approx(4 / 3)
    assert np.allclose(sqrt_correction(0.5, 0.0, 1.0, 2.5, 0.0), [0.5, 0.0])
    assert np.allclose(sqrt_correction(0.5, 0.0, 100.0, 0.0, 0.01), [50.0, 0.0])  # never crosses in one step
    # the position part keeps priority over the feed-forward
    assert np.allclose(constrained_sum(3.0, 0.0, 0.0, 4.0, 10.0), [3.0, 4.0])
    assert np.allclose(constrained_sum(12.0, 0.0, 0.0, 4.0, 10.0), [10.0, 0.0])
    out = constrained_sum(6.0, 0.0, 0.0, 10.0, 10.0)
    assert out[0] == pytest.approx(6.0) and math.hypot(*out) == pytest.approx(10.0)


def fly_circle(settings, mode, duration_s=120.0, judge_s=60.0, seed=0, dt_s=0.01, setpoint_rate_hz=20.0):
    """Open loop: the paper's circle as setpoints at 20 Hz. Over the last judge_s: the true
    position's along-track offset (m, + ahead), radius, and distance from the circle point."""
    p = CascadedPlant(settings, HorizontalState(R_M, 0.0, 0.0, R_M * RATE_RAD_S), seed=seed)
    every = round(1.0 / (setpoint_rate_hz * dt_s))
    along, radius, err = [], [], []
    tgt = None
    for k in range(round(duration_s / dt_s)):
        if k % every == 0:
            th = RATE_RAD_S * k * dt_s
            c, s = math.cos(th), math.sin(th)
            v, a = R_M * RATE_RAD_S, R_M * RATE_RAD_S**2
            full = HorizontalTarget(R_M * c, R_M * s, -v * s, v * c, -a * c, -a * s)
            tgt = {"pos": HorizontalTarget(full.north_m, full.east_m),
                   "posvel": dataclasses.replace(full, an_m_s2=0.0, ae_m_s2=0.0),
                   "posvelacc": full}[mode]
        st = p.step(tgt, dt_s)
        t = (k + 1) * dt_s
        if t > duration_s - judge_s:
            th = RATE_RAD_S * t
            along.append(math.remainder(math.atan2(st.east_m, st.north_m) - th, 2 * math.pi) * R_M)
            radius.append(math.hypot(st.north_m, st.east_m))
            err.append(math.hypot(st.north_m - R_M * math.cos(th), st.east_m - R_M * math.sin(th)))
    return np.array(along), np.array(radius), np.array(err)


def test_the_circle_with_full_feed_forward_is_tracked_far_better_than_position_only():
    # noise-free estimate: what the loop itself does
    along_p, radius_p, err_p = fly_circle(CLEAN, "pos")
    along_a, radius_a, err_a = fly_circle(CLEAN, "posvelacc")
    v = R_M * RATE_RAD_S
    # position only: the vehicle trails its target by about v / Kp_pos (0.30 m), steadily
    assert np.mean(along_p) == pytest.approx(-v / CLEAN.position_p_per_s, abs=0.02)
    assert np.std(along_p) < 0.005
    # position + velocity + acceleration: within a centimetre (the 20 ms latency: v * 0.02 = 6 mm)
    assert np.max(err_a) < 0.01 and abs(np.mean(along_a)) < 0.01
    assert np.max(np.abs(radius_a - R_M)) < 0.005
    assert np.mean(err_a) < np.mean(err_p) / 30


def test_with_the_default_estimator_the_truth_wanders_by_centimetres_like_arducopter_sitl():
    # ArduCopter SITL, the same open-loop circle: |along-track| 2.8 cm mean, 4.2 cm mean error,
    # position only 30-32 cm behind (configs/sim_vehicle.yaml). Several seeds: each run's
    # error is a slowly varying estimator error, so one run says little.
    s = CascadedSettings()
    stats = [fly_circle(s, "posvelacc", seed=seed) for seed in range(4)]
    mean_abs_along = np.mean([np.mean(np.abs(a)) for a, _, _ in stats])
    mean_err = np.mean([np.mean(e) for _, _, e in stats])
    assert 0.01 < mean_abs_along < 0.05
    assert 0.015 < mean_err < 0.06
    assert all(np.max(np.abs(r - R_M)) < 0.15 for _, r, _ in stats)
    along_p, _, _ = fly_circle(s, "pos", seed=0)
    assert 0.27 < -np.mean(along_p) < 0.35


def test_velocity_feed_forward_alone_leaves_the_centripetal_acceleration_to_the_integrator():
    along_v, radius_v, err_v = fly_circle(CLEAN, "posvel")
    _, _, err_p = fly_circle(CLEAN, "pos")
    assert np.mean(err_v) < np.mean(err_p) / 10  # far better than position only ...
    assert np.max(np.abs(radius_v - R_M)) < 0.02  # ... and the integrator holds the radius


def estimator_samples(est: EstimatorNoise, duration_s: float, rate_hz: float = 20.0):
    s = dataclasses.replace(CascadedSettings(), estimator=est, control_rate_hz=rate_hz)
    p = CascadedPlant(s, REST, seed=11)
    dt = 1.0 / rate_hz
    errs = []
    for _ in range(round(duration_s / dt)):
        p.rest(dt)  # on the ground: no motion, the estimator runs
        errs.append(p.estimator_error)
        est_state, st = p.estimate, p.state
        assert est_state.north_m - st.north_m == pytest.approx(errs[-1][0])
    return np.array(errs), dt


def test_estimator_error_has_the_configured_spread_and_correlation_time():
    est = EstimatorNoise(position_gm_std_m=0.03, position_gm_tau_s=2.0, position_white_std_m=0.0,
                         velocity_white_std_m_s=0.015, velocity_gm_std_m_s=0.0)
    e, dt = estimator_samples(est, 2000.0)
    for axis in (0, 1):
        x = e[:, axis]
        assert np.std(x) == pytest.approx(0.03, rel=0.15)
        lag = round(2.0 / dt)  # one correlation time: autocorrelation 1/e
        rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
        assert rho == pytest.approx(math.exp(-1.0), abs=0.1)
        v = e[:, 2 + axis]  # white velocity noise: the spread, and no memory
        assert np.std(v) == pytest.approx(0.015, rel=0.05)
        assert abs(np.corrcoef(v[:-1], v[1:])[0, 1]) < 0.05
    assert abs(np.corrcoef(e[:, 0], e[:, 1])[0, 1]) < 0.15  # axes independent


def test_white_position_noise_adds_to_the_gauss_markov_part_and_the_velocity_bias_is_slow():
    est = EstimatorNoise(position_gm_std_m=0.02, position_gm_tau_s=1.0, position_white_std_m=0.01,
                         velocity_white_std_m_s=0.0, velocity_gm_std_m_s=0.02, velocity_gm_tau_s=5.0)
    e, dt = estimator_samples(est, 2000.0)
    assert np.std(e[:, 0]) == pytest.approx(math.hypot(0.02, 0.01), rel=0.15)
    # the white part shows in one-sample differences: var(diff) ~ 2 white^2 + small GM increment
    assert np.std(np.diff(e[:, 0])) == pytest.approx(math.sqrt(2 * 0.01**2 + 2 * 0.02**2 * (1 - math.exp(-dt))), rel=0.1)
    assert np.std(e[:, 2]) == pytest.approx(0.02, rel=0.25)
    lag = round(5.0 / dt)
    assert np.corrcoef(e[:-lag, 2], e[lag:, 2])[0, 1] == pytest.approx(math.exp(-1.0), abs=0.15)


def run_noisy(seed):
    s = CascadedSettings()
    p = CascadedPlant(s, HorizontalState(0.5, -0.5, 0.0, 0.0), Disturbance(gust_std_m_s2=0.1, noise_std_m_s2=0.05), seed=seed)
    return [(p.step(HorizontalTarget(1.0, 1.0, 0.1, 0.0, 0.01, 0.0), 0.01), p.estimate) for _ in range(300)]


def test_reproducible_from_the_seed():
    assert run_noisy(3) == run_noisy(3)
    assert run_noisy(3) != run_noisy(4)


def test_the_estimator_noise_does_not_depend_on_the_disturbance():
    est = []
    for dist in (Disturbance(), Disturbance(gust_std_m_s2=0.3, noise_std_m_s2=0.1)):
        p = CascadedPlant(CascadedSettings(), REST, dist, seed=5)
        for _ in range(50):
            p.step(HorizontalTarget(0.0, 0.0), 0.01)
        est.append(p.estimator_error)
    assert est[0] == est[1]


def test_any_dt_runs_whole_control_periods_and_latency_delays_a_setpoint():
    a = CascadedPlant(CLEAN, REST)
    b = CascadedPlant(CLEAN, REST)
    a.step(HorizontalTarget(1.0, 0.0), 0.1)
    for _ in range(10):
        b.step(HorizontalTarget(1.0, 0.0), 0.01)
    assert a.state == b.state and a.t_s == pytest.approx(0.1)
    # the first target after rest acts at once; a changed one only setpoint_latency_s later
    s = dataclasses.replace(CLEAN, setpoint_latency_s=0.05)
    p = CascadedPlant(s, REST)
    p.step(HorizontalTarget(0.0, 0.0), 0.01)
    for _ in range(4):  # 0.04 s < 0.05 s: the old target still holds the vehicle
        p.step(HorizontalTarget(5.0, 0.0), 0.01)
        assert speed(p.last_velocity_setpoint_m_s) == 0.0
    p.step(HorizontalTarget(5.0, 0.0), 0.01)
    p.step(HorizontalTarget(5.0, 0.0), 0.01)
    assert p.last_velocity_setpoint_m_s[0] > 1.0


def test_extrapolation_moves_a_target_on_between_setpoints_hold_does_not():
    tgt = HorizontalTarget(0.0, 0.0, 1.0, 0.0, 0.0, 0.0)  # at the origin, moving north at 1 m/s
    ends = {}
    for extrapolate in (True, False):
        p = CascadedPlant(dataclasses.replace(CLEAN, extrapolate_target=extrapolate, setpoint_latency_s=0.0),
                          HorizontalState(0.0, 0.0, 1.0, 0.0))
        for _ in range(250):  # the same target for 2.5 s (within the 3 s feed-forward timeout)
            p.step(tgt, 0.01)
        ends[extrapolate] = p.state
    assert ends[True].north_m == pytest.approx(2.5, abs=0.05) and ends[True].vn_m_s == pytest.approx(1.0, abs=0.02)
    # held: the position loop pulls back against the feed-forward until Kp * offset = v_ff (1 m)
    assert ends[False].north_m == pytest.approx(1.0 / CLEAN.position_p_per_s, abs=0.15) and abs(ends[False].vn_m_s) < 0.1


def test_a_stale_target_loses_its_feed_forward_and_the_vehicle_stops():
    # a companion that died after a pos+vel+acc target: ArduCopter's GUID_TIMEOUT (3 s) zeroes
    # the velocity and acceleration; the target stops where the extrapolation got to
    tgt = HorizontalTarget(0.0, 0.0, 1.0, 0.0, 0.2, 0.0)
    p = CascadedPlant(dataclasses.replace(CLEAN, setpoint_latency_s=0.0), HorizontalState(0.0, 0.0, 1.0, 0.0))
    for _ in range(1500):  # 15 s of the same target
        p.step(tgt, 0.01)
    stop_m = 1.0 * 3.0 + 0.5 * 0.2 * 3.0**2  # 3.9 m
    assert p.state.north_m == pytest.approx(stop_m, abs=0.02) and speed((p.state.vn_m_s, p.state.ve_m_s)) < 0.01
    never = CascadedPlant(dataclasses.replace(CLEAN, setpoint_latency_s=0.0, feedforward_timeout_s=0.0), HorizontalState(0.0, 0.0, 1.0, 0.0))
    for _ in range(1500):
        never.step(tgt, 0.01)
    assert never.state.north_m > 30.0  # without the timeout it would fly on, accelerating


def test_non_finite_target_is_refused():
    p = CascadedPlant(CLEAN, REST)
    with pytest.raises(ValueError):
        p.step(HorizontalTarget(0.0, 0.0, 0.0, 0.0, float("nan"), 0.0), 0.01)
    assert p.state == REST


# -- type masks, as the personalities read them ------------------------------

def sp(mask, vn=0.3, an=0.05):
    # the ignored fields carry values on purpose: they must not leak into the target
    return PositionTarget(1, 1, 0, codec.MAV_FRAME_LOCAL_NED, mask, 1.0, 2.0, -2.0, vn, -0.1, 0.0, an, 0.02, 0.0)


MASKS = {
    "position": (codec.TYPE_MASK_POSITION, Target3D(1.0, 2.0, -2.0)),
    "position+velocity": (codec.TYPE_MASK_POSITION_VELOCITY, Target3D(1.0, 2.0, -2.0, 0.3, -0.1)),
    "position+velocity+acceleration": (codec.TYPE_MASK_POSITION_VELOCITY_ACCEL, Target3D(1.0, 2.0, -2.0, 0.3, -0.1, 0.05, 0.02)),
    "the same, yaw used": (codec.TYPE_MASK_POSITION_VELOCITY_ACCEL & ~codec.IGNORE_YAW, Target3D(1.0, 2.0, -2.0, 0.3, -0.1, 0.05, 0.02)),
}
UNSUPPORTED = {
    "velocity only": codec.TYPE_MASK_POSITION_VELOCITY | codec.IGNORE_X | codec.IGNORE_Y | codec.IGNORE_Z,
    "acceleration only": 0x0C3F,
    "position+acceleration, no velocity": codec.IGNORE_VELOCITY | codec.IGNORE_YAW | codec.IGNORE_YAW_RATE,
    "acceleration z ignored only": codec.TYPE_MASK_POSITION_VELOCITY_ACCEL | codec.IGNORE_AZ,
}


def airborne_guided_copter():
    ap = ArduCopterAutopilot(ArduCopterRules(ekf_settle_s=0.0, arm_ready_s=0.0))
    here = Target3D(0.0, 0.0, -2.0)
    ap.request_mode(0.0, 1, COPTER_GUIDED, 0, here)  # entered in the air: takes targets at once
    ap.arm(0.0, True, True, landed=False)
    assert ap.airborne_guided
    return ap


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
@pytest.mark.parametrize("name", list(MASKS))
def test_supported_masks_set_exactly_the_fields_they_use(kind, name):
    ap = Px4Autopilot() if kind == "px4" else airborne_guided_copter()
    mask, want = MASKS[name]
    assert ap.on_setpoint(1.0, sp(mask))
    assert ap.offboard_target == want
    assert ap.events["setpoint_unsupported_mask"] == 0


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
@pytest.mark.parametrize("name", list(UNSUPPORTED))
def test_other_masks_are_counted_and_ignored(kind, name):
    ap = Px4Autopilot() if kind == "px4" else airborne_guided_copter()
    before = ap.offboard_target
    assert not ap.on_setpoint(1.0, sp(UNSUPPORTED[name]))
    assert ap.offboard_target == before and ap.events["setpoint_unsupported_mask"] == 1


def test_force_bit_arducopter_reads_position_only_and_refuses_it_with_acceleration():
    ap = airborne_guided_copter()
    assert ap.on_setpoint(1.0, sp(codec.TYPE_MASK_POSITION | codec.FORCE_SETPOINT))  # 0x0FF8: ArduCopter's usual
    assert ap.offboard_target == Target3D(1.0, 2.0, -2.0)
    # force + acceleration: "Force inputs are not supported"; GUIDED re-initialises and stops here
    here = Target3D(0.7, 1.9, -2.0)
    assert not ap.on_setpoint(1.1, sp(codec.TYPE_MASK_POSITION_VELOCITY_ACCEL | codec.FORCE_SETPOINT), here)
    assert ap.offboard_target == here and ap.events["setpoint_force_refused"] == 1
    # PX4 takes no force bit at all (counted as an unsupported mask)
    px4 = Px4Autopilot()
    assert not px4.on_setpoint(1.0, sp(codec.TYPE_MASK_POSITION_VELOCITY_ACCEL | codec.FORCE_SETPOINT))
    assert px4.events["setpoint_unsupported_mask"] == 1


def test_the_qball_plant_ignores_acceleration_feed_forward_the_cascaded_plant_flies_it():
    from companion.config import load_model
    from sim_vehicle.dynamics import EmulatedVehicle
    from tests.conftest import CONFIGS

    model = load_model(CONFIGS / "qball.yaml")
    ends = {}
    for plant in ("qball", "cascaded"):
        for accel in (0.0, 0.5):
            v = EmulatedVehicle(model, HorizontalState(0.0, 0.0, 0.0, 0.0), plant=plant, cascaded=CLEAN)
            v.down_m = -2.0  # airborne
            for _ in range(100):
                v.step(0.01, (0.0, 0.0, -2.0, 0.0, 0.0, accel, 0.0))
            ends[plant, accel] = v.state
    assert ends["qball", 0.0] == ends["qball", 0.5]
    assert ends["cascaded", 0.5].north_m > ends["cascaded", 0.0].north_m + 0.05
    assert ends["cascaded", 0.0] == HorizontalState(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        EmulatedVehicle(model, REST, plant="rigid")


def test_on_the_wire_the_companion_gets_the_estimate_and_the_gcs_the_truth():
    from companion.config import load_model
    from companion.link.codec import Codec, LocalPosition
    from sim_vehicle.server import Endpoints, SimVehicleServer, SimVehicleSettings
    from tests.conftest import CONFIGS

    model = load_model(CONFIGS / "qball.yaml")
    for plant in ("qball", "cascaded"):
        srv = SimVehicleServer(3, model, HorizontalState(1.0, -1.0, 0.0, 0.0), Endpoints(("127.0.0.1", 1), ("127.0.0.1", 2)),
                               SimVehicleSettings(plant=plant), seed=2)
        for _ in range(50):
            srv.step(0.01)
        rx = Codec(255, 190)
        got = {link: next(m for m in rx.decode(srv._position_bytes(srv.codecs[link], link)) if isinstance(m, LocalPosition))
               for link in ("offboard", "gcs")}
        truth, est = srv.vehicle.state, srv.vehicle.estimate
        assert (got["gcs"].north_m, got["gcs"].east_m) == pytest.approx((truth.north_m, truth.east_m), abs=1e-6)
        assert (got["offboard"].north_m, got["offboard"].east_m) == pytest.approx((est.north_m, est.east_m), abs=1e-6)
        assert got["offboard"].down_m == got["gcs"].down_m
        off = math.hypot(got["offboard"].north_m - got["gcs"].north_m, got["offboard"].east_m - got["gcs"].east_m)
        if plant == "qball":
            assert off == 0.0
        else:
            assert 1e-4 < off < 0.2


def test_the_server_drops_a_non_finite_acceleration_only_where_the_mask_uses_it():
    from companion.config import load_model
    from sim_vehicle.server import Endpoints, SimVehicleServer, SimVehicleSettings
    from tests.conftest import CONFIGS

    srv = SimVehicleServer(1, load_model(CONFIGS / "qball.yaml"), REST, Endpoints(("127.0.0.1", 1), None),
                           SimVehicleSettings(plant="cascaded"))
    nan = float("nan")
    used = PositionTarget(1, 1, 0, codec.MAV_FRAME_LOCAL_NED, codec.TYPE_MASK_POSITION_VELOCITY_ACCEL, 0, 0, -2, 0, 0, 0, nan, 0, 0)
    ignored = dataclasses.replace(used, type_mask=codec.TYPE_MASK_POSITION_VELOCITY)
    srv._on_setpoint(used)
    assert srv.stats["setpoint_non_finite"] == 1 and srv.autopilot.events["setpoints"] == 0
    srv._on_setpoint(ignored)
    assert srv.stats["setpoint_non_finite"] == 1 and srv.autopilot.events["setpoints"] == 1
    assert srv.autopilot.offboard_target == Target3D(0.0, 0.0, -2.0)
