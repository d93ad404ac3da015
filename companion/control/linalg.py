"""Small dense linear algebra the core needs, on numpy alone.

``expm`` replaces ``scipy.linalg.expm`` for the few small matrices we
discretize (2x2 axis models, the 8x8 augmented polar model): importing
scipy.linalg costs ~0.33 s and ~21 MiB per process, which every daemon and
emulator paid only for this.
"""

from __future__ import annotations

import math

import numpy as np

# Pade [6/6] coefficients c_k = (2q-k)! q! / ((2q)! k! (q-k)!), q = 6.
_PADE6 = (1.0, 1 / 2, 5 / 44, 1 / 66, 1 / 792, 1 / 15840, 1 / 665280)


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a [6/6] Pade approximant.

    The matrix is scaled so that its 1-norm is at most 1/2, where the
    approximant's relative error is below 1e-16, then squared back.  Tested
    against scipy.linalg.expm (tests/unit/test_linalg.py).
    """
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"expm needs a square matrix, got shape {a.shape}")
    norm = float(np.max(np.sum(np.abs(a), axis=0))) if a.size else 0.0
    if not math.isfinite(norm):
        raise ValueError("expm of a non-finite matrix")
    s = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    x = a / (2.0**s)
    eye = np.eye(a.shape[0])
    num = eye.copy()
    den = eye.copy()
    power = eye
    for k in range(1, len(_PADE6)):
        power = power @ x
        term = _PADE6[k] * power
        num += term
        den += term if k % 2 == 0 else -term
    e = np.linalg.solve(den, num)
    for _ in range(s):
        e = e @ e
    return e
