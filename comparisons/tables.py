"""Comparison tables and plots of a sweep directory (``results.csv`` + ``sweep.json``).

:func:`write_tables` writes ``table.md`` and ``table.tex``: per scenario and method, the mean and
standard deviation over seeds of the chosen metrics (:data:`COLUMNS`), the success rate, the
success criteria that failed and, in the long set, the runtime as a shifted geometric mean
normalised by the best method, with the machine, the versions and the date beside the table
(qpbenchmark's conventions, docs/references.md, "Benchmark tables"); and three comparison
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
* Precision (:func:`format_mean_std`): the standard deviation is rounded to two significant
  figures when its leading digit is 1 and to one otherwise (the usual metrology convention: a
  leading 1 alone would carry a rounding error of up to 50 %), and the mean to the same decimal
  place: ``57.7 ± 0.0707`` is ``57.70 ± 0.07``, ``104.93 ± 12.3`` is ``105 ± 12``. A single value,
  or runs that all agree (no spread), is the value alone to 3 significant figures without
  exponent (a count or any whole number stays a whole number, a fraction is never rounded up to
  1, :func:`format_fraction`).
* Undefined: a value no run of the method defines (all NaN or missing, e.g. "QP infeasible" of
  a method without a safety filter, the manned clearance of a scenario without manned aircraft)
  is an en dash, "–" (``--`` in LaTeX), never ``0 ± 0``.
* Columns (:data:`COLUMNS`; :func:`resolve_columns`): by default the narrow set
  :data:`DEFAULT_COLUMNS` (at most :data:`NARROW_MAX_NUMERIC` numeric columns, for a one-column
  article page), whose clearances are left out when no run of the sweep has a value for them (no
  obstacle, no manned aircraft); ``"long"`` is every column (:data:`LONG_COLUMNS`). The failure
  column (:func:`failure_reasons`) names the success criteria that failed and on how many seeds.
* LaTeX: one ``table`` per scenario with booktabs rules, a short caption, a stable
  ``\\label{tab:<sweep>-<scenario>}`` (:func:`table_label`) and, below the tabular, one
  footnote-sized paragraph with the success criterion, the runtime's definition, the column
  abbreviations and the machine, versions and date (which ``table.md`` lists too).
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np

from fieldctl.errors import UserError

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
"""The metrics of the long table (:data:`LONG_COLUMNS`), with their headers (kept for callers;
:data:`COLUMNS` has every column)."""


class Column(NamedTuple):
    """A column of the tables: its headers, what it means and how its cells are made.

    ``kind``: ``"value"`` (mean ± std of a measured value), ``"count"`` (the same for a whole
    number: a value alone stays whole), ``"fraction"`` (in [0, 1], never rounded up to 1), or one
    of the per-method columns ``"runs"``, ``"errors"``, ``"success"``, ``"runtime"``,
    ``"failure"``.
    """

    md: str
    tex: str
    meaning: str
    kind: str


COLUMNS: dict[str, Column] = {
    "runs": Column("runs", "runs", "runs", "runs"),
    "errors": Column("errors", "err.", "runs that ended in error", "errors"),
    "success": Column("success", r"succ.\ [\%]", "success rate [%]", "success"),
    "runtime": Column("runtime (shgeom, x best)", "runtime", "shifted geometric mean of the wall time, relative to "
                      "the best method", "runtime"),
    "min_separation_m": Column("min sep [m]", r"sep.\ [m]", "minimum separation [m]", "value"),
    "los_pairs": Column("LoS pairs", "LoS", "pairs that lost separation", "count"),
    "filter_barrier_relaxed": Column("barriers relaxed", "relax.", "UAV-steps with a relaxed barrier", "count"),
    "conflicts": Column("conflicts", "confl.", "conflicts", "count"),
    "ipr": Column("IPR", "IPR", "intrusion prevention rate", "value"),
    "dep": Column("DEP", "DEP", "domino effect parameter", "value"),
    "dep_episodes": Column("DEP (episodes)", r"DEP$_\mathrm{ep}$", "domino effect parameter of conflict episodes",
                           "value"),
    "arrived_fraction": Column("arrived", "arr.", "fraction of UAVs arrived", "fraction"),
    "time_to_destination_s": Column("time to dest [s]", r"$t_\mathrm{dest}$ [s]", "time to destination [s]",
                                    "value"),
    "extra_distance_pct": Column("extra dist [%]", r"extra [\%]", "extra distance flown [%]", "value"),
    "envelope_violations": Column("envelope viol.", "env.", "envelope violations", "count"),
    "min_obstacle_clearance_m": Column("obstacle clearance [m]", r"obst.\ [m]", "minimum obstacle clearance [m]",
                                       "value"),
    "min_manned_clearance_m": Column("manned clearance [m]", r"mann.\ [m]",
                                     "minimum clearance of the manned aircraft's zones [m]", "value"),
    "filter_infeasible": Column("QP infeasible", "infeas.", "infeasible filter QPs", "count"),
    "filter_outside_safe_set": Column("outside safe set", "outs.", "UAV-steps started outside the certified safe set",
                                      "count"),
    "filter_certified_relaxed": Column("certified relaxed", r"cert.\ rel.",
                                       "UAV-steps with a certified (static-solid) row relaxed", "count"),
    "compute_us_per_uav_step_p50": Column("compute p50 [us/UAV/step]", r"comp.\ [$\mu$s]",
                                          "compute time per UAV and step, median [us]", "value"),
    "failure": Column("failed criteria (seeds)", "failed", "the success criteria failed, on how many seeds",
                      "failure"),
}
"""Every column the tables can show (the keys of ``--columns``), in the order of the long table:
markdown header, LaTeX header, meaning (the LaTeX notes line), kind (:class:`Column`)."""

DEFAULT_COLUMNS: tuple[str, ...] = (
    "min_separation_m", "los_pairs", "arrived_fraction", "time_to_destination_s", "extra_distance_pct",
    "min_obstacle_clearance_m", "min_manned_clearance_m", "success", "failure")
"""The narrow default set, for a one-column article page; its clearances are shown only when
some run of the sweep has a value for them (:data:`OPTIONAL_DEFAULT_COLUMNS`)."""

OPTIONAL_DEFAULT_COLUMNS = ("min_obstacle_clearance_m", "min_manned_clearance_m")
"""Default columns left out when no run of the sweep defines them (no obstacle, no manned aircraft)."""

LONG_COLUMNS: tuple[str, ...] = tuple(COLUMNS)
"""Every column: the runs, errors, success, runtime, all metrics and the failed criteria."""

COLUMN_PRESETS: dict[str, tuple[str, ...]] = {"default": DEFAULT_COLUMNS, "long": LONG_COLUMNS}
"""Names ``--columns`` takes for a whole set."""

NARROW_MAX_NUMERIC = 8
"""The most numeric columns (all but ``method`` and ``failure``) of the default set."""

_METRIC_KINDS = ("value", "count", "fraction")

PLOTS = (
    ("min_separation_m", "minimum separation [m]", "min_separation.png", False),
    ("time_to_destination_s", "time to destination [s]", "time_to_destination.png", False),
    ("compute_us_per_uav_step_p50", "compute time per UAV and step, p50 [µs]", "compute_time.png", True),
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


FIT_TO_WIDTH = (r"\resizebox{\ifdim\width>\linewidth\linewidth\else\width\fi}{!}{%", "}")
"""Opening and closing of a tabular shrunk to the line width when it is wider (graphicx), left
at its natural size otherwise: the tables compile in any one-column page without editing."""

UNDEFINED = "\u2013"
"""The cell of a value no run defines: an en dash (``--`` in LaTeX)."""


def _fixed(x: float, decimals: int) -> str:
    """``x`` with ``decimals`` decimal places (``<= 0``: rounded to tens, hundreds, ...), no ``-0``."""
    text = f"{x:.{decimals}f}" if decimals > 0 else f"{round(x, decimals):.0f}"
    return text.lstrip("-") if float(text) == 0.0 else text


def std_decimals(std: float) -> int:
    """The decimal place a standard deviation is rounded to: 2 significant figures when its
    leading digit is 1, else 1.

    Parameters
    ----------
    std : float
        A finite standard deviation > 0.

    Returns
    -------
    int
        The number of decimal places (negative: to tens, hundreds, ...). The leading digit is
        the one after rounding (0.96 rounds to 1.0, two figures; 0.0196 to 0.02, one).

    Examples
    --------
    >>> std_decimals(0.0707), std_decimals(12.3), std_decimals(0.96), std_decimals(340.0)
    (2, 0, 1, -2)
    """
    mantissa, exponent = f"{std:.1e}".split("e")
    if float(mantissa) < 2.0:  # leading 1 at two figures
        return 1 - int(exponent)
    mantissa, exponent = f"{std:.0e}".split("e")
    return (1 if float(mantissa) == 1.0 else 0) - int(exponent)  # 9.6 rounds up to 10: a leading 1


def format_value(x: float, kind: str = "value") -> str:
    """A value alone (one run, or runs without spread): 3 significant figures, no exponent.

    ``kind`` ``"count"``: a whole number stays whole (``3``, not ``3.00``); ``"fraction"``:
    never rounded up to 1 (:func:`format_fraction`). NaN: :data:`UNDEFINED`.

    Examples
    --------
    >>> format_value(57.7), format_value(104.93), format_value(0.0012345), format_value(3.0, "count")
    ('57.7', '105', '0.00123', '3')
    """
    if math.isnan(x):
        return UNDEFINED
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if kind == "count" and x == round(x):
        return f"{x:.0f}"
    if x == 0:
        return "0"
    text = _fixed(x, 2 - int(f"{x:.2e}".split("e")[1]))
    if kind == "fraction" and x < 1.0 and float(text) >= 1.0:
        text = format_fraction(x)
    return text


def format_mean_std(mean: float, std: float = float("nan"), kind: str = "value", pm: str = "\u00b1") -> str:
    """A mean and its standard deviation at the precision the deviation supports.

    The standard deviation is rounded to 2 significant figures when its leading digit is 1 and
    to 1 otherwise (:func:`std_decimals`), the mean to the same decimal place. Without a
    deviation (NaN: a single run) or with none (0: every run agrees) the mean alone
    (:func:`format_value`); an undefined mean (NaN) is :data:`UNDEFINED`.

    Parameters
    ----------
    mean, std : float
        The mean and the sample standard deviation.
    kind : str
        The column's kind (:class:`Column`): ``"count"`` and ``"fraction"`` change the value alone.
    pm : str
        The plus-minus sign (``r"$\\pm$"`` in LaTeX).

    Examples
    --------
    >>> format_mean_std(57.7, 0.0707), format_mean_std(104.93, 12.3), format_mean_std(57.7)
    ('57.70 ± 0.07', '105 ± 12', '57.7')
    """
    if math.isnan(mean):
        return UNDEFINED
    if not math.isfinite(std) or std == 0 or not math.isfinite(mean):
        return format_value(mean, kind)
    d = std_decimals(std)
    return f"{_fixed(mean, d)} {pm} {_fixed(std, d)}"


_CRITERIA = (("run error", "error"), ("LoS pairs", "LoS"), ("arrived", "arrival"), ("envelope violations", "envelope"),
             ("obstacle entered", "obstacle"), ("manned zone entered", "manned"), ("barriers relaxed", "relaxed"))
"""The items of :func:`failed_criteria` (by their start) and their short names in the tables."""


def failure_reasons(rows: Sequence[dict]) -> str:
    """Which success criteria the runs of one (scenario, method) failed and on how many of them.

    Parameters
    ----------
    rows : sequence of dict
        The runs (``results.csv`` rows), one per seed.

    Returns
    -------
    str
        ``"<criterion> <failed>/<runs>"`` joined by ``"; "`` in the order of
        :data:`SUCCESS_REQUIRES` (:func:`failed_criteria`): ``"LoS 2/3; relaxed 3/3"``; the short
        names are ``error``, ``LoS``, ``arrival``, ``envelope``, ``obstacle``, ``manned``,
        ``relaxed``. :data:`UNDEFINED` when every run succeeded (or there is none).
    """
    counts: dict[str, int] = {short: 0 for _, short in _CRITERIA}
    for r in rows:
        hit = set()
        for item in failed_criteria(r):
            short = next((sh for prefix, sh in _CRITERIA if item.startswith(prefix)), None)
            if short is None:  # a criterion this list does not know yet: its name without the value
                short = item.rsplit(" ", 1)[0]
                counts.setdefault(short, 0)
            hit.add(short)
        for short in hit:
            counts[short] += 1
    return "; ".join(f"{short} {n}/{len(rows)}" for short, n in counts.items() if n) or UNDEFINED


class UnknownColumnError(UserError):
    """A column key that is not one of :data:`COLUMNS` (nor a preset of :data:`COLUMN_PRESETS`)."""


def resolve_columns(spec: str | Sequence[str] | None) -> tuple[str, ...] | None:
    """The column keys a selection names, checked.

    Parameters
    ----------
    spec : str, sequence of str or None
        None: the default set (resolved per sweep by :func:`write_tables`); a preset name of
        :data:`COLUMN_PRESETS` (``"default"``, ``"long"``); comma-separated keys of
        :data:`COLUMNS` (``"min_separation_m,los_pairs"``) or a sequence of them. ``method`` is
        always the first column and is not named.

    Returns
    -------
    tuple of str or None
        The keys in the order given; None for the default set.

    Raises
    ------
    UnknownColumnError
        For an unknown, empty or repeated key: the message names it and lists the allowed ones.
    """
    if spec is None:
        return None
    if isinstance(spec, str):
        if spec.strip() in COLUMN_PRESETS:
            return None if spec.strip() == "default" else COLUMN_PRESETS[spec.strip()]
        keys = [k.strip() for k in spec.split(",")]
    else:
        keys = [str(k).strip() for k in spec]
    allowed = f"allowed: {', '.join(COLUMNS)}; or one of the sets {', '.join(COLUMN_PRESETS)}"
    for k in keys:
        if k not in COLUMNS:
            what = "an empty column key" if not k else f"unknown column {k!r}"
            raise UnknownColumnError(f"{what} in {','.join(keys)!r}; {allowed}")
    if len(set(keys)) != len(keys):
        raise UnknownColumnError(f"a column is repeated in {','.join(keys)!r}; {allowed}")
    return tuple(keys)


def _default_columns(summaries: list[dict]) -> tuple[str, ...]:
    return tuple(k for k in DEFAULT_COLUMNS
                 if k not in OPTIONAL_DEFAULT_COLUMNS or any(s[k][2] > 0 for s in summaries))


def table_label(prefix: str, scenario: str) -> str:
    """The LaTeX label of a scenario's table: ``tab:<prefix>-<scenario>``, both made of
    lower-case letters, digits and ``-`` (``tab:sweep-paper-exp1-drop30``)."""
    def slug(text: str) -> str:
        return re.sub(r"[^a-z0-9]+", "-", str(text).lower()).strip("-")
    return "tab:" + ("-".join(x for x in (slug(prefix), slug(scenario)) if x) or "sweep")


def _num(x: float) -> str:
    if not math.isfinite(x):
        return "inf" if x == math.inf else ("-inf" if x == -math.inf else "n/a")
    if x == 0:
        return "0"
    if abs(x) >= 1000:
        return f"{x:.0f}"
    return f"{x:.3g}"


def _metric_keys() -> list[str]:
    return [k for k, c in COLUMNS.items() if c.kind in _METRIC_KINDS]


def has_filter(rows) -> bool:
    """A method's runs had a safety filter: some run has a finite filter solve time
    (``filter_solve_us_p50``) or a filter intervention. Without one, the ``filter_*`` figures
    (counted 0 in ``results.csv``) are not defined for the method and its cells are "–"."""
    return any(math.isfinite(_value(r, "filter_solve_us_p50")) or _value(r, "filter_interventions", 0.0) > 0
               for r in rows)


def summarize(rows: list[dict], time_limit_s: float | None) -> list[dict]:
    """One summary per (scenario, method), in the order they first appear in ``rows``.

    Each summary has ``scenario``, ``method``, ``runs``, ``errors``, ``success`` (fraction),
    ``runtime_shgeom_s``, ``runtime_ratio`` (to the best method of the scenario), ``failure``
    (:func:`failure_reasons`) and, per metric column of :data:`COLUMNS`, ``(mean, std, n)``.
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
                             "runtime_shgeom_s": shifted_geometric_mean(walls), "failure": failure_reasons(rs)}
        filtered = has_filter(rs)
        for key in dict.fromkeys([*(k for k, _, _ in MAIN_METRICS), *_metric_keys()]):
            s[key] = _mean_std([r.get(key) for r in rs]) if filtered or not key.startswith("filter_") \
                else (float("nan"), float("nan"), 0)
        out.append(s)
    for sc in {s["scenario"] for s in out}:
        best = min((s["runtime_shgeom_s"] for s in out if s["scenario"] == sc and math.isfinite(s["runtime_shgeom_s"])),
                   default=float("nan"))
        for s in out:
            if s["scenario"] == sc:
                s["runtime_ratio"] = s["runtime_shgeom_s"] / best if best > 0 else float("nan")
    return out


def _cell(s: dict, key: str, pm: str = "\u00b1", percent: str = " %") -> str:
    """The text of one cell of a summary (:func:`summarize`); :data:`UNDEFINED` when no run defines it."""
    kind = COLUMNS[key].kind
    if kind == "runs":
        return str(s["runs"])
    if kind == "errors":
        return str(s["errors"])
    if kind == "success":
        return f"{100 * s['success']:.0f}{percent}"
    if kind == "runtime":
        return _num(s["runtime_ratio"])
    if kind == "failure":
        return s["failure"]
    mean, std, n = s[key]
    if n == 0:
        return UNDEFINED
    text = format_mean_std(mean, std, kind, pm)
    return text if n == s["runs"] else f"{text} ({n}/{s['runs']})"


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


def _markdown(summaries: list[dict], sweep: dict, columns: Sequence[str]) -> str:
    head = ["method", *[COLUMNS[k].md for k in columns]]
    lines = ["# Method comparison", "",
             "Mean ± standard deviation over seeds (the deviation to 1 significant figure, 2 when it starts "
             "with 1, the mean to the same decimal place); (n/runs) when a value is defined for fewer runs; "
             f"{UNDEFINED}: not defined for the method. "
             f"Success requires: {SUCCESS_REQUIRES}. Runtime: shifted geometric "
             f"mean (shift {SHIFT_S:g} s) of the run's wall time, failed runs at the time limit, "
             "divided by the best method's.", ""]
    lines += [f"- {t}" for t in _context_lines(sweep)]
    for sc in dict.fromkeys(s["scenario"] for s in summaries):
        lines += ["", f"## {sc}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for s in summaries:
            if s["scenario"] != sc:
                continue
            cells = [s["method"]]
            for k in columns:
                cell = _cell(s, k)
                if COLUMNS[k].kind == "runtime":
                    cell += f" ({_num(s['runtime_shgeom_s'])} s)"
                cells.append(cell.replace("|", "\\|"))
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_TEX_ESCAPE = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
               "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def tex_escape(text: str) -> str:
    """Escape LaTeX's special characters in plain text."""
    return "".join(_TEX_ESCAPE.get(ch, ch) for ch in str(text))


FAILURE_COLUMN_WIDTH = "2.0cm"
"""Width of the LaTeX failure column (``p{...}``: its text wraps)."""


def tex_column_spec(columns: Sequence[str]) -> str:
    """The tabular column specification: ``l`` for the method, ``r`` per numeric column,
    ``p{`` :data:`FAILURE_COLUMN_WIDTH` ``}`` for the failure column."""
    return "l" + "".join(f"p{{{FAILURE_COLUMN_WIDTH}}}" if COLUMNS[k].kind == "failure" else "r" for k in columns)


def _tex_cell(s: dict, key: str) -> str:
    kind = COLUMNS[key].kind
    if kind not in _METRIC_KINDS:
        text = _cell(s, key, percent="")
        if text == UNDEFINED:
            return "--"
        if kind == "failure":  # a p{} column: ragged, the row ends with \tabularnewline
            return r"\raggedright " + tex_escape(text)
        return f"${text}$" if text.startswith("-") else tex_escape(text)
    mean, std, n = s[key]
    if n == 0:
        return "--"
    text = "$" + format_mean_std(mean, std, kind, r"\pm").replace("inf", r"\infty") + "$"
    return text if n == s["runs"] else f"{text} ({n}/{s['runs']})"


def _latex(summaries: list[dict], sweep: dict, columns: Sequence[str], label: str) -> str:
    head = ["method", *[COLUMNS[k].tex for k in columns]]
    ctx = " ".join(tex_escape(t) for t in _context_lines(sweep))
    notes = ("Mean $\\pm$ standard deviation over the seeds; (n/runs): the value is defined for n of the runs; "
             "--: not defined for the method. "
             + "; ".join(f"{COLUMNS[k].tex}: {tex_escape(COLUMNS[k].meaning)}" for k in columns) + ". "
             "Success requires: " + tex_escape(SUCCESS_REQUIRES) + ". ")
    if any(COLUMNS[k].kind == "runtime" for k in columns):
        notes += (f"Runtime: shifted geometric mean (shift {SHIFT_S:g}\\,s) of the wall time, failed runs at the "
                  "time limit, relative to the best method. ")
    lines = ["% Method comparison (fieldctl). Requires \\usepackage{booktabs,graphicx}.",
             *[f"% {t}" for t in _context_lines(sweep)]]
    for sc in dict.fromkeys(s["scenario"] for s in summaries):
        rows = [s for s in summaries if s["scenario"] == sc]
        runs = max(s["runs"] for s in rows)
        lines += [r"\begin{table}[htbp]", r"\centering", r"\small", r"\setlength{\tabcolsep}{3pt}", FIT_TO_WIDTH[0],
                  r"\begin{tabular}{" + tex_column_spec(columns) + "}", r"\toprule",
                  " & ".join(head) + r" \\", r"\midrule"]
        end = r" \tabularnewline" if "failure" in columns else r" \\"
        lines += [" & ".join([tex_escape(s["method"]), *[_tex_cell(s, k) for k in columns]]) + end for s in rows]
        lines += [r"\bottomrule", r"\end{tabular}", FIT_TO_WIDTH[1],
                  r"\caption{" + tex_escape(sc) + f": mean $\\pm$ standard deviation over {runs} "
                  + ("seed" if runs == 1 else "seeds") + ".}",
                  r"\label{" + table_label(label, sc) + "}",
                  r"\par\smallskip{\footnotesize " + notes + ctx + r"\par}", r"\end{table}", ""]
    return "\n".join(lines)


def _plot(rows: list[dict], key: str, label: str, path: Path, log_scale: bool, sweep: dict) -> Path:
    from matplotlib.figure import Figure

    from fieldctl.plots import save_figure

    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    width = 0.8 / max(1, len(scenarios))
    fig = Figure(figsize=(max(6.0, 1.1 * len(methods) + 3.0), 4.5), layout="constrained")
    ax = fig.add_subplot()
    runs_label: str | None = "runs"  # the legend entry of the dots, once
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
                # the runs, spread sideways off the whisker (on it, black on black, they were invisible)
                jitter = np.linspace(-0.3, 0.3, vals.size) * width if vals.size > 1 else np.zeros(1)
                ax.scatter(x + jitter, vals, s=14, facecolors="white", edgecolors="black", linewidths=0.8,
                           zorder=5, label=runs_label)
                runs_label = None
        ax.bar(xs, means, width * 0.9, yerr=[lo, hi], capsize=3, label=sc, alpha=0.8,
               error_kw=dict(ecolor="0.25", lw=1.0, zorder=4))
    if key == "min_separation_m":
        radii = {s.get("protection_radius") for s in sweep.get("scenarios", []) if s.get("protection_radius")}
        for r_pr in sorted(radii):
            ax.axhline(r_pr, ls=":", color="k", lw=1.0)
            ax.text(0.99, r_pr, f"r_pr = {r_pr:g} m", transform=ax.get_yaxis_transform(), ha="right",
                    va="bottom", fontsize=8)
    # long names wrapped at their "+" and rotated, so that neighbouring labels do not overlap
    names = [m if len(m) <= 12 else m.replace("+", "+\n") for m in methods]
    rotate = len(methods) > 4 or any(len(m) > 8 for m in methods)
    ax.set_xticks(range(len(methods)), names, rotation=30 if rotate else 0, ha="right" if rotate else "center",
                  fontsize=8)
    ax.set_xlim(-0.6, len(methods) - 0.4)
    ax.set_ylabel(label)
    if log_scale:
        ax.set_yscale("log")
    ax.set_title(f"{label}\nbars: mean over seeds, whiskers: min to max, dots: runs", fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, path)


def read_sweep_results(results: Path) -> tuple[list[str], list[dict], dict]:
    """(header, rows, sweep) of a sweep's ``results.csv`` and the ``sweep.json`` beside it.

    Raises :class:`FileNotFoundError` without ``results``, :class:`ValueError` when it holds no
    run or no ``scenario`` and ``method`` columns, or ``sweep.json`` is not readable (each
    naming the file), so that ``fieldctl table`` can say what is wrong.
    """
    if not results.is_file():
        raise FileNotFoundError(f"{results}: no results to tabulate; run the sweep first")
    try:
        header, rows = read_csv(results)
    except (StopIteration, UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{results}: not a sweep's results ({'empty file' if isinstance(exc, StopIteration) else exc})"
                         ) from None
    missing = [c for c in ("scenario", "method") if c not in header]
    if missing:
        raise ValueError(f"{results}: not a sweep's results (no {' and no '.join(missing)} column)")
    if not rows:
        raise ValueError(f"{results}: holds no run")
    source = results.resolve().parent
    try:
        sweep = _read_sweep(source)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{source / 'sweep.json'}: not a sweep's description ({exc})") from None
    return header, rows, sweep


def write_tables(out: Path, columns: str | Sequence[str] | None = None, *, label: str | None = None,
                 results: Path | None = None) -> list[Path]:
    """Write ``table.md``, ``table.tex`` and the comparison plots of the sweep in ``out``.

    Parameters
    ----------
    out : Path
        The folder to write in; by default also the sweep directory holding ``results.csv``
        (and, from :func:`comparisons.runner.run_sweep`, ``sweep.json`` with the time limit,
        machine, versions and date).
    columns : str, sequence of str or None
        The columns after ``method`` (:func:`resolve_columns`): None or ``"default"`` for the
        narrow :data:`DEFAULT_COLUMNS` (its clearances only when some run defines them),
        ``"long"`` for all, or keys of :data:`COLUMNS`.
    label : str, optional
        The prefix of the LaTeX labels (:func:`table_label`); by default the name of the sweep
        folder (the one holding ``results.csv``).
    results : Path, optional
        The ``results.csv`` to read (its folder's ``sweep.json`` beside it); by default
        ``out / "results.csv"``.

    Returns
    -------
    list of Path
        ``table.md``, ``table.tex``, ``min_separation.png``, ``time_to_destination.png``,
        ``compute_time.png``.

    Raises
    ------
    FileNotFoundError
        Without ``results.csv``.
    UnknownColumnError
        For a column key that is not one of :data:`COLUMNS`.
    ValueError
        When ``results.csv`` holds no run, or no ``scenario`` and ``method`` columns.
    """
    out = Path(out)
    chosen = resolve_columns(columns)
    results = Path(results) if results is not None else out / "results.csv"
    header, rows, sweep = read_sweep_results(results)
    summaries = summarize(rows, sweep.get("time_limit_s"))
    keys = chosen if chosen is not None else _default_columns(summaries)
    out.mkdir(parents=True, exist_ok=True)
    paths = [atomic_write_text(out / "table.md", _markdown(summaries, sweep, keys)),
             atomic_write_text(out / "table.tex", _latex(summaries, sweep, keys,
                                                         results.resolve().parent.name if label is None else label))]
    for key, plot_label, name, log_scale in PLOTS:
        paths.append(_plot(rows, key, plot_label, out / name, log_scale, sweep))
    return paths


__all__ = ["write_tables", "summarize", "shifted_geometric_mean", "is_success", "failed_criteria", "format_fraction",
           "SUCCESS_REQUIRES", "tex_escape", "MAIN_METRICS", "SHIFT_S", "Column", "COLUMNS", "DEFAULT_COLUMNS",
           "LONG_COLUMNS", "COLUMN_PRESETS", "NARROW_MAX_NUMERIC", "UNDEFINED", "std_decimals", "format_value",
           "format_mean_std", "failure_reasons", "resolve_columns", "UnknownColumnError", "table_label",
           "tex_column_spec"]
