"""The one observation builder: what a UAV knows at one step, as a fixed-layout float32 row.

Both the environments of :mod:`comparisons.rl` and the ``policy`` method
(:mod:`comparisons.methods.policy`) build their observations here, from the
:class:`fieldctl.simulator.SwarmView` of the step, so that a policy trained in the environment
sees at evaluation exactly what it saw in training.

A row reads only what UAV i knows (docs/rl.md, "Observation"): its own state estimate (row i of
``view.state``), its destination, the neighbours **as heard** (``view.neighbours.heard`` and
``age``: with latency or dropped messages these are old states, never the neighbour's true
state) and the obstacles within its sensing range. Everything is vectorised over the UAVs and
edges: no Python loop over UAVs or pairs.

Layout of a row (SI units, radians; ``K = k_neighbours``, ``M = k_obstacles``):

======================  =====  ============================================================
block                   width  columns
======================  =====  ============================================================
own                     8      vx, vy, vz, V, gamma, sin chi, cos chi, h
destination             6      dx, dy, dz (destination minus own position), distance,
                               destination radius, arrived (0/1)
neighbour slot (x K)    8      dx, dy, dz, dvx, dvy, dvz (heard minus own), age [s], valid
obstacle slot (x M)     8      dx, dy, dz (to the nearest boundary point), signed distance,
                               vx, vy, vz (obstacle velocity), valid
======================  =====  ============================================================

Neighbour slots hold the K nearest heard neighbours (by heard distance), nearest first;
obstacle slots the M nearest obstacles whose signed distance is within the sensing range,
nearest first. Unused slots are zeros with ``valid = 0``. A row of a UAV that is no longer
flying (lost) is all zeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldctl.errors import UserError
from fieldctl.obstacles import obstacle_distances
from fieldctl.vehicle import CHI, GAMMA, H, V, velocity_vectors

OWN_COLUMNS = ("vx", "vy", "vz", "V", "gamma", "sin_chi", "cos_chi", "h")
DESTINATION_COLUMNS = ("dest_dx", "dest_dy", "dest_dz", "dest_distance", "dest_radius", "arrived")
NEIGHBOUR_COLUMNS = ("dx", "dy", "dz", "dvx", "dvy", "dvz", "age", "valid")
OBSTACLE_COLUMNS = ("dx", "dy", "dz", "distance", "vx", "vy", "vz", "valid")

DEFAULT_K_NEIGHBOURS = 8
DEFAULT_K_OBSTACLES = 4
MAX_SLOTS = 256
"""Upper bound of ``k_neighbours`` and ``k_obstacles`` (a row of a few kB)."""


class ObservationError(UserError):
    """An observation layout or an environment option that is not allowed; the message names it."""


def _slots(where: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value <= MAX_SLOTS:
        raise ObservationError(f"{where}: must be a whole number in 0 .. {MAX_SLOTS}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class ObservationLayout:
    """The fixed layout of an observation row (see the module docstring).

    Parameters
    ----------
    k_neighbours : int
        Neighbour slots K (the K nearest heard neighbours), 0 .. 256.
    k_obstacles : int
        Obstacle slots M (the M nearest sensed obstacles), 0 .. 256.

    Examples
    --------
    >>> layout = ObservationLayout(k_neighbours=8, k_obstacles=4)
    >>> layout.size, layout.neighbours
    (110, slice(14, 78, None))
    """

    k_neighbours: int = DEFAULT_K_NEIGHBOURS
    k_obstacles: int = DEFAULT_K_OBSTACLES

    def __post_init__(self):
        _slots("k_neighbours", self.k_neighbours)
        _slots("k_obstacles", self.k_obstacles)

    @property
    def size(self) -> int:
        """Length of a row: 14 + 8 K + 8 M."""
        return len(OWN_COLUMNS) + len(DESTINATION_COLUMNS) + 8 * self.k_neighbours + 8 * self.k_obstacles

    @property
    def own(self) -> slice:
        return slice(0, 8)

    @property
    def destination(self) -> slice:
        return slice(8, 14)

    @property
    def neighbours(self) -> slice:
        """Columns of the neighbour slots; ``obs[:, layout.neighbours].reshape(-1, K, 8)``."""
        return slice(14, 14 + 8 * self.k_neighbours)

    @property
    def obstacles(self) -> slice:
        """Columns of the obstacle slots; ``obs[:, layout.obstacles].reshape(-1, M, 8)``."""
        start = 14 + 8 * self.k_neighbours
        return slice(start, start + 8 * self.k_obstacles)

    def column_names(self) -> list[str]:
        """The name of every column, ``nb3_dx``, ``ob0_valid``, ... in order."""
        names = [*OWN_COLUMNS, *DESTINATION_COLUMNS]
        names += [f"nb{k}_{c}" for k in range(self.k_neighbours) for c in NEIGHBOUR_COLUMNS]
        names += [f"ob{k}_{c}" for k in range(self.k_obstacles) for c in OBSTACLE_COLUMNS]
        return names

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) float32 of a :class:`gymnasium.spaces.Box` over this layout: unbounded,
        except sin/cos chi in [-1, 1] and the flags (arrived, valid) in [0, 1]."""
        low = np.full(self.size, -np.inf, np.float32)
        high = np.full(self.size, np.inf, np.float32)
        low[5:7], high[5:7] = -1.0, 1.0
        low[13], high[13] = 0.0, 1.0
        for blk in (self.neighbours, self.obstacles):
            valid = np.arange(blk.start + 7, blk.stop, 8)
            low[valid], high[valid] = 0.0, 1.0
        low[np.arange(self.neighbours.start + 6, self.neighbours.stop, 8)] = 0.0  # ages
        return low, high


def action_limit(scenario) -> float:
    """The bound of each component of an action (a desired velocity) [m/s]: the envelope's top
    speed (the particle's); actions are clipped to ``[-limit, limit]`` per component."""
    return float(scenario.particle.speed_max if scenario.vehicle == "particle" else scenario.envelope.v_max)


def _rank_within(groups: np.ndarray, keys: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Order of the items sorted by (group, key) and each one's rank inside its group."""
    order = np.lexsort((keys, groups))
    g = groups[order]
    starts = np.zeros(count + 1, np.intp)
    np.cumsum(np.bincount(g, minlength=count), out=starts[1:])
    rank = np.arange(len(order)) - starts[g]
    return order, rank


def build_observations(view, layout: ObservationLayout, sensing_range: float | None = None,
                       return_ids: bool = False):
    """The observation rows (N, ``layout.size``) float32 of every UAV at one step.

    Parameters
    ----------
    view : fieldctl.simulator.SwarmView
        The step's view: own estimates, the heard neighbour messages, the obstacles.
    layout : ObservationLayout
        How many neighbour and obstacle slots.
    sensing_range : float, optional
        Obstacles farther than this (signed distance) are not sensed; default the scenario's
        ``field.sensing_range``.
    return_ids : bool
        Also return the UAV index in each neighbour slot (N, K), -1 for an empty slot.

    Returns
    -------
    ndarray (N, layout.size) float32, or (that, ndarray (N, K) int) with ``return_ids``

    Examples
    --------
    >>> from fieldctl.neighbours import NeighbourGraph
    >>> from fieldctl.scenario import load_scenario
    >>> from fieldctl.simulator import SwarmView
    >>> sc = load_scenario("circle-4")
    >>> s = np.array([[0, 0, 50, 15, 0, 0], [10, 0, 50, 15, 0, 0], [500, 0, 50, 15, 0, 0],
    ...               [0, 500, 50, 15, 0, 0]], float)
    >>> dest, radius = sc.destinations()
    >>> view = SwarmView(0.0, 0.05, s, NeighbourGraph.from_states(s, 80.0), (), dest, radius,
    ...                  np.zeros(4, bool), np.ones(4, bool), sc)
    >>> obs = build_observations(view, ObservationLayout(2, 0))
    >>> obs.shape, obs[0, 14:17].tolist(), obs[0, 20:22].tolist(), float(obs[0, 29])  # one neighbour heard
    ((4, 30), [10.0, 0.0, 0.0], [0.0, 1.0], 0.0)
    """
    own = np.asarray(view.state, float)
    n = len(own)
    k, m = layout.k_neighbours, layout.k_obstacles
    out = np.zeros((n, layout.size), np.float32)
    active = np.asarray(view.active, bool)
    # own block
    vel = velocity_vectors(own)
    out[:, 0:3] = vel
    out[:, 3] = own[:, V]
    out[:, 4] = own[:, GAMMA]
    out[:, 5] = np.sin(own[:, CHI])
    out[:, 6] = np.cos(own[:, CHI])
    out[:, 7] = own[:, H]
    # destination block
    to_dest = np.asarray(view.destinations, float) - own[:, :3]
    out[:, 8:11] = to_dest
    out[:, 11] = np.sqrt(np.einsum("ij,ij->i", to_dest, to_dest))
    out[:, 12] = view.destination_radius
    out[:, 13] = np.asarray(view.arrived, bool)
    ids = np.full((n, k), -1, np.intp) if return_ids else None
    # neighbour slots: the heard messages only (the edge arrays), never row j of view.state
    graph = view.neighbours
    if k and len(graph.src):
        src, dst = np.asarray(graph.src, np.intp), np.asarray(graph.dst, np.intp)
        heard = np.asarray(graph.heard, float)
        rel = heard[:, :3] - own.take(src, axis=0)[:, :3]
        dist2 = np.einsum("ij,ij->i", rel, rel)
        order, rank = _rank_within(src, dist2, n)
        keep = rank < k
        e, slot = order[keep], rank[keep]
        rows = src[e]
        nb = np.zeros((n, k, 8), np.float32)
        nb[rows, slot, 0:3] = rel[e]
        nb[rows, slot, 3:6] = velocity_vectors(heard[e]) - vel[rows]
        nb[rows, slot, 6] = np.asarray(graph.age, float)[e]
        nb[rows, slot, 7] = 1.0
        out[:, layout.neighbours] = nb.reshape(n, 8 * k)
        if ids is not None:
            ids[rows, slot] = dst[e]
    # obstacle slots: nearest boundary points within the sensing range
    obstacles = view.obstacles
    if m and len(obstacles):
        rng = view.scenario.field_params.sensing_range if sensing_range is None else sensing_range
        dist, normal = obstacle_distances(obstacles, own[:, :3], view.t)
        nearest = np.argsort(dist, axis=1, kind="stable")[:, :m]
        d = np.take_along_axis(dist, nearest, axis=1)
        nrm = np.take_along_axis(normal, nearest[:, :, None], axis=1)
        ok = (d <= rng) & np.isfinite(d)
        vel_ob = np.array([[*np.asarray(o.velocity, float)[:2], 0.0] for o in obstacles]).reshape(-1, 3)
        ob = np.zeros((n, nearest.shape[1], 8), np.float32)
        ob[..., 0:3] = -d[..., None] * nrm
        ob[..., 3] = d
        ob[..., 4:7] = vel_ob[nearest]
        ob[..., 7] = 1.0
        ob[~ok] = 0.0
        full = np.zeros((n, m, 8), np.float32)
        full[:, :nearest.shape[1]] = ob
        out[:, layout.obstacles] = full.reshape(n, 8 * m)
    if not active.all():
        out[~active] = 0.0
        if ids is not None:
            ids[~active] = -1
    return (out, ids) if return_ids else out


__all__ = ["ObservationLayout", "ObservationError", "build_observations", "action_limit", "OWN_COLUMNS",
           "DESTINATION_COLUMNS", "NEIGHBOUR_COLUMNS", "OBSTACLE_COLUMNS", "DEFAULT_K_NEIGHBOURS",
           "DEFAULT_K_OBSTACLES", "MAX_SLOTS"]
