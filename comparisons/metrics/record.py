"""The metrics row of a run: the compute-time figures, :func:`compute_metrics` (every key of
:data:`comparisons.metrics.METRIC_KEYS`), the row of a run without a log and its JSON form."""

from __future__ import annotations

import math

import numpy as np

from fieldctl.vehicle import SATURATION_LIMITS

from ._common import _step_mask, scan_pairs
from .envelope import envelope_saturations, envelope_violations
from .filters import filter_activity, filter_count, filter_slack_max, filter_solve_us, filter_sum
from .keys import (CONFLICT_LOOKAHEAD_S, ENVELOPE_LIMITS, MARGIN_LIMITS, MARGIN_PARTS, METRIC_KEYS, NAN,
                   PLANNER_SUMMARY_DEFAULTS, STRING_KEYS)
from .margins import margins
from .paths import (arrived_fraction, control_effort, extra_distance_pct, filter_change_effort, min_manned_clearance,
                    min_obstacle_clearance, path_efficiency, time_to_destination, work)
from .separation import (dep, intrusion_severity_max, intrusion_severity_mean, ipr, los_pairs, los_time,
                         min_scaled_separation, min_separation, scan_conflicts)
from .swarm import formation_shape_error, steady_samples, swarm_order, swarm_union


# --------------------------------------------------------------------------------------------
# compute time
def compute_us_per_uav_step(log, q: float) -> float:
    """Percentile ``q`` over steps of (controller + filter wall time) / UAVs flying [us]."""
    ctrl = np.asarray(log.controller_time_s, float)
    filt = np.asarray(log.filter_time_s, float)
    if len(ctrl) == 0:
        return NAN
    per_step = ctrl + (filt if len(filt) == len(ctrl) else 0.0)
    n = np.maximum(_step_mask(log, len(ctrl)).sum(axis=1), 1)
    return float(np.percentile(per_step / n, q) * 1e6)


def planner_solve_times(log) -> np.ndarray | None:
    """The planner's solve times [s], which the runner copies into ``log.extra``; None if none."""
    st = log.extra.get("planner_solve_times_s") if isinstance(log.extra, dict) else None
    return None if st is None else np.asarray(st, float).ravel()


# --------------------------------------------------------------------------------------------
def compute_metrics(log, reference=None, lookahead_s: float = CONFLICT_LOOKAHEAD_S) -> dict:
    """All metrics of one run, flat keys in the order of :data:`METRIC_KEYS`.

    Parameters
    ----------
    log : RunLog
    reference : RunLog or mapping, optional
        The ``none`` run on the same scenario and seed (or its metrics, a mapping with
        ``conflicts`` and ``conflict_episodes`` entries), for DEP (on unique pairs) and
        ``dep_episodes`` (on episodes). Without it both are NaN.
    lookahead_s : float
        Look-ahead of the conflict metric.

    Returns
    -------
    dict
        Integers for counts, floats (NaN when undefined, see the module docstring) otherwise,
        and ``error`` (the simulator's error text or None). Filter figures without a filter:
        interventions, infeasible, fallbacks and slack 0, solve times NaN. Planner figures
        without a planner: solve times NaN and 0 solves.
    """
    scan = scan_pairs(log)
    n_los = los_pairs(log, scan)
    cscan = scan_conflicts(log, lookahead_s, scan=scan)
    n_conf, n_ep = int(len(cscan.keys)), cscan.episodes
    if reference is None:
        ref_conf = ref_ep = None
    elif isinstance(reference, dict):
        ref_conf, ref_ep = reference.get("conflicts"), reference.get("conflict_episodes")
    else:
        ref_scan = scan_conflicts(reference, lookahead_s)
        ref_conf, ref_ep = int(len(ref_scan.keys)), ref_scan.episodes
    env = envelope_violations(log)
    samples = steady_samples(log)
    st = planner_solve_times(log)
    m = {
        "steps": int(log.steps),
        "sim_time_s": float(log.t[-1]) if len(log.t) else 0.0,
        "error": log.error,
        "min_separation_m": min_separation(log, scan),
        "min_scaled_separation": min_scaled_separation(log, scan),
        "los_pairs": n_los,
        "los_time_s": los_time(log, scan),
        "separation_interp_bound_m": float(getattr(log, "separation_interp_bound_m", NAN)),
        "conflicts": n_conf,
        "conflict_episodes": n_ep,
        "ipr": ipr(n_conf, n_los),
        "dep": dep(n_conf, ref_conf),
        "dep_episodes": dep(n_ep, ref_ep),
        "intrusion_severity_max": intrusion_severity_max(log, scan),
        "intrusion_severity_mean": intrusion_severity_mean(log, scan),
        "arrived_fraction": arrived_fraction(log),
        "time_to_destination_s": time_to_destination(log),
        "min_obstacle_clearance_m": min_obstacle_clearance(log),
        "min_manned_clearance_m": min_manned_clearance(log),
        "path_efficiency": path_efficiency(log),
        "extra_distance_pct": extra_distance_pct(log),
        "work_J": work(log),
        "control_effort": control_effort(log),
        "filter_change_effort": filter_change_effort(log),
        "envelope_violations": env["total"],
    }
    for lim in ENVELOPE_LIMITS:
        for part in ("count", "time_s", "excess"):
            m[f"envelope_{lim}_{part}"] = env[f"{lim}_{part}"]
    sat = envelope_saturations(log)
    m["envelope_saturations"] = sat["total"]
    for lim in SATURATION_LIMITS:
        for part in ("saturated_count", "saturated_time_s", "demand_excess"):
            m[f"envelope_{lim}_{part}"] = sat[f"{lim}_{part}"]
    m["envelope_autopilot_saturations"] = sat["autopilot_total"]
    mar = margins(log, scan)
    for lim in MARGIN_LIMITS:
        for part in MARGIN_PARTS:
            m[f"margin_{lim}_{part}"] = mar[f"{lim}_{part}"]
    m.update({
        "filter_interventions": filter_count(log, "intervened"),
        "filter_infeasible": filter_count(log, "infeasible"),
        "filter_inaccurate": filter_count(log, "inaccurate"),
        "filter_fallbacks": filter_count(log, "fallback"),
        "filter_barrier_relaxed": filter_count(log, "barrier_relaxed"),
        "filter_outside_safe_set": filter_count(log, "outside_safe_set"),
        "filter_certified_relaxed": filter_count(log, "certified_relaxed"),
        "filter_rows_dropped": filter_sum(log, "rows_dropped"),
        "filter_one_way_rows": filter_sum(log, "one_way_rows"),
        "filter_slack_max": filter_slack_max(log),
        "filter_solve_us_p50": filter_solve_us(log, 50),
        "filter_solve_us_p99": filter_solve_us(log, 99),
        **filter_activity(log),
        "swarm_order": swarm_order(log, samples),
        "swarm_union": swarm_union(log, samples),
        "formation_shape_error": formation_shape_error(log, samples),
        "compute_us_per_uav_step_p50": compute_us_per_uav_step(log, 50),
        "compute_us_per_uav_step_p99": compute_us_per_uav_step(log, 99),
        "wall_time_s": float(log.wall_time_s),
        "planner_solve_s": float(st.sum()) if st is not None and st.size else NAN,
        "planner_solve_max_s": float(st.max()) if st is not None and st.size else NAN,
        "planner_solves": int(st.size) if st is not None else 0,
    })
    summary = log.extra.get("planner_summary") if isinstance(log.extra, dict) else None
    for k, default in PLANNER_SUMMARY_DEFAULTS.items():
        v = summary.get(k, default) if isinstance(summary, dict) else default
        m[k] = v if k in STRING_KEYS else (default if v is None else v)
    return {k: m[k] for k in METRIC_KEYS}


def empty_metrics(error: str, **known) -> dict:
    """The metrics row of a run that produced no log (an exception, a timeout).

    Every key is NaN, counts included (nothing was measured, so not even a zero is claimed);
    ``error`` is set and any ``known`` values (e.g. the wall time spent) are filled in.
    """
    m = {k: (None if k in STRING_KEYS else NAN) for k in METRIC_KEYS}
    m["error"] = error
    m.update(known)
    return m


def to_jsonable(metrics: dict) -> dict:
    """A copy for JSON: NaN and infinities become None (``null``), numpy scalars Python ones."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, (np.integer,)):
            v = int(v)
        elif isinstance(v, (np.floating, float)):
            v = float(v) if math.isfinite(v) else None
        elif isinstance(v, np.bool_):
            v = bool(v)
        out[k] = v
    return out


def from_jsonable(doc: dict) -> dict:
    """Inverse of :func:`to_jsonable` for the metric keys: ``null`` numbers become NaN."""
    out = dict(doc)
    for k, v in doc.items():
        if v is None and k not in STRING_KEYS:
            out[k] = NAN
    return out
