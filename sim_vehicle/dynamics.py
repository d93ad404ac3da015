"""Pure plant dynamics of the emulated vehicle (no sockets, clocks or logging).

The horizontal response is the identified second-order model of
``companion.control.model`` per axis, stepped with its exact zero-order-hold
discretization for any ``dt_s``: the setpoint and the disturbance
acceleration are held constant over each step, so stepping once by 0.1 s or
ten times by 0.01 s gives the same state (to rounding).

Disturbance acceleration ``d`` [m/s^2] per axis is the sum of

* a constant part (steady wind),
* a gust: a first-order Gauss-Markov (Ornstein-Uhlenbeck) process with
  standard deviation ``gust_std_m_s2`` and correlation time ``gust_tau_s``,
  advanced exactly over ``dt_s``,
* white process noise: a fresh normal sample of standard deviation
  ``noise_std_m_s2`` held over each step.

All randomness comes from one ``numpy.random.Generator`` seeded at
construction, so a run is reproducible from its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.model import HorizontalState, VehicleModel


@dataclass(frozen=True)
class Disturbance:
    constant_north_m_s2: float = 0.0
    constant_east_m_s2: float = 0.0
    gust_std_m_s2: float = 0.0
    gust_tau_s: float = 2.0
    noise_std_m_s2: float = 0.0

    @property
    def is_zero(self) -> bool:
        return (
            self.constant_north_m_s2 == 0.0
            and self.constant_east_m_s2 == 0.0
            and self.gust_std_m_s2 == 0.0
            and self.noise_std_m_s2 == 0.0
        )


class Plant:
    """One vehicle's horizontal dynamics: ``step(setpoint, dt_s) -> HorizontalState``."""

    def __init__(
        self,
        model: VehicleModel,
        initial: HorizontalState,
        disturbance: Disturbance = Disturbance(),
        seed: int = 0,
    ) -> None:
        self.model = model
        self.disturbance = disturbance
        self._rng = np.random.default_rng(seed)
        self._north = np.array([initial.north_m, initial.vn_m_s], dtype=float)
        self._east = np.array([initial.east_m, initial.ve_m_s], dtype=float)
        self._gust = np.zeros(2)
        self.last_disturbance_m_s2 = (0.0, 0.0)

    @property
    def state(self) -> HorizontalState:
        return HorizontalState(
            float(self._north[0]), float(self._east[0]), float(self._north[1]), float(self._east[1])
        )

    def stop(self) -> None:
        """Zero the velocity (the vehicle is held, e.g. sitting on the ground)."""
        self._north[1] = 0.0
        self._east[1] = 0.0

    def _sample_disturbance(self, dt_s: float) -> tuple[float, float]:
        dist = self.disturbance
        if dist.is_zero:
            return 0.0, 0.0
        if dist.gust_std_m_s2 > 0.0:
            rho = math.exp(-dt_s / dist.gust_tau_s)
            self._gust = rho * self._gust + dist.gust_std_m_s2 * math.sqrt(1.0 - rho * rho) * self._rng.standard_normal(2)
        noise = dist.noise_std_m_s2 * self._rng.standard_normal(2) if dist.noise_std_m_s2 > 0.0 else np.zeros(2)
        return (
            dist.constant_north_m_s2 + float(self._gust[0]) + float(noise[0]),
            dist.constant_east_m_s2 + float(self._gust[1]) + float(noise[1]),
        )

    def step(self, setpoint_north_m: float, setpoint_east_m: float, dt_s: float) -> HorizontalState:
        """Advance by ``dt_s`` with the setpoint held; return the new state."""
        if not (math.isfinite(setpoint_north_m) and math.isfinite(setpoint_east_m)):
            raise ValueError(f"non-finite setpoint ({setpoint_north_m!r}, {setpoint_east_m!r})")
        d_north, d_east = self._sample_disturbance(dt_s)
        self.last_disturbance_m_s2 = (d_north, d_east)
        dn = self.model.north.discretize(dt_s)
        de = self.model.east.discretize(dt_s)
        self._north = dn.ad @ self._north + dn.bd * setpoint_north_m + dn.ed * d_north
        self._east = de.ad @ self._east + de.bd * setpoint_east_m + de.ed * d_east
        return self.state


@dataclass(frozen=True)
class AltitudeModel:
    """Altitude follows its setpoint to first order, with a climb-rate limit."""

    time_constant_s: float = 1.0
    max_rate_m_s: float = 1.0


class EmulatedVehicle:
    """Horizontal plant + altitude + ground contact: the whole emulated airframe.

    ``step(dt_s, target)``: ``target`` is (north_m, east_m, down_m, vn_ff, ve_ff) to
    track, or None (disarmed: motors off).  On the ground with a target at or
    below ground level the vehicle stays put (landed); otherwise the horizontal
    setpoint drives the second-order model, with velocity feed-forward entering
    as damping relative to the commanded velocity.
    """

    def __init__(
        self,
        model: VehicleModel,
        initial: HorizontalState,
        altitude: AltitudeModel = AltitudeModel(),
        disturbance: Disturbance = Disturbance(),
        seed: int = 0,
    ) -> None:
        self.model = model
        self.plant = Plant(model, initial, disturbance, seed)
        self.altitude = altitude
        self.down_m = 0.0
        self.vd_m_s = 0.0

    @property
    def landed(self) -> bool:
        return self.down_m >= -0.05

    @property
    def state(self) -> HorizontalState:
        return self.plant.state

    def step(self, dt_s: float, target: tuple[float, float, float, float, float] | None) -> HorizontalState:
        if target is None or (self.landed and target[2] >= -0.05):
            # motors off or sitting on the ground: no motion
            self.plant.stop()
            self.vd_m_s = 0.0
            if target is not None:
                self.down_m = min(0.0, self.down_m)
            return self.plant.state
        north, east, down, vn_ff, ve_ff = target
        n, e = self.model.north, self.model.east
        sp_n = north + n.a1_per_s * vn_ff / n.b_per_s2
        sp_e = east + e.a1_per_s * ve_ff / e.b_per_s2
        self.plant.step(sp_n, sp_e, dt_s)
        rate = (down - self.down_m) / self.altitude.time_constant_s
        rate = max(-self.altitude.max_rate_m_s, min(self.altitude.max_rate_m_s, rate))
        self.vd_m_s = rate
        self.down_m = min(0.0, self.down_m + rate * dt_s)
        return self.plant.state
