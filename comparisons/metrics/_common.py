"""Helpers every metric shares: time weights, which UAVs take part, pair searches, the run's
separation judged in continuous time (:func:`scan_pairs`) and the chunk of logged rows the
metrics' tallies are fed (:class:`Chunk`, :func:`log_chunk`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from fieldctl.separation import SeparationSummary, track_separation


# --------------------------------------------------------------------------------------------
# helpers
def time_weights(t: np.ndarray) -> np.ndarray:
    """Backward rectangle weights ``w[k] = t[k] - t[k-1]``, ``w[0] = 0`` (see module docstring)."""
    t = np.asarray(t, float)
    if len(t) == 0:
        return np.zeros(0)
    return np.diff(t, prepend=t[0])


def flying_at(log, times) -> np.ndarray:
    """(len(times), N) mask of the UAVs taking part at each of ``times`` (see the module docstring)."""
    return flying_rows(log.active, getattr(log, "removal_time", None), times)


def flying(log) -> np.ndarray:
    """(K, N) mask of the UAVs taking part at each logged sample."""
    return flying_at(log, log.t)


def flying_rows(active: np.ndarray, removal_time: np.ndarray | None, times) -> np.ndarray:
    """:func:`flying_at` of the arrays themselves: ``active`` (N,) and ``removal_time`` (N,) (None:
    no fault support), as a log or a running flight holds them."""
    times = np.asarray(times, float)
    active = np.asarray(active, bool)
    if removal_time is None:
        return np.broadcast_to(active, (len(times), len(active)))
    rt = np.asarray(removal_time, float)
    lost = np.isfinite(rt)
    gone = lost[None, :] & (times[:, None] >= np.where(lost, rt, np.inf)[None, :] - 1e-9)
    return (active | lost)[None, :] & ~gone


def _step_mask(log, steps: int) -> np.ndarray:
    """(steps, N) mask of the UAVs taking part at each simulation step (step s at s dt)."""
    return flying_at(log, np.arange(steps) * float(log.scenario.simulation.dt))


def _members(mask_k: np.ndarray):
    """Indices of the UAVs taking part at one sample, or None when all do (no copy needed)."""
    return None if mask_k.all() else np.flatnonzero(mask_k)


def _take(rows: np.ndarray, idx):
    return rows if idx is None else rows[idx]


def _glob(idx, local):
    return local if idx is None else idx[local]


def _scaled(points: np.ndarray, r_pr: float, h_pr: float) -> np.ndarray:
    """Coordinates in which the protection zone is a sphere: h scaled by r_pr / h_pr (the
    spheroidal distance of docs/design.md, "The field")."""
    out = np.array(points[:, :3], float)
    out[:, 2] *= r_pr / h_pr
    return out


def _pairs_within(points: np.ndarray, radius: float) -> np.ndarray:
    """Unordered pairs (M, 2), i < j, whose Euclidean distance is at most ``radius``."""
    if len(points) < 2 or not radius > 0:
        return np.zeros((0, 2), dtype=np.intp)
    return cKDTree(points).query_pairs(radius, output_type="ndarray")


def scan_pairs(log) -> SeparationSummary:
    """The run's separation judged in continuous time (:mod:`fieldctl.separation`).

    A log from the simulator carries it (``log.separation``, judged at every simulation step,
    independent of ``log_every``); for any other log (built by hand, a plan, a track read back)
    the logged track is judged between its samples, the positions linear in between, with the
    same :func:`fieldctl.separation.track_separation`.
    """
    summary = getattr(log, "separation", None)
    if summary is not None:
        return summary
    sc = log.scenario
    states = np.asarray(log.states)
    if states.shape[0] == 0:
        return track_separation(np.zeros(0), np.zeros((0, states.shape[1] if states.ndim > 1 else 0, 3)),
                                sc.protection_radius, sc.protection_height)
    return track_separation(log.t, states[:, :, :3], sc.protection_radius, sc.protection_height, flying(log))


PairScan = SeparationSummary
"""The separation facts several metrics share (the name of earlier versions)."""


def _scan(log, scan):
    return scan if scan is not None else scan_pairs(log)


# --------------------------------------------------------------------------------------------
# chunks of logged rows
@dataclass
class Chunk:
    """Consecutive logged rows, what the metrics' tallies are fed (a streamed run hands them
    over chunk by chunk as it goes, :class:`comparisons.metrics.track.TrackMetrics`; a whole log
    is one chunk, :func:`log_chunk`).

    Attributes
    ----------
    t : ndarray, shape (k,)
        The rows' times [s].
    states : ndarray, shape (k, N, 6)
    controls, rates_ref, rates : ndarray, shape (k, N, 3)
        The logged controls and virtual controls (NaN in row 0 of the log).
    fly : ndarray of bool, shape (k, N)
        The UAVs taking part at each row (:func:`flying`).
    start : int
        Index of the first row in the log.
    prev : Chunk or None
        The last row of the previous chunk (a chunk of one row, its own ``prev`` None), for the
        figures of consecutive rows (time weights, segments, rates); None for the log's first chunk.
    """

    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    rates_ref: np.ndarray
    rates: np.ndarray
    fly: np.ndarray
    start: int = 0
    prev: Chunk | None = None

    def __len__(self) -> int:
        return len(self.t)

    @property
    def count(self) -> int:
        return self.states.shape[1]

    def weights(self) -> np.ndarray:
        """The backward weights of the rows (:func:`time_weights` of the log, this chunk's part)."""
        if self.prev is None:
            return time_weights(self.t)
        return np.diff(self.t, prepend=self.prev.t[-1])

    def last(self) -> Chunk:
        """The chunk's last row (the ``prev`` of the next chunk); the arrays are copies."""
        return Chunk(self.t[-1:].copy(), self.states[-1:].copy(), self.controls[-1:].copy(),
                     self.rates_ref[-1:].copy(), self.rates[-1:].copy(), np.array(self.fly[-1:]),
                     self.start + len(self) - 1, None)

    def steps(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(before, after)``: the array ``name`` at the start and at the end of every logged
        interval ending in this chunk (rows with a predecessor), each (k or k - 1, ...)."""
        a = getattr(self, name)
        if self.prev is None:
            return a[:-1], a[1:]
        return np.concatenate((getattr(self.prev, name), a[:-1])), a

    def extended(self, name: str) -> np.ndarray:
        """The array ``name`` with the previous row in front (the rows alone without one)."""
        a = getattr(self, name)
        return a if self.prev is None else np.concatenate((getattr(self.prev, name), a))


def log_chunk(log, mask: np.ndarray | None = None) -> Chunk:
    """A whole log as one :class:`Chunk` (no copy); ``mask`` is :func:`flying` if known."""
    return Chunk(np.asarray(log.t, float), np.asarray(log.states), np.asarray(log.controls),
                 np.asarray(log.rates_ref), np.asarray(log.rates), flying(log) if mask is None else mask)


def streamed(log, key: str):
    """The tally ``key`` a streamed run kept (``log.track_summary``, its logged rows not kept:
    :class:`comparisons.metrics.track.TrackMetrics`), or None for a log that kept its rows."""
    summary = getattr(log, "track_summary", None)
    return None if summary is None else summary.get(key)
