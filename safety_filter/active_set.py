"""The ``active-set`` solver of the filter (the default): every UAV's QP solved exactly in one compiled pass.

:class:`ActiveSetBank` solves all the small QPs that :class:`safety_filter.filter.CBFSafetyFilter`
builds in one call of :func:`safety_filter.kernels.solve_batch`; it is registered as
``active-set`` in :mod:`safety_filter.solvers`.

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
persistent per-UAV OSQP solver (:class:`safety_filter.qp.OSQPBank`, the ``osqp`` solver's
settings, created for that UAV the first time it is needed). Those re-solves are counted
(:attr:`ActiveSetBank.resolved`) and their status text says why they happened; if OSQP
fails too, the filter's usual fallback manoeuvre follows, as with every solver.

Timing: the report's ``solve_time_s`` of a UAV is the pass's wall time divided by the
number of UAVs in the batch (the amortised cost), plus its own OSQP re-solve time if it had one.
"""

from __future__ import annotations

import time

import numpy as np

from . import kernels as kern
from .qp import OSQP_OK, OSQP_STATUS, OSQPBank, QPLayout

ACTIVE_SET_MAX_ITER = 100
"""Cap on the constraints the pass adds per QP (each addition is one outer step; a QP of this
filter, five variables, needs at most a few times five); a QP over the cap is re-solved by OSQP."""
SOLVED = 1
"""The active-set pass solved the QP (shares OSQP's code for ``solved`` so reports read alike)."""
RESOLVED_MAXITER = 100
"""Offset of a status code: the pass hit its iteration cap, OSQP re-solved (code - offset = OSQP code)."""
RESOLVED_INFEASIBLE = 200
"""Offset of a status code: the pass found the QP infeasible, OSQP re-solved."""


class ActiveSetBank:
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
                 eps_rel: float = 1e-3, max_iter: int = ACTIVE_SET_MAX_ITER, reference_max_iter: int = 4000,
                 slack_linear: float = 0.0, envelope_priority: float = 1.0):
        for key, v, lo in (("max_iter", max_iter, 1), ("reference_max_iter", reference_max_iter, 10)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{key}: must be a whole number >= {lo}, got {v!r}")
        if not slack_quadratic > 0.0:
            raise ValueError(f"slack_quadratic: the exact active-set solver needs a strictly convex QP, so > 0; "
                             f"got {slack_quadratic!r}")
        self.layout = layout
        self.name = "active-set"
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
            return "active set: solved"
        if code >= RESOLVED_INFEASIBLE:
            why, c = "active set: infeasible", code - RESOLVED_INFEASIBLE
        else:
            why, c = "active set: iteration limit", code - RESOLVED_MAXITER
        return f"{why}; osqp re-solve: {OSQP_STATUS.get(c, f'osqp status {c}')}"

    def ok(self, status: np.ndarray) -> np.ndarray:
        return np.isin(status, self.ok_codes)


__all__ = ["ACTIVE_SET_MAX_ITER", "ActiveSetBank"]
