"""Barriers one pair or one UAV at a time: the collision cone, the envelope rows, the common turn.

:func:`cone_row` is the collision-cone barrier (C3BF) of
:func:`safety_filter.barriers.collision_cone`, for one pair, and :func:`envelope_row` the
envelope barriers of :mod:`safety_filter.barriers` for one UAV; the functions there are their
array forms (one implementation of each barrier). :func:`turn_row` is the common-turn
separation certificate, :func:`frames` the velocity frames every row is written in.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fieldctl.vehicle import CHI, GAMMA, V

from .params import _JIT, ENV_CLIMB, ENV_DESCENT, ENV_FLOOR, ENV_SPEED_MAX, ENV_SPEED_MIN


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


# ten scalar arguments: one pair's geometry, kept scalar so that the row kernels call it without
# building arrays (as cone_row)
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
