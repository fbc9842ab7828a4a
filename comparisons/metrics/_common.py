"""Helpers every metric shares: time weights, which UAVs take part, pair searches and the run's
separation judged in continuous time (:func:`scan_pairs`)."""

from __future__ import annotations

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
    times = np.asarray(times, float)
    active = np.asarray(log.active, bool)
    removal = getattr(log, "removal_time", None)
    if removal is None:
        return np.broadcast_to(active, (len(times), len(active)))
    rt = np.asarray(removal, float)
    lost = np.isfinite(rt)
    gone = lost[None, :] & (times[:, None] >= np.where(lost, rt, np.inf)[None, :] - 1e-9)
    return (active | lost)[None, :] & ~gone


def flying(log) -> np.ndarray:
    """(K, N) mask of the UAVs taking part at each logged sample."""
    return flying_at(log, log.t)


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
