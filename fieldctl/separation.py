"""Separation judged in continuous time: the closest approach of every pair inside every step.

A pair is in loss of separation (LoS) while its horizontal distance is below the protection
radius ``r_pr`` and its vertical distance below the protection height ``h_pr`` (the cylinder
zone). Judging that only at the logged samples misses a pair that grazes the zone between two
samples, and thinning the log (``[simulation] log_every``) would change the verdict. Here each
pair's relative position is followed through every simulation step, and the step's closest
approach, its LoS time and its intrusion are taken exactly for that motion.

The motion inside a step
------------------------
The simulator knows each UAV's position at the start and at the end of a step; between them the
relative position ``d = p_j - p_i`` is taken as linear in time, ``d(s) = d0 + s (d1 - d0)`` for
``s`` in [0, 1]. For a vehicle whose acceleration is bounded by ``A``
(:meth:`fieldctl.vehicle.FixedWing.acceleration_bound`), a path and its chord over a step of
``dt`` differ by at most ``A dt^2 / 8`` (the chord error of a curve with ``|p''| <= A``, largest
at mid-step), so the relative position of a pair is off by at most ``A dt^2 / 4``: 2.1 cm for the
default airframe (A = 33.4 m/s^2) at dt = 0.05 s, 8.3 cm at dt = 0.1 s, against r_pr = 3 m.
:func:`interpolation_error_bound` gives the figure of a scenario; the run metrics record it as
``separation_interp_bound_m`` so a table's reader knows the resolution of the verdict. The
same linear motion between consecutive rows of ``trajectory.csv`` (with ``log_every = 1``) is
what an independent check of the file would use, so the two agree.

Per pair and step (all closed-form, vectorized over pairs):

* vertical overlap: ``|dh(s)| < h_pr`` on an interval of s (dh is linear);
* horizontal distance squared ``q(s) = |d_xy(s)|^2`` is a quadratic; its minimum over the overlap
  interval is the step's closest approach (``min_separation_m`` is its minimum over the run);
* LoS time: the length of the overlap interval intersected with ``q(s) < r_pr^2``, times dt;
* the scaled (spheroidal) distance ``sqrt(dx^2 + dy^2 + (dh r_pr / h_pr)^2) / r_pr`` minimised
  over the whole step (``min_scaled_separation``).

Which pairs are examined
------------------------
Every step, a k-d tree (scipy's cKDTree) over the midpoints of the UAVs' horizontal swept
segments. A UAV is never further than half its segment from its midpoint, so a pair that comes
within ``D`` during the step has midpoints within ``D + 2 max half-segment``. ``D`` is the
largest distance that could still change a result: ``r_pr`` (LoS), the closest co-altitude
horizontal distance found so far and the closest scaled distance so far (times r_pr). So the
result is exact, not a heuristic cut, and the cost stays near-linear in N once the running
minima are small. The tree's pair list is built with a margin of a few steps' travel and kept
while no midpoint has drifted by more than half that margin (a pair left off it cannot have
come closer than the margin allows), so most steps only run the compiled pair loop. Until some
pair has been co-altitude (``|dh| < h_pr``), the radius grows by eight until it covers the
step's extent, as the minimum could lie anywhere.

One implementation serves every judge: the simulator feeds :class:`SeparationMonitor` at each
step (so the metrics never need the whole log), :func:`track_separation` runs the same monitor
over a sampled track (logs built without the simulator, the encounter study, plans).

Examples
--------
A head-on pass whose samples straddle the closest approach: the samples 3.6 m apart, the pass
itself 0 m apart.

>>> import numpy as np
>>> d0 = np.array([[1.8, 0.0, 0.0]]); d1 = np.array([[-1.8, 0.0, 0.0]])
>>> step = segment_approach(d0, d1, 3.0, 1.0)
>>> float(step.min_horizontal[0]), round(float(step.los_fraction[0]), 6)
(0.0, 1.0)
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

NAN = float("nan")
_JIT: dict[str, Any] = dict(cache=True, error_model="numpy", nogil=True)


@functools.lru_cache(maxsize=17)
def _upper_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(n, 1)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


@dataclass(frozen=True)
class StepApproach:
    """Closest approach of M pairs over one step (arrays of length M).

    Attributes
    ----------
    min_horizontal : ndarray
        Smallest horizontal distance [m] while vertically within ``h_pr`` (inf: never overlapping).
    min_scaled : ndarray
        Smallest spheroidal distance over the step, divided by ``r_pr`` (dimensionless).
    los_fraction : ndarray
        Share of the step spent in LoS (horizontal < r_pr and vertical < h_pr), in [0, 1].
    """

    min_horizontal: np.ndarray
    min_scaled: np.ndarray
    los_fraction: np.ndarray


@njit(**_JIT)
def _quadratic_min(a, b, c, lo, hi):
    """Minimum over [lo, hi] of ``a s^2 + 2 b s + c`` (a >= 0); +inf where lo > hi."""
    if lo > hi:
        return math.inf
    s = -b / a if a > 0.0 else lo
    s = min(max(s, lo), hi)
    return max((a * s + 2.0 * b) * s + c, 0.0)


@njit(**_JIT)
def pair_approach(dx, dy, dz, ex, ey, ez, r_pr, h_pr):
    """One pair over one step: relative position ``(dx, dy, dz) + s (ex, ey, ez)``, s in [0, 1].

    Returns ``(min_horizontal, min_scaled, los_fraction)`` as :class:`StepApproach` defines them
    (the closed forms of the module docstring); compiled, so the monitor's pair loop stays cheap.
    """
    # vertical overlap |dz + s ez| < h_pr: an interval [v_lo, v_hi] of s within [0, 1]
    if ez != 0.0:
        s_a, s_b = (-h_pr - dz) / ez, (h_pr - dz) / ez
        v_lo, v_hi = max(min(s_a, s_b), 0.0), min(max(s_a, s_b), 1.0)
    elif abs(dz) < h_pr:
        v_lo, v_hi = 0.0, 1.0
    else:
        v_lo, v_hi = 1.0, -1.0
    # horizontal distance squared q(s) = a s^2 + 2 b s + c
    a = ex * ex + ey * ey
    b = dx * ex + dy * ey
    c = dx * dx + dy * dy
    min_h = math.sqrt(_quadratic_min(a, b, c, v_lo, v_hi))
    frac = 0.0
    if min_h < r_pr:
        # LoS: q(s) < r_pr^2 on (h_lo, h_hi), intersected with the overlap
        r2 = r_pr * r_pr
        if a > 0.0:
            root = math.sqrt(max(b * b - a * (c - r2), 0.0))
            h_lo, h_hi = (-b - root) / a, (-b + root) / a
        else:
            h_lo, h_hi = 0.0, 1.0  # constant horizontal distance, below r_pr
        frac = min(max(min(v_hi, h_hi) - max(v_lo, h_lo), 0.0), 1.0)
    # spheroidal distance over the whole step
    k = r_pr / h_pr
    a3 = a + (k * ez) ** 2
    b3 = b + k * k * dz * ez
    c3 = c + (k * dz) ** 2
    min_s = math.sqrt(_quadratic_min(a3, b3, c3, 0.0, 1.0)) / r_pr
    return min_h, min_s, frac


@njit(**_JIT)
def _segments_kernel(d0, d1, r_pr, h_pr, out):
    for m in range(d0.shape[0]):
        out[0, m], out[1, m], out[2, m] = pair_approach(
            d0[m, 0], d0[m, 1], d0[m, 2], d1[m, 0] - d0[m, 0], d1[m, 1] - d0[m, 1], d1[m, 2] - d0[m, 2], r_pr, h_pr)


@njit(**_JIT)
def _pairs_kernel(p0, p1, pi, pj, r_pr, h_pr, out):
    """:func:`pair_approach` of pairs (pi[m], pj[m]) of UAVs at positions p0 -> p1 (relative: j - i)."""
    for m in range(pi.shape[0]):
        i, j = pi[m], pj[m]
        dx, dy, dz = p0[j, 0] - p0[i, 0], p0[j, 1] - p0[i, 1], p0[j, 2] - p0[i, 2]
        out[0, m], out[1, m], out[2, m] = pair_approach(
            dx, dy, dz, p1[j, 0] - p1[i, 0] - dx, p1[j, 1] - p1[i, 1] - dy, p1[j, 2] - p1[i, 2] - dz, r_pr, h_pr)


def segment_approach(d0: np.ndarray, d1: np.ndarray, r_pr: float, h_pr: float) -> StepApproach:
    """Closest approach of pairs whose relative position moves linearly from ``d0`` to ``d1``.

    Parameters
    ----------
    d0, d1 : ndarray, shape (M, 3)
        Relative positions (x, y, h) [m] at the start and at the end of the step.
    r_pr, h_pr : float
        Protection radius and height [m] (the cylinder zone).

    Returns
    -------
    StepApproach
        See the module docstring for the closed forms (:func:`pair_approach` per pair).

    Examples
    --------
    Parallel flight 2 m apart, vertically 0.5 m apart: in LoS throughout.

    >>> import numpy as np
    >>> r = segment_approach(np.array([[0.0, 2.0, 0.5]]), np.array([[0.0, 2.0, 0.5]]), 3.0, 1.0)
    >>> float(r.min_horizontal[0]), float(r.los_fraction[0])
    (2.0, 1.0)
    """
    d0 = np.ascontiguousarray(d0, dtype=np.float64).reshape(-1, 3)
    d1 = np.ascontiguousarray(d1, dtype=np.float64).reshape(-1, 3)
    out = np.empty((3, len(d0)))
    _segments_kernel(d0, d1, float(r_pr), float(h_pr), out)
    return StepApproach(out[0], out[1], out[2])


def _pairs_approach(p0: np.ndarray, p1: np.ndarray, pairs: np.ndarray, r_pr: float, h_pr: float) -> StepApproach:
    out = np.empty((3, len(pairs)))
    _pairs_kernel(p0, p1, pairs[:, 0], pairs[:, 1], r_pr, h_pr, out)
    return StepApproach(out[0], out[1], out[2])


def interpolation_error_bound(acceleration_bound: float, dt: float) -> float:
    """Largest error [m] of a pair's linearly interpolated relative position over a step.

    ``2 * A dt^2 / 8``: each UAV's path leaves its chord by at most ``A dt^2 / 8``.

    >>> round(interpolation_error_bound(32.0, 0.05), 6)
    0.02
    """
    return 0.25 * float(acceleration_bound) * float(dt) ** 2


@dataclass
class SeparationSummary:
    """The separation facts of a run, judged in continuous time.

    Attributes
    ----------
    min_separation_m : float
        Smallest horizontal distance of two UAVs while vertically within h_pr (NaN: never).
    min_scaled_separation : float
        Smallest spheroidal distance over r_pr (NaN with fewer than two UAVs).
    los_keys : ndarray of int64
        The pairs ever in LoS, as keys ``i * N + j`` (i < j), sorted.
    los_pair_time_s : ndarray
        Per LoS pair, the time it spent in LoS [s].
    los_pair_min_m : ndarray
        Per LoS pair, its smallest horizontal distance while in LoS [m].
    steps : int
        Steps examined.
    """

    min_separation_m: float
    min_scaled_separation: float
    los_keys: np.ndarray
    los_pair_time_s: np.ndarray
    los_pair_min_m: np.ndarray
    steps: int

    @property
    def los_pairs(self) -> int:
        return int(len(self.los_keys))

    @property
    def los_time_s(self) -> float:
        return float(np.sum(self.los_pair_time_s))

    def intrusion_severities(self, r_pr: float) -> np.ndarray:
        """Per LoS pair, ``(r_pr - d_min) / r_pr``."""
        return (r_pr - self.los_pair_min_m) / r_pr


class SeparationMonitor:
    """Accumulates the continuous-time separation of a swarm, one step at a time.

    Parameters
    ----------
    n : int
        Number of UAVs (pair keys are ``i * n + j``).
    r_pr, h_pr : float
        Protection radius and height [m].

    Examples
    --------
    Two UAVs crossing head-on between two samples:

    >>> import numpy as np
    >>> mon = SeparationMonitor(2, 3.0, 1.0)
    >>> mon.update(np.array([[0.0, 0, 50], [4.0, 0, 50]]), np.array([[4.0, 0, 50], [0.0, 0, 50]]), 0.1)
    >>> s = mon.summary()
    >>> s.los_pairs, s.min_separation_m, round(s.los_time_s, 6)
    (1, 0.0, 0.075)
    """

    _COMPACT = 65536
    CACHE_STEPS = 8.0
    """Margin of the kept candidate list, in steps of the fastest UAV's travel."""

    def __init__(self, n: int, r_pr: float, h_pr: float):
        self.n = int(n)
        self.r_pr, self.h_pr = float(r_pr), float(h_pr)
        self.best_h = math.inf
        self.best_s = math.inf
        self.steps = 0
        self._keys: list[np.ndarray] = []
        self._time: list[np.ndarray] = []
        self._dmin: list[np.ndarray] = []
        self._pending = 0
        self._cache: dict | None = None

    def _pairs_within(self, mid: np.ndarray, radius: float, fly: np.ndarray | None) -> np.ndarray:
        """Pairs (M, 2), i < j, of flying UAVs whose horizontal midpoints are at most ``radius`` apart."""
        idx = None if fly is None else np.flatnonzero(fly)
        pts = mid if idx is None else mid[idx]
        if len(pts) <= 16:
            # as the neighbour graph does: a one-leaf tree would be a pairwise test anyway
            ii, jj = _upper_pairs(len(pts))
            d = pts[ii] - pts[jj]
            close = d[:, 0] ** 2 + d[:, 1] ** 2 <= radius * radius
            pairs = np.stack((ii[close], jj[close]), axis=1)
        else:
            pairs = cKDTree(pts).query_pairs(radius, output_type="ndarray")
        return pairs if idx is None else idx[pairs]

    def _candidates(self, mid: np.ndarray, need: float, reach: float, fly: np.ndarray | None) -> np.ndarray:
        """Every pair whose midpoints are within ``need``, from a list kept over several steps.

        The list holds the pairs within ``R_c`` of each other at the step it was built (anchor
        midpoints). A pair not on it was further than ``R_c`` then, so now it is further than
        ``R_c - 2 drift`` (drift: the largest move of a midpoint since): the list serves while
        ``need + 2 drift <= R_c`` and no UAV has joined. Built with a margin of a few steps'
        travel, it saves the k-d tree on most steps.
        """
        c = self._cache
        if c is not None and (c["fly"] is None or (fly is not None and not np.any(fly & ~c["fly"]))):
            moved = mid - c["anchor"]
            if fly is not None:
                moved = moved[fly]
            drift = float(np.sqrt(np.max(np.einsum("ij,ij->i", moved, moved)))) if len(moved) else 0.0
            if need + 2.0 * drift <= c["radius"]:
                pairs = c["pairs"]
                if fly is not None and c["fly"] is not fly:
                    pairs = pairs[fly[pairs[:, 0]] & fly[pairs[:, 1]]]
                return pairs
        radius = need + max(self.CACHE_STEPS * reach, self.r_pr)
        pairs = self._pairs_within(mid, radius, fly)
        self._cache = {"anchor": mid.copy(), "radius": radius, "pairs": pairs,
                       "fly": None if fly is None else fly.copy()}
        return pairs

    def update(self, p0: np.ndarray, p1: np.ndarray, dt: float, flying: np.ndarray | None = None) -> None:
        """Judge one step: positions (N, 3) at its start and end, ``dt`` its length [s].

        ``flying`` (N,) masks the UAVs taking part in the step (None: all).
        """
        self.steps += 1
        fly = None if flying is None or flying.all() else np.asarray(flying, bool)
        if (len(p0) if fly is None else int(np.count_nonzero(fly))) < 2:
            return
        if not math.isfinite(self.best_s):
            # an exact upper bound to start from: the nearest spheroidal pair at the step's start
            pts = np.array(p0[:, :3] if fly is None else p0[fly, :3], float)
            pts[:, 2] *= self.r_pr / self.h_pr
            dist, _ = cKDTree(pts).query(pts, k=2)
            self.best_s = float(dist[:, 1].min()) / self.r_pr
        mid = 0.5 * (p0[:, :2] + p1[:, :2])
        moves = np.hypot(p1[:, 0] - p0[:, 0], p1[:, 1] - p0[:, 1])
        reach = float((moves if fly is None else moves[fly]).max())  # twice the largest half-segment
        radius = max(self.r_pr, self.best_s * self.r_pr)
        if math.isfinite(self.best_h):
            pairs = self._candidates(mid, max(radius, self.best_h) + reach, reach, fly)
            res = self._approach(p0, p1, pairs)
        else:
            # no pair co-altitude yet: widen until one is, or until every pair is examined
            self._cache = None
            flown = mid if fly is None else mid[fly]
            extent = float(np.hypot(*(flown.max(axis=0) - flown.min(axis=0))))
            while True:
                pairs = self._pairs_within(mid, radius + reach, fly)
                res = self._approach(p0, p1, pairs)
                closest = float(res.min_horizontal.min()) if len(pairs) else math.inf
                if math.isfinite(closest):
                    if closest > radius:  # a pair beyond the radius could be closer: examine up to it
                        pairs = self._pairs_within(mid, closest + reach, fly)
                        res = self._approach(p0, p1, pairs)
                    break
                if radius >= extent:
                    break
                radius *= 8.0
        if len(pairs) == 0:
            return
        self.best_h = min(self.best_h, float(res.min_horizontal.min()))
        self.best_s = min(self.best_s, float(res.min_scaled.min()))
        los = res.los_fraction > 0.0
        if np.count_nonzero(los):
            gi, gj = pairs[los, 0], pairs[los, 1]
            self._keys.append(np.minimum(gi, gj).astype(np.int64) * self.n + np.maximum(gi, gj))
            self._time.append(res.los_fraction[los] * dt)
            self._dmin.append(res.min_horizontal[los])
            self._pending += int(np.count_nonzero(los))
            if self._pending > self._COMPACT:
                self._compact()

    def _approach(self, a: np.ndarray, b: np.ndarray, pairs: np.ndarray) -> StepApproach:
        return _pairs_approach(a, b, pairs, self.r_pr, self.h_pr)

    def _compact(self) -> None:
        keys = np.concatenate(self._keys)
        time = np.concatenate(self._time)
        dmin = np.concatenate(self._dmin)
        uniq, inv = np.unique(keys, return_inverse=True)
        t = np.bincount(inv, weights=time, minlength=len(uniq))
        d = np.full(len(uniq), np.inf)
        np.minimum.at(d, inv, dmin)
        self._keys, self._time, self._dmin = [uniq], [t], [d]
        self._pending = len(uniq)

    def summary(self) -> SeparationSummary:
        """The run's separation facts so far."""
        if self._keys:
            self._compact()
            keys, time, dmin = self._keys[0], self._time[0], self._dmin[0]
        else:
            keys, time, dmin = np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
        return SeparationSummary(
            min_separation_m=self.best_h if math.isfinite(self.best_h) else NAN,
            min_scaled_separation=self.best_s if math.isfinite(self.best_s) else NAN,
            los_keys=keys, los_pair_time_s=time, los_pair_min_m=dmin, steps=self.steps)


def track_separation(t: np.ndarray, positions: np.ndarray, r_pr: float, h_pr: float,
                     flying: np.ndarray | None = None) -> SeparationSummary:
    """The continuous-time separation of a sampled track (positions linear between samples).

    Parameters
    ----------
    t : ndarray, shape (K,)
        Sample times [s].
    positions : ndarray, shape (K, N, 3)
        Positions (x, y, h) [m] of N UAVs at each sample.
    r_pr, h_pr : float
        Protection radius and height [m].
    flying : ndarray of bool, shape (K, N), optional
        UAVs taking part; the segment from sample k to k + 1 uses the mask of sample k.

    Returns
    -------
    SeparationSummary

    Examples
    --------
    >>> import numpy as np
    >>> pos = np.array([[[0.0, 0, 50], [10.0, 1, 50]], [[10.0, 0, 50], [0.0, 1, 50]]])
    >>> s = track_separation(np.array([0.0, 1.0]), pos, 3.0, 1.0)
    >>> s.los_pairs, s.min_separation_m
    (1, 1.0)
    """
    t = np.asarray(t, float)
    positions = np.asarray(positions, float)
    k_steps, n = positions.shape[:2]
    mon = SeparationMonitor(n, r_pr, h_pr)
    if k_steps == 1:
        mon.update(positions[0], positions[0], 0.0, None if flying is None else np.asarray(flying)[0])
    for k in range(k_steps - 1):
        mon.update(positions[k], positions[k + 1], float(t[k + 1] - t[k]),
                   None if flying is None else np.asarray(flying)[k])
    return mon.summary()


__all__ = ["StepApproach", "pair_approach", "segment_approach", "interpolation_error_bound", "SeparationSummary",
           "SeparationMonitor", "track_separation"]
