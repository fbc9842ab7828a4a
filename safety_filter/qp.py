"""The per-UAV quadratic programs: one fixed layout, a persistent OSQP bank, a qpsolvers path.

Every UAV solves the same small QP in the variables ``x = (z, s_sep, s_env)``::

    minimise    |z - z_ref|^2 + rho1 (s_sep + c s_env) + rho2 (s_sep^2 + s_env^2)
    subject to  z_lo <= z <= z_hi                       (the rate box, hard)
                s_sep >= 0,  s_env >= 0
                a_k . z + s_env >= b_k                  (envelope rows)
                a_k . z + s_sep >= b_k                  (separation, obstacle, geofence rows)

with ``c >= 1`` the priority of the envelope over separation, where ``z`` are the weighted
accelerations (along-track, lateral, normal) that the virtual controls (V', chi', gamma')
produce, and every row is normalised so that a slack is measured in m/s^2. The slack vector
has one entry per group of rows: the penalty is linear (L1) over the groups and, within a group,
one slack bounds every row's violation (an L-infinity relaxation, which keeps the QP at five
variables whatever the number of neighbours; its price is that a hopeless row relaxes its
group-mates by as much, which the filter limits by capping every row at what the rate box can
reach). The linear term is an exact penalty: the slack is zero whenever the hard QP is feasible,
for rho1 above the sum of the group's multipliers; the quadratic term keeps the problem strictly
convex (the request of CBF-library users for an exact, linear slack penalty; see
docs/references.md, "Exact slack penalty").

:class:`QPLayout` fixes the row order and the sparsity of ``A`` once, so each UAV's solver is
set up once and then only updated in place: unused rows keep their place with zero coefficients
and an infinite lower bound. :class:`OSQPBank` holds one warm-started OSQP solver per UAV
(polishing off: OSQP prints "Polishing not needed" when polishing is on, even when quiet), and
hands it each QP equilibrated as OSQP's own Ruiz scaling would (:meth:`QPLayout.equilibration`:
column and cost scales fixed once, each QP's rows at unit norm) rather than letting OSQP re-run
the scaling inside every update.
:class:`QpsolversBank` hands the same QP, with the unused rows dropped, to any backend of
:mod:`qpsolvers` by name.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .kernels import INF, N_QP_VARS, csc_values, equilibrate


N_VARS = N_QP_VARS
Z = slice(0, 3)
S_SEP, S_ENV = 3, 4


def ruiz_equilibration(p: np.ndarray, q: np.ndarray, a: np.ndarray, passes: int = 10,
                       bounds: tuple[float, float] = (1e-4, 1e4)):
    """OSQP's modified Ruiz equilibration of ``min 1/2 x'Px + q'x s.t. l <= Ax <= u`` (dense inputs).

    Each pass scales every column of the KKT matrix ``[[P, A'], [A, 0]]`` by the inverse square
    root of its infinity norm (``D`` on the variables, ``E`` on the constraints), then scales the
    cost by the inverse of the larger of the mean column norm of ``P`` and ``|q|_inf`` (``c``);
    norms are capped at ``bounds[1]``, and a norm below ``bounds[0]`` leaves its factor at 1. This is Algorithm 2
    of Stellato et al., "OSQP: an operator splitting solver for quadratic programs" (2020), as
    OSQP's ``scale_data`` implements it with ``scaling`` passes.

    Returns
    -------
    d (n,), e (m,), c : the equilibrated problem is ``c D P D``, ``c D q``, ``E A D``, ``E l``,
        ``E u``; its solution ``x~`` gives ``x = D x~``.
    """
    p, q, a = np.array(p, float), np.array(q, float), np.array(a, float)
    lo_b, hi_b = bounds
    d, e, c = np.ones(p.shape[0]), np.ones(a.shape[0]), 1.0

    def limit(norm):  # OSQP's limit_scaling: a norm below the lower bound scales by 1
        return np.where(norm < lo_b, 1.0, np.minimum(norm, hi_b))

    for _ in range(passes):
        d_pass = 1.0 / np.sqrt(limit(np.maximum(np.abs(p).max(axis=0), np.abs(a).max(axis=0, initial=0.0))))
        e_pass = 1.0 / np.sqrt(limit(np.abs(a).max(axis=1, initial=0.0)))
        p = d_pass[:, None] * p * d_pass[None, :]
        a = e_pass[:, None] * a * d_pass[None, :]
        q = d_pass * q
        d, e = d * d_pass, e * e_pass
        c_pass = 1.0 / float(limit(np.array(max(np.abs(p).max(axis=0).mean(), np.abs(q).max()))))
        p, q, c = p * c_pass, q * c_pass, c * c_pass
    return d, e, c


@dataclass(frozen=True)
class Equilibration:
    """How OSQP is handed the filter's QPs: ``x = col * x~``, each row at unit norm, cost scale ``cost``.

    ``col`` (5,) and ``cost`` are fixed; the row scales are computed for every QP from its own
    values (:func:`safety_filter.kernels.equilibrate`): ``E_i = 1 / max_j |A_ij col_j|``.
    ``entry_row`` and ``entry_col`` give, for every stored entry of :meth:`QPLayout.pattern`,
    its row and the scale of its column.
    """

    col: np.ndarray
    cost: float
    entry_row: np.ndarray
    entry_col: np.ndarray


@dataclass(frozen=True)
class QPLayout:
    """Row layout of the QP: 3 box rows, 2 slack rows, then the barrier rows.

    Barrier rows run ``n_env`` envelope rows, then ``n_sep`` separation rows, ``n_obs`` obstacle
    rows and ``n_geo`` geofence rows. Columns 0-2 (``z``) are dense over the box row of their own
    and every barrier row; column 3 (``s_sep``) covers its slack row and the separation, obstacle
    and geofence rows, column 4 (``s_env``) its slack row and the envelope rows.
    """

    n_env: int
    n_sep: int
    n_obs: int
    n_geo: int

    @property
    def n_barrier(self) -> int:
        return self.n_env + self.n_sep + self.n_obs + self.n_geo

    @property
    def n_rows(self) -> int:
        return 5 + self.n_barrier

    @property
    def first_barrier(self) -> int:
        return 5

    def pattern(self) -> sp.csc_matrix:
        """The constraint matrix with ones wherever an entry may be non-zero (sorted CSC)."""
        nb = self.n_barrier
        brow = np.arange(5, 5 + nb)
        rows, cols = [], []
        for c in range(3):
            rows.append(np.concatenate(([c], brow)))
            cols.append(np.full(1 + nb, c))
        soft_sep = brow[self.n_env:]
        rows.append(np.concatenate(([S_SEP], soft_sep)))
        cols.append(np.full(1 + len(soft_sep), S_SEP))
        soft_env = brow[:self.n_env]
        rows.append(np.concatenate(([S_ENV], soft_env)))
        cols.append(np.full(1 + len(soft_env), S_ENV))
        r, c = np.concatenate(rows), np.concatenate(cols)
        a = sp.csc_matrix((np.ones(len(r)), (r, c)), shape=(self.n_rows, N_VARS))
        a.sort_indices()
        return a

    def values(self, rows_z: np.ndarray) -> np.ndarray:
        """CSC values (N, nnz) of ``A`` for barrier rows ``rows_z`` (N, n_barrier, 3), in :meth:`pattern` order.

        Filled by :func:`safety_filter.kernels.csc_values`, as the filter's own kernel fills them.
        """
        rows_z = np.ascontiguousarray(rows_z, dtype=np.float64)
        nb = self.n_barrier
        out = np.empty((len(rows_z), 3 * (1 + nb) + (1 + nb - self.n_env) + (1 + self.n_env)))
        csc_values(rows_z, out)
        return out

    def bounds(self, z_lo: np.ndarray, z_hi: np.ndarray, b: np.ndarray):
        """Lower and upper bounds (N, n_rows) from the box (N, 3) and the barrier rows' ``b`` (N, n_barrier)."""
        n = len(z_lo)
        lower = np.empty((n, self.n_rows))
        upper = np.full((n, self.n_rows), INF)
        lower[:, :3] = z_lo
        upper[:, :3] = z_hi
        lower[:, 3:5] = 0.0
        lower[:, 5:] = np.maximum(b, -INF)
        return lower, upper

    def cost_matrix(self, slack_quadratic: float) -> sp.csc_matrix:
        """``P`` of ``1/2 x' P x``: 2 for each z, ``2 rho2`` for each slack (constant)."""
        return sp.diags([2.0, 2.0, 2.0, 2.0 * slack_quadratic, 2.0 * slack_quadratic]).tocsc()

    def linear_cost(self, z_ref: np.ndarray, slack_linear: float, envelope_priority: float = 1.0) -> np.ndarray:
        """``q`` (N, 5): ``-2 z_ref``, ``rho1`` for ``s_sep`` and ``envelope_priority * rho1`` for ``s_env``."""
        q = np.empty((len(z_ref), N_VARS))
        q[:, Z] = -2.0 * z_ref
        q[:, S_SEP] = slack_linear
        q[:, S_ENV] = envelope_priority * slack_linear
        return q

    def equilibration(self, slack_quadratic: float, slack_linear: float = 0.0,
                      envelope_priority: float = 1.0) -> Equilibration:
        """The Ruiz equilibration (:func:`ruiz_equilibration`) of this layout's QPs: fixed column
        and cost scales, and each QP's rows scaled to unit norm.

        The column and cost scales come from :meth:`pattern` (each ``z`` entry 1, the largest a
        unit row can hold), :meth:`cost_matrix` and the slack entries of :meth:`linear_cost`
        (``|q|`` is the slacks' penalty, whatever the reference): on the recorded QPs of
        ``benchmarks/bench_filter.py``, Ruiz's scaling of every QP gives these same column and
        cost scales. Only the row scales differ from QP to QP, with the largest entry of each
        row; they are computed when each QP is handed over, at a few nanoseconds per entry.
        OSQP would otherwise recompute all of it inside every update of ``A`` (about 7 of a 50
        microsecond solve); ``benchmarks/bench_osqp_equilibration.py`` compares the two on the
        same QPs (time, iterations, distance to the exact optimum).
        """
        a = self.pattern()
        d, _, c = ruiz_equilibration(self.cost_matrix(slack_quadratic).toarray(),
                                     self.linear_cost(np.zeros((1, 3)), slack_linear, envelope_priority)[0],
                                     a.toarray())
        cols = np.repeat(np.arange(N_VARS), np.diff(a.indptr))
        return Equilibration(col=d, cost=float(c), entry_row=a.indices.astype(np.intp), entry_col=d[cols])


def osqp_settings(eps_abs: float = 1e-3, eps_rel: float = 1e-3, max_iter: int = 4000, scaling: int = 10) -> dict:
    """The OSQP settings of the filter: quiet, polishing off, warm-started.

    ``rho`` starts at 1 (the rows are unit vectors in m/s^2), ``sigma`` is OSQP's default,
    termination is checked every 5 iterations and ``scaling`` Ruiz passes run inside OSQP
    (:class:`OSQPBank` passes 0 and hands OSQP an equilibrated QP, with the cost scale in
    ``rho`` and ``sigma``); osqp >= 1.0 calls the polishing switch ``polishing``.
    """
    import osqp

    major = int(str(getattr(osqp, "__version__", "1")).split(".")[0] or 1)
    return {"verbose": False, ("polishing" if major >= 1 else "polish"): False, "warm_starting": True,
            "eps_abs": eps_abs, "eps_rel": eps_rel, "max_iter": max_iter, "check_termination": 5,
            "scaling": scaling, "adaptive_rho": True, "rho": 1.0, "sigma": 1e-6}


OSQP_STATUS = {1: "solved", 2: "solved inaccurate", 3: "primal infeasible", 4: "primal infeasible inaccurate",
               5: "dual infeasible", 6: "dual infeasible inaccurate", 7: "maximum iterations reached",
               8: "run time limit reached", 9: "problem non convex", 10: "interrupted", 11: "unsolved"}
OSQP_OK = (1, 2)
DATA_REJECTED = 0
"""Status of a QP whose data OSQP refused in its update (a lower bound above its upper bound)."""
OSQP_STATUS[DATA_REJECTED] = "problem data rejected (a lower bound above its upper bound)"


class OSQPBank:
    """One persistent OSQP solver per UAV, set up once on :class:`QPLayout`'s fixed sparsity.

    Each step every UAV's solver is updated in place (``q``, bounds, the values of ``A``) and
    re-solved from its previous solution (warm start); a solve that fails is retried once from a
    cold start with the initial step size, since a stale warm start can stall ADMM on these
    small degenerate QPs. Quiet: ``verbose`` and polishing off.
    The bank talks to OSQP's compiled solver object directly when the installed wrapper exposes
    it (osqp >= 1.0): the public ``OSQP.solve`` of osqp 1.x spends some 20 microseconds per
    call in Python (a deprecation warning and a copy of the info record), more than the solve.
    """

    def __init__(self, layout: QPLayout, count: int, slack_quadratic: float, eps_abs: float = 1e-5,
                 eps_rel: float = 1e-5, max_iter: int = 4000, slack_linear: float = 0.0,
                 envelope_priority: float = 1.0):
        self.layout = layout
        self.name = "osqp"
        self.wants_csc = True
        """The bank takes the CSC values of ``A`` (:meth:`QPLayout.values`), not the rows."""
        self.ok_codes = np.array(OSQP_OK)
        """The status codes of a usable solution."""
        eq = layout.equilibration(slack_quadratic, slack_linear, envelope_priority)
        self.equilibration = eq
        # ADMM on the cost scaled by c with step sizes (rho, sigma) has the same iterates as ADMM
        # on the unscaled cost with (rho / c, sigma / c), its duals divided by c (Stellato et al.
        # 2020, sec. 5.1). Folding c into the steps keeps OSQP's residuals, and so its
        # tolerances, in the QP's own units (up to the row and column scales, 0.3-4), as OSQP's
        # own unscaled termination checks them.
        self.settings = osqp_settings(eps_abs, eps_rel, max_iter, scaling=0)
        self.settings["rho"] /= eq.cost
        self.settings["sigma"] /= eq.cost
        self._p = sp.diags(eq.col**2 * layout.cost_matrix(slack_quadratic).diagonal()).tocsc()
        lower, upper = layout.bounds(np.full((1, 3), -1.0), np.full((1, 3), 1.0),
                                     np.full((1, layout.n_barrier), -INF))
        self._a = layout.pattern()
        _, lower, upper, values = self.solver_data(np.zeros((1, N_VARS)), lower, upper, self._a.data[None, :])
        self._a.data = values[0]
        self._l0, self._u0 = lower[0], upper[0]
        self.solvers = [self.new_solver() for _ in range(count)]
        self._raw = [getattr(s, "_solver", None) for s in self.solvers]
        self._fast = all(r is not None and hasattr(r, "update_data_vec") for r in self._raw)
        self._info = [r.info for r in self._raw] if self._fast else []
        self.rho = self.settings["rho"]
        self._x0 = np.zeros(N_VARS)
        self._y0 = np.zeros(layout.n_rows)
        self.retries = 0
        """Cold retries after a failed warm-started solve (each counted in that UAV's solve time)."""

    def new_solver(self):
        """A fresh OSQP solver set up, as each of the bank's, on the equilibrated layout."""
        import osqp

        s = osqp.OSQP()
        s.setup(P=self._p, q=np.zeros(N_VARS), A=self._a, l=self._l0, u=self._u0, **self.settings)
        return s

    def solver_data(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, ax: np.ndarray):
        """The QPs as :meth:`solve` takes them: ``q`` (M, 5), the bounds (M, 5 + R) and the values of
        ``A`` (M, nnz, :meth:`QPLayout.values`), equilibrated (new arrays).

        The filter's kernel writes its QPs so directly (:func:`safety_filter.kernels.qp_rows`).
        """
        q, lower, upper, ax = (np.array(v, dtype=np.float64, order="C") for v in (q, lower, upper, ax))
        eq = self.equilibration
        equilibrate(q, lower, upper, ax, eq.col, eq.entry_row, eq.entry_col)
        return q, lower, upper, ax

    def solve(self, idx: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, ax: np.ndarray):
        """Solve the QPs of UAVs ``idx`` (data rows aligned with ``idx``), given as :meth:`solver_data` makes them.

        Returns ``x`` (len(idx), 5) in the QP's own coordinates (not equilibrated), the status
        codes, and the wall time of each UAV's update and solve [s].
        """
        m = len(idx)
        clock = time.perf_counter
        if self._fast:
            raw, infos = self._raw, self._info
            ok_codes = OSQP_OK
            x = np.empty((m, N_VARS))
            # one lean pass in plain Python: its own cost is per UAV, beside a ~20 us update and solve
            codes, spent = [0] * m, [0.0] * m
            for r, i in enumerate(idx.tolist()):
                s, info = raw[i], infos[i]
                t0 = clock()
                if (s.update_data_vec(q=q[r], l=lower[r], u=upper[r])
                        or s.update_data_mat(P_x=None, P_i=None, A_x=ax[r], A_i=None)):
                    # OSQP kept its old data (and would "solve" it again): report the rejection
                    spent[r] = clock() - t0
                    codes[r] = DATA_REJECTED
                    x[r] = np.nan
                    continue
                s.solve()
                st = info.status_val
                if st not in ok_codes:
                    # a warm start (and the step size adapted to it) can stall ADMM: one cold retry
                    s.update_rho(self.rho)
                    s.warm_start(self._x0, self._y0)
                    s.solve()
                    st = info.status_val
                    self.retries += 1
                x[r] = s.solution.x
                spent[r] = clock() - t0
                codes[r] = st
            x *= self.equilibration.col
            return x, np.array(codes, dtype=int), np.array(spent)
        x = np.full((m, N_VARS), np.nan)
        status = np.zeros(m, dtype=int)
        times = np.zeros(m)
        for r in range(m):   # an older wrapper without the compiled solver object
            s = self.solvers[idx[r]]
            t0 = clock()
            s.update(q=q[r], l=lower[r], u=upper[r], Ax=ax[r])
            res = s.solve(raise_error=False)
            if int(res.info.status_val) not in OSQP_OK:
                s.warm_start(x=self._x0, y=self._y0)
                res = s.solve(raise_error=False)
                self.retries += 1
            times[r] = clock() - t0
            status[r] = int(res.info.status_val)
            x[r] = res.x
        return x * self.equilibration.col, status, times

    def status_text(self, code: int) -> str:
        return OSQP_STATUS.get(int(code), f"osqp status {int(code)}")

    def ok(self, status: np.ndarray) -> np.ndarray:
        return np.isin(status, self.ok_codes)


class QpsolversBank:
    """The same QPs through :func:`qpsolvers.solve_qp` with backend ``name`` (dense, fresh each step).

    Rows whose lower bound is infinite are dropped; the box and the slack signs become the
    variable bounds. ``qpsolvers:osqp`` selects OSQP through this path.
    """

    def __init__(self, layout: QPLayout, name: str, slack_quadratic: float, eps_abs: float = 1e-5):
        import qpsolvers

        self.layout = layout
        self.name = name
        self.wants_csc = False
        self.ok_codes = np.array([1])
        self.backend = name.split(":", 1)[1] if name.startswith("qpsolvers:") else name
        self._solve_qp = qpsolvers.solve_qp
        self.p = np.diag([2.0, 2.0, 2.0, 2.0 * slack_quadratic, 2.0 * slack_quadratic])
        if slack_quadratic == 0.0:
            self.p[3, 3] = self.p[4, 4] = 1e-9
        self.eps_abs = eps_abs
        self._slack_col = np.zeros(layout.n_barrier, dtype=int)
        self._slack_col[:layout.n_env] = S_ENV
        self._slack_col[layout.n_env:] = S_SEP
        self._kw = {"osqp": osqp_settings(eps_abs, eps_abs)}.get(self.backend, {})
        # sparse backends get sparse matrices (qpsolvers warns on every dense one otherwise)
        self._sparse = self.backend in getattr(qpsolvers, "sparse_solvers", [])
        if self._sparse:
            self.p = sp.csc_matrix(self.p)

    def solve(self, idx: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, rows_z: np.ndarray):
        """As :meth:`OSQPBank.solve`, with the barrier rows (len(idx), n_barrier, 3) instead of ``A`` values."""
        m = len(idx)
        x = np.full((m, N_VARS), np.nan)
        status = np.zeros(m, dtype=int)
        times = np.zeros(m)
        clock = time.perf_counter
        b_all = lower[:, 5:]
        for r in range(m):
            use = b_all[r] > -INF
            k = int(use.sum())
            g = np.zeros((k, N_VARS))
            g[:, Z] = -rows_z[r, use]
            g[np.arange(k), self._slack_col[use]] = -1.0
            h = -b_all[r, use]
            lb = np.concatenate((lower[r, :3], [0.0, 0.0]))
            ub = np.concatenate((upper[r, :3], [np.inf, np.inf]))
            if self._sparse and k:
                g = sp.csc_matrix(g)
            t0 = clock()
            try:
                sol = self._solve_qp(self.p, q[r], g if k else None, h if k else None, lb=lb, ub=ub,
                                     solver=self.backend, **self._kw)
            except Exception:  # a backend's own failure is reported as a failed solve, never raised
                sol = None
            times[r] = clock() - t0
            if sol is not None and np.all(np.isfinite(sol)):
                x[r] = sol
                status[r] = 1
        return x, status, times

    def status_text(self, code: int) -> str:
        return f"{self.backend}: solved" if code == 1 else f"{self.backend}: no solution"

    def ok(self, status: np.ndarray) -> np.ndarray:
        return np.isin(status, self.ok_codes)


__all__ = ["INF", "N_VARS", "QPLayout", "osqp_settings", "OSQPBank", "QpsolversBank"]
