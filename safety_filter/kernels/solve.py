"""The QPs solved exactly (the dual active set of Goldfarb and Idnani), and the solutions settled.

* :func:`solve_batch` solves the filter's QPs exactly by the dual active-set method of
  Goldfarb and Idnani (1983) (:func:`_gi_solve`; the ``active-set`` solver's, and the exact
  re-solve of the slack judge and of a QP OSQP leaves unfinished);
* :func:`settle` turns the solutions (and any fallback command) into the commands, the slack,
  the active and violated rows and the flags of the report.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .params import (_INLINE, _JIT, INF, N_QP_VARS, Fallback, QPScratch, ReportScratch, RowScratch, SettleParams,
                     Solutions, UavInputs, UavScratch, plain)


# ------------------------------------------------------------------------------------------
@njit(**_JIT)
def _gi_solve(c, d, m, x, act, mult, n_act, max_iter, scratch):
    """Goldfarb-Idnani dual active set for ``min 1/2 |x|^2 - x0 . x  s.t.  c x >= d`` (the first ``m`` rows).

    The problem is the projection of ``x0`` (``x`` on entry) onto the polyhedron. The method
    (Goldfarb and Idnani, "A numerically stable dual method for solving strictly convex
    quadratic programs", Math. Prog. 27, 1983) starts from the optimum on the ``n_act`` rows
    ``act`` with multipliers ``mult`` (all >= 0: a dual-feasible start), adds the most violated
    row, stepping in the primal and dual spaces and dropping rows whose multiplier would turn
    negative, until no row is violated: the result is the exact optimum (up to round-off),
    reached in a finite number of steps. The active normals (at most 5, linearly independent)
    are handled through their Gram matrix, refactored at each step (5 x 5 at most).
    ``x`` is overwritten with the solution; ``scratch`` is (2 nv + 3, nv) of workspace (an
    allocation would cost more than a typical solve). Returns the status: 1 solved, 3
    infeasible, 7 more than ``max_iter`` rows added. Nine arguments: the solver's state (active
    set, multipliers, workspace) is the caller's, reused from one QP to the next.

    One loop nest of some 110 lines, on purpose: split into helpers (the most violated row, the
    step directions, the blocking row), each inlined per iteration with the arrays it takes, the
    solve ran some 35 % slower (every array bound in an inlined helper with branches or loops is
    a reference taken and dropped per call, and the solve is a few hundred nanoseconds per QP);
    the comments name its steps instead.
    """
    nv = N_QP_VARS
    gram = scratch[:nv]
    chol = scratch[nv:2 * nv]
    rhs, r_dir, z = scratch[2 * nv], scratch[2 * nv + 1], scratch[2 * nv + 2]
    for _ in range(max_iter):
        # the most violated row, relative to its bound
        p, worst = -1, 0.0
        for r in range(m):
            s = c[r, 0] * x[0] + c[r, 1] * x[1] + c[r, 2] * x[2] + c[r, 3] * x[3] + c[r, 4] * x[4] - d[r]
            if s < worst and s < -1e-10 * (1.0 + abs(d[r])):
                p, worst = r, s
        if p < 0:
            return 1
        u_plus = 0.0
        added = False
        for _inner in range(2 * nv + 2):
            # r = (N N')^-1 N c_p and z = c_p - N' r: dual and primal step directions
            for a in range(n_act):
                ra = act[a]
                s = 0.0
                for k in range(nv):
                    s += c[ra, k] * c[p, k]
                rhs[a] = s
                for bb in range(a + 1):
                    g = 0.0
                    for k in range(nv):
                        g += c[ra, k] * c[act[bb], k]
                    gram[a, bb] = g
            for a in range(n_act):            # Cholesky of the Gram matrix
                for bb in range(a + 1):
                    s = gram[a, bb]
                    for k in range(bb):
                        s -= chol[a, k] * chol[bb, k]
                    if a == bb:
                        chol[a, a] = math.sqrt(max(s, 1e-300))
                    else:
                        chol[a, bb] = s / chol[bb, bb]
            for a in range(n_act):
                s = rhs[a]
                for k in range(a):
                    s -= chol[a, k] * r_dir[k]
                r_dir[a] = s / chol[a, a]
            for a in range(n_act - 1, -1, -1):
                s = r_dir[a]
                for k in range(a + 1, n_act):
                    s -= chol[k, a] * r_dir[k]
                r_dir[a] = s / chol[a, a]
            zz, cc = 0.0, 0.0
            for k in range(nv):
                s = c[p, k]
                for a in range(n_act):
                    s -= c[act[a], k] * r_dir[a]
                z[k] = s
                zz += s * s
                cc += c[p, k] * c[p, k]
            # the largest dual step before an active multiplier reaches zero
            t1, drop = np.inf, -1
            for a in range(n_act):
                if r_dir[a] > 1e-12:
                    t = mult[a] / r_dir[a]
                    if t < t1:
                        t1, drop = t, a
            # c_p in the span of the active rows (z = 0): always so once five rows are active,
            # whatever round-off leaves in z, and so the active set never outgrows its arrays
            dependent = n_act >= nv or zz <= 1e-14 * cc
            t2 = np.inf
            if dependent:
                if drop < 0:
                    return 3                   # c_p is a non-negative combination of the active rows
                t = t1
            else:
                s_p = -d[p]
                zc = 0.0
                for k in range(nv):
                    s_p += c[p, k] * x[k]
                    zc += z[k] * c[p, k]
                t2 = -s_p / zc
                t = min(t1, t2)
                for k in range(nv):
                    x[k] += t * z[k]
            for a in range(n_act):
                mult[a] -= t * r_dir[a]
            u_plus += t
            if not dependent and t2 <= t1:
                act[n_act] = p
                mult[n_act] = u_plus
                n_act += 1
                added = True
                break
            # drop the blocking row and retry with the same violated one
            for a in range(drop, n_act - 1):
                act[a] = act[a + 1]
                mult[a] = mult[a + 1]
            n_act -= 1
        if not added:
            return 7
    return 7


@njit(**_INLINE)
def _constraints(k, rows_z, lower, upper, inv_h, n_env, c, d):
    """QP ``k``'s inequalities ``c w >= d`` in ``w = sqrt(P) x``; returns how many (the first rows of ``c``, ``d``).

    The box both sides, the two slacks non-negative, then every barrier row present (lower
    bound above ``-INF``) with its slack: separation's for the keep-out rows, the envelope's for
    the first ``n_env``. Eight arguments: the QP's data and the two output arrays.
    """
    c[:8, :] = 0.0
    for j in range(3):                      # the box, both sides
        c[2 * j, j] = inv_h[j]
        d[2 * j] = lower[k, j]
        c[2 * j + 1, j] = -inv_h[j]
        d[2 * j + 1] = -upper[k, j]
    c[6, 3] = inv_h[3]                      # the slacks are non-negative
    c[7, 4] = inv_h[4]
    d[6] = d[7] = 0.0
    nc = 8
    for r in range(rows_z.shape[1]):
        bound = lower[k, 5 + r]
        if bound <= -0.5 * INF:
            continue
        c[nc, 0] = rows_z[k, r, 0] * inv_h[0]
        c[nc, 1] = rows_z[k, r, 1] * inv_h[1]
        c[nc, 2] = rows_z[k, r, 2] * inv_h[2]
        c[nc, 3] = 0.0 if r < n_env else inv_h[3]
        c[nc, 4] = inv_h[4] if r < n_env else 0.0
        d[nc] = bound
        nc += 1
    return nc


@njit(**_INLINE)
def _dual_start(k, q, inv_h, w, act, mult):
    """QP ``k``'s start: the optimum with both slacks at zero; returns the active rows (the slacks' bounds).

    A slack whose linear price is non-negative starts on its bound with the price as its
    multiplier (dual-feasible); ``w`` is the unconstrained optimum otherwise.
    """
    for j in range(3):
        w[j] = -q[k, j] * inv_h[j]
    w[3] = w[4] = 0.0
    n_act = 0
    for j in (3, 4):
        if q[k, j] >= 0.0:                  # the slack row active, its multiplier the price
            act[n_act] = 3 + j
            mult[n_act] = q[k, j]
            n_act += 1
        else:
            w[j] = -q[k, j] * inv_h[j]
    return n_act


@njit(**_JIT)
def solve_batch(rows_z, lower, upper, q, slack_quadratic, n_env, max_iter):
    """Solve a batch of the QPs of :class:`safety_filter.qp.QPLayout` exactly (see :func:`_gi_solve`).

    ``rows_z`` (M, R, 3) are the barrier rows and ``lower``, ``upper`` (M, 5 + R) OSQP's bounds
    (the box, the two slacks, then each row's ``b``; a row whose lower bound is at ``-INF`` is
    absent), ``q`` (M, 5) the linear cost; ``P = diag(2, 2, 2, 2 rho2, 2 rho2)``. In
    ``w = sqrt(P) x`` the QP is a projection. Its start is the optimum with both slacks at zero,
    a dual-feasible start for the method (the slacks' multipliers are their linear prices, which
    are positive), so the common case, a reference that meets every row, is solved by one scan.
    Returns ``x`` (M, 5) and the status codes (1 solved, 3 infeasible, 7 iteration limit;
    OSQP's codes).
    """
    m, nr = rows_z.shape[0], rows_z.shape[1]
    x = np.empty((m, 5))
    status = np.empty(m, np.int64)
    inv_h = np.empty(5)
    inv_h[:3] = 1.0 / math.sqrt(2.0)
    inv_h[3:] = 1.0 / math.sqrt(2.0 * slack_quadratic)
    c = np.zeros((8 + nr, 5))
    d = np.empty(8 + nr)
    w = np.empty(5)
    act = np.empty(5, np.int64)
    mult = np.empty(5)
    scratch = np.empty((13, 5))
    for k in range(m):
        nc = _constraints(k, rows_z, lower, upper, inv_h, n_env, c, d)
        n_act = _dual_start(k, q, inv_h, w, act, mult)
        status[k] = _gi_solve(c, d, nc, w, act, mult, n_act, max_iter, scratch)
        for j in range(5):
            x[k, j] = w[j] * inv_h[j]
    return x, status


# ------------------------------------------------------------------------------------------
@njit(**_INLINE)
def _usable(sol, p, ok, exact):
    """Per solution ``k`` (M,): ``ok[k]`` whether it is usable (its code one of ``ok_codes``, finite), ``exact[k]``
    whether its code says it is the exact optimum."""
    x, status, ok_codes, exact_codes = sol.x, sol.status, p.ok_codes, p.exact_codes
    for k in range(status.shape[0]):
        good = False
        for c in ok_codes:
            good = good or status[k] == c
        for c in range(5):
            good = good and math.isfinite(x[k, c])
        ok[k] = good
        is_exact = False
        for c in exact_codes:
            is_exact = is_exact or status[k] == c
        exact[k] = is_exact


@njit(**_INLINE)
def _reference_meets_rows(solve, qp):
    """Per UAV solved (M,): whether its clipped reference ``z_ref`` meets every kept row (within 1e-9)."""
    rows_z, z_ref, keep_row, b_req = qp.rows_z, qp.z_ref, qp.keep_row, qp.b_req
    meets = np.ones(solve.shape[0], np.bool_)
    for k in range(solve.shape[0]):
        i = solve[k]
        for r in range(rows_z.shape[1]):
            if keep_row[i, r]:
                lhs = rows_z[i, r, 0] * z_ref[i, 0] + rows_z[i, r, 1] * z_ref[i, 1] + rows_z[i, r, 2] * z_ref[i, 2]
                if lhs < b_req[i, r] - 1e-9:
                    meets[k] = False
                    break
    return meets


@njit(**_INLINE)
def _take_solutions(sol, solve, uav, qp, report, p, solved, slack_var):
    """The usable solutions of the UAVs ``solve`` as their commands (clipped into the box).

    Where the reference already meets every row it is the exact optimum and is taken instead
    of the solver's approximation of it. Writes ``report.ok``, ``solve_time``, ``codes``, ``u``,
    ``z`` of those UAVs, ``solved`` (0 not solved, 1 exact, 2 usable but not exact, 3 not
    usable) and the slack variables ``slack_var``. Returns the UAVs whose solution was not
    usable and who were not yet flying the fallback. Eight arguments: the solutions, the
    scratch groups read and written, and the two per-UAV outputs of :func:`settle`. The tests
    of a solution are passes of their own (:func:`_usable`, :func:`_reference_meets_rows`):
    a helper taking arrays called per UAV would take and drop a reference to each of them per
    UAV (see :data:`.params._INLINE`).
    """
    x, status, times = sol.x, sol.status, sol.times
    z_lo, z_hi, scale, lo, hi, z_ref = qp.z_lo, qp.z_hi, qp.scale, qp.lo, qp.hi, qp.z_ref
    ok, solve_time, codes, u, z, force_fb = report.ok, report.solve_time, report.codes, report.u, report.z, uav.force_fb
    exact = np.empty(solve.shape[0], np.bool_)
    _usable(sol, p, ok, exact)
    ref_ok = _reference_meets_rows(solve, qp)
    failed = 0
    for k in range(solve.shape[0]):
        i = solve[k]
        solve_time[i] = times[k]
        codes[i] = status[k]
        good = ok[k]
        solved[i] = 3 if not good else (1 if exact[k] else 2)
        if not good:
            failed += 0 if force_fb[i] else 1
            continue
        for c in range(3):
            z[i, c] = z_ref[i, c] if ref_ok[k] else min(max(x[k, c], z_lo[i, c]), z_hi[i, c])
            u[i, c] = min(max(z[i, c] / scale[i, c], lo[i, c]), hi[i, c])
        slack_var[i] = max(x[k, 3], x[k, 4], 0.0)
    return failed


@njit(**_INLINE)
def _judge_rows(qp, rows, uav, report, p, worst, hard, hard_rows, keep_out):
    """Every filtered UAV's rows at its command: ``deficit``, ``tight``, ``violated``.

    Per UAV (N,): ``worst`` the largest deficit [m/s^2] (the deficit of a row in m/s^2 whatever
    its priority: divided by the norm of its row, see :func:`qp_rows`); ``hard``: the step is
    infeasible whatever the slack (a capped or uncontrollable row, or the fallback) and
    ``hard_rows`` whether that is for a row; ``keep_out``: a keep-out row is relaxed (missed by
    more than the slack tolerance, capped or uncontrollable) or the fallback flown. Nine
    arguments: the scratch groups read and written, and those four per-UAV outputs.
    """
    rows_z, keep_row, b_req, b_qp, capped, uncontrollable = (qp.rows_z, qp.keep_row, qp.b_req, qp.b_qp, qp.capped,
                                                             qp.uncontrollable)
    used, value, relax, filtered, force_fb = rows.used, rows.value, rows.relax, uav.filtered, uav.force_fb
    z, deficit, tight, violated = report.z, report.deficit, report.tight, report.violated
    n_env, slack_tol, active_tol = p.n_env, p.slack_tol, p.active_tol
    nr = rows_z.shape[1]
    for i in range(rows_z.shape[0]):
        if not filtered[i]:
            continue
        worst_i = -np.inf if nr else 0.0
        rows_i = uncontrollable[i].any()
        hard_i = force_fb[i] or rows_i
        keep_out_i = force_fb[i]
        for r in range(nr):
            lhs = rows_z[i, r, 0] * z[i, 0] + rows_z[i, r, 1] * z[i, 1] + rows_z[i, r, 2] * z[i, 2]
            if keep_row[i, r]:
                # in m/s^2 whatever the row's priority (the norm of its row, see qp_rows)
                weight = math.sqrt(rows_z[i, r, 0] ** 2 + rows_z[i, r, 1] ** 2 + rows_z[i, r, 2] ** 2)
                deficit[i, r] = (b_req[i, r] - lhs) / (weight if weight > 0.0 else 1.0)
                worst_i = max(worst_i, deficit[i, r])
                hard_i = hard_i or capped[i, r]
                rows_i = rows_i or capped[i, r]
                if r >= n_env:
                    keep_out_i = keep_out_i or capped[i, r] or deficit[i, r] > slack_tol
            if r >= n_env:
                keep_out_i = keep_out_i or uncontrollable[i, r]
            if math.isfinite(b_qp[i, r]) and not force_fb[i]:
                tight[i, r] = abs(b_qp[i, r] - lhs) <= active_tol * max(1.0, abs(b_qp[i, r]))
            violated[i, r] = ((used[i, r] and value[i, r] < 0.0 and relax[i, r] == 0.0)
                              or deficit[i, r] > slack_tol or uncontrollable[i, r])
        worst[i], hard[i], hard_rows[i], keep_out[i] = worst_i, hard_i, rows_i, keep_out_i


@njit(**_INLINE)
def _judge_commands(qp, uav, report, p):
    """Every filtered UAV's command: the box bounds tight at it, non-finite entries, and whether it intervened."""
    z, u, box_tight, nonfinite, intervened = report.z, report.u, report.box_tight, report.nonfinite, report.intervened
    z_ref, z_lo, z_hi, filtered, force_fb = qp.z_ref, qp.z_lo, qp.z_hi, uav.filtered, uav.force_fb
    active_tol, intervention_tol = p.active_tol, p.intervention_tol
    for i in range(z.shape[0]):
        if not filtered[i]:
            continue
        dz = 0.0
        for c in range(3):
            dz += (z[i, c] - z_ref[i, c]) ** 2
            if not force_fb[i]:
                box_tight[i, c] = (abs(z[i, c] - z_lo[i, c]) <= active_tol * max(1.0, abs(z_lo[i, c]))
                                   or abs(z[i, c] - z_hi[i, c]) <= active_tol * max(1.0, abs(z_hi[i, c])))
            if not math.isfinite(u[i, c]):
                nonfinite[i] = True
        intervened[i] = math.sqrt(dz) > intervention_tol or force_fb[i]


@njit(**_INLINE)
def _report(qp, rows, uav, report, p, solved, slack_var):
    """The report's figures of every filtered UAV at its command (:func:`_judge_rows`, :func:`_judge_commands`).

    ``suspect``: an ``infeasible`` UAV whose verdict rests on the solver alone (slack above the
    tolerance from a solution that is not exact, or a failed solve; no capped or uncontrollable
    row, no other reason for the fallback), for the filter's exact re-solve to judge.
    """
    slack, infeasible, relaxed, suspect = report.slack, report.infeasible, report.relaxed, report.suspect
    filtered, force_fb, slack_tol = uav.filtered, uav.force_fb, p.slack_tol
    slack[:] = 0.0
    infeasible[:] = False
    report.intervened[:] = False
    report.tight[:] = False
    report.violated[:] = False
    report.box_tight[:] = False
    report.deficit[:] = -np.inf
    report.nonfinite[:] = False
    relaxed[:] = False
    suspect[:] = False
    n = filtered.shape[0]
    worst, hard, hard_rows, keep_out = np.empty(n), np.empty(n, np.bool_), np.empty(n, np.bool_), np.empty(n, np.bool_)
    _judge_rows(qp, rows, uav, report, p, worst, hard, hard_rows, keep_out)
    for i in range(n):
        if not filtered[i]:
            continue
        s = max(max(worst[i], 0.0), slack_var[i])
        slack[i] = s if math.isfinite(s) else 0.0
        infeasible[i] = slack[i] > slack_tol or hard[i]
        relaxed[i] = keep_out[i]
        # a failed solve, or a slack that only an inexact solution vouches for: the exact re-solve decides
        suspect[i] = not hard_rows[i] and (solved[i] == 3 or (solved[i] == 2 and not force_fb[i]
                                                               and slack[i] > slack_tol))
    _judge_commands(qp, uav, report, p)


@njit(**_INLINE)
def _settle(sol, solve, fb, inp, uav, rows, qp, report, p):
    """The body of :func:`settle` (named tuples)."""
    u, z, fb_idx, u_fb, scale = report.u, report.z, fb.idx, fb.u, qp.scale
    n = scale.shape[0]
    u[:] = inp.u_ref
    z[:] = qp.z_ref
    slack_var = np.zeros(n)
    report.solve_time[:] = 0.0
    report.codes[:] = 0
    solved = np.zeros(n, np.int8)    # 0 not solved, 1 exact, 2 usable but not exact, 3 not usable
    failed = _take_solutions(sol, solve, uav, qp, report, p, solved, slack_var)
    for k in range(fb_idx.shape[0]):
        i = fb_idx[k]
        for c in range(3):
            u[i, c] = u_fb[k, c]
            z[i, c] = u_fb[k, c] * scale[i, c]
    _report(qp, rows, uav, report, p, solved, slack_var)
    return failed, report.nonfinite.sum()


@njit(**_JIT)
def _settle_kernel(sol, solve, fb, inp, uav, rows, qp, report, p):
    """:func:`settle` compiled, its structures given as plain tuples (:func:`plain`)."""
    return _settle(Solutions(*sol), solve, Fallback(*fb), UavInputs(*inp), UavScratch(*uav), RowScratch(*rows),
                   QPScratch(*qp), ReportScratch(*report), SettleParams(*p))


def settle(sol, solve, fb, inp, uav, rows, qp, report, p):
    """From the QP solutions (and the fallback commands) to the commands and the report's figures.

    ``sol`` (:class:`Solutions`: ``x`` (M, 5), ``status``, ``times``) are the solutions, the
    solver's codes and the solve times of the UAVs ``solve``; a solution is usable when its code
    is one of ``p.ok_codes`` and it is finite (``report.ok``). The UAVs ``fb.idx`` fly ``fb.u``
    (:class:`Fallback`): a UAV whose solution is not usable must be among them, so the caller
    runs this once, and again with the fallback of the UAVs the first call found failed (the
    returned count). A solution is clipped into the box; where the reference already meets
    every row it is the exact optimum and is returned instead of the solver's approximation of
    it. ``p`` (:class:`SettleParams`) holds the intervention, slack and activity tolerances,
    ``exact_codes`` (the status codes whose solution is the exact optimum, may be empty) and
    ``n_env`` (the rows after it are the keep-out rows: separation, obstacles, geofence).

    Writes every entry of ``report`` (:class:`ReportScratch`): ``ok`` (M,); ``solve_time`` and
    the solver's ``codes`` per UAV (N,; 0 where not solved); ``u``, ``z`` (N, 3); the slack
    (the largest deficit of a row, or the slack variable, m/s^2), the ``infeasible`` and
    ``intervened`` flags; the rows ``tight`` at the command and ``violated`` (N, R); the box
    bounds ``box_tight`` (N, 3); the rows' ``deficit`` (N, R); whether a command came out
    non-finite (N,); ``suspect`` (N,) (see :func:`_report`); and ``relaxed`` (N,): a keep-out
    row missed by more than the slack tolerance, capped or uncontrollable, or the fallback flown.
    Nine arguments: the solutions, the fallback, the step's inputs and the four scratch groups.

    Returns
    -------
    failed, n_nonfinite : int
        UAVs whose solution was not usable and who were not yet flying the fallback; filtered
        UAVs whose command came out non-finite.
    """
    return _settle_kernel(*plain(sol, solve, fb, inp, uav, rows, qp, report, p))
