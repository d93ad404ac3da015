"""Pure plant dynamics of the emulated vehicle (no sockets, clocks or logging).

Two horizontal plants, picked by ``EmulatedVehicle(plant=...)``:

* ``qball`` (the default, ``Plant``): the identified second-order model of
  ``companion.control.model`` per axis, ``xddot = -a1 xdot - a0 x + b Xd``,
  stepped with its exact zero-order-hold discretization for any ``dt_s``: the
  setpoint and the disturbance acceleration are held constant over each step,
  so stepping once by 0.1 s or ten times by 0.01 s gives the same state (to
  rounding). It takes a position setpoint, as the paper's Qball-X4 does; the
  emulator also uses a velocity feed-forward, as damping relative to the
  commanded velocity. It ignores an acceleration feed-forward. Its estimate is
  the truth.
* ``cascaded`` (``sim_vehicle.cascaded.CascadedPlant``): a PX4/ArduCopter-like
  cascaded position controller flying on an estimate, with position, velocity
  and acceleration feed-forward.

Both feel the same disturbance (``sim_vehicle.disturbance``: steady wind,
Gauss-Markov gusts, white noise).

A GPS glitch (``EmulatedVehicle.glitch_m``, a test's fault: the GPS reads that far off) is
taken into the estimate at ``GLITCH_TAKE_TAU_S``, as ArduCopter SITL's EKF takes a 3 m
``SIM_GPS1_GLTCH_X`` within about a second, and the autopilot, flying its estimate, moves the
vehicle the other way in truth.  ``innovation`` is what the EKF would report of the GPS against
its estimate (EKF_STATUS_REPORT's ``pos_horiz_variance``, about 0.72 on a 3 m step on the SITL). All randomness comes from numpy Generators
seeded at construction, so a run is reproducible from its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.bounds import Positive
from companion.control.model import HorizontalState, VehicleModel
from sim_vehicle.cascaded import CascadedPlant, CascadedSettings, HorizontalTarget
from sim_vehicle.disturbance import Disturbance, DisturbanceProcess

__all__ = ["AltitudeModel", "Disturbance", "EmulatedVehicle", "Plant", "PLANTS"]

PLANTS = ("qball", "cascaded")
GLITCH_TAKE_TAU_S = 0.4  # how fast the emulated EKF takes a GPS offset into its estimate
INNOVATION_PER_M = 0.24  # the innovation a GPS this far [m] from the estimate shows (SITL: 0.72 at 3 m)
INNOVATION_QUIET = 0.01  # and in steady flight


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
        self._dist = DisturbanceProcess(disturbance, np.random.default_rng(seed))
        self._north = (float(initial.north_m), float(initial.vn_m_s))  # (position, velocity), floats:
        self._east = (float(initial.east_m), float(initial.ve_m_s))  # a step is a few multiply-adds
        self._step_dt_s = -1.0  # the step the coefficients below are for (the same step nearly always)
        self._coeffs: tuple[tuple[float, ...], tuple[float, ...]] = ((), ())
        self.last_disturbance_m_s2 = (0.0, 0.0)

    @property
    def state(self) -> HorizontalState:
        return HorizontalState(self._north[0], self._east[0], self._north[1], self._east[1])

    @property
    def estimate(self) -> HorizontalState:
        """The Qball plant has no estimator: what it reports is the truth."""
        return self.state

    def stop(self) -> None:
        """Zero the velocity (the vehicle is held, e.g. sitting on the ground)."""
        self._north = (self._north[0], 0.0)
        self._east = (self._east[0], 0.0)

    def _coefficients(self, dt_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Per axis, the exact discretization over ``dt_s`` (``AxisModel.discretize``) as floats:
        (ad00, ad01, ad10, ad11, bd0, bd1, ed0, ed1)."""
        if dt_s != self._step_dt_s:
            axes = []
            for axis in (self.model.north, self.model.east):
                d = axis.discretize(dt_s)
                axes.append((*d.ad.ravel().tolist(), *d.bd.tolist(), *d.ed.tolist()))
            self._coeffs = (tuple(axes[0]), tuple(axes[1]))
            self._step_dt_s = dt_s
        return self._coeffs

    def step(self, setpoint_north_m: float, setpoint_east_m: float, dt_s: float) -> HorizontalState:
        """Advance by ``dt_s`` with the setpoint held; return the new state."""
        if not (math.isfinite(setpoint_north_m) and math.isfinite(setpoint_east_m)):
            raise ValueError(f"non-finite setpoint ({setpoint_north_m!r}, {setpoint_east_m!r})")
        d_north, d_east = self._dist.sample(dt_s)
        self.last_disturbance_m_s2 = (d_north, d_east)
        cn, ce = self._coefficients(dt_s)
        (x, v), sp, d = self._north, setpoint_north_m, d_north
        self._north = (cn[0] * x + cn[1] * v + cn[4] * sp + cn[6] * d, cn[2] * x + cn[3] * v + cn[5] * sp + cn[7] * d)
        (x, v), sp, d = self._east, setpoint_east_m, d_east
        self._east = (ce[0] * x + ce[1] * v + ce[4] * sp + ce[6] * d, ce[2] * x + ce[3] * v + ce[5] * sp + ce[7] * d)
        return self.state


@dataclass(frozen=True)
class AltitudeModel:
    """Altitude follows its setpoint to first order, with a climb-rate limit."""

    time_constant_s: Positive = 1.0
    max_rate_m_s: Positive = 1.0


class EmulatedVehicle:
    """Horizontal plant + altitude + ground contact: the whole emulated airframe.

    ``step(dt_s, target)``: ``target`` is (north_m, east_m, down_m, vn_ff, ve_ff,
    an_ff, ae_ff) to track (the last two may be left out: no acceleration
    feed-forward), or None (disarmed: motors off). On the ground with a target
    at or below ground level the vehicle stays put (landed). Otherwise the
    horizontal target drives the plant: ``qball`` turns it into the model's
    position setpoint, with the velocity feed-forward entering as damping
    relative to the commanded velocity and the acceleration feed-forward
    ignored; ``cascaded`` flies all three with its position controller.

    ``state`` is the truth, ``estimate`` what the autopilot believes (the same
    for ``qball``). Altitude has no estimator error in either.
    """

    def __init__(
        self,
        model: VehicleModel,
        initial: HorizontalState,
        altitude: AltitudeModel = AltitudeModel(),
        disturbance: Disturbance = Disturbance(),
        seed: int = 0,
        plant: str = "qball",
        cascaded: CascadedSettings = CascadedSettings(),
    ) -> None:
        if plant not in PLANTS:
            raise ValueError(f"unknown plant {plant!r} (expected one of {', '.join(PLANTS)})")
        self.model = model
        self.plant_kind = plant
        self.plant: Plant | CascadedPlant = (
            Plant(model, initial, disturbance, seed) if plant == "qball" else CascadedPlant(cascaded, initial, disturbance, seed)
        )
        self.altitude = altitude
        self.down_m = 0.0
        self.vd_m_s = 0.0
        self.glitch_m = (0.0, 0.0)  # where the GPS says the vehicle is, less where it is (north_m, east_m): a fault
        self._taken = (0.0, 0.0)  # how much of it the estimate has taken (north_m, east_m)

    @property
    def landed(self) -> bool:
        return self.down_m >= -0.05

    @property
    def state(self) -> HorizontalState:
        """The true horizontal state."""
        return self.plant.state

    @property
    def estimate(self) -> HorizontalState:
        """The autopilot's horizontal estimate (``qball``: the truth), glitch taken included."""
        e = self.plant.estimate
        tn, te = self._taken
        if tn == te == 0.0:
            return e
        # the velocity estimate is not moved: the GPS's velocity is not glitched (on the SITL, the
        # EKF's velocity did not jump when its position took the glitch)
        return HorizontalState(e.north_m + tn, e.east_m + te, e.vn_m_s, e.ve_m_s)

    @property
    def innovation(self) -> float:
        """The GPS against the estimate, as the EKF's horizontal position innovation (module docstring)."""
        gap = math.hypot(self.glitch_m[0] - self._taken[0], self.glitch_m[1] - self._taken[1])
        return INNOVATION_QUIET + INNOVATION_PER_M * gap

    def _take_glitch(self, dt_s: float) -> None:
        (tn, te), (gn, ge) = self._taken, self.glitch_m
        if tn == gn and te == ge:
            return
        k = 1.0 - math.exp(-dt_s / GLITCH_TAKE_TAU_S)
        n2, e2 = tn + (gn - tn) * k, te + (ge - te) * k
        self._taken = (gn, ge) if math.hypot(gn - n2, ge - e2) < 1e-4 else (n2, e2)

    def step(self, dt_s: float, target: tuple[float, ...] | None) -> HorizontalState:
        self._take_glitch(dt_s)
        if target is not None:  # the autopilot flies its estimate to the target: the truth to the target less the glitch taken
            target = (target[0] - self._taken[0], target[1] - self._taken[1], *target[2:])
        if target is None or (self.landed and target[2] >= -0.05):
            # motors off or sitting on the ground: no motion
            if isinstance(self.plant, CascadedPlant):
                self.plant.rest(dt_s)  # (its estimator keeps running, as an EKF does on the ground)
            else:
                self.plant.stop()
            self.vd_m_s = 0.0
            if target is not None:
                self.down_m = min(0.0, self.down_m)
            return self.plant.state
        north, east, down, vn_ff, ve_ff = target[:5]
        an_ff, ae_ff = (target[5], target[6]) if len(target) >= 7 else (0.0, 0.0)
        if isinstance(self.plant, CascadedPlant):
            self.plant.step(HorizontalTarget(north, east, vn_ff, ve_ff, an_ff, ae_ff), dt_s)
        else:
            n, e = self.model.north, self.model.east
            sp_n = north + n.a1_per_s * vn_ff / n.b_per_s2
            sp_e = east + e.a1_per_s * ve_ff / e.b_per_s2
            self.plant.step(sp_n, sp_e, dt_s)
        rate = (down - self.down_m) / self.altitude.time_constant_s
        rate = max(-self.altitude.max_rate_m_s, min(self.altitude.max_rate_m_s, rate))
        self.vd_m_s = rate
        self.down_m = min(0.0, self.down_m + rate * dt_s)
        return self.plant.state
