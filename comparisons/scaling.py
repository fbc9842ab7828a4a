"""The scaling study: each method's compute time per step against the number of UAVs.

The paper's Fig. 4 argues that centralized planners (MILP, NLP) blow up with the number of
UAVs while decentralized methods stay near-linear. :func:`run_scaling` measures that on
``circle-N`` (N UAVs on a circle flying to antipodal points, every pair meeting near the centre,
so the neighbour density and the conflict count grow with N) and writes ``scaling.csv``, a
log-log ``scaling.png`` and ``scaling_margins.png``.

Which limit binds first: every run's ``margin_<limit>_min_norm`` (the tightest margin to each
limit of :data:`comparisons.metrics.MARGIN_LIMITS` over the limit's range, docs/design.md,
"Margins") is computed from the run's log after the timed run (:func:`comparisons.metrics.margins`;
no second simulation, the separation from the simulator's own record), and ``scaling.csv`` adds
per method and N the minimum over the seeds, ``tightest_<limit>_min_norm``, and the limit with
the smallest, ``binding_limit``. ``scaling_margins.png`` has one panel per method, a line per
limit of the tightest normalised margin against N, the violated region (below 0) shaded: the
line that reaches 0 first as N grows is the constraint that gives out first.

What is timed: per simulation step, the wall time of the method's controller and safety filter
(the simulator's ``controller_time_s + filter_time_s``; the vehicle integration, identical for
every method, is left out). A planner that solves inside ``command`` is timed in full; one that
plans in ``reset`` is timed through its ``solve_times``.

Limits: a method stops growing N once a run at some N goes over either stated limit, and the
CSV says so: ``over run limit`` when the run's wall time passed ``time_limit_s`` (the run is
stopped there, :func:`comparisons.runner.fly`), ``over solve limit`` when one solve (a planner's
solve time, or for a method without ``solve_times`` one step's compute time) passed
``solve_limit_s``. Larger N of that method are rows with status ``skipped``. A run that fails
otherwise (``error``) also stops the method, since a larger N is not expected to do better.
Timing on a shared machine is noisy; ``workers=1`` (the default) keeps runs from competing.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from fieldctl.scenario import circle_scenario

from .methods import get_method
from .metrics import MARGIN_LIMITS, margins
from .pool import TaskPool
from .runner import fly
from .store import write_csv_atomic

DEFAULT_TIME_LIMIT_S = 120.0
"""Per-run wall-time limit of the scaling study [s]."""

DEFAULT_SOLVE_LIMIT_S = 10.0
"""Per-solve wall-time limit of the scaling study [s]."""

COLUMNS = ("method", "uav_count", "seed", "status", "error", "steps", "sim_time_s", "wall_time_s",
           "step_ms_mean", "step_ms_p50", "step_ms_p99", "step_ms_max", "us_per_uav_step_p50", "planner_solves",
           "planner_solve_max_s", "solve_max_s", "arrived_fraction",
           *[f"margin_{lim}_min_norm" for lim in MARGIN_LIMITS],
           *[f"tightest_{lim}_min_norm" for lim in MARGIN_LIMITS], "binding_limit")
"""Columns of ``scaling.csv``; times per step are controller + filter wall time. Margins: the
run's ``margin_<limit>_min_norm`` (:func:`comparisons.metrics.margins`), ``tightest_<limit>_min_norm``
its minimum over the runs of the same method and N, ``binding_limit`` the limit with the smallest
of those (empty when none is defined)."""

STATUSES = ("ok", "over run limit", "over solve limit", "error", "skipped")


def scaling_run(method: str, n: int, seed: int, time_limit_s: float, solve_limit_s: float,
                t_max_s: float | None = None, overrides: dict | None = None) -> dict:
    """Fly ``method`` on ``circle-n`` once and return its row of ``scaling.csv``.

    A method that registers a ``solve_limit`` (the centralized planners:
    :class:`comparisons.methods.MethodSpec`) gets the study's per-solve limit as its own solver
    limit (IPOPT's CPU time, HiGHS's time limit) and one solve round per plan, so that a solve that would take
    longer stops at the limit and shows as over it, instead of being cut short by the planner's
    default limit and looking fast (the growth of paper Fig. 4 must show). ``overrides`` (TOML
    tables, :meth:`fieldctl.scenario.Scenario.with_overrides`: the command line's ``--set``) are
    applied last, over those limits and ``t_max_s``.
    """
    sc = circle_scenario(n)
    limit = get_method(method).solve_limit  # the planners' own names for "one solve, at most s seconds"
    if limit is not None:
        sc = dataclasses.replace(sc, methods={method: limit(solve_limit_s)})
    if t_max_s is not None:
        sc = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, t_max=float(t_max_s)))
    if overrides:
        sc = sc.with_overrides(**overrides)
    log, error, wall = fly(sc, method, seed, time_limit_s)
    row = {c: float("nan") for c in COLUMNS}
    row.update(method=method, uav_count=n, seed=seed, error=error, wall_time_s=wall)
    if log is None:
        row["status"] = "over run limit" if error.startswith("timeout") else "error"
        return row
    ctrl = np.asarray(log.controller_time_s, float)
    filt = np.asarray(log.filter_time_s, float)
    step = ctrl + (filt if len(filt) == len(ctrl) else 0.0)
    solves = log.extra.get("planner_solve_times_s")
    solve_max = float(np.max(solves)) if solves else (float(step.max()) if step.size else float("nan"))
    row.update(steps=log.steps, sim_time_s=float(log.t[-1]), wall_time_s=float(log.wall_time_s),
               planner_solves=len(solves) if solves else 0,
               planner_solve_max_s=float(np.max(solves)) if solves else float("nan"), solve_max_s=solve_max,
               arrived_fraction=float(np.mean(np.isfinite(log.arrival_time))))
    mar = margins(log)  # post-processing of the log, after the timed run (log.separation: no re-scan)
    row.update({f"margin_{lim}_min_norm": mar[f"{lim}_min_norm"] for lim in MARGIN_LIMITS})
    if step.size:
        row.update(step_ms_mean=float(step.mean() * 1e3), step_ms_p50=float(np.percentile(step, 50) * 1e3),
                   step_ms_p99=float(np.percentile(step, 99) * 1e3),
                   step_ms_max=float(step.max() * 1e3), us_per_uav_step_p50=float(np.percentile(step, 50) / n * 1e6))
    if log.error is not None:
        row.update(status="error", error=log.error)
    elif solve_max >= 0.98 * solve_limit_s:
        row.update(status="over solve limit",
                   error=f"a solve took {solve_max:.3g} s, over the per-solve limit of {solve_limit_s:g} s")
    elif log.wall_time_s > time_limit_s:
        row.update(status="over run limit",
                   error=f"the run took {log.wall_time_s:.3g} s, over the per-run limit of {time_limit_s:g} s")
    else:
        row["status"] = "ok"
    return row


def _scaling_task(args) -> dict:
    return scaling_run(*args)


def _crash_row(args, why: str) -> dict:
    """The ``error`` row of a run whose worker died (``why`` says so)."""
    method, n, seed = args[:3]
    row = {c: float("nan") for c in COLUMNS}
    row.update(method=method, uav_count=n, seed=seed, status="error", error=why)
    return row


def _skipped(method: str, n: int, seed: int, at: int, status: str) -> dict:
    row = {c: float("nan") for c in COLUMNS}
    row.update(method=method, uav_count=n, seed=seed, status="skipped",
               error=f"not run: {status} at N = {at}")
    return row


def tightest_margins(rows: list[dict], method: str, n: int) -> dict:
    """The tightest normalised margin per limit of ``method`` at ``n`` UAVs.

    Parameters
    ----------
    rows : list of dict
        Rows of ``scaling.csv`` (:func:`scaling_run`).
    method : str
        The method.
    n : int
        The number of UAVs.

    Returns
    -------
    dict
        ``tightest_<limit>_min_norm``: the minimum of ``margin_<limit>_min_norm`` over the rows of
        that method and N with a finite value (NaN without any: skipped, errors, a limit that
        does not apply); ``binding_limit``: the limit with the smallest of them (None without
        any).
    """
    out: dict = {}
    for lim in MARGIN_LIMITS:
        v = [float(r.get(f"margin_{lim}_min_norm", math.nan)) for r in rows
             if r["method"] == method and r["uav_count"] == n]
        v = [x for x in v if math.isfinite(x)]
        out[f"tightest_{lim}_min_norm"] = min(v) if v else float("nan")
    finite = {lim: out[f"tightest_{lim}_min_norm"] for lim in MARGIN_LIMITS
              if math.isfinite(out[f"tightest_{lim}_min_norm"])}
    out["binding_limit"] = min(finite, key=finite.__getitem__) if finite else None
    return out


def _save_margin_plot(rows: list[dict], path: Path) -> Path:
    """``scaling_margins.png``: one panel per method, the tightest normalised margin per limit
    (``tightest_<limit>_min_norm``) against N, the violated region (below 0) shaded."""
    from matplotlib.figure import Figure

    from fieldctl.plots import save_figure

    methods = list(dict.fromkeys(r["method"] for r in rows))
    ncols = min(3, max(1, len(methods)))
    nrows = max(1, math.ceil(len(methods) / ncols))
    fig = Figure(figsize=(4.2 * ncols, 3.4 * nrows + 0.8), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    colors = [f"C{i}" for i in range(10)] + ["k", "darkgoldenrod", "darkviolet"]
    cmap = dict(zip(MARGIN_LIMITS, colors))
    shown: dict = {}
    for ax, m in zip(axes.flat, methods):
        ns = sorted({r["uav_count"] for r in rows if r["method"] == m})
        tight = {n: tightest_margins(rows, m, n) for n in ns}
        vals = []
        for lim in MARGIN_LIMITS:
            pts = [(n, tight[n][f"tightest_{lim}_min_norm"]) for n in ns
                   if math.isfinite(tight[n][f"tightest_{lim}_min_norm"])]
            if pts:
                x, y = zip(*pts)
                shown[lim] = ax.plot(x, y, "o-" if lim in MARGIN_LIMITS[:10] else "s--", ms=4,
                                     color=cmap.get(lim, "0.5"), label=lim)[0]
                vals += y
        lo, hi = min([0.0, *vals]), max([0.0, *vals])
        pad = 0.08 * ((hi - lo) or 1.0)
        ax.axhspan(lo - pad, 0.0, color="tab:red", alpha=0.12, lw=0, zorder=0)
        ax.axhline(0.0, color="tab:red", lw=0.8)
        ax.set_ylim(lo - pad, hi + pad)
        if ns:
            ax.set_xscale("log", base=2)
            ax.set_xticks(ns, [str(n) for n in ns])
        if not vals:
            ax.text(0.5, 0.5, "no run finished", transform=ax.transAxes, ha="center")
        ax.set_title(m, fontsize=10)
        ax.set_xlabel("number of UAVs N (circle-N)", fontsize=8)
        ax.set_ylabel("tightest margin / range", fontsize=8)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(methods):]:
        ax.set_axis_off()
    if shown:
        fig.legend(handles=list(shown.values()), loc="outside lower center", ncols=min(7, len(shown)), fontsize=8)
    fig.suptitle("Tightest normalised margin per limit vs N (min over seeds; below 0: violated)", fontsize=10)
    return save_figure(fig, path)


def _save_plot(rows: list[dict], path: Path, time_limit_s: float, solve_limit_s: float) -> Path:
    from matplotlib.figure import Figure

    from fieldctl.plots import save_figure

    fig = Figure(figsize=(6.5, 4.5), layout="constrained")
    ax = fig.add_subplot()
    methods = list(dict.fromkeys(r["method"] for r in rows))
    all_n = []
    for m in methods:
        ns, t50, t99, bad_n, bad_t = [], [], [], [], []
        for n in sorted({r["uav_count"] for r in rows if r["method"] == m}):
            rs = [r for r in rows if r["method"] == m and r["uav_count"] == n and math.isfinite(r["step_ms_mean"])]
            if not rs:
                continue
            # the mean over all steps: a planner's cost is its re-plan steps, which p50 would hide
            med = float(np.median([r["step_ms_mean"] for r in rs]))
            if all(r["status"] == "ok" for r in rs):
                ns.append(n)
                t50.append(med)
                t99.append(float(np.median([r["step_ms_p99"] for r in rs])))
            else:
                bad_n.append(n)
                bad_t.append(med)
        all_n += ns + bad_n
        line, = ax.plot(ns, t50, "o-", label=m)
        if ns:
            ax.fill_between(ns, t50, t99, color=line.get_color(), alpha=0.15)
        if bad_n:
            ax.plot(bad_n, bad_t, "x", color=line.get_color(), ms=9, mew=2)
    if all_n:
        lo, hi = min(all_n), max(all_n)
        ok = [(r["uav_count"], r["step_ms_mean"]) for r in rows
              if r["status"] == "ok" and math.isfinite(r["step_ms_mean"])]
        if ok and hi > lo:
            n0, t0 = min(ok)
            ax.plot([lo, hi], [t0 * lo / n0, t0 * hi / n0], "k:", lw=1, label="linear in N")
    if all_n:
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no run finished within the limits", transform=ax.transAxes, ha="center")
    ax.set_xlabel("number of UAVs N (circle-N)")
    ax.set_ylabel("compute time per step [ms] (mean, band to p99)")
    ax.set_title(f"Compute time per step vs N (x: over a limit; per run {time_limit_s:g} s, "
                 f"per solve {solve_limit_s:g} s)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def run_scaling(methods: list[str], sizes: list[int], out: Path, seeds: int = 1,
                time_limit_s: float = DEFAULT_TIME_LIMIT_S, workers: int = 1,
                solve_limit_s: float = DEFAULT_SOLVE_LIMIT_S, t_max_s: float | None = None,
                progress: bool = True, overrides: dict | None = None) -> Path:
    """Time each method against N on ``circle-N``; write ``scaling.csv``, ``scaling.png`` and
    ``scaling_margins.png``.

    Parameters
    ----------
    methods : list of str
        Registered method names.
    sizes : list of int
        Numbers of UAVs (each >= 2), run in increasing order.
    out : Path
        Output directory.
    seeds : int
        Seeds 0 ... seeds - 1 per size.
    time_limit_s, solve_limit_s : float
        The per-run and per-solve wall-time limits (see the module docstring).
    workers : int
        Parallel processes (methods run side by side; sizes of one method in order). 1 runs in
        this process.
    t_max_s : float, optional
        Cap on the simulated time of each run (default: the scenario's own time limit, which
        lets every pair meet near the centre).
    progress : bool
        A tqdm progress bar on stderr.
    overrides : dict, optional
        TOML tables applied to every ``circle-N`` last (:func:`scaling_run`; the command line's
        ``--set``), e.g. ``{"simulation": {"t_max": 30.0}, "methods": {"cbf": {"eps_abs": 1e-6}}}``.

    Returns
    -------
    Path
        ``out / "scaling.csv"`` (rewritten atomically after every finished size).
    """
    if not methods:
        raise ValueError("methods: must name at least one method")
    for m in methods:
        get_method(m)
    sizes = sorted(dict.fromkeys(int(n) for n in sizes))
    if not sizes or sizes[0] < 2:
        raise ValueError(f"sizes: must be whole numbers >= 2, got {sizes!r}")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds: must be a whole number >= 1, got {seeds!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: must be a whole number >= 1, got {workers!r}")
    for name, v in (("time_limit_s", time_limit_s), ("solve_limit_s", solve_limit_s)):
        if not (isinstance(v, (int, float)) and v > 0):
            raise ValueError(f"{name}: must be a number > 0, got {v!r}")
    for n in sizes if overrides else ():  # a ScenarioError before anything is written
        circle_scenario(n).with_overrides(**overrides)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "scaling.csv"
    methods = list(dict.fromkeys(methods))
    rows: list[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(methods) * len(sizes) * seeds, file=sys.stderr, desc="scaling", unit="run",
                   dynamic_ncols=True)

    def finish(method: str, idx: int, size_rows: list[dict]) -> bool:
        """Record one size's rows; True if the method may grow to the next size."""
        rows.extend(sorted(size_rows, key=lambda r: r["seed"]))
        if bar is not None:
            bar.update(len(size_rows))
        stop = next((r for r in size_rows if r["status"] != "ok"), None)
        if stop is not None:
            for n in sizes[idx + 1:]:
                rows.extend(_skipped(method, n, s, sizes[idx], stop["status"]) for s in range(seeds))
            if bar is not None:
                bar.update(len(sizes[idx + 1:]) * seeds)
        _write(rows, csv_path, methods)
        return stop is None

    def tasks(method, idx):
        return [(method, sizes[idx], s, time_limit_s, solve_limit_s, t_max_s, overrides) for s in range(seeds)]

    try:
        if workers == 1:
            for m in methods:
                for idx in range(len(sizes)):
                    if not finish(m, idx, [_scaling_task(t) for t in tasks(m, idx)]):
                        break
        else:
            with TaskPool(_scaling_task, workers, _crash_row) as pool:
                queue = list(methods)
                running: set[tuple[str, int]] = set()
                partial: dict[tuple[str, int], list[dict]] = {}

                def launch(method, idx):
                    running.add((method, idx))
                    partial[(method, idx)] = []
                    for t in tasks(method, idx):
                        pool.submit(t)

                while queue and len(running) < workers:
                    launch(queue.pop(0), 0)
                for (method, n, *_), row in pool.completed():
                    idx = sizes.index(n)
                    partial[(method, idx)].append(row)
                    if len(partial[(method, idx)]) < seeds:
                        continue
                    running.discard((method, idx))
                    grow = finish(method, idx, partial.pop((method, idx)))
                    if grow and idx + 1 < len(sizes):
                        launch(method, idx + 1)
                    elif queue:
                        launch(queue.pop(0), 0)
    finally:
        if bar is not None:
            bar.close()
    _write(rows, csv_path, methods)
    _save_plot(rows, out / "scaling.png", time_limit_s, solve_limit_s)
    _save_margin_plot(rows, out / "scaling_margins.png")
    return csv_path


def _write(rows: list[dict], path: Path, methods: list[str]) -> None:
    order = {m: i for i, m in enumerate(methods)}
    rows_sorted = sorted(rows, key=lambda r: (order[r["method"]], r["uav_count"], r["seed"]))
    for r in rows_sorted:
        r.update(tightest_margins(rows_sorted, r["method"], r["uav_count"]))
    write_csv_atomic(path, list(COLUMNS), rows_sorted)


__all__ = ["run_scaling", "scaling_run", "tightest_margins", "COLUMNS", "STATUSES", "DEFAULT_TIME_LIMIT_S",
           "DEFAULT_SOLVE_LIMIT_S"]
