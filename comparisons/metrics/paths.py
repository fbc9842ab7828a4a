"""Arrival, paths, obstacle clearance, work and control effort."""

from __future__ import annotations

import math

import numpy as np

from fieldctl.obstacles import is_manned, obstacle_distances
from fieldctl.vehicle import THRUST, V

from ._common import flying, time_weights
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


def min_obstacle_clearance(log, chunk_points: int = 200_000, obstacles=None) -> float:
    """Smallest signed distance [m] of any UAV to any obstacle boundary over the run.

    Uses :func:`fieldctl.obstacles.obstacle_distances`, the function the field and the filter
    use, at each logged sample's time (moving obstacles move). Negative: a UAV was inside.
    NaN for a scenario without obstacles. ``obstacles`` restricts it to some of them.
    """
    obstacles = log.scenario.obstacles if obstacles is None else tuple(obstacles)
    if not obstacles:
        return NAN
    states = np.asarray(log.states)
    mask = flying(log)
    if not mask.any():
        return NAN
    moving = any(np.any(np.asarray(ob.velocity, float) != 0.0) for ob in obstacles)
    best = np.inf
    if moving:
        for k in range(len(states)):
            if mask[k].any():
                d, _ = obstacle_distances(obstacles, states[k, mask[k], :3], float(log.t[k]))
                best = min(best, float(d.min()))
    else:
        pts = states[:, :, :3][mask]
        for lo in range(0, len(pts), chunk_points):
            d, _ = obstacle_distances(obstacles, pts[lo:lo + chunk_points])
            best = min(best, float(d.min()))
    return best


def min_manned_clearance(log) -> float:
    """Smallest distance [m] of any UAV to a manned aircraft's own protection zone (the moving
    zones labelled ``manned-K``); negative: a loss of separation with the manned aircraft. NaN
    when the scenario has none."""
    return min_obstacle_clearance(log, obstacles=[ob for ob in log.scenario.obstacles if is_manned(ob)])


def path_lengths(log) -> tuple[np.ndarray, np.ndarray]:
    """Flown and straight-line distances [m] of the active UAVs that arrived.

    Flown: the polyline through the logged positions from the start to the first logged sample
    at or after the arrival time. Straight: from the start to the destination zone's edge
    (``|destination - start| - zone radius``), the shortest path that counts as arriving.
    UAVs that start inside their zone are left out.
    """
    active = np.asarray(log.active, bool)
    states = np.asarray(log.states)
    states = states if active.all() else states[:, active]  # (a copy only when some UAV is left out)
    arr = np.asarray(log.arrival_time, float)[active]
    dest, rad = log.scenario.destinations()
    dest, rad = dest[active], rad[active]
    t = np.asarray(log.t, float)
    if len(t) == 0:
        return np.zeros(0), np.zeros(0)
    seg = np.linalg.norm(np.diff(states[:, :, :3], axis=0), axis=2)  # (K-1, n)
    flown, straight = [], []
    for u in np.flatnonzero(np.isfinite(arr)):
        s = float(np.linalg.norm(dest[u] - states[0, u, :3]) - rad[u])
        if s <= 1e-9:
            continue
        last = int(np.searchsorted(t, arr[u] - 1e-9))  # first sample with t >= arrival
        last = min(last, len(t) - 1)
        flown.append(float(seg[:last, u].sum()))
        straight.append(s)
    return np.array(flown), np.array(straight)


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
def work(log) -> float:
    """Propulsive work ``sum over UAVs of integral T V dt`` [J]
    (docs/references.md, "Research metrics").

    Thrust of row k is held over ``(t[k-1], t[k]]``; V over that interval is the mean of the
    end samples (trapezoid). NaN for the particle vehicle, which has no thrust.
    """
    if log.scenario.vehicle == "particle":
        return NAN
    c = np.asarray(log.controls)
    s = np.asarray(log.states)
    if len(c) < 2:
        return 0.0
    mask = flying(log)
    w = time_weights(log.t)[1:]
    thrust = c[1:, :, THRUST]
    speed = 0.5 * (s[1:, :, V] + s[:-1, :, V])
    ok = np.isfinite(thrust) & mask[1:] & mask[:-1]
    return float(np.sum(np.where(ok, thrust * speed, 0.0) * w[:, None]))


def filter_change_effort(log) -> float:
    """``sum over UAVs of integral |u - u_ref|^2 dt`` on the virtual controls (V', chi', gamma'):
    the safety filter's change to the nominal command (named ``control_effort`` in results stored before 2026-12-17).

    u_ref is the autopilot's command before the safety filter, u what was flown; zero without
    a filter. Units are mixed as in the filter's QP objective ((m/s^2)^2 + (rad/s)^2 + (rad/s)^2)
    times s. Rows without a control (row 0) carry no weight. Sampled at the logged steps.
    """
    u = np.asarray(log.rates)
    ur = np.asarray(log.rates_ref)
    if len(u) < 2:
        return 0.0
    w = time_weights(log.t)
    sq = np.sum((u - ur) ** 2, axis=2)
    ok = np.isfinite(sq) & flying(log)
    return float(np.sum(np.where(ok, sq, 0.0) * w[:, None]))


def control_effort(log) -> float:
    """``sum over UAVs of integral |u|^2 dt`` of the flown virtual controls, every method.

    u is what was flown (after a safety filter, if any): (V', chi', gamma') for the fixed-wing,
    units (m/s^2)^2 + (rad/s)^2 + (rad/s)^2 times s as :func:`filter_change_effort`; the
    acceleration vector for the particle, (m/s^2)^2 s. Same weights as
    :func:`filter_change_effort` (sampled at the logged steps; row 0 carries no weight).
    """
    u = np.asarray(log.rates)
    if len(u) < 2:
        return 0.0
    w = time_weights(log.t)
    sq = np.sum(u ** 2, axis=2)
    ok = np.isfinite(sq) & flying(log)
    return float(np.sum(np.where(ok, sq, 0.0) * w[:, None]))
