"""The ``fieldctl`` command line. It sits on top of every package and may import all of them.

Sub-commands::

    fieldctl run SCENARIO --method NAME --out DIR [--seed S] [--plot [--animate]] [--set KEY=VALUE ...]
                 [--progress | --no-progress]
    fieldctl compare --scenarios A,B --methods M1,M2 --seeds K --out DIR [--workers W] [--scheduler ADDR]
                     [--time-limit S] [--rerun-errors] [--force] [--set KEY=VALUE ...] [--columns KEY,...]
    fieldctl table RESULTS.csv [--columns KEY,...] [--out DIR] [--label NAME]
    fieldctl crosscheck [--checks mvp,orca,tcas,planners] [--long] [--out DIR]
    fieldctl scaling --methods M1,M2 --sizes 2,4,8 --out DIR [--seeds K] [--time-limit S] [--workers W]
                     [--set KEY=VALUE ...]
    fieldctl encounters --n 10000 --method M[,M2] --seed S --out DIR [--workers W] [--rerun-errors] [--force]
                        [--set KEY=VALUE ...]
    fieldctl scenarios
    fieldctl methods

``--set KEY=VALUE`` (repeatable) changes one key of the scenario as its TOML file would
(:func:`fieldctl.scenario.override_tables`, :meth:`fieldctl.scenario.Scenario.with_overrides`):
``--set simulation.t_max=60 --set methods.cbf.solver=osqp``, built-in scenarios included; the
encounter study takes the keys of its template scenario (:data:`ENCOUNTER_SET_KEYS`). An
``--out`` folder is created and probed with a temporary file once every other argument is
checked; one that cannot be created or written (or ``--out ''``) is a usage error.

Every error a user can cause (an unknown scenario, method or option, a bad number) prints one
line ``fieldctl: error: ...`` naming what was wrong and what is allowed, and exits with code 2,
before anything is written. A run that fails while flying (a solver error, a non-finite state)
still writes its ``metrics.json`` with the ``error`` key and exits with code 1. A run that
completes exits with code 0 whatever it measured: a run that loses separation or enters an
obstacle is a valid measurement, and its summary line gives the verdict (``success``, or the
success criteria it failed, those of the comparison tables: :func:`comparisons.tables.failed_criteria`).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path

from .errors import UserError
from .scenario import VARIANTS, ScenarioError, builtin_names, load_scenario, override_tables


class UsageError(UserError):
    """A command-line value that is not allowed."""


def _csv_list(text: str, what: str) -> list[str]:
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t for t in items):
        raise UsageError(f"--{what}: expected a comma-separated list without empty items, got {text!r}")
    if len(set(items)) != len(items):
        raise UsageError(f"--{what}: an item is repeated in {text!r}")
    return items


def _int(text, what: str, lo: int, hi: int | None = None) -> int:
    try:
        value = int(text)
    except (TypeError, ValueError):
        raise UsageError(f"--{what}: expected a whole number, got {text!r}") from None
    if value < lo or (hi is not None and value > hi):
        raise UsageError(f"--{what}: must be between {lo} and {hi if hi is not None else 'any'}, got {value}")
    return value


def _out_dir(text: str) -> Path:
    """The ``--out`` folder, created and checked writable, or :class:`UsageError` naming it and why.

    Called once every other argument is checked, before any work: the folder (and any missing
    parent) is created and a temporary file is written in it and removed. When that fails, the
    folders it created are removed again, so a refused ``--out`` leaves nothing behind. An empty
    ``--out`` is refused (it would write into the current folder, over its files).
    """
    if not text.strip():
        raise UsageError(f"--out {text!r}: must name a folder (--out . for the current one)")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise UsageError(f"--out {text!r}: exists and is not a directory")
    missing = [p for p in (path, *path.parents) if not p.exists()]
    stage = "cannot create the folder"
    try:
        path.mkdir(parents=True, exist_ok=True)
        stage = "cannot write in the folder"
        fd, probe = tempfile.mkstemp(prefix=".fieldctl-probe-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        for p in missing:  # deepest first: only the folders made here
            try:
                p.rmdir()
            except OSError:
                pass
        why = exc.strerror or type(exc).__name__
        blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
        if blocking is not None:
            why = f"{str(blocking)!r} is a file, not a folder"
        raise UsageError(f"--out {text!r}: {stage}: {why}") from None
    return path


SET_HELP = ("change one key of the scenario, as in its TOML file (repeatable): a dotted KEY into the scenario "
            "schema and a TOML VALUE, a bare word being a string, e.g. --set simulation.t_max=60 "
            "--set methods.cbf.solver=osqp --set faults.latency_s=0.5; checked like the file (a bad key or value "
            "is a usage error naming the allowed ones), before anything runs")


ENCOUNTER_SET_KEYS = ("simulation.dt, envelope.*, airframe.*, separation.*, field.*, faults.* but faults.losses, "
                      "methods.*")
"""The ``--set`` keys of ``fieldctl encounters`` (of the study's template scenario)."""


def _encounter_overrides(tables: dict) -> dict:
    """``tables`` if every key is one of :data:`ENCOUNTER_SET_KEYS`, else :class:`UsageError`."""
    allowed = ("simulation", "envelope", "airframe", "separation", "field", "faults", "methods")
    for key, value in tables.items():
        if key not in allowed:
            bad = key
        elif key == "simulation" and isinstance(value, dict):
            bad = next((f"simulation.{k}" for k in sorted(value) if k != "dt"), None)
        elif key == "simulation":
            bad = key
        else:
            bad = "faults.losses" if key == "faults" and isinstance(value, dict) and "losses" in value else None
        if bad:
            raise UsageError(f"{bad}: not a key of the encounter study, which draws each encounter's UAVs, start "
                             f"and time limit; allowed: {ENCOUNTER_SET_KEYS}")
    return tables


def _overrides(args) -> dict:
    """The ``--set`` options as nested TOML tables (:func:`fieldctl.scenario.override_tables`)."""
    try:
        return override_tables(args.set or [])
    except ScenarioError as exc:
        raise UsageError(f"--set {exc}") from None


def _overridden(scenario, tables: dict, methods: list[str]):
    """``scenario`` with the ``--set`` tables (:meth:`~fieldctl.scenario.Scenario.with_overrides`,
    whose :class:`ScenarioError` is the usage error), its method options checked.

    When ``--set`` touches ``methods.<name>``, ``<name>`` must be a registered method
    (:func:`comparisons.methods.check_method_tables`, as for a scenario file's tables), and that
    method and each of ``methods`` is built on the scenario, so that a bad option (an unknown
    key, a value out of range) is a usage error naming it, before anything runs.
    """
    if not tables:
        return scenario
    scenario = scenario.with_overrides(**tables)
    from comparisons.methods import check_method_tables, get_method

    names = list(tables.get("methods", {}))
    if names:
        check_method_tables(scenario)
    for name in dict.fromkeys([*methods, *names]) if names else ():
        try:
            get_method(name).build(scenario, 0)
        except ValueError as exc:
            raise UsageError(f"{scenario.name}: {exc}") from None
        except Exception:  # noqa: BLE001 - not an option error: the run reports it as a failed build
            pass
    return scenario


def _methods(names: list[str]) -> list[str]:
    from comparisons.methods import get_method

    for name in names:
        get_method(name)
    return names


def _reuse_flags(parser, noun: str, key: str, errors_note: str) -> None:
    """``--rerun-errors`` and ``--force`` of a command that resumes from its store of rows."""
    parser.add_argument("--rerun-errors", action="store_true",
                        help=f"recompute the stored {noun}s that ended in error ({errors_note})")
    parser.add_argument("--force", action="store_true",
                        help=f"recompute every {noun}, also those stored by the same code (by default a {noun} "
                             f"stored in --out under the same {key} and code fingerprint is reused, and a {noun} "
                             "stored by other code is recomputed; stderr says how many of each)")


COLUMNS_HELP = ("the table columns after the method, comma-separated keys of comparisons.tables.COLUMNS, or the "
                "set 'default' (narrow, for a one-column page: min separation, LoS pairs, arrived, time to "
                "destination, extra distance, obstacle and manned clearance when the sweep has any, success, "
                "failed criteria) or 'long' (every column); an unknown key is a usage error listing the allowed ones")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fieldctl", description="Decentralized fixed-wing UAV swarm flight control.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser(
        "run", help="fly one scenario with one method and write its files",
        description="Fly one scenario with one method; write trajectory.parquet (trajectory.csv with --format "
                    "csv), scenario.json and metrics.json, "
                    "and print a summary line whose verdict is 'success' or the success criteria the run "
                    "failed (those of the comparison tables: LoS pairs in continuous time, arrival, envelope "
                    "violations, obstacle or manned zone entered, relaxed barriers). Exit code: 0 for a run "
                    "that completed, also when it fails the criteria (a valid measurement: read the verdict); "
                    "1 when the run itself failed (a solver error, a non-finite state); 2 for a usage error.")
    r.add_argument("scenario", help="a built-in name (see `fieldctl scenarios`) or a TOML file")
    r.add_argument("--method", default="field", help="method name (see `fieldctl methods`); default field")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--seed", default="0", help="seed of the initial-state jitter (whole number >= 0)")
    r.add_argument("--format", default="parquet", choices=("parquet", "csv"),
                   help="the trajectory's (and the filter record's) file format: trajectory.parquet and "
                        "filter.parquet (default; the run's metadata in the files), or trajectory.csv and "
                        "filter.csv. Either is written in chunks as the run goes")
    r.add_argument("--plot", action="store_true", help="also write the figures (PNG)")
    r.add_argument("--animate", action="store_true",
                   help="with --plot, also write an animated GIF (--animate without --plot is a usage error)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help=SET_HELP)
    r.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="a progress bar on stderr over simulated time (t of t_max, steps/s, ETA), redrawn a few "
                        "times a second (default: on when stderr is a terminal). With the bar or without it, "
                        "stderr gets one plain last line when the run ends (steps, wall time, steps/s, "
                        "UAV-steps/s), and one line when the compiled kernels are built on first use; without "
                        "the bar stderr has no carriage returns")

    c = sub.add_parser("compare", help="run a grid of scenarios x methods x seeds and write the tables")
    c.add_argument("--scenarios", required=True)
    c.add_argument("--methods", required=True)
    c.add_argument("--seeds", default="3", help="number of seeds (0 .. K-1)")
    c.add_argument("--out", required=True)
    c.add_argument("--workers", default="2", help="worker processes")
    c.add_argument("--scheduler", default=None, help="address of a Dask distributed scheduler")
    c.add_argument("--time-limit", default="300", help="per-run wall-time limit [s]; a run over it is an error row")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    _reuse_flags(c, "run", "scenario, method, seed", "e.g. with a larger --time-limit")
    c.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help=SET_HELP + "; applies to every scenario of --scenarios (a changed scenario has another "
                                   "digest: its runs are not those stored without the change)")
    c.add_argument("--columns", default=None, metavar="KEY,KEY,...", help=COLUMNS_HELP)

    t = sub.add_parser(
        "table", help="re-render table.md, table.tex and the plots of a finished sweep, without running anything",
        description="Read RESULTS.csv (a sweep's results.csv, or the sweep folder) and the sweep.json beside it "
                    "and write table.md, table.tex and the comparison plots again, e.g. with other --columns. "
                    "Nothing is run.")
    t.add_argument("results", metavar="RESULTS.csv", help="a sweep's results.csv, or the folder holding it")
    t.add_argument("--columns", default=None, metavar="KEY,KEY,...", help=COLUMNS_HELP)
    t.add_argument("--out", default=None, help="folder to write in (default: the folder of RESULTS.csv)")
    t.add_argument("--label", default=None,
                   help="prefix of the LaTeX labels, tab:<label>-<scenario> (default: the sweep folder's name)")

    s = sub.add_parser("scaling", help="time methods against the number of UAVs (circle-N)")
    s.add_argument("--methods", required=True)
    s.add_argument("--sizes", default="2,4,8,16,32")
    s.add_argument("--out", required=True)
    s.add_argument("--seeds", default="1")
    s.add_argument("--time-limit", default="120", help="per-run wall-time limit [s]; larger N is skipped past it")
    s.add_argument("--workers", default="1")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help=SET_HELP + "; applies to every circle-N, last (over the study's per-solve limits of the "
                                   "planners)")

    e = sub.add_parser(
        "encounters", help="random pairwise and multi-UAV encounters: P(LoS) and risk ratio",
        description="Sample random pairwise and multi-UAV encounters, fly every method and the reference none "
                    "on them, and write encounters.sqlite, encounters.csv, summary.json, summary.md and "
                    "closest_approach.png in --out. A second call into the same --out resumes: a row stored "
                    "by the same code (encounter, method, seed and code fingerprint match) is reused, a row "
                    "stored by other code is recomputed; stderr says how many of each and what changed.")
    e.add_argument("--n", default="1000", help="number of encounters")
    e.add_argument("--method", required=True, help="method name(s), comma-separated; none is always added")
    e.add_argument("--seed", default="0")
    e.add_argument("--out", required=True)
    e.add_argument("--workers", default="2")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    _reuse_flags(e, "row", "encounter, method, seed", "also the method rows skipped for a geometry error")
    e.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help=SET_HELP + "; applies to the study's template scenario (comparisons.encounters."
                                   "encounter_template), whose keys there are " + ENCOUNTER_SET_KEYS + " (the "
                                   "sampler draws each encounter's UAVs, start and time limit)")

    x = sub.add_parser("crosscheck", help="fly our baselines and their reference implementations side by side",
                       description="The crosschecks of comparisons/crosscheck: mvp against BlueSky, orca against "
                                   "RVO2, tcas on hand-worked encounters, nlp and milp against reference optima. "
                                   "Prints one table per check and PASS/FAIL against its tolerances; exit 1 when "
                                   "a check fails.")
    x.add_argument("--checks", default=",".join(CROSSCHECKS),
                   help="comma-separated, of " + ", ".join(CROSSCHECKS) + " (default: all)")
    x.add_argument("--long", action="store_true",
                   help="the long form behind the validation table of docs/results.md (about 1.5 h on 2 cores)")
    x.add_argument("--out", default=None, help="also write crosscheck.md into this folder")

    sub.add_parser("scenarios", help="list the built-in scenarios")
    sub.add_parser("methods", help="list the registered methods")
    sub.add_parser("schema", help="print the scenario reference (every key: type, unit, default, range) as Markdown")
    return p


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):  # no stream, or a closed one
        return False


class RunProgress:
    """What ``fieldctl run`` shows of its run on stderr: the ``progress(t, t_max)`` hook of
    :func:`fieldctl.simulator.simulate`, drawing a tqdm bar (the library of the ``compare`` and
    ``encounters`` bars) of simulated time out of ``t_max``, steps/s and tqdm's ETA.

    A call costs one clock read and two attribute stores; the bar opens at the first call (the
    run's start, after the method's build and reset) and is redrawn at most every
    :attr:`INTERVAL_S` of wall time. Without a bar (``bar=False``) nothing is drawn, but the
    wall-clock times of the first and last calls (:attr:`first`, :attr:`last`) are kept for the
    last line (:func:`rate_line`). :meth:`close` draws the final time and clears the bar.
    """

    INTERVAL_S = 0.25
    BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| t {n:.1f}/{total:.1f} s [{elapsed}<{remaining}{postfix}]"

    def __init__(self, scenario, bar: bool):
        self.dt = float(scenario.simulation.dt)
        self.wants_bar = bar
        self.first: float | None = None
        self.last: float | None = None
        self.t = 0.0
        self._next = 0.0
        self._mark: tuple[float, float] | None = None  # (t, wall clock) at the last drawing
        self.bar = None

    def __call__(self, t: float, t_max: float) -> None:
        now = time.perf_counter()
        self.last, self.t = now, t
        if now < self._next:
            return
        self._next = now + self.INTERVAL_S
        if self.first is None:
            self.first = now
            if self.wants_bar:
                from tqdm import tqdm

                self.bar = tqdm(total=float(t_max), desc="run", file=sys.stderr, leave=False, mininterval=0,
                                miniters=0, dynamic_ncols=True, bar_format=self.BAR_FORMAT)
        bar = self.bar
        if bar is not None:
            if self._mark is not None:
                t0, w0 = self._mark
                bar.set_postfix_str(f"{(t - t0) / self.dt / (now - w0):.0f} steps/s", refresh=False)
            self._mark = (t, now)
            bar.update(t - bar.n)

    def say(self, text: str) -> None:
        """One line on stderr, above the bar when there is one."""
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.update(self.t - self.bar.n)  # the final time, drawn once
            self.bar.close()
            self.bar = None


COMPILE_ESTIMATE = {"plain": "10-20 s", "filter": "1-2 min"}
"""How long the first build of the compiled (numba) kernels takes, without and with a safety
filter: ``fieldctl run paper-exp1`` with an empty ``NUMBA_CACHE_DIR`` on the 2-core machine of
2026-12-17 compiled for 7-11 s (``field``, ``none``) and 52 s (``field+cbf``; 80 s under load)."""


class _Compiles:
    """The wall-clock spans numba spent compiling, for :func:`rate_line`."""

    def __init__(self):
        self.spans: list[tuple[float, float]] = []
        self.announced = False

    def seconds_within(self, a: float | None, b: float | None) -> float:
        if a is None or b is None:
            return 0.0
        return sum(max(0.0, min(e, b) - max(s, a)) for s, e in self.spans)


@contextlib.contextmanager
def _compile_notice(say, filtered: bool):
    """Within the block, ``say`` one line once when numba builds a compiled kernel (``filtered``:
    the method has a safety filter, whose kernels are most of the build: :data:`COMPILE_ESTIMATE`).

    Every kernel of the project is compiled on first use and cached on disk (``cache=True``),
    so a build happens once per machine (and after an edit of a kernel's module). numba's
    ``numba:compile`` event is the reliable sign: ``Dispatcher.compile`` raises it only on a
    cache miss, around the real compilation, and never for a kernel loaded from its cache; a
    listener on it prints the notice as the first build starts and nothing on a warm cache.
    Yields a :class:`_Compiles` with the spans spent compiling.
    """
    record = _Compiles()
    what, estimate = (("simulator and filter", COMPILE_ESTIMATE["filter"]) if filtered
                      else ("simulator", COMPILE_ESTIMATE["plain"]))
    try:
        from numba.core import event
    except ImportError:  # no event API: say nothing rather than guess
        yield record
        return

    class Listener(event.Listener):
        depth = 0
        start = 0.0

        def on_start(self, ev):
            if self.depth == 0:
                self.start = time.perf_counter()
                if not record.announced:
                    record.announced = True
                    say(f"fieldctl: compiling the {what} kernels (first use, {estimate}; cached on disk for the "
                        "next runs)...")
            self.depth += 1

        def on_end(self, ev):
            self.depth -= 1
            if self.depth == 0:
                record.spans.append((self.start, time.perf_counter()))

    with event.install_listener("numba:compile", Listener()):
        yield record


def rate_line(log, compile_s: float = 0.0) -> str:
    """The last line of ``fieldctl run`` on stderr: ``fieldctl: run: S steps in W s, R steps/s,
    R*N UAV-steps/s``, W the simulation loop's wall time (``RunLog.wall_time_s``, the summary's
    ``wall``), and ``(C s of it compiling the kernels, first use)`` when numba compiled during it."""
    steps, wall = int(log.steps), float(log.wall_time_s)
    rate = steps / wall if wall > 0 else float("nan")
    note = f" ({compile_s:.1f} s of it compiling the kernels, first use)" if compile_s >= 0.05 else ""
    return f"fieldctl: run: {steps} steps in {wall:.2f} s{note}, {rate:.0f} steps/s, {rate * log.count:.0f} UAV-steps/s"


def _cmd_run(args) -> int:
    from comparisons.methods import check_method_tables, get_method
    from comparisons.runner import REFERENCE_METHOD, run_one

    from .output import write_json
    from .stream import RunFiles, run_metadata

    if args.animate and not args.plot:
        raise UsageError("--animate: needs --plot (the animation is written with the figures)")
    tables = _overrides(args)
    spec = get_method(args.method)
    scenario = _overridden(load_scenario(args.scenario), tables, [args.method])
    check_method_tables(scenario)  # a [methods.fiedl] table is refused here, not silently ignored
    seed = _int(args.seed, "seed", 0, 2**31 - 1)
    try:
        filtered = spec.build(scenario, seed)[1] is not None  # options are checked here, before anything is written
    except ValueError as exc:
        raise UsageError(f"method {args.method!r}: {exc}") from None
    out = _out_dir(args.out)
    show = args.progress if args.progress is not None else _is_terminal(sys.stderr)
    display = RunProgress(scenario, bar=show)
    out.mkdir(parents=True, exist_ok=True)
    # the trajectory and the filter record are streamed to their files as the run goes, the
    # filter's figures kept as running sums and the metrics judged chunk by chunk (memory bounded
    # by the swarm and a chunk; the figures of --plot still need the full log and the reports)
    sink = RunFiles(out, args.format, run_metadata(scenario, args.method, seed), keep_filter_reports=args.plot,
                    keep_log=args.plot)
    try:
        with _compile_notice(display.say, filtered) as built:
            if show and args.method != REFERENCE_METHOD:  # the bar opens with the method's own run
                display.say(f"fieldctl: flying the reference run ('{REFERENCE_METHOD}', for DEP) first")
            log, metrics = run_one(scenario, args.method, seed, progress=display, sink=sink)
    finally:
        display.close()
        if not sink.written:
            sink.abort()
    if log is not None:
        print(rate_line(log, built.seconds_within(display.first, display.last)), file=sys.stderr, flush=True)
    else:  # never a stale trajectory or filter record of an earlier run beside this one's metrics
        for name in ("trajectory", "filter"):
            for suffix in ("parquet", "csv"):
                (out / f"{name}.{suffix}").unlink(missing_ok=True)
    write_json(out / "scenario.json", scenario.to_dict(seed=seed))
    written = list(sink.written) if log is not None else []
    if args.plot and log is not None:
        from comparisons.metrics import MARGIN_UNITS, margin_ranges, margin_series

        from .field import FieldController
        from .plots import MarginSeries, save_run_figures

        # field.png only when the method flies the field: its built controller is the field's
        controller = spec.build(scenario, seed)[0]
        uses_field = isinstance(controller, FieldController)
        series = MarginSeries(log.t, margin_series(log), margin_ranges(log), MARGIN_UNITS)
        written += [p.name for p in save_run_figures(log, out, animate=args.animate, field=uses_field,
                                                     controller=controller if uses_field else None,
                                                     margins=series)]
    write_json(out / "metrics.json", metrics)
    written += ["scenario.json", "metrics.json"]
    _print_summary(scenario.name, args.method, seed, metrics, out, written)
    return 1 if metrics.get("error") else 0


def verdict(m: dict) -> str:
    """``"success"``, or ``"failed (<criterion>; ...)"`` with the criteria of the comparison
    tables the run failed (:func:`comparisons.tables.failed_criteria`)."""
    from comparisons.tables import failed_criteria

    failed = failed_criteria(m)
    return "success" if not failed else f"failed ({'; '.join(failed)})"


def summary_line(name, method, seed, m: dict) -> str:
    """The run's summary: its verdict, then arrival, time to destination, separation, LoS,
    envelope, clearances, relaxed barriers and wall time; an undefined value is ``n/a`` (no unit)."""
    from comparisons.tables import format_fraction

    def f(key, fmt="{:.2f}", unit="", missing="n/a"):
        v = m.get(key, missing)
        if isinstance(v, str):
            return v
        return missing if v is None or v != v else (fmt(v) if callable(fmt) else fmt.format(v)) + unit

    return (f"{name} / {method} / seed {seed}: {verdict(m)}; arrived {f('arrived_fraction', format_fraction)}, "
            f"time to destination {f('time_to_destination_s', '{:.1f}', ' s')}, "
            f"min separation {f('min_separation_m', unit=' m')}, LoS pairs {f('los_pairs', '{:.0f}')}, "
            f"envelope violations {f('envelope_violations', '{:.0f}')}, "
            f"obstacle clearance {f('min_obstacle_clearance_m', unit=' m')}, "
            f"manned clearance {f('min_manned_clearance_m', unit=' m')}, "
            f"barriers relaxed {f('filter_barrier_relaxed', '{:.0f}', missing='0')}, "
            f"wall {f('wall_time_s', unit=' s')}")


def _print_summary(name, method, seed, m, out, written):
    print(summary_line(name, method, seed, m))
    if m.get("error"):
        print(f"run failed: {m['error']}", file=sys.stderr)
    print(f"wrote {', '.join(written)} in {out}")


def _seconds(text, what: str) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise UsageError(f"--{what}: expected a number of seconds, got {text!r}") from None
    if not value > 0 or value != value or value == float("inf"):
        raise UsageError(f"--{what}: must be a finite number > 0, got {text!r}")
    return value


def _columns(text):
    """The ``--columns`` keys (:func:`comparisons.tables.resolve_columns`), or :class:`UsageError`."""
    from comparisons.tables import UnknownColumnError, resolve_columns

    try:
        return resolve_columns(text)
    except UnknownColumnError as exc:
        raise UsageError(f"--columns: {exc}") from None


def _cmd_table(args) -> int:
    from comparisons.constraints import write_constraints
    from comparisons.tables import write_tables

    columns = _columns(args.columns)
    results = Path(args.results)
    if results.is_dir():
        results = results / "results.csv"
    if not results.is_file():
        raise UsageError(f"{str(results)!r}: no such file; expected the results.csv of a `fieldctl compare` sweep "
                         "(or its folder)")
    out = _out_dir(args.out) if args.out is not None else results.parent
    try:
        paths = write_tables(out, columns, label=args.label, results=results)
        paths += write_constraints(out, results, label=args.label)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {', '.join(p.name for p in paths)} in {out}")
    return 0


def _cmd_compare(args) -> int:
    from comparisons.constraints import write_constraints
    from comparisons.methods import check_method_tables
    from comparisons.runner import run_sweep
    from comparisons.tables import write_tables

    columns = _columns(args.columns)
    tables = _overrides(args)
    names = _csv_list(args.scenarios, "scenarios")
    methods = _methods(_csv_list(args.methods, "methods"))
    scenarios = [_overridden(load_scenario(s), tables, methods) for s in names]
    for sc in scenarios:
        check_method_tables(sc)
    seeds = _int(args.seeds, "seeds", 1, 10000)
    workers = _int(args.workers, "workers", 1, 512)
    limit = _seconds(args.time_limit, "time-limit")
    out = _out_dir(args.out)
    run_sweep(scenarios, methods, seeds, out, workers=workers, scheduler=args.scheduler,
              progress=not args.no_progress, time_limit_s=limit, force=args.force,
              rerun_errors=args.rerun_errors)
    paths = write_tables(out, columns)
    paths += write_constraints(out)
    print(f"wrote {', '.join(p.name for p in paths)} in {out}")
    return 0


def _cmd_scaling(args) -> int:
    from comparisons.scaling import run_scaling

    from .scenario import circle_scenario

    tables = _overrides(args)
    methods = _methods(_csv_list(args.methods, "methods"))
    sizes = [_int(s, "sizes", 2, 100000) for s in _csv_list(args.sizes, "sizes")]
    seeds = _int(args.seeds, "seeds", 1, 1000)
    limit = _seconds(args.time_limit, "time-limit")
    workers = _int(args.workers, "workers", 1, 512)
    if tables:  # every size, the method options on the smallest
        smallest, *larger = sorted(set(sizes))
        _overridden(circle_scenario(smallest), tables, methods)
        for n in larger:
            circle_scenario(n).with_overrides(**tables)
    out = _out_dir(args.out)
    path = run_scaling(methods, sizes, out, seeds=seeds, time_limit_s=limit, workers=workers,
                       overrides=tables or None)
    print(f"wrote {path}")
    return 0


def _cmd_encounters(args) -> int:
    from comparisons.encounters import EncounterModel, encounter_template, run_study

    tables = _encounter_overrides(_overrides(args))
    n = _int(args.n, "n", 1, 10_000_000)
    methods = _methods(_csv_list(args.method, "method"))
    seed = _int(args.seed, "seed", 0, 2**31 - 1)
    workers = _int(args.workers, "workers", 1, 512)
    model = template = None
    if tables:
        template = encounter_template(EncounterModel().dt)
        if "envelope" in tables:  # the placeholder UAV at the middle of the new speed band
            tables = tables | {"uavs": [{"position": list(template.uavs[0].position),
                                         "destination": list(template.uavs[0].destination)}]}
        template = _overridden(template, tables, methods)
        model = EncounterModel(dt=template.simulation.dt)
    out = _out_dir(args.out)
    summary = run_study(n, methods, seed, out, workers=workers, progress=not args.no_progress, model=model,
                        template=template, force=args.force, rerun_errors=args.rerun_errors)
    print(f"wrote the encounter study of {n} encounters in {out}")
    for name, row in summary.get("methods", {}).items():
        print(f"  {name:10s} P(LoS) {row.get('p_los', float('nan')):.4f}  "
              f"risk ratio {row.get('risk_ratio', float('nan')):.3f}")
    print(f"  {rejected_draws_line(summary.get('rejected_draws'))}")
    return 0


def rejected_draws_line(rejected: dict | None) -> str:
    """One short line of the sampler's rejected draws (``summary.json``'s ``rejected_draws``):
    the total of all draws, then the count per reason."""
    if not rejected:
        return "rejected draws: n/a"
    by = ", ".join(f"{reason} {count}" for reason, count in rejected.get("by_reason", {}).items())
    return (f"rejected draws {rejected.get('total', 0)} of {rejected.get('draws', 'n/a')}"
            + (f" ({by})" if by else ""))


def _cmd_scenarios(args) -> int:
    for name in builtin_names():
        if name.startswith("circle-N"):
            print(f"{name}\n    generator: N UAVs on a circle, each flying to its antipode")
        elif name.startswith("traffic-N"):
            print(f"{name}\n    generator: N UAVs of random traffic at one UAV per hectare")
        else:
            print(f"{name}\n    {load_scenario(name).description}")
    print("variants, appended with +: " + ", ".join(VARIANTS) + " (e.g. paper-exp1+drop30+latency0.5)")
    return 0


CROSSCHECKS = ("mvp", "orca", "tcas", "planners")
"""The crosschecks (comparisons.crosscheck.report.CHECKS, named here so that --help needs no import)."""


def _cmd_crosscheck(args) -> int:
    from comparisons.crosscheck.report import missing_references, report, run_checks

    checks = _csv_list(args.checks, "checks")
    bad = [c for c in checks if c not in CROSSCHECKS]
    if bad:
        raise UsageError(f"--checks: unknown check {bad[0]!r}; allowed: {', '.join(CROSSCHECKS)}")
    missing = missing_references(checks)
    if missing:
        raise UsageError(f"--checks {','.join(checks)}: the reference implementation(s) {', '.join(missing)} "
                         "are not installed; install the test extra (python -m pip install -e \".[test]\") or "
                         "leave those checks out")
    out = _out_dir(args.out) if args.out is not None else None
    sections = run_checks(checks, long=args.long,
                          progress=lambda name: print(f"crosscheck {name} ...", file=sys.stderr, flush=True))
    text = report(sections)
    print(text)
    if out is not None:
        from comparisons.store import atomic_write_text

        atomic_write_text(out / "crosscheck.md", text)
        print(f"wrote crosscheck.md in {out}", file=sys.stderr)
    return 0 if all(s.ok for s in sections) else 1


def _cmd_methods(args) -> int:
    from comparisons.methods import REGISTRY, method_names

    for name in method_names():
        spec = REGISTRY[name]
        kind = "centralized" if spec.centralized else "decentralized"
        print(f"{name:10s} {kind:14s} {spec.description}")
    return 0


def _cmd_schema(args) -> int:
    from comparisons.methods import REGISTRY, method_names
    from fieldctl.scenario.options import option_reference
    from fieldctl.scenario.schema import markdown

    options = {name: option_reference(REGISTRY[name].options) for name in method_names()
               if REGISTRY[name].options is not None}
    print(markdown(options), end="")
    return 0


COMMANDS = {"run": _cmd_run, "compare": _cmd_compare, "table": _cmd_table, "scaling": _cmd_scaling,
            "encounters": _cmd_encounters, "crosscheck": _cmd_crosscheck, "scenarios": _cmd_scenarios,
            "methods": _cmd_methods, "schema": _cmd_schema}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except UserError as exc:  # ScenarioError, UnknownMethodError, UsageError, ... (fieldctl.errors)
        print(f"fieldctl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fieldctl: interrupted; finished runs are kept in the output store", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output went away (``fieldctl ... | head``): every file is already
        # written; stop quietly, as Unix tools do
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
