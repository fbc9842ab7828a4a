"""Shared machinery of the centralized planners (``nlp``, ``milp``): plans, checks, tracking.

The centralized baselines (docs/design.md, "Baselines") plan joint trajectories for the whole swarm
and a tracking controller flies them on the same vehicle model, through the same simulator
protocol as every other method. This module holds what both planners share:

* :class:`Plan`: a joint trajectory on a time grid (positions and velocities per knot and UAV,
  the solver's status, solve time, objective, MIP gap, error text), with its continuous-time
  interpolation (cubic Hermite for the collocation plan, linear for the Euler MILP plan);
* :func:`verify_plan_separation`: a check of a plan that does NOT reuse the solver's constraints.
  docs/references.md ("MILP"): sampled separation constraints hold only at the samples; the
  check therefore densifies the plan's own interpolation and computes, per pair and per linear
  piece, the exact closest approach inside the vertical window of the protection zone with
  :func:`fieldctl.separation.segment_approach`, the function that judges the flown runs;
* :func:`verify_plan_obstacles`: the same idea for the scenario's obstacles, through
  :func:`fieldctl.obstacles.obstacle_distances` (the function the metrics use);
* :func:`straight_line_plan`: the go-to-goal plan (what ``none`` would fly: the command of
  :func:`fieldctl.guidance.goal_velocity` rolled out under the planning envelope), used as the
  warm start and as the reference of the minimum-deviation objective;
* :class:`PlannerOptions` and :func:`options_from_table`: validated option tables
  (``scenario.methods["nlp"]`` / ``["milp"]``);
* :class:`CentralizedPlanner`: the receding-horizon loop with constraint generation (pairs and
  obstacles that the straight-line plan keeps far apart are left out of the optimisation; a plan
  that brings one of them close puts it in and the problem is solved again);
* :class:`PlanTracker`: the controller. It re-plans every ``replan_period`` seconds from the
  measured state, records every solve (time, status, error, gap, verification) and commands
  ``v_plan(t + lead) + k_p (p_plan(t) - p)``, or the goal command when no plan covers ``t``.

The planning envelope (:class:`PlanningLimits`) is derived from
:meth:`fieldctl.vehicle.FixedWing.rate_bounds`, the box of virtual controls that the vehicle can
always fly, scaled by ``envelope_fraction`` so that the tracker keeps authority for its feedback.
"""

from __future__ import annotations

import abc
import math
import time
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

from fieldctl.autopilot import AutopilotGains
from fieldctl.guidance import goal_velocity
from fieldctl.obstacles import Cylinder, Prism, Sphere, obstacle_distances
from fieldctl.separation import segment_approach
from fieldctl.simulator import make_vehicle
from fieldctl.vehicle import CHI, GAMMA, G0, V, FixedWing, polar_from_velocity, velocity_vectors, wrap_angle

INTERPOLATIONS = ("hermite", "linear")


# ------------------------------------------------------------------------------------------
# the plan
@dataclass
class Plan:
    """A joint trajectory of the swarm on a time grid, and how it was obtained.

    Attributes
    ----------
    times : ndarray (K,)
        Absolute knot times [s], increasing.
    positions, velocities : ndarray (K, N, 3)
        Inertial positions [m] and velocities [m/s] per knot and UAV. Rows of UAVs that are not
        in the plan (``planned`` false) are NaN.
    planned : ndarray (N,) of bool
        Which UAVs the plan covers.
    interpolation : {"hermite", "linear"}
        How the plan is read between knots: ``"hermite"`` is the cubic Hermite curve through the
        knot positions with the knot velocities as tangents (for a trapezoidal-collocation plan
        this is exactly its quadratic state interpolant); ``"linear"`` joins the knot positions
        by straight segments (the Euler plan of the MILP flies v_k over [t_k, t_k+1]).
    status : str
        The solver's status text (``"straight-line"`` for the go-to-goal plan).
    solve_time_s : float
        Wall time spent producing the plan (model build, every solve, checks) [s].
    solver_time_s : float
        Time the solver itself reported, summed over the solves of this plan [s].
    objective, gap : float
        Objective value and relative MIP gap (NaN when not applicable).
    error : str or None
        Why the plan is not usable, or None.
    states, rates : ndarray (K, N, 6) / (K, N, 3), optional
        Full states (x, y, h, V, gamma, chi) and virtual controls (V', chi', gamma') at the knots
        when the planner has them.
    slack : float
        Largest separation / keep-out slack the solver used (0 when none).
    rounds : int
        Solves made by constraint generation for this plan.
    pairs_constrained, obstacle_pairs_constrained : int
        Number of UAV pairs and of (UAV, obstacle) pairs that carried constraints in the last solve.
    check : SeparationCheck or None
        The independent separation check of the plan (filled by the planner).
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    planned: np.ndarray
    interpolation: str = "hermite"
    status: str = ""
    solve_time_s: float = 0.0
    solver_time_s: float = 0.0
    objective: float = math.nan
    gap: float = math.nan
    error: str | None = None
    states: np.ndarray | None = None
    rates: np.ndarray | None = None
    slack: float = 0.0
    rounds: int = 0
    pairs_constrained: int = 0
    obstacle_pairs_constrained: int = 0
    check: "SeparationCheck | None" = None

    def __post_init__(self):
        self.times = np.asarray(self.times, float)
        self.positions = np.asarray(self.positions, float)
        self.velocities = np.asarray(self.velocities, float)
        self.planned = np.asarray(self.planned, bool)
        k = len(self.times)
        if k < 2 or np.any(np.diff(self.times) <= 0.0):
            raise ValueError(f"Plan.times must hold at least 2 increasing knot times, got {self.times!r}")
        n = len(self.planned)
        for name in ("positions", "velocities"):
            arr = getattr(self, name)
            if arr.shape != (k, n, 3):
                raise ValueError(f"Plan.{name} must have shape (K, N, 3) = ({k}, {n}, 3), got {arr.shape}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"Plan.interpolation must be one of {', '.join(INTERPOLATIONS)}, "
                             f"got {self.interpolation!r}")

    @property
    def count(self) -> int:
        return len(self.planned)

    @property
    def t_start(self) -> float:
        return float(self.times[0])

    @property
    def t_end(self) -> float:
        return float(self.times[-1])

    @property
    def ok(self) -> bool:
        """A usable plan: no error and finite rows for every planned UAV."""
        if self.error is not None:
            return False
        rows = self.positions[:, self.planned]
        return bool(np.all(np.isfinite(rows)) and np.all(np.isfinite(self.velocities[:, self.planned])))

    def covers(self, t: float) -> bool:
        return self.t_start - 1e-9 <= t <= self.t_end + 1e-9

    def _locate(self, t: float):
        k = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2))
        h = self.times[k + 1] - self.times[k]
        tau = float(np.clip((t - self.times[k]) / h, 0.0, 1.0))
        return k, h, tau

    def position_at(self, t: float) -> np.ndarray:
        """Positions (N, 3) at time ``t`` (clamped to the plan's time span)."""
        k, h, tau = self._locate(t)
        p0, p1 = self.positions[k], self.positions[k + 1]
        if self.interpolation == "linear":
            return (1.0 - tau) * p0 + tau * p1
        v0, v1 = self.velocities[k], self.velocities[k + 1]
        h00, h10, h01, h11 = _hermite_basis(tau)
        return h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1

    def velocity_at(self, t: float) -> np.ndarray:
        """Velocities (N, 3) at time ``t``: the Hermite tangent, or the knot velocities blended linearly."""
        k, h, tau = self._locate(t)
        v0, v1 = self.velocities[k], self.velocities[k + 1]
        if self.interpolation == "linear":
            return (1.0 - tau) * v0 + tau * v1
        p0, p1 = self.positions[k], self.positions[k + 1]
        d00, d10, d01, d11 = _hermite_basis_derivative(tau)
        return (d00 * p0 + d01 * p1) / h + d10 * v0 + d11 * v1

    def dense_positions(self, substeps: int) -> tuple[np.ndarray, np.ndarray]:
        """Times (M,) and positions (M, N, 3) of the interpolated plan, ``substeps`` pieces per interval.

        For a linear plan the extra points lie on its segments (the pair check is exact either
        way; the sampled obstacle check needs them).
        """
        if substeps <= 1:
            return self.times.copy(), self.positions.copy()
        tau = np.arange(substeps) / substeps
        hk = np.diff(self.times)
        p0, p1 = self.positions[:-1], self.positions[1:]
        if self.interpolation == "linear":
            pts = (1.0 - tau)[None, :, None, None] * p0[:, None] + tau[None, :, None, None] * p1[:, None]
        else:
            h00, h10, h01, h11 = _hermite_basis(tau)
            v0 = self.velocities[:-1] * hk[:, None, None]
            v1 = self.velocities[1:] * hk[:, None, None]
            pts = (h00[None, :, None, None] * p0[:, None] + h10[None, :, None, None] * v0[:, None]
                   + h01[None, :, None, None] * p1[:, None] + h11[None, :, None, None] * v1[:, None])
        k, n = len(self.times), self.count
        pts = np.concatenate((pts.reshape((k - 1) * substeps, n, 3), self.positions[-1:]), axis=0)
        ts = np.concatenate(((self.times[:-1, None] + hk[:, None] * tau[None, :]).ravel(), self.times[-1:]))
        return ts, pts


def _hermite_basis(tau):
    tau = np.asarray(tau, float)
    t2, t3 = tau * tau, tau * tau * tau
    return 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + tau, -2 * t3 + 3 * t2, t3 - t2


def _hermite_basis_derivative(tau):
    tau = np.asarray(tau, float)
    t2 = tau * tau
    return 6 * t2 - 6 * tau, 3 * t2 - 4 * tau + 1, -6 * t2 + 6 * tau, 3 * t2 - 2 * tau


def failed_plan(t: float, count: int, status: str, error: str, planned=None) -> Plan:
    """A plan that carries only its failure (NaN trajectory, ``error`` set)."""
    nan = np.full((2, count, 3), np.nan)
    planned = np.zeros(count, bool) if planned is None else np.asarray(planned, bool)
    return Plan(times=np.array([t, t + 1.0]), positions=nan, velocities=nan.copy(), planned=planned,
                status=status, error=error)


# ------------------------------------------------------------------------------------------
# the independent checks
@dataclass
class SeparationCheck:
    """Result of :func:`verify_plan_separation`.

    ``min_separation_m`` follows the metric of docs/design.md ("Metrics"): the smallest horizontal
    distance between two planned UAVs while their vertical distance is below h_pr (inf when
    never); ``min_scaled_m`` is
    the smallest spheroidal distance ``sqrt(dx^2 + dy^2 + (dh r_pr / h_pr)^2)``. ``pairs`` (P, 2)
    lists every planned pair (UAV indices) with its ``pair_min_separation_m`` (P,);
    ``violating_pairs`` (V, 2) are those in LoS somewhere on the plan (horizontal < r_pr while
    vertical < h_pr), and ``violation_times`` (V,) the start of the first piece where each does.
    """

    min_separation_m: float
    min_scaled_m: float
    pairs: np.ndarray
    pair_min_separation_m: np.ndarray
    violating_pairs: np.ndarray
    violation_times: np.ndarray

    @property
    def ok(self) -> bool:
        return len(self.violating_pairs) == 0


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


def verify_plan_separation(plan: Plan, protection_radius: float, protection_height: float,
                           substeps: int = 8) -> SeparationCheck:
    """Check that a plan keeps every planned pair out of the protection zone, between knots too.

    Independent of any solver: the plan's own interpolation (:meth:`Plan.dense_positions`) is cut
    into ``substeps`` straight pieces per knot interval and every pair's relative motion on each
    piece is judged exactly by :func:`fieldctl.separation.segment_approach`, the function that
    judges the flown runs (closest approach inside the vertical window of the cylinder, LoS while
    some part of the piece is inside it). A pair whose straight segments cross between two
    samples that are themselves far apart is therefore caught. For a
    ``"linear"`` plan the pieces lie on the plan itself, so the check is exact; for a ``"hermite"``
    plan the chord of a piece of length L on a curve of curvature kappa departs from the curve by
    at most about kappa L^2 / 8 (a few centimetres at the default ``substeps``).

    Parameters
    ----------
    plan : Plan
    protection_radius, protection_height : float
        r_pr and h_pr of the protection zone (Fig. 9): LoS is horizontal < r_pr and vertical < h_pr.
    substeps : int
        Straight pieces per knot interval for a Hermite plan (>= 1).

    Returns
    -------
    SeparationCheck
    """
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    idx = np.flatnonzero(plan.planned)
    pairs = idx[pair_indices(len(idx))] if len(idx) > 1 else np.zeros((0, 2), int)
    if len(pairs) == 0:
        empty = np.zeros((0, 2), int)
        return SeparationCheck(math.inf, math.inf, empty, np.zeros(0), empty, np.zeros(0))
    ts, pts = plan.dense_positions(substeps)
    rel = pts[:, pairs[:, 1]] - pts[:, pairs[:, 0]]                    # (M + 1, P, 3)
    pieces, n_pairs = rel.shape[0] - 1, rel.shape[1]
    step = segment_approach(rel[:-1].reshape(-1, 3), rel[1:].reshape(-1, 3), protection_radius, protection_height)
    horizontal = step.min_horizontal.reshape(pieces, n_pairs)
    scaled = step.min_scaled.reshape(pieces, n_pairs) * protection_radius
    pair_min = horizontal.min(axis=0)
    los = step.los_fraction.reshape(pieces, n_pairs) > 0.0
    bad = np.flatnonzero(los.any(axis=0))
    first = ts[:-1][np.argmax(los[:, bad], axis=0)] if len(bad) else np.zeros(0)
    return SeparationCheck(min_separation_m=float(pair_min.min()), min_scaled_m=float(scaled.min()),
                           pairs=pairs, pair_min_separation_m=pair_min, violating_pairs=pairs[bad],
                           violation_times=first)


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


# ------------------------------------------------------------------------------------------
# the planning envelope and the straight-line plan
@dataclass(frozen=True)
class PlanningLimits:
    """The envelope a planner plans in, derived from the vehicle (see :func:`planning_limits`).

    Attributes
    ----------
    v_lo, v_hi : float
        Planned speed band [m/s].
    lateral_accel : float
        Bound on the horizontal lateral acceleration ``V cos(gamma) chi'`` [m/s^2]; the turn-rate
        bound at speed V is ``lateral_accel / (V cos gamma)`` (eq. 1, chi' = g n sin(phi) / (V cos gamma)).
    excess_lo, excess_hi : float
        Bounds on the specific excess thrust ``(T - D) / m = V' + g sin(gamma)`` [m/s^2].
    normal_lo, normal_hi : float
        Bounds on ``V gamma'`` [m/s^2] (the vertical load-factor range).
    climb_rate, descent_rate : float
        Vertical-rate limits [m/s].
    h_lo, h_hi : float
        Planned altitude band [m].
    """

    v_lo: float
    v_hi: float
    lateral_accel: float
    excess_lo: float
    excess_hi: float
    normal_lo: float
    normal_hi: float
    climb_rate: float
    descent_rate: float
    h_lo: float
    h_hi: float

    def turn_rate(self, speed, gamma=0.0):
        """Planned turn-rate bound [rad/s] at ``speed`` and flight-path angle ``gamma``."""
        return self.lateral_accel / (np.maximum(speed, 1e-3) * np.cos(gamma))


def planning_limits(vehicle: FixedWing, envelope_fraction: float = 0.75, speed_margin: float = 1.0) -> PlanningLimits:
    """The planning envelope: :meth:`FixedWing.rate_bounds` over the speed band, made conservative.

    ``rate_bounds`` gives, per state, a box of virtual controls that the vehicle can always fly.
    It is evaluated on a grid of speeds over the planned band and flight-path angles over the
    climb/descent range, and the tightest value of each bound over the grid is kept, as the
    invariant quantities ``V cos(gamma) chi'`` (lateral acceleration), ``V gamma'`` and
    ``V' + g sin(gamma)`` (specific excess thrust), so that the box holds wherever the plan flies.
    Every bound is then scaled by ``envelope_fraction`` (the tracker flies the plan plus a
    feedback term, which needs headroom). The speed band is narrowed by ``speed_margin`` at both
    ends and the altitude band by the autopilot's ``altitude_margin``.
    """
    if not isinstance(vehicle, FixedWing):
        raise ValueError("the centralized planners plan for the fixed-wing vehicle, "
                         f"got {getattr(vehicle, 'name', vehicle)!r}")
    env = vehicle.envelope
    v_lo, v_hi = env.v_min + speed_margin, env.v_max - speed_margin
    if v_lo >= v_hi:
        raise ValueError(f"speed_margin {speed_margin} leaves no speed band inside [{env.v_min}, {env.v_max}]")
    f = envelope_fraction
    speeds = np.linspace(v_lo, v_hi, 7)
    gam_max = math.asin(min(1.0, max(env.climb_rate_max, env.descent_rate_max) / v_lo))
    gammas = np.linspace(-gam_max, gam_max, 5)
    vv, gg = np.meshgrid(speeds, gammas)
    state = np.zeros((vv.size, 6))
    state[:, V], state[:, GAMMA] = vv.ravel(), gg.ravel()
    lower, upper = vehicle.rate_bounds(state)
    v, cg, sg = state[:, V], np.cos(state[:, GAMMA]), np.sin(state[:, GAMMA])
    lateral = float(np.min(upper[:, 1] * v * cg))
    excess_hi = float(np.min(upper[:, 0] + G0 * sg))
    excess_lo = float(np.max(lower[:, 0] + G0 * sg))
    normal_hi = float(np.min(upper[:, 2] * v))
    normal_lo = float(np.max(lower[:, 2] * v))
    margin = AutopilotGains().altitude_margin
    return PlanningLimits(v_lo=v_lo, v_hi=v_hi, lateral_accel=f * lateral, excess_lo=f * excess_lo,
                          excess_hi=f * excess_hi, normal_lo=f * normal_lo, normal_hi=f * normal_hi,
                          climb_rate=f * env.climb_rate_max, descent_rate=f * env.descent_rate_max,
                          h_lo=env.h_min + margin, h_hi=env.h_max - margin)


def straight_line_plan(t0: float, state: np.ndarray, destinations: np.ndarray, destination_radius: np.ndarray,
                       arrived: np.ndarray, speed, limits: PlanningLimits, step: float, knots: int,
                       planned: np.ndarray | None = None, substeps: int = 4) -> Plan:
    """The go-to-goal plan from the current state: the straight-line warm start and reference.

    Each UAV flies the command of :func:`fieldctl.guidance.goal_velocity` (straight at its
    destination at ``speed``, a scalar or one per UAV (N,); round the loiter circle once it has
    arrived, the arrival latched as the rollout enters the zone), turned into heading, speed and
    climb rate and flown under the planning envelope: heading rate
    ``clip(wrap(chi_goal - chi) / 1 s, +-turn bound)``, speed ``V' + g sin(gamma)`` within the
    excess-thrust bounds with a 2 s time constant, climb rate within the vertical-rate limits
    (gamma' within ``V gamma'`` bounds). Integrated by explicit Euler with ``substeps`` per knot
    interval. Far from conflicts it is what ``none`` flies, so deviating from it is the cost of
    resolution (Raghunathan et al. 2004 warm-start from such a straight-line plan;
    docs/references.md, "NLP").
    """
    n = len(state)
    planned = np.ones(n, bool) if planned is None else np.asarray(planned, bool)
    s = state.copy()
    arr = np.asarray(arrived, bool).copy()
    dt = step / substeps
    times = t0 + step * np.arange(knots)
    states = np.empty((knots, n, 6))
    rates = np.empty((knots, n, 3))

    def rates_of(st, arr_):
        vd = goal_velocity(st[:, :3], destinations, arr_, speed)
        _, _, chi_goal = polar_from_velocity(vd, st[:, CHI])
        vs = np.maximum(st[:, V], 1e-3)
        sg = np.sin(st[:, GAMMA])
        turn = limits.turn_rate(vs, st[:, GAMMA])
        chi_dot = np.clip(wrap_angle(chi_goal - st[:, CHI]) / 1.0, -turn, turn)
        excess = np.clip((speed - vs) / 2.0 + G0 * sg, limits.excess_lo, limits.excess_hi)
        v_dot = excess - G0 * sg
        hdot = np.clip(vd[:, 2], -limits.descent_rate, limits.climb_rate)
        gam_goal = np.arcsin(np.clip(hdot / vs, -1.0, 1.0))
        gam_dot = np.clip((gam_goal - st[:, GAMMA]) / 1.0, limits.normal_lo / vs, limits.normal_hi / vs)
        return np.stack((v_dot, chi_dot, gam_dot), axis=1)

    for k in range(knots):
        states[k] = s
        rates[k] = rates_of(s, arr)
        if k == knots - 1:
            break
        for _ in range(substeps):
            u = rates_of(s, arr)
            vel = velocity_vectors(s)
            s = s.copy()
            s[:, :3] += dt * vel
            s[:, V] = np.clip(s[:, V] + dt * u[:, 0], 1e-3, None)
            s[:, CHI] = s[:, CHI] + dt * u[:, 1]  # continuous, not wrapped: collocation needs it
            s[:, GAMMA] = s[:, GAMMA] + dt * u[:, 2]
            arr = arr | (np.linalg.norm(s[:, :3] - destinations, axis=1) <= destination_radius)
    positions = states[:, :, :3].copy()
    velocities = velocity_vectors(states.reshape(-1, 6)).reshape(knots, n, 3)
    positions[:, ~planned] = np.nan
    velocities[:, ~planned] = np.nan
    return Plan(times=times, positions=positions, velocities=velocities, planned=planned, interpolation="hermite",
                status="straight-line", states=states, rates=rates)


def ramp_bound(initial: np.ndarray, limit: float, rate: float, times: np.ndarray, upper: bool) -> np.ndarray:
    """Per-UAV bound over knots (n, K): ``limit``, relaxed for a UAV that starts beyond it.

    A measured state slightly outside the planned band (which is narrower than the vehicle's)
    would make the first knots infeasible; for such a UAV the bound starts just beyond the
    measured value and moves to ``limit`` at ``rate`` per second.
    """
    initial = np.asarray(initial, float)
    excess = (initial - limit) if upper else (limit - initial)
    relax = np.maximum(0.0, excess[:, None] + 1e-3 - rate * np.asarray(times)[None, :])
    relax[excess <= 0.0] = 0.0
    return limit + relax if upper else limit - relax


def plan_envelope_report(plan: Plan, vehicle: FixedWing) -> dict:
    """Envelope figures of a plan at its knots, from its velocities alone (solver-independent).

    Speed ``|v_k|``; heading rate and flight-path rate by central differences of the knot
    velocities' heading and flight-path angle; compared with the vehicle's own
    :meth:`~FixedWing.rate_bounds` at the knot state. Returns the smallest and largest speed, the
    largest ratio ``|chi'| / chi'_max(V, gamma)`` (<= 1 inside the turn bound), the largest
    vertical rate and the largest ``|gamma'|``.
    """
    vel = plan.velocities[:, plan.planned]
    k, n = vel.shape[:2]
    speed, gam, chi = polar_from_velocity(vel.reshape(-1, 3))
    speed, gam, chi = speed.reshape(k, n), gam.reshape(k, n), np.unwrap(chi.reshape(k, n), axis=0)
    chi_rate = np.gradient(chi, plan.times, axis=0)
    gam_rate = np.gradient(gam, plan.times, axis=0)
    st = np.zeros((k * n, 6))
    st[:, V], st[:, GAMMA] = speed.ravel(), gam.ravel()
    _, upper = vehicle.rate_bounds(st)
    ratio = np.abs(chi_rate).ravel() / upper[:, 1]
    return {"speed_min": float(speed.min()), "speed_max": float(speed.max()),
            "turn_ratio_max": float(ratio.max()), "climb_rate_max": float(vel[..., 2].max()),
            "descent_rate_max": float(-vel[..., 2].min()), "gamma_rate_max": float(np.abs(gam_rate).max())}


# ------------------------------------------------------------------------------------------
# options
@dataclass(frozen=True)
class PlannerOptions:
    """Options shared by the centralized planners (``scenario.methods["nlp" | "milp"]``).

    Attributes
    ----------
    horizon : float
        Planning horizon [s].
    step : float
        Knot interval of the plan [s].
    replan_period : float
        The plan is recomputed from the measured state every ``replan_period`` seconds of
        simulated time (receding horizon); must not exceed ``horizon - step``.
    separation_margin : float
        The planner keeps pairs ``r_pr (1 + separation_margin)`` apart horizontally (see each
        planner for the exact keep-out shape); the margin covers the tracking error.
    obstacle_margin : float
        Clearance [m] kept from every obstacle's boundary.
    envelope_fraction : float
        Fraction of the vehicle's rate bounds (turn, thrust, load factor, vertical rate) that the
        plan may use; the rest is the tracker's authority.
    speed_margin : float
        The planned speed band is ``[v_min + speed_margin, v_max - speed_margin]`` [m/s].
    position_gain : float
        Tracker feedback gain k_p on the position error [1/s].
    lead_time : float
        The tracker's feed-forward reads the plan velocity this far ahead [s], to cover the
        autopilot's lag. The defaults (0.8 1/s, 0.6 s) were tuned on a 90-degree turn flown at 75 %
        of the turn bound: the largest tracking error fell from 5.3 m (0.4 1/s, no lead) to 0.4 m.
    pair_buffer : float
        Pairs (and UAV-obstacle pairs) whose straight-line plans stay farther apart than the
        keep-out plus this buffer [m] are left out of the optimisation (constraint generation
        puts them back if the plan brings them close).
    max_rounds : int
        Maximum solves per plan of the constraint-generation loop.
    verify_substeps : int
        Straight pieces per knot interval in :func:`verify_plan_separation`.
    """

    horizon: float = 12.0
    step: float = 0.5
    replan_period: float = 3.0
    separation_margin: float = 1.0
    obstacle_margin: float = 6.0
    envelope_fraction: float = 0.75
    speed_margin: float = 1.0
    position_gain: float = 0.8
    lead_time: float = 0.6
    pair_buffer: float = 10.0
    max_rounds: int = 3
    verify_substeps: int = 8

    # name -> (low, high, low_open, integer); None: unbounded on that side
    BOUNDS: ClassVar[dict] = {
        "horizon": (0.0, 600.0, True, False), "step": (0.0, 10.0, True, False),
        "replan_period": (0.0, 600.0, True, False), "separation_margin": (0.0, 10.0, False, False),
        "obstacle_margin": (0.0, None, False, False), "envelope_fraction": (0.0, 1.0, True, False),
        "speed_margin": (0.0, None, False, False), "position_gain": (0.0, 10.0, False, False),
        "lead_time": (0.0, 10.0, False, False), "pair_buffer": (0.0, None, False, False),
        "max_rounds": (1, 20, False, True), "verify_substeps": (1, 1000, False, True),
    }
    CHOICES: ClassVar[dict] = {}

    def __post_init__(self):
        if self.horizon < 2 * self.step:
            raise ValueError(f"horizon ({self.horizon} s) must cover at least two knot intervals of step "
                             f"({self.step} s)")
        if self.replan_period > self.horizon - self.step + 1e-9:
            raise ValueError(f"replan_period ({self.replan_period} s) must not exceed horizon - step "
                             f"({self.horizon - self.step} s): the plan must still cover the next re-plan")

    @property
    def knots(self) -> int:
        return int(round(self.horizon / self.step)) + 1


def options_from_table(cls, table, method: str):
    """Validate an option table and build ``cls`` (a :class:`PlannerOptions` subclass).

    Raises ValueError naming the offending key, what was given and what is allowed.
    """
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise ValueError(f"methods.{method}: must be a table of options, got {type(table).__name__} {table!r}")
    allowed = [f.name for f in fields(cls)]
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ValueError(f"methods.{method}.{unknown[0]}: unknown option; allowed options: {', '.join(allowed)}")
    values = {}
    for key, value in table.items():
        where = f"methods.{method}.{key}"
        if key in cls.CHOICES:
            if value not in cls.CHOICES[key]:
                raise ValueError(f"{where}: must be one of {', '.join(map(str, cls.CHOICES[key]))}, got {value!r}")
            values[key] = value
            continue
        lo, hi, lo_open, integer = cls.BOUNDS[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{where}: must be a finite number, got {value!r}")
        if integer and not float(value).is_integer():
            raise ValueError(f"{where}: must be a whole number, got {value!r}")
        below = lo is not None and (value < lo or (lo_open and value == lo))
        above = hi is not None and value > hi
        if below or above:
            low = "" if lo is None else (f"> {lo}" if lo_open else f">= {lo}")
            high = "" if hi is None else f"<= {hi}"
            rng = " and ".join(x for x in (low, high) if x)
            raise ValueError(f"{where}: must be {rng}, got {value!r}")
        values[key] = int(value) if integer else float(value)
    try:
        return cls(**values)
    except ValueError as exc:
        raise ValueError(f"methods.{method}: {exc}") from None


# ------------------------------------------------------------------------------------------
# the receding-horizon planner skeleton
class CentralizedPlanner(abc.ABC):
    """Receding-horizon planning with constraint generation; subclasses implement :meth:`solve`.

    Per plan: the straight-line plan (:func:`straight_line_plan`) from the measured state; the
    pairs whose straight-line plans come within the keep-out cylinder enlarged by
    ``pair_buffer`` and the (UAV, obstacle) pairs within ``obstacle_margin + pair_buffer`` become
    constrained; :meth:`solve` optimises; if the result brings an unconstrained pair inside
    ``r_pr (1 + separation_margin)`` horizontally while less than h_pr apart vertically, or an
    unconstrained UAV within ``obstacle_margin`` of an obstacle, those are added and the problem
    is solved again (at most ``max_rounds`` solves; if a re-solve fails, the previous round's plan
    is kept and its status says so). Every usable plan is finally checked by
    :func:`verify_plan_separation` on the true protection zone, and becomes :attr:`previous`
    (the MILP's guide and linearisation point).

    The plan's ``solve_time_s`` is the wall time of the whole call (straight-line plan, model
    builds, every solve, the checks): the planner's compute cost per re-plan.
    """

    name = "planner"
    options_class = PlannerOptions

    def __init__(self, options: PlannerOptions):
        self.options = options
        self.scenario = None

    def reset(self, scenario) -> None:
        o = self.options
        self.scenario = scenario
        self.vehicle = make_vehicle(scenario)
        self.limits = planning_limits(self.vehicle, o.envelope_fraction, o.speed_margin)
        self.destinations, self.destination_radius = scenario.destinations()
        # each UAV's cruise speed (N,), inside the planned band (narrower by speed_margin)
        self.speed = np.clip(scenario.cruise_speeds(), self.limits.v_lo, self.limits.v_hi)
        self.r_pr = scenario.protection_radius
        self.h_pr = scenario.protection_height
        self.keep_radius = self.r_pr * (1.0 + o.separation_margin)
        self.keep_height = self.keep_height_for(self.r_pr, self.h_pr, self.keep_radius)
        self.previous: Plan | None = None

    @staticmethod
    def keep_height_for(r_pr: float, h_pr: float, keep_radius: float) -> float:
        """Vertical half-axis of the keep-out ellipsoid whose horizontal half-axis is ``keep_radius``.

        A pair outside the ellipsoid ``rho^2 / r_k^2 + dh^2 / h_k^2 >= 1`` is either farther than
        ``r_c`` apart horizontally or farther than ``h_c`` vertically, where the rim of the cylinder
        (r_c, h_c) lies on the ellipsoid: ``h_k = h_c / sqrt(1 - (r_c / r_k)^2)``. The cylinder is
        the protection zone grown by half the separation margin on both axes,
        ``r_c = (r_pr + r_k) / 2`` and ``h_c = h_pr r_c / r_pr``, so the margin is kept in the
        vertical direction as well. With no margin, ``h_k = 30 h_pr`` (a near-cylinder).
        """
        r_c = 0.5 * (r_pr + keep_radius)
        ratio = r_c / keep_radius
        if ratio >= 0.999:
            return 30.0 * h_pr
        return (h_pr * r_c / r_pr) / math.sqrt(1.0 - ratio * ratio)

    def plan(self, t: float, state: np.ndarray, active: np.ndarray, arrived: np.ndarray) -> Plan:
        o = self.options
        start = time.perf_counter()
        ref = straight_line_plan(t, state, self.destinations, self.destination_radius, arrived, self.speed,
                                 self.limits, o.step, o.knots, planned=active)
        pairs = close_pairs(ref, self.keep_radius + o.pair_buffer, self.keep_height + o.pair_buffer)
        obstacles = self.scenario.obstacles
        obs_pairs = set()
        if obstacles:
            oc = verify_plan_obstacles(ref, obstacles, o.obstacle_margin + o.pair_buffer, 4)
            obs_pairs = {(int(i), int(j)) for i, j in oc.close}
        plan = None
        added, added_obs = set(), set()
        solver_time = 0.0
        rounds = 0
        while rounds < o.max_rounds:
            rounds += 1
            attempt = self.solve(t, state, active, ref, sorted(pairs), sorted(obs_pairs))
            solver_time += attempt.solver_time_s
            if not attempt.ok:
                if plan is not None:
                    # keep the previous round's plan: usable, though it left some pairs unconstrained
                    plan.status += f"; re-solve {rounds} with the added constraints failed: {attempt.status}"
                    pairs -= added
                    obs_pairs -= added_obs
                else:
                    plan = attempt
                break
            plan = attempt
            extra = close_pairs(plan, self.keep_radius, self.h_pr) - pairs
            extra_obs = set()
            if obstacles:
                oc = verify_plan_obstacles(plan, obstacles, o.obstacle_margin, 4)
                extra_obs = {(int(i), int(j)) for i, j in oc.close} - obs_pairs
            if not extra and not extra_obs:
                break
            if rounds == o.max_rounds:
                plan.status += f"; constraint generation stopped after {rounds} solves with " \
                               f"{len(extra)} pairs and {len(extra_obs)} obstacle pairs still unconstrained"
                break
            added, added_obs = extra, extra_obs
            pairs |= extra
            obs_pairs |= extra_obs
        plan.rounds = rounds
        plan.pairs_constrained = len(pairs)
        plan.obstacle_pairs_constrained = len(obs_pairs)
        plan.solver_time_s = solver_time
        if plan.ok:
            plan.check = verify_plan_separation(plan, self.r_pr, self.h_pr, o.verify_substeps)
            self.previous = plan
        plan.solve_time_s = time.perf_counter() - start
        return plan

    @abc.abstractmethod
    def solve(self, t, state, active, reference: Plan, pairs, obstacle_pairs) -> Plan:
        """One optimisation with the given constrained pairs and (UAV, obstacle) pairs."""

    @staticmethod
    def _failed(t, active, status, error, solver_time) -> Plan:
        """The plan of a solve that produced nothing usable: its status, error and solver time."""
        plan = failed_plan(t, len(active), status, error, planned=active)
        plan.solver_time_s = solver_time
        return plan


def solve_opti(opti):
    """Solve a configured ``casadi.Opti`` and read back what it ended with, without raising.

    Returns ``(solver_time_s, status, value, violation)``: ``value`` is ``opti.debug.value``
    (the last iterate or incumbent) and ``violation`` the largest constraint violation of that
    iterate (NaN when the solver left none to read). A failed solve is a result to report, so
    CasADi's RuntimeError is absorbed here and the caller decides from status and violation.
    """
    tic = time.perf_counter()
    try:
        opti.solve()
    except RuntimeError:
        pass
    solver_time = time.perf_counter() - tic
    status = str(opti.debug.stats().get("return_status", "unknown"))
    value = opti.debug.value
    try:
        g = np.atleast_1d(np.asarray(value(opti.g), float)).ravel()
        lbg = np.atleast_1d(np.asarray(value(opti.lbg), float)).ravel()
        ubg = np.atleast_1d(np.asarray(value(opti.ubg), float)).ravel()
        violation = float(np.max(np.maximum(np.maximum(lbg - g, g - ubg), 0.0))) if len(g) else 0.0
    except RuntimeError:
        violation = math.nan
    return solver_time, status, value, violation


def planner_method(scenario, name: str, planner) -> "PlanTracker":
    """The controller of a centralized method: ``planner`` flown by a :class:`PlanTracker`."""
    if scenario.vehicle != "fixed-wing":
        raise ValueError(f"{name} plans for the fixed-wing vehicle; scenario {scenario.name!r} flies the "
                         f"{scenario.vehicle!r} vehicle")
    return PlanTracker(planner, name)


# ------------------------------------------------------------------------------------------
# the tracking controller
class PlanTracker:
    """The controller that flies a centralized planner's plans (simulator controller protocol).

    What a planner it flies assumes it knows: a perfect global picture. At each re-plan it plans
    from every UAV's own state estimate gathered instantly, without loss, latency or range limit
    (``view.global_state``, which the simulator fills because this class declares
    ``centralized = True``), and from the whole scenario (every destination and obstacle, the
    manned aircraft's tracks). The link faults (drops, latency, comm range) do not reach it;
    sensor noise does, through the estimates.

    Every ``replan_period`` seconds of simulated time (and at the first step) it asks the planner
    for a plan from the measured state of every active UAV. Between re-plans it commands, for each
    UAV the plan covers,

        v_des = v_plan(t + lead_time) + position_gain (p_plan(t) - p),

    which the simulator's autopilot turns into virtual controls inside the envelope. Where no
    usable plan covers ``t`` (before the first successful plan, or once the last one has run
    out) it commands :func:`fieldctl.guidance.goal_velocity` at each UAV's planned cruise speed
    (:meth:`Scenario.cruise_speeds` clipped into the planned speed band). A failed
    re-plan (solver error, infeasible, time limit without an incumbent, exception) never raises:
    its status and error are recorded and the UAVs keep flying the last good plan while it lasts,
    then the goal command; :attr:`fallbacks` counts these.

    Recorded per plan (lists, in order): :attr:`plan_times`, :attr:`solve_times` (wall time per
    plan, build and every solve included), :attr:`solver_times`, :attr:`statuses`,
    :attr:`errors`, :attr:`gaps`, :attr:`objectives`, :attr:`plan_min_separation`,
    :attr:`plan_violations` (pairs in LoS by :func:`verify_plan_separation`), :attr:`slacks`,
    :attr:`rounds`; latest: :attr:`status`, :attr:`error`, :attr:`plan`.

    What it knows: it is centralized (:attr:`centralized`), so the simulator hands it
    ``view.global_state``, every UAV's own state estimate gathered instantly, without loss,
    latency or range limit (the true states unless sensor noise is injected). The planner plans
    from that perfect communication picture; the faults that act on the links (drops, latency,
    comm range) do not reach it. The tracking law reads row i of ``view.state`` for UAV i.
    """

    centralized = True
    """Declares the global picture: the simulator fills ``view.global_state`` for this controller."""

    def __init__(self, planner: CentralizedPlanner, name: str):
        self.planner = planner
        self.options = planner.options
        self.name = name
        self.scenario = None
        self._clear()

    def _clear(self):
        self.plan: Plan | None = None
        self.plans: list[Plan] = []
        self.plan_times: list[float] = []
        self.solve_times: list[float] = []
        self.solver_times: list[float] = []
        self.statuses: list[str] = []
        self.errors: list[str | None] = []
        self.gaps: list[float] = []
        self.objectives: list[float] = []
        self.plan_min_separation: list[float] = []
        self.plan_violations: list[int] = []
        self.slacks: list[float] = []
        self.rounds: list[int] = []
        self.status: str = "no plan yet"
        self.error: str | None = None
        self.fallbacks = 0
        self._next_replan = -math.inf

    def reset(self, scenario, rng) -> None:
        """Forget every plan and record; set the planner up for ``scenario``."""
        self.scenario = scenario
        self._clear()
        self.planner.reset(scenario)
        self.speed = self.planner.speed
        self.destinations = self.planner.destinations

    def _replan(self, view) -> None:
        world = getattr(view, "global_state", None)
        if world is None:
            raise RuntimeError(f"{self.name}: a centralized planner needs view.global_state (the simulator fills it "
                               "for a controller with centralized = True)")
        n = len(world)
        try:
            plan = self.planner.plan(view.t, world, np.asarray(view.active, bool), np.asarray(view.arrived, bool))
        except Exception as exc:  # solver trouble is a result, never a crash
            plan = failed_plan(view.t, n, "exception", f"{type(exc).__name__}: {exc}")
        self.plans.append(plan)
        self.plan_times.append(float(view.t))
        self.solve_times.append(float(plan.solve_time_s))
        self.solver_times.append(float(plan.solver_time_s))
        self.statuses.append(plan.status)
        self.errors.append(plan.error)
        self.gaps.append(float(plan.gap))
        self.objectives.append(float(plan.objective))
        self.slacks.append(float(plan.slack))
        self.rounds.append(int(plan.rounds))
        if plan.ok and plan.check is not None:
            self.plan_min_separation.append(plan.check.min_separation_m)
            self.plan_violations.append(len(plan.check.violating_pairs))
        else:
            self.plan_min_separation.append(math.nan)
            self.plan_violations.append(0)
        self.status = plan.status
        self.error = plan.error
        if plan.ok:
            self.plan = plan
        else:
            self.fallbacks += 1

    def command(self, view) -> np.ndarray:
        o = self.options
        t = float(view.t)
        if t >= self._next_replan - 1e-9:
            self._replan(view)
            self._next_replan = t + o.replan_period
        pos = view.state[:, :3]
        v_goal = goal_velocity(pos, view.destinations, view.arrived, self.speed)
        plan = self.plan
        if plan is None or not plan.covers(t):
            return v_goal
        lead = min(t + o.lead_time, plan.t_end)
        v_cmd = plan.velocity_at(lead) + o.position_gain * (plan.position_at(t) - pos)
        use = plan.planned & np.all(np.isfinite(v_cmd), axis=1)
        return np.where(use[:, None], v_cmd, v_goal)

    def summary(self) -> dict:
        """Flat planner figures for the run record (solve times; docs/design.md, "Metrics")."""
        st = np.array(self.solve_times, float)
        gaps = np.array(self.gaps, float)
        seps = np.array(self.plan_min_separation, float)
        failures = sum(e is not None for e in self.errors)
        last_error = next((e for e in reversed(self.errors) if e is not None), None)
        return {
            "planner_plans": len(st),
            "planner_failures": failures,
            "planner_fallbacks": self.fallbacks,
            "planner_solve_time_s_total": float(st.sum()) if len(st) else 0.0,
            "planner_solve_time_s_mean": float(st.mean()) if len(st) else math.nan,
            "planner_solve_time_s_p50": float(np.median(st)) if len(st) else math.nan,
            "planner_solve_time_s_max": float(st.max()) if len(st) else math.nan,
            "planner_gap_max": float(np.nanmax(gaps)) if np.any(np.isfinite(gaps)) else math.nan,
            "planner_slack_max": float(max(self.slacks)) if self.slacks else 0.0,
            "planner_plan_min_separation_m": float(np.nanmin(seps)) if np.any(np.isfinite(seps)) else math.nan,
            "planner_plans_with_los": int(sum(v > 0 for v in self.plan_violations)),
            "planner_status_last": self.status,
            "planner_error_last": last_error,
        }


__all__ = [
    "Plan", "SeparationCheck", "ObstacleCheck", "PlanningLimits", "PlannerOptions", "CentralizedPlanner",
    "PlanTracker", "verify_plan_separation", "verify_plan_obstacles", "segment_closest_approach",
    "close_pairs", "pair_indices", "straight_line_plan", "planning_limits", "plan_envelope_report",
    "options_from_table", "failed_plan", "obstacle_disc", "ramp_bound",
]
