"""The sensing graph: the one-leaf search against scipy's k-d tree, and the sums per UAV."""

import numpy as np
from scipy.spatial import cKDTree

from fieldctl.neighbours import LEAF_SIZE, NeighbourGraph


def test_small_swarms_give_the_k_d_tree_edges_in_its_order():
    # up to LEAF_SIZE points cKDTree is one leaf: the direct pair test must give the same edges,
    # in the same order (the per-UAV sums depend on it, to the last bit)
    rng = np.random.default_rng(2)
    for trial in range(400):
        n = int(rng.integers(2, LEAF_SIZE + 1))
        pos = rng.normal(size=(n, 3)) * rng.uniform(5, 80)
        r = [float(rng.uniform(5, 120)), np.inf][trial % 2]
        pairs = cKDTree(pos).query_pairs(r, output_type="ndarray")
        g = NeighbourGraph.build(pos, r)
        np.testing.assert_array_equal(g.src, np.concatenate((pairs[:, 0], pairs[:, 1])))
        np.testing.assert_array_equal(g.dst, np.concatenate((pairs[:, 1], pairs[:, 0])))


def test_inactive_uavs_are_not_sensed_and_do_not_sense():
    pos = np.array([[0.0, 0, 0], [10, 0, 0], [20, 0, 0], [200, 0, 0]])
    g = NeighbourGraph.build(pos, 15.0, np.array([True, False, True, True]))
    assert len(g.src) == 0
    g = NeighbourGraph.build(pos, 25.0, np.array([True, False, True, True]))
    assert sorted(zip(g.src.tolist(), g.dst.tolist())) == [(0, 2), (2, 0)]


def test_sum_per_uav_is_the_per_column_bincount():
    rng = np.random.default_rng(5)
    pos = rng.normal(size=(30, 3)) * 20  # more than one leaf: the tree's edges
    g = NeighbourGraph.build(pos, 25.0)
    vals = rng.normal(size=(len(g.src), 3))
    ref = np.stack([np.bincount(g.src, weights=vals[:, c], minlength=30) for c in range(3)], axis=1)
    np.testing.assert_array_equal(g.sum_per_uav(vals), ref)
    np.testing.assert_array_equal(g.sum_per_uav(vals[:, 0]), ref[:, 0])
