"""The experiment runner: one run, or a sweep over scenario x method x seed.

:func:`run_one` builds a method through the registry, flies it with
:func:`fieldctl.simulator.simulate` and computes its metrics; any failure (a solver error, a
simulation error, a method that cannot be built, a run over its time limit) becomes a metrics
row with ``error`` set, never an exception out of the sweep.

:func:`run_sweep` runs the grid in a process pool (spawn start method: workers import the
registry afresh, so only methods registered by :mod:`comparisons.methods` are known there) or on
a Dask distributed cluster, stores each run in the SQLite store of record as soon as it
finishes (:mod:`comparisons.store`), skips what the store already holds from the same code
(:func:`fingerprint`: a row computed by another version of the method, the simulator or the
metrics is recomputed), and exports ``results.csv`` atomically. DEP is computed at export
against the ``none`` run on the same scenario and seed, which the sweep runs when the grid does
not contain it.

Determinism: a run is a function of (scenario, method, seed) alone (the simulator seeds the
initial jitter and the controller's random stream from the seed), so serial, pooled and Dask
sweeps give identical numbers except in the wall-clock columns of
:data:`comparisons.metrics.TIMING_KEYS`. A method whose result depends on the wall clock
(a solver stopped by a time limit that keeps its best incumbent) is deterministic only as far
as its solver is.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import inspect
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fieldctl.errors import RunFailure
from fieldctl.scenario import Scenario, as_scenario
from fieldctl.simulator import simulate

from .methods import build_method, check_method_tables, get_method
from .metrics import METRIC_KEYS, TIMING_KEYS, TrackMetrics, compute_metrics, dep, empty_metrics
from .pool import failure_text, run_tasks
from .store import (NO_FINGERPRINT, STORE_NAME, ResultStore, RunRecord, _version, atomic_write_text, machine_info,
                    provenance, software_versions, write_csv_atomic)

DEFAULT_RUN_TIME_LIMIT_S = 300.0
"""Wall-time limit of one run in a sweep [s]; a run over it is an error row ("timeout")."""

REFERENCE_METHOD = "none"
RESULTS_NAME = "results.csv"
SWEEP_NAME = "sweep.json"


class RunTimeout(RunFailure):
    """A run that went over its wall-time limit."""


class _Deadline:
    """Forwards to a controller or filter and raises :class:`RunTimeout` past a wall-clock deadline.

    The check runs before each call of ``command``/``filter``, so it cannot interrupt one long
    solver call (planners bound their own solve times); it stops a run that keeps going.
    """

    def __init__(self, inner, deadline: float, limit_s: float):
        self._inner = inner
        self._deadline = deadline
        self._limit_s = limit_s

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def _check(self, t):
        if time.perf_counter() > self._deadline:
            raise RunTimeout(f"run exceeded its time limit of {self._limit_s:g} s (wall) at t = {t:.2f} s")

    def reset(self, *args):
        return self._inner.reset(*args)

    def command(self, view):
        self._check(view.t)
        return self._inner.command(view)

    def filter(self, view, u_ref):
        self._check(view.t)
        return self._inner.filter(view, u_ref)


def fly(scenario: Scenario, method: str, seed: int, time_limit_s: float | None = None, *, progress=None,
        sink=None, track=None):
    """Build ``method`` and fly it once (``progress``, ``sink``, ``track``: those of
    :func:`fieldctl.simulator.simulate`).

    Returns ``(log, None, wall_s)``, or ``(None, error text, wall_s)`` on failure, with ``wall_s``
    the wall time spent building and flying. Failures caught: the method cannot be built for the
    scenario ("build: ..."), the simulation raised ("simulation: ..."), the run went over
    ``time_limit_s`` ("timeout: ..."). A planner's ``solve_times`` (if the controller has that
    attribute) are copied to ``log.extra["planner_solve_times_s"]`` and its ``summary()`` (if it
    has one) to ``log.extra["planner_summary"]`` (see
    :data:`comparisons.metrics.PLANNER_SUMMARY_DEFAULTS`).
    """
    start = time.perf_counter()
    try:
        controller, safety_filter = build_method(method, scenario, seed)
    except Exception as exc:  # a method that cannot be built for this scenario is a failed run
        return None, failure_text("build", exc), time.perf_counter() - start
    inner = controller
    if time_limit_s is not None:
        deadline = start + float(time_limit_s)
        controller = _Deadline(controller, deadline, time_limit_s)
        if safety_filter is not None:
            safety_filter = _Deadline(safety_filter, deadline, time_limit_s)
    try:
        log = simulate(scenario, controller, safety_filter, seed=seed, method=method, progress=progress, sink=sink,
                       track=track)
    except RunTimeout as exc:
        return None, f"timeout: {exc}", time.perf_counter() - start
    except Exception as exc:
        return None, failure_text("simulation", exc), time.perf_counter() - start
    solve_times = getattr(inner, "solve_times", None)
    if solve_times is not None:
        log.extra["planner_solve_times_s"] = [float(x) for x in np.ravel(solve_times)]
    summary = getattr(inner, "summary", None)
    if callable(summary):
        try:
            log.extra["planner_summary"] = dict(summary())
        except Exception as exc:  # a broken report is reported, not raised
            log.extra["planner_summary"] = {"planner_error_last": failure_text("planner summary", exc)}
    return log, None, time.perf_counter() - start


def run_one(scenario, method: str, seed: int, *, reference: bool = True, time_limit_s: float | None = None,
            keep_log: bool = True, progress=None, sink=None, stream_metrics: bool | None = None):
    """Fly one method on one scenario with one seed and compute its metrics.

    Parameters
    ----------
    scenario : Scenario or str
        A scenario, or a built-in name / TOML path for :func:`fieldctl.scenario.load_scenario`
        (whose :class:`~fieldctl.scenario.ScenarioError` propagates: bad input, not a failed run;
        so does that of a method table of no registered method,
        :func:`comparisons.methods.check_method_tables`).
    method : str
        A registered method name (:class:`~comparisons.methods.UnknownMethodError` propagates).
    seed : int
    reference : bool
        Also fly ``none`` on the same scenario and seed for DEP (``none`` itself is its own
        reference: DEP 0 when it has conflicts). False leaves DEP NaN (the sweep fills it in).
    time_limit_s : float, optional
        Wall-time limit; a run over it becomes an error row.
    keep_log : bool
        Return the :class:`~fieldctl.simulator.RunLog` (False returns None, for workers).
    progress : callable, optional
        ``progress(t, t_max)`` for the run of ``method`` (not the reference run): the hook of
        :func:`fieldctl.simulator.simulate` (``fieldctl run`` draws its bar with it).
    sink : object, optional
        Streams the run of ``method`` to its files as it goes (:class:`fieldctl.stream.RunFiles`,
        as ``fieldctl run`` does; :func:`fieldctl.simulator.simulate`).
    stream_metrics : bool, optional
        Judge the metrics that need the logged rows as the run goes
        (:class:`comparisons.metrics.track.TrackMetrics`, the simulator's ``track``) instead of
        keeping its full-resolution log, for the method's run and the reference run: memory
        bounded by the swarm size and a chunk of rows, not by the run's length (the returned log
        then holds a thinned copy of the rows and ``track_summary``). The integer, minimum and
        maximum metrics are those of the full log, the sums equal up to rounding. Default: True
        when ``sink`` does not keep the log (its ``keep_log`` False, as
        :class:`fieldctl.stream.RunFiles` by default), else False.

    Returns
    -------
    (RunLog or None, dict)
        The log (None when the run failed before producing one, or with ``keep_log=False``)
        and the metrics of :data:`comparisons.metrics.METRIC_KEYS`; a failed run has every key,
        NaN, and ``error`` set (:func:`fly` lists the failures). A run the simulator stopped
        (a non-finite state) has its metrics up to the stop and the simulator's ``error``.

    Examples
    --------
    >>> log, metrics = run_one("circle-4", "field+cbf", 0, reference=False)
    >>> metrics["los_pairs"], metrics["arrived_fraction"]
    (0, 1.0)
    """
    sc = as_scenario(scenario)
    get_method(method)
    check_method_tables(sc)
    if stream_metrics is None:
        stream_metrics = sink is not None and not getattr(sink, "keep_log", True)
    ref = None
    if reference and method != REFERENCE_METHOD:
        # flown first: its log is freed before the method's run, so that the two are never in memory together
        _, ref = run_one(sc, REFERENCE_METHOD, seed, reference=False, keep_log=False, stream_metrics=stream_metrics)
    track = TrackMetrics(sc) if stream_metrics else None
    log, error, wall = fly(sc, method, seed, time_limit_s, progress=progress, sink=sink, track=track)
    if log is None:
        return None, empty_metrics(error, wall_time_s=wall)
    try:
        metrics = compute_metrics(log, reference=ref)
    except Exception as exc:
        return (log if keep_log else None), empty_metrics(failure_text("metrics", exc), wall_time_s=log.wall_time_s)
    if reference and method == REFERENCE_METHOD:
        metrics["dep"] = dep(metrics["conflicts"], metrics["conflicts"])
        metrics["dep_episodes"] = dep(metrics["conflict_episodes"], metrics["conflict_episodes"])
    return (log if keep_log else None), metrics


# --------------------------------------------------------------------------------------------
# fingerprints
PROJECT_PACKAGES = ("fieldctl", "comparisons", "safety_filter")
"""Top-level packages of this project: imports into them are followed by :func:`source_modules`."""

ENGINE_MODULES = ("fieldctl.simulator", "fieldctl.vehicle", "comparisons.metrics")
"""What flies and measures every method (the simulator's part of a fingerprint)."""

FINGERPRINT_PACKAGES = ("fieldctl", "numpy", "scipy", "casadi", "osqp", "qpsolvers", "daqp", "numba", "control")
"""Distributions whose installed versions are part of a fingerprint: fieldctl and the numerical
packages whose code computes a row."""


@functools.lru_cache(maxsize=None)
def _import_targets(path: str, module: str, is_package: bool) -> frozenset[str]:
    """Absolute names a module's ``import`` statements (anywhere in it, lazy ones in functions
    too) may load: ``from a import b`` names ``a`` and ``a.b`` (b may be a submodule)."""
    tree = ast.parse(Path(path).read_bytes(), filename=path)
    package = module if is_package else module.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                if node.level - 1 > len(parts):
                    continue
                base = parts[:len(parts) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.add(target)
            out.update(f"{target}.{a.name}" for a in node.names if a.name != "*")
    return frozenset(out)


@functools.lru_cache(maxsize=None)
def _module_file(name: str) -> tuple[str, bool] | None:
    """(source file, is a package) of an importable module, or None (not a module, or no .py)."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError, AttributeError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return spec.origin, spec.submodule_search_locations is not None


def source_modules(roots) -> dict[str, str]:
    """Module name -> source file of ``roots`` and of every module of :data:`PROJECT_PACKAGES`
    they import, transitively (and the packages above each, whose ``__init__`` runs on import).
    Imports are read from the source (:mod:`ast`), so a lazy import inside a function counts."""
    found: dict[str, str] = {}
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in found:
            continue
        where = _module_file(name)
        if where is None:
            continue
        found[name] = where[0]
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]
        todo += [t for t in _import_targets(where[0], name, where[1]) if t.split(".")[0] in PROJECT_PACKAGES]
    return found


@functools.lru_cache(maxsize=None)
def module_hash(name: str, path: str) -> str:
    """SHA-256 (16 hex digits) of a module's source bytes, read once per process: the code a
    process runs is the code it imported, so an edit after the first read does not change what
    this process reports (a new process, a new sweep call in a new process, reads it afresh)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _method_module(method: str) -> str:
    """The module that registered ``method`` (its factory's module)."""
    return getattr(get_method(method).build, "__module__", None) or "?"


def fingerprint_parts(scenario: Scenario, method: str) -> dict:
    """What a fingerprint covers (JSON-ready): ``versions`` (of :data:`FINGERPRINT_PACKAGES`),
    ``method_module``, ``sources`` (module -> hash of its source: the method's module and
    :data:`ENGINE_MODULES`, with every module of this project they import, transitively, and
    the method's own :attr:`~comparisons.methods.MethodSpec.sources`) and
    ``options`` (the scenario's ``[methods.<method>]`` table; the whole scenario, every
    ``[methods.*]`` table included, is in the row's key through its digest)."""
    module = _method_module(method)
    sources = source_modules([module, *ENGINE_MODULES])
    outside = get_method(method).sources  # code outside the project the run executes (a policy's module)
    if outside is not None:
        sources.update(outside(scenario))
    if module not in sources:  # a factory whose module find_spec cannot locate (a test's): its file
        try:
            sources[module] = inspect.getsourcefile(get_method(method).build) or ""
        except TypeError:  # no source file at all (built in C, or made at run time)
            sources[module] = ""
    return {
        "versions": {p: _version(p) for p in FINGERPRINT_PACKAGES},
        "method_module": module,
        "sources": {name: (module_hash(name, path) if path else "unknown") for name, path in sorted(sources.items())},
        "options": scenario.methods.get(method),
    }


def fingerprint(scenario: Scenario, method: str) -> tuple[str, dict]:
    """``(fingerprint, parts)``: a 16-hex-digit SHA-256 of :func:`fingerprint_parts`, naming the
    code that computes the row of ``method`` on ``scenario`` in this process."""
    parts = fingerprint_parts(scenario, method)
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16], parts


def changed_parts(old: dict | None, new: dict) -> list[str]:
    """What differs between two fingerprints' parts, for a notice: module names whose source
    changed (or came or went), ``"<package> version"``, ``"options"``; ``["no fingerprint"]``
    for a row stored without one."""
    if not old:
        return ["no fingerprint"]
    out = []
    ov, nv = old.get("versions", {}), new.get("versions", {})
    out += [f"{p} version" for p in sorted(set(ov) | set(nv)) if ov.get(p) != nv.get(p)]
    os_, ns = old.get("sources", {}), new.get("sources", {})
    out += [m for m in sorted(set(os_) | set(ns)) if os_.get(m) != ns.get(m)]
    if old.get("options") != new.get("options"):
        out.append("options")
    return out or ["fingerprint"]


# --------------------------------------------------------------------------------------------
# sweeps
@dataclass(frozen=True)
class Task:
    """One run of a sweep; ``scenario`` travels as the validated object (picklable).

    ``fingerprint`` is the one the sweeping process expects (:func:`fingerprint`); the worker
    computes its own for the row it returns, and that one is stored.
    """

    scenario: Scenario
    digest: str
    method: str
    seed: int
    time_limit_s: float | None
    fingerprint: str = NO_FINGERPRINT

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.scenario.name, self.digest, self.method, self.seed)


def _own_fingerprint(task: Task) -> tuple[str, dict | None]:
    """This process's fingerprint of the task's method, or :data:`NO_FINGERPRINT` when it cannot
    tell (the row is then never reused)."""
    try:
        return fingerprint(task.scenario, task.method)
    except Exception:
        return NO_FINGERPRINT, None


def execute_task(task: Task) -> RunRecord:
    """Run one task and return its row (the function pool and Dask workers execute), under the
    fingerprint of the code this process runs."""
    fp, parts = _own_fingerprint(task)
    _, metrics = run_one(task.scenario, task.method, task.seed, reference=False,
                         time_limit_s=task.time_limit_s, keep_log=False)
    return RunRecord(task.scenario.name, task.digest, task.method, task.seed, metrics,
                     provenance() | {"fingerprint_parts": parts}, fp)


def _crash_record(task: Task, why: str) -> RunRecord:
    """The error row of a task whose worker died or that could not be shipped (``why`` says so)."""
    return RunRecord(task.scenario.name, task.digest, task.method, task.seed,
                     empty_metrics(why), provenance(), task.fingerprint)


def _run_pool(tasks: list[Task], workers: int, sink) -> None:
    """Run ``tasks`` in a spawn process pool of ``workers``, handing each row to ``sink`` as it
    finishes; a worker that dies costs only its own run's row (:mod:`comparisons.pool`)."""
    run_tasks(execute_task, tasks, workers, sink, _crash_record)


def _run_dask(tasks: list[Task], scheduler: str, sink) -> None:
    """Run ``tasks`` on the Dask cluster at ``scheduler``; rows come back to this process."""
    from distributed import Client, as_completed

    with Client(scheduler) as client:
        futures = {}
        for t in tasks:
            futures[client.submit(execute_task, t, pure=False)] = t
        for fut in as_completed(list(futures)):
            try:
                sink(fut.result())
            except Exception as exc:  # the worker died or the task could not be shipped
                sink(_crash_record(futures[fut], "worker crashed: " + failure_text("dask", exc)))


def notice(text: str) -> None:
    """One line on stderr about what a sweep reuses or recomputes."""
    print(f"fieldctl: {text}", file=sys.stderr, flush=True)


def _with_dep(records: list[RunRecord]) -> list[RunRecord]:
    """Fill DEP (pairs and episodes) from the ``none`` row of the same scenario (digest) and seed."""
    ref = {(r.scenario, r.scenario_digest, r.seed): r.metrics
           for r in records if r.method == REFERENCE_METHOD and r.metrics.get("error") is None}
    for r in records:
        if r.metrics.get("error") is None:
            base = ref.get((r.scenario, r.scenario_digest, r.seed), {})
            r.metrics["dep"] = dep(r.metrics["conflicts"], base.get("conflicts"))
            r.metrics["dep_episodes"] = dep(r.metrics["conflict_episodes"], base.get("conflict_episodes"))
    return records


def export_results(store: ResultStore, keys: list[tuple[str, str, str, int, str]], path: Path,
                   reference_keys: list[tuple[str, str, str, int, str]] = ()) -> Path:
    """Write ``results.csv`` for the rows ``keys`` (:attr:`RunRecord.store_key`, in that order)
    from the store, atomically; DEP against the ``none`` rows among ``keys`` and
    ``reference_keys`` (the rows of other fingerprints in the store are not looked at).

    Columns: scenario, method, seed, then every key of :data:`METRIC_KEYS` (every method has
    every column; undefined values are empty cells).
    """
    by_key = {r.store_key: r for r in store.records()}
    chosen = {k: by_key[k] for k in [*keys, *reference_keys] if k in by_key}
    _with_dep(list(chosen.values()))
    rows = [{"scenario": r.scenario, "method": r.method, "seed": r.seed} | r.metrics
            for r in (chosen.get(k) for k in keys) if r is not None]
    return write_csv_atomic(path, ["scenario", "method", "seed", *METRIC_KEYS], rows)


def plan_reuse(keys: list, print_of, stored: dict, force: bool, rerun_errors: bool, where: Path,
               noun: str = "runs", match: str = "scenario, method, seed") -> tuple[set, dict]:
    """Which stored rows a resumed sweep reuses and which it computes; announced on stderr.

    A row is reused only when one stored under the same key has this process's fingerprint (the
    same code), unless ``force`` (every row is recomputed) or ``rerun_errors`` (rows that ended
    in an error are). Rows stored by other code, or without a fingerprint, are recomputed, and
    the notice names the modules that changed since the closest stored version.

    Parameters
    ----------
    keys : list of tuple
        The rows of this call (:attr:`RunRecord.key`).
    print_of : callable
        ``key -> (fingerprint, parts)`` of the code in this process (:func:`fingerprint`).
    stored : dict
        :meth:`ResultStore.stored_fingerprints` of the store.
    force, rerun_errors : bool
        The command line's ``--force`` and ``--rerun-errors``.
    where : Path
        The store, named in the notices.
    noun, match : str
        What the rows are called and what their keys match on, for the notices.

    Returns
    -------
    tuple of (set, dict)
        The keys to compute, and key -> :attr:`RunRecord.store_key` of each reused row.
    """
    pending, chosen = set(), {}
    reused = reused_errors = forced = rerun = unprinted = other = 0
    changed: set[str] = set()
    for key in keys:
        fp, parts = print_of(key)
        rows = stored.get(key, {})
        if fp != NO_FINGERPRINT and fp in rows:
            failed = rows[fp][0] is not None
            if force:
                forced += 1
            elif rerun_errors and failed:
                rerun += 1
            else:
                reused += 1
                reused_errors += failed
                chosen[key] = (*key, fp)
                continue
        elif rows:
            if set(rows) == {NO_FINGERPRINT}:
                unprinted += 1
            else:
                other += 1  # what changed since the closest stored version of this row
                changed.update(min((changed_parts(p, parts) for f, (_, p) in rows.items() if f != NO_FINGERPRINT),
                                   key=len))
        pending.add(key)
    if reused:
        errs = (f"; {reused_errors} of them ended in error (--rerun-errors recomputes those)"
                if reused_errors else "")
        notice(f"{where}: reusing {reused} of {len(keys)} {noun} stored by the same code ({match} and "
               f"fingerprint match){errs}; --force recomputes every {noun[:-1]}")
    if other:
        names = sorted(changed)
        what = ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")
        notice(f"{where}: {other} stored {noun} were computed by other code (changed: {what}): recomputed")
    if unprinted:
        notice(f"{where}: {unprinted} stored {noun} have no fingerprint (stored before fingerprints, schema 1): "
               "treated as stale and recomputed")
    if forced:
        notice(f"{where}: recomputing {forced} stored {noun} (--force)")
    if rerun:
        notice(f"{where}: recomputing {rerun} stored {noun} that ended in error (--rerun-errors)")
    return pending, chosen


def run_sweep(scenarios: list, methods: list[str], seeds: int, out: Path, workers: int = 2,
              scheduler: str | None = None, progress: bool = True,
              time_limit_s: float | None = DEFAULT_RUN_TIME_LIMIT_S, force: bool = False,
              rerun_errors: bool = False, tables: bool = False, columns=None) -> Path:
    """Run scenario x method x seed, store every run as it finishes, export ``results.csv``
    (and, with ``tables``, the tables and plots of ``fieldctl compare``).

    Parameters
    ----------
    scenarios : list of str or Scenario
        Built-in names, TOML paths or Scenario objects.
    methods : list of str
        Registered method names; ``none`` is run as well (for DEP) but exported only if listed.
    seeds : int
        Seeds 0 ... seeds - 1.
    out : Path
        The sweep directory: ``results.sqlite`` (the store of record), ``results.csv`` and
        ``sweep.json`` (grid, time limit, machine, versions, date: read by the tables).
    workers : int
        Processes of the pool; 1 runs in this process (no pool). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler: the cluster runs the sweep instead.
    progress : bool
        A tqdm progress bar on stderr.
    time_limit_s : float or None
        Wall-time limit per run (:data:`DEFAULT_RUN_TIME_LIMIT_S`); None for none.
    force : bool
        Recompute every run, even those stored under the current fingerprint (``--force``).
    rerun_errors : bool
        Recompute the stored runs of the current fingerprint that ended in error
        (``--rerun-errors``), e.g. with a larger time limit.
    tables : bool
        Also write what ``fieldctl compare`` writes beside ``results.csv``: ``table.md``,
        ``table.tex`` and the plots (:func:`comparisons.tables.write_tables`), and the constraint
        report (:func:`comparisons.constraints.write_constraints`).
    columns : str, sequence of str or None
        The table's columns (``--columns``; :func:`comparisons.tables.resolve_columns`).

    Returns
    -------
    Path
        ``out / "results.csv"``.

    Notes
    -----
    A run is identified by (scenario name, scenario digest, method, seed) and the code that
    computed it by its :func:`fingerprint`. A second call reuses a stored row only when both
    match, and says on stderr how many it reuses; a row of another fingerprint (the method, the
    simulator, the metrics or a package changed since), or of none (a schema-1 store), is
    recomputed, and stderr says how many and what changed. A failed run (an error row) is a
    result too and is reused like the others unless ``rerun_errors``. Rows of other
    fingerprints are kept in the store; ``results.csv`` holds this call's. Repeated scenarios
    or methods run once.

    Examples
    --------
    >>> import csv, tempfile
    >>> out = Path(tempfile.mkdtemp())
    >>> results = run_sweep(["circle-4"], ["field"], 1, out, workers=1, progress=False)
    >>> [(r["method"], r["seed"]) for r in csv.DictReader(open(results))]
    [('field', '0')]
    >>> _ = run_sweep(["circle-4"], ["field"], 1, out, workers=1, progress=False, tables=True)
    >>> sorted(p.name for p in out.glob("table.*"))
    ['table.md', 'table.tex']
    """
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds: must be a whole number >= 1, got {seeds!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: must be a whole number >= 1, got {workers!r}")
    if time_limit_s is not None and not time_limit_s > 0:
        raise ValueError(f"time_limit_s: must be > 0 or None, got {time_limit_s!r}")
    if not scenarios:
        raise ValueError("scenarios: must name at least one scenario")
    if not methods:
        raise ValueError("methods: must name at least one method")
    for m in methods:
        get_method(m)
    methods = list(dict.fromkeys(methods))
    scs = [as_scenario(s) for s in scenarios]
    for sc in scs:  # a misspelled [methods.<name>] table is bad input: refused before anything is written
        check_method_tables(sc)
    digests = [s.digest() for s in scs]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    run_methods = methods + ([REFERENCE_METHOD] if REFERENCE_METHOD not in methods else [])
    prints = {}  # (digest, method) -> (fingerprint, parts) of the code in this process
    for sc, dg in zip(scs, digests):
        for m in run_methods:
            prints.setdefault((dg, m), fingerprint(sc, m))
    tasks = list({t.key: t for t in (Task(sc, dg, m, seed, time_limit_s, prints[(dg, m)][0])
                                     for sc, dg in zip(scs, digests)
                                     for seed in range(seeds) for m in run_methods)}.values())

    store_path = out / STORE_NAME
    with ResultStore(store_path) as store:
        if store.migrated_rows:
            notice(f"{store_path}: migrated from store schema 1; its {store.migrated_rows} stored runs have no "
                    "fingerprint and are never reused")
        todo, chosen = plan_reuse([t.key for t in tasks], lambda key: prints[(key[1], key[2])],
                                  store.stored_fingerprints(), force, rerun_errors, store_path)
        pending = [t for t in tasks if t.key in todo]
        expected = {t.key: t.fingerprint for t in pending}
        mismatched = []
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=len(tasks), initial=len(tasks) - len(pending), file=sys.stderr,
                       desc="runs", unit="run", dynamic_ncols=True)

        def sink(record: RunRecord) -> None:
            store.insert(record, replace=force or rerun_errors)
            chosen[record.key] = record.store_key
            if record.fingerprint != expected.get(record.key):
                mismatched.append(record.key)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"{record.scenario} {record.method} seed {record.seed}", refresh=False)

        try:
            if scheduler is not None:
                _run_dask(pending, scheduler, sink)
            elif workers == 1 or len(pending) <= 1:
                for t in pending:
                    sink(execute_task(t))
            else:
                _run_pool(pending, min(workers, len(pending)), sink)
        finally:
            if bar is not None:
                bar.close()
        if mismatched:
            notice(f"{store_path}: {len(mismatched)} runs were computed by code whose fingerprint differs from "
                    "this process's (a source file changed during the sweep, or a worker runs other code); they "
                    "are stored under the worker's fingerprint and exported, and the next call recomputes them")
        export_keys = [chosen[t.key] for t in tasks if t.method in methods and t.key in chosen]
        reference_keys = [chosen[t.key] for t in tasks if t.method == REFERENCE_METHOD and t.key in chosen]
        path = export_results(store, export_keys, out / RESULTS_NAME, reference_keys)

    sweep = {
        "scenarios": [{"name": s.name, "digest": d, "uav_count": s.count, "protection_radius": s.protection_radius,
                       "protection_height": s.protection_height} for s, d in zip(scs, digests)],
        "methods": methods,
        "seeds": seeds,
        "time_limit_s": time_limit_s,
        "fingerprints": [{"scenario": s.name, "digest": d, "method": m, "fingerprint": prints[(d, m)][0]}
                         for s, d in zip(scs, digests) for m in run_methods],
        "timing_columns": list(TIMING_KEYS),
        "versions": software_versions(),
        "machine": machine_info(),
        "finished_at": provenance()["finished_at"],
    }
    atomic_write_text(out / SWEEP_NAME, json.dumps(sweep, indent=2) + "\n")
    if tables:
        from .constraints import write_constraints  # the tables read what this function wrote
        from .tables import write_tables

        write_tables(out, columns)
        write_constraints(out)
    return path


__all__ = ["run_one", "run_sweep", "fly", "execute_task", "export_results", "Task", "RunTimeout",
           "fingerprint", "fingerprint_parts", "source_modules", "changed_parts", "ENGINE_MODULES",
           "FINGERPRINT_PACKAGES", "PROJECT_PACKAGES",
           "DEFAULT_RUN_TIME_LIMIT_S", "REFERENCE_METHOD", "RESULTS_NAME", "SWEEP_NAME"]
