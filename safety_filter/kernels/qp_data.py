"""The QP data of every UAV: the rows in the weighted coordinates, OSQP's values and scaling.

* :func:`qp_rows` takes the rows to the QP's weighted coordinates (:func:`weighted_rows`:
  normalised, phased in by the look-ahead, capped at what the rate box can reach) and writes
  the QPs of the UAVs to solve (:func:`qp_data`);
* :func:`csc_values` writes OSQP's CSC values of ``A`` for given rows;
* :func:`equilibrate` applies the fixed scaling under which OSQP solves them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .params import _INLINE, _JIT, INF, QPParams, QPScratch, RowScratch, UavInputs, UavScratch, plain


@njit(**_INLINE)
def _rows_in_z(rows, qp):
    """Every UAV's rows in use in ``z``: ``a . z >= b_hat`` with ``|a|`` = its priority, then phased in and capped.

    A row without control authority (``|a|`` below 1e-9) is left out, ``uncontrollable`` when
    violated; a row the box implies (``b_hat`` at most the box's minimum of ``a . z``) or fully
    relaxed is left out; otherwise it is kept, its bound moved towards that minimum by its
    look-ahead phase ``relax`` (``b_req``) and capped at the box's maximum (``b_qp``).
    """
    gain, b, used, relax, priority = rows.gain, rows.b, rows.used, rows.relax, rows.priority
    scale, z_lo, z_hi, rows_z = qp.scale, qp.z_lo, qp.z_hi, qp.rows_z
    b_hat, b_req, b_qp, keep_row, capped, uncontrollable = (qp.b_hat, qp.b_req, qp.b_qp, qp.keep_row, qp.capped,
                                                            qp.uncontrollable)
    for i in range(gain.shape[0]):
        for r in range(gain.shape[1]):
            if not used[i, r]:
                continue
            a0, a1, a2 = gain[i, r, 0] / scale[i, 0], gain[i, r, 1] / scale[i, 1], gain[i, r, 2] / scale[i, 2]
            norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            if not norm > 1e-9:
                uncontrollable[i, r] = b[i, r] > 1e-9
                continue
            norm /= priority[i, r]
            a0, a1, a2 = a0 / norm, a1 / norm, a2 / norm
            rows_z[i, r, 0], rows_z[i, r, 1], rows_z[i, r, 2] = a0, a1, a2
            bh = b[i, r] / norm
            b_hat[i, r] = bh
            reach = 0.0   # max of a . z over the box
            floor = 0.0   # min of a . z over the box
            for c, a in enumerate((a0, a1, a2)):
                if a > 0.0:
                    reach += a * z_hi[i, c]
                    floor += a * z_lo[i, c]
                else:
                    reach += a * z_lo[i, c]
                    floor += a * z_hi[i, c]
            if bh > floor and relax[i, r] < 1.0:
                keep_row[i, r] = True
                req = bh - relax[i, r] * (bh - floor)
                b_req[i, r] = req
                if req > reach:
                    capped[i, r] = True
                    b_qp[i, r] = reach
                else:
                    b_qp[i, r] = req


@njit(**_INLINE)
def weighted_rows(inp, uav, rows, qp, p):
    """Every UAV's scale ``z = scale * u``, its box and reference in ``z``, then its rows in use (:func:`_rows_in_z`).

    ``scale = (sqrt(w_V), sqrt(w_chi) V cos g, sqrt(w_g) V)`` with ``V`` at least the speed
    floor and ``cos g`` at least 0.05; the reference is clipped into the box.
    """
    fr, u_ref, lo, hi, scale, z_lo, z_hi, z_ref = uav.fr, inp.u_ref, qp.lo, qp.hi, qp.scale, qp.z_lo, qp.z_hi, qp.z_ref
    speed_floor, w_speed, w_turn, w_climb = p.speed_floor, p.weight_speed, p.weight_turn, p.weight_climb
    qp.b_hat[:] = -np.inf
    qp.b_req[:] = -np.inf
    qp.b_qp[:] = -np.inf
    qp.keep_row[:] = False
    qp.capped[:] = False
    qp.uncontrollable[:] = False
    qp.rows_z[:] = 0.0
    for i in range(scale.shape[0]):
        v_eff = max(fr[i, 0], speed_floor)
        scale[i, 0] = w_speed
        scale[i, 1] = w_turn * v_eff * max(fr[i, 1], 0.05)
        scale[i, 2] = w_climb * v_eff
        for c in range(3):
            z_lo[i, c] = lo[i, c] * scale[i, c]
            z_hi[i, c] = hi[i, c] * scale[i, c]
            z_ref[i, c] = min(max(u_ref[i, c], lo[i, c]), hi[i, c]) * scale[i, c]
    _rows_in_z(rows, qp)


@njit(**_INLINE)
def qp_data(solve, qp, data, p):
    """Rows 0..M-1 of ``q`` (5), ``lower``, ``upper`` (5 + R, as :class:`safety_filter.qp.QPLayout`) and ``data``.

    For the M UAVs ``solve``: the cost ``-2 z_ref`` and the slacks' prices, the box, the slacks
    non-negative and each row's ``b_qp``; ``data`` gets the CSC values of ``A`` in
    :meth:`QPLayout.pattern` order when ``p.osqp_values`` (``data`` (N, nnz)), otherwise the
    rows ``rows_z`` of those UAVs (``data`` (N, R, 3)).
    """
    q, lower, upper, z_ref, z_lo, z_hi, b_qp, rows_z = qp.q, qp.lower, qp.upper, qp.z_ref, qp.z_lo, qp.z_hi, qp.b_qp, \
        qp.rows_z
    slack_linear, envelope_priority, osqp_values = p.slack_linear, p.envelope_priority, p.osqp_values
    nr = rows_z.shape[1]
    for k in range(solve.shape[0]):
        i = solve[k]
        for c in range(3):
            q[k, c] = -2.0 * z_ref[i, c]
            lower[k, c] = z_lo[i, c]
            upper[k, c] = z_hi[i, c]
        q[k, 3] = slack_linear
        q[k, 4] = envelope_priority * slack_linear
        lower[k, 3] = 0.0
        lower[k, 4] = 0.0
        upper[k, 3] = INF
        upper[k, 4] = INF
        for r in range(nr):
            lower[k, 5 + r] = max(b_qp[i, r], -INF)
            upper[k, 5 + r] = INF
        if osqp_values:
            _csc_fill(rows_z[i], data[k])
        else:
            data[k] = rows_z[i]


@njit(**_INLINE)
def _qp_rows(inp, uav, rows, qp, solve, data, p):
    """The body of :func:`qp_rows` (named tuples)."""
    weighted_rows(inp, uav, rows, qp, p)
    qp_data(solve, qp, data, p)


@njit(**_JIT)
def _qp_rows_kernel(inp, uav, rows, qp, solve, data, p):
    """:func:`qp_rows` compiled, its structures given as plain tuples (:func:`plain`)."""
    return _qp_rows(UavInputs(*inp), UavScratch(*uav), RowScratch(*rows), QPScratch(*qp), solve, data, QPParams(*p))


def qp_rows(inp, uav, rows, qp, solve, data, p):
    """The QP data of every UAV in the weighted coordinates ``z = scale * u`` (:class:`QPParams` ``p``).

    Each row ``gain . u >= b`` becomes ``a . z >= b_hat`` with ``a`` of norm ``priority`` (N, R)
    (1: slack in m/s^2; a row of priority ``p`` is missed by ``d`` m/s^2 for a slack of ``p d``);
    a row is left out when the rate box implies it, phased in towards the box's bound by its
    look-ahead ``relax``, and capped at what the box can reach (:func:`weighted_rows`). Writes
    every entry of ``qp`` but the box ``lo``, ``hi`` (read), and the QPs of the UAVs ``solve``
    (:func:`qp_data`).
    """
    return _qp_rows_kernel(*plain(inp, uav, rows, qp, solve, data, p))


@njit(**_JIT)
def _csc_fill(rows, out):
    """The CSC values of ``A`` for one UAV's barrier rows (R, 3), in :meth:`QPLayout.pattern` order."""
    nr = rows.shape[0]
    out[:] = 1.0             # the box and slack entries; the slack columns are all ones
    for c in range(3):       # column c of z: its box row, then every barrier row
        base = c * (1 + nr) + 1
        for r in range(nr):
            out[base + r] = rows[r, c]


@njit(**_JIT)
def csc_values(rows_z, out):
    """:func:`_csc_fill` for every UAV: ``rows_z`` (M, R, 3) into ``out`` (M, nnz)."""
    for k in range(rows_z.shape[0]):
        _csc_fill(rows_z[k], out[k])


@njit(**_JIT)
def _equilibrate_qp(q, lower, upper, values, col, entry_row, entry_col, row_scale):
    """One QP of :class:`safety_filter.qp.QPLayout` equilibrated in place (see :class:`safety_filter.qp.Equilibration`).

    The variables keep the fixed scale ``col``; each row ``i`` of ``A D`` is scaled to unit
    infinity norm, ``E_i = 1 / max_j |A_ij D_j|`` (1 below 1e-4, as OSQP's ``limit_scaling``):
    the fixed point of Ruiz's row pass. ``q * col``, the bounds times ``E`` (kept within
    +-INF) and every CSC value ``A_ij`` times ``E_i D_j`` (``entry_row``, ``entry_col``: each
    stored entry's row and ``D_j``); ``row_scale`` (5 + R) receives ``E``.
    """
    row_scale[:] = 0.0
    for k in range(values.shape[0]):
        r = entry_row[k]
        row_scale[r] = max(row_scale[r], abs(values[k]) * entry_col[k])
    for j in range(row_scale.shape[0]):
        norm = row_scale[j]
        row_scale[j] = 1.0 if norm < 1e-4 else 1.0 / min(norm, 1e4)
    for j in range(q.shape[0]):
        q[j] *= col[j]
    for j in range(lower.shape[0]):
        lower[j] = max(lower[j] * row_scale[j], -INF)
        upper[j] = min(upper[j] * row_scale[j], INF)
    for k in range(values.shape[0]):
        values[k] *= row_scale[entry_row[k]] * entry_col[k]


@njit(**_JIT)
def equilibrate(q, lower, upper, values, col, entry_row, entry_col):
    """:func:`_equilibrate_qp` for M QPs: ``q`` (M, 5), bounds (M, 5 + R), ``values`` (M, nnz), in place."""
    row_scale = np.empty(lower.shape[1])
    for k in range(q.shape[0]):
        _equilibrate_qp(q[k], lower[k], upper[k], values[k], col, entry_row, entry_col, row_scale)
