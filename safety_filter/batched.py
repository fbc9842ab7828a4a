"""The CBF-QP safety filter with every UAV's QP solved in one compiled pass (exact dual active set).

:class:`BatchedCBFSafetyFilter` builds exactly the QPs of
:class:`safety_filter.filter.CBFSafetyFilter` (it *is* that filter: the barrier rows, the
look-ahead phasing, the capping, the fallback and the report are inherited unchanged) and only
swaps the per-UAV OSQP bank for :class:`BatchedActiveSetBank`, which solves all the small QPs in
one call of :func:`safety_filter.kernels.solve_batch`.

The solver is the dual active-set method of Goldfarb and Idnani ("A numerically stable dual
method for solving strictly convex quadratic programs", Math. Prog. 27, 1983), the method of
``quadprog``. Each QP has five variables (three weighted accelerations, two slacks), a diagonal
``P`` and at most ``8 + n_barrier`` inequality rows, so the method reaches the exact optimum in a
handful of steps with at most five active rows. Unlike OSQP's ADMM (tolerance ``eps``, an
accuracy of about ``eps_rel * |q|_inf``, 1 m/s^2 at the filter's defaults, because the exact
slack penalty dominates ``q``) the answer is exact up to round-off, it needs no warm start and
it cannot stall; its cost grows with the active rows, not with the conditioning.

A QP the active-set pass does not solve (status ``infeasible``: the rate box is empty or the
rows are numerically inconsistent; or the iteration cap) is re-solved by the reference path, a
persistent per-UAV OSQP solver (:class:`safety_filter.qp.OSQPBank`, the reference filter's
settings, created for that UAV the first time it is needed). Those re-solves are counted
(:attr:`BatchedActiveSetBank.resolved`) and their status text says why they happened; if OSQP
fails too, the filter's usual fallback manoeuvre follows, exactly as in the reference filter.

Timing: the report's ``solve_time_s`` of a UAV is the batched pass's wall time divided by the
number of UAVs in the batch (the amortised cost), plus its own OSQP re-solve time if it had one.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from . import kernels as kern
from .config import FilterConfig
from .filter import CBFSafetyFilter
from .qp import OSQP_OK, OSQP_STATUS, OSQPBank, QPLayout

SOLVED = 1
"""The active-set pass solved the QP (shares OSQP's code for ``solved`` so reports read alike)."""
RESOLVED_MAXITER = 100
"""Offset of a status code: the pass hit its iteration cap, OSQP re-solved (code - offset = OSQP code)."""
RESOLVED_INFEASIBLE = 200
"""Offset of a status code: the pass found the QP infeasible, OSQP re-solved."""


class BatchedActiveSetBank:
    """All UAVs' filter QPs solved exactly in one compiled pass (see the module docstring).

    Same interface as the filter's banks: :meth:`solve` (the barrier rows ``rows_z`` are given as
    an array (len(idx), n_barrier, 3), as the filter hands them to a non-OSQP bank), :meth:`ok`
    and :meth:`status_text`.

    Parameters
    ----------
    layout : QPLayout
    count : int
        Number of UAVs of the scenario.
    slack_quadratic : float
        ``rho2`` of the slack penalty (``P`` of :meth:`QPLayout.cost_matrix`).
    eps_abs, eps_rel : float
        OSQP's tolerances for the re-solves (the filter's).
    max_iter : int
        Cap on the constraints the active-set pass adds per QP (each addition is one outer step;
        a QP with R rows needs at most a few times 5 of them); a QP over the cap is re-solved by OSQP.
    reference_max_iter : int
        OSQP's iteration cap for those re-solves (the filter's ``max_iter``).
    slack_linear, envelope_priority : float
        The slack entries of ``q`` (as :meth:`QPLayout.linear_cost`), which the re-solves'
        equilibration uses (:meth:`QPLayout.equilibration`).
    """

    wants_csc = False
    ok_codes = np.array([SOLVED] + [off + c for off in (RESOLVED_MAXITER, RESOLVED_INFEASIBLE) for c in OSQP_OK])
    """The status codes of a usable solution: solved here, or solved by the OSQP re-solve."""
    exact_codes = np.array([SOLVED])
    """The status codes whose solution is the exact optimum: a deficit there is real infeasibility
    (the filter's slack judge re-solves only the others, see ``CBFSafetyFilter._judge``)."""

    def __init__(self, layout: QPLayout, count: int, slack_quadratic: float, eps_abs: float = 1e-3,
                 eps_rel: float = 1e-3, max_iter: int = 100, reference_max_iter: int = 4000,
                 slack_linear: float = 0.0, envelope_priority: float = 1.0):
        for key, v, lo in (("max_iter", max_iter, 1), ("reference_max_iter", reference_max_iter, 10)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{key}: must be a whole number >= {lo}, got {v!r}")
        if not slack_quadratic > 0.0:
            raise ValueError(f"slack_quadratic: the exact batched solver needs a strictly convex QP, so > 0; "
                             f"got {slack_quadratic!r}")
        self.layout = layout
        self.name = "batched-active-set"
        self.count = count
        self.slack_quadratic = float(slack_quadratic)
        self.eps_abs, self.eps_rel = float(eps_abs), float(eps_rel)
        self.max_iter, self.reference_max_iter = max_iter, reference_max_iter
        self.slack_linear, self.envelope_priority = float(slack_linear), float(envelope_priority)
        self._reference: dict[int, OSQPBank] = {}
        self.resolved = 0
        """UAV-QPs handed to the OSQP reference path so far."""
        self.last_resolved = np.zeros(0, dtype=np.intp)
        self.last_batch_time = 0.0

    def solve(self, idx: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, rows_z: np.ndarray):
        """Solve the QPs of UAVs ``idx`` together; returns ``x`` (len(idx), 5), status codes, times [s]."""
        m = len(idx)
        clock = time.perf_counter
        t0 = clock()
        x, code = kern.solve_batch(rows_z, lower, upper, q, self.slack_quadratic, self.layout.n_env, self.max_iter)
        batch = clock() - t0
        times = np.full(m, batch / max(m, 1))
        status = code.copy()
        redo = np.flatnonzero(code != SOLVED)
        if len(redo):
            values = self.layout.values(rows_z[redo])
            for r, vals in zip(redo.tolist(), values):
                i = int(idx[r])
                bank = self._reference.get(i)
                if bank is None:
                    bank = OSQPBank(self.layout, 1, self.slack_quadratic, self.eps_abs, self.eps_rel,
                                    self.reference_max_iter, self.slack_linear, self.envelope_priority)
                    self._reference[i] = bank
                xr, sr, tr = bank.solve(np.zeros(1, dtype=np.intp),
                                        *bank.solver_data(q[r:r + 1], lower[r:r + 1], upper[r:r + 1], vals[None, :]))
                x[r] = xr[0]
                times[r] += tr[0]
                offset = RESOLVED_INFEASIBLE if code[r] == 3 else RESOLVED_MAXITER
                status[r] = offset + int(sr[0])
            self.resolved += len(redo)
        self.last_resolved = idx[redo]
        self.last_batch_time = batch
        return x, status, times

    def status_text(self, code: int) -> str:
        code = int(code)
        if code == SOLVED:
            return "batched active set: solved"
        if code >= RESOLVED_INFEASIBLE:
            why, c = "batched active set: infeasible", code - RESOLVED_INFEASIBLE
        else:
            why, c = "batched active set: iteration limit", code - RESOLVED_MAXITER
        return f"{why}; osqp re-solve: {OSQP_STATUS.get(c, f'osqp status {c}')}"

    def ok(self, status: np.ndarray) -> np.ndarray:
        return np.isin(status, self.ok_codes)


class BatchedCBFSafetyFilter(CBFSafetyFilter):
    """:class:`CBFSafetyFilter` with all UAVs' QPs solved in one compiled active-set pass.

    Same protocol, same QPs (the rows are built by the inherited code), same reports and
    fallback; only the solver differs (:class:`BatchedActiveSetBank`; see the module docstring).
    ``config.solver`` must be ``"osqp"``: it names the reference path that re-solves a UAV whose
    batched solve failed. After each :meth:`filter` call ``self.last`` also holds
    ``batched_resolved`` (the UAVs re-solved by OSQP this step) and ``batched_time_s`` (the wall
    time of the batched pass).

    Parameters
    ----------
    config : FilterConfig, optional
    max_iter : int
        Cap on the active-set pass's outer steps per QP (default 100; OSQP's own cap,
        ``config.max_iter``, applies to the re-solves).
    """

    def __init__(self, config: FilterConfig | None = None, max_iter: int = 100):
        super().__init__(config)
        if self.config.solver != "osqp":
            raise ValueError(f"solver: the batched filter re-solves with the reference OSQP path, so it needs "
                             f"solver = 'osqp'; got {self.config.solver!r}")
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
            raise ValueError(f"max_iter: must be a whole number >= 1, got {max_iter!r}")
        self.max_iter = max_iter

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
        self.bank = BatchedActiveSetBank(self.layout, self.count, cfg.slack_quadratic, cfg.eps_abs, cfg.eps_rel,
                                         max_iter=self.max_iter, reference_max_iter=cfg.max_iter,
                                         slack_linear=cfg.slack_linear, envelope_priority=cfg.envelope_priority)

    def filter(self, view, u_ref: np.ndarray):
        """Filter ``u_ref`` (N, 3) of one step; returns ``(u, FilterStepReport)`` (see the class docstring)."""
        u, report = super().filter(view, u_ref)
        self.last["batched_resolved"] = self.bank.last_resolved
        self.last["batched_time_s"] = self.bank.last_batch_time
        return u, report


__all__ = ["BatchedActiveSetBank", "BatchedCBFSafetyFilter"]
