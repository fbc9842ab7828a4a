"""Neighbour search by k-d tree (scipy's cKDTree): who each UAV senses within its range.

The simulator builds one :class:`NeighbourGraph` per step and hands it to the controller and the
filter, so neither builds its own tree and neither can look further than its sensing range. Up to
:data:`LEAF_SIZE` UAVs the tree would be a single leaf, which scipy searches pair by pair; there the
pairs are tested directly (same test, same order, same edges) without building the tree. The
graph is a list of directed edges ``(i, j)``: UAV ``i`` senses UAV ``j``. Everything downstream
works on the edge arrays (``np.add.at`` / ``np.bincount`` to sum per UAV), never on an N x N
array and never with a Python loop over pairs.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

LEAF_SIZE = 16
"""cKDTree's default leaf size: a tree of at most this many points is one leaf."""


@functools.lru_cache(maxsize=16)
def _columns(k: int) -> np.ndarray:
    c = np.arange(k)
    c.setflags(write=False)
    return c


@functools.lru_cache(maxsize=LEAF_SIZE + 1)
def _leaf_pairs(n: int) -> tuple[np.ndarray, ...]:
    """Pairs i < j of n points in the order a one-leaf cKDTree visits them (i, then j, ascending),
    and the directed edges of those pairs as :meth:`NeighbourGraph.build` lists them (i -> j, then j -> i)."""
    i, j = np.triu_indices(n, 1)
    out = (i, j, np.concatenate((i, j)), np.concatenate((j, i)))
    for a in out:
        a.setflags(write=False)
    return out


@dataclass(frozen=True)
class NeighbourGraph:
    """Directed sensing edges. ``src[k]`` senses ``dst[k]``; both index the UAV rows."""

    src: np.ndarray
    dst: np.ndarray
    count: int

    @classmethod
    def build(cls, positions: np.ndarray, sensing_range: float, active: np.ndarray | None = None,
              max_neighbours: int | None = None) -> "NeighbourGraph":
        """Edges between active UAVs closer than ``sensing_range`` (3-D Euclidean distance).

        With ``max_neighbours`` each UAV keeps only its nearest ``max_neighbours`` (the graph is
        then directed and may be asymmetric, as a real capped receiver would be).
        """
        n = len(positions)
        everyone = active is None or np.count_nonzero(active) == n
        idx = None if everyone else np.flatnonzero(active)
        if (n if everyone else len(idx)) < 2 or sensing_range <= 0:
            empty = np.zeros(0, dtype=np.intp)
            return cls(empty, empty, n)
        pts = positions if everyone else positions[idx]
        if max_neighbours is None:
            radius = sensing_range if math.isfinite(sensing_range) else math.inf
            if len(pts) <= LEAF_SIZE:
                # the leaf search of query_pairs: squared distance (dx^2 + dy^2) + dz^2 <= r^2
                i, j, src_all, dst_all = _leaf_pairs(len(pts))
                d = pts.take(i, axis=0) - pts.take(j, axis=0)
                close = np.einsum("ij,ij->i", d, d) <= radius * radius
                close = np.concatenate((close, close))
                src, dst = src_all[close], dst_all[close]
            else:
                pairs = cKDTree(pts).query_pairs(radius, output_type="ndarray")
                src = np.concatenate((pairs[:, 0], pairs[:, 1]))
                dst = np.concatenate((pairs[:, 1], pairs[:, 0]))
        else:
            tree = cKDTree(pts)
            k = min(max_neighbours + 1, len(pts))
            dist, nb = tree.query(pts, k=k, distance_upper_bound=sensing_range)
            dist, nb = dist[:, 1:], nb[:, 1:]
            ok = np.isfinite(dist)
            src = np.repeat(np.arange(len(pts)), ok.sum(axis=1))
            dst = nb[ok]
        if not everyone:
            src, dst = idx[src], idx[dst]
        return cls(src.astype(np.intp, copy=False), dst.astype(np.intp, copy=False), n)

    def subset(self, keep: np.ndarray) -> "NeighbourGraph":
        """The edges where ``keep`` is True (e.g. the messages that got through)."""
        return NeighbourGraph(self.src[keep], self.dst[keep], self.count)

    def degree(self) -> np.ndarray:
        return np.bincount(self.src, minlength=self.count)

    def sum_per_uav(self, values: np.ndarray) -> np.ndarray:
        """Sum per-edge values (E,) or (E, k) onto their source UAV (in edge order, per UAV)."""
        if values.ndim == 1:
            return np.bincount(self.src, weights=values, minlength=self.count)
        k = values.shape[1]
        # one bincount over the flattened rows: bin src * k + c gets column c of the edges of src
        bins = (self.src[:, None] * k + _columns(k)).ravel()
        return np.bincount(bins, weights=values.ravel(), minlength=self.count * k).reshape(self.count, k)
