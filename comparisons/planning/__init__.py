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
* :class:`PlannerOptions`: the shared options of ``scenario.methods["nlp"]`` / ``["milp"]``
  (read by :func:`fieldctl.scenario.options.options_from_table`, like every method's);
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

import numpy as np

from fieldctl.guidance import goal_velocity
from fieldctl.separation import segment_approach
from fieldctl.simulator import make_vehicle

# The package's modules, each importing only those before it: plan (the Plan, its interpolation,
# the SeparationCheck record), checks (pair approach, close pairs, obstacles), envelope (the
# planning envelope, the straight-line plan), options (PlannerOptions, option tables); this module
# holds the separation check, the receding-horizon planner and the tracking controller, and
# re-exports the public names.
from .checks import (ObstacleCheck, close_pairs, obstacle_disc, pair_indices, segment_closest_approach,
                     verify_plan_obstacles)
from .envelope import PlanningLimits, plan_envelope_report, planning_limits, ramp_bound, straight_line_plan
from .options import PlannerOptions
from .plan import INTERPOLATIONS as INTERPOLATIONS
from .plan import Plan, SeparationCheck, failed_plan


# ------------------------------------------------------------------------------------------
# the independent separation check (here, not in .checks: it reads segment_approach from this
# module at call time, where a test replaces it)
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
    "failed_plan", "obstacle_disc", "ramp_bound",
]
