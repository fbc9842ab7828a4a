"""Compiled kernels of the safety filter (numba): the rows of every UAV's QP, its solution and its report.

The filter's per-step work is a few dozen small operations per UAV. Written as numpy array
passes it costs a fixed 1-2 ms per step whatever the swarm size (some hundred calls of a few
microseconds each), several times the OSQP solves it feeds at 8 UAVs; here each stage is one
compiled loop over the UAVs (or the sensing edges), so the overhead scales with the work.

* :func:`cone_row` is the collision-cone barrier (C3BF) of
  :func:`safety_filter.barriers.collision_cone`, for one pair, and :func:`envelope_row` the
  envelope barriers of :mod:`safety_filter.barriers` for one UAV; the functions there are
  their array forms (one implementation of each barrier);
* :func:`envelope_and_separation_rows` writes the envelope rows and the separation rows of every
  filtered UAV (the most urgent ``n_sep`` sensed neighbours, in neighbour order, each read from
  its edge's heard message, dead-reckoned by its age, with the responsibility its link gives);
* :func:`qp_rows` takes the rows to the QP's weighted coordinates, normalises them, phases in the
  look-ahead, caps what the rate box cannot reach, and writes the OSQP data of the UAVs to solve;
* :func:`equilibrate` applies the fixed scaling under which OSQP solves them;
* :func:`solve_batch` solves those QPs exactly by the dual active-set method of Goldfarb and
  Idnani (1983) (the batched filter's solver);
* :func:`settle` turns the solutions (and any fallback command) into the commands, the slack,
  the active and violated rows and the flags of the report.

The equations are those of :mod:`safety_filter.barriers` and :mod:`safety_filter.filter`
(whose docstrings give the safe sets and the QP); only their evaluation lives here. All kernels
use numpy's floating-point error model (a division by zero gives inf or nan, as in numpy) and
are cached on disk after their first compilation.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from fieldctl.vehicle import CHI, GAMMA, V

_JIT = dict(cache=True, error_model="numpy", nogil=True)

INF = 1.0e30
"""OSQP's infinity (``OSQP_INFTY``); bounds beyond it are clipped to it (``safety_filter.qp.INF``)."""
N_QP_VARS = 5
"""Variables of every filter QP (``safety_filter.qp.N_VARS``): a compile-time constant in the kernels."""


# ------------------------------------------------------------------------------------------
# barriers, one pair or one UAV at a time
@njit(**_JIT)
def cone_row(d0, d1, d2, v0, v1, v2, radius, offset, soft):
    """Collision cone (C3BF) with the right-hand-rule offset, for one keep-out ball.

    ``d`` is the ball's centre relative to the UAV and ``v = d'`` its rate (in the barrier's
    coordinates). Returns ``(value, drift, s0, s1, s2, length)``: ``h = p . v + |v| L``, its
    drift with both bodies holding their velocity, ``s = dh/dv`` (the sensitivity to the
    relative velocity, so ``dh/dt = drift + s . v'``) and the tangent length ``L``. See
    :func:`safety_filter.barriers.collision_cone` for the construction and its safe set.
    """
    r_tot = radius + offset
    eps = soft * r_tot
    # left-of-line-of-sight unit-ish vector l = (-d1, d0, 0) / sqrt(d0^2 + d1^2 + r_tot^2) and l'
    inv_s = 1.0 / math.sqrt(d0 * d0 + d1 * d1 + r_tot * r_tot)   # one division: the kernel is bound by them
    radial = (d0 * v0 + d1 * v1) * inv_s * inv_s
    l0, l1 = -d1 * inv_s, d0 * inv_s
    lr0 = (-v1 + d1 * radial) * inv_s
    lr1 = (v0 - d0 * radial) * inv_s
    p0, p1, p2 = d0 + offset * l0, d1 + offset * l1, d2
    q0, q1, q2 = v0 + offset * lr0, v1 + offset * lr1, v2
    pp = p0 * p0 + p1 * p1 + p2 * p2
    vn = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    under = max(pp - r_tot * r_tot, 0.0)
    root = math.sqrt(under + eps * eps)
    length = root - eps
    value = p0 * v0 + p1 * v1 + p2 * v2 + vn * length
    k = vn / root if under > 0.0 else 0.0            # |v| dL/dp = |v| p / root outside the ball
    drift = (v0 + k * p0) * q0 + (v1 + k * p1) * q1 + (v2 + k * p2) * q2
    w = length / max(vn, 1e-9)
    return value, drift, p0 + w * v0, p1 + w * v1, p2 + w * v2, length


ENV_SPEED_MIN, ENV_SPEED_MAX, ENV_CLIMB, ENV_DESCENT, ENV_FLOOR, ENV_CEILING = range(6)
"""The envelope barriers of :func:`envelope_row`, in the filter's row order (``ENV_NAMES``)."""


@njit(**_JIT)
def envelope_row(kind, v, cos_g, sin_g, altitude, bound, accel):
    """One envelope barrier of one UAV: ``(value, drift, gain_V', gain_gamma')`` (no chi' term).

    ``kind`` is one of the ``ENV_*`` codes; the safe sets are those of
    :mod:`safety_filter.barriers` (which evaluates them here): ``V >= bound`` (``h = V - bound``,
    ``dh/dt = V'``); ``V <= bound``; climb rate ``V sin g <= bound`` and descent rate
    ``-V sin g <= bound``, whose rate is ``d(V sin g)/dt = V' sin g + V cos g gamma'``; the
    altitude floor with the braking distance of a pull-up at ``accel``,
    ``h - bound - w+^2 / (2 accel)`` with the descent rate ``w = -V sin g``, whose rate is
    ``V sin g + (w+ / accel) d(V sin g)/dt``; and its mirror image, the ceiling with a push-over.
    """
    vs = v * sin_g
    if kind == ENV_SPEED_MIN:
        return v - bound, 0.0, 1.0, 0.0
    if kind == ENV_SPEED_MAX:
        return bound - v, 0.0, -1.0, 0.0
    if kind == ENV_CLIMB:
        return bound - vs, 0.0, -sin_g, -v * cos_g
    if kind == ENV_DESCENT:
        return bound + vs, 0.0, sin_g, v * cos_g
    if kind == ENV_FLOOR:
        w = max(-vs, 0.0)
        k = w / accel
        return altitude - bound - w * w / (2.0 * accel), vs, k * sin_g, k * v * cos_g
    w = max(vs, 0.0)
    k = -w / accel
    return bound - altitude - w * w / (2.0 * accel), -vs, k * sin_g, k * v * cos_g


@njit(**_JIT)
def envelope_rows(kind, speed, cos_g, sin_g, altitude, bound, accel):
    """:func:`envelope_row` over M rows: ``value, drift (M,), gain (M, 3)``; every input (M,) but
    ``kind``, ``accel``."""
    m = speed.shape[0]
    value, drift, gain = np.empty(m), np.empty(m), np.zeros((m, 3))
    for e in range(m):
        value[e], drift[e], gain[e, 0], gain[e, 2] = envelope_row(kind, speed[e], cos_g[e], sin_g[e], altitude[e],
                                                                  bound[e], accel)
    return value, drift, gain


@njit(**_JIT)
def turn_row(d0, d1, vi, ci, si, vx, vy, omega, radius, soft):
    """The common-turn separation certificate for one pair (see :mod:`safety_filter.filter`,
    "Separation certified by a common turn"), horizontal.

    ``d = p_j - p_i`` (the dead-reckoned neighbour relative to the UAV), ``vi``, ``(ci, si)`` the
    UAV's horizontal speed and heading's cosine and sine, ``(vx, vy)`` the neighbour's horizontal
    velocity, ``omega`` the common turn rate, ``radius`` the keep-out ``D``, ``soft`` the
    regularisation ``eps`` [m] of the smaller norm. Each UAV's backup is the right turn at
    ``omega``: its circle of radius ``rho = v_h / omega`` about ``c = p - rho n`` (``n`` the left
    normal), with ``q = p - c = rho n``. With ``Dc = c_i - c_j`` and ``Dq = q_i - q_j``, the
    relative position ``Dc + Dq`` turns about ``Dc`` with ``Dq`` rotating rigidly, so the pair's
    closest approach under both backups is ``| |Dc| - |Dq| |`` and::

        h = |Dc| - sqrt(|Dq|^2 + eps^2) - D        (|Dc| >= |Dq|; the mirror image otherwise).

    Returns ``(h, own, own_backup, other, g_vh, g_chi)``: ``dh/dt`` is ``own + other`` with both
    UAVs flying straight; ``own_backup`` is the UAV's part when it flies its backup (``dh/dt`` =
    ``own_backup`` + the neighbour's backup part, which sum to 0); ``g_vh``, ``g_chi`` the gains of
    the UAV's horizontal-speed rate and turn rate.
    """
    ni0, ni1 = -si, ci
    rho_i = vi / omega
    vj = math.sqrt(vx * vx + vy * vy)
    if vj > 1e-9:
        ej0, ej1 = vx / vj, vy / vj
    else:
        ej0, ej1 = ci, si
    nj0, nj1 = -ej1, ej0
    rho_j = vj / omega
    # c = p - rho n, q = rho n; Dc = c_i - c_j = -d - rho_i n_i + rho_j n_j
    dc0 = -d0 - rho_i * ni0 + rho_j * nj0
    dc1 = -d1 - rho_i * ni1 + rho_j * nj1
    dq0 = rho_i * ni0 - rho_j * nj0
    dq1 = rho_i * ni1 - rho_j * nj1
    a_c = math.sqrt(dc0 * dc0 + dc1 * dc1)
    a_q = math.sqrt(dq0 * dq0 + dq1 * dq1)
    if a_c >= a_q:      # the relative circle leaves the origin outside: h = |Dc| - |Dq|_eps - D
        sign = 1.0
        big, small = a_c, math.sqrt(a_q * a_q + soft * soft)
        gc0, gc1 = dc0 / max(a_c, 1e-12), dc1 / max(a_c, 1e-12)
        gq0, gq1 = dq0 / small, dq1 / small
    else:               # it encloses it: h = |Dq| - |Dc|_eps - D
        sign = -1.0
        big, small = a_q, math.sqrt(a_c * a_c + soft * soft)
        gc0, gc1 = dc0 / small, dc1 / small
        gq0, gq1 = dq0 / max(a_q, 1e-12), dq1 / max(a_q, 1e-12)
    h = big - small - radius
    ei0, ei1 = ci, si
    # straight flight: c' = v e, q' = 0; the backup: c' = 0, q' = v e
    own = sign * vi * (gc0 * ei0 + gc1 * ei1)
    own_backup = -sign * vi * (gq0 * ei0 + gq1 * ei1)
    other = -sign * vj * (gc0 * ej0 + gc1 * ej1)
    # c_i' = (v + rho chi') e - rho' n, q_i' = rho' n - rho chi' e, rho' = v_h' / omega
    gs0, gs1 = gc0 + gq0, gc1 + gq1
    g_chi = sign * rho_i * (gs0 * ei0 + gs1 * ei1)
    g_vh = -sign * (gs0 * ni0 + gs1 * ni1) / omega
    return h, own, own_backup, other, g_vh, g_chi


@njit(**_JIT)
def cone_rows(d, dd, radius, offset, soft):
    """:func:`cone_row` over M rows: ``value, drift, dh_dv (M, 3), length``; radius, offset (M,)."""
    m = d.shape[0]
    value, drift, length = np.empty(m), np.empty(m), np.empty(m)
    dh_dv = np.empty((m, 3))
    for e in range(m):
        h, dr, s0, s1, s2, ln = cone_row(d[e, 0], d[e, 1], d[e, 2], dd[e, 0], dd[e, 1], dd[e, 2],
                                         radius[e], offset[e], soft[e])
        value[e], drift[e], length[e] = h, dr, ln
        dh_dv[e, 0], dh_dv[e, 1], dh_dv[e, 2] = s0, s1, s2
    return value, drift, dh_dv, length


@njit(**_JIT)
def frames(st, out):
    """Per UAV ``(V, cos g, sin g, cos chi, sin chi, vx, vy, vz)`` into ``out`` (N, 8).

    The velocity frame of eq. 1's kinematics; the state's columns are :mod:`fieldctl.vehicle`'s
    ``X, Y, H, V, GAMMA, CHI``.
    """
    for i in range(st.shape[0]):
        v, cg, sg = st[i, V], math.cos(st[i, GAMMA]), math.sin(st[i, GAMMA])
        cc, sc = math.cos(st[i, CHI]), math.sin(st[i, CHI])
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4] = v, cg, sg, cc, sc
        out[i, 5], out[i, 6], out[i, 7] = v * cg * cc, v * cg * sc, v * sg


class RowParams(NamedTuple):
    """The scalars of :func:`envelope_and_separation_rows` (numba takes it as a named tuple)."""

    pull_up: float
    """Guaranteed pull-up acceleration of the altitude floor's braking distance [m/s^2]."""
    push_over: float
    """Guaranteed push-over acceleration of the altitude ceiling's braking distance [m/s^2]."""
    envelope_gain: float
    """Class-K gain ``k`` of the envelope rows [1/s]."""
    separation_gain: float
    """Class-K gain ``k`` of the separation rows [1/s]."""
    vertical_scale: float
    """``s`` of the separation ellipsoid as a ball in ``(x, y, s h)``."""
    sep_radius: float
    """Radius of that ball (margins included) [m]."""
    sep_offset: float
    """The right-hand-rule offset of the ball's centre [m]."""
    look_ahead: float
    """Conflict look-ahead [s] of the phase-in (``<= 0``: none)."""
    speed_floor: float
    """Speed [m/s] below which a UAV flies the fallback."""
    age_accel: float
    """Acceleration bound [m/s^2] of a neighbour in the ball's coordinates that widens the ball
    with the message's age (``max(1, s) a_max``)."""
    turn_rate: float
    """Common turn rate [rad/s] of the separation certificate (:func:`turn_row`; ``0``: the cone)."""


@njit(**_JIT)
def envelope_and_separation_rows(state, u_ref, active, cooperative, src, dst, heard, age, mutual, env_bounds, params,
                                 n_sep,
                                 st, finite, filtered, fr, value, gain, b, used, ids, relax, fb_code, fb_arg,
                                 force_fb, solve, kept, scaled, order, nb, radius, row, rows_dropped, one_way):
    """Envelope and separation rows of every UAV, and the reasons for a forced fallback.

    A neighbour is read only from its edge's message (``heard``, ``age``), never from ``state``:
    it is dead-reckoned at constant velocity to ``p + v age`` and its keep-out ball is widened
    by ``age_accel * age * (age + 1/k) / 2`` (the bound of :mod:`safety_filter.filter`'s
    docstring). Responsibility is taken from the link: a row shares 1/2 only when the neighbour
    is cooperative, ``mutual`` says it hears this UAV, and its own row for this UAV survived its
    row cap (looked up among the neighbour's chosen rows of this same call); otherwise 1.

    Parameters
    ----------
    state : (N, 6)
        The UAVs' own states as the filter received them (row ``i`` is read for UAV ``i`` only).
    u_ref : (N, 3)
        The reference commands (only checked here).
    active, cooperative : (N,) bool
    src, dst : (E,) int
        The sensing edges (``src`` senses ``dst``).
    heard : (E, 6)
        The state of ``dst[e]`` as last heard by ``src[e]``.
    age : (E,)
        Seconds since that message was sent.
    mutual : (E,) bool
        The reverse edge ``dst[e] -> src[e]`` exists this step.
    env_bounds : (6,)
        The envelope rows' bounds with their sampled-data margins, in the order of
        ``safety_filter.filter.ENV_NAMES``: ``v_min + m_V, v_max - m_V, climb - m_w, descent - m_w,
        h_min + m_h, h_max - m_h``.
    params : RowParams
    n_sep : int
        Separation rows per UAV.

    Writes (every entry)
    --------------------
    st : (N, 6)
        The states with every non-finite row replaced by level flight at 1 m/s at the origin.
    finite, filtered : (N,) bool
        Whether a state is finite; whether a UAV is filtered (active and cooperative).
    fr : (N, 8)
        The frames (:func:`frames`).
    value, gain, b, used, ids, relax : (N, R[, 3])
        Per UAV and barrier row: the barrier value, ``dh/du``, the bound ``b`` of
        ``gain . u >= b`` (``-w (k h + drift)``), whether the row is in use, the neighbour id of a
        separation row and its look-ahead phase in [0, 1]. Envelope rows are 0..5; the rows from
        ``6 + n_sep`` on are left unused for obstacles and the geofence.
    fb_code, fb_arg : (N,)
        A forced fallback: 1 a neighbour ``fb_arg`` reports a non-finite state, 2 a neighbour at
        the same position; 0 none (the first reason found, in edge order, wins).
    force_fb : (N,) bool
        Filtered UAVs that fly the fallback (below the speed floor, or ``fb_code > 0``).
    solve : (N,)
        In its first M entries, the filtered UAVs whose QP is to be solved.
    kept, scaled : (E,)
        Whether an edge was used (filtered source, active neighbour with a finite message) and
        the scaled distance ``|(dx, dy, s dh)|`` to the dead-reckoned neighbour.
    order : (E,)
        Scratch.
    nb : (E, 6)
        The dead-reckoned neighbour of a kept edge: position ``p + v age`` and velocity ``v``.
    radius : (E,)
        The keep-out ball's radius of a kept edge, widened with its message's age.
    row : (E,)
        Whether a kept edge got a separation row (it survived its source's row cap).
    rows_dropped, one_way : (N,) int
        Per UAV: kept edges left out by the row cap; rows to a cooperative neighbour that has no
        row for this UAV this step (responsibility 1 instead of 1/2).

    Returns
    -------
    bad_state, bad_ref : int
        The first filtered UAV with a non-finite state, or reference command; -1 for none (the
        caller raises: the other outputs are then not to be used).
    dropped : int
        Kept edges beyond ``n_sep`` per UAV (the least urgent, left out), summed over the UAVs.
    m, n_fb : int
        The number of QPs to solve, and of UAVs flying the fallback.
    """
    n = value.shape[0]
    bad_state, bad_ref = -1, -1
    for i in range(n):
        filtered[i] = active[i] and cooperative[i]
        ok = True
        for c in range(6):
            ok = ok and math.isfinite(state[i, c])
        finite[i] = ok
        for c in range(6):
            st[i, c] = state[i, c] if ok else 0.0
        if not ok:
            st[i, V] = 1.0
        if filtered[i]:
            if not ok and bad_state < 0:
                bad_state = i
            if bad_ref < 0 and not (math.isfinite(u_ref[i, 0]) and math.isfinite(u_ref[i, 1])
                                    and math.isfinite(u_ref[i, 2])):
                bad_ref = i
    frames(st, fr)
    n_env = 6
    pull_up, push_over, k_env, k_sep = params.pull_up, params.push_over, params.envelope_gain, params.separation_gain
    vscale, sep_radius, sep_offset, look_ahead = params.vertical_scale, params.sep_radius, params.sep_offset, \
        params.look_ahead
    age_accel, turn_rate = params.age_accel, params.turn_rate
    value[:] = np.inf
    gain[:] = 0.0
    b[:] = -np.inf
    used[:] = False
    ids[:] = -1
    relax[:] = 0.0
    fb_code[:] = 0
    fb_arg[:] = -1
    for i in range(n):
        for r in range(n_env):
            accel = pull_up if r == ENV_FLOOR else (push_over if r == ENV_CEILING else 1.0)
            h, drift, g0, g2 = envelope_row(r, fr[i, 0], fr[i, 1], fr[i, 2], st[i, 2], env_bounds[r], accel)
            value[i, r] = h
            b[i, r] = -(k_env * h + drift)
            gain[i, r, 0], gain[i, r, 2] = g0, g2
            used[i, r] = True

    # edges grouped by source (stable counting sort)
    n_edges = src.shape[0]
    count = np.zeros(n + 1, np.int64)
    inv_k = 1.0 / k_sep
    trig_at = np.full((n, 2), np.nan)     # the (gamma, chi) whose cos and sin are in trig, per neighbour
    trig = np.empty((n, 4))
    for e in range(n_edges):
        i, j = src[e], dst[e]
        kept[e] = False
        row[e] = False
        scaled[e] = 0.0
        if filtered[i] and active[j]:
            tau = age[e]
            ok = math.isfinite(tau)
            for c in range(6):
                ok = ok and math.isfinite(heard[e, c])
            if not ok:
                if fb_code[i] == 0:
                    fb_code[i], fb_arg[i] = 1, j
                continue
            tau = max(tau, 0.0)
            kept[e] = True
            count[i + 1] += 1
            # dead reckoning of the message at constant velocity: p + v age. Most edges to j carry
            # the same broadcast: its trigonometry is kept per neighbour and reused (same inputs,
            # same bits), which saves most of this loop's cost
            g_e, c_e = heard[e, GAMMA], heard[e, CHI]
            if g_e != trig_at[j, 0] or c_e != trig_at[j, 1]:
                trig_at[j, 0], trig_at[j, 1] = g_e, c_e
                trig[j, 0], trig[j, 1] = math.cos(g_e), math.sin(g_e)
                trig[j, 2], trig[j, 3] = math.cos(c_e), math.sin(c_e)
            vj = heard[e, V]
            vh = vj * trig[j, 0]
            vx, vy, vz = vh * trig[j, 2], vh * trig[j, 3], vj * trig[j, 1]
            nb[e, 0], nb[e, 1], nb[e, 2] = heard[e, 0] + vx * tau, heard[e, 1] + vy * tau, heard[e, 2] + vz * tau
            nb[e, 3], nb[e, 4], nb[e, 5] = vx, vy, vz
            radius[e] = sep_radius + 0.5 * age_accel * tau * (tau + inv_k)
            dx, dy, dz = nb[e, 0] - st[i, 0], nb[e, 1] - st[i, 1], vscale * (nb[e, 2] - st[i, 2])
            scaled[e] = math.sqrt(dx * dx + dy * dy + dz * dz)
    for e in range(n_edges):
        if kept[e] and scaled[e] < 1e-6 and fb_code[src[e]] == 0:
            fb_code[src[e]], fb_arg[src[e]] = 2, dst[e]
    max_k = 0
    for i in range(n):
        max_k = max(max_k, count[i + 1])
        count[i + 1] += count[i]
    fill = count[:n].copy()
    for e in range(n_edges):
        if kept[e]:
            order[fill[src[e]]] = e
            fill[src[e]] += 1
    urgency = np.empty(max_k)
    chosen = np.empty(max_k, np.int64)

    dropped = 0
    rows_dropped[:] = 0
    one_way[:] = 0
    slot_edge = np.empty((n, n_sep), np.int64)   # the chosen edge of every row, in slot order
    slot_urgency = np.empty((n, n_sep))
    n_rows = np.zeros(n, np.int64)
    for i in range(n):
        lo, hi = count[i], count[i + 1]
        k = hi - lo
        if k == 0:
            continue
        for a in range(k):
            e = order[lo + a]
            d0, d1, d2 = nb[e, 0] - st[i, 0], nb[e, 1] - st[i, 1], nb[e, 2] - st[i, 2]
            dv0, dv1, dv2 = nb[e, 3] - fr[i, 5], nb[e, 4] - fr[i, 6], nb[e, 5] - fr[i, 7]
            dist = max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-9)
            closing = -(d0 * dv0 + d1 * dv1 + d2 * dv2) / dist
            # time to reach the keep-out at the current closing speed (at least 1 m/s)
            urgency[a] = (scaled[e] - radius[e]) / max(closing, 1.0)
        if k > n_sep:
            pick = np.argsort(urgency[:k], kind="mergesort")[:n_sep]
            dropped += k - n_sep
            rows_dropped[i] = k - n_sep
            m = n_sep
            for a in range(m):
                chosen[a] = pick[a]
        else:
            m = k
            for a in range(m):
                chosen[a] = a
        # the chosen rows in neighbour order (insertion sort: a handful), so a row keeps its slot
        # (and its warm-started dual) from one step to the next while the neighbour set is unchanged
        for a in range(1, m):
            c = chosen[a]
            key = dst[order[lo + c]]
            bb = a - 1
            while bb >= 0 and dst[order[lo + chosen[bb]]] > key:
                chosen[bb + 1] = chosen[bb]
                bb -= 1
            chosen[bb + 1] = c
        n_rows[i] = m
        for slot in range(m):
            e = order[lo + chosen[slot]]
            slot_edge[i, slot] = e
            slot_urgency[i, slot] = urgency[chosen[slot]]
            row[e] = True

    # the rows, once every UAV's rows are chosen (the responsibility reads the neighbour's choice)
    for i in range(n):
        m = n_rows[i]
        if m == 0:
            continue
        v, cg, sg, cc, sc = fr[i, 0], fr[i, 1], fr[i, 2], fr[i, 3], fr[i, 4]
        # the UAV's frame: e_v, e_chi, e_gamma
        ev0, ev1, ev2 = cg * cc, cg * sc, sg
        ec0, ec1 = -sc, cc
        eg0, eg1, eg2 = -sg * cc, -sg * sc, cg
        for slot in range(m):
            e = slot_edge[i, slot]
            j = dst[e]
            # responsibility from the link: 1/2 only if j hears i and kept its row for i this step
            both = False
            if cooperative[j] and mutual[e]:
                for a in range(n_rows[j]):          # j's rows (at most n_sep): is one of them for i?
                    if dst[slot_edge[j, a]] == i:
                        both = True
                        break
            if cooperative[j] and not both:
                one_way[i] += 1
            share = 0.5 if both else 1.0
            d0, d1 = nb[e, 0] - st[i, 0], nb[e, 1] - st[i, 1]
            d2 = vscale * (nb[e, 2] - st[i, 2])
            dv0, dv1 = nb[e, 3] - fr[i, 5], nb[e, 4] - fr[i, 6]
            dv2 = vscale * (nb[e, 5] - fr[i, 7])
            col = n_env + slot
            used[i, col] = True
            ids[i, col] = j
            if turn_rate > 0.0:
                # the common-turn certificate: own part against own backup part when both act
                h, own, own_b, other, g_vh, g_chi = turn_row(d0, d1, v * cg, cc, sc, dv0 + fr[i, 5], dv1 + fr[i, 6],
                                                             turn_rate, radius[e], 0.5)
                value[i, col] = h
                gain[i, col, 0] = g_vh * cg
                gain[i, col, 1] = g_chi
                gain[i, col, 2] = -g_vh * v * sg
                b[i, col] = -(0.5 * k_sep * h + own - own_b) if both else -(k_sep * h + own + other)
                continue
            h, drift, s0, s1, s2, _ = cone_row(d0, d1, d2, dv0, dv1, dv2, radius[e], sep_offset, 0.05)
            # the relative velocity's rate is -S a_i: the sensitivity to the UAV's own acceleration
            c0, c1, c2 = -s0, -s1, -vscale * s2
            value[i, col] = h
            gain[i, col, 0] = c0 * ev0 + c1 * ev1 + c2 * ev2
            gain[i, col, 1] = v * cg * (c0 * ec0 + c1 * ec1)
            gain[i, col, 2] = v * (c0 * eg0 + c1 * eg1 + c2 * eg2)
            b[i, col] = -share * (k_sep * h + drift)
            if look_ahead > 0.0:
                relax[i, col] = min(max((slot_urgency[i, slot] - look_ahead) / look_ahead, 0.0), 1.0)
    m, n_fb = 0, 0
    for i in range(n):
        force_fb[i] = filtered[i] and (st[i, V] < params.speed_floor or fb_code[i] > 0)
        n_fb += force_fb[i]
        if filtered[i] and not force_fb[i]:
            solve[m] = i
            m += 1
    return bad_state, bad_ref, dropped, m, n_fb


# ------------------------------------------------------------------------------------------
@njit(**_JIT)
def qp_rows(gain, b, used, relax, priority, lo, hi, u_ref, fr, weights_sqrt, speed_floor, solve, slack_linear,
            envelope_priority, n_env, osqp_values, scale, rows_z, b_hat, b_req, b_qp, keep_row, capped,
            uncontrollable, z_lo, z_hi, z_ref, q, lower, upper, data):
    """The QP data of every UAV in the weighted coordinates ``z = scale * u``.

    Each row ``gain . u >= b`` becomes ``a . z >= b_hat`` with ``a`` of norm ``priority`` (N, R)
    (1: slack in m/s^2; a row of priority ``p`` is missed by ``d`` m/s^2 for a slack of ``p d``);
    a row is left out when the rate box implies it, phased in towards the box's bound by its
    look-ahead ``relax``, and capped at what the box can reach.

    Writes (every entry)
    --------------------
    scale (N, 3); rows_z (N, R, 3); b_hat, b_req, b_qp (N, R); keep_row, capped, uncontrollable
    (N, R) bool; z_lo, z_hi, z_ref (N, 3). For the M UAVs ``solve``, rows 0..M-1 of ``q`` (5),
    ``lower``, ``upper`` (5 + R, as :class:`safety_filter.qp.QPLayout`) and ``data``: the CSC
    values of ``A`` in :meth:`QPLayout.pattern` order when ``osqp_values`` (``data`` (N, nnz)),
    otherwise the rows ``rows_z`` of those UAVs (``data`` (N, R, 3)).
    """
    n, nr = gain.shape[0], gain.shape[1]
    b_hat[:] = -np.inf
    b_req[:] = -np.inf
    b_qp[:] = -np.inf
    keep_row[:] = False
    capped[:] = False
    uncontrollable[:] = False
    rows_z[:] = 0.0
    for i in range(n):
        v_eff = max(fr[i, 0], speed_floor)
        scale[i, 0] = weights_sqrt[0]
        scale[i, 1] = weights_sqrt[1] * v_eff * max(fr[i, 1], 0.05)
        scale[i, 2] = weights_sqrt[2] * v_eff
        for c in range(3):
            z_lo[i, c] = lo[i, c] * scale[i, c]
            z_hi[i, c] = hi[i, c] * scale[i, c]
            z_ref[i, c] = min(max(u_ref[i, c], lo[i, c]), hi[i, c]) * scale[i, c]
        for r in range(nr):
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
    infeasible, 7 more than ``max_iter`` rows added.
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
        for r in range(nr):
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
        status[k] = _gi_solve(c, d, nc, w, act, mult, n_act, max_iter, scratch)
        for j in range(5):
            x[k, j] = w[j] * inv_h[j]
    return x, status


# ------------------------------------------------------------------------------------------
@njit(**_JIT)
def settle(x, status, times, ok_codes, solve, fb, u_fb, u_ref, rows_z, z_ref, z_lo, z_hi, lo, hi, scale, b_req,
           b_qp, keep_row, capped, uncontrollable, used, value, relax, filtered, force_fb, tols,
           ok, solve_time, codes, u, z, slack, infeasible, intervened, tight, violated, box_tight, deficit, nonfinite,
           exact_codes, n_env, suspect, relaxed):
    """From the QP solutions (and the fallback commands) to the commands and the report's figures.

    ``x`` (M, 5), ``status`` and ``times`` are the solutions, the solver's codes and the solve
    times of the UAVs ``solve``; a solution is usable when its code is one of ``ok_codes`` and it
    is finite (``ok``, written). The UAVs ``fb`` fly ``u_fb``: a UAV whose solution is not usable
    must be among them, so the caller runs this once, and again with the fallback of the UAVs
    the first call found failed (the returned count). A solution is clipped into the box; where
    the reference already meets every row it is the exact optimum and is returned instead of the
    solver's approximation of it. ``tols`` are the intervention, slack and activity tolerances.
    ``exact_codes`` are the status codes whose solution is the exact optimum (may be empty) and
    ``n_env`` the number of envelope rows (the rows after them are the keep-out rows:
    separation, obstacles, geofence).

    Writes (every entry)
    --------------------
    ``ok`` (M,); ``solve_time`` and the solver's ``codes`` per UAV (N,; 0 where not solved);
    ``u``, ``z`` (N, 3); the slack (the largest deficit of a row, or the slack variable,
    m/s^2), the ``infeasible`` and ``intervened`` flags; the rows ``tight`` at the command and
    ``violated`` (N, R); the box bounds ``box_tight`` (N, 3); the rows' ``deficit`` (N, R);
    whether a command came out non-finite (N,); ``suspect`` (N,): an ``infeasible`` UAV whose
    verdict rests on the solver alone (slack above the tolerance from a solution that is not
    exact, or a failed solve; no capped or uncontrollable row, no other reason for the
    fallback), for the filter's exact re-solve to judge; and ``relaxed`` (N,): a keep-out row
    missed by more than the slack tolerance, capped or uncontrollable, or the fallback flown.

    Returns
    -------
    failed, n_nonfinite : int
        UAVs whose solution was not usable and who were not yet flying the fallback; filtered
        UAVs whose command came out non-finite.
    """
    intervention_tol, slack_tol, active_tol = tols[0], tols[1], tols[2]
    n, nr = rows_z.shape[0], rows_z.shape[1]
    u[:] = u_ref
    z[:] = z_ref
    slack_var = np.zeros(n)
    solve_time[:] = 0.0
    codes[:] = 0
    failed = 0
    solved = np.zeros(n, np.int8)    # 0 not solved, 1 exact, 2 usable but not exact, 3 not usable
    for k in range(solve.shape[0]):
        i = solve[k]
        solve_time[i] = times[k]
        codes[i] = status[k]
        good = False
        for c in ok_codes:
            good = good or status[k] == c
        for c in range(5):
            good = good and math.isfinite(x[k, c])
        ok[k] = good
        exact = False
        for c in exact_codes:
            exact = exact or status[k] == c
        solved[i] = 3 if not good else (1 if exact else 2)
        if not good:
            failed += 0 if force_fb[i] else 1
            continue
        ref_ok = True
        for r in range(nr):
            if keep_row[i, r]:
                lhs = rows_z[i, r, 0] * z_ref[i, 0] + rows_z[i, r, 1] * z_ref[i, 1] + rows_z[i, r, 2] * z_ref[i, 2]
                if lhs < b_req[i, r] - 1e-9:
                    ref_ok = False
                    break
        for c in range(3):
            z[i, c] = z_ref[i, c] if ref_ok else min(max(x[k, c], z_lo[i, c]), z_hi[i, c])
            u[i, c] = min(max(z[i, c] / scale[i, c], lo[i, c]), hi[i, c])
        slack_var[i] = max(x[k, 3], x[k, 4], 0.0)
    for k in range(fb.shape[0]):
        i = fb[k]
        for c in range(3):
            u[i, c] = u_fb[k, c]
            z[i, c] = u_fb[k, c] * scale[i, c]
    slack[:] = 0.0
    infeasible[:] = False
    intervened[:] = False
    tight[:] = False
    violated[:] = False
    box_tight[:] = False
    deficit[:] = -np.inf
    nonfinite[:] = False
    relaxed[:] = False
    for i in range(n):
        suspect[i] = False
        if not filtered[i]:
            continue
        worst = -np.inf if nr else 0.0
        hard_rows = uncontrollable[i].any()
        hard = force_fb[i] or hard_rows
        keep_out = force_fb[i]
        for r in range(nr):
            lhs = rows_z[i, r, 0] * z[i, 0] + rows_z[i, r, 1] * z[i, 1] + rows_z[i, r, 2] * z[i, 2]
            if keep_row[i, r]:
                # in m/s^2 whatever the row's priority (the norm of its row, see qp_rows)
                weight = math.sqrt(rows_z[i, r, 0] ** 2 + rows_z[i, r, 1] ** 2 + rows_z[i, r, 2] ** 2)
                deficit[i, r] = (b_req[i, r] - lhs) / (weight if weight > 0.0 else 1.0)
                worst = max(worst, deficit[i, r])
                hard = hard or capped[i, r]
                hard_rows = hard_rows or capped[i, r]
                if r >= n_env:
                    keep_out = keep_out or capped[i, r] or deficit[i, r] > slack_tol
            if r >= n_env:
                keep_out = keep_out or uncontrollable[i, r]
            if math.isfinite(b_qp[i, r]) and not force_fb[i]:
                tight[i, r] = abs(b_qp[i, r] - lhs) <= active_tol * max(1.0, abs(b_qp[i, r]))
            violated[i, r] = ((used[i, r] and value[i, r] < 0.0 and relax[i, r] == 0.0)
                              or deficit[i, r] > slack_tol or uncontrollable[i, r])
        s = max(max(worst, 0.0), slack_var[i])
        slack[i] = s if math.isfinite(s) else 0.0
        infeasible[i] = slack[i] > slack_tol or hard
        relaxed[i] = keep_out
        # a failed solve, or a slack that only an inexact solution vouches for: the exact re-solve decides
        suspect[i] = not hard_rows and (solved[i] == 3 or (solved[i] == 2 and not force_fb[i]
                                                            and slack[i] > slack_tol))
        dz = 0.0
        for c in range(3):
            dz += (z[i, c] - z_ref[i, c]) ** 2
            if not force_fb[i]:
                box_tight[i, c] = (abs(z[i, c] - z_lo[i, c]) <= active_tol * max(1.0, abs(z_lo[i, c]))
                                   or abs(z[i, c] - z_hi[i, c]) <= active_tol * max(1.0, abs(z_hi[i, c])))
            if not math.isfinite(u[i, c]):
                nonfinite[i] = True
        intervened[i] = math.sqrt(dz) > intervention_tol or force_fb[i]
    return failed, nonfinite.sum()
