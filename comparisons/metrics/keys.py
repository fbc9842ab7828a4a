"""The metric keys of :func:`comparisons.metrics.compute_metrics`, the limits they cover and the
metrics' constants (look-ahead, detection interval, sample caps)."""

from __future__ import annotations

from fieldctl.simulator import BARRIER_FAMILIES
from fieldctl.vehicle import SATURATION_LIMITS

CONFLICT_LOOKAHEAD_S = 10.0
"""Look-ahead of the conflict metric [s]: the linear projection is checked this far ahead.

At the 14-16 m/s cruise of the built-in scenarios that is 140-160 m, some 50 protection radii;
BlueSky's 300 s for airliners with 5 NM zones is the same order of zone radii per look-ahead.
"""

CONFLICT_INTERVAL_S = 1.0
"""Conflict detection runs every this much simulated time (BlueSky's ``dtasas`` default, 1 s)."""

MAX_SWARM_SAMPLES = 200
"""At most this many evenly spaced samples of the steady phase feed the swarm metrics."""

ENVELOPE_LIMITS = ("V", "climb_rate", "descent_rate", "h")
"""The flown envelope limits checked on the logged states, in the order of the
``envelope_<limit>_<count|time_s|excess>`` keys."""

# SATURATION_LIMITS (bank, load factor, thrust, roll rate: the order of the
# ``envelope_<limit>_saturated_count`` / ``_saturated_time_s`` / ``_demand_excess`` keys) and
# ENVELOPE_TOLERANCE (relative, of ``max(1, |limit|)``: rounding is neither a violation nor a
# saturation) come from fieldctl.vehicle, where the simulator's saturation count uses them.

MARGIN_LIMITS = ("v_min", "v_max", "climb", "descent", "alt_floor", "alt_ceiling",
                 "bank", "load_factor", "thrust", "roll_rate", "separation", "obstacle", "manned")
"""The limits whose margins :func:`margins` reports, in the order of the ``margin_<limit>_*`` keys."""

MARGIN_PARTS = ("min", "min_norm", "time_near_s")
"""The figures of each margin: ``margin_<limit>_min`` (tightest margin, in the limit's units),
``_min_norm`` (the same over the limit's range) and ``_time_near_s`` (UAV- or pair-seconds within
:data:`MARGIN_NEAR_FRACTION` of the range of the limit, or beyond it)."""

MARGIN_SERIES_REACH = 3.0
"""How far [r_pr] :func:`margin_series` looks for a UAV's nearest co-altitude neighbour."""

MARGIN_UNITS = {"v_min": "m/s", "v_max": "m/s", "climb": "m/s", "descent": "m/s", "alt_floor": "m",
                "alt_ceiling": "m", "bank": "rad", "load_factor": "g", "thrust": "N", "roll_rate": "rad/s",
                "separation": "m", "obstacle": "m", "manned": "m"}
"""Units of ``margin_<limit>_min`` (``_min_norm`` is dimensionless, ``_time_near_s`` in seconds)."""

PLANNER_SUMMARY_DEFAULTS: dict = {
    "planner_failures": 0, "planner_fallbacks": 0, "planner_gap_max": float("nan"),
    "planner_slack_max": float("nan"), "planner_plan_min_separation_m": float("nan"),
    "planner_plans_with_los": 0, "planner_error_last": None,
}
"""Figures a centralized planner reports through its controller's ``summary()`` (copied into
``log.extra["planner_summary"]`` by the runner), with the values a method without a planner
gets: no failure, no fallback, no gap, slack or plan check, no error. ``planner_plan_min_separation_m``
and ``planner_plans_with_los`` come from the planner's separation check of its plans between
the discretization points, independent of the solver."""

STRING_KEYS = ("error", "planner_error_last")
"""Metric keys whose values are text (or None), not numbers."""

METRIC_KEYS: tuple[str, ...] = (
    "steps", "sim_time_s", "error",
    "min_separation_m", "min_scaled_separation", "los_pairs", "los_time_s", "separation_interp_bound_m",
    "conflicts", "conflict_episodes", "ipr", "dep", "dep_episodes",
    "intrusion_severity_max", "intrusion_severity_mean",
    "arrived_fraction", "time_to_destination_s", "min_obstacle_clearance_m", "min_manned_clearance_m",
    "path_efficiency", "extra_distance_pct", "work_J", "control_effort", "filter_change_effort",
    "envelope_violations",
    *[f"envelope_{lim}_{part}" for lim in ENVELOPE_LIMITS for part in ("count", "time_s", "excess")],
    "envelope_saturations",
    *[f"envelope_{lim}_{part}" for lim in SATURATION_LIMITS
      for part in ("saturated_count", "saturated_time_s", "demand_excess")],
    "envelope_autopilot_saturations",
    *[f"margin_{lim}_{part}" for lim in MARGIN_LIMITS for part in MARGIN_PARTS],
    "filter_interventions", "filter_infeasible", "filter_inaccurate", "filter_fallbacks",
    "filter_barrier_relaxed", "filter_rows_dropped", "filter_one_way_rows", "filter_slack_max",
    "filter_outside_safe_set", "filter_certified_relaxed",
    "filter_solve_us_p50", "filter_solve_us_p99",
    *[f"filter_{part}_share_{fam}" for fam in BARRIER_FAMILIES for part in ("active", "relaxed")],
    "filter_change_mean", "filter_change_p99",
    "swarm_order", "swarm_union", "formation_shape_error",
    "compute_us_per_uav_step_p50", "compute_us_per_uav_step_p99", "wall_time_s",
    "planner_solve_s", "planner_solve_max_s", "planner_solves",
    *PLANNER_SUMMARY_DEFAULTS,
)
"""Every key :func:`compute_metrics` returns, in column order."""

TIMING_KEYS: tuple[str, ...] = (
    "wall_time_s", "compute_us_per_uav_step_p50", "compute_us_per_uav_step_p99",
    "filter_solve_us_p50", "filter_solve_us_p99", "planner_solve_s", "planner_solve_max_s",
)
"""Keys measured with the wall clock: they differ between repeated runs; every other key is
a deterministic function of the scenario, the method and the seed."""

NAN = float("nan")
