r"""Linear MPC on the feedback-linearized polar model.

Model
-----
After feedback linearization (``companion.control.feedback_lin``) the polar
dynamics are double integrators in r and theta.  As in the paper, the
angular-separation state is appended so it can enter the cost.  We use

    sep = (gap_ahead - gap_behind) / 2

(half the gap imbalance, 0 when midway between the two neighbours,
``companion.control.formation``).  Assuming the neighbours keep their
current rates over the horizon, the midpoint between them moves at
``w = (rate_ahead + rate_behind) / 2`` and sep obeys sep' = w - thdot.
The continuous model, state ``x = [r, theta, rdot, thdot, sep]``, inputs
``u = [u1, u2] = [rddot, thddot]`` and known exogenous input ``w``::

    x' = A x + B u + E w

is discretized exactly (zero-order hold) over ``dt_s``.

QP
--
Prediction horizon ``Np`` (default 8), control horizon ``Nc`` (default 2):
the decision vector is ``z = [u_0, ..., u_{Nc-1}]`` and ``u_k = u_{Nc-1}``
for ``k >= Nc`` (move blocking).  Cost over k = 1..Np::

    q_r (r_k - R_ref)^2 + q_rd rdot_k^2 + q_w (thdot_k - w_ref)^2 + q_s sep_k^2
    + sum_j  r_u1 u1_j^2 + r_u2 u2_j^2

with w_ref the formation law's desired rate, held over the horizon.
Hard constraints: |u1| <= u1_max, |u2| <= u2_max on every move, and
|rdot_k| <= rd_max on every predicted step.  If the *measured* radial speed
already exceeds rd_max (a gust, a hand-over from a pilot), the bound at
step k is relaxed to ``|rdot_0| - k*dt*u1_max`` -- "come back at full
deceleration" -- so that the hard constraint stays satisfiable instead of
turning the problem infeasible.

Input disturbance (offset-free tracking)
---------------------------------------
With an estimated constant input disturbance ``d = [d1, d2]``
(``companion.control.disturbance``) the vehicle accelerates by ``u + d``.
The prediction then uses ``u + d``, the input cost penalizes ``u + d``
(the net acceleration: cancelling ``d`` is free, so no steady offset is
left), and the limits bound the applied ``u``.  In the net input
``v = u + d`` this is the very same QP with the input box shifted to
``d - u_max <= v <= d + u_max``; only ``l`` and ``u`` change, and the applied
input is ``v_0 - d``.  The relaxed radial-speed bound decelerates at the net
``u1_max - |d1|``.  ``d = 0`` is the problem without the estimate.

The states are eliminated (condensed form), so the QP has ``2*Nc``
variables and ``2*Nc + Np`` constraint rows.  ``P`` and ``A`` are fixed;
each step only ``q``, ``l`` and ``u`` change.  ``FastMpc`` first takes the
unconstrained optimum ``-P^-1 q``: when it keeps every bound it is the QP's
optimum exactly, and OSQP is not called (in steady flight nearly always).
Otherwise it solves the OSQP problem built once, warm-started, and checks the
solver status on every solve; a
failed solve returns a defined safe output (brake the radial motion, keep
the angular rate: within the input limits) and is counted by status.
``companion.control.mpc_cvxpy.ReferenceMpc`` states the identical problem
readably in cvxpy (states kept as variables) for cross-checking.

Separation cells
----------------
With a cell (``companion.control.separation``) the plan also keeps the
predicted positions inside it: for each teammate p of the cell and every
predicted step k,

    a_p (r_k - r_0) + b_p r_0 (theta_k - theta_0 - w_p t_k) <= room_p - closing_p t_k + s_p,    s_p >= 0,

with one slack s_p per teammate costing ``violation_weight * s_p + s_p^2 / 2``
(an exact penalty: s_p = 0 whenever the cell can be kept).  ``FastMpc`` solves
the QP above first; when its plan already keeps the cell (in flight, nearly
always) that is the optimum with the cell too.  Otherwise the QP with the cell
rows and slacks, (2*Nc + K) variables, is solved by a dense primal active-set
method (``companion.control.qp``) started from that plan.  (OSQP itself took
hundreds of iterations on these nearly parallel rows, and often ran out.)
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from companion.control import qp
from companion.control.linalg import expm
from companion.control.settings import MpcLimits, MpcReference, MpcSettings, MpcWeights, SolverSettings  # noqa: F401 (re-exported)

# State indices of x = [r, theta, rdot, thdot, sep].
R, THETA, RDOT, THETADOT, SEP = range(5)
N_STATES = 5
# Input indices of u = [u1, u2].
U_RADIAL, U_ANGULAR = range(2)
N_INPUTS = 2
# Tracked outputs y = C x, in this order, with their references.
TRACKED = (R, RDOT, THETADOT, SEP)


@dataclass(slots=True)  # a per-step value, never changed: not frozen for speed (companion.control.step)
class MpcSolution:
    u_radial_m_s2: float
    u_angular_rad_s2: float
    ok: bool
    status: str
    # How far the plan enters the vehicle's separation cell, worst teammate [m] (0: kept).
    cell_violation_m: float = 0.0


# Finiteness of the few numbers a step handles: summed as Python floats (``sum(a.tolist())``,
# ~0.4 us for ten, where a numpy reduction costs ~1.4 us); NaN and inf anywhere give a sum that
# is not finite (so does an overflow: then the slower path that follows checks again).

SLACK_QUADRATIC = 1.0  # s^2/2 on each cell slack: keeps the QP with cells strictly convex


def polar_model() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous (A, B, E) of the linearized polar model with the separation state."""
    a = np.zeros((N_STATES, N_STATES))
    a[R, RDOT] = 1.0
    a[THETA, THETADOT] = 1.0
    a[SEP, THETADOT] = -1.0
    b = np.zeros((N_STATES, N_INPUTS))
    b[RDOT, U_RADIAL] = 1.0
    b[THETADOT, U_ANGULAR] = 1.0
    e = np.zeros(N_STATES)
    e[SEP] = 1.0
    return a, b, e


def discrete_polar_model(dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretization (Ad, Bd, Ed) of ``polar_model`` over ``dt_s``."""
    a, b, e = polar_model()
    n, m = N_STATES, N_INPUTS
    big = np.zeros((n + m + 1, n + m + 1))
    big[:n, :n] = a
    big[:n, n : n + m] = b
    big[:n, n + m] = e
    phi = expm(big * dt_s)
    return phi[:n, :n], phi[:n, n : n + m], phi[:n, n + m]


def stacked_prediction(ad: np.ndarray, bd: np.ndarray, ed: np.ndarray, horizon: int, control_horizon: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Phi, Gam, Lam): the stacked prediction x_k = Phi_k x0 + Gam_k z + Lam_k w, k = 1..Np, moves
    after the ``control_horizon``-th held (z = [u_0, ..., u_{Nc-1}])."""
    n_z = N_INPUTS * control_horizon
    phi = np.zeros((horizon, N_STATES, N_STATES))
    gam = np.zeros((horizon, N_STATES, n_z))
    lam = np.zeros((horizon, N_STATES))
    mx, mz, mw = np.eye(N_STATES), np.zeros((N_STATES, n_z)), np.zeros(N_STATES)
    for k in range(horizon):
        j = min(k, control_horizon - 1)
        select = np.zeros((N_INPUTS, n_z))
        select[:, N_INPUTS * j : N_INPUTS * (j + 1)] = np.eye(N_INPUTS)
        mx = ad @ mx
        mz = ad @ mz + bd @ select
        mw = ad @ mw + ed
        phi[k], gam[k], lam[k] = mx, mz, mw
    return phi, gam, lam


def displacement_map(phi: np.ndarray, gam: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """The (2 Np, 5 + n_z + 1) map from [x0, z, w] to the predicted [r_k - r_0; theta_k - theta_0], k = 1..Np."""
    np_, _, n_z = gam.shape
    disp = np.zeros((2 * np_, N_STATES + n_z + 1))
    for rows, idx in ((slice(0, np_), R), (slice(np_, 2 * np_), THETA)):
        disp[rows, :N_STATES] = phi[:, idx, :]
        disp[rows, idx] -= 1.0
        disp[rows, N_STATES : N_STATES + n_z] = gam[:, idx, :]
        disp[rows, N_STATES + n_z] = lam[:, idx]
    return disp


class _Rows:
    """Consecutive named row ranges of one stacked matrix: ``take(n)`` is the next n rows."""

    def __init__(self) -> None:
        self.n = 0

    def take(self, n: int) -> slice:
        rows = slice(self.n, self.n + n)
        self.n += n
        return rows


class MpcProblem:
    """The condensed QP, built once from the settings.

    Decision vector layout: ``z[self.move(j)]`` is the input of move j.
    Constraint rows: ``self.rows_input`` bound the moves, ``self.rows_radial_speed``
    bound rdot at predicted steps 1..Np.
    """

    def __init__(self, settings: MpcSettings, violation_weight: float = 1.0e4) -> None:
        s = settings
        if s.horizon < 1 or not (1 <= s.control_horizon <= s.horizon):
            raise ValueError("need 1 <= control_horizon <= horizon")
        self.settings = s
        self.violation_weight = violation_weight
        self.t_s = np.arange(1, s.horizon + 1) * s.dt_s  # the predicted steps' times from now
        self.ad, self.bd, self.ed = discrete_polar_model(s.dt_s)
        np_, nc = s.horizon, s.control_horizon
        self.n_z = N_INPUTS * nc
        self.rows_input = slice(0, self.n_z)
        self.rows_radial_speed = slice(self.n_z, self.n_z + np_)

        phi, gam, lam = self.phi, self.gam, self.lam = stacked_prediction(self.ad, self.bd, self.ed, np_, nc)

        w = s.weights
        c = np.zeros((len(TRACKED), N_STATES))
        for row, idx in enumerate(TRACKED):
            c[row, idx] = 1.0
        q_diag = np.tile([w.radius, w.radial_speed, w.rate, w.separation], np_)
        r_diag = np.tile([w.u_radial, w.u_angular], nc)
        g = np.concatenate([c @ gam[k] for k in range(np_)])  # (Ny, n_z)
        f = np.concatenate([c @ phi[k] for k in range(np_)])  # (Ny, nx)
        l = np.concatenate([c @ lam[k] for k in range(np_)])  # (Ny,)
        self.p = 2.0 * (g.T @ (q_diag[:, None] * g) + np.diag(r_diag))
        h = 2.0 * g.T * q_diag[None, :]  # (n_z, Ny): q = h @ (y_free - y_ref)
        y_radius = np.tile([1.0, 0.0, 0.0, 0.0], np_)  # y_ref per unit radius reference
        y_rate = np.tile([0.0, 0.0, 1.0, 0.0], np_)  # y_ref per unit rate reference
        # Everything that changes per step is affine in the parameter vector
        # p = [x0 (5), w, R_ref, w_ref, d1, d2].  Each constraint row is
        # ``|a_i z - c_i| <= half_i``; one matvec gives q and every centre c:
        #   q       = h @ (f x0 + l w - y_radius R_ref - y_rate w_ref)
        #   c_input = d, per move                               (net input v = u + d)
        #   c_rd    = -(phi[:, RDOT] x0 + lam[:, RDOT] w)       (minus rdot's free response)
        # and half is u_max on the input rows, the radial-speed bound on the others.  The same matvec
        # also gives the unconstrained optimum z* = -P^-1 q (``free``), its constraint rows a z* and
        # its displacements (``free_kept``, ``cell_kept``): in steady flight that is the whole step.
        self.free = -np.linalg.inv(self.p)
        self.a = np.vstack([np.eye(self.n_z), gam[:, RDOT, :]])
        self.param_x = slice(0, N_STATES)
        self.param_w, self.param_radius, self.param_rate = N_STATES, N_STATES + 1, N_STATES + 2
        self.param_d = slice(N_STATES + 3, N_STATES + 3 + N_INPUTS)
        n_param = N_STATES + 3 + N_INPUTS
        self._param_rest = slice(self.param_w, n_param)  # w, R_ref, w_ref, d1, d2 in this order (``load``)
        assert (self.param_w, self.param_radius, self.param_rate, self.param_d.start) == (5, 6, 7, 8)
        n_rows = self.n_z + np_
        # Checking a plan against a cell: the predicted displacements from now, r_k - r_0 and
        # theta_k - theta_0 (k = 1..Np), are affine in [x0, z, w]: one matvec.
        self.disp_x, self.disp_z, self.disp_w = slice(0, N_STATES), slice(N_STATES, N_STATES + self.n_z), N_STATES + self.n_z
        disp = self._disp_map = displacement_map(phi, gam, lam)
        self._disp_in = np.zeros(N_STATES + self.n_z + 1)

        lim = s.limits
        self._decel_s = np.arange(1, np_ + 1) * s.dt_s  # times u1_max - |d1|: the relaxed bound's decrease
        self._half = np.empty(n_rows)
        self._half[self.rows_input] = np.tile([lim.u_radial_m_s2, lim.u_angular_rad_s2], nc)
        self._half[self.rows_radial_speed] = lim.radial_speed_m_s
        nominal_half = self._half.copy()
        self._relaxed = False  # whether _half holds a relaxed radial-speed bound
        self._lower = np.empty(n_rows)
        self._upper = np.empty(n_rows)

        rows = _Rows()
        self._rows_q = rows.take(self.n_z)
        self._rows_centre = rows.take(n_rows)
        self._rows_free_plan = rows.take(self.n_z)
        # What the free plan's checks read, as Python floats (``tolist``: a dozen numbers are
        # checked faster in Python than numpy calls them): its constraint rows' (a z* - c) / half
        # at the unrelaxed bounds (kept: all within +-1), and its displacements dr_k, dth_k.
        self._rows_free_checks = rows.take(n_rows + 2 * np_)
        self._checks_bounds = slice(0, n_rows)
        self._checks_dr = slice(n_rows, n_rows + np_)
        self._checks_dth = slice(n_rows + np_, n_rows + 2 * np_)
        m = np.zeros((rows.n, n_param))
        m_q = m[self._rows_q]
        m_q[:, self.param_x] = h @ f
        m_q[:, self.param_w] = h @ l
        m_q[:, self.param_radius] = -h @ y_radius
        m_q[:, self.param_rate] = -h @ y_rate
        centre = m[self._rows_centre]
        centre[self.rows_input, self.param_d] = np.tile(np.eye(N_INPUTS), (nc, 1))
        centre[self.rows_radial_speed, self.param_x] = -phi[:, RDOT, :]
        centre[self.rows_radial_speed, self.param_w] = -lam[:, RDOT]
        free_plan = m[self._rows_free_plan]
        free_plan[:] = self.free @ m_q
        checks = m[self._rows_free_checks]
        checks[self._checks_bounds] = (self.a @ free_plan - centre) / nominal_half[:, None]
        disp_free = disp[:, self.disp_z] @ free_plan
        disp_free[:, self.param_x] += disp[:, self.disp_x]
        disp_free[:, self.param_w] += disp[:, self.disp_w]
        checks[self._checks_dr.start : self._checks_dth.stop] = disp_free
        self._affine = m
        self._param = np.zeros(n_param)
        self._both = np.empty(rows.n)
        self.q = self._both[self._rows_q]  # views of the matvec's output: q of the QP loaded last
        self._centre = self._both[self._rows_centre]
        self.free_plan = self._both[self._rows_free_plan]  # the last ``vectors``' unconstrained optimum
        self._free_checks = self._both[self._rows_free_checks]
        self._t_list = self.t_s.tolist()
        self._cell_disp = np.empty(2 * np_)  # a plan's dr_k, dth_k (``cell_kept``)
        self._free_lists: list[float] | None = None  # the free checks as floats (``free_kept``), None until then
        self._gam_r, self._gam_theta = gam[:, R, :], gam[:, THETA, :]
        self._phi_r, self._phi_theta = phi[:, R, :], phi[:, THETA, :]
        self._lam_r, self._lam_theta = lam[:, R], lam[:, THETA]

    def move(self, j: int) -> slice:
        return slice(N_INPUTS * j, N_INPUTS * (j + 1))

    def radial_speed_bound(self, rdot0_m_s: float, d_radial_m_s2: float = 0.0) -> np.ndarray:
        """|rdot_k| bound per predicted step (relaxed only when already exceeded).

        The relaxed bound falls at the net deceleration the limits leave with
        the radial disturbance ``d_radial_m_s2`` against it.
        """
        lim = self.settings.limits
        decel_m_s2 = max(lim.u_radial_m_s2 - abs(d_radial_m_s2), 0.0)
        return np.maximum(lim.radial_speed_m_s, abs(rdot0_m_s) - decel_m_s2 * self._decel_s)

    def vectors(
        self, x0: np.ndarray, ref: MpcReference, disturbance: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(q, l, u) of the QP for this state, reference and input disturbance [d1, d2].

        The QP's variable is the net input ``v = u + d``; q, l and u are reused
        buffers.  None when any input is NaN or infinite (the matrices are
        fixed and finite, so otherwise q, l and u are finite).  ``load`` then ``bounds``.
        """
        if not self.load(x0, ref, disturbance):
            return None
        lower, upper = self.bounds()
        return self.q, lower, upper

    def load(self, x0: np.ndarray, ref: MpcReference, disturbance: np.ndarray) -> bool:
        """Take this step's parameters: q (``vectors``) and the free optimum (``free_plan``,
        ``free_kept``) follow from one matvec; the bounds (``bounds``) only when asked for.
        False when any input is NaN or infinite."""
        p = self._param
        p[self.param_x] = x0
        d1, d2 = disturbance.tolist()
        p[self._param_rest] = (ref.neighbour_rate_rad_s, ref.radius_m, ref.rate_rad_s, d1, d2)  # one assignment: w, R, w_ref, d
        if not math.isfinite(sum(p.tolist())):  # one sum catches NaN and inf anywhere
            return False
        np.dot(self._affine, p, out=self._both)
        self._free_lists = None  # of the QP loaded before
        rdot0 = float(x0[RDOT])
        if abs(rdot0) > self.settings.limits.radial_speed_m_s:  # relaxed (else the bound is the limit)
            self._half[self.rows_radial_speed] = self.radial_speed_bound(rdot0, float(disturbance[U_RADIAL]))
            self._relaxed = True
        elif self._relaxed:
            self._half[self.rows_radial_speed] = self.settings.limits.radial_speed_m_s
            self._relaxed = False
        return True

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(l, u) of the QP ``load``ed last (reused buffers)."""
        np.subtract(self._centre, self._half, out=self._lower)
        np.add(self._centre, self._half, out=self._upper)
        return self._lower, self._upper

    def cell_rows(self, x0: np.ndarray, w_rad_s: float, cell) -> tuple[np.ndarray, np.ndarray] | None:
        """The rows ``coef @ z <= upper`` (without the slacks) that keep the plan in ``cell``.

        ``cell`` is a ``companion.control.separation.Cell``; teammate p's row for predicted
        step k is row ``p * Np + k``: coef (K*Np, n_z), upper (K*Np,).  None when not finite.
        """
        k = len(cell)
        a = np.asarray(cell.radial, dtype=float)
        c = np.asarray(cell.along, dtype=float) * float(x0[R])  # along the track: metres per radian
        room = np.asarray(cell.room_m, dtype=float)
        rate = np.asarray(cell.rate_rad_s, dtype=float)
        free_r = self._phi_r @ x0 + self._lam_r * w_rad_s - x0[R]  # (Np,): displacements with no input
        free_th = self._phi_theta @ x0 + self._lam_theta * w_rad_s - x0[THETA]
        coef = a[:, None, None] * self._gam_r[None] + c[:, None, None] * self._gam_theta[None]
        upper = room[:, None] - a[:, None] * free_r[None] - c[:, None] * (free_th[None] - rate[:, None] * self.t_s[None])
        if cell.closing_m_s:  # half-planes of teammates that do not give way, coming at the vehicle
            upper = upper - np.asarray(cell.closing_m_s, dtype=float)[:, None] * self.t_s[None]
        upper = upper.reshape(-1)
        if not math.isfinite(float(upper.sum() + c.sum() + a.sum())):
            return None
        return coef.reshape(k * self.settings.horizon, self.n_z), upper

    def free_kept(self) -> bool:
        """Whether the unconstrained optimum of the last ``vectors`` (``free_plan``) keeps every bound:
        then it is the QP's optimum, exactly.  NaN: not kept."""
        checks = self._free_lists = self._free_checks.tolist()  # also for ``cell_kept`` with the free plan
        if self._relaxed:  # the radial-speed bound is not the one the checks are scaled by
            return bool(np.less_equal(np.abs(self.a @ self.free_plan - self._centre), self._half).all())
        # inf: not kept.  (A NaN, only after an overflow, max() may skip: solve's check of the plan catches it.)
        return max(map(abs, checks[self._checks_bounds])) <= 1.0

    def cell_kept(self, x0: np.ndarray, w_rad_s: float, cell, plan: np.ndarray | None = None) -> bool:
        """Whether ``plan`` keeps every row of ``cell`` (finite, within 1e-9 m): then it is the optimum with the cell too.

        The cheap test ``cell_qp`` makes first, nearly always true in flight; the same rows as
        ``cell_rows`` (rounded differently) without building them, in Python floats (a few dozen
        multiply-adds are faster there than numpy's calls).  ``plan`` None: ``free_plan``, whose
        displacements ``vectors``' matvec gave already (after ``free_kept``).  False when anything
        is not finite: ``cell_rows`` then says so.
        """
        if plan is None:
            checks = self._free_lists if self._free_lists is not None else self._free_checks.tolist()
            dr, dth = checks[self._checks_dr], checks[self._checks_dth]
        else:
            v = self._disp_in
            v[self.disp_x] = x0
            v[self.disp_z] = plan
            v[self.disp_w] = w_rad_s
            disp = np.dot(self._disp_map, v, out=self._cell_disp).tolist()
            np_ = self.settings.horizon
            dr, dth = disp[:np_], disp[np_:]
        if not math.isfinite(sum(dr) + sum(dth)):
            return False
        r0 = float(x0[R])
        t_k = self._t_list
        # A bound first: with w_p = w0 + dw_p, a dr_k + b r0 (dth_k - w_p t_k) + c t_k is at most
        # |a| max|dr| + |b| r0 (max|dth - w0 t| + |dw_p| t_max) + |c| t_max.  Within the room, the
        # half-plane is kept at every step (for teammates not near, in flight nearly all); else exactly.
        w0 = cell.rate_rad_s[0]
        dr_max = max(map(abs, dr))
        turn_max = max([abs(y - w0 * t) for y, t in zip(dth, t_k)])
        t_max, inf = t_k[-1], math.inf
        for a, b, w, room, c in zip(cell.radial, cell.along, cell.rate_rad_s, cell.room_m, cell.closing_m_s or (0.0,) * len(cell)):
            b_m = b * r0  # metres along the track per radian
            if abs(a) * dr_max + abs(b_m) * (turn_max + abs(w - w0) * t_max) + abs(c) * t_max <= room + 1e-9 and room < inf:
                continue
            c_t = c - b_m * w
            over = max([a * x + b_m * y + c_t * t for x, y, t in zip(dr, dth, t_k)]) - room
            if not (over <= 1e-9 and over > -inf and room < inf):  # NaN fails the first
                return False
        return True

    def cell_qp(self, x0: np.ndarray, ref: MpcReference, disturbance: np.ndarray, cell, q: np.ndarray,
                lower: np.ndarray, upper: np.ndarray, plan: np.ndarray) -> tuple[np.ndarray, np.ndarray, str] | None:
        """The plan (moves, slacks, status) of the QP with ``cell``, from a plan that keeps the other rows.

        ``q``, ``lower``, ``upper`` are this step's ``vectors``; ``plan`` their solution.  When
        ``plan`` already keeps the cell's rows it is the optimum (slacks 0) and is returned as it is
        (the caller asks ``cell_kept`` first, the cheap test; this is the exact one on the rows).
        None when the cell is not finite.
        """
        rows = self.cell_rows(x0, ref.neighbour_rate_rad_s, cell)
        if rows is None:
            return None
        coef, cap = rows
        k, np_, nz = len(cell), self.settings.horizon, self.n_z
        over = (coef @ plan - cap).reshape(k, np_).max(axis=1)
        if float(over.max()) <= 1e-9:
            return plan, np.zeros(k), "solved"
        # min 1/2 z'Hz + g'z over z = [moves, slacks], G z <= h: the base rows both ways, the cells, s >= 0
        h_mat = np.zeros((nz + k, nz + k))
        h_mat[:nz, :nz] = self.p
        h_mat[nz:, nz:] = SLACK_QUADRATIC * np.eye(k)
        g = np.concatenate([q, np.full(k, self.violation_weight)])
        a_base = np.hstack([self.a, np.zeros((self.a.shape[0], k))])
        a_cell = np.hstack([coef, -np.kron(np.eye(k), np.ones((np_, 1)))])
        a_slack = np.hstack([np.zeros((k, nz)), -np.eye(k)])
        gm = np.vstack([a_base, -a_base, a_cell, a_slack])
        hv = np.concatenate([upper, -lower, cap, np.zeros(k)])
        slack0 = np.maximum(over, 0.0)
        z0 = np.concatenate([plan, slack0])
        # start on each teammate's worst row (slack > 0) or its slack's bound (slack 0): independent rows
        n_base = 2 * self.a.shape[0]
        worst = (coef @ plan - cap).reshape(k, np_).argmax(axis=1)
        start = [n_base + p * np_ + int(worst[p]) if slack0[p] > 0.0 else n_base + k * np_ + p for p in range(k)]
        z, status = qp.active_set(h_mat, g, gm, hv, z0, start)
        return z[:nz], z[nz:], status

    def safe_output(self, x0: np.ndarray, status: str, disturbance: np.ndarray | None = None) -> MpcSolution:
        """Defined output when no valid solution exists: brake radially, keep the rate.

        Net of the input disturbance when it is given and finite, always within the limits.
        """
        lim = self.settings.limits
        d1, d2 = (0.0, 0.0) if disturbance is None else (float(disturbance[U_RADIAL]), float(disturbance[U_ANGULAR]))
        if not (math.isfinite(d1) and math.isfinite(d2)):
            d1 = d2 = 0.0
        u1 = -float(x0[RDOT]) / 1.0 - d1  # remove the radial speed over ~1 s
        u1 = min(max(u1, -lim.u_radial_m_s2), lim.u_radial_m_s2) if math.isfinite(u1) else 0.0
        u2 = min(max(-d2, -lim.u_angular_rad_s2), lim.u_angular_rad_s2)
        return MpcSolution(u1, u2, ok=False, status=status)


class FastMpc:
    """The production path: OSQP set up once, vectors updated, warm-started."""

    def __init__(self, settings: MpcSettings, violation_weight: float = 1.0e4, free_optimum: bool = True) -> None:
        import osqp  # local, as scipy: ``import companion.control.mpc`` stays light (the daemon loads them once engaged)
        import scipy.sparse as sp

        self._osqp = osqp
        self.problem = MpcProblem(settings, violation_weight)
        pr = self.problem
        sol = settings.solver
        self._no_disturbance = np.zeros(N_INPUTS)
        vecs = pr.vectors(np.zeros(N_STATES), MpcReference(0.0, 0.0, 0.0), self._no_disturbance)
        assert vecs is not None
        q0, l0, u0 = vecs
        self._solver = osqp.OSQP()
        self._solver.setup(
            sp.triu(sp.csc_matrix(pr.p), format="csc"),
            q0,
            sp.csc_matrix(pr.a),
            l0,
            u0,
            verbose=False,
            warm_starting=True,
            polishing=sol.polishing,
            eps_abs=sol.eps_abs,
            eps_rel=sol.eps_rel,
            max_iter=sol.max_iter,
        )
        # The extension's solver object under the public wrapper: its ``update``/``solve`` cost
        # ~40 us a step in Python (a constant lookup through importlib per bound, a namespace of
        # every info field per solve) around a ~10 us C solve.  Called directly, as they do:
        # the bounds clamped to +-OSQP_INFTY, the vectors set, the status read every solve.
        # The wrapper keeps it as ``_solver`` (osqp 1.x, private): used when it has what is called
        # here, else the public API (the same answers, ~40 us slower; tests/unit/test_mpc.py checks both).
        ext = getattr(self._solver, "_solver", None)
        self._ext = ext if all(hasattr(ext, a) for a in ("update_data_vec", "solve", "info", "solution")) else None
        self._infinity = float(osqp.constant("OSQP_INFTY"))
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        self.failures: Counter[str] = Counter()
        self.solves = 0
        # The QP's unconstrained optimum is -P^-1 q (``MpcProblem.free_plan``): when it keeps every
        # bound (in steady flight nearly always) it is the QP's optimum, exactly: OSQP is not called
        # (``free_solves``; ``free_optimum`` False: OSQP every step, for the tests and benchmarks).
        # Its last such plan warm-starts OSQP's next solve (duals 0: no bound was active).
        self.free_optimum = free_optimum
        self._free_plan: np.ndarray | None = None
        self._zero_duals = np.zeros(pr.a.shape[0])
        self.free_solves = 0
        self.last_plan: np.ndarray | None = None  # z of the last successful solve
        self._first_move = pr.move(0)  # the move applied now

    def solve(self, x0: np.ndarray, ref: MpcReference, disturbance: np.ndarray | None = None, cell=None) -> MpcSolution:
        """The applied input for state ``x0``; ``disturbance`` is [d1, d2] in the input units (default 0);
        ``cell``: the vehicle's separation cell (``companion.control.separation.Cell``) or None."""
        self.solves += 1
        d = self._no_disturbance if disturbance is None else disturbance
        pr = self.problem
        if not pr.load(x0, ref, d):
            return self._fail(x0, "non_finite_input", d)
        q = pr.q
        free = self.free_optimum and pr.free_kept()
        if free:  # every bound kept
            self.free_solves += 1
            x = self._free_plan = pr.free_plan.copy()
            lower = upper = None
        else:
            # Update the vectors (bounds clamped as OSQP.update does), warm-started solve, status checked every time.
            lower, upper = pr.bounds()
            np.maximum(lower, -self._infinity, out=lower)
            np.minimum(upper, self._infinity, out=upper)
            ext = self._ext
            if self._free_plan is not None:  # the steps since OSQP last ran were the free optimum
                (ext or self._solver).warm_start(x=self._free_plan, y=self._zero_duals)
                self._free_plan = None
            if ext is not None:
                ext.update_data_vec(q, lower, upper)
                ext.solve()
                info = ext.info
                x = ext.solution.x  # a fresh copy each time
            else:
                self._solver.update(q=q, l=lower, u=upper)
                res = self._solver.solve(raise_error=False)
                info, x = res.info, res.x
            if info.status_val != self._solved:
                return self._fail(x0, str(info.status).lower().replace(" ", "_"), d)
        xs = x.tolist()
        if not math.isfinite(sum(xs)):
            return self._fail(x0, "non_finite_solution", d)
        violation = 0.0
        # A plan that keeps the cell is the optimum with it too (nearly always, in flight): checked here
        # without cell_qp's slacks.
        if cell is not None and len(cell) and not pr.cell_kept(x0, ref.neighbour_rate_rad_s, cell, None if free else x):
            if lower is None or upper is None:
                lower, upper = pr.bounds()
            res = pr.cell_qp(x0, ref, d, cell, q, lower, upper, x)
            if res is None:
                return self._fail(x0, "non_finite_input", d)
            x, slacks, cell_status = res
            if cell_status != "solved":
                self.failures[f"cell_{cell_status}"] += 1  # still feasible: the best plan found
            violation = max(float(slacks.max()), 0.0)
            xs = x.tolist()
        self.last_plan = x  # in net inputs v = u + d (x is the solver's copy, or cell_qp's own array)
        lim = pr.settings.limits
        v1, v2 = xs[self._first_move]
        d1, d2 = d.tolist()
        # Applied = net - disturbance.  The solver meets the box to its
        # tolerance; the sent value meets it exactly.
        u1 = min(max(v1 - d1, -lim.u_radial_m_s2), lim.u_radial_m_s2)
        u2 = min(max(v2 - d2, -lim.u_angular_rad_s2), lim.u_angular_rad_s2)
        return MpcSolution(u1, u2, ok=True, status="solved", cell_violation_m=violation)

    def _fail(self, x0: np.ndarray, status: str, disturbance: np.ndarray) -> MpcSolution:
        self.failures[status] += 1
        # Primal *and* dual: the duals of a failed solve on an absurd state (1e20 m) are
        # absurd too, and warm-started from them every later solve failed as well.
        self._solver.warm_start(x=np.zeros(self.problem.n_z), y=np.zeros(self.problem.a.shape[0]))
        self._free_plan = None
        return self.problem.safe_output(x0, status, disturbance)
