"""The side rule in the safety filter's obstacle rows (safety_filter/filter.py, "Side rule").

The tangent half-plane of :func:`safety_filter.barriers.side_tangent`: its Lie derivative along
eq. 1, its sign on each side, its zero drift on the boundary; and a run without a side rule
(paper-exp1) that is bit-identical to the filter before the side rule was added. The paper runs
with ``field+cbf`` (the sides themselves) are in tests/fieldctl/test_paper_experiments.py.
"""


import numpy as np
import pytest

from comparisons.methods import build_method
from fieldctl.scenario import load_scenario
from fieldctl.simulator import simulate
from fieldctl.vehicle import CHI, GAMMA, V
from safety_filter import barriers as bar

CENTRE = np.array([30.0, 5.0, 0.0])
RADIUS = 9.0


def rows_at(state, sigma):
    fr = bar.frame(state)
    return bar.side_tangent(CENTRE - state[:, :3], -fr.velocity, fr, RADIUS, sigma)


def states(m=40, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack((rng.normal(0, 8, (m, 2)), np.full(m, 50.0), rng.uniform(10, 20, m),
                            rng.uniform(-0.2, 0.2, m), rng.uniform(-3, 3, m)))


@pytest.mark.parametrize("sigma", [1.0, -1.0])
def test_lie_derivative_matches_finite_differences(sigma):
    st = states()
    rng = np.random.default_rng(1)
    u = rng.normal(0, 0.3, (len(st), 3))
    rows, _, _ = rows_at(st, sigma)
    fr = bar.frame(st)
    sd = np.zeros_like(st)
    sd[:, :3] = fr.velocity
    sd[:, V], sd[:, CHI], sd[:, GAMMA] = u[:, 0], u[:, 1], u[:, 2]
    eps = 1e-6
    num = (rows_at(st + eps * sd, sigma)[0].value - rows_at(st - eps * sd, sigma)[0].value) / (2 * eps)
    np.testing.assert_allclose(rows.drift + np.einsum("mk,mk->m", rows.gain, u), num, rtol=1e-5, atol=1e-6)


def test_sign_by_side_and_relative_degree_one():
    # the UAV at the origin, the disc 30 m ahead: heading left of the left tangent passes it on the left
    alpha = np.arcsin(RADIUS / np.hypot(30.0, 5.0))
    bearing = np.arctan2(5.0, 30.0)
    for chi, left_ok, right_ok in ((bearing + alpha + 0.1, True, False), (bearing, False, False),
                                   (bearing - alpha - 0.1, False, True)):
        st = np.array([[0.0, 0.0, 50.0, 12.0, 0.0, chi]])
        (left, dl, _), (right, dr, _) = rows_at(st, 1.0), rows_at(st, -1.0)
        assert (left.value[0] >= 0) == left_ok and (dl[0] <= 0) == left_ok
        assert (right.value[0] >= 0) == right_ok and (dr[0] <= 0) == right_ok
        assert left.gain[0, 1] > 0 > right.gain[0, 1]   # a left turn raises the left rule's h


def test_drift_is_zero_on_the_tangent():
    # flying exactly along the left tangent: straight flight keeps h = 0 (the line stays tangent)
    p = np.array([30.0, 5.0])
    rho = np.hypot(*p)
    alpha = np.arcsin(RADIUS / rho)
    chi = np.arctan2(p[1], p[0]) + alpha
    st = np.array([[0.0, 0.0, 50.0, 12.0, 0.0, chi]])
    fr = bar.frame(st)
    rows, _, _ = bar.side_tangent(CENTRE - st[:, :3], -fr.velocity, fr, RADIUS, 1.0, soft=0.0)
    assert abs(rows.value[0]) < 1e-9
    assert abs(rows.drift[0]) < 1e-9


def test_no_side_rule_takes_the_unchanged_cone_path(monkeypatch):
    """Without a side rule the side rows are never built: paper-exp1's filter is the plain cone's."""
    from safety_filter.filter import CBFSafetyFilter

    def refuse(*args, **kwargs):
        raise AssertionError("side rows built without a side rule")

    monkeypatch.setattr(CBFSafetyFilter, "_side_rule_rows", refuse)
    sc = load_scenario("paper-exp1")
    assert sc.field_params.side_rule == "none" and sc.obstacles
    ctrl, filt = build_method("field+cbf", sc, 0)
    log = simulate(sc, ctrl, filt, seed=0, method="field+cbf")
    assert log.error is None and np.isfinite(log.arrival_time).all()  # flown past both obstacles
