"""The CBF-QP safety filter with every UAV's QP solved in one vectorised pass (batched ADMM).

:class:`BatchedCBFSafetyFilter` builds exactly the QPs of
:class:`safety_filter.filter.CBFSafetyFilter` (it *is* that filter: the barrier rows, the
look-ahead phasing, the capping, the fallback and the report are inherited unchanged) and only
swaps the per-UAV OSQP bank for :class:`BatchedADMMBank`, which solves all the small QPs at once.

The solver is the ADMM of OSQP (Stellato, Banjac, Goulart, Bemporad and Boyd, "OSQP: an
operator splitting solver for quadratic programs", Math. Prog. Comp. 12, 2020, Algorithm 1)
run over a batch dimension with numpy:

* each UAV's QP ``min 1/2 x'Px + q'x  s.t.  l <= Ax <= u`` (5 variables, the rows of
  :class:`safety_filter.qp.QPLayout`) is held densely, ``A`` as an array (B, m, 5);
* the reduced KKT system ``(P + sigma I + A' R A) x = sigma x_k - q + A'(R z_k - y_k)`` is 5 x 5
  per UAV; its inverse is formed for the whole batch by one ``np.linalg.inv`` (folded into the
  affine map ``x~ = K (R z - y) - c``) and re-formed only for the UAVs whose step size changes;
* over-relaxation ``alpha = 1.6`` as in OSQP, but ``sigma = 0`` (see :data:`SIGMA`); a row with both bounds
  infinite (an unused or relaxed row of the fixed layout) is removed from the problem by zeroing
  it, which is exact (OSQP gives such rows the smallest step size instead); a row with
  ``l = u`` gets ``1e3 rho`` as in OSQP (section 5.2);
* the step size ``rho`` is adapted per UAV every ``adapt_every`` iterations by OSQP's rule
  ``rho <- rho sqrt((|r_prim| / max(|Ax|, |z|)) / (|r_dual| / max(|Px|, |A'y|, |q|)))``, applied
  when it changes ``rho`` by more than a factor 5 (OSQP's ``adaptive_rho_tolerance``), with one
  change: the dual side is taken over the three accelerations only. OSQP evaluates the rule on
  its Ruiz-scaled data; unscaled, the slack's exact-penalty weight (3000) dominates every dual
  norm, the rule then drives ``rho`` to the hundreds and some QPs stall for thousands of
  iterations (measured: 5000+ against 300-600 with the rule on the accelerations);
* termination (section 3.4, checked every ``check_every`` iterations, on the unscaled problem as
  OSQP does by default): ``|Ax - z|_inf <= eps_abs + eps_rel max(|Ax|_inf, |z|_inf)`` and
  ``|Px + q + A'y|_inf <= eps_abs + eps_rel max(|Px|_inf, |A'y|_inf, |q|_inf)``. A UAV that meets
  both leaves the working batch (the batch is compacted), so the pass ends when every UAV has
  converged or at ``max_iter``;
* warm start: each UAV starts from its own previous solution ``x``, duals ``y`` (zero on rows
  removed this step) and step size, converged or not; ``z`` is ``A x`` projected on the bounds.

Unlike OSQP there is no Ruiz equilibration: the filter's rows are already unit vectors in
m/s^2 and the box and slack rows are coordinate rows, so the data are well scaled; the one
poorly scaled quantity, the exact-penalty weights in ``q`` (hundreds to thousands), only enters
the dual tolerance, as in OSQP's unscaled termination.

A UAV whose batched solve has not converged at ``max_iter`` (status ``max-iterations``), or
whose iterates carry OSQP's primal-infeasibility certificate (status ``infeasible``: ``dy``
with ``|A'dy|_inf <= eps_pinf |dy|_inf`` and ``u'dy+ + l'dy- < -eps_pinf |dy|_inf``, section
3.4), is re-solved by the reference path: a persistent per-UAV OSQP solver
(:class:`safety_filter.qp.OSQPBank`, the reference filter's settings, created for that UAV the
first time it is needed). Those re-solves are counted (:attr:`BatchedADMMBank.resolved`) and
their status text says why they happened; if OSQP fails too, the filter's usual fallback
manoeuvre follows, exactly as in the reference filter.

Timing: the report's ``solve_time_s`` of a UAV is the batched pass's wall time divided by the
number of UAVs in the batch (the amortised cost), plus its own OSQP re-solve time if it had one.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from .config import FilterConfig
from .filter import CBFSafetyFilter
from .qp import INF, N_VARS, OSQP_OK, OSQP_STATUS, S_ENV, S_SEP, OSQPBank, QPLayout

ALPHA = 1.6
"""Over-relaxation of OSQP (its default)."""
SIGMA = 0.0
"""Proximal weight on x. OSQP uses 1e-6 so that ``P + sigma I + A'RA`` is non-singular for any
data; here ``A`` holds the identity (the box and slack rows, never removed) and ``rho > 0``, so the
x-update is strongly convex without it, and sigma = 0 lets the update be one precomputed affine
map (classical ADMM on OSQP's splitting, Boyd et al. 2011, section 3)."""
RHO_EQ_FACTOR = 1e3
"""Step-size factor of an equality row (OSQP, section 5.2)."""
RHO_MIN, RHO_MAX = 1e-6, 1e6
ADAPT_TOL = 5.0
"""A new step size is applied only when it differs by more than this factor (OSQP's default)."""
EPS_PINF = 1e-4
"""Tolerance of the primal-infeasibility certificate (OSQP's ``eps_prim_inf``)."""
BOUND_INF = 0.5 * INF
"""A bound at or beyond this magnitude is infinite (the layout writes +-1e30 for OSQP)."""

SOLVED = 1
"""Batched ADMM converged (shares OSQP's code for ``solved`` so reports read alike)."""
RESOLVED_MAXITER = 100
"""Offset of a status code: batched ADMM hit max_iter, OSQP re-solved (code - offset = OSQP code)."""
RESOLVED_INFEASIBLE = 200
"""Offset of a status code: batched ADMM found a primal-infeasibility certificate, OSQP re-solved."""


def _inf_norm(a: np.ndarray) -> np.ndarray:
    return np.max(np.abs(a), axis=-1)


class BatchedADMMBank:
    """All UAVs' filter QPs solved together by a batched OSQP-form ADMM (see the module docstring).

    Same interface as the filter's banks: :meth:`solve` (the barrier rows ``rows_z`` are given as
    an array (len(idx), n_barrier, 3), as the filter hands them to a non-OSQP bank), :meth:`ok`
    and :meth:`status_text`.

    Parameters
    ----------
    layout : QPLayout
    count : int
        Number of UAVs of the scenario (warm-start storage).
    slack_quadratic : float
        ``rho2`` of the slack penalty (``P`` of :meth:`QPLayout.cost_matrix`).
    eps_abs, eps_rel : float
        Termination tolerances (the filter's OSQP tolerances).
    max_iter : int
        Iteration cap of the batched pass; a UAV not converged by then is re-solved by OSQP.
    reference_max_iter : int
        OSQP's iteration cap for those re-solves (the filter's ``max_iter``).
    check_every, adapt_every : int
        Iterations between termination checks and between step-size updates.
    rho : float
        Initial step size of a cold start: 1, the filter's OSQP setting (on the traffic of
        ``benchmarks/bench_batched_filter.py`` a cold start at 10 leaves nearly every QP of the
        first step unconverged after 100 iterations, at 1 about 16 %); warm starts keep each
        UAV's own adapted step size.
    """

    def __init__(self, layout: QPLayout, count: int, slack_quadratic: float, eps_abs: float = 1e-3,
                 eps_rel: float = 1e-3, max_iter: int = 400, reference_max_iter: int = 4000,
                 check_every: int = 5, adapt_every: int = 25, rho: float = 1.0):
        for key, v, lo in (("max_iter", max_iter, 1), ("check_every", check_every, 1),
                           ("adapt_every", adapt_every, 1), ("reference_max_iter", reference_max_iter, 10)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{key}: must be a whole number >= {lo}, got {v!r}")
        if not (np.isfinite(rho) and RHO_MIN <= rho <= RHO_MAX):
            raise ValueError(f"rho: must be in [{RHO_MIN:g}, {RHO_MAX:g}], got {rho!r}")
        self.layout = layout
        self.name = "batched-admm"
        self.count = count
        self.slack_quadratic = float(slack_quadratic)
        self.p_diag = np.array([2.0, 2.0, 2.0, 2.0 * slack_quadratic, 2.0 * slack_quadratic])
        self.eps_abs, self.eps_rel = float(eps_abs), float(eps_rel)
        self.max_iter, self.reference_max_iter = max_iter, reference_max_iter
        self.check_every, self.adapt_every = check_every, adapt_every
        self.rho0 = float(rho)
        m = layout.n_rows
        self.n_rows = m
        # the fixed part of A: the box rows, the slack rows and each barrier row's slack column
        a_fixed = np.zeros((m, N_VARS))
        a_fixed[np.arange(5), np.arange(5)] = 1.0
        a_fixed[5:5 + layout.n_env, S_ENV] = 1.0
        a_fixed[5 + layout.n_env:, S_SEP] = 1.0
        self._a_fixed = a_fixed
        self._x = np.zeros((count, N_VARS))
        self._y = np.zeros((count, m))
        self._rho = np.full(count, self.rho0)
        self._reference: dict[int, OSQPBank] = {}
        self.resolved = 0
        """UAV solves handed to the reference OSQP path since :meth:`__init__` (all steps)."""
        self.last_resolved = np.zeros(0, dtype=np.intp)
        self.last_iterations = np.zeros(0, dtype=int)
        self.last_batch_time = 0.0

    # --------------------------------------------------------------------------------------
    def matrices(self, rows_z: np.ndarray, lower: np.ndarray, upper: np.ndarray):
        """Dense ``A`` (B, m, 5) and bounds (B, m) of the batch, unused rows zeroed (exact)."""
        b = len(rows_z)
        a = np.broadcast_to(self._a_fixed, (b,) + self._a_fixed.shape).copy()
        a[:, 5:, :3] = rows_z
        lo = np.where(lower <= -BOUND_INF, -np.inf, lower)
        up = np.where(upper >= BOUND_INF, np.inf, upper)
        free = ~np.isfinite(lo) & ~np.isfinite(up)
        a[free] = 0.0
        return a, lo, up, free

    def _row_rho(self, rho: np.ndarray, lo: np.ndarray, up: np.ndarray) -> np.ndarray:
        r = np.broadcast_to(rho[:, None], lo.shape).copy()
        r[lo == up] *= RHO_EQ_FACTOR
        return r

    def _x_update(self, a: np.ndarray, rho_rows: np.ndarray, q: np.ndarray):
        """The x-update as an affine map: ``x~ = K (R z - y) - c`` with ``K = M^-1 A'``, ``c = M^-1 q``.

        ``M = P + sigma I + A'RA`` (5 x 5 per UAV), inverted for the whole batch at once.
        """
        ata = np.matmul(np.swapaxes(a * rho_rows[:, :, None], 1, 2), a)
        ata[:, np.arange(N_VARS), np.arange(N_VARS)] += self.p_diag + SIGMA
        minv = np.linalg.inv(ata)
        return np.matmul(minv, np.swapaxes(a, 1, 2)), np.matmul(minv, q[:, :, None])[:, :, 0]

    def admm(self, q: np.ndarray, a: np.ndarray, lo: np.ndarray, up: np.ndarray, x0: np.ndarray,
             y0: np.ndarray, rho0: np.ndarray):
        """Run the batched ADMM on (q, A, l, u) from (x0, y0, rho0).

        Returns ``x``, ``y``, ``rho``, the iterations each QP took, and a status per QP:
        ``0`` converged, ``1`` max-iterations, ``2`` primal infeasible (certificate found).
        """
        b = len(q)
        p = self.p_diag
        x_out, y_out = np.array(x0, float), np.array(y0, float)
        rho_out = np.array(rho0, float)
        iters = np.full(b, self.max_iter, dtype=int)
        code = np.ones(b, dtype=int)
        if b == 0:
            return x_out, y_out, rho_out, iters, code
        work = np.arange(b)
        x, y, rho = x_out.copy(), y_out.copy(), rho_out.copy()
        aw, low, upw, qw = a, lo, up, q
        at = np.swapaxes(aw, 1, 2)
        rr = self._row_rho(rho, low, upw)
        kmat, cvec = self._x_update(aw, rr, qw)
        z = np.clip(np.matmul(aw, x[:, :, None])[:, :, 0], low, upw)
        y_prev = y.copy()
        k = 0
        while k < self.max_iter and len(work):
            steps = min(self.check_every, self.max_iter - k)
            for _ in range(steps):
                xt = np.matmul(kmat, (rr * z - y)[:, :, None])[:, :, 0] - cvec
                zt = np.matmul(aw, xt[:, :, None])[:, :, 0]
                x = ALPHA * xt + (1.0 - ALPHA) * x
                zr = ALPHA * zt + (1.0 - ALPHA) * z
                if _ == steps - 1:
                    y_prev = y.copy()
                z_new = np.clip(zr + y / rr, low, upw)
                y = y + rr * (zr - z_new)
                z = z_new
            k += steps
            # termination on the unscaled problem (OSQP section 3.4)
            ax = np.matmul(aw, x[:, :, None])[:, :, 0]
            aty = np.matmul(at, y[:, :, None])[:, :, 0]
            px = p * x
            r_prim = _inf_norm(ax - z)
            r_dual = _inf_norm(px + qw + aty)
            n_prim = np.maximum(_inf_norm(ax), _inf_norm(z))
            n_dual = np.maximum(np.maximum(_inf_norm(px), _inf_norm(aty)), _inf_norm(qw))
            # the step-size rule on the accelerations alone (see the module docstring)
            rd_z = _inf_norm((px + qw + aty)[:, :3])
            nd_z = np.maximum(np.maximum(_inf_norm(px[:, :3]), _inf_norm(aty[:, :3])), _inf_norm(qw[:, :3]))
            done = (r_prim <= self.eps_abs + self.eps_rel * n_prim) & (r_dual <= self.eps_abs + self.eps_rel * n_dual)
            # primal infeasibility certificate from the last dual step
            dy = y - y_prev
            dy_norm = _inf_norm(dy)
            big = dy_norm > 1e-12
            # u'dy+ + l'dy-: +inf as soon as dy pushes against an infinite bound
            unbounded = ((dy > 0) & ~np.isfinite(upw)) | ((dy < 0) & ~np.isfinite(low))
            support = (np.where(dy > 0, np.where(np.isfinite(upw), upw, 0.0), 0.0) * dy
                       + np.where(dy < 0, np.where(np.isfinite(low), low, 0.0), 0.0) * dy).sum(axis=1)
            support[unbounded.any(axis=1)] = np.inf
            ady = _inf_norm(np.matmul(at, dy[:, :, None])[:, :, 0])
            infeas = (~done & big & (ady <= EPS_PINF * dy_norm) & (support < -EPS_PINF * dy_norm))
            leave = done | infeas
            if leave.any():
                w = work[leave]
                x_out[w], y_out[w], rho_out[w] = x[leave], y[leave], rho[leave]
                iters[w] = k
                code[w] = np.where(done[leave], 0, 2)
            if k >= self.max_iter:
                stay = ~leave
                w = work[stay]
                x_out[w], y_out[w], rho_out[w] = x[stay], y[stay], rho[stay]
                break
            if leave.any():
                stay = ~leave
                work = work[stay]
                x, y, z, rho, rr = x[stay], y[stay], z[stay], rho[stay], rr[stay]
                kmat, cvec = kmat[stay], cvec[stay]
                aw, at, low, upw, qw = aw[stay], at[stay], low[stay], upw[stay], qw[stay]
                r_prim, n_prim, rd_z, nd_z = r_prim[stay], n_prim[stay], rd_z[stay], nd_z[stay]
                if not len(work):
                    break
            if k % self.adapt_every < self.check_every:
                ratio = np.sqrt((r_prim / np.maximum(n_prim, 1e-12) + 1e-30) /
                                (rd_z / np.maximum(nd_z, 1e-12) + 1e-30))
                new = np.clip(rho * ratio, RHO_MIN, RHO_MAX)
                change = (new > ADAPT_TOL * rho) | (new < rho / ADAPT_TOL)
                if change.any():
                    rho = np.where(change, new, rho)
                    rr_new = self._row_rho(rho[change], low[change], upw[change])
                    # the duals are kept; z is unchanged, as in OSQP's rho update
                    rr[change] = rr_new
                    kmat[change], cvec[change] = self._x_update(aw[change], rr_new, qw[change])
        return x_out, y_out, rho_out, iters, code

    # --------------------------------------------------------------------------------------
    def solve(self, idx: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, rows_z: np.ndarray):
        """Solve the QPs of UAVs ``idx`` together; returns ``x`` (len(idx), 5), status codes, times [s]."""
        m = len(idx)
        clock = time.perf_counter
        t0 = clock()
        a, lo, up, free = self.matrices(rows_z, lower, upper)
        x0 = self._x[idx]
        y0 = np.where(free, 0.0, self._y[idx])
        x, y, rho, iters, code = self.admm(q, a, lo, up, x0, y0, self._rho[idx])
        ok = code == 0
        # the last iterate is the next step's warm start, converged or not (a cold start from zero
        # takes several times the iterations of a partly converged one); only a non-finite one is dropped
        fin = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(y), axis=1) & np.isfinite(rho)
        self._x[idx[fin]], self._y[idx[fin]], self._rho[idx[fin]] = x[fin], y[fin], rho[fin]
        bad = idx[~fin]
        self._x[bad], self._y[bad], self._rho[bad] = 0.0, 0.0, self.rho0
        batch = clock() - t0
        times = np.full(m, batch / max(m, 1))
        status = np.full(m, SOLVED, dtype=int)
        redo = np.flatnonzero(~ok)
        if len(redo):
            values = self.layout.values(rows_z[redo])
            for r, vals in zip(redo.tolist(), values):
                i = int(idx[r])
                bank = self._reference.get(i)
                if bank is None:
                    bank = OSQPBank(self.layout, 1, self.slack_quadratic, self.eps_abs, self.eps_rel,
                                    self.reference_max_iter)
                    self._reference[i] = bank
                xr, sr, tr = bank.solve(np.zeros(1, dtype=np.intp), q[r:r + 1], lower[r:r + 1], upper[r:r + 1],
                                        vals[None, :])
                x[r] = xr[0]
                times[r] += tr[0]
                offset = RESOLVED_INFEASIBLE if code[r] == 2 else RESOLVED_MAXITER
                status[r] = offset + int(sr[0])
            self.resolved += len(redo)
        self.last_resolved = idx[redo]
        self.last_iterations = iters
        self.last_batch_time = batch
        return x, status, times

    def status_text(self, code: int) -> str:
        code = int(code)
        if code == SOLVED:
            return "batched admm: solved"
        if code >= RESOLVED_INFEASIBLE:
            why, c = "batched admm: infeasible", code - RESOLVED_INFEASIBLE
        else:
            why, c = "batched admm: max-iterations", code - RESOLVED_MAXITER
        return f"{why}; osqp re-solve: {OSQP_STATUS.get(c, f'osqp status {c}')}"

    def ok(self, status: np.ndarray) -> np.ndarray:
        status = np.asarray(status)
        inner = np.where(status >= RESOLVED_INFEASIBLE, status - RESOLVED_INFEASIBLE,
                         np.where(status >= RESOLVED_MAXITER, status - RESOLVED_MAXITER, -1))
        return (status == SOLVED) | np.isin(inner, OSQP_OK)


class BatchedCBFSafetyFilter(CBFSafetyFilter):
    """:class:`CBFSafetyFilter` with all UAVs' QPs solved in one batched ADMM pass.

    Same protocol, same QPs (the rows are built by the inherited code), same reports and
    fallback; only the solver differs (:class:`BatchedADMMBank`; see the module docstring).
    ``config.solver`` must be ``"osqp"``: it names the reference path that re-solves a UAV whose
    batched solve did not converge. After each :meth:`filter` call ``self.last`` also holds
    ``batched_iterations`` (per solved UAV), ``batched_resolved`` (the UAVs re-solved by OSQP this
    step) and ``batched_time_s`` (the wall time of the batched pass).

    Parameters
    ----------
    config : FilterConfig, optional
    max_iter : int
        Iteration cap of the batched pass (default 100; OSQP's own cap, ``config.max_iter``,
        applies to the re-solves).
    check_every, adapt_every : int
        Iterations between termination checks and between step-size updates.
    """

    def __init__(self, config: FilterConfig | None = None, max_iter: int = 100, check_every: int = 5,
                 adapt_every: int = 25):
        super().__init__(config)
        if self.config.solver != "osqp":
            raise ValueError(f"solver: the batched filter re-solves with the reference OSQP path, so it needs "
                             f"solver = 'osqp'; got {self.config.solver!r}")
        for key, v in (("max_iter", max_iter), ("check_every", check_every), ("adapt_every", adapt_every)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{key}: must be a whole number >= 1, got {v!r}")
        self.batch_options = dict(max_iter=max_iter, check_every=check_every, adapt_every=adapt_every)

    def reset(self, scenario, vehicle) -> None:
        """As :meth:`CBFSafetyFilter.reset`, then the batched bank in place of the per-UAV OSQP one."""
        cfg = self.config
        # the parent's reset sets up one OSQP solver per UAV for solver = "osqp" (about a millisecond
        # each, seconds at N = 4096) that this filter never uses: it is run with a qpsolvers name,
        # whose bank costs nothing to build, and the re-solve path creates OSQP solvers on demand
        self.config = replace(cfg, solver="daqp", batched=False)
        try:
            super().reset(scenario, vehicle)
        finally:
            self.config = cfg
        self.bank = BatchedADMMBank(self.layout, self.count, cfg.slack_quadratic, cfg.eps_abs, cfg.eps_rel,
                                    reference_max_iter=cfg.max_iter, **self.batch_options)

    def filter(self, view, u_ref: np.ndarray):
        """Filter ``u_ref`` (N, 3) of one step; returns ``(u, FilterStepReport)`` (see the class docstring)."""
        u, report = super().filter(view, u_ref)
        bank = self.bank
        self.last["batched_iterations"] = bank.last_iterations
        self.last["batched_resolved"] = bank.last_resolved
        self.last["batched_time_s"] = bank.last_batch_time
        return u, report


__all__ = ["BatchedADMMBank", "BatchedCBFSafetyFilter"]
