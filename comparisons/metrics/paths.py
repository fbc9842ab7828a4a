"""Arrival, paths, obstacle clearance, work and control effort."""

from __future__ import annotations

import math

import numpy as np

from fieldctl.obstacles import is_manned, obstacle_distances
from fieldctl.vehicle import MARGIN_NEAR_FRACTION, THRUST, V

from ._common import Chunk, log_chunk, streamed
from .keys import NAN


# --------------------------------------------------------------------------------------------
# arrival and paths
def arrived_fraction(log) -> float:
    """Fraction of the active UAVs that reached their destination zone (latched by the simulator)."""
    arr = np.asarray(log.arrival_time, float)[np.asarray(log.active, bool)]
    return float(np.mean(np.isfinite(arr))) if len(arr) else NAN


def time_to_destination(log) -> float:
    """Time [s] at which the last active UAV arrived; NaN if not all arrived."""
    arr = np.asarray(log.arrival_time, float)[np.asarray(log.active, bool)]
    if len(arr) == 0 or not np.all(np.isfinite(arr)):
        return NAN
    return float(arr.max())


def _clearances(obstacles, chunk: Chunk, chunk_points: int = 200_000) -> np.ndarray:
    """(k, N) signed clearance [m] of each flying UAV of ``chunk`` to the nearest of
    ``obstacles`` (a non-empty sequence) at each row's time, NaN where a UAV does not fly."""
    states, mask = chunk.states, chunk.fly
    out = np.full(mask.shape, np.nan)
    if not mask.any():
        return out
    if any(np.any(np.asarray(ob.velocity, float) != 0.0) for ob in obstacles):
        for k in range(len(states)):
            if mask[k].any():
                d, _ = obstacle_distances(obstacles, states[k, mask[k], :3], float(chunk.t[k]))
                out[k, mask[k]] = d.min(axis=1)
        return out
    pts = states[:, :, :3][mask]
    vals = np.empty(len(pts))
    for lo in range(0, len(pts), chunk_points):
        d, _ = obstacle_distances(obstacles, pts[lo:lo + chunk_points])
        vals[lo:lo + chunk_points] = d.min(axis=1)
    out[mask] = vals
    return out


class ClearanceTally:
    """The running figures of the obstacle clearances, fed chunk by chunk (:class:`Chunk`): per
    group of obstacles, ``"obstacle"`` (those not labelled ``manned-*``) and ``"manned"`` (the
    manned aircraft's zones), the tightest clearance [m] (``lo``, NaN before any flying UAV) and
    the UAV-seconds with the clearance below ``MARGIN_NEAR_FRACTION r_pr`` (``near``): what
    :func:`min_obstacle_clearance`, :func:`min_manned_clearance` and the ``margin_obstacle_*``
    and ``margin_manned_*`` keys are made of. A group without obstacles is not computed.

    Parameters
    ----------
    scenario : Scenario
    chunk_points : int
        Points handed to :func:`fieldctl.obstacles.obstacle_distances` at a time.
    """

    key = "clearance"
    GROUPS = ("obstacle", "manned")

    def __init__(self, scenario, chunk_points: int = 200_000):
        self.chunk_points = int(chunk_points)
        self.near_below = MARGIN_NEAR_FRACTION * float(scenario.protection_radius)
        self.obstacles = {"obstacle": [ob for ob in scenario.obstacles if not is_manned(ob)],
                          "manned": [ob for ob in scenario.obstacles if is_manned(ob)]}
        self.lo = dict.fromkeys(self.GROUPS, NAN)
        self.near = dict.fromkeys(self.GROUPS, 0.0)

    def add(self, chunk: Chunk) -> ClearanceTally:
        """Take the rows of ``chunk``."""
        w = None
        for group, obs in self.obstacles.items():
            if not obs:
                continue
            clear = _clearances(obs, chunk, self.chunk_points)
            finite = clear[np.isfinite(clear)]
            if len(finite):
                lo = float(finite.min())
                self.lo[group] = lo if not self.lo[group] <= lo else self.lo[group]  # (NaN: none yet)
            w = chunk.weights() if w is None else w
            with np.errstate(invalid="ignore"):
                near = clear < self.near_below
            self.near[group] += float(np.sum(near * w[:, None]))
        return self

    def min_clearance(self, groups=GROUPS) -> float:
        """The tightest clearance over ``groups`` (NaN when none of them has an obstacle)."""
        vals = [self.lo[g] for g in groups if self.obstacles[g] and not np.isnan(self.lo[g])]
        return float(min(vals)) if vals else NAN


def _clearance_tally(log) -> ClearanceTally:
    tally = streamed(log, ClearanceTally.key)
    return ClearanceTally(log.scenario).add(log_chunk(log)) if tally is None else tally


def min_obstacle_clearance(log, chunk_points: int = 200_000, obstacles=None) -> float:
    """Smallest signed distance [m] of any UAV to any obstacle boundary over the run.

    Uses :func:`fieldctl.obstacles.obstacle_distances`, the function the field and the filter
    use, at each logged sample's time (moving obstacles move). Negative: a UAV was inside.
    NaN for a scenario without obstacles. ``obstacles`` restricts it to some of them (not for a
    streamed run, whose logged rows are gone: :class:`ClearanceTally` kept the scenario's).
    """
    if obstacles is None and getattr(log, "track_summary", None) is not None:
        return _clearance_tally(log).min_clearance()
    obstacles = log.scenario.obstacles if obstacles is None else tuple(obstacles)
    if not obstacles:
        return NAN
    if getattr(log, "track_summary", None) is not None:
        raise ValueError("min_obstacle_clearance: a streamed run kept no logged rows to judge other obstacles on")
    clear = _clearances(obstacles, log_chunk(log), chunk_points)
    finite = clear[np.isfinite(clear)]
    return float(finite.min()) if len(finite) else NAN


def min_manned_clearance(log) -> float:
    """Smallest distance [m] of any UAV to a manned aircraft's own protection zone (the moving
    zones labelled ``manned-K``); negative: a loss of separation with the manned aircraft. NaN
    when the scenario has none."""
    return _clearance_tally(log).min_clearance(("manned",))


class PathTally:
    """The running figures of :func:`path_lengths`, fed chunk by chunk (:class:`Chunk`): each
    UAV's start position and the length of its polyline through the logged positions so far, up
    to the first logged sample at or after its arrival (the arrival times as the flight has
    latched them: a segment is counted unless it starts at or after the UAV's arrival).

    Parameters
    ----------
    n : int
        UAVs.
    """

    key = "paths"

    def __init__(self, n: int):
        self.start = None  # (N, 3) positions of row 0
        self.flown = np.zeros(n)
        self.rows = 0

    def add(self, chunk: Chunk, arrival_time: np.ndarray) -> PathTally:
        """Take the rows of ``chunk``; ``arrival_time`` (N,) as latched so far (NaN: not yet)."""
        if self.start is None and len(chunk):
            self.start = np.array(chunk.states[0, :, :3])
        self.rows += len(chunk)
        t0, _ = chunk.steps("t")
        p0, p1 = chunk.steps("states")
        if not len(t0):
            return self
        arr = np.asarray(arrival_time, float)
        seg = np.linalg.norm(p1[:, :, :3] - p0[:, :, :3], axis=2)  # (k, N)
        after = np.isfinite(arr)[None, :] & (t0[:, None] >= arr[None, :] - 1e-9)
        self.flown += np.sum(np.where(after, 0.0, seg), axis=0)
        return self

    def lengths(self, log) -> tuple[np.ndarray, np.ndarray]:
        """The flown and straight-line distances of :func:`path_lengths` (``log`` gives the final
        arrival times, the active flags and the scenario)."""
        if not self.rows:
            return np.zeros(0), np.zeros(0)
        active = np.asarray(log.active, bool)
        arr = np.asarray(log.arrival_time, float)[active]
        dest, rad = log.scenario.destinations()
        dest, rad, start, flown_all = dest[active], rad[active], self.start[active], self.flown[active]
        flown, straight = [], []
        for u in np.flatnonzero(np.isfinite(arr)):
            s = float(np.linalg.norm(dest[u] - start[u]) - rad[u])
            if s <= 1e-9:
                continue
            flown.append(float(flown_all[u]))
            straight.append(s)
        return np.array(flown), np.array(straight)


def path_lengths(log) -> tuple[np.ndarray, np.ndarray]:
    """Flown and straight-line distances [m] of the active UAVs that arrived.

    Flown: the polyline through the logged positions from the start to the first logged sample
    at or after the arrival time. Straight: from the start to the destination zone's edge
    (``|destination - start| - zone radius``), the shortest path that counts as arriving.
    UAVs that start inside their zone are left out. (A :class:`PathTally` fed the whole log, or
    a streamed run's chunks.)
    """
    tally = streamed(log, PathTally.key)
    if tally is None:
        tally = PathTally(len(log.active)).add(log_chunk(log), log.arrival_time)
    return tally.lengths(log)


def path_efficiency(log) -> float:
    """Flown distance / straight-line distance over the arrived UAVs (ratio of the sums).

    1 is a straight flight to the zone edge; a ratio of sums weights each UAV by its trip.
    NaN if no UAV arrived.
    """
    flown, straight = path_lengths(log)
    return float(flown.sum() / straight.sum()) if len(flown) else NAN


def extra_distance_pct(log) -> float:
    """Extra distance flown, in % of the straight-line distance: ``100 (path_efficiency - 1)``."""
    eff = path_efficiency(log)
    return 100.0 * (eff - 1.0) if math.isfinite(eff) else NAN


# --------------------------------------------------------------------------------------------
# work and control effort
class EffortTally:
    """The running sums of :func:`work`, :func:`control_effort` and :func:`filter_change_effort`,
    fed chunk by chunk (:class:`Chunk`; the definitions are in those functions' docstrings).

    Parameters
    ----------
    scenario : Scenario
    """

    key = "effort"

    def __init__(self, scenario):
        self.particle = scenario.vehicle == "particle"
        self.work = 0.0
        self.control = 0.0
        self.change = 0.0

    def add(self, chunk: Chunk) -> EffortTally:
        """Take the rows of ``chunk``."""
        w = chunk.weights()
        if not self.particle:
            t0, t1 = chunk.steps("t")
            if len(t0):
                v0, v1 = (s[:, :, V] for s in chunk.steps("states"))
                fly0, fly1 = chunk.steps("fly")
                thrust = chunk.controls[-len(t1):, :, THRUST]
                speed = 0.5 * (v1 + v0)
                ok = np.isfinite(thrust) & fly1 & fly0
                self.work += float(np.sum(np.where(ok, thrust * speed, 0.0) * (t1 - t0)[:, None]))
        u, ur = chunk.rates, chunk.rates_ref
        sq = np.sum((u - ur) ** 2, axis=2)
        ok = np.isfinite(sq) & chunk.fly
        self.change += float(np.sum(np.where(ok, sq, 0.0) * w[:, None]))
        sq = np.sum(u ** 2, axis=2)
        ok = np.isfinite(sq) & chunk.fly
        self.control += float(np.sum(np.where(ok, sq, 0.0) * w[:, None]))
        return self


def _effort(log) -> EffortTally:
    tally = streamed(log, EffortTally.key)
    return EffortTally(log.scenario).add(log_chunk(log)) if tally is None else tally


def work(log) -> float:
    """Propulsive work ``sum over UAVs of integral T V dt`` [J]
    (docs/references.md, "Research metrics").

    Thrust of row k is held over ``(t[k-1], t[k]]``; V over that interval is the mean of the
    end samples (trapezoid). NaN for the particle vehicle, which has no thrust.
    """
    if log.scenario.vehicle == "particle":
        return NAN
    return _effort(log).work


def filter_change_effort(log) -> float:
    """``sum over UAVs of integral |u - u_ref|^2 dt`` on the virtual controls (V', chi', gamma'):
    the safety filter's change to the nominal command (named ``control_effort`` in results stored before 2026-12-17).

    u_ref is the autopilot's command before the safety filter, u what was flown; zero without
    a filter. Units are mixed as in the filter's QP objective ((m/s^2)^2 + (rad/s)^2 + (rad/s)^2)
    times s. Rows without a control (row 0) carry no weight. Sampled at the logged steps.
    """
    return _effort(log).change


def control_effort(log) -> float:
    """``sum over UAVs of integral |u|^2 dt`` of the flown virtual controls, every method.

    u is what was flown (after a safety filter, if any): (V', chi', gamma') for the fixed-wing,
    units (m/s^2)^2 + (rad/s)^2 + (rad/s)^2 times s as :func:`filter_change_effort`; the
    acceleration vector for the particle, (m/s^2)^2 s. Same weights as
    :func:`filter_change_effort` (sampled at the logged steps; row 0 carries no weight).
    """
    return _effort(log).control
