"""Pure: the disturbance acceleration both plants feel (no sockets, clocks or logging).

Disturbance acceleration ``d`` [m/s^2] per horizontal axis is the sum of

* a constant part (steady wind),
* a gust: a first-order Gauss-Markov (Ornstein-Uhlenbeck) process with
  standard deviation ``gust_std_m_s2`` and correlation time ``gust_tau_s``,
  advanced exactly over ``dt_s``,
* white process noise: a fresh normal sample of standard deviation
  ``noise_std_m_s2`` held over each step.

``DisturbanceProcess`` draws from the ``numpy.random.Generator`` it is given,
so a run is reproducible from its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.bounds import NonNeg, Positive


@dataclass(frozen=True)
class Disturbance:
    constant_north_m_s2: float = 0.0
    constant_east_m_s2: float = 0.0
    gust_std_m_s2: NonNeg = 0.0
    gust_tau_s: Positive = 2.0
    noise_std_m_s2: NonNeg = 0.0

    @property
    def is_zero(self) -> bool:
        return (
            self.constant_north_m_s2 == 0.0
            and self.constant_east_m_s2 == 0.0
            and self.gust_std_m_s2 == 0.0
            and self.noise_std_m_s2 == 0.0
        )


def gauss_markov_step(x: np.ndarray, std: float, tau_s: float, dt_s: float, rng: np.random.Generator) -> np.ndarray:
    """One exact step of a first-order Gauss-Markov process of stationary ``std`` and correlation time ``tau_s``."""
    rho = math.exp(-dt_s / tau_s)
    return rho * x + std * math.sqrt(1.0 - rho * rho) * rng.standard_normal(x.shape)


class DisturbanceProcess:
    """``sample(dt_s) -> (d_north_m_s2, d_east_m_s2)``, held over the next ``dt_s``."""

    def __init__(self, disturbance: Disturbance, rng: np.random.Generator) -> None:
        self.disturbance = disturbance
        self._rng = rng
        self._gust = np.zeros(2)

    def sample(self, dt_s: float) -> tuple[float, float]:
        dist = self.disturbance
        if dist.is_zero:
            return 0.0, 0.0
        if dist.gust_std_m_s2 > 0.0:
            self._gust = gauss_markov_step(self._gust, dist.gust_std_m_s2, dist.gust_tau_s, dt_s, self._rng)
        noise = dist.noise_std_m_s2 * self._rng.standard_normal(2) if dist.noise_std_m_s2 > 0.0 else np.zeros(2)
        return (
            dist.constant_north_m_s2 + float(self._gust[0]) + float(noise[0]),
            dist.constant_east_m_s2 + float(self._gust[1]) + float(noise[1]),
        )
