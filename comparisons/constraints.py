"""Constraint-satisfaction report of a sweep: how close each method came to each limit.

:func:`write_constraints` reads a sweep's ``results.csv`` (and ``sweep.json`` beside it) and
writes ``constraints.md``, ``constraints.tex`` and ``constraints.png``: per scenario and method
the tightest margin to every limit of :data:`comparisons.metrics.MARGIN_LIMITS`, the time spent
near the limits and, for methods with a safety filter, how active the filter was. The margins
are the ``margin_<limit>_<min|min_norm|time_near_s>`` metrics (docs/design.md, "Margins";
:func:`comparisons.metrics.margins`): positive inside a limit, negative beyond it.

Conventions
-----------
* Margin cell (:func:`margin_cell`): the mean over the seeds of ``margin_<limit>_min`` in the
  limit's units (:data:`comparisons.metrics.MARGIN_UNITS`, in the header), the worst (smallest)
  seed in brackets: ``0.420 (0.120)``. One run, or runs that all agree: the value alone. Values
  alone to 3 significant figures (:func:`comparisons.tables.format_value`). Runs that end in
  error count with whatever they flew. ``[n/runs]`` follows when fewer runs define the value.
* Undefined: a limit that does not apply to any run of the (scenario, method) (the particle's
  bank, the obstacle margin of a scenario without obstacles, the roll rate without
  ``roll_rate_max_deg``) is :data:`comparisons.tables.UNDEFINED` ("–", ``--`` in LaTeX). A limit
  no run of the whole sweep defines has no column.
* Time near (:data:`NEAR_COLUMNS`): per run, the sum over the limits of the table's group of
  ``margin_<limit>_time_near_s`` (time with the margin below 10 % of the limit's range, beyond it
  included; UAV-seconds, summed over the UAVs, so time near two limits at once counts twice),
  then the mean over the seeds. Separation is on its own, in pair-seconds.
* Filter activity (:func:`filter_columns`): for a method with a safety filter (some run has a
  filter solve time or an intervention) the mean over the seeds of every
  ``filter_active_share_<family>`` and ``filter_relaxed_share_<family>`` column of
  ``results.csv``; a sweep without such columns shows the intervention share instead,
  ``filter_interventions / (steps N)`` (UAV-steps whose command the filter changed, over all
  the run's UAV-steps, arrived UAVs included; N from ``sweep.json``). A method without a
  filter: "–".
* Tables: the columns are split into groups that fit a one-column article page
  (:data:`GROUPS`, at most :data:`MAX_NUMERIC` numeric columns each, a longer group continued in
  a second table): the flown envelope (speed, vertical rate, altitude), the clamped controls
  (bank, load factor, thrust, roll rate; judged on the demand), and separation, clearances and
  the filter. Rows: one per scenario and method; in LaTeX the scenario heads its block of rows,
  the units are a second header row and a margin's worst seed is stacked below its mean (a
  nested ``tabular``), so that the widest table fits a one-column article page.
  LaTeX: booktabs rules, a short caption below the tabular, labels ``tab:<sweep>-constraints``
  (the first table) and ``tab:<sweep>-constraints-<group>`` (the others,
  :func:`comparisons.tables.table_label`), and a footnote-sized notes line with the units and
  definitions.
* Figure: one panel per limit with any finite value, a box plot per method of
  ``margin_<limit>_min_norm`` (dimensionless: the margin over the limit's range) over all the
  runs of every scenario, the runs as dots coloured by scenario, the violated region (below 0)
  shaded.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from .metrics import MARGIN_LIMITS, MARGIN_NEAR_FRACTION, MARGIN_UNITS
from .store import atomic_write_text
from .tables import (FIT_TO_WIDTH, UNDEFINED, _context_lines, format_value, has_filter, read_sweep_results,
                     table_label, tex_escape)

MAX_NUMERIC = 8
"""The most numeric columns of one table (a one-column article page)."""

LIMIT_NAMES: dict[str, tuple[str, str, str]] = {
    # markdown header, LaTeX header, meaning
    "v_min": ("v_min", r"$v_\mathrm{min}$", "airspeed above v_min"),
    "v_max": ("v_max", r"$v_\mathrm{max}$", "airspeed below v_max"),
    "climb": ("climb", "climb", "climb rate below its maximum"),
    "descent": ("descent", "desc.", "descent rate below its maximum"),
    "alt_floor": ("alt. floor", "floor", "altitude above h_min"),
    "alt_ceiling": ("alt. ceiling", "ceil.", "altitude below h_max"),
    "bank": ("bank", "bank", "demanded bank angle within bank_max"),
    "load_factor": ("load factor", "$n$", "demanded load factor within [n_min, n_max]"),
    "thrust": ("thrust", "$T$", "demanded thrust within [0, thrust_max]"),
    "roll_rate": ("roll rate", r"$\dot\phi$", "demanded roll rate within roll_rate_max"),
    "separation": ("separation", "sep.", "horizontal separation beyond r_pr (vertically within h_pr)"),
    "obstacle": ("obstacle", "obst.", "clearance to the obstacles"),
    "manned": ("manned", "mann.", "clearance to the manned aircraft's zones"),
}
"""Per limit of :data:`comparisons.metrics.MARGIN_LIMITS`: markdown header, LaTeX header, meaning."""


class Group(NamedTuple):
    """A group of columns shown together: its name (the label suffix), title and limits."""

    name: str
    title: str
    limits: tuple[str, ...]


GROUPS: tuple[Group, ...] = (
    Group("envelope", "flight envelope (flown)", ("v_min", "v_max", "climb", "descent", "alt_floor", "alt_ceiling")),
    Group("controls", "control limits (demanded)", ("bank", "load_factor", "thrust", "roll_rate")),
    Group("separation", "separation, clearances and safety filter", ("separation", "obstacle", "manned")),
)
"""The tables' groups; the filter columns close the last one."""

NEAR_COLUMNS: dict[str, tuple[tuple[str, ...], str]] = {
    "envelope": (GROUPS[0].limits, "UAV-s"),
    "controls": (GROUPS[1].limits, "UAV-s"),
    "separation": (("separation",), "pair-s"),
    "clearance": (("obstacle", "manned"), "UAV-s"),
}
"""The time-near columns: the limits whose ``time_near_s`` each sums, and its unit."""

_GROUP_NEAR = {"envelope": ("envelope",), "controls": ("controls",), "separation": ("separation", "clearance")}


class Col(NamedTuple):
    """A numeric column: ``kind`` ``"margin"`` (of ``key``, a limit), ``"near"`` (of
    :data:`NEAR_COLUMNS` ``key``) or ``"share"`` (``key`` a results column, or
    ``"filter_intervention_share"``)."""

    kind: str
    key: str
    md: str
    tex: str
    meaning: str


def _f(row: dict, key: str) -> float:
    x = row.get(key)
    if x is None or x == "" or isinstance(x, str):
        return float("nan")
    return float(x)


def filter_columns(header: Sequence[str], rows: Sequence[dict] = ()) -> list[str]:
    """The filter-activity columns shown: the ``filter_active_share_<family>`` then the
    ``filter_relaxed_share_<family>`` of ``header`` (in its order) that some run of ``rows`` has
    above 0 (a family no filter ever held active, e.g. the geofence of a scenario without one, is
    left out), or, without any, ``["filter_intervention_share"]`` (computed, :func:`run_values`)."""
    def seen(c):
        return not rows or any(_f(r, c) > 0.0 for r in rows)

    shares = [c for c in header if c.startswith("filter_active_share_") and seen(c)]
    shares += [c for c in header if c.startswith("filter_relaxed_share_") and seen(c)]
    return shares or ["filter_intervention_share"]


def _share_col(key: str) -> Col:
    if key == "filter_intervention_share":
        return Col("share", key, "filter interv. share", r"interv.",
                   "share of the UAV-steps (steps x N) whose command the filter changed")
    for prefix, md, tex, what in (("filter_active_share_", "active", "act.", "with an active"),
                                  ("filter_relaxed_share_", "relaxed", "rel.", "with a relaxed")):
        if key.startswith(prefix):
            fam = key.removeprefix(prefix)
            return Col("share", key, f"{md} {fam}", f"{tex} {tex_escape(fam)}",
                       f"share of the filter's UAV-steps {what} {fam} barrier")
    raise ValueError(f"not a filter share column: {key!r}")


def _margin_col(lim: str) -> Col:
    md, tex, meaning = LIMIT_NAMES[lim]
    unit = MARGIN_UNITS[lim]
    return Col("margin", lim, f"{md} [{unit}]", f"{tex} [{tex_escape(unit)}]", f"{meaning} [{unit}]")


def _near_col(key: str, defined: set[str] | None = None) -> Col:
    limits, unit = NEAR_COLUMNS[key]
    limits = tuple(lim for lim in limits if defined is None or lim in defined)
    name = {"envelope": "env.", "controls": "ctrl.", "separation": "sep.", "clearance": "clear."}[key]
    what = f"the {limits[0]} limit" if len(limits) == 1 else f"the limits {', '.join(limits)} (summed)"
    tex = {"envelope": "near", "controls": "near", "separation": r"sep.\ near", "clearance": r"clr.\ near"}[key]
    return Col("near", key, f"{name} near [{unit}]", f"{tex} [{unit}]", f"time near {what} [{unit}]")


def run_values(row: dict, col: Col, uav_count: float = float("nan")) -> float:
    """The value of one run (a ``results.csv`` row) in a column; NaN when undefined.

    Margin: ``margin_<limit>_min``. Near: the sum of the finite ``margin_<limit>_time_near_s``
    of the column's limits (NaN if none is finite). Share: the column's value, or for
    ``filter_intervention_share`` ``filter_interventions / (steps uav_count)``.
    """
    if col.kind == "margin":
        return _f(row, f"margin_{col.key}_min")
    if col.kind == "near":
        v = [_f(row, f"margin_{lim}_time_near_s") for lim in NEAR_COLUMNS[col.key][0]]
        v = [x for x in v if math.isfinite(x)]
        return float(sum(v)) if v else float("nan")
    if col.key == "filter_intervention_share":
        steps = _f(row, "steps")
        denom = steps * uav_count
        return _f(row, "filter_interventions") / denom if denom > 0 else float("nan")
    return _f(row, col.key)


def summarize_column(values: Sequence[float]) -> tuple[float, float, int]:
    """(mean, worst = min, n) of the finite values; (NaN, NaN, 0) without any."""
    v = np.asarray([x for x in values if math.isfinite(x)], float)
    if v.size == 0:
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.min()), int(v.size)


def margin_cell(mean: float, worst: float, n: int, runs: int, kind: str = "margin") -> str:
    """The text of a cell: ``"mean (worst)"`` for a margin, ``"mean"`` otherwise.

    Parameters
    ----------
    mean, worst : float
        The mean and the smallest value over the seeds (:func:`summarize_column`).
    n, runs : int
        How many runs define the value, and how many there are.
    kind : str
        ``"margin"``: the worst in brackets unless ``n == 1`` or it equals the mean; ``"near"``
        or ``"share"``: the mean alone (a share never rounded up to 1).

    Returns
    -------
    str
        :data:`comparisons.tables.UNDEFINED` when ``n == 0``; ``" [n/runs]"`` appended when
        ``n < runs``.

    Examples
    --------
    >>> margin_cell(0.42, 0.12, 2, 2), margin_cell(3.0, 3.0, 1, 2), margin_cell(float("nan"), float("nan"), 0, 2)
    ('0.420 (0.120)', '3.00 [1/2]', '–')
    """
    if n == 0:
        return UNDEFINED
    text = format_value(mean, "fraction" if kind == "share" else "value")
    if kind == "margin" and n > 1:
        w = format_value(worst)
        if w != text:
            text += f" ({w})"
    return text if n >= runs else f"{text} [{n}/{runs}]"


def _tex_num(x: str) -> str:
    return "$" + x.replace("inf", r"\infty") + "$"


def _tex_cell(cell: str) -> str:
    """A markdown cell in LaTeX: numbers in math mode; a margin's worst seed (and a ``[n/runs]``)
    stacked below its mean in a nested ``tabular`` (half the width on the page)."""
    if cell == UNDEFINED:
        return "--"
    main, _, count = cell.partition(" [")
    mean, _, worst = main.partition(" (")
    lines = [_tex_num(mean)]
    if worst:
        lines.append(f"({_tex_num(worst.removesuffix(')'))})")
    if count:
        lines.append(f"{{[}}{count}")
    if len(lines) == 1:
        return lines[0]
    return r"\begin{tabular}[t]{@{}r@{}}" + r"\\".join(lines) + r"\end{tabular}"


def _tables(header: Sequence[str], rows: list[dict]) -> list[tuple[Group, int, list[Col]]]:
    """The tables: (group, part, columns), the columns no run defines left out, each table at
    most :data:`MAX_NUMERIC` columns."""
    defined = {lim for lim in MARGIN_LIMITS if any(math.isfinite(_f(r, f"margin_{lim}_min")) for r in rows)}
    out = []
    for g in GROUPS:
        cols = [_margin_col(lim) for lim in g.limits if lim in defined]
        cols += [_near_col(k, defined) for k in _GROUP_NEAR[g.name] if set(NEAR_COLUMNS[k][0]) & defined]
        if g is GROUPS[-1]:
            cols += [_share_col(k) for k in filter_columns(header, rows)]
        for part, lo in enumerate(range(0, len(cols), MAX_NUMERIC)):
            out.append((g, part, cols[lo:lo + MAX_NUMERIC]))
    return out


def summarize(rows: list[dict], cols: Sequence[Col], uav_counts: dict[str, float]) -> list[dict]:
    """One summary per (scenario, method), in first-appearance order: ``scenario``, ``method``,
    ``runs``, ``filtered`` (:func:`has_filter`) and per column key ``(mean, worst, n)``
    (:func:`summarize_column`; the shares of a method without a filter are undefined)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["method"]), []).append(r)
    out = []
    for (sc, m), rs in groups.items():
        s: dict = {"scenario": sc, "method": m, "runs": len(rs), "filtered": has_filter(rs)}
        n_uav = uav_counts.get(sc, float("nan"))
        for c in cols:
            if c.kind == "share" and not s["filtered"]:
                s[(c.kind, c.key)] = (float("nan"), float("nan"), 0)
            else:
                s[(c.kind, c.key)] = summarize_column([run_values(r, c, n_uav) for r in rs])
        out.append(s)
    return out


def cell(s: dict, c: Col) -> str:
    """The markdown text of a summary's cell (:func:`margin_cell`)."""
    mean, worst, n = s[(c.kind, c.key)]
    return margin_cell(mean, worst, n, s["runs"], c.kind)


_CONVENTIONS = ("Margins: mean over the seeds of the run's tightest margin to the limit, in the limit's units, "
                "the worst seed in brackets; positive inside the limit, negative beyond it (docs/design.md, "
                "\"Margins\"). Flown limits are judged on the logged states, the clamped controls (bank, load "
                "factor, thrust, roll rate) on the demand. "
                f"Near: time with the margin below {100 * MARGIN_NEAR_FRACTION:g} % of the limit's range (beyond "
                "it included), summed over the UAVs and over the limits of the column, mean over the seeds "
                "(separation: pair-seconds). Filter shares: mean over the seeds, methods with a safety filter "
                "only. [n/runs]: defined for n of the runs.")


def _markdown(tables: list, summaries: list[dict], sweep: dict) -> str:
    lines = ["# Constraint satisfaction", "", _CONVENTIONS + f" {UNDEFINED}: not defined.", ""]
    lines += [f"- {t}" for t in _context_lines(sweep)]
    for g, part, cols in tables:
        head = ["scenario", "method", *[c.md for c in cols]]
        lines += ["", f"## {g.title[0].upper()}{g.title[1:]}" + (" (continued)" if part else ""), "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for s in summaries:
            cells = [s["scenario"], s["method"], *[cell(s, c) for c in cols]]
            lines.append("| " + " | ".join(x.replace("|", "\\|") for x in cells) + " |")
        lines += ["", "; ".join(f"{c.md}: {c.meaning}" for c in cols) + "."]
    return "\n".join(lines) + "\n"


def _latex(tables: list, summaries: list[dict], sweep: dict, label: str) -> str:
    ctx = " ".join(tex_escape(t) for t in _context_lines(sweep))
    runs = max(s["runs"] for s in summaries)
    seeds = f"{runs} seed" + ("" if runs == 1 else "s")
    lines = ["% Constraint satisfaction (fieldctl). Requires \\usepackage{booktabs,graphicx}.",
             *[f"% {t}" for t in _context_lines(sweep)]]
    for i, (g, part, cols) in enumerate(tables):
        ncol = 1 + len(cols)
        name = "constraints" if i == 0 else f"constraints-{g.name}" + (f"-{part + 1}" if part else "")
        notes = (tex_escape(_CONVENTIONS).replace("[n/runs]", "{[}n/runs{]}") + " --: not defined. "
                 + "; ".join(f"{c.tex}: {tex_escape(c.meaning)}" for c in cols) + ". ")
        lines += [r"\begin{table}[htbp]", r"\centering", r"\small", r"\setlength{\tabcolsep}{3pt}", FIT_TO_WIDTH[0],
                  r"\begin{tabular}{l" + "r" * len(cols) + "}", r"\toprule",
                  " & ".join(["method", *[c.tex.partition(" [")[0] for c in cols]]) + r" \\",
                  " & ".join(["", *[f"[{c.tex.partition(' [')[2]}" if " [" in c.tex else "" for c in cols]]) + r" \\"]
        for sc in dict.fromkeys(s["scenario"] for s in summaries):
            lines += [r"\midrule", rf"\multicolumn{{{ncol}}}{{l}}{{\emph{{{tex_escape(sc)}}}}} \\"]
            lines += [" & ".join([tex_escape(s["method"]), *[_tex_cell(cell(s, c)) for c in cols]]) + r" \\"
                      for s in summaries if s["scenario"] == sc]
        lines += [r"\bottomrule", r"\end{tabular}", FIT_TO_WIDTH[1],
                  r"\caption{Constraint satisfaction, " + tex_escape(g.title) + (" (continued)" if part else "")
                  + f": margins, mean (worst) over {seeds}.}}",
                  r"\label{" + table_label(label, name) + "}",
                  r"\par\smallskip{\footnotesize " + notes + ctx + r"\par}", r"\end{table}", ""]
    return "\n".join(lines)


def _plot(rows: list[dict], path: Path) -> Path:
    from matplotlib.figure import Figure

    from fieldctl.plots import save_figure

    limits = [lim for lim in MARGIN_LIMITS if any(math.isfinite(_f(r, f"margin_{lim}_min_norm")) for r in rows)]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    ncols = min(4, max(1, len(limits)))
    nrows = max(1, math.ceil(len(limits) / ncols))
    fig = Figure(figsize=(max(6.0, 2.0 + 0.55 * len(methods)) * ncols / 2, 2.8 * nrows + 0.6), layout="constrained")
    if not limits:
        ax = fig.add_subplot()
        ax.text(0.5, 0.5, "no run defines a margin", transform=ax.transAxes, ha="center")
        ax.set_axis_off()
        return save_figure(fig, path)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    colors = {sc: f"C{i % 10}" for i, sc in enumerate(scenarios)}
    rng = np.random.default_rng(0)
    for ax, lim in zip(axes.flat, limits):
        data, pos = [], []
        for mi, m in enumerate(methods):
            v = [_f(r, f"margin_{lim}_min_norm") for r in rows if r["method"] == m]
            v = [x for x in v if math.isfinite(x)]
            if v:
                data.append(v)
                pos.append(mi)
        if data:
            ax.boxplot(data, positions=pos, widths=0.6, showfliers=False, medianprops={"color": "k"})
        for r in rows:
            x = _f(r, f"margin_{lim}_min_norm")
            if math.isfinite(x):
                ax.plot(methods.index(r["method"]) + rng.uniform(-0.18, 0.18), x, ".", ms=4,
                        color=colors[r["scenario"]], zorder=3)
        vals = [x for v in data for x in v]
        lo, hi = min([0.0, *vals]), max([0.0, *vals])
        pad = 0.08 * ((hi - lo) or 1.0)
        lo, hi = lo - pad, hi + pad
        ax.axhspan(lo, 0.0, color="tab:red", alpha=0.12, lw=0, zorder=0)
        ax.axhline(0.0, color="tab:red", lw=0.8)
        ax.set_ylim(lo, hi)
        ax.set_xticks(range(len(methods)), methods, rotation=30, ha="right", fontsize=7)
        ax.set_xlim(-0.6, len(methods) - 0.4)
        ax.set_title(f"{LIMIT_NAMES[lim][0]} (range-normalised)", fontsize=9)
        ax.tick_params(axis="y", labelsize=7)
        ax.grid(axis="y", alpha=0.3)
    for ax in list(axes.flat)[len(limits):]:
        ax.set_axis_off()
    handles = [axes.flat[0].plot([], [], ".", color=colors[sc], label=sc)[0] for sc in scenarios]
    handles.append(axes.flat[0].fill_between([], [], color="tab:red", alpha=0.12, label="violated (< 0)"))
    fig.legend(handles=handles, loc="outside lower center", ncols=min(6, len(handles)), fontsize=8)
    fig.suptitle("Tightest margin per run over the limit's range: box per method, dots: runs", fontsize=10)
    return save_figure(fig, path)


def write_constraints(out: Path, results: Path | None = None, *, label: str | None = None) -> list[Path]:
    """Write ``constraints.md``, ``constraints.tex`` and ``constraints.png`` of a sweep in ``out``.

    Parameters
    ----------
    out : Path
        The folder to write in; by default also the sweep directory holding ``results.csv``.
    results : Path, optional
        The ``results.csv`` to read (its folder's ``sweep.json`` beside it, for the context
        lines and the scenarios' UAV counts); by default ``out / "results.csv"``.
    label : str, optional
        The prefix of the LaTeX labels (:func:`comparisons.tables.table_label`); by default the
        name of the folder holding ``results.csv``.

    Returns
    -------
    list of Path
        ``constraints.md``, ``constraints.tex``, ``constraints.png``.

    Raises
    ------
    FileNotFoundError
        Without ``results.csv``.
    ValueError
        When ``results.csv`` holds no run, or no ``scenario`` and ``method`` columns, or
        ``sweep.json`` is not readable.
    """
    out = Path(out)
    results = Path(results) if results is not None else out / "results.csv"
    header, rows, sweep = read_sweep_results(results)
    uav_counts = {s["name"]: float(s["uav_count"]) for s in sweep.get("scenarios", [])
                  if isinstance(s, dict) and "name" in s and isinstance(s.get("uav_count"), (int, float))}
    tables = _tables(header, rows)
    summaries = summarize(rows, [c for _, _, cols in tables for c in cols], uav_counts)
    out.mkdir(parents=True, exist_ok=True)
    label = results.resolve().parent.name if label is None else label
    return [atomic_write_text(out / "constraints.md", _markdown(tables, summaries, sweep)),
            atomic_write_text(out / "constraints.tex", _latex(tables, summaries, sweep, label)),
            _plot(rows, out / "constraints.png")]


__all__ = ["write_constraints", "summarize", "summarize_column", "margin_cell", "run_values", "has_filter",
           "filter_columns", "GROUPS", "Group", "Col", "NEAR_COLUMNS", "LIMIT_NAMES", "MAX_NUMERIC"]
