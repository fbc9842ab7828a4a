"""Separation in continuous time (LoS, closest approach, intrusion severity) and conflicts (IPR, DEP)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fieldctl.vehicle import velocity_vectors

from ._common import PairScan, _glob, _members, _pairs_within, _scan, _take, flying
from .keys import CONFLICT_INTERVAL_S, CONFLICT_LOOKAHEAD_S, NAN


# --------------------------------------------------------------------------------------------
# separation
def min_separation(log, scan: PairScan | None = None) -> float:
    """Smallest horizontal distance [m] between two UAVs while their ``|dh| < h_pr``, in continuous time.

    NaN if no two UAVs are ever within h_pr of each other vertically (or fewer than two UAVs).
    """
    return _scan(log, scan).min_separation_m


def min_scaled_separation(log, scan: PairScan | None = None) -> float:
    """Smallest spheroidal distance ``sqrt(dx^2 + dy^2 + (dh r_pr / h_pr)^2)`` divided by r_pr.

    Dimensionless: below 1 the spheroidal protection zone of Fig. 9 was entered. NaN with fewer
    than two UAVs.
    """
    return _scan(log, scan).min_scaled_separation


def los_pairs(log, scan: PairScan | None = None) -> int:
    """Unique pairs ever in loss of separation (horizontal < r_pr and vertical < h_pr), in continuous time."""
    return _scan(log, scan).los_pairs


def los_time(log, scan: PairScan | None = None) -> float:
    """Total LoS time [s]: the sum over pairs of the time each spent in LoS (pair-seconds), in continuous time."""
    return _scan(log, scan).los_time_s


def intrusion_severities(log, scan: PairScan | None = None) -> np.ndarray:
    """Per LoS pair, ``(r_pr - d_min) / r_pr`` with d_min its smallest horizontal distance in LoS."""
    return _scan(log, scan).intrusion_severities(log.scenario.protection_radius)


def intrusion_severity_max(log, scan: PairScan | None = None) -> float:
    """Worst intrusion severity over the LoS pairs; 0 when no pair lost separation."""
    sev = intrusion_severities(log, scan)
    return float(sev.max()) if len(sev) else 0.0


def intrusion_severity_mean(log, scan: PairScan | None = None) -> float:
    """Mean intrusion severity over the LoS pairs; 0 when no pair lost separation."""
    sev = intrusion_severities(log, scan)
    return float(sev.mean()) if len(sev) else 0.0


# --------------------------------------------------------------------------------------------
# conflicts
@dataclass
class ConflictScan:
    """Conflict pairs of a run: ``keys`` of the unique pairs (``i * N + j``, i < j) and the
    number of conflict ``episodes``."""

    keys: np.ndarray
    episodes: int


def scan_conflicts(log, lookahead_s: float = CONFLICT_LOOKAHEAD_S, interval_s: float = CONFLICT_INTERVAL_S,
                   scan: PairScan | None = None) -> ConflictScan:
    """The pairs in conflict over a run, and its conflict episodes.

    State-based detection (docs/references.md, "BlueSky": ``statebased.py``) through
    :func:`comparisons.conflicts.detect_conflicts`: at the first logged sample and then every
    ``interval_s`` of simulated time, every pair's straight-line projection is checked for
    entering the protection zone (horizontal r_pr and vertical h_pr) within ``lookahead_s``.
    Candidates come from a k-d tree over the horizontal positions within
    ``r_pr + lookahead_s * 2 max|v_h|``, the farthest two UAVs can close in the look-ahead.
    A pair in LoS at any logged sample is in conflict by definition (its projection starts
    inside the zone), so LoS pairs are added even if the detection samples missed them; this
    keeps ``los_pairs <= conflicts`` and IPR in [0, 1].

    An episode begins at each detection sample where a pair is in conflict and was not at the
    previous one (BlueSky logs a conflict when it begins); a pair counted only through LoS is one
    episode. Episodes >= unique pairs; a resolution that lets a pair fall back into conflict
    (the secondary conflicts of the domino effect) adds episodes but not pairs, and in scenarios
    where every pair starts in conflict (circle-N) only the episodes can grow.
    """
    from comparisons.conflicts import detect_conflicts

    sc = log.scenario
    r_pr, h_pr = sc.protection_radius, sc.protection_height
    states = np.asarray(log.states)
    k_steps, n = states.shape[:2]
    mask = flying(log)
    los_keys = np.unique(_scan(log, scan).los_keys)
    detected = []
    episodes = 0
    previous = np.zeros(0, np.int64)
    t = np.asarray(log.t, float)
    next_t = -np.inf
    for k in range(k_steps):
        if t[k] < next_t - 1e-9:
            continue
        next_t = t[k] + interval_s
        idx = _members(mask[k])
        s = _take(states[k], idx)
        current = np.zeros(0, np.int64)
        if len(s) >= 2:
            vel = velocity_vectors(s)
            vmax = float(np.max(np.hypot(vel[:, 0], vel[:, 1])))
            pairs = _pairs_within(s[:, :2], r_pr + lookahead_s * 2.0 * vmax)
            if len(pairs):
                cs = detect_conflicts(s[:, :3], vel, pairs[:, 0], pairs[:, 1], r_pr, h_pr, lookahead_s)
                hit = np.asarray(cs.conflict, bool)
                i, j = _glob(idx, pairs[hit, 0]), _glob(idx, pairs[hit, 1])
                current = np.unique(np.minimum(i, j).astype(np.int64) * n + np.maximum(i, j))
        episodes += int(len(np.setdiff1d(current, previous, assume_unique=True)))
        detected.append(current)
        previous = current
    seen = np.unique(np.concatenate(detected)) if detected else np.zeros(0, np.int64)
    only_los = np.setdiff1d(los_keys, seen, assume_unique=True)
    return ConflictScan(np.union1d(seen, los_keys), episodes + int(len(only_los)))


def conflict_pair_keys(log, lookahead_s: float = CONFLICT_LOOKAHEAD_S,
                       interval_s: float = CONFLICT_INTERVAL_S, scan: PairScan | None = None) -> np.ndarray:
    """Keys ``i * N + j`` of the unique pairs ever in conflict (:func:`scan_conflicts`)."""
    return scan_conflicts(log, lookahead_s, interval_s, scan).keys


def conflicts(log, lookahead_s: float = CONFLICT_LOOKAHEAD_S, interval_s: float = CONFLICT_INTERVAL_S,
              scan: PairScan | None = None) -> int:
    """Unique pairs ever in conflict (docs/design.md, "Metrics": a pair whose linear projection
    enters the protected zone within the look-ahead; :func:`scan_conflicts`)."""
    return int(len(conflict_pair_keys(log, lookahead_s, interval_s, scan)))


def conflict_episodes(log, lookahead_s: float = CONFLICT_LOOKAHEAD_S, interval_s: float = CONFLICT_INTERVAL_S,
                      scan: PairScan | None = None) -> int:
    """Conflict episodes: how often a pair entered conflict (:func:`scan_conflicts`)."""
    return scan_conflicts(log, lookahead_s, interval_s, scan).episodes


def ipr(n_conflicts: int, n_los: int) -> float:
    """Intrusion prevention rate ``(conflicts - LoS) / conflicts``; NaN without conflicts."""
    return (n_conflicts - n_los) / n_conflicts if n_conflicts > 0 else NAN


def dep(n_conflicts: int, n_conflicts_reference) -> float:
    """Domino effect parameter ``conflicts / conflicts(none) - 1``
    (docs/references.md, "Research metrics").

    NaN without a reference, or when the reference had no conflict (0/0 or x/0 is undefined).
    """
    if n_conflicts_reference is None:
        return NAN
    ref = float(n_conflicts_reference)
    if not math.isfinite(ref) or ref <= 0:
        return NAN
    return n_conflicts / ref - 1.0
