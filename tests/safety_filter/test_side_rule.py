"""The side rule in the safety filter's obstacle rows (safety_filter/filter.py, "Side rule", "Obstacles").

Under a side rule a static cylinder gets the tangent half-plane of the prescribed side where it is
usable, and otherwise the certified pieces, whose backup is the turn towards the prescribed side
while its evasive circle is clear; without one, the first clear backup the reference meets, else
the one of largest value. The half-plane itself: its Lie derivative along eq. 1, its sign on each
side, its zero drift on the boundary. The paper runs with ``field+cbf`` (the sides themselves) are in
tests/fieldctl/test_paper_experiments.py.
"""

import numpy as np
import pytest

from fieldctl.scenario import load_scenario
from fieldctl.simulator import make_vehicle
from safety_filter import CBFSafetyFilter
from safety_filter.obstacle_rows import BACKUPS

from safety_filter import barriers as bar
from fieldctl.vehicle import CHI, GAMMA, V

from .test_filter_unit import view_of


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


def filter_for(name):
    sc = load_scenario(name)
    f = CBFSafetyFilter()
    f.reset(sc, make_vehicle(sc))
    return sc, f


@pytest.mark.parametrize("name, side", [("paper-exp2", 1.0), ("paper-exp3", -1.0)])
def test_the_prescribed_turn_is_kept_while_clear(name, side):
    sc, f = filter_for(name)
    assert f.obstacle_rows.side_sign == side
    # both turns clear (far from every solid): the prescribed one, whatever the reference does
    worst = np.array([[8.0, 3.0, 3.0]])
    for free in ([True, True, True], [True, False, False]):
        choice, safest = f.obstacle_rows.choose_backups(worst, np.array([free]))
        assert BACKUPS[choice[0]] == side and not safest[0]   # a preference: straight has the largest value
    # the prescribed turn blocked: the largest value (no clear backup the reference meets)
    blocked = np.array([[2.0, -1.0, -1.0]])
    blocked[0, BACKUPS.index(side)] = -1.0
    blocked[0, BACKUPS.index(-side)] = 4.0
    choice, safest = f.obstacle_rows.choose_backups(blocked, np.zeros((1, 3), bool))
    assert BACKUPS[choice[0]] == -side and safest[0]


def test_without_a_side_rule_the_reference_decides_among_clear_backups():
    sc, f = filter_for("paper-exp1")
    assert f.obstacle_rows.side_sign == 0.0
    worst = np.array([[1.0, 6.0, 3.0], [1.0, 6.0, 3.0], [-1.0, -2.0, -0.5]])
    free = np.array([[False, False, True], [True, True, True], [True, True, True]])
    choice = [BACKUPS[c] for c in f.obstacle_rows.choose_backups(worst, free)[0]]
    # the right turn (the only clear one the reference meets); straight (first of those met);
    # none clear: the largest value
    assert choice == [-1.0, 0.0, -1.0]


def test_paper_exp2_passes_the_first_obstacle_by_the_half_plane():
    # the left rule: a UAV heading for the first cylinder from its south side (the field turns it
    # north) gets the half-plane of the prescribed side while its recovery clears the disc
    sc, f = filter_for("paper-exp2")
    state = np.array([[u.position[0], u.position[1], u.position[2], u.speed, 0.0, 0.0] for u in sc.uavs])
    cx, cy = sc.obstacles[0].center
    state[0, :2] = (cx - 60.0, cy - 4.0)
    f.filter(view_of(sc, state), np.zeros((len(state), 3)))
    assert f.obstacle_rows.last_side_rule[0]


def test_a_state_of_another_size_is_refused():
    sc, f = filter_for("paper-exp2")
    with pytest.raises(ValueError, match=r"state must have shape \(8, 6\)"):
        f.filter(view_of(sc, np.zeros((1, 6))), np.zeros((1, 3)))
