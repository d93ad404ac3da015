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


def gauss_markov_coefficients(std: float, tau_s: float, dt_s: float) -> tuple[float, float]:
    """(rho, c): one exact step of a first-order Gauss-Markov process of stationary ``std`` and
    correlation time ``tau_s`` over ``dt_s`` is ``x' = rho x + c n``, n a standard normal."""
    rho = math.exp(-dt_s / tau_s)
    return rho, std * math.sqrt(1.0 - rho * rho)


class NormalPairs:
    """Standard normals from ``rng``, two at a time, drawn in blocks.

    The same numbers in the same order as ``rng.standard_normal(2)`` call after call (numpy's
    Generator draws a block as those calls would; a test pins it), at a fraction of the cost: the
    plants draw two to eight per 10 ms control period.  Nothing else may draw from ``rng``.
    """

    BLOCK = 512  # even

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0

    def pair(self) -> tuple[float, float]:
        i = self._i
        if i >= len(self._buf):
            self._buf, i = self._rng.standard_normal(self.BLOCK).tolist(), 0
        self._i = i + 2
        return self._buf[i], self._buf[i + 1]


class DisturbanceProcess:
    """``sample(dt_s) -> (d_north_m_s2, d_east_m_s2)``, held over the next ``dt_s``."""

    def __init__(self, disturbance: Disturbance, rng: np.random.Generator) -> None:
        self.disturbance = disturbance
        self._normals = NormalPairs(rng)
        self._zero = disturbance.is_zero
        self._gust = (0.0, 0.0)

    def sample(self, dt_s: float) -> tuple[float, float]:
        if self._zero:
            return 0.0, 0.0
        dist = self.disturbance
        gn, ge = self._gust
        if dist.gust_std_m_s2 > 0.0:
            rho, c = gauss_markov_coefficients(dist.gust_std_m_s2, dist.gust_tau_s, dt_s)
            a, b = self._normals.pair()
            gn, ge = self._gust = (rho * gn + c * a, rho * ge + c * b)
        wn = we = 0.0
        if dist.noise_std_m_s2 > 0.0:
            a, b = self._normals.pair()
            wn, we = dist.noise_std_m_s2 * a, dist.noise_std_m_s2 * b
        return dist.constant_north_m_s2 + gn + wn, dist.constant_east_m_s2 + ge + we
