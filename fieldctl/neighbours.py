"""Neighbour search by k-d tree (scipy's cKDTree): who each UAV senses within its range.

The simulator builds one :class:`NeighbourGraph` per step and hands it to the controller and the
filter, so neither builds its own tree and neither can look further than its sensing range. Up to
:data:`LEAF_SIZE` UAVs the tree would be a single leaf, which scipy searches pair by pair; there the
pairs are tested directly (same test, same order, same edges) without building the tree. The
graph is a list of directed edges ``(i, j)``: UAV ``i`` senses UAV ``j``. Everything downstream
works on the edge arrays (``np.add.at`` / ``np.bincount`` to sum per UAV), never on an N x N
array and never with a Python loop over pairs.

Each edge also carries its message: what ``src`` last heard of ``dst`` (``heard``, the state
``dst`` broadcast), how old that message is (``age``) and whether ``dst`` hears ``src`` in the
same graph (``mutual``). A decentralized method reads its neighbours only from these per-edge
arrays; the simulator fills them from the broadcasts with their latency and drops (see
:class:`fieldctl.simulator.Simulator`). :meth:`NeighbourGraph.from_states` builds a graph whose
messages are the given states, fresh, for tests and for callers without faults.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

LEAF_SIZE = 16
"""cKDTree's default leaf size: a tree of at most this many points is one leaf."""

_CONSTANT = {"true": np.ones(0, dtype=bool), "zero": np.zeros(0)}


def _constant(kind: str, length: int) -> np.ndarray:
    """A read-only array of ``length`` True (``kind="true"``) or 0.0 (``"zero"``): a view of one
    shared buffer, so that the per-step ``mutual`` and ``age`` of a graph without faults cost no
    allocation."""
    buf = _CONSTANT[kind]
    if len(buf) < length:
        buf = np.full(max(length, 2 * len(buf), 64), kind == "true", dtype=buf.dtype)
        buf.setflags(write=False)
        _CONSTANT[kind] = buf
    return buf[:length]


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


def edge_keys(src: np.ndarray, dst: np.ndarray, n: int) -> np.ndarray:
    """One int64 key per directed edge, ``src * n + dst`` (sorting them sorts by src, then dst)."""
    return np.asarray(src, np.int64) * np.int64(n) + np.asarray(dst, np.int64)


def find_keys(sorted_keys: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each of ``keys`` is in the ascending array ``sorted_keys``: ``(found, index)``.

    ``index[k]`` is the position of ``keys[k]`` in ``sorted_keys`` where ``found[k]``, and
    meaningless elsewhere. Binary search: O(len(keys) log len(sorted_keys)), no N x N array.
    """
    if len(sorted_keys) == 0:
        return np.zeros(len(keys), dtype=bool), np.zeros(len(keys), dtype=np.intp)
    at = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return sorted_keys[at] == keys, at


def mutual_edges(src: np.ndarray, dst: np.ndarray, n: int) -> np.ndarray:
    """Per directed edge ``src[k] -> dst[k]``: is the reverse edge ``dst[k] -> src[k]`` among the edges too?

    Sorts the keys ``src * n + dst`` and looks the reversed keys up by binary search (O(E log E),
    no N x N array). Duplicate edges are allowed.
    """
    if len(src) == 0:
        return np.zeros(0, dtype=bool)
    found, _ = find_keys(np.sort(edge_keys(src, dst, n)), edge_keys(dst, src, n))
    return found


@dataclass(frozen=True)
class NeighbourGraph:
    """Directed sensing edges and the message each one carries.

    Attributes
    ----------
    src, dst : ndarray of int, (E,)
        ``src[k]`` senses (hears) ``dst[k]``; both index the UAV rows.
    count : int
        Number of UAVs N.
    heard : ndarray (E, 6) or None
        The state (x, y, h, V, gamma, chi) of UAV ``dst[k]`` as last heard by ``src[k]``: its
        broadcast (its own state estimate), ``age[k]`` seconds old. ``None`` on a graph built from
        positions alone (:meth:`build`), which carries no messages.
    age : ndarray (E,) or None
        Seconds since the message in ``heard[k]`` was sent: the link's latency, plus ``dt`` per
        step it has been carried because the newer messages were dropped. 0 without faults.
    mutual : ndarray of bool (E,) or None
        The reverse edge ``dst[k] -> src[k]`` is in this graph too: both UAVs hear each other
        this step. Always consistent with the edges of this graph (:meth:`subset` recomputes it).
    """

    src: np.ndarray
    dst: np.ndarray
    count: int
    heard: np.ndarray | None = None
    age: np.ndarray | None = None
    mutual: np.ndarray | None = None

    @property
    def has_messages(self) -> bool:
        """The edges carry ``heard`` states and their ``age``."""
        return self.heard is not None

    @classmethod
    def from_states(cls, states: np.ndarray, sensing_range: float, active: np.ndarray | None = None,
                    max_neighbours: int | None = None, age: float = 0.0) -> "NeighbourGraph":
        """:meth:`build` on the positions of ``states`` (N, 6), then :meth:`with_messages` of ``states``.

        Every edge hears its neighbour's row of ``states``, ``age`` seconds old: the graph of a
        step without faults (``age = 0``), or of a hand-made view.
        """
        states = np.asarray(states, float)
        return cls.build(states[:, :3], sensing_range, active, max_neighbours).with_messages(states, age)

    def with_messages(self, broadcast: np.ndarray, age=0.0) -> "NeighbourGraph":
        """This graph with every edge hearing ``broadcast[dst]``, ``age`` seconds old.

        Parameters
        ----------
        broadcast : ndarray (N, 6)
            What each UAV broadcast (the same message reaches every UAV that hears it).
        age : float or ndarray (E,)
            Age of each edge's message [s].

        Returns
        -------
        NeighbourGraph
            With ``heard``, ``age`` and ``mutual`` filled in.
        """
        broadcast = np.asarray(broadcast, float)
        if broadcast.shape != (self.count, 6):
            raise ValueError(f"broadcast: must be an ({self.count}, 6) array of states, got {broadcast.shape}")
        heard = broadcast.take(self.dst, axis=0)
        e = len(self.src)
        if np.ndim(age) == 0:  # one age for every edge (0: a shared read-only array of zeros)
            ages = _constant("zero", e) if age == 0.0 else np.full(e, float(age))
        else:
            ages = np.array(age, float)
            if ages.shape != (e,):
                raise ValueError(f"age: must be a number or an array of {e} ages, got shape {ages.shape}")
        mutual = self.mutual if self.mutual is not None else mutual_edges(self.src, self.dst, self.count)
        return NeighbourGraph(self.src, self.dst, self.count, heard, ages, mutual)

    @classmethod
    def build(cls, positions: np.ndarray, sensing_range: float, active: np.ndarray | None = None,
              max_neighbours: int | None = None) -> "NeighbourGraph":
        """Edges between active UAVs closer than ``sensing_range`` (3-D Euclidean distance).

        With ``max_neighbours`` each UAV keeps only its nearest ``max_neighbours`` (the graph is
        then directed and may be asymmetric, as a real capped receiver would be). The graph has
        ``mutual`` but no messages (``heard`` and ``age`` are ``None``): add them with
        :meth:`with_messages`, or use :meth:`from_states`.
        """
        n = len(positions)
        # idx: the active UAVs' indices, None when every UAV is active
        idx = None if active is None or np.count_nonzero(active) == n else np.flatnonzero(active)
        if (n if idx is None else len(idx)) < 2 or sensing_range <= 0:
            empty = np.zeros(0, dtype=np.intp)
            return cls(empty, empty, n, mutual=_constant("true", 0))
        pts = positions if idx is None else positions[idx]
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
        if idx is not None:
            src, dst = idx[src], idx[dst]
        src, dst = src.astype(np.intp, copy=False), dst.astype(np.intp, copy=False)
        # without a cap the pairs come in both directions: every edge is mutual
        mutual = _constant("true", len(src)) if max_neighbours is None else mutual_edges(src, dst, n)
        return cls(src, dst, n, mutual=mutual)

    def subset(self, keep: np.ndarray) -> "NeighbourGraph":
        """The edges where ``keep`` is True (e.g. the messages that got through).

        ``heard`` and ``age`` stay aligned with the kept edges; ``mutual`` is recomputed on them
        (an edge whose reverse was dropped is no longer mutual).
        """
        src, dst = self.src[keep], self.dst[keep]
        return NeighbourGraph(src, dst, self.count,
                              None if self.heard is None else self.heard[keep],
                              None if self.age is None else self.age[keep],
                              mutual_edges(src, dst, self.count))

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
