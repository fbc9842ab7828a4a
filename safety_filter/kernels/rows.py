"""The envelope and separation rows of every UAV, in named stages.

:func:`uav_rows` runs the stages in order:

1. :func:`screen_states`: which UAVs are filtered, their states made finite, their frames;
2. :func:`envelope_stage`: the six envelope rows of every UAV;
3. :func:`screen_edges`: the sensing edges used (a filtered source, an active neighbour with a
   finite message), each neighbour dead-reckoned from its message with its keep-out widened by
   the message's age, and the forced fallbacks (a non-finite message, a neighbour at the same
   position);
4. :func:`group_edges`: the kept edges grouped by source;
5. :func:`select_neighbours`: every UAV's most urgent ``n_sep`` neighbours, in neighbour order;
6. :func:`separation_rows`: their rows, with the responsibility their link gives (which reads
   the neighbour's own choice of stage 5);
7. :func:`queue_solves`: the UAVs flying the fallback, and the QPs to solve.

:func:`envelope_and_separation_rows` is the same with the scratch given as positional arrays
(the interface of the earlier single kernel).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fieldctl.vehicle import CHI, GAMMA, V

from .barrier import cone_row, envelope_row, frames, turn_row
from .params import (_INLINE, _JIT, NO_CONFLICT, ENV_CLIMB, ENV_DESCENT, ENV_FLOOR, ENV_SPEED_MAX, ENV_SPEED_MIN, N_ENV,
                     EdgeScratch, EnvelopeBounds, Messages, RowParams, RowScratch, UavInputs, UavScratch, plain)


# ------------------------------------------------------------------------------------------
@njit(**_INLINE)
def screen_states(inp, uav):
    """Stage 1: ``filtered`` (active and cooperative), ``finite``, the finite states ``st`` and the frames.

    A non-finite state is replaced by level flight at 1 m/s at the origin. Returns
    ``(bad_state, bad_ref)``: the first filtered UAV with a non-finite state, or reference
    command; -1 for none.
    """
    state, u_ref, active, cooperative = inp.state, inp.u_ref, inp.active, inp.cooperative
    st, finite, filtered = uav.st, uav.finite, uav.filtered
    bad_state, bad_ref = -1, -1
    for i in range(state.shape[0]):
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
    frames(st, uav.fr)
    return bad_state, bad_ref


@njit(**_INLINE)
def _envelope_bound(kind, bounds, params):
    """The bound of envelope row ``kind`` and the braking acceleration of its distance (1 if none)."""
    if kind == ENV_SPEED_MIN:
        return bounds.speed_min, 1.0
    if kind == ENV_SPEED_MAX:
        return bounds.speed_max, 1.0
    if kind == ENV_CLIMB:
        return bounds.climb, 1.0
    if kind == ENV_DESCENT:
        return bounds.descent, 1.0
    if kind == ENV_FLOOR:
        return bounds.floor, params.pull_up
    return bounds.ceiling, params.push_over


@njit(**_INLINE)
def envelope_stage(uav, rows, bounds, params):
    """Stage 2: every row cleared (unused), then the envelope rows ``0 .. N_ENV - 1`` of every UAV.

    Row ``kind`` is :func:`envelope_row` with the bound of :class:`EnvelopeBounds`, and
    ``b = -(k_env h + drift)``.
    """
    fr, st, k_env = uav.fr, uav.st, params.envelope_gain
    value, gain, b, used = rows.value, rows.gain, rows.b, rows.used
    value[:] = np.inf
    gain[:] = 0.0
    b[:] = -np.inf
    used[:] = False
    rows.ids[:] = -1
    rows.relax[:] = 0.0
    bound, accel = np.empty(N_ENV), np.empty(N_ENV)
    for r in range(N_ENV):
        bound[r], accel[r] = _envelope_bound(r, bounds, params)
    for i in range(value.shape[0]):     # UAV by UAV, as the rows are laid out
        for r in range(N_ENV):
            h, drift, g0, g2 = envelope_row(r, fr[i, 0], fr[i, 1], fr[i, 2], st[i, 2], bound[r], accel[r])
            value[i, r] = h
            b[i, r] = -(k_env * h + drift)
            gain[i, r, 0], gain[i, r, 2] = g0, g2
            used[i, r] = True


# ------------------------------------------------------------------------------------------
@njit(**_INLINE)
def screen_edges(inp, msgs, uav, edges, params):
    """Stage 3: the edges used, their dead-reckoned neighbours and keep-out radii; the forced fallbacks.

    An edge is kept when its source is filtered and its neighbour active, with a finite
    message; a non-finite one forces the source's fallback (``fb_code`` 1). A kept neighbour is
    dead-reckoned to ``p + v age`` and its keep-out widened by
    ``age_accel * age * (age + 1/k) / 2`` (the bound of :mod:`safety_filter.filter`'s
    docstring); one at the source's position (scaled distance below 1e-6) forces the fallback
    (``fb_code`` 2). Returns ``count`` (N + 1,): the kept edges of UAV ``i`` at ``count[i + 1]``.
    """
    src, dst, heard, age, active = msgs.src, msgs.dst, msgs.heard, msgs.age, inp.active
    st, filtered, fb_code, fb_arg = uav.st, uav.filtered, uav.fb_code, uav.fb_arg
    kept, row, scaled, nb, radius = edges.kept, edges.row, edges.scaled, edges.nb, edges.radius
    sep_radius, age_accel, vscale = params.sep_radius, params.age_accel, params.vertical_scale
    n = st.shape[0]
    fb_code[:] = 0
    fb_arg[:] = -1
    count = np.zeros(n + 1, np.int64)
    inv_k = 1.0 / params.separation_gain
    trig_at = np.full((n, 2), np.nan)     # the (gamma, chi) whose cos and sin are in trig, per neighbour
    trig = np.empty((n, 4))
    for e in range(src.shape[0]):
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
            # dead reckoning at constant velocity: nb[e] = (p + v tau, v). Most edges to j carry the
            # same broadcast: its trigonometry is kept per neighbour (at the angles trig_at) and
            # reused (same inputs, same bits). In the loop, not a helper: a helper taking arrays,
            # with branches, takes and drops a reference to each per edge (see params._INLINE)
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
    for e in range(src.shape[0]):
        if kept[e] and scaled[e] < 1e-6 and fb_code[src[e]] == 0:
            fb_code[src[e]], fb_arg[src[e]] = 2, dst[e]
    return count


@njit(**_INLINE)
def group_edges(src, kept, count, order):
    """Stage 4: the kept edges grouped by source, stably (a counting sort).

    ``count`` (N + 1,) from :func:`screen_edges` becomes the offsets: the kept edges of UAV
    ``i`` are ``order[count[i]:count[i + 1]]``, in edge order. Returns the most kept edges of a UAV.
    """
    n = count.shape[0] - 1
    max_k = 0
    for i in range(n):
        max_k = max(max_k, count[i + 1])
        count[i + 1] += count[i]
    fill = count[:n].copy()
    for e in range(src.shape[0]):
        if kept[e]:
            order[fill[src[e]]] = e
            fill[src[e]] += 1
    return max_k


# ------------------------------------------------------------------------------------------
@njit(**_INLINE)
def _urgency(i, e, st, fr, nb, scaled, radius):
    """Time [s] for UAV ``i`` to reach edge ``e``'s keep-out at the current closing speed (at least 1 m/s)."""
    d0, d1, d2 = nb[e, 0] - st[i, 0], nb[e, 1] - st[i, 1], nb[e, 2] - st[i, 2]
    dv0, dv1, dv2 = nb[e, 3] - fr[i, 5], nb[e, 4] - fr[i, 6], nb[e, 5] - fr[i, 7]
    dist = max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-9)
    closing = -(d0 * dv0 + d1 * dv1 + d2 * dv2) / dist
    return (scaled[e] - radius[e]) / max(closing, 1.0)


@njit(**_INLINE)
def _misses_keep_out(i, e, st, fr, nb, radius, vscale, offset):
    """Whether UAV ``i`` and edge ``e``'s neighbour are not in conflict: outside the keep-out ball,
    their straight relative path misses it (the exact collision cone, no softening, is >= 0)."""
    h, _, _, _, _, length = cone_row(nb[e, 0] - st[i, 0], nb[e, 1] - st[i, 1], vscale * (nb[e, 2] - st[i, 2]),
                                     nb[e, 3] - fr[i, 5], nb[e, 4] - fr[i, 6], vscale * (nb[e, 5] - fr[i, 7]),
                                     radius[e], offset, 0.0)
    return h >= 0.0 and length > 0.0


@njit(**_INLINE)
def _in_neighbour_order(chosen, m, lo, order, dst):
    """The first ``m`` entries of ``chosen`` (indices into ``order[lo:]``) sorted by neighbour id.

    An insertion sort (a handful of rows), so a row keeps its slot (and its warm-started dual)
    from one step to the next while the neighbour set is unchanged.
    """
    for a in range(1, m):
        c = chosen[a]
        key = dst[order[lo + c]]
        bb = a - 1
        while bb >= 0 and dst[order[lo + chosen[bb]]] > key:
            chosen[bb + 1] = chosen[bb]
            bb -= 1
        chosen[bb + 1] = c


@njit(**_INLINE)
def select_neighbours(dst, uav, edges, count, max_k, n_sep, params):
    """Stage 5: every UAV's rows: its ``n_sep`` most urgent kept edges (:func:`_urgency`), in neighbour order.

    With ``params.conflicts_only`` a pair not in conflict (:func:`_misses_keep_out`) gets
    :data:`NO_CONFLICT` added to its urgency: ranked after every conflict, and not held.

    Marks ``edges.row`` and writes ``uav.rows_dropped``. Returns ``(slot_edge, slot_urgency,
    n_rows, dropped)``: per UAV and row slot (N, n_sep) the chosen edge and its urgency, the
    rows per UAV (N,) and the kept edges left out, summed over the UAVs.
    """
    n, st, fr, rows_dropped = count.shape[0] - 1, uav.st, uav.fr, uav.rows_dropped
    conflicts_only = params.conflicts_only and params.look_ahead > 0.0 and params.turn_rate == 0.0
    vscale, offset = params.vertical_scale, params.sep_offset
    order, row, nb, scaled, radius = edges.order, edges.row, edges.nb, edges.scaled, edges.radius
    urgency = np.empty(max_k)
    chosen = np.empty(max_k, np.int64)
    dropped = 0
    rows_dropped[:] = 0
    slot_edge = np.empty((n, n_sep), np.int64)   # the chosen edge of every row, in slot order
    slot_urgency = np.empty((n, n_sep))
    n_rows = np.zeros(n, np.int64)
    for i in range(n):
        lo, hi = count[i], count[i + 1]
        k = hi - lo
        if k == 0:
            continue
        for a in range(k):
            urgency[a] = _urgency(i, order[lo + a], st, fr, nb, scaled, radius)
            if conflicts_only and _misses_keep_out(i, order[lo + a], st, fr, nb, radius, vscale, offset):
                urgency[a] += NO_CONFLICT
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
        _in_neighbour_order(chosen, m, lo, order, dst)
        n_rows[i] = m
        for slot in range(m):
            e = order[lo + chosen[slot]]
            slot_edge[i, slot] = e
            slot_urgency[i, slot] = urgency[chosen[slot]]
            row[e] = True
    return slot_edge, slot_urgency, n_rows, dropped


# ------------------------------------------------------------------------------------------
@njit(**_INLINE)
def separation_rows(inp, msgs, uav, rows, edges, params, slot_edge, slot_urgency, n_rows):
    """Stage 6: the separation rows ``N_ENV + slot`` of the edges chosen by :func:`select_neighbours`.

    Responsibility from the link: a row shares 1/2 only when the neighbour is cooperative,
    ``mutual`` says it hears this UAV, and its own row for this UAV survived its row cap;
    otherwise 1, counted in ``uav.one_way`` for a cooperative neighbour.
    The row is the collision cone of the dead-reckoned neighbour in the ball's coordinates
    ``(x, y, s h)``, phased in by the look-ahead, or with ``turn_rate > 0`` the common-turn
    certificate (:func:`turn_row`). Nine arguments: the stage reads the step's inputs, all three
    scratch groups and the selection of stage 5.
    """
    st, fr, one_way, nb, radius = uav.st, uav.fr, uav.one_way, edges.nb, edges.radius
    dst, mutual, cooperative = msgs.dst, msgs.mutual, inp.cooperative
    value, gain, b, used, ids, relax = rows.value, rows.gain, rows.b, rows.used, rows.ids, rows.relax
    k_sep, vscale, look_ahead, turn_rate = (params.separation_gain, params.vertical_scale, params.look_ahead,
                                            params.turn_rate)
    sep_offset = params.sep_offset
    one_way[:] = 0
    for i in range(n_rows.shape[0]):
        if n_rows[i] == 0:
            continue
        v, cg, sg, cc, sc = fr[i, 0], fr[i, 1], fr[i, 2], fr[i, 3], fr[i, 4]
        # the UAV's frame: e_v, e_chi, e_gamma
        ev0, ev1, ev2 = cg * cc, cg * sc, sg
        ec0, ec1 = -sc, cc
        eg0, eg1, eg2 = -sg * cc, -sg * sc, cg
        for slot in range(n_rows[i]):
            e = slot_edge[i, slot]
            j = dst[e]
            # shared when j hears i and kept its own row for i (in the loop: see screen_edges)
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
            col = N_ENV + slot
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


@njit(**_INLINE)
def queue_solves(uav, params):
    """Stage 7: ``force_fb`` (filtered and below the speed floor or ``fb_code > 0``) and the UAVs to solve.

    Returns ``(m, n_fb)``: the QPs to solve (``uav.solve[:m]``) and the UAVs flying the fallback.
    """
    st, filtered, fb_code, force_fb, solve = uav.st, uav.filtered, uav.fb_code, uav.force_fb, uav.solve
    speed_floor = params.speed_floor
    m, n_fb = 0, 0
    for i in range(st.shape[0]):
        force_fb[i] = filtered[i] and (st[i, V] < speed_floor or fb_code[i] > 0)
        n_fb += force_fb[i]
        if filtered[i] and not force_fb[i]:
            solve[m] = i
            m += 1
    return m, n_fb


# ------------------------------------------------------------------------------------------
@njit(**_INLINE)
def _uav_rows(inp, msgs, bounds, params, n_sep, uav, rows, edges):
    """The body of :func:`uav_rows` (named tuples)."""
    bad_state, bad_ref = screen_states(inp, uav)
    envelope_stage(uav, rows, bounds, params)
    count = screen_edges(inp, msgs, uav, edges, params)
    max_k = group_edges(msgs.src, edges.kept, count, edges.order)
    slot_edge, slot_urgency, n_rows, dropped = select_neighbours(msgs.dst, uav, edges, count, max_k, n_sep, params)
    # the rows, once every UAV's rows are chosen (the responsibility reads the neighbour's choice)
    separation_rows(inp, msgs, uav, rows, edges, params, slot_edge, slot_urgency, n_rows)
    m, n_fb = queue_solves(uav, params)
    return bad_state, bad_ref, dropped, m, n_fb


@njit(**_JIT)
def _uav_rows_kernel(inp, msgs, bounds, params, n_sep, uav, rows, edges):
    """:func:`uav_rows` compiled, its structures given as plain tuples (:func:`plain`)."""
    return _uav_rows(UavInputs(*inp), Messages(*msgs), EnvelopeBounds(*bounds), RowParams(*params), n_sep,
                     UavScratch(*uav), RowScratch(*rows), EdgeScratch(*edges))


def uav_rows(inp, msgs, bounds, params, n_sep, uav, rows, edges):
    """Envelope and separation rows of every UAV, and the reasons for a forced fallback (stages 1-7).

    A neighbour is read only from its edge's message (``msgs.heard``, ``msgs.age``), never from
    ``inp.state``. ``inp`` (:class:`UavInputs`), ``msgs`` (:class:`Messages`), ``bounds``
    (:class:`EnvelopeBounds`), ``params`` (:class:`RowParams`), ``n_sep`` the separation rows
    per UAV; writes every entry of ``uav``, ``edges`` and of the rows of ``rows`` but
    ``priority`` and ``certified`` (the rows from ``N_ENV + n_sep`` on are left unused for
    obstacles and the geofence).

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
    return _uav_rows_kernel(*plain(inp, msgs, bounds, params, n_sep, uav, rows, edges))


def envelope_and_separation_rows(state, u_ref, active, cooperative, src, dst, heard, age, mutual, env_bounds, params,
                                 n_sep, *scratch):
    """:func:`uav_rows` with the scratch given as positional arrays (the earlier single kernel's interface).

    ``env_bounds`` (6,) are the envelope bounds in ``ENV_*`` order; ``scratch`` is, in order,
    ``st, finite, filtered, fr, value, gain, b, used, ids, relax, fb_code, fb_arg, force_fb,
    solve`` (per UAV and row), ``kept, scaled, order, nb, radius, row`` (per edge) and
    ``rows_dropped, one_way`` (per UAV). Twelve arguments and the scratch: kept for the callers
    of that interface (the tests); the filter calls :func:`uav_rows`.
    """
    (st, finite, filtered, fr, value, gain, b, used, ids, relax, fb_code, fb_arg, force_fb, solve,
     kept, scaled, order, nb, radius, row, rows_dropped, one_way) = scratch
    n, nr = value.shape
    uav = UavScratch(st=st, finite=finite, filtered=filtered, fr=fr, fb_code=fb_code, fb_arg=fb_arg,
                     force_fb=force_fb, solve=solve, rows_dropped=rows_dropped, one_way=one_way)
    rows = RowScratch(value=value, gain=gain, b=b, used=used, ids=ids, relax=relax, priority=np.ones((n, nr)),
                      certified=np.zeros((n, nr), bool))
    edges = EdgeScratch(kept=kept, scaled=scaled, order=order, nb=nb, radius=radius, row=row)
    bounds = EnvelopeBounds(*(float(x) for x in env_bounds))
    return uav_rows(UavInputs(state, u_ref, active, cooperative), Messages(src, dst, heard, age, mutual), bounds,
                    params, n_sep, uav, rows, edges)
