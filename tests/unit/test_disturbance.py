"""The input-disturbance estimate (companion.control.disturbance) and its use by the controller."""

import dataclasses
import math

import numpy as np
import pytest

from companion.control.controller import ControllerSettings, EncirclementController, Mission
from companion.control.disturbance import MAX_INPUT_DELAY_S, DisturbanceObserver
from companion.control.model import AxisModel, HorizontalState, VehicleModel
from companion.control.mpc import MpcSolution
from companion.control.polar import PolarState
from companion.control.settings import DisturbanceObserverSettings

SETTINGS = DisturbanceObserverSettings(enabled=True, time_constant_s=0.5, max_m_s2=0.5, max_gap_s=0.5)
MODEL = VehicleModel(AxisModel(1.23, 1.23, 1.23), AxisModel(1.3, 1.2, 1.2))


class PolarChannels:
    """rdot' = u1 + d_r, thdot' = u2 + d_t / r: the MPC's input channels with a constant disturbance.

    The radius is held at 2 m (the channels are what is tested, not the
    geometry), so the tangential disturbance is a constant thddot.
    """

    def __init__(self, d_radial_m_s2: float, d_tangential_m_s2: float) -> None:
        self.d_r, self.d_t = d_radial_m_s2, d_tangential_m_s2
        self.r, self.th, self.rdot, self.thdot = 2.0, 0.0, 0.0, 0.15

    @property
    def polar(self) -> PolarState:
        return PolarState(self.r, self.th, self.rdot, self.thdot)

    def step(self, u1: float, u2: float, dt_s: float) -> None:
        a_th = u2 + self.d_t / self.r
        self.th += self.thdot * dt_s + 0.5 * a_th * dt_s**2
        self.rdot += (u1 + self.d_r) * dt_s
        self.thdot += a_th * dt_s


def fly(obs: DisturbanceObserver, plant: PolarChannels, dts, u=(0.1, -0.05)):
    """Observe/apply per step over the intervals ``dts``; the inputs vary so they must be accounted for."""
    history = []
    for k, dt in enumerate(dts):
        u1, u2 = u[0] * math.cos(0.3 * k), u[1] * math.sin(0.2 * k)
        obs.applied(plant.polar, u1, u2)
        plant.step(u1, u2, dt)
        assert obs.observe(plant.polar, dt) is None
        history.append((obs.radial_m_s2, obs.tangential_m_s2))
    return np.array(history)


@pytest.mark.parametrize("d", [(0.15, -0.1), (-0.3, 0.2), (0.0, 0.0)])
def test_estimate_converges_to_a_constant_disturbance(d):
    obs, plant = DisturbanceObserver(SETTINGS), PolarChannels(*d)
    hist = fly(obs, plant, [0.1] * 100)  # 10 s = 20 time constants
    assert hist[-1] == pytest.approx(d, abs=1e-9)
    d1, d2 = obs.input_disturbance(plant.r)
    assert (d1, d2 * plant.r) == pytest.approx(d, abs=1e-9)


def test_the_estimate_is_a_first_order_lag_in_real_time_whatever_the_step():
    """After t seconds the estimate is d * (1 - exp(-t / tau)), for any (irregular) step lengths."""
    d = (0.2, 0.1)
    rng = np.random.default_rng(3)
    dts = rng.uniform(0.02, 0.3, size=40)  # a daemon skipping ticks, or running fast
    hist = fly(DisturbanceObserver(SETTINGS), PolarChannels(*d), dts)
    expect = 1.0 - np.exp(-np.cumsum(dts) / SETTINGS.time_constant_s)
    assert hist[:, 0] == pytest.approx(d[0] * expect, abs=1e-9)
    assert hist[:, 1] == pytest.approx(d[1] * expect, abs=1e-9)


def test_the_estimate_is_clamped():
    obs = DisturbanceObserver(SETTINGS)
    hist = fly(obs, PolarChannels(5.0, -50.0), [0.1] * 100)
    assert np.all(np.abs(hist) <= SETTINGS.max_m_s2)
    assert hist[-1] == pytest.approx((0.5, -0.5))
    # an infinite or absurd measurement moves it at most to the clamp
    obs = DisturbanceObserver(SETTINGS)
    obs.applied(PolarState(2.0, 0.0, 0.0, 0.15), 0.0, 0.0)
    obs.observe(PolarState(2.0, 0.0, math.inf, 0.15), 0.1)
    assert obs.radial_m_s2 <= SETTINGS.max_m_s2 and obs.tangential_m_s2 == 0.0


def test_nan_measurement_restarts_instead_of_poisoning():
    obs = DisturbanceObserver(SETTINGS)
    fly(obs, PolarChannels(0.2, 0.1), [0.1] * 20)
    obs.applied(PolarState(2.0, 0.0, 0.0, 0.15), 0.0, 0.0)
    assert obs.observe(PolarState(2.0, 0.0, math.nan, 0.15), 0.1) == "non_finite"
    assert (obs.radial_m_s2, obs.tangential_m_s2) == (0.0, 0.0)


@pytest.mark.parametrize("dt", [0.51, 5.0, 0.0, -0.1, math.nan])
def test_a_long_gap_or_a_clock_going_back_restarts_from_zero(dt):
    obs, plant = DisturbanceObserver(SETTINGS), PolarChannels(0.2, 0.1)
    fly(obs, plant, [0.1] * 20)
    assert obs.radial_m_s2 > 0.1
    obs.applied(plant.polar, 0.0, 0.0)
    assert obs.observe(plant.polar, dt) == "gap"
    assert (obs.radial_m_s2, obs.tangential_m_s2) == (0.0, 0.0)
    # the step after a restart has nothing to compare with: no update, no reset
    assert obs.observe(plant.polar, 0.1) is None
    assert obs.radial_m_s2 == 0.0
    # and it converges again from there
    fly(obs, plant, [0.1] * 100)
    assert obs.radial_m_s2 == pytest.approx(0.2, abs=1e-9)


def test_reset_forgets_the_estimate_and_the_pending_input():
    obs, plant = DisturbanceObserver(SETTINGS), PolarChannels(0.2, 0.1)
    fly(obs, plant, [0.1] * 20)
    obs.applied(plant.polar, 0.0, 0.0)
    obs.reset()
    assert (obs.radial_m_s2, obs.tangential_m_s2) == (0.0, 0.0)
    assert obs.observe(PolarState(2.0, 0.0, 100.0, 0.15), 0.1) is None  # nothing pending: ignored
    assert obs.radial_m_s2 == 0.0


# -- in the controller ------------------------------------------------------------------


def on_orbit(t_s: float) -> HorizontalState:
    th = 0.15 * t_s
    return HorizontalState(2.0 * math.cos(th), 2.0 * math.sin(th), -0.3 * math.sin(th), 0.3 * math.cos(th))


def test_controller_without_the_observer_reports_zero_and_has_none():
    off = ControllerSettings(disturbance_observer=DisturbanceObserverSettings(enabled=False))
    c = EncirclementController(1, Mission(), MODEL, off)
    assert c.observer is None
    for k in range(3):
        out = c.step(on_orbit(0.1 * k), [], 0.1 * k)
        assert (out.disturbance_radial_m_s2, out.disturbance_tangential_m_s2) == (0.0, 0.0)


def test_controller_uses_the_real_time_between_steps_and_restarts_after_a_gap():
    c = EncirclementController(1, Mission(), MODEL)
    c.step(on_orbit(0.0), [], 0.0)
    c.step(on_orbit(0.1), [], 0.1)
    assert c.events["observer_reset_gap"] == 0
    c.step(on_orbit(2.0), [], 2.0)  # 1.9 s without a step: telemetry stopped
    assert c.events["observer_reset_gap"] == 1
    assert (c.observer.radial_m_s2, c.observer.tangential_m_s2) == (0.0, 0.0)


def test_controller_restarts_the_estimate_after_the_singular_escape():
    c = EncirclementController(1, Mission(), MODEL)
    c.observer.radial_m_s2 = 0.3  # as if estimated
    c.step(on_orbit(0.0), [], 0.0)
    assert c.step(HorizontalState(0.0, 0.0, 0.0, 0.0), [], 0.1).mode == "singular"
    assert (c.observer.radial_m_s2, c.observer.tangential_m_s2) == (0.0, 0.0)
    out = c.step(on_orbit(0.2), [], 0.2)  # first step after the escape: nothing to compare with
    assert out.mode == "mpc" and out.disturbance_radial_m_s2 == 0.0


class ConstantMpc:
    """Always applies the same input; records the disturbance it was handed."""

    def __init__(self, u1: float, u2: float) -> None:
        self.u, self.seen = (u1, u2), []

    def solve(self, x0, ref, disturbance=None):
        self.seen.append(None if disturbance is None else tuple(disturbance))
        return MpcSolution(*self.u, ok=True, status="solved")


def test_controller_hands_the_estimate_of_what_its_applied_input_did_not_explain_to_the_mpc():
    """On the orbit (no velocity change) while applying u = (-0.2, 0.05): the disturbance is -u."""
    mpc = ConstantMpc(-0.2, 0.05)
    c = EncirclementController(1, Mission(), MODEL, ControllerSettings(), mpc)
    for k in range(60):
        out = c.step(on_orbit(0.1 * k), [], 0.1 * k)
    assert mpc.seen[0] == (0.0, 0.0)
    assert mpc.seen[-1] == pytest.approx((0.2, -0.1 / 2.0), abs=1e-4)  # thddot units at r = 2 m
    assert (out.disturbance_radial_m_s2, out.disturbance_tangential_m_s2) == pytest.approx((0.2, -0.1), abs=1e-4)
    assert (out.u_radial_m_s2, out.u_angular_rad_s2) == (-0.2, 0.05)


def test_settings_are_in_the_controller_settings_and_frozen():
    s = ControllerSettings()
    assert s.disturbance_observer.enabled
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.disturbance_observer.enabled = False  # type: ignore[misc]


def test_controller_reset_forgets_the_estimate():
    from companion.control.controller import EncirclementController
    from companion.control.model import HorizontalState
    from companion.control.settings import Mission
    from companion.config import load_model
    from tests.conftest import CONFIGS

    c = EncirclementController(1, Mission(), load_model(CONFIGS / "qball.yaml"))
    for k in range(20):  # a vehicle pushed off its predicted path builds an estimate
        c.step(HorizontalState(2.0 + 0.01 * k * k, 0.0, 0.02 * k, 0.3), [], 0.1 * k)
    assert c.observer is not None and (c.observer.radial_m_s2, c.observer.tangential_m_s2) != (0.0, 0.0)
    c.reset()
    assert (c.observer.radial_m_s2, c.observer.tangential_m_s2) == (0.0, 0.0)


class DelayedChannels(PolarChannels):
    """The same channels, but the vehicle acts on each input ``delay_s`` after it was applied (a link's delay)."""

    def __init__(self, d_radial_m_s2: float, d_tangential_m_s2: float, delay_s: float) -> None:
        super().__init__(d_radial_m_s2, d_tangential_m_s2)
        self.delay_s, self.t_s = delay_s, 0.0
        self.inputs = [(-math.inf, 0.0, 0.0)]  # (acts from, u1, u2): nothing before the first

    def apply(self, u1: float, u2: float) -> None:
        self.inputs.append((self.t_s + self.delay_s, u1, u2))

    def advance(self, dt_s: float) -> None:
        """Exactly, piece by piece: the input in force changes inside the step when the delay is not a whole step."""
        t, end = self.t_s, self.t_s + dt_s
        while t < end - 1e-12:
            i = max(k for k, (start, _, _) in enumerate(self.inputs) if start <= t + 1e-12)
            nxt = self.inputs[i + 1][0] if i + 1 < len(self.inputs) else math.inf
            h = min(nxt, end) - t
            super().step(self.inputs[i][1], self.inputs[i][2], h)
            t += h
        self.t_s = end


def fly_delayed(obs, plant, n, dt_s, told_delay_s):
    """Observe/apply per step over ``n`` intervals of ``dt_s``, the plant acting on each input late."""
    history = []
    for k in range(n):
        u1, u2 = 0.1 * math.cos(0.3 * k), -0.05 * math.sin(0.2 * k)
        obs.applied(plant.polar, u1, u2)
        plant.apply(u1, u2)
        plant.advance(dt_s)
        assert obs.observe(plant.polar, dt_s, told_delay_s) is None
        history.append((obs.radial_m_s2, obs.tangential_m_s2))
    return np.array(history)


@pytest.mark.parametrize("delay_s", [0.1, 0.04, 0.23])  # a whole step, a part of one, more than two
def test_told_the_link_delay_the_estimate_is_the_disturbance_with_varying_inputs(delay_s):
    d = (0.15, -0.1)
    obs, plant = DisturbanceObserver(SETTINGS), DelayedChannels(*d, delay_s)
    hist = fly_delayed(obs, plant, 100, 0.1, delay_s)
    assert hist[-1] == pytest.approx(d, abs=1e-9)


def test_not_told_the_delay_the_estimate_takes_the_input_changes_for_a_disturbance():
    """What made a team wobble through 50 ms of latency each way: the estimate then carries -delay x du/dt."""
    d = (0.15, -0.1)
    obs, plant = DisturbanceObserver(SETTINGS), DelayedChannels(*d, 0.1)
    hist = fly_delayed(obs, plant, 100, 0.1, 0.0)
    assert np.max(np.abs(hist[-20:] - np.array(d))) > 0.01  # wrong by what the inputs changed, every step


def test_after_a_reset_the_delayed_estimate_waits_until_it_knows_the_inputs_in_force():
    obs, plant = DisturbanceObserver(SETTINGS), DelayedChannels(0.2, 0.0, 0.25)
    hist = fly_delayed(obs, plant, 4, 0.1, 0.25)
    # the first three intervals began before the vehicle acted on the first input: no update
    assert list(hist[:3, 0]) == [0.0] * 3 and hist[3, 0] > 0.0
    hist = fly_delayed(obs, plant, 60, 0.1, 0.25)
    assert hist[-1, 0] == pytest.approx(0.2, abs=1e-5)


@pytest.mark.parametrize("told, taken", [(math.nan, 0.0), (-0.5, 0.0), (5.0, MAX_INPUT_DELAY_S)])
def test_a_bad_delay_is_taken_as_none_or_the_most(told, taken):
    runs = []
    for delay in (told, taken):
        obs, plant = DisturbanceObserver(SETTINGS), DelayedChannels(0.1, 0.1, 0.3)
        runs.append(fly_delayed(obs, plant, 40, 0.1, delay))
    assert np.all(np.isfinite(runs[0]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.any(runs[0] != 0.0)  # it estimated something


def test_controller_hands_its_input_delay_to_the_observer():
    seen = []

    class Recording(DisturbanceObserver):
        def observe(self, polar, dt_s, input_delay_s=0.0):
            seen.append(input_delay_s)
            return super().observe(polar, dt_s, input_delay_s)

    ctrl = EncirclementController(1, Mission(radius_m=2.0, rate_rad_s=0.15), MODEL, ControllerSettings())
    ctrl.observer = Recording(ctrl.settings.disturbance_observer)
    ctrl.input_delay_s = 0.11
    for k in range(3):
        ctrl.step(HorizontalState(2.0, 0.0, 0.0, 0.3), [], 0.1 * k)
    assert seen == [0.11] * 3
