"""State-based conflict detection (comparisons.conflicts) against hand-computed geometry."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from comparisons.conflicts import all_pairs, detect_conflicts, pair_keys, vertical_window
from fieldctl.neighbours import NeighbourGraph


def crossing(intruder_h=100.0, intruder_vs=0.0):
    """A flies east at 10 m/s from the origin; B flies north at 10 m/s from (40, -50).

    By hand: d = (40, -50), dv = (-10, 10), t_cpa = -(d.dv)/|dv|^2 = 900/200 = 4.5 s,
    d(4.5) = (-5, -5), so d_cpa = sqrt(50) = 7.0711 m. With R = 10 m the half-width is
    sqrt(100 - 50) / sqrt(200) = 0.5 s: the horizontal window is [4.0, 5.0] s.
    """
    pos = np.array([[0.0, 0.0, 100.0], [40.0, -50.0, intruder_h]])
    vel = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, intruder_vs]])
    return pos, vel


def test_crossing_cpa_and_window_by_hand():
    pos, vel = crossing()
    cs = detect_conflicts(pos, vel, [0], [1], radius=10.0, height=3.0, lookahead=10.0)
    assert cs.t_cpa[0] == pytest.approx(4.5)
    assert cs.d_cpa[0] == pytest.approx(math.sqrt(50.0))
    assert cs.dist[0] == pytest.approx(math.hypot(40.0, 50.0))
    assert cs.t_in[0] == pytest.approx(4.0)
    assert cs.t_out[0] == pytest.approx(5.0)
    assert cs.conflict[0] and not cs.los[0]
    np.testing.assert_allclose(cs.miss_vector[0], [-5.0, -5.0])
    np.testing.assert_allclose(cs.rel_pos[0], [40.0, -50.0])
    np.testing.assert_allclose(cs.rel_vel[0], [-10.0, 10.0])


def test_lookahead_bounds_the_entry_time():
    pos, vel = crossing()
    assert detect_conflicts(pos, vel, [0], [1], 10.0, 3.0, lookahead=4.01).conflict[0]
    assert not detect_conflicts(pos, vel, [0], [1], 10.0, 3.0, lookahead=4.0).conflict[0]
    assert not detect_conflicts(pos, vel, [0], [1], 7.0, 3.0, lookahead=10.0).conflict[0]  # d_cpa = 7.07 > 7


def test_vertical_window_cuts_the_horizontal_one():
    # B 10 m above, descending at 2 m/s: |10 - 2 t| < 3 for t in (3.5, 6.5); combined [4, 5]
    pos, vel = crossing(intruder_h=110.0, intruder_vs=-2.0)
    cs = detect_conflicts(pos, vel, [0], [1], 10.0, 3.0, 10.0)
    assert cs.conflict[0]
    assert cs.t_in[0] == pytest.approx(4.0) and cs.t_out[0] == pytest.approx(5.0)
    # descending at 4 m/s: vertical window (1.75, 3.25) ends before the horizontal one opens
    pos, vel = crossing(intruder_h=110.0, intruder_vs=-4.0)
    cs = detect_conflicts(pos, vel, [0], [1], 10.0, 3.0, 10.0)
    assert not cs.conflict[0]
    lo, hi = vertical_window(np.array([10.0]), np.array([-4.0]), 3.0)
    assert lo[0] == pytest.approx(1.75) and hi[0] == pytest.approx(3.25)


def test_level_pair_outside_height_never_conflicts():
    pos, vel = crossing(intruder_h=105.0)
    cs = detect_conflicts(pos, vel, [0], [1], 10.0, 3.0, 10.0)
    assert cs.d_cpa[0] == pytest.approx(math.sqrt(50.0))
    assert not cs.conflict[0]
    lo, hi = vertical_window(np.array([5.0, 1.0]), np.array([0.0, 0.0]), 3.0)
    assert (lo[0], hi[0]) == (np.inf, -np.inf)
    assert (lo[1], hi[1]) == (-np.inf, np.inf)


def test_zero_relative_velocity():
    pos = np.array([[0.0, 0.0, 50.0], [0.0, 2.0, 50.0], [0.0, 5.0, 50.0]])
    vel = np.tile([12.0, 0.0, 0.0], (3, 1))
    cs = detect_conflicts(pos, vel, [0, 0], [1, 2], radius=3.0, height=3.0, lookahead=10.0)
    np.testing.assert_array_equal(cs.t_cpa, [0.0, 0.0])
    np.testing.assert_allclose(cs.d_cpa, [2.0, 5.0])
    np.testing.assert_array_equal(cs.conflict, [True, False])
    np.testing.assert_array_equal(cs.los, [True, False])
    assert cs.t_in[0] == -np.inf and cs.t_out[0] == np.inf
    assert cs.t_in[1] == np.inf and cs.t_out[1] == -np.inf


def test_diverging_pair_and_pair_inside_zone():
    pos = np.array([[0.0, 0.0, 50.0], [20.0, 0.0, 50.0], [2.0, 0.0, 50.0]])
    vel = np.array([[-10.0, 0.0, 0.0], [10.0, 0.0, 0.0], [-15.0, 0.0, 0.0]])
    cs = detect_conflicts(pos, vel, [0, 0], [1, 2], 3.0, 3.0, 10.0)
    # 0-1: past CPA (t_cpa = -1 s), flying apart
    assert cs.t_cpa[0] == pytest.approx(-1.0) and not cs.conflict[0]
    # 0-2: 2 m apart, d(t) = 2 - 5 t: inside |d| < 3 from t = -0.2 s to 1 s
    assert cs.los[1] and cs.conflict[1]
    assert cs.t_in[1] == pytest.approx(-0.2) and cs.t_out[1] == pytest.approx(1.0)


def test_directed_pairs_are_symmetric():
    rng = np.random.default_rng(3)
    pos = rng.uniform(-50, 50, (12, 3))
    vel = rng.uniform(-15, 15, (12, 3))
    src, dst = all_pairs(12)
    a = detect_conflicts(pos, vel, src, dst, 8.0, 4.0, 10.0)
    b = detect_conflicts(pos, vel, dst, src, 8.0, 4.0, 10.0)
    np.testing.assert_allclose(a.t_cpa, b.t_cpa)
    np.testing.assert_allclose(a.d_cpa, b.d_cpa)
    np.testing.assert_array_equal(a.conflict, b.conflict)
    np.testing.assert_allclose(a.miss_vector, -b.miss_vector, atol=1e-9)


def test_neighbour_graph_edges_match_all_pairs():
    rng = np.random.default_rng(5)
    pos = rng.uniform(0, 100, (15, 3))
    vel = rng.uniform(-10, 10, (15, 3))
    g = NeighbourGraph.build(pos, 40.0)
    on_edges = detect_conflicts(pos, vel, g.src, g.dst, 5.0, 3.0, 10.0)
    src, dst = all_pairs(15, directed=True)
    full = detect_conflicts(pos, vel, src, dst, 5.0, 3.0, 10.0)
    keys = pair_keys(src, dst, 15)
    idx = np.searchsorted(keys, pair_keys(g.src, g.dst, 15), sorter=np.argsort(keys))
    idx = np.argsort(keys)[idx]
    np.testing.assert_array_equal(on_edges.conflict, full.conflict[idx])
    np.testing.assert_allclose(on_edges.t_cpa, full.t_cpa[idx])


def test_all_pairs():
    src, dst = all_pairs(4)
    assert list(zip(src, dst)) == [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    src, dst = all_pairs(4, directed=True)
    assert len(src) == 12 and np.all(src != dst)
    assert len(set(zip(src, dst))) == 12
    assert len(all_pairs(1)[0]) == 0
    with pytest.raises(ValueError, match="n: must be a whole number"):
        all_pairs(-1)


def test_select_keeps_the_pairs():
    pos, vel = crossing()
    cs = detect_conflicts(pos, vel, [0, 1], [1, 0], 10.0, 3.0, 10.0)
    sub = cs.select(np.array([False, True]))
    assert sub.count == 1 and sub.src[0] == 1 and sub.radius == 10.0


@pytest.mark.parametrize("kwargs, message", [
    (dict(radius=0.0, height=3.0, lookahead=10.0), "radius"),
    (dict(radius=3.0, height=-1.0, lookahead=10.0), "height"),
    (dict(radius=3.0, height=3.0, lookahead=0.0), "lookahead"),
])
def test_invalid_zone(kwargs, message):
    pos, vel = crossing()
    with pytest.raises(ValueError, match=message):
        detect_conflicts(pos, vel, [0], [1], **kwargs)


def test_shape_errors():
    with pytest.raises(ValueError, match="positions and velocities"):
        detect_conflicts(np.zeros((2, 2)), np.zeros((2, 2)), [0], [1], 3.0, 3.0, 10.0)
    with pytest.raises(ValueError, match="same length"):
        detect_conflicts(np.zeros((2, 3)), np.zeros((2, 3)), [0, 1], [1], 3.0, 3.0, 10.0)


finite = st.floats(-100.0, 100.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.tuples(finite, finite), st.tuples(finite, finite))
def test_cpa_is_the_minimum_of_the_projected_distance(d, dv):
    pos = np.array([[0.0, 0.0, 0.0], [d[0], d[1], 0.0]])
    vel = np.array([[0.0, 0.0, 0.0], [dv[0], dv[1], 0.0]])
    cs = detect_conflicts(pos, vel, [0], [1], 5.0, 3.0, 10.0)
    d, dv = np.array(d), np.array(dv)
    at_cpa = np.hypot(*(d + dv * cs.t_cpa[0]))
    assert cs.d_cpa[0] == pytest.approx(at_cpa, abs=1e-6 * (1 + np.abs(d).max()))
    for t in (cs.t_cpa[0] - 0.5, cs.t_cpa[0] + 0.5):
        assert np.hypot(*(d + dv * t)) >= cs.d_cpa[0] - 1e-6 * (1 + np.abs(d).max())


def test_heard_states_replace_the_intruders():
    # the ownship reads itself from positions, the intruder from what it heard
    pos, vel = crossing()
    heard_pos = pos[[1]].copy()  # one row per pair: what 0 heard of 1
    heard_vel = vel[[1]].copy()
    heard_pos[0] = [40.0, -60.0, 100.0]  # an older report: 10 m further south
    cs = detect_conflicts(pos, vel, [0], [1], 10.0, 3.0, 10.0, heard_positions=heard_pos, heard_velocities=heard_vel)
    # d = (40, -60), dv = (-10, 10): t_cpa = 1000 / 200 = 5 s, d(5) = (-10, -10), d_cpa = 14.14 m
    assert cs.t_cpa[0] == pytest.approx(5.0)
    assert cs.d_cpa[0] == pytest.approx(math.sqrt(200.0))
    assert not cs.conflict[0]
    with pytest.raises(ValueError, match="heard_positions"):
        detect_conflicts(pos, vel, [0], [1], 10.0, 3.0, 10.0, heard_positions=np.zeros((3, 3)),
                         heard_velocities=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="give both"):
        detect_conflicts(pos, vel, [0], [1], 10.0, 3.0, 10.0, heard_positions=heard_pos)
