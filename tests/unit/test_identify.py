import numpy as np
import pytest

from companion.config import load_model
from companion.control.identify import DELAY_MATTERS_FIT_POINTS, IdentificationError, delayed, fit_axis, simulate_axis
from companion.control.model import AxisModel, HorizontalState, VehicleModel
from companion.stepdata import AxisRecord, read_csv, read_tlog, write_csv
from sim_vehicle.dynamics import Disturbance, Plant
from tests.conftest import CONFIGS, run_companion

TRUE = VehicleModel(AxisModel(1.23, 1.23, 1.23), AxisModel(1.30, 1.20, 1.20))


def step_test(model, seed, dt=0.02, duration=15.0, irregular=False, meas_noise_m=0.01):
    """Fly a 1 m step on each axis of the emulated plant, with process and measurement noise."""
    rng = np.random.default_rng(seed)
    out = {}
    for axis in ("north", "east"):
        p = Plant(model, HorizontalState(0, 0, 0, 0), Disturbance(noise_std_m_s2=0.05), seed=seed)
        ts, sps, xs = [], [], []
        t = 0.0
        while t < duration:
            sp = 1.0 if t >= 1.0 else 0.0
            st = p.state
            ts.append(t)
            sps.append(sp)
            xs.append((st.north_m if axis == "north" else st.east_m) + rng.normal(0, meas_noise_m))
            h = dt * rng.uniform(0.7, 1.3) if irregular else dt
            p.step(sp if axis == "north" else 0.0, sp if axis == "east" else 0.0, h)
            t += h
        out[axis] = AxisRecord(np.array(ts), np.array(sps), np.array(xs))
    return out


def rel_err(got: AxisModel, want: AxisModel) -> float:
    return max(
        abs(got.a1_per_s / want.a1_per_s - 1),
        abs(got.a0_per_s2 / want.a0_per_s2 - 1),
        abs(got.b_per_s2 / want.b_per_s2 - 1),
    )


@pytest.mark.parametrize("seed", range(5))
def test_recovers_parameters_within_5_percent_from_noisy_steps(seed):
    data = step_test(TRUE, seed)
    for axis in ("north", "east"):
        rec = data[axis]
        fit = fit_axis(rec.t_s, rec.setpoint_m, rec.position_m)
        assert rel_err(fit.model, TRUE.axis(axis)) < 0.05, (axis, fit)
        assert fit.fit_percent > 90


def test_irregular_sampling_is_resampled():
    data = step_test(TRUE, 11, irregular=True)
    fit = fit_axis(data["north"].t_s, data["north"].setpoint_m, data["north"].position_m)
    assert rel_err(fit.model, TRUE.north) < 0.05


def test_clean_data_is_fitted_exactly():
    # no noise at all, a static gain != 1 and an overdamped axis
    model = VehicleModel(AxisModel(2.0, 3.0, 2.5), AxisModel(1.6, 0.5, 0.5))
    fits = {}
    for axis in ("north", "east"):
        p = Plant(model, HorizontalState(0, 0, 0, 0))
        t = np.arange(0, 20, 0.05)
        sp = np.where(t >= 1.0, 1.0, 0.0)
        x = []
        for k, tk in enumerate(t):
            x.append(p.state.north_m if axis == "north" else p.state.east_m)
            p.step(sp[k] if axis == "north" else 0.0, sp[k] if axis == "east" else 0.0, 0.05)
        fits[axis] = fit_axis(t, sp, np.array(x))
    assert rel_err(fits["north"].model, model.north) < 1e-6
    assert rel_err(fits["east"].model, model.east) < 1e-6


def test_no_excitation_is_a_clear_error():
    t = np.arange(0, 5, 0.02)
    with pytest.raises(IdentificationError, match="nothing to identify"):
        fit_axis(t, np.zeros_like(t), np.zeros_like(t))
    with pytest.raises(IdentificationError, match="at least 20"):
        fit_axis(t[:5], t[:5], t[:5])


def run_cli(*args):
    return run_companion(*args)  # in process (tests/conftest.py)


def test_identify_cli_writes_a_model_the_configs_accept(tmp_path):
    csv_path, out = tmp_path / "step.csv", tmp_path / "model.yaml"
    write_csv(csv_path, step_test(TRUE, 3))
    r = run_cli("identify", str(csv_path), "--output", str(out))
    assert r.returncode == 0, r.stderr
    m = load_model(out)
    assert rel_err(m.north, TRUE.north) < 0.05 and rel_err(m.east, TRUE.east) < 0.05
    assert "fit" in r.stderr and "north" in r.stderr
    header = [line for line in out.read_text().splitlines() if line.startswith("#")]
    for axis in ("north", "east"):  # the delay per axis, in the file and on stderr
        assert any(line.startswith(f"# {axis}: a1 ") for line in header), header
        assert f"{axis}: loop delay " in r.stderr
    assert sum("loop delay" in line and "negligible" in line for line in header) == 2, header  # the emulator has none


def test_identify_one_axis_needs_a_base(tmp_path):
    csv_path = tmp_path / "north.csv"
    write_csv(csv_path, {"north": step_test(TRUE, 4)["north"]})
    r = run_cli("identify", str(csv_path))
    assert r.returncode == 2
    assert "no samples for axis 'east'" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("identify", str(csv_path), "--base", str(CONFIGS / "qball.yaml"), "-o", str(tmp_path / "m.yaml"))
    assert r.returncode == 0, r.stderr
    m = load_model(tmp_path / "m.yaml")
    assert m.east == load_model(CONFIGS / "qball.yaml").east


@pytest.mark.parametrize(
    "body,expect",
    [
        ("t,axis,sp,x\n", "line 1: expected header"),
        ("t_s,axis,setpoint_m,position_m\n0,up,0,0\n", "line 2: axis"),
        ("t_s,axis,setpoint_m,position_m\n0,north,zero,0\n", "line 2: expected numbers"),
        ("t_s,axis,setpoint_m,position_m\n0,north,nan,0\n", "line 2: non-finite"),
        ("t_s,axis,setpoint_m,position_m\n0,north,0\n", "line 2: expected 4 fields"),
    ],
)
def test_bad_csv_names_file_and_line(tmp_path, body, expect):
    p = tmp_path / "bad.csv"
    p.write_text(body)
    r = run_cli("identify", str(p))
    assert r.returncode == 2
    assert str(p) in r.stderr and expect in r.stderr
    assert "Traceback" not in r.stderr


def test_csv_round_trip(tmp_path):
    data = step_test(TRUE, 5, duration=2.0)
    write_csv(tmp_path / "d.csv", data)
    back = read_csv(tmp_path / "d.csv")
    assert np.allclose(back["east"].position_m, data["east"].position_m, atol=1e-6)


# -- the loop's delay ---------------------------------------------------------------


def delayed_step_test(model: AxisModel, seed: int, delay_s: float, dt=0.02, physics_s=0.005, duration=15.0,
                      meas_noise_m=0.01, process_noise=0.05):
    """A 1 m step at t = 1 s that reaches the plant ``delay_s`` late (physics finer than the samples)."""
    rng = np.random.default_rng(seed)
    p = Plant(VehicleModel(model, model), HorizontalState(0, 0, 0, 0), Disturbance(noise_std_m_s2=process_noise), seed=seed)
    sub = int(round(dt / physics_s))
    t = np.arange(int(round(duration / dt))) * dt
    sp = np.where(t >= 1.0 - 1e-9, 1.0, 0.0)
    x = []
    for tk in t:
        x.append(p.state.north_m + rng.normal(0, meas_noise_m) if meas_noise_m else p.state.north_m)
        for j in range(sub):
            u = 1.0 if tk + j * physics_s - delay_s >= 1.0 - 1e-9 else 0.0
            p.step(u, 0.0, physics_s)
    return t, sp, np.array(x)


@pytest.mark.parametrize("delay_s", [0.1, 0.24, 0.3])
@pytest.mark.parametrize("seed", range(3))
def test_recovers_a_delay_within_one_sample_and_the_model_within_5_percent(delay_s, seed):
    fit = fit_axis(*delayed_step_test(TRUE.north, seed, delay_s))
    assert abs(fit.delay.delay_s - delay_s) <= fit.dt_s + 1e-9, fit.delay
    assert rel_err(fit.delay.model, TRUE.north) < 0.05, fit.delay
    assert fit.delay.fit_percent > fit.fit_percent
    assert not fit.delay.at_limit
    # the delay-free fit absorbs the delay in slower poles (what the controller gets)
    assert fit.model.a0_per_s2 < fit.delay.model.a0_per_s2


@pytest.mark.parametrize("seed", range(3))
def test_no_delay_gives_a_delay_of_at_most_one_sample_that_does_not_matter(seed):
    fit = fit_axis(*delayed_step_test(TRUE.north, seed, 0.0))
    assert fit.delay.delay_samples <= 1, fit.delay
    assert 0.0 <= fit.delay_gain_points < 0.1 and not fit.delay_matters
    assert rel_err(fit.model, TRUE.north) < 0.05


def test_a_long_delay_matters_a_short_one_does_not():
    long_fit = fit_axis(*delayed_step_test(TRUE.north, 7, 0.3))
    short_fit = fit_axis(*delayed_step_test(TRUE.north, 7, 0.04))
    assert long_fit.delay_gain_points > DELAY_MATTERS_FIT_POINTS and long_fit.delay_matters
    assert short_fit.delay_gain_points < DELAY_MATTERS_FIT_POINTS and not short_fit.delay_matters


def test_clean_data_with_a_delay_on_the_grid_is_fitted_exactly():
    model = AxisModel(2.0, 3.0, 2.5)
    t = np.arange(0, 12, 0.05)
    sp = np.where(t >= 1.0, 1.0, 0.0)
    x = simulate_axis(model, 0.05, sp, 0.0, 0.0, delay_samples=3)
    fit = fit_axis(t, sp, x)
    assert fit.delay.delay_samples == 3 and fit.delay.delay_s == pytest.approx(0.15)
    assert rel_err(fit.delay.model, model) < 1e-6
    assert fit.delay.fit_percent > 99.999 and fit.delay_gain_points > 0


def test_a_delay_beyond_the_range_is_flagged_and_zero_range_tries_none():
    model = AxisModel(2.0, 3.0, 2.5)
    t = np.arange(0, 12, 0.05)
    sp = np.where(t >= 1.0, 1.0, 0.0)
    x = simulate_axis(model, 0.05, sp, 0.0, 0.0, delay_samples=14)  # 0.7 s
    assert fit_axis(t, sp, x).delay.at_limit  # 0.5 s, the longest tried
    none = fit_axis(t, sp, x, max_delay_s=0.0)
    assert none.delay.delay_samples == 0 and none.delay.model == none.model and none.delay_gain_points == 0.0
    with pytest.raises(IdentificationError, match="max_delay_s"):
        fit_axis(t, sp, x, max_delay_s=float("nan"))


@pytest.mark.parametrize("delay", [0, 1, 5])
def test_simulate_axis_is_the_zoh_recursion(delay):
    """The transfer-function form (lfilter) against the state recursion it replaces."""
    rng = np.random.default_rng(delay)
    for _ in range(5):
        model = AxisModel(*rng.uniform(0.2, 5.0, 3))
        u = rng.normal(0, 1, 300)
        x0, v0 = rng.normal(0, 2, 2)
        d = model.discretize(0.02)
        s, want = np.array([x0, v0]), []
        ud = delayed(u, delay)
        for k in range(u.size):
            want.append(s[0])
            s = d.ad @ s + d.bd * ud[k]
        assert np.allclose(simulate_axis(model, 0.02, u, x0, v0, delay), want, atol=1e-9)
    assert np.array_equal(delayed(np.array([1.0, 2.0, 3.0]), 2), [1.0, 1.0, 1.0])


# -- one tlog holding both steps (steptest --axis both) ---------------------------------


def write_both_axes_tlog(path, model: VehicleModel, sysid=4, before_s=5.0, after_s=10.0, dt=0.02):
    """What `companion steptest --axis both` records: setpoints sent (stamped with the vehicle time of
    the position they answer) and positions received, north stepped, then east."""
    from companion.link.codec import Codec
    from companion.link.transport import TlogWriter

    vehicle, daemon = Codec(sysid, 1), Codec(sysid, 191)
    tlog = TlogWriter(path)
    p = Plant(model, HorizontalState(0.5, -0.3, 0, 0))
    sp = (0.5, -0.3)
    t_north, t_east = 2.0 + before_s, 2.0 + before_s + after_s
    k = 0
    while (t := 2.0 + k * dt) < t_east + after_s:
        ms = int(round(t * 1000))
        st = p.state
        tlog.write(vehicle.local_position(ms, st.north_m, st.east_m, -2.0, st.vn_m_s, st.ve_m_s, 0.0))
        if abs(t - t_north) < dt / 2:
            sp = (sp[0] + 1.0, sp[1])
        if abs(t - t_east) < dt / 2:
            sp = (sp[0], sp[1] + 1.0)
        tlog.write(daemon.position_target(ms, sysid, 1, sp[0], sp[1], -2.0))
        p.step(sp[0], sp[1], dt)
        k += 1
    tlog.close()
    return t_north, t_east


def test_one_tlog_with_both_steps_gives_each_axis_its_own_step(tmp_path):
    path = tmp_path / "both.tlog"
    model = VehicleModel(AxisModel(1.6, 2.2, 2.0), AxisModel(0.9, 0.8, 0.8))
    t_north, t_east = write_both_axes_tlog(path, model)
    rec = read_tlog(path)
    assert set(rec) == {"north", "east"}
    n, e = rec["north"], rec["east"]
    # north: the steady hold before its step, up to (not into) the east step
    assert n.t_s[0] == pytest.approx(t_north - 3.0, abs=0.021) and n.t_s[-1] < t_east
    assert np.ptp(n.setpoint_m) == pytest.approx(1.0)
    # east: from 3 s before its step (north already settled there) to the end
    assert e.t_s[0] == pytest.approx(t_east - 3.0, abs=0.021) and e.t_s[-1] > t_east + 9.0
    assert np.ptp(e.setpoint_m) == pytest.approx(1.0)
    for axis, r in rec.items():
        fit = fit_axis(r.t_s, r.setpoint_m, r.position_m)
        assert rel_err(fit.model, model.axis(axis)) < 1e-6, (axis, fit)
        assert fit.delay.delay_samples == 0


def test_identify_cli_fits_both_axes_from_one_tlog(tmp_path):
    path, out = tmp_path / "both.tlog", tmp_path / "model.yaml"
    model = VehicleModel(AxisModel(1.6, 2.2, 2.0), AxisModel(0.9, 0.8, 0.8))
    write_both_axes_tlog(path, model)
    r = run_cli("identify", str(path), "-o", str(out))
    assert r.returncode == 0, r.stderr
    got = load_model(out)
    assert rel_err(got.north, model.north) < 1e-4 and rel_err(got.east, model.east) < 1e-4
    # the same axis twice (the file given twice) is a usage error naming the file
    r = run_cli("identify", str(path), str(path))
    assert r.returncode == 2 and f"{path}: axis 'north' is also in an earlier file" in r.stderr


def test_a_glitch_in_the_sample_clock_does_not_move_the_step():
    """Samples 1 ms late from some point on (the emulator and the autopilots both do it): the grid
    anchored at the first sample is then off the samples by 19 ms, and the step must go to the
    grid point nearest to it, not to the next one (which read as a vehicle answering early)."""
    model = AxisModel(0.9, 0.8, 0.8)
    p = Plant(VehicleModel(model, model), HorizontalState(0, 0, 0, 0))
    t_ms = [20 * k for k in range(50)] + [20 * k + 1 for k in range(50, 800)]  # 1 ms late from 1 s on
    step_ms = t_ms[150]  # the setpoint changes at a sample, stamped with its time (as the daemon does)
    ts, sps, xs, now = [], [], [], 0
    for tk in t_ms:
        while now < tk:
            p.step(0.0, 1.0 if now >= step_ms else 0.0, 0.001)
            now += 1
        ts.append(tk / 1000)
        sps.append(1.0 if tk >= step_ms else 0.0)
        xs.append(p.state.east_m)
    fit = fit_axis(np.array(ts), np.array(sps), np.array(xs))
    assert rel_err(fit.model, model) < 0.005, fit.model


def test_alternating_sample_stamps_give_the_true_period():
    """PX4 stamps its 50 Hz LOCAL_POSITION_NED 16, 24, 16, 24... ms apart: the period is 20 ms
    (the median of single intervals was 16 or 24 ms, by one sample's majority)."""
    model = AxisModel(1.8, 3.0, 3.0)
    t_ms = np.cumsum([0] + [16 if k % 2 else 24 for k in range(899)])
    p = Plant(VehicleModel(model, model), HorizontalState(0, 0, 0, 0))
    xs, sps, now = [], [], 0
    for tk in t_ms:
        while now < tk:
            p.step(1.0 if now >= t_ms[150] else 0.0, 0.0, 0.001)
            now += 1
        xs.append(p.state.north_m)
        sps.append(1.0 if tk >= t_ms[150] else 0.0)
    for n in (899, 900):  # either majority
        fit = fit_axis(t_ms[:n] / 1000, np.array(sps[:n]), np.array(xs[:n]))
        assert fit.dt_s == pytest.approx(0.020, abs=1e-4)
        assert rel_err(fit.model, model) < 0.01, fit.model


@pytest.mark.parametrize("flag,value", [("--after-s", "0"), ("--before-s", "-1"), ("--after-s", "nan")])
def test_steptest_usage_errors_exit_2_naming_the_flag(tmp_path, flag, value):
    r = run_cli("steptest", "--sysid", "1", "--tlog", str(tmp_path / "s.tlog"), flag, value)
    assert r.returncode == 2 and f"companion: {flag}: expected a number of seconds" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "s.tlog").exists()
