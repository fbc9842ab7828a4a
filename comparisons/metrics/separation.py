"""Separation in continuous time (LoS, closest approach, intrusion severity) and conflicts (IPR, DEP)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fieldctl.vehicle import velocity_vectors

from ._common import Chunk, PairScan, _glob, _members, _pairs_within, _scan, _take, log_chunk, streamed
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


class ConflictTally:
    """The running figures of :func:`scan_conflicts`, fed chunk by chunk (:class:`Chunk`): the
    detection samples' conflict pairs so far (their union, not each sample's list) and the
    episodes begun; :meth:`result` adds the pairs in LoS.

    Parameters
    ----------
    scenario : Scenario
    n : int
        UAVs.
    lookahead_s, interval_s : float
        The look-ahead and the detection interval of :func:`scan_conflicts`.
    """

    key = "conflicts"

    def __init__(self, scenario, n: int, lookahead_s: float = CONFLICT_LOOKAHEAD_S,
                 interval_s: float = CONFLICT_INTERVAL_S):
        self.scenario, self.n = scenario, int(n)
        self.lookahead_s, self.interval_s = float(lookahead_s), float(interval_s)
        self.episodes = 0
        self.next_t = -np.inf
        self.previous = np.zeros(0, np.int64)
        self.seen = np.zeros(0, np.int64)
        self._pending: list = []  # detected keys not merged into ``seen`` yet
        self._pending_size = 0

    def add(self, chunk: Chunk) -> ConflictTally:
        """Take the rows of ``chunk``: detect at those due (the first row, then every interval)."""
        from comparisons.conflicts import detect_conflicts

        sc = self.scenario
        r_pr, h_pr, lookahead_s, n = sc.protection_radius, sc.protection_height, self.lookahead_s, self.n
        states, mask, t = chunk.states, chunk.fly, np.asarray(chunk.t, float)
        for k in range(len(t)):
            if t[k] < self.next_t - 1e-9:
                continue
            self.next_t = t[k] + self.interval_s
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
            self.episodes += int(len(np.setdiff1d(current, self.previous, assume_unique=True)))
            self._pending.append(current)
            self._pending_size += len(current)
            if self._pending_size > max(1 << 16, 4 * len(self.seen)):
                self._merge()
            self.previous = current
        return self

    def _merge(self) -> None:
        if self._pending:
            self.seen = np.unique(np.concatenate([self.seen, *self._pending]))
            self._pending, self._pending_size = [], 0

    def result(self, los_keys: np.ndarray) -> ConflictScan:
        """The :class:`ConflictScan`, the pairs in LoS (keys ``i * N + j``) added."""
        self._merge()
        los_keys = np.unique(los_keys)
        only_los = np.setdiff1d(los_keys, self.seen, assume_unique=True)
        return ConflictScan(np.union1d(self.seen, los_keys), self.episodes + int(len(only_los)))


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

    A :class:`ConflictTally` fed the whole log; a streamed run's tally (fed as it went) is used
    when its look-ahead and interval are the ones asked for (others need the logged rows).
    """
    los_keys = _scan(log, scan).los_keys
    tally = streamed(log, ConflictTally.key)
    if tally is not None:
        if (tally.lookahead_s, tally.interval_s) != (float(lookahead_s), float(interval_s)):
            raise ValueError(f"scan_conflicts: the streamed run was judged with lookahead_s={tally.lookahead_s:g}, "
                             f"interval_s={tally.interval_s:g}; its logged rows are gone")
        return tally.result(los_keys)
    n = np.asarray(log.states).shape[1]
    return ConflictTally(log.scenario, n, lookahead_s, interval_s).add(log_chunk(log)).result(los_keys)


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
