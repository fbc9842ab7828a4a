"""Neighbour search by k-d tree (scipy's cKDTree): who each UAV senses within its range.

The simulator builds one :class:`NeighbourGraph` per step and hands it to the controller and the
filter, so neither builds its own tree and neither can look further than its sensing range. The
graph is a list of directed edges ``(i, j)``: UAV ``i`` senses UAV ``j``. Everything downstream
works on the edge arrays (``np.add.at`` / ``np.bincount`` to sum per UAV), never on an N x N
array and never with a Python loop over pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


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
        everyone = active is None or bool(np.all(active))
        idx = None if everyone else np.flatnonzero(active)
        if (n if everyone else len(idx)) < 2 or sensing_range <= 0:
            empty = np.zeros(0, dtype=np.intp)
            return cls(empty, empty, n)
        pts = positions if everyone else positions[idx]
        tree = cKDTree(pts)
        if max_neighbours is None:
            radius = sensing_range if np.isfinite(sensing_range) else np.inf
            pairs = tree.query_pairs(radius, output_type="ndarray")
            src = np.concatenate((pairs[:, 0], pairs[:, 1]))
            dst = np.concatenate((pairs[:, 1], pairs[:, 0]))
        else:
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
        """Sum per-edge values (E,) or (E, k) onto their source UAV."""
        if values.ndim == 1:
            return np.bincount(self.src, weights=values, minlength=self.count)
        cols = [np.bincount(self.src, weights=values[:, c], minlength=self.count)
                for c in range(values.shape[1])]
        return np.stack(cols, axis=1)
