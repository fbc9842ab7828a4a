"""The safety filter's figures (the ``filter_*`` keys), from its per-step reports."""

from __future__ import annotations

import numpy as np

from fieldctl.simulator import BARRIER_FAMILIES
from fieldctl.stream import SpilledSample

from ._common import _step_mask
from .keys import NAN


# --------------------------------------------------------------------------------------------
# safety filter
#
# The filter_* keys, each summed over the UAV-steps taking part (0 without a filter), from the
# per-step FilterStepReport (safety_filter.filter's docstring defines the flags):
#   filter_interventions    UAV-steps whose command the filter changed;
#   filter_infeasible       real infeasibility: no command met every row within the slack
#                           tolerance (the exact re-solve needed slack too, or a row was capped at
#                           what the rate box can reach, or could not be acted on), or no QP answer
#                           could be flown (fallback); solver inaccuracy is not counted here;
#   filter_inaccurate       UAV-steps whose command missed a row by more than the tolerance only
#                           through the solver's inaccuracy (e.g. OSQP "solved inaccurate"): an
#                           exact re-solve of the same QP met every row;
#   filter_fallbacks        UAV-steps that flew the fallback manoeuvre;
#   filter_barrier_relaxed  possible barrier violations: UAV-steps where a separation, obstacle
#                           or geofence row was relaxed beyond tolerance (whatever the cause), or
#                           the fallback was flown;
#   filter_outside_safe_set UAV-steps that started outside the certified safe set: no backup
#                           manoeuvre certified every static solid in range (safety_filter/filter.py,
#                           "Obstacles"); what follows such a step is not covered by the certificate;
#   filter_certified_relaxed UAV-steps where a certified row (a static solid's) was missed by more
#                           than the slack tolerance: 0 whenever every step starts inside the safe set
#                           and nothing else competes for the slack at obstacle_priority;
#   filter_rows_dropped     sensed neighbours left out by the filter's row cap
#                           (max_neighbour_rows), summed over UAV-steps;
#   filter_one_way_rows     separation rows to a cooperative neighbour that had no row back that
#                           step (one-way link or its row dropped): the UAV took responsibility 1;
#   filter_slack_max        the largest slack (deficit) used, m/s^2;
#   filter_solve_us_p50/p99 the per-UAV QP solve time percentiles, NaN without a filter;
#   filter_active_share_<family>   share of the flying UAV-steps (every simulation step) with a
#                           row of the barrier family active at the command flown (tight within
#                           the filter's ACTIVE_TOL, or missed by more than SLACK_TOL);
#                           families: fieldctl.simulator.BARRIER_FAMILIES (separation,
#                           obstacle, geofence, each envelope row); NaN without a filter or from
#                           a filter that does not report its families;
#   filter_relaxed_share_<family>  share of the flying UAV-steps with a row of the family relaxed
#                           (missed by more than SLACK_TOL, capped or uncontrollable); NaN alike;
#   filter_change_mean/p99  mean and 99th percentile over the flying UAV-steps of the filter's
#                           change |u - u_ref| of the virtual controls (Euclidean norm of
#                           (V', chi', gamma'), mixed m/s^2 and rad/s); NaN without a filter.
def _filter_array(log, key: str) -> np.ndarray:
    """One filter report over (step, UAV), the entries of UAVs not taking part removed (flat)."""
    n = len(log.active)
    arr = np.asarray(log.filter_reports.get(key, np.zeros((0, n))))
    if arr.ndim == 2 and arr.shape[1] == n:
        return arr[_step_mask(log, len(arr))]
    return arr.ravel()


def _summary(log) -> dict | None:
    """The filter's running figures of a streamed run (``log.filter_summary``, from
    :class:`fieldctl.stream.FilterTally`, kept instead of the per-step reports), else None: the
    figures below are then computed from it, to the same values."""
    summary = getattr(log, "filter_summary", None)
    return summary if isinstance(summary, dict) and not log.filter_reports else None


def filter_count(log, key: str) -> int:
    """Sum over (step, UAV) of a boolean filter report (``intervened``, ``infeasible``,
    ``fallback``); 0 without a filter."""
    summary = _summary(log)
    if summary is not None:
        return int(summary["counts"].get(key, 0))
    return int(np.count_nonzero(_filter_array(log, key)))


def filter_sum(log, key: str) -> int:
    """Sum over (step, UAV) of an integer filter report (``rows_dropped``, ``one_way_rows``); 0
    without a filter or from a filter that does not report it."""
    summary = _summary(log)
    if summary is not None:
        return int(summary["sums"].get(key) or 0)
    s = _filter_array(log, key)
    if s.dtype == object:      # a report that carried no array
        return 0
    return int(np.sum(s, dtype=np.int64))


def filter_slack_max(log) -> float:
    """Largest slack the filter used at any step; 0 without a filter."""
    summary = _summary(log)
    if summary is not None:
        return 0.0 if summary["slack_max"] is None else float(summary["slack_max"])
    s = _filter_array(log, "slack").astype(float)
    s = s[np.isfinite(s)]
    return float(s.max()) if s.size else 0.0


def filter_solve_us(log, q: float) -> float:
    """Percentile ``q`` of the filter's per-UAV QP solve time [us]; NaN without a filter.

    Entries of 0 are UAVs that solved no QP that step (non-cooperative ones, lost ones) and are
    left out, so the percentiles describe real solves.
    """
    summary = _summary(log)
    if summary is not None:
        s = summary["solve_time_s"]
        if isinstance(s, SpilledSample):  # kept on disk: its exact percentile
            return float(s.percentile(q) * 1e6) if s.finite else NAN
        s = np.asarray(s, float)
    else:
        s = _filter_array(log, "solve_time_s").astype(float)
        s = s[np.isfinite(s) & (s > 0.0)]
    return float(np.percentile(s, q) * 1e6) if s.size else NAN


def filter_change(log) -> np.ndarray | None:
    """The filter's change ``|u - u_ref|`` over the flying UAV-steps (flat; every simulation step),
    or None without a filter (no ``change`` record)."""
    summary = _summary(log)
    if summary is not None:
        ch = summary["change"]
        return ch.values() if isinstance(ch, SpilledSample) else np.asarray(ch, float)
    if "change" not in log.filter_reports:
        return None
    return _filter_array(log, "change").astype(float)


def filter_activity(log) -> dict[str, float]:
    """``filter_active_share_<family>``, ``filter_relaxed_share_<family>`` (families of
    :data:`fieldctl.simulator.BARRIER_FAMILIES`) and ``filter_change_mean`` / ``_p99`` (see
    the section comment); NaN where the log has no such record."""
    out = {f"filter_{part}_share_{fam}": NAN for fam in BARRIER_FAMILIES for part in ("active", "relaxed")}
    summary = _summary(log)
    spilled = None if summary is None else summary["change"]
    if isinstance(spilled, SpilledSample):  # kept on disk: its exact percentile, its mean up to rounding
        out["filter_change_mean"] = spilled.mean() if spilled.finite else NAN
        out["filter_change_p99"] = spilled.percentile(99) if spilled.finite else NAN
    else:
        ch = filter_change(log)
        ch = None if ch is None else ch[np.isfinite(ch)]
        out["filter_change_mean"] = float(ch.mean()) if ch is not None and ch.size else NAN
        out["filter_change_p99"] = float(np.percentile(ch, 99)) if ch is not None and ch.size else NAN
    names = tuple(log.extra.get("filter_families", ())) if isinstance(log.extra, dict) else ()
    n = len(log.active)
    summary = _summary(log)
    if summary is not None:
        rows = summary["family_rows"]
        if names and rows:
            for part, key in (("active", "active"), ("relaxed", "relaxed_family")):
                counts = np.asarray(summary[key])
                for f, fam in enumerate(names):
                    if fam in BARRIER_FAMILIES and f < len(counts):
                        out[f"filter_{part}_share_{fam}"] = float(counts[f] / rows)
        return out
    for part, key in (("active", "active"), ("relaxed", "relaxed_family")):
        arr = log.filter_reports.get(key)
        if arr is None or not names:
            continue
        arr = np.asarray(arr, bool)
        if arr.ndim != 3 or arr.shape[1] != n or arr.shape[2] != len(names):
            continue
        flat = arr[_step_mask(log, len(arr))]      # (flying UAV-steps, F)
        if not len(flat):
            continue
        share = flat.mean(axis=0)
        for f, fam in enumerate(names):
            if fam in BARRIER_FAMILIES:
                out[f"filter_{part}_share_{fam}"] = float(share[f])
    return out
