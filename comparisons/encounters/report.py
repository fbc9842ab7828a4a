"""The study's statistics and outputs: intervals, the summary, the table, its Markdown and figure.

The Wilson and Katz intervals, the per-method summary of a per-encounter table
(:func:`summarize`) and of the sampler's rejected draws (:func:`rejection_summary`), the rows of
``encounters.csv`` (:func:`encounter_table`), ``summary.md`` (:func:`summary_markdown`) and the
closest-approach histograms (:func:`histogram_figure`).
"""

from __future__ import annotations

import math
import statistics

import numpy as np

from fieldctl.scenario import Scenario

from ..runner import REFERENCE_METHOD
from .flights import METHOD_KEYS, _error_metrics
from .sampling import GEOMETRY, REJECTION_REASONS, EncounterModel


# --------------------------------------------------------------------------------------------
# statistics
def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: must be in (0, 1), got {confidence!r}")
    return statistics.NormalDist().inv_cdf(0.5 + 0.5 * confidence)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (Wilson, JASA 22, 1927).

    ``(p + z^2/2n +- z sqrt(p (1 - p)/n + z^2/4n^2)) / (1 + z^2/n)`` with ``p = successes / n``;
    (NaN, NaN) for ``n == 0``.
    """
    if n <= 0:
        return math.nan, math.nan
    if not 0 <= successes <= n:
        raise ValueError(f"successes: must be in [0, n = {n}], got {successes!r}")
    z = _z(confidence)
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # the bounds at 0 and n are exactly 0 and 1; the formula leaves a rounding residue there
    return (0.0 if successes == 0 else max(0.0, centre - half)), (1.0 if successes == n else min(1.0, centre + half))


def katz_interval(x1: int, n1: int, x0: int, n0: int, confidence: float = 0.95) -> tuple[float, float, float]:
    """Risk ratio ``(x1/n1) / (x0/n0)`` and its Katz log interval (Katz et al., Biometrics 34, 1978).

    ``exp(ln RR +- z sqrt(1/x1 - 1/n1 + 1/x0 - 1/n0))``. With a zero count the interval uses the
    Haldane-Anscombe correction (0.5 added to each count and 1 to each n); the point estimate is
    not corrected (0 when ``x1 == 0``). NaN when the reference has no event (``x0 == 0``) or a
    sample is empty.
    """
    if n1 <= 0 or n0 <= 0 or x0 == 0:
        return math.nan, math.nan, math.nan
    rr = (x1 / n1) / (x0 / n0)
    a, b, c, d = (x1, n1, x0, n0) if x1 > 0 else (x1 + 0.5, n1 + 1.0, x0 + 0.5, n0 + 1.0)
    se = math.sqrt(1.0 / a - 1.0 / b + 1.0 / c - 1.0 / d)
    z = _z(confidence)
    centre = math.log((a / b) / (c / d))
    return rr, math.exp(centre - z * se), math.exp(centre + z * se)


def _quantiles(values: np.ndarray, qs=(1, 5, 50)) -> dict:
    if len(values) == 0:
        return {f"p{q}": math.nan for q in qs}
    return {f"p{q}": float(np.percentile(values, q, method="inverted_cdf")) for q in qs}


def summarize(table: list, methods: list, confidence: float = 0.95) -> dict:
    """Per-method statistics of a per-encounter ``table`` (rows as :func:`encounter_table` builds).

    Each row needs ``kind``, ``resolvable`` and per method ``<m>.los``, ``<m>.error``,
    ``<m>.min_separation_m``, ``<m>.min_scaled_separation``, ``<m>.arrived_fraction``,
    ``<m>.envelope_violations``, ``<m>.wall_time_s``. ``methods`` must include ``none`` for the
    risk ratio. Returns ``{"methods": {m: {...}}, "unresolvable": ..., ...}`` (see the module
    docstring for the statistics).
    """
    res = np.array([bool(r["resolvable"]) for r in table], bool)
    kind = np.array([r["kind"] for r in table])
    valid = {m: np.array([r[f"{m}.error"] is None and r[f"{m}.los"] in (True, False) for r in table], bool)
             for m in methods}
    los = {m: np.array([bool(r[f"{m}.los"]) if v else False for r, v in zip(table, valid[m])], bool)
           for m in methods}
    out = {}
    ref = REFERENCE_METHOD
    for m in methods:
        ok = valid[m]
        n = int(ok.sum())
        x = int(los[m][ok].sum())
        lo, hi = wilson_interval(x, n, confidence)
        row = {"n": n, "errors": int((~ok).sum()), "los": x, "p_los": x / n if n else math.nan,
               "p_los_ci95": [lo, hi]}
        if ref in valid:
            both = ok & valid[ref]
            x1, x0, nb = int(los[m][both].sum()), int(los[ref][both].sum()), int(both.sum())
            if m == ref:
                rr, rlo, rhi = (1.0, 1.0, 1.0) if x0 > 0 else (math.nan,) * 3
            else:
                rr, rlo, rhi = katz_interval(x1, nb, x0, nb, confidence)
            row.update({"risk_ratio": rr, "risk_ratio_ci95": [rlo, rhi], "risk_ratio_n": nb,
                        "risk_ratio_los": x1, "risk_ratio_los_none": x0})
        okr = ok & res
        nr, xr = int(okr.sum()), int(los[m][okr].sum())
        rlo, rhi = wilson_interval(xr, nr, confidence)
        row.update({"n_resolvable": nr, "unresolvable": n - nr, "los_resolvable": xr,
                    "p_los_resolvable": xr / nr if nr else math.nan, "p_los_resolvable_ci95": [rlo, rhi],
                    "los_unresolvable": int(los[m][ok & ~res].sum())})
        for k in ("pair", "multi"):
            sel = ok & (kind == k)
            row[f"p_los_{k}"] = float(los[m][sel].mean()) if sel.any() else math.nan
            row[f"n_{k}"] = int(sel.sum())
        sep = np.array([r[f"{m}.min_separation_m"] for r, v in zip(table, ok) if v], float)
        scaled = np.array([r[f"{m}.min_scaled_separation"] for r, v in zip(table, ok) if v], float)
        row["closest_approach_m"] = _quantiles(np.where(np.isfinite(sep), sep, np.inf))
        row["closest_approach_m"]["n_co_altitude"] = int(np.isfinite(sep).sum())
        row["closest_approach_scaled"] = _quantiles(np.where(np.isfinite(scaled), scaled, np.inf))
        arr = np.array([r[f"{m}.arrived_fraction"] for r, v in zip(table, ok) if v], float)
        row["arrived_mean"] = float(np.nanmean(arr)) if np.isfinite(arr).any() else math.nan
        row["envelope_violation_encounters"] = int(sum(1 for r, v in zip(table, ok)
                                                       if v and (r[f"{m}.envelope_violations"] or 0) > 0))
        wall = np.array([r[f"{m}.wall_time_s"] for r in table], float)
        row["compute_s"] = float(np.nansum(wall))
        out[m] = row
    return {"methods": out, "n": len(table), "pairs": int((kind == "pair").sum()),
            "multi": int((kind == "multi").sum()), "unresolvable": int((~res).sum()),
            "unresolvable_from_start": int(sum(1 for r in table if not r["resolvable_from_start"])),
            "geometry_errors": int(sum(1 for r in table if r.get("geometry_error")))}


def rejection_summary(encs: list, model: EncounterModel, template: Scenario) -> dict:
    """The draws the sampler rejected for ``encs`` (``summary.json``'s ``rejected_draws``).

    ``total`` rejected draws, ``by_reason`` (each draw under the first reason of
    :data:`REJECTION_REASONS` it fails), ``encounters_redrawn`` (encounters whose first draw was
    rejected), ``draws`` (all draws made), the margins ``zone_margin_m`` (horizontal, vertical)
    and ``sensing_range_m`` the rule used (:func:`start_rejection`).
    """
    by = {r: int(sum(e.rejected.get(r, 0) for e in encs)) for r in REJECTION_REASONS}
    total = sum(by.values())
    f = model.start_margin_factor
    return {"total": total, "by_reason": by, "encounters_redrawn": int(sum(1 for e in encs if e.rejected)),
            "draws": len(encs) + total,
            "zone_margin_m": [f * template.protection_radius, f * template.protection_height],
            "sensing_range_m": template.field_params.sensing_range}


# --------------------------------------------------------------------------------------------
# outputs
def encounter_table(encs: list, records: dict, methods: list, seed: int) -> list:
    """Rows of ``encounters.csv`` from the stored ``records`` (keyed like the store)."""
    rows = []
    for enc in encs:
        g = records[(enc.name, enc.digest, GEOMETRY, seed)].metrics
        row = {"encounter": enc.index, "kind": enc.kind, "uav_count": enc.count, "t_cpa_s": enc.t_cpa,
               "t_max_s": enc.t_max, "crossing_angle_deg": enc.crossing_angle_deg,
               "horizontal_miss_m": enc.horizontal_miss, "vertical_miss_m": enc.vertical_miss,
               "vertical_rate_max_abs": g["vertical_rate_max_abs"], "calibration_shift_m": g["calibration_shift_m"],
               "resolvable": bool(g["resolvable"]), "escape": g["escape"],
               "resolvable_from_start": bool(g["resolvable_from_start"]), "escape_from_start": g["escape_from_start"],
               "geometry_error": g.get("error"), "rejected_draws": sum(enc.rejected.values()),
               "digest": enc.digest}
        for m in methods:
            rec = records.get((enc.name, enc.digest, m, seed))
            mm = rec.metrics if rec is not None else _error_metrics("not run")
            for k in METHOD_KEYS:
                row[f"{m}.{k}"] = mm.get(k, math.nan)
        rows.append(row)
    return rows


def _fmt(x, digits=4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "inf" if isinstance(x, float) and x == math.inf else "n/a"
    return f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def summary_markdown(summary: dict) -> str:
    """``summary.md``: the study's table and its definitions."""
    lines = [f"# Encounter study: {summary['n']} encounters, seed {summary['seed']}", "",
             f"{summary['pairs']} pairwise and {summary['multi']} multi-UAV encounters. "
             f"Not resolvable by any manoeuvre of the tested family, checked in continuous time "
             f"(escapes starting at first sensing): **{summary['unresolvable']}**; "
             f"with the family flown from t = 0: {summary['unresolvable_from_start']}. "
             f"Geometry errors: {summary['geometry_errors']}.", ""]
    rej = summary.get("rejected_draws")
    if rej:
        by = rej["by_reason"]
        zh, zv = rej["zone_margin_m"]
        lines += [f"Rejected draws (redrawn, same seed -> same encounters): {rej['total']} of {rej['draws']} "
                  f"({rej['encounters_redrawn']} encounters redrawn): {by.get('start_in_zone_margin', 0)} started "
                  f"with a pair inside the protection zone or within {zh:g} m horizontally and {zv:g} m vertically "
                  f"of it; {by.get('start_within_sensing_range', 0)} had a time to CPA shorter than the time from "
                  f"first sensing (a pair within the {rej['sensing_range_m']:g} m sensing range at t = 0). "
                  "Each draw counts under the first reason it fails; a redraw keeps the kind (pair or multi).", ""]
    lines += [
             "| method | n | errors | LoS | P(LoS) [95 % Wilson] | risk ratio vs none [95 % Katz] | "
             "P(LoS) resolvable | LoS unresolvable | closest approach p1 / p5 / p50 [m] | scaled p1 / p5 / p50 | "
             "arrived | compute [s] |",
             "| --- | ---: | ---: | ---: | --- | --- | --- | ---: | --- | --- | ---: | ---: |"]
    for m, r in summary["methods"].items():
        ca, cs = r["closest_approach_m"], r["closest_approach_scaled"]
        rr_lo, rr_hi = r.get("risk_ratio_ci95", (math.nan, math.nan))
        lines.append(
            f"| {m} | {r['n']} | {r['errors']} | {r['los']} | {_fmt(r['p_los'])} "
            f"[{_fmt(r['p_los_ci95'][0])}, {_fmt(r['p_los_ci95'][1])}] | {_fmt(r.get('risk_ratio', math.nan), 3)} "
            f"[{_fmt(rr_lo, 3)}, {_fmt(rr_hi, 3)}] | "
            f"{_fmt(r['p_los_resolvable'])} ({r['los_resolvable']}/{r['n_resolvable']}) | {r['los_unresolvable']} | "
            f"{_fmt(ca['p1'], 2)} / {_fmt(ca['p5'], 2)} / {_fmt(ca['p50'], 2)} | "
            f"{_fmt(cs['p1'], 2)} / {_fmt(cs['p5'], 2)} / {_fmt(cs['p50'], 2)} | {_fmt(r['arrived_mean'], 3)} | "
            f"{_fmt(r['compute_s'], 1)} |")
    zone = summary["scenario"]
    lines += ["", "Definitions: LoS = horizontal distance < r_pr and vertical < h_pr at any time, judged in "
              "continuous time inside every simulation step, the same function for none and every method "
              f"(r_pr = {zone['protection_radius']} m, h_pr = {zone['protection_height']} m). "
              "Risk ratio = P(LoS | method) / P(LoS | none) on the encounters both flew without error. "
              "Closest approach: smallest horizontal distance while vertically within h_pr (inf: never), "
              "scaled: smallest spheroidal distance / r_pr, both in continuous time. Resolvable: some manoeuvre "
              "of the tested family (turns of 0, +-45, +-90 deg and/or climbs or descents of 2 h_pr from first "
              "sensing, on the vehicle model) keeps every pair out of LoS, checked in continuous time "
              "(comparisons/encounters/escapes.py); the others are not resolvable by any manoeuvre of that family, "
              "which does not prove that no escape exists. "
              f"Wall time of this call: {summary['wall_time_s']:.1f} s.", ""]
    return "\n".join(lines)


def histogram_figure(table: list, methods: list, r_pr: float):
    """Histograms of the closest approach per method (Agg figure; no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    top = 8.0
    for m in methods:
        sep = np.array([r[f"{m}.min_separation_m"] for r in table if r[f"{m}.error"] is None], float)
        sc = np.array([r[f"{m}.min_scaled_separation"] for r in table if r[f"{m}.error"] is None], float)
        sep, sc = sep[np.isfinite(sep)], sc[np.isfinite(sc)]
        axes[0].hist(np.minimum(sep, top * r_pr), bins=np.linspace(0.0, top * r_pr, 49), histtype="step",
                     label=f"{m} ({len(sep)})")
        axes[1].hist(np.minimum(sc, top), bins=np.linspace(0.0, top, 49), histtype="step", label=m)
    axes[0].axvline(r_pr, color="k", ls="--", lw=0.8)
    axes[1].axvline(1.0, color="k", ls="--", lw=0.8)
    axes[0].set_xlabel(f"closest approach, horizontal while |dh| < h_pr [m] (last bin: >= {top * r_pr:g})")
    axes[1].set_xlabel(f"closest approach, spheroidal / r_pr (last bin: >= {top:g})")
    for ax in axes:
        ax.set_ylabel("encounters")
        ax.legend(fontsize=8)
    axes[0].set_title(f"{len(table)} encounters (co-altitude ones counted in the legend)")
    return fig
