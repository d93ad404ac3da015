"""The LMPC of ``companion.control.mpc`` stated readably in cvxpy.

Same model, horizon, move blocking, cost, limits and radial-speed bound as
``MpcProblem``; here the predicted states are explicit variables tied by the
dynamics as equality constraints, and the input disturbance ``d`` is written
where it acts: the variable is the applied input ``u``, the dynamics and the
input cost see ``u + d``, the limits bound ``u``.  (``MpcProblem`` solves
for ``v = u + d`` instead; the two are the same problem.)  cvxpy Parameters keep the problem
DPP-compiled once.  With ``cells = K`` it keeps the predicted positions in the
vehicle's separation cell with the same soft constraints (``r_k``, ``theta_k``
are variables here, the cell a set of parameters).  This is the reference the fast path is tested against
and the baseline of ``benchmarks/control_step.py``; it is not used in flight
(cvxpy costs ~1 s to import and ~1 ms per solve).
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from companion.control.mpc import (
    N_INPUTS,
    N_STATES,
    SLACK_QUADRATIC,
    THETA,
    R,
    RDOT,
    SEP,
    THETADOT,
    U_ANGULAR,
    U_RADIAL,
    MpcProblem,
    MpcReference,
    MpcSettings,
    MpcSolution,
)


class ReferenceMpc:
    FAR = 1.0  # an unused cell row reads 0 <= FAR + slack (cvxpy parameters are finite)

    def __init__(self, settings: MpcSettings, solver: str = "CLARABEL", cells: int = 0, violation_weight: float = 1.0e4) -> None:
        self.problem = MpcProblem(settings, violation_weight)  # shared discretization and bounds
        self.solver = solver
        # Clarabel's defaults (1e-8 gap) left 6e-4 in the applied input on
        # ill-conditioned steps; a reference must be tighter than the fast path.
        self.solver_options = (
            dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, tol_ktratio=1e-10)
            if solver == "CLARABEL"
            else {}
        )
        s, w, lim = settings, settings.weights, settings.limits
        np_, nc = s.horizon, s.control_horizon
        ad, bd, ed = self.problem.ad, self.problem.bd, self.problem.ed

        self.x0 = cp.Parameter(N_STATES)
        self.radius_ref = cp.Parameter()
        self.rate_ref = cp.Parameter()
        self.neighbour_rate = cp.Parameter()
        self.rd_bound = cp.Parameter(np_, nonneg=True)
        self.disturbance = cp.Parameter(N_INPUTS)

        x = cp.Variable((np_ + 1, N_STATES))
        u = cp.Variable((nc, N_INPUTS))
        self._u = u
        cons = [x[0] == self.x0]
        cost = 0
        for k in range(np_):
            uk = u[min(k, nc - 1)]
            cons.append(x[k + 1] == ad @ x[k] + bd @ (uk + self.disturbance) + ed * self.neighbour_rate)
            cons += [x[k + 1, RDOT] <= self.rd_bound[k], x[k + 1, RDOT] >= -self.rd_bound[k]]
            cost += (
                w.radius * cp.square(x[k + 1, R] - self.radius_ref)
                + w.radial_speed * cp.square(x[k + 1, RDOT])
                + w.rate * cp.square(x[k + 1, THETADOT] - self.rate_ref)
                + w.separation * cp.square(x[k + 1, SEP])
            )
        for j in range(nc):
            net = u[j] + self.disturbance
            cost += w.u_radial * cp.square(net[U_RADIAL]) + w.u_angular * cp.square(net[U_ANGULAR])
        cons += [cp.abs(u[:, U_RADIAL]) <= lim.u_radial_m_s2, cp.abs(u[:, U_ANGULAR]) <= lim.u_angular_rad_s2]
        self.cells = cells
        if cells:
            # teammate p, step k: a_p (r_k - r_0) + c_p (theta_k - theta_0) <= bound[p, k] + slack_p, where
            # c_p = b_p r_0 and bound = room_p + (c_p w_p - closing_p) t_k (companion.control.separation)
            self.cell_a = cp.Parameter(cells)
            self.cell_c = cp.Parameter(cells)
            self.cell_bound = cp.Parameter((cells, np_))
            slack = cp.Variable(cells, nonneg=True)
            for p in range(cells):
                for k in range(np_):
                    move = self.cell_a[p] * (x[k + 1, R] - x[0, R]) + self.cell_c[p] * (x[k + 1, THETA] - x[0, THETA])
                    cons.append(move <= self.cell_bound[p, k] + slack[p])
            cost += violation_weight * cp.sum(slack) + 0.5 * SLACK_QUADRATIC * cp.sum_squares(slack)
            self._slack = slack
        self._cp = cp.Problem(cp.Minimize(cost), cons)
        assert self._cp.is_dpp()

    def _set_cell(self, x0: np.ndarray, cell) -> None:
        k_max, np_ = self.cells, self.problem.settings.horizon
        a, c, bound = np.zeros(k_max), np.zeros(k_max), np.full((k_max, np_), self.FAR)
        r0 = float(x0[R])
        if cell is not None and len(cell) > k_max:
            raise ValueError(f"a cell of {len(cell)} teammates, built for at most {k_max}")
        for p in range(len(cell) if cell is not None else 0):
            a[p], c[p] = cell.radial[p], cell.along[p] * r0
            closing = cell.closing_m_s[p] if cell.closing_m_s else 0.0
            bound[p] = cell.room_m[p] + (c[p] * cell.rate_rad_s[p] - closing) * self.problem.t_s
        self.cell_a.value, self.cell_c.value, self.cell_bound.value = a, c, bound

    def solve(self, x0: np.ndarray, ref: MpcReference, disturbance: np.ndarray | None = None, cell=None) -> MpcSolution:
        d = np.zeros(N_INPUTS) if disturbance is None else np.asarray(disturbance, dtype=float)
        if self.cells:
            self._set_cell(np.asarray(x0, dtype=float), cell)
        elif cell is not None and len(cell):
            raise ValueError("a cell for a ReferenceMpc built without cells (cells=0)")
        self.x0.value = np.asarray(x0, dtype=float)
        self.radius_ref.value = ref.radius_m
        self.rate_ref.value = ref.rate_rad_s
        self.neighbour_rate.value = ref.neighbour_rate_rad_s
        self.disturbance.value = d
        self.rd_bound.value = self.problem.radial_speed_bound(float(x0[RDOT]), float(d[U_RADIAL]))
        try:
            self._cp.solve(solver=self.solver, **self.solver_options)
        except cp.SolverError as exc:
            return self.problem.safe_output(x0, f"solver_error: {exc}", d)
        if self._cp.status != cp.OPTIMAL:
            return self.problem.safe_output(x0, str(self._cp.status), d)
        u = self._u.value
        assert u is not None  # an OPTIMAL problem has its variables' values
        u0 = u[0]
        violation = 0.0
        if self.cells and cell is not None and len(cell):
            slack = self._slack.value
            assert slack is not None  # (the slack's too)
            violation = float(max(np.max(slack), 0.0))
        return MpcSolution(float(u0[U_RADIAL]), float(u0[U_ANGULAR]), ok=True, status="solved", cell_violation_m=violation)
