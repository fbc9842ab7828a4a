"""The compiled kernels of the safety filter: the exact active-set solver, and the assembled rows.

The solver is checked against another exact solver (DAQP through qpsolvers) on random QPs of the
filter's form, including degenerate ones (repeated and parallel rows, more candidate rows than
variables); the rows the filter assembles are checked against the barrier functions of
:mod:`safety_filter.barriers` on the same pairs.
"""

import numpy as np
import pytest
import qpsolvers

from fieldctl.neighbours import NeighbourGraph
from fieldctl.vehicle import CHI, GAMMA, H, V
from safety_filter import kernels as K
from safety_filter import barriers as B
from safety_filter.qp import INF, QPLayout


def random_batch(rng, m, lay, degenerate=False):
    """QPs of ``lay``'s form: a box, unit rows in z, bounds that make some rows bind."""
    nr = lay.n_barrier
    rows = rng.normal(size=(m, nr, 3))
    if degenerate:
        rows[:, 1] = rows[:, 0]                 # a repeated row
        rows[:, 2] = -rows[:, 3]                # two opposed rows
        rows[:, 4] = 2.0 * rows[:, 5]           # parallel rows (normalised below)
    rows /= np.linalg.norm(rows, axis=2, keepdims=True)
    z_ref = rng.normal(scale=2.0, size=(m, 3))
    b = np.einsum("mrk,mk->mr", rows, z_ref) + rng.normal(scale=1.5, size=(m, nr))
    absent = rng.random((m, nr)) < 0.2
    b[absent] = -INF
    half = rng.uniform(1.0, 4.0, (m, 3))
    lower, upper = lay.bounds(-half, half, b)
    q = lay.linear_cost(np.clip(z_ref, -half, half), 300.0, 10.0)
    return rows, lower, upper, q


def reference_solution(lay, rows, lower, upper, q, slack_quadratic):
    """The same QP through DAQP (dense inequality form)."""
    nr = lay.n_barrier
    p = np.diag([2.0, 2.0, 2.0, 2.0 * slack_quadratic, 2.0 * slack_quadratic])
    use = lower[5:] > -0.5 * INF
    g = np.zeros((nr, 5))
    g[:, :3] = -rows
    g[:lay.n_env, 4] = -1.0
    g[lay.n_env:, 3] = -1.0
    lb = np.concatenate((lower[:3], [0.0, 0.0]))
    ub = np.concatenate((upper[:3], [np.inf, np.inf]))
    return qpsolvers.solve_qp(p, q, g[use], -lower[5:][use], lb=lb, ub=ub, solver="daqp")


@pytest.mark.parametrize("degenerate", [False, True])
def test_active_set_batch_matches_daqp(degenerate):
    rng = np.random.default_rng(7 if degenerate else 3)
    lay = QPLayout(n_env=2, n_sep=6, n_obs=2, n_geo=0)
    rows, lower, upper, q = random_batch(rng, 300, lay, degenerate)
    x, status = K.solve_batch(rows, lower, upper, q, 100.0, lay.n_env, 100)
    assert np.all(status == 1)
    worst = 0.0
    for k in range(len(q)):
        ref = reference_solution(lay, rows[k], lower[k], upper[k], q[k], 100.0)
        assert ref is not None
        worst = max(worst, float(np.abs(x[k] - ref).max()))
    assert worst < 1e-6
    # feasible: the box, the slacks, every present row
    assert np.all(x[:, :3] >= lower[:, :3] - 1e-9) and np.all(x[:, :3] <= upper[:, :3] + 1e-9)
    assert np.all(x[:, 3:] >= -1e-12)
    slack = np.where(np.arange(lay.n_barrier) < lay.n_env, x[:, 4:5], x[:, 3:4])
    lhs = np.einsum("mrk,mk->mr", rows, x[:, :3]) + slack
    present = lower[:, 5:] > -0.5 * INF
    assert np.all(lhs[present] >= lower[:, 5:][present] - 1e-9)


def test_active_set_never_holds_more_rows_than_variables():
    """Eight rows through one point in 3-D (and both slacks): at most five can be active at once."""
    lay = QPLayout(n_env=0, n_sep=8, n_obs=0, n_geo=0)
    rng = np.random.default_rng(5)
    rows = rng.normal(size=(1, 8, 3))
    rows /= np.linalg.norm(rows, axis=2, keepdims=True)
    target = np.array([3.0, -2.0, 1.0])
    b = rows[0] @ target                         # every row tight at z = target, far from z_ref = 0
    lower, upper = lay.bounds(np.full((1, 3), -10.0), np.full((1, 3), 10.0), b[None, :])
    q = lay.linear_cost(np.zeros((1, 3)), 300.0, 10.0)
    x, status = K.solve_batch(rows, lower, upper, q, 100.0, lay.n_env, 100)
    ref = reference_solution(lay, rows[0], lower[0], upper[0], q[0], 100.0)
    assert status[0] == 1 and np.abs(x[0] - ref).max() < 1e-6


def test_assembled_separation_rows_equal_the_barrier_function():
    """The rows kernel writes, per UAV, the neighbours' collision cones of ``barriers.separation``."""
    rng = np.random.default_rng(2)
    n = 12
    st = np.zeros((n, 6))
    st[:, :2] = rng.uniform(0.0, 120.0, (n, 2))
    st[:, H] = 100.0 + rng.uniform(-3.0, 3.0, n)
    st[:, V] = rng.uniform(11.0, 24.0, n)
    st[:, CHI] = rng.uniform(-np.pi, np.pi, n)
    st[:, GAMMA] = rng.uniform(-0.1, 0.1, n)
    graph = NeighbourGraph.from_states(st, 80.0)
    n_sep, vs, radius, offset = 16, 1.3, 4.0, 0.6
    nb = 6 + n_sep
    env_bounds = np.array([10.2, 24.8, 4.9, 4.9, 20.0, 300.0])
    params = K.RowParams(pull_up=2.0, push_over=2.0, envelope_gain=2.0, separation_gain=1.0, vertical_scale=vs,
                         sep_radius=radius, sep_offset=offset, look_ahead=0.0, speed_floor=1.0, age_accel=13.0,
                         turn_rate=0.0)
    out = dict(st=np.empty((n, 6)), finite=np.empty(n, bool), filtered=np.empty(n, bool), fr=np.empty((n, 8)),
               value=np.empty((n, nb)), gain=np.empty((n, nb, 3)), b=np.empty((n, nb)), used=np.empty((n, nb), bool),
               ids=np.empty((n, nb), np.intp), relax=np.empty((n, nb)), fb_code=np.empty(n, np.intp),
               fb_arg=np.empty(n, np.intp), force_fb=np.empty(n, bool), solve=np.empty(n, np.intp))
    e = len(graph.src)
    coop = np.ones(n, bool)
    coop[3] = False                              # a non-cooperative neighbour takes the whole share
    res = K.envelope_and_separation_rows(st, np.zeros((n, 3)), np.ones(n, bool), coop, graph.src, graph.dst,
                                         graph.heard, graph.age, graph.mutual, env_bounds, params, n_sep,
                                         *out.values(),
                                         np.empty(e, bool), np.empty(e), np.empty(e, np.intp), np.empty((e, 6)),
                                         np.empty(e), np.empty(e, bool), np.empty(n, np.intp), np.empty(n, np.intp))
    bad_state, bad_ref, dropped, m, n_fb = res
    assert (bad_state, bad_ref, dropped, n_fb) == (-1, -1, 0, 0) and m == int(coop.sum())
    fr = B.frame(st)
    checked = 0
    for i in np.flatnonzero(coop):
        mine = np.sort(graph.dst[graph.src == i])
        assert out["ids"][i, 6:6 + len(mine)].tolist() == mine.tolist()
        if not len(mine):
            continue
        rows = B.separation(st[mine, :3] - st[i, :3], fr.velocity[mine] - fr.velocity[i],
                            fr.take(np.full(len(mine), i)), vs, radius, offset)
        cols = slice(6, 6 + len(mine))
        np.testing.assert_allclose(out["value"][i, cols], rows.value, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(out["gain"][i, cols], rows.gain, rtol=1e-12, atol=1e-9)
        share = np.where(coop[mine], 0.5, 1.0)
        np.testing.assert_allclose(out["b"][i, cols], -share * (1.0 * rows.value + rows.drift), rtol=1e-12, atol=1e-9)
        checked += len(mine)
    assert checked > 20
    # the envelope rows are barriers' functions too
    env = B.speed_min(fr, 10.2), B.altitude_floor(st[:, H], fr, 20.0, 2.0)
    np.testing.assert_allclose(out["value"][:, 0], env[0].value)
    np.testing.assert_allclose(out["b"][:, 4], -(2.0 * env[1].value + env[1].drift))
