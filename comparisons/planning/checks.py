"""The independent checks of a plan: closest approach of pairs, close pairs, obstacles (the
separation check itself, :func:`comparisons.planning.verify_plan_separation`, is in the package)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fieldctl.obstacles import Cylinder, Prism, Sphere, obstacle_distances
from fieldctl.separation import segment_approach

from .plan import Plan


# ------------------------------------------------------------------------------------------
# the independent checks
def segment_closest_approach(rel0: np.ndarray, rel1: np.ndarray, protection_radius: float,
                             protection_height: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact minima over straight relative segments (..., 3) from ``rel0`` to ``rel1``.

    Returns ``(horizontal, scaled)``: the smallest horizontal distance while ``|dh| <
    protection_height`` (inf when the segment never enters that vertical window), and the
    smallest spheroidal distance [m] (dh scaled by r_pr / h_pr). A shape adapter over
    :func:`fieldctl.separation.segment_approach`, the project's one closest-approach function
    (the run metrics, the encounter study and its escape search use it too): any leading shape,
    and the spheroidal distance in metres rather than over r_pr.
    """
    rel0 = np.asarray(rel0, float)
    rel1 = np.asarray(rel1, float)
    shape = np.broadcast_shapes(rel0.shape, rel1.shape)[:-1]
    res = segment_approach(np.broadcast_to(rel0, shape + (3,)).reshape(-1, 3),
                           np.broadcast_to(rel1, shape + (3,)).reshape(-1, 3),
                           float(protection_radius), float(protection_height))
    return (res.min_horizontal.reshape(shape),
            (res.min_scaled * float(protection_radius)).reshape(shape))


def pair_indices(count: int) -> np.ndarray:
    """All unordered pairs (P, 2) of ``count`` items, i < j."""
    i, j = np.triu_indices(count, 1)
    return np.stack((i, j), axis=1)


def close_pairs(plan: Plan, radius: float, height: float, substeps: int = 4) -> set[tuple[int, int]]:
    """Planned pairs whose relative motion enters the cylinder (horizontal < radius, vertical < height)."""
    idx = np.flatnonzero(plan.planned)
    if len(idx) < 2:
        return set()
    pairs = idx[pair_indices(len(idx))]
    _, pts = plan.dense_positions(substeps)
    rel = pts[:, pairs[:, 0]] - pts[:, pairs[:, 1]]
    horizontal, _ = segment_closest_approach(rel[:-1], rel[1:], radius, height)
    hit = np.flatnonzero((horizontal < radius).any(axis=0))
    return {(int(pairs[k, 0]), int(pairs[k, 1])) for k in hit}


@dataclass
class ObstacleCheck:
    """Result of :func:`verify_plan_obstacles`: per (UAV, obstacle) the smallest signed distance
    [m] to the obstacle's boundary along the densified plan (``min_distance`` (N, M), inf for
    unplanned UAVs), the smallest over all, and the (UAV, obstacle) pairs closer than ``clearance``."""

    min_distance: np.ndarray
    min_distance_m: float
    close: np.ndarray
    clearance: float

    @property
    def ok(self) -> bool:
        return len(self.close) == 0


def verify_plan_obstacles(plan: Plan, obstacles, clearance: float = 0.0, substeps: int = 8) -> ObstacleCheck:
    """Signed distances of the densified plan to every obstacle (through ``obstacle_distances``).

    Sampled, not exact: with ``substeps`` samples per knot interval a plan flown at V passes
    between samples at most ``V h / (2 substeps)`` from one, which the caller's ``clearance`` or
    margin must cover. Moving obstacles are taken at each sample's time.
    """
    n, m = plan.count, len(obstacles)
    dist = np.full((n, m), np.inf)
    if m == 0 or not np.any(plan.planned):
        return ObstacleCheck(dist, math.inf, np.zeros((0, 2), int), clearance)
    idx = np.flatnonzero(plan.planned)
    ts, pts = plan.dense_positions(substeps)
    moving = any(np.any(np.asarray(ob.velocity) != 0.0) for ob in obstacles)
    if moving:
        for t, p in zip(ts, pts):
            d, _ = obstacle_distances(obstacles, p[idx], t)
            dist[idx] = np.minimum(dist[idx], d)
    else:
        d, _ = obstacle_distances(obstacles, pts[:, idx].reshape(-1, 3), ts[0])
        dist[idx] = d.reshape(len(ts), len(idx), m).min(axis=0)
    close = np.argwhere(dist < clearance)
    return ObstacleCheck(dist, float(dist.min()), close, clearance)


def obstacle_disc(obstacle, t: float) -> tuple[np.ndarray, float, float, float]:
    """A planner's convex stand-in for an obstacle at time ``t``: (centre (3,), radius, base, top).

    Cylinders are themselves; a prism is replaced by its circumscribed vertical cylinder about its
    vertex centroid (conservative; a planner keeps out of a disc, not a polygon); a sphere is a
    sphere (``base``/``top`` NaN: the keep-out is 3-D).
    """
    if isinstance(obstacle, Sphere):
        c = obstacle.center_at(t)
        return np.asarray(c, float), float(obstacle.radius), math.nan, math.nan
    if isinstance(obstacle, (Cylinder, Prism)):
        c = obstacle.center_at(t)
        return np.array([c[0], c[1], 0.0]), float(obstacle.radius), float(obstacle.base), float(obstacle.height)
    raise ValueError(f"unknown obstacle type {type(obstacle).__name__}")
