"""The paper's potential/vortex field (eqs. 4-20), as docs/design.md ("The field") reads it.

Per UAV i and each neighbour j it senses (the simulator's k-d tree graph), with r the spheroidal
distance ``sqrt(dx^2 + dy^2 + (dh r_pr / h_pr)^2)`` and e_ij the unit vector from i towards j in
those scaled coordinates:

* attraction ``F+ = a G m_i m_j / r^alpha``                         (eq. 5)
* repulsion  ``F- = b G m_i m_j r_cr^(beta - alpha) / r^beta``      (eq. 6; equilibrium at r_cr)
* pair force on i: ``(F+ - F-) e_ij``                                (eqs. 7-8 in vector form, 17)

With ``a == b`` the pair force vanishes exactly at ``r = r_cr`` (eqs. 4, 15); in general at
``r_cr (b / a)^(1 / (beta - alpha))``. The destination only attracts, with the constant-magnitude
pull P (eqs. 10-14); obstacles only repel, from their boundary, with the tangential (vortex) part
of eq. 18: the repulsion vector is rotated by delta in the horizontal plane, clockwise for the
left-side rule and counter-clockwise for the right-side rule, so the swarm circulates round the
obstacle on one side instead of stopping where attraction and repulsion lie on one line. Within
half the obstacle's influence range the rotation fades linearly to zero at the boundary (our
addition, for a vehicle that cannot stop: see :meth:`FieldController.obstacle_forces`).

The resultant force gives the heading and flight-path angle (eq. 19); the commanded speed is the
cruise speed scaled by ``(F . v_hat) / P``, the resultant's part along the velocity (our reading
of eq. 20 for a vehicle that cannot stop: a UAV pulled back by its neighbours slows towards
V_min, one pulled forward speeds up towards V_max; see :meth:`FieldController.command`).
A UAV that has reached its destination loiters round it (a fixed-wing cannot hover).

Every sum runs over the sensing graph's edges, so the controller is strictly decentralized and
costs O(edges), not O(N^2).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np

from .obstacles import all_static, obstacle_distances, obstacle_distances_within
from .guidance import goal_velocity
from .vehicle import clip, row_norm, velocity_vectors

PRESETS: dict[str, dict[str, float]] = {
    # alpha/beta sets the aggregate state (Sect. 4): a steep repulsion and a strong bond for a
    # solid, a softer bond for a liquid, no bond at all for a gas (traffic, not a formation).
    "solid": {"alpha": 2.0, "beta": 4.0, "a": 1.0, "b": 1.0},
    "liquid": {"alpha": 2.0, "beta": 3.0, "a": 0.6, "b": 0.6},
    "gas": {"alpha": 2.0, "beta": 3.0, "a": 0.0, "b": 1.0},
}
SIDE_RULES = ("none", "left", "right")


@dataclass(frozen=True)
class FieldParams:
    """Parameters of the potential/vortex field. ``None`` means: take it from the preset.

    Attributes
    ----------
    preset : {"solid", "liquid", "gas"}
        Aggregate state (eq. 17); supplies alpha, beta, a, b unless they are given.
    equilibrium_distance : float
        r_cr [m], where attraction and repulsion balance (eq. 4). The paper ties it to the
        protection radius; we default to twice r_pr so the equilibrium lies outside the zone.
    gravity_constant : float or None
        G of eqs. 5-6 [N m^alpha / kg^2]. ``None``: ``P r_cr^alpha / m^2``, so that a pair at
        r_cr would feel the destination pull P from attraction alone.
    destination_pull : float
        P [N], the constant pull towards the destination (eqs. 10-14).
    obstacle_gain : float
        Obstacle repulsion at half the influence range, in units of P.
    obstacle_range : float
        Distance from an obstacle's boundary [m] beyond which it does not repel.
    side_rule : {"none", "left", "right"}
        Vortex direction (eq. 18): left turns the repulsion clockwise, right counter-clockwise.
    vortex_angle_deg : float
        delta of eq. 18 [deg]; used only with a side rule.
    sensing_range : float
        Range within which a UAV senses neighbours and obstacles [m].
    cruise_speed : float or None
        Speed at ``|F| = P`` [m/s]; ``None``: 40 % of the way up the speed band. A scenario's
        field (:meth:`FieldController.for_scenario`) flies the scenario's per-UAV cruise speeds
        instead; the loader keeps this equal to the scenario-wide default.
    max_neighbours : int or None
        Sense at most this many nearest neighbours (``None``: all within range).
    pair_force_cap : float or None
        Saturation of each pair force, in units of P. A fixed-wing turns at a bounded rate, so
        a repulsion that grows without bound inside r_cr only saturates the bank; the cap keeps
        the sum over several neighbours meaningful. ``None``: no cap (the paper's eqs. as they are).
    """

    preset: str = "liquid"
    alpha: float | None = None
    beta: float | None = None
    a: float | None = None
    b: float | None = None
    equilibrium_distance: float = 6.0
    gravity_constant: float | None = None
    destination_pull: float = 1.0
    obstacle_gain: float = 2.0
    obstacle_range: float = 60.0
    side_rule: str = "none"
    vortex_angle_deg: float = 45.0
    sensing_range: float = 60.0
    cruise_speed: float | None = None
    max_neighbours: int | None = None
    pair_force_cap: float | None = 2.0

    def resolved(self) -> "FieldParams":
        """A copy with the preset's numbers filled in (what ``scenario.json`` records)."""
        p = PRESETS[self.preset]
        return replace(self, **{k: (getattr(self, k) if getattr(self, k) is not None else v) for k, v in p.items()})


def pair_force_magnitude(r, params: FieldParams, mass_i=1.0, mass_j=1.0):
    """Signed pair force along e_ij: ``F+ - F-`` of eqs. 5-6 (positive attracts)."""
    attract, repel = pair_force_coefficients(params.resolved(), mass_i, mass_j)
    p = params.resolved()
    return attract / r**p.alpha - repel / r**p.beta


def pair_force_coefficients(params: FieldParams, mass_i=1.0, mass_j=1.0) -> tuple[float, float]:
    """``(a G m_i m_j, b G m_i m_j r_cr^(beta - alpha))``: the numerators of eqs. 5 and 6.

    ``G`` defaults to ``P r_cr^alpha / (m_i m_j)`` (see :class:`FieldParams`).
    """
    p = params.resolved()
    g = p.gravity_constant
    if g is None:
        g = p.destination_pull * p.equilibrium_distance**p.alpha / (mass_i * mass_j)
    gm = g * mass_i * mass_j
    return p.a * gm, p.b * gm * p.equilibrium_distance ** (p.beta - p.alpha)


def rotate_horizontal(vectors: np.ndarray, angle) -> np.ndarray:
    """Rotate the horizontal part of (M, 3) vectors counter-clockwise by ``angle``."""
    c, s = np.cos(angle), np.sin(angle)
    out = vectors.copy()
    out[..., 0] = c * vectors[..., 0] - s * vectors[..., 1]
    out[..., 1] = s * vectors[..., 0] + c * vectors[..., 1]
    return out


@functools.lru_cache(maxsize=64)
def _moving(obstacles: tuple) -> tuple:
    """(index, obstacle, 3-D velocity) of the obstacles that move (worked out once per tuple)."""
    out = []
    for k, ob in enumerate(obstacles):
        v = np.zeros(3)
        v[: len(ob.velocity)] = ob.velocity
        if np.any(v):
            out.append((k, ob, v))
    return tuple(out)


class FieldController:
    """The potential/vortex field as a controller for the simulator (decentralized, vectorized).

    Each UAV reads its own row of ``view.state`` and its neighbours only as heard
    (``view.neighbours.heard``), as received: no dead reckoning by the message's age.

    Parameters
    ----------
    params : FieldParams
    protection_radius, protection_height : float
        r_pr and h_pr: the spheroidal scaling of the distance.
    speed_band : (float, float)
        (V_min, V_max) of the vehicle the command is for.
    mass : float
        Each UAV's mass in the virtual world [kg].
    """

    name = "field"

    def __init__(self, params: FieldParams, protection_radius: float, protection_height: float,
                 speed_band: tuple[float, float], mass: float = 1.0, loiter_radius: float = 30.0):
        self.params = params.resolved()
        self.h_scale = protection_radius / protection_height
        self.v_min, self.v_max = speed_band
        p = self.params
        self.cruise = p.cruise_speed if p.cruise_speed is not None else self.v_min + 0.4 * (self.v_max - self.v_min)
        self.mass = mass
        self.loiter_radius = loiter_radius
        sign = {"none": 0.0, "left": -1.0, "right": 1.0}[p.side_rule]
        self.vortex = sign * np.radians(p.vortex_angle_deg)
        self._attract, self._repel = pair_force_coefficients(p, mass, mass)
        self.swarm_ids = None
        self.moving_lookahead_s = 10.0

    @classmethod
    def for_scenario(cls, scenario) -> "FieldController":
        """The field of a scenario: its ``[field]`` table, protection zone, speed band and mass,
        and each UAV's cruise speed (:meth:`~fieldctl.scenario.Scenario.cruise_speeds`, (N,))."""
        ctrl = cls(scenario.field_params, scenario.protection_radius, scenario.protection_height,
                   scenario.speed_band(), mass=scenario.airframe.mass)
        ctrl.cruise = scenario.cruise_speeds()
        return ctrl

    def reset(self, scenario, rng) -> None:
        """The field is memoryless; it only reads which swarm each UAV belongs to."""
        ids = scenario.swarm_ids()
        self.swarm_ids = ids if len(np.unique(ids)) > 1 else None

    # -- forces ---------------------------------------------------------------------------
    def neighbour_forces(self, positions: np.ndarray, graph) -> np.ndarray:
        """Sum over sensed neighbours of ``(F+ - F-) e_ij`` (eqs. 5-8, 17), per UAV (N, 3).

        Parameters
        ----------
        positions : ndarray (N, 3)
            Each UAV's own position; row i is read only for UAV i's own force.
        graph : NeighbourGraph
            The links; neighbour ``dst[k]`` is taken where ``src[k]`` heard it,
            ``graph.heard[k, :3]``, as received (no dead reckoning: the field of the paper is a
            function of the sensed positions, and a stale report acts as it was heard). A graph
            without messages (:meth:`NeighbourGraph.build`, for offline analyses) reads the
            neighbours from ``positions``.

        UAVs of different swarms (``reset`` reads the scenario's swarm ids) repel but do not
        attract: a swarm holds together, two swarms pass each other as a gas.
        """
        if len(graph.src) == 0:
            return np.zeros((len(positions), 3))
        heard = positions.take(graph.dst, axis=0) if graph.heard is None else graph.heard[:, :3]
        p = self.params
        d = heard - positions.take(graph.src, axis=0)
        if self.h_scale != 1.0:  # a scale of 1 changes nothing: skip the pass
            d[:, 2] *= self.h_scale
        r = np.maximum(row_norm(d), 1e-6)
        attract = self._attract / r**p.alpha
        if self.swarm_ids is not None:
            attract = np.where(self.swarm_ids[graph.src] == self.swarm_ids[graph.dst], attract, 0.0)
        f = attract - self._repel / r**p.beta
        if p.pair_force_cap is not None:
            cap = p.pair_force_cap * p.destination_pull
            f = clip(f, -cap, cap)
        vec = d * (f / r)[:, None]
        if self.h_scale != 1.0:
            vec[:, 2] *= self.h_scale  # back to physical axes: the gradient of the scaled distance
        return graph.sum_per_uav(vec)

    def obstacle_forces(self, positions: np.ndarray, obstacles, t: float,
                        velocities: np.ndarray | None = None) -> np.ndarray:
        """Boundary repulsion with the vortex rotation of eq. 18, per UAV (N, 3).

        A moving obstacle (a manned aircraft, a drifting cell) repels from where it will be: with
        ``velocities`` given, each UAV's distance to it is taken at their predicted closest
        approach within ``moving_lookahead_s`` (straight-line projection of both), and it is
        sensed from ``sensing_range + |v_obstacle| * moving_lookahead_s`` (a cooperative
        surveillance picture such as ADS-B, not the UAV's own sensor). Static obstacles repel
        from where they are.
        """
        vec = self._obstacle_forces(positions, obstacles, t, velocities)
        return np.zeros((len(positions), 3)) if vec is None else vec

    def _obstacle_forces(self, positions, obstacles, t, velocities):
        """:meth:`obstacle_forces`, or ``None`` where they would be zero for every UAV (nothing near)."""
        if not obstacles:
            return None
        p = self.params
        static = velocities is None or all_static(obstacles)
        near = min(p.obstacle_range, p.sensing_range)
        if static:
            found = obstacle_distances_within(obstacles, positions, near, t)
            if found is None:  # nothing within reach: every term below would be an exact zero
                return None
            dist, normal = found
            reach = near
        else:
            dist, normal = obstacle_distances(obstacles, positions, t)
            reach = np.full(len(obstacles), near)
            for k, ob, v_ob in _moving(tuple(obstacles)):
                rel_v = velocities - v_ob
                centre = ob.center_at(t)
                rel_p = positions - (np.append(centre[:2], 0.0) if len(ob.center) == 2 else centre)
                w2 = np.einsum("ij,ij->i", rel_v[:, :2], rel_v[:, :2])
                tau = clip(-np.einsum("ij,ij->i", rel_p[:, :2], rel_v[:, :2]) / np.maximum(w2, 1e-9),
                           0.0, self.moving_lookahead_s)
                d_pred, n_pred = ob.signed_distance(positions + rel_v * tau[:, None], t)
                now = dist[:, k] <= p.sensing_range + np.linalg.norm(v_ob) * self.moving_lookahead_s
                dist[:, k] = np.where(now, np.minimum(d_pred, dist[:, k]), np.inf)
                normal[:, k] = np.where((now & (d_pred < dist[:, k] + 1e-12))[:, None], n_pred, normal[:, k])
                reach[k] = p.obstacle_range
        d0 = p.obstacle_range
        sensed = dist < reach
        d = np.maximum(dist, 1e-3)
        mag = np.where(sensed, p.obstacle_gain * p.destination_pull * (d0 / d - 1.0), 0.0)
        vec = normal * mag[..., None]
        if self.vortex != 0.0:
            # The vortex fades in the near field: delta * min(1, 2 d / d0). A fixed-wing that is
            # already beside the obstacle cannot reverse to go round the other side; there the
            # pure boundary repulsion keeps it out, while the far field still picks the side.
            vec = rotate_horizontal(vec, self.vortex * clip(2.0 * d / d0, 0.0, 1.0))
        return vec.sum(axis=1)

    def destination_forces(self, positions, destinations, arrived) -> np.ndarray:
        """The constant pull P towards the destination (eqs. 10-14); a loiter pull once arrived."""
        return goal_velocity(positions, destinations, arrived, self.params.destination_pull, self.loiter_radius,
                             approach_radius=None)

    def resultant(self, view, velocities: np.ndarray | None = None) -> np.ndarray:
        """F_i of eq. 17 for every UAV: neighbours (as heard, ``view.neighbours.heard``) + obstacles
        + destination; row i of ``view.state`` is read for UAV i only."""
        pos = view.state[:, :3]
        if velocities is None:
            velocities = velocity_vectors(view.state)
        force = self.neighbour_forces(pos, view.neighbours)
        obstacle = self._obstacle_forces(pos, view.obstacles, view.t, velocities)
        if obstacle is not None:  # (adding the zeros of a step far from every obstacle changes nothing)
            force = force + obstacle
        return force + self.destination_forces(pos, view.destinations, view.arrived)

    def command(self, view) -> np.ndarray:
        """Desired velocity per UAV: along the resultant force (eq. 19), at a speed set by its
        along-track part (our reading of eq. 20 for a vehicle that cannot stop).

        ``V_des = clip(cruise (F . v_hat) / P, V_min, V_max)``: a UAV pulled forward by its
        neighbours speeds up to catch the swarm, one pulled back or sideways slows towards
        V_min, where its turn radius is smallest.
        """
        vel = velocity_vectors(view.state)
        force = self.resultant(view, vel)
        mag = row_norm(force)[:, None]
        along = np.einsum("ij,ij->i", force, vel) / np.maximum(view.state[:, 3], 1e-6)
        speed = clip(self.cruise * along / self.params.destination_pull, self.v_min, self.v_max)
        return force / np.maximum(mag, 1e-12) * speed[:, None]
