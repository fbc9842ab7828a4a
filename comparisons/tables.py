"""Comparison tables and plots of a sweep directory (``results.csv`` + ``sweep.json``).

:func:`write_tables` writes ``table.md`` and ``table.tex``: per scenario and method, the mean and
standard deviation over seeds of the main metrics, the success rate and the runtime as a shifted
geometric mean normalised by the best method, with the machine, the versions and the date beside
the table (qpbenchmark's conventions, docs/references.md, "Benchmark tables"); and three comparison
plots (minimum separation, time to destination, compute time per UAV and step) as PNG files,
drawn with matplotlib's Agg backend.

Conventions
-----------
* Mean and sample standard deviation (ddof = 1) over the runs of a (scenario, method) whose value
  is defined (NaN values, e.g. the time to destination of a run where not all arrived, are left
  out; the cell says how many runs it averages when that is fewer than all). A single value
  has no standard deviation.
* Success: the run finished without error, had no LoS pair judged in continuous time, every UAV
  arrived, no envelope limit was violated, no UAV entered an obstacle or a manned aircraft's
  zone and no barrier was relaxed (:data:`SUCCESS_REQUIRES`; :func:`failed_criteria` lists what
  a run fails, :func:`is_success` is its emptiness; ``fieldctl run`` prints the same verdict).
  The tables' headers say it.
* Runtime: the run's wall time ``wall_time_s``; a failed run counts at the sweep's time limit
  (``sweep.json``; without one, the longest run of the sweep). ``shgeom(v, s) = exp(mean(log(v +
  s))) - s`` with ``s = 10`` s over the seeds, divided by the best method's value on the same
  scenario (1.0 is best). The shift damps the weight of the relative spread between short runs;
  the compute time per UAV and step (p50) is beside it for the method's own cost without the
  simulation's.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .store import atomic_write_text, machine_info, read_csv, software_versions

SHIFT_S = 10.0
"""Shift of the shifted geometric mean of runtimes [s] (qpbenchmark)."""

MAIN_METRICS: tuple[tuple[str, str, str], ...] = (
    # key, markdown header, LaTeX header
    ("min_separation_m", "min sep [m]", r"min sep [m]"),
    ("los_pairs", "LoS pairs", r"LoS pairs"),
    ("filter_barrier_relaxed", "barriers relaxed", r"barr.\ relaxed"),
    ("conflicts", "conflicts", r"conflicts"),
    ("ipr", "IPR", r"IPR"),
    ("dep", "DEP", r"DEP"),
    ("dep_episodes", "DEP (episodes)", r"DEP$_\mathrm{ep}$"),
    ("arrived_fraction", "arrived", r"arrived"),
    ("time_to_destination_s", "time to dest [s]", r"$t_\mathrm{dest}$ [s]"),
    ("extra_distance_pct", "extra dist [%]", r"extra dist [\%]"),
    ("envelope_violations", "envelope viol.", r"env.\ viol."),
    ("min_obstacle_clearance_m", "obstacle clearance [m]", r"obst.\ clear. [m]"),
    ("filter_infeasible", "QP infeasible", r"QP infeas."),
    ("compute_us_per_uav_step_p50", "compute p50 [us/UAV/step]", r"compute p50 [$\mu$s]"),
)
"""The metrics the tables show, with their headers."""

PLOTS = (
    ("min_separation_m", "minimum separation [m]", "min_separation.png", False),
    ("time_to_destination_s", "time to destination [s]", "time_to_destination.png", False),
    ("compute_us_per_uav_step_p50", "compute time per UAV and step, p50 [us]", "compute_time.png", True),
)


def shifted_geometric_mean(values, shift: float = SHIFT_S) -> float:
    """``exp(mean(log(v + shift))) - shift`` (qpbenchmark); NaN for no values."""
    v = np.asarray(values, float)
    if v.size == 0:
        return float("nan")
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


SUCCESS_REQUIRES = ("no error, 0 LoS pairs (separation judged in continuous time, between samples too), "
                    "every UAV arrived, 0 envelope violations, no obstacle entered, no manned aircraft's zone "
                    "entered, 0 relaxed barriers (UAV-steps whose filter relaxed a separation or obstacle row "
                    "beyond tolerance or flew its fallback)")
"""What a successful run requires (:func:`failed_criteria`), as the tables' headers say it."""


def _value(row: dict, key: str, missing: float = float("nan")) -> float:
    x = row.get(key)
    if x is None or x == "":
        return missing
    x = float(x)
    return missing if math.isnan(x) and not math.isnan(missing) else x


def format_fraction(x: float) -> str:
    """A fraction short, never rounded up to 1 when below it (7 of 1000 missing is not "1.00")."""
    text = f"{x:.2f}"
    return text if x >= 1.0 or text != "1.00" else f"{math.floor(x * 1e6) / 1e6:g}"


def failed_criteria(row: dict) -> list[str]:
    """The success criteria a run (a ``results.csv`` row or a ``metrics.json``) fails, in the
    order of :data:`SUCCESS_REQUIRES`; empty: success.

    Each item names the criterion and its value: ``"run error"``, ``"LoS pairs 6"``,
    ``"arrived 0.88"``, ``"envelope violations 2"``, ``"obstacle entered 14.60 m deep"``,
    ``"manned zone entered 1.20 m deep"``, ``"barriers relaxed at 5 UAV-steps"``. A criterion
    whose value is undefined (NaN) fails as ``"<criterion> n/a"``, except after a run error (it
    is the error's doing) and the clearances (NaN: no obstacle, no manned aircraft).
    ``filter_barrier_relaxed`` missing or NaN counts as 0 (a method without a filter). The
    obstacle clearance covers every obstacle, manned zones included; a manned zone entered
    fails both.
    """
    failed = []
    error = row.get("error") not in (None, "")
    if error:
        failed.append("run error")
    checks = (("los_pairs", "LoS pairs", lambda v: v == 0, lambda v: f"{v:.0f}"),
              ("arrived_fraction", "arrived", lambda v: v == 1.0, format_fraction),
              ("envelope_violations", "envelope violations", lambda v: v == 0, lambda v: f"{v:.0f}"))
    for key, label, ok, fmt in checks:
        v = _value(row, key)
        if math.isnan(v):
            if not error:
                failed.append(f"{label} n/a")
        elif not ok(v):
            failed.append(f"{label} {fmt(v)}")
    for key, label in (("min_obstacle_clearance_m", "obstacle"), ("min_manned_clearance_m", "manned zone")):
        c = _value(row, key)
        if c < 0.0:
            failed.append(f"{label} entered {-c:.2f} m deep")
    relaxed = _value(row, "filter_barrier_relaxed", missing=0.0)
    if relaxed != 0:
        failed.append(f"barriers relaxed at {relaxed:.0f} UAV-steps")
    return failed


def is_success(row: dict) -> bool:
    """No criterion of :data:`SUCCESS_REQUIRES` failed (:func:`failed_criteria` is empty)."""
    return not failed_criteria(row)


def _mean_std(values) -> tuple[float, float, int]:
    v = np.asarray([x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))], float)
    if v.size == 0:
        return float("nan"), float("nan"), 0
    return float(v.mean()), (float(v.std(ddof=1)) if v.size > 1 else float("nan")), int(v.size)


def _num(x: float) -> str:
    if not math.isfinite(x):
        return "inf" if x == math.inf else ("-inf" if x == -math.inf else "n/a")
    if x == 0:
        return "0"
    if abs(x) >= 1000:
        return f"{x:.0f}"
    return f"{x:.3g}"


def summarize(rows: list[dict], time_limit_s: float | None) -> list[dict]:
    """One summary per (scenario, method), in the order they first appear in ``rows``.

    Each summary has ``scenario``, ``method``, ``runs``, ``errors``, ``success`` (fraction),
    ``runtime_shgeom_s``, ``runtime_ratio`` (to the best method of the scenario) and, per main
    metric, ``(mean, std, n)``.
    """
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["method"]), []).append(r)
    finite_walls = [float(r["wall_time_s"]) for r in rows
                    if isinstance(r.get("wall_time_s"), (int, float)) and math.isfinite(r["wall_time_s"])]
    limit = time_limit_s if time_limit_s is not None else (max(finite_walls) if finite_walls else float("nan"))
    out = []
    for (sc, m), rs in groups.items():
        walls = []
        for r in rs:
            w = r.get("wall_time_s")
            failed = r.get("error") not in (None, "") or w is None or not math.isfinite(float(w))
            walls.append(limit if failed or w is None else float(w))  # (w is None: for the type checker)
        s: dict[str, Any] = {"scenario": sc, "method": m, "runs": len(rs),
                             "errors": sum(r.get("error") not in (None, "") for r in rs),
                             "success": sum(is_success(r) for r in rs) / len(rs),
                             "runtime_shgeom_s": shifted_geometric_mean(walls)}
        for key, _, _ in MAIN_METRICS:
            s[key] = _mean_std([r.get(key) for r in rs])
        out.append(s)
    for sc in {s["scenario"] for s in out}:
        best = min((s["runtime_shgeom_s"] for s in out if s["scenario"] == sc and math.isfinite(s["runtime_shgeom_s"])),
                   default=float("nan"))
        for s in out:
            if s["scenario"] == sc:
                s["runtime_ratio"] = s["runtime_shgeom_s"] / best if best > 0 else float("nan")
    return out


def _cell(ms: tuple[float, float, int], runs: int, pm: str) -> str:
    mean, std, n = ms
    if n == 0:
        return "n/a"
    text = _num(mean) if not math.isfinite(std) else f"{_num(mean)} {pm} {_num(std)}"
    return text if n == runs else f"{text} ({n}/{runs})"


def _read_sweep(out: Path) -> dict:
    p = out / "sweep.json"
    if p.exists():
        return json.loads(p.read_text(encoding="utf-8"))
    return {"versions": software_versions(), "machine": machine_info(), "time_limit_s": None}


def _context_lines(sweep: dict) -> list[str]:
    mach = sweep.get("machine", {})
    vers = sweep.get("versions", {})
    scen = ", ".join(s["name"] for s in sweep.get("scenarios", [])) or "see results.csv"
    lim = sweep.get("time_limit_s")
    return [
        f"Scenarios: {scen}; methods: {', '.join(sweep.get('methods', [])) or 'see results.csv'}; "
        f"seeds: {sweep.get('seeds', '?')}; time limit per run: {'none' if lim is None else f'{lim:g} s'}.",
        f"Machine: {mach.get('cpu', '?')}, {mach.get('logical_cpus', '?')} logical CPUs, {mach.get('os', '?')}.",
        "Versions: " + ", ".join(f"{k.removesuffix('_version')} {v}" for k, v in vers.items()) + ".",
        f"Date: {sweep.get('finished_at', '?')}.",
    ]


def _markdown(summaries: list[dict], sweep: dict) -> str:
    head = ["method", "runs", "errors", "success", "runtime (shgeom, x best)", *[h for _, h, _ in MAIN_METRICS]]
    lines = ["# Method comparison", "",
             "Mean ± standard deviation over seeds; (n/runs) when a value is defined for fewer runs. "
             f"Success requires: {SUCCESS_REQUIRES}. Runtime: shifted geometric "
             f"mean (shift {SHIFT_S:g} s) of the run's wall time, failed runs at the time limit, "
             "divided by the best method's.", ""]
    lines += [f"- {t}" for t in _context_lines(sweep)]
    for sc in dict.fromkeys(s["scenario"] for s in summaries):
        lines += ["", f"## {sc}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for s in summaries:
            if s["scenario"] != sc:
                continue
            cells = [s["method"], str(s["runs"]), str(s["errors"]), f"{100 * s['success']:.0f} %",
                     _num(s["runtime_ratio"]) + f" ({_num(s['runtime_shgeom_s'])} s)",
                     *[_cell(s[k], s["runs"], "±") for k, _, _ in MAIN_METRICS]]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_TEX_ESCAPE = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
               "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def tex_escape(text: str) -> str:
    """Escape LaTeX's special characters in plain text."""
    return "".join(_TEX_ESCAPE.get(ch, ch) for ch in str(text))


def _latex(summaries: list[dict], sweep: dict) -> str:
    head = ["method", "runs", "err.", "success", "runtime", *[h for _, _, h in MAIN_METRICS]]
    lines = ["% Method comparison (fieldctl). Requires \\usepackage{booktabs}.",
             *[f"% {t}" for t in _context_lines(sweep)]]
    for sc in dict.fromkeys(s["scenario"] for s in summaries):
        lines += [r"\begin{table}[htbp]", r"\centering", r"\scriptsize",
                  r"\begin{tabular}{l" + "r" * (len(head) - 1) + "}", r"\toprule",
                  " & ".join(head) + r" \\", r"\midrule"]
        for s in summaries:
            if s["scenario"] != sc:
                continue
            cells = [tex_escape(s["method"]), str(s["runs"]), str(s["errors"]), f"{100 * s['success']:.0f}\\%",
                     tex_escape(_num(s["runtime_ratio"])),
                     *[tex_escape(_cell(s[k], s["runs"], "+-")).replace("+-", r"$\pm$") for k, _, _ in MAIN_METRICS]]
            lines.append(" & ".join(cells) + r" \\")
        ctx = " ".join(tex_escape(t) for t in _context_lines(sweep))
        lines += [r"\bottomrule", r"\end{tabular}",
                  r"\caption{" + tex_escape(sc) + ": mean $\\pm$ standard deviation over seeds. Success requires: "
                  + tex_escape(SUCCESS_REQUIRES) + ". Runtime: shifted geometric mean (shift "
                  f"{SHIFT_S:g}\\,s) of the wall time, failed runs at the time limit, relative to the best method. "
                  + ctx + "}", r"\end{table}", ""]
    return "\n".join(lines)


def _plot(rows: list[dict], key: str, label: str, path: Path, log_scale: bool, sweep: dict) -> Path:
    from matplotlib.figure import Figure

    from fieldctl.plots import save_figure

    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    width = 0.8 / max(1, len(scenarios))
    fig = Figure(figsize=(max(6.0, 1.1 * len(methods) + 2.0), 4.0), layout="constrained")
    ax = fig.add_subplot()
    for si, sc in enumerate(scenarios):
        xs, means, lo, hi = [], [], [], []
        for mi, m in enumerate(methods):
            vals = np.array([float(r[key]) for r in rows if r["scenario"] == sc and r["method"] == m
                             and isinstance(r.get(key), (int, float)) and math.isfinite(float(r[key]))])
            x = mi + (si - (len(scenarios) - 1) / 2) * width
            if vals.size:
                xs.append(x)
                means.append(vals.mean())
                # max(0, .): the mean of equal values can round a hair outside them
                lo.append(max(0.0, vals.mean() - vals.min()))
                hi.append(max(0.0, vals.max() - vals.mean()))
                ax.plot(np.full(vals.size, x), vals, "k.", ms=3, zorder=3)
        ax.bar(xs, means, width * 0.9, yerr=[lo, hi], capsize=3, label=sc, alpha=0.8)
    if key == "min_separation_m":
        radii = {s.get("protection_radius") for s in sweep.get("scenarios", []) if s.get("protection_radius")}
        for r_pr in sorted(radii):
            ax.axhline(r_pr, ls=":", color="k", lw=1.0)
            ax.text(0.99, r_pr, f"r_pr = {r_pr:g} m", transform=ax.get_yaxis_transform(), ha="right",
                    va="bottom", fontsize=8)
    ax.set_xticks(range(len(methods)), methods, rotation=30, ha="right")
    ax.set_ylabel(label)
    if log_scale:
        ax.set_yscale("log")
    ax.set_title(f"{label}: mean over seeds, whiskers min to max, dots: runs", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, path)


def write_tables(out: Path) -> list[Path]:
    """Write ``table.md``, ``table.tex`` and the comparison plots of the sweep in ``out``.

    Parameters
    ----------
    out : Path
        A sweep directory holding ``results.csv`` (and, from :func:`comparisons.runner.run_sweep`,
        ``sweep.json`` with the time limit, machine, versions and date).

    Returns
    -------
    list of Path
        ``table.md``, ``table.tex``, ``min_separation.png``, ``time_to_destination.png``,
        ``compute_time.png``.
    """
    out = Path(out)
    results = out / "results.csv"
    if not results.exists():
        raise FileNotFoundError(f"{results}: no results to tabulate; run the sweep first")
    _, rows = read_csv(results)
    if not rows:
        raise ValueError(f"{results}: holds no run")
    sweep = _read_sweep(out)
    summaries = summarize(rows, sweep.get("time_limit_s"))
    paths = [atomic_write_text(out / "table.md", _markdown(summaries, sweep)),
             atomic_write_text(out / "table.tex", _latex(summaries, sweep))]
    for key, label, name, log_scale in PLOTS:
        paths.append(_plot(rows, key, label, out / name, log_scale, sweep))
    return paths


__all__ = ["write_tables", "summarize", "shifted_geometric_mean", "is_success", "failed_criteria", "format_fraction",
           "SUCCESS_REQUIRES", "tex_escape", "MAIN_METRICS", "SHIFT_S"]
