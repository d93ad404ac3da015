"""A dense primal active-set method for small strictly convex QPs (the MPC with a separation cell).

    minimize 1/2 x'Hx + g'x   subject to   A x <= b,     H positive definite.

Started from a feasible point and a set of rows active there (linearly
independent), each iteration minimizes over the rows in the working set held
as equalities (null-space method: the step lies in the null space Z of the
working rows, p = -Z (Z'HZ)^-1 Z' grad), walks towards that minimum until a
row outside the set blocks (the ratio test), and at a minimum of the set drops
the row with the most negative multiplier.  A row that is (numerically) a
combination of the working rows cannot block a step in their null space and
is never added, so the set stays independent even at a degenerate vertex,
where more rows are active than there are variables (a vehicle held still
against a teammate: its cell's rows for every predicted step are tight at
once).  Every iterate is feasible, so a run cut short by ``max_iter`` still
returns a feasible point.

Pure numpy: no solver state between calls.
"""

from __future__ import annotations

import numpy as np


def active_set(
    h: np.ndarray, g: np.ndarray, a: np.ndarray, b: np.ndarray, x: np.ndarray, working: list[int],
    max_iter: int = 100,
) -> tuple[np.ndarray, str]:
    """(x, status): "solved", or "max_iterations" with the last (feasible) iterate.

    ``x`` must satisfy ``a @ x <= b`` (to rounding) and the rows ``working`` must be active there
    and linearly independent.
    """
    n = len(x)
    x = np.array(x, dtype=float)
    w = list(working)
    in_w = np.zeros(len(b), dtype=bool)
    in_w[w] = True
    scale = 1.0 + float(np.max(np.abs(g)))
    row_norm = np.sqrt(np.einsum("ij,ij->i", a, a))
    for _ in range(max_iter):
        m = len(w)
        if m:
            q, r = np.linalg.qr(a[w].T, mode="complete")
            y, z = q[:, :m], q[:, m:]
        else:
            y, r, z = np.zeros((n, 0)), np.zeros((0, 0)), np.eye(n)
        grad = h @ x + g
        if z.shape[1]:
            zt_g = z.T @ grad
            p = -z @ np.linalg.solve(z.T @ h @ z, zt_g)
        else:
            p = np.zeros(n)
        block = -1
        p_max = float(np.max(np.abs(p)))
        if p_max > 1e-12 * (1.0 + float(np.max(np.abs(x)))):
            ap = a @ p
            moving = (~in_w) & (ap > 1e-12 * p_max * row_norm)
            if moving.any():
                idx = np.nonzero(moving)[0]
                # a row in the working rows' span cannot block a step in their null space
                free = np.sqrt(np.einsum("ij,ij->i", a[idx] @ z, a[idx] @ z)) > 1e-9 * row_norm[idx]
                idx = idx[free]
            else:
                idx = np.zeros(0, dtype=int)
            alpha = 1.0
            if idx.size:
                room = np.maximum(b[idx] - a[idx] @ x, 0.0)
                ratios = room / ap[idx]
                i = int(np.argmin(ratios))
                if ratios[i] < 1.0:
                    alpha, block = float(ratios[i]), int(idx[i])
            x = x + alpha * p
        if block >= 0:
            w.append(block)
            in_w[block] = True
            continue
        if m == 0:
            return x, "solved"
        # x minimizes over the working set: H x + g + A_w' lam = 0; optimal if every lam >= 0
        lam = np.linalg.solve(r[:m, :m], y.T @ -(h @ x + g))
        if float(lam.min()) >= -1e-9 * scale:
            return x, "solved"
        j = int(np.argmin(lam))  # this row holds x back from a better point: let it go
        in_w[w[j]] = False
        del w[j]
    return x, "max_iterations"
