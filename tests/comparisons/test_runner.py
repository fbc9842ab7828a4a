"""The runner and the store: single runs, failures as rows, resume after a kill, determinism."""

import csv
import dataclasses
import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from comparisons import runner
from comparisons.methods import REGISTRY, UnknownMethodError, register
from comparisons.methods.none import StraightToGoal
from comparisons.metrics import METRIC_KEYS, TIMING_KEYS
from comparisons.store import ResultStore, RunRecord, count_rows, read_csv
from fieldctl.guidance import cruise_speed
from fieldctl.scenario import Scenario, load_scenario

REPO = Path(__file__).resolve().parents[2]

TINY = """
name = "tiny-cross"
description = "four UAVs on a 150 m circle flying to antipodes; all meet near the centre after ~9.4 s"
destination_radius = 15.0

[simulation]
dt = 0.05
t_max = 12.0

[field]
preset = "gas"
equilibrium_distance = 20.0
sensing_range = 80.0

[[uavs]]
position = [150.0, 0.0, 100.0]
heading_deg = 180.0
speed = 15.0
destination = [-150.0, 0.0, 100.0]

[[uavs]]
position = [0.0, 150.0, 100.0]
heading_deg = 270.0
speed = 15.0
destination = [0.0, -150.0, 100.0]

[[uavs]]
position = [-150.0, 0.0, 100.0]
heading_deg = 0.0
speed = 15.0
destination = [150.0, 0.0, 100.0]

[[uavs]]
position = [0.0, -150.0, 100.0]
heading_deg = 90.0
speed = 15.0
destination = [0.0, 150.0, 100.0]
"""

METHODS = ["none", "field"]
SEEDS = 4


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("scen") / "tiny.toml"
    path.write_text(TINY)
    return str(path)


@pytest.fixture(scope="module")
def serial_sweep(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    runner.run_sweep([tiny], METHODS, SEEDS, out, workers=1, progress=False)
    return out


def deterministic(path):
    """Cells of a results.csv as written (exact text), keyed by (scenario, method, seed), with
    the wall-clock columns dropped."""
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        return {(r["scenario"], r["method"], int(r["seed"])):
                tuple((c, v) for c, v in r.items() if c not in TIMING_KEYS) for r in reader}


@pytest.fixture
def throwaway():
    """Register throwaway methods for one test and remove them afterwards."""
    names = []

    def add(name, build):
        register(name, f"test method {name}")(build)
        names.append(name)
        return name

    yield add
    for n in names:
        REGISTRY.pop(n, None)


class Exploding(StraightToGoal):
    name = "explodes"

    def command(self, view):
        if view.t >= 0.5:
            raise RuntimeError("solver exploded\nsecond line")
        return super().command(view)


class Slow(StraightToGoal):
    def command(self, view):
        time.sleep(0.01)
        return super().command(view)


class Planner(StraightToGoal):
    """A go-to-goal controller that reports a 'solve' per command, as planners do."""

    def reset(self, scenario, rng):
        self.solve_times = []

    def command(self, view):
        self.solve_times.append(0.002)
        return super().command(view)

    def summary(self):
        return {"planner_failures": 2, "planner_plan_min_separation_m": 4.5, "planner_error_last": "infeasible"}


# --------------------------------------------------------------------------------------------
def test_run_one_returns_log_and_metrics_with_dep_against_none(tiny):
    log, m = runner.run_one(tiny, "field", 0)
    assert log is not None and log.method == "field" and log.count == 4
    assert tuple(m) == METRIC_KEYS and m["error"] is None
    _, ref = runner.run_one(tiny, "none", 0)
    # The straight flight meets at the centre: every pair loses separation.
    assert ref["los_pairs"] == 6 and ref["conflicts"] == 6 and ref["dep"] == 0.0
    assert m["dep"] == pytest.approx(m["conflicts"] / ref["conflicts"] - 1.0)
    _, m_again = runner.run_one(tiny, "field", 0, reference=False)
    assert math.isnan(m_again["dep"]) and math.isnan(m_again["dep_episodes"])
    for k in METRIC_KEYS:
        if k not in TIMING_KEYS and k not in ("dep", "dep_episodes"):
            assert m_again[k] == m[k] or (isinstance(m[k], float) and math.isnan(m[k]) and math.isnan(m_again[k])), k


def test_unknown_method_is_an_input_error(tiny):
    with pytest.raises(UnknownMethodError, match="allowed"):
        runner.run_one(tiny, "no-such-method", 0)


def test_failing_methods_become_error_rows(tiny, throwaway, tmp_path):
    def bad_build(scenario, seed=0):
        raise ValueError("cannot build for this scenario")

    fail_build = throwaway("test-fail-build", bad_build)
    fail_run = throwaway("test-fail-run", lambda sc, seed=0: (Exploding(cruise_speed(sc)), None))
    log, m = runner.run_one(tiny, fail_build, 0)
    assert log is None and m["error"] == "build: ValueError: cannot build for this scenario"
    log, m = runner.run_one(tiny, fail_run, 0)
    assert log is None and m["error"] == "simulation: RuntimeError: solver exploded"
    assert tuple(m) == METRIC_KEYS and math.isnan(m["min_separation_m"]) and m["wall_time_s"] > 0

    path = runner.run_sweep([tiny], [fail_run, "none", fail_build], 1, tmp_path, workers=1, progress=False)
    cols, rows = read_csv(path)
    assert cols == ["scenario", "method", "seed", *METRIC_KEYS]
    by_method = {r["method"]: r for r in rows}
    assert set(by_method) == {fail_run, "none", fail_build}
    assert by_method[fail_run]["error"].startswith("simulation: RuntimeError")
    assert by_method["none"]["error"] is None and by_method["none"]["los_pairs"] == 6
    assert math.isnan(by_method[fail_build]["dep"])


def test_run_over_time_limit_is_a_timeout_row(tiny, throwaway):
    slow = throwaway("test-slow", lambda sc, seed=0: (Slow(cruise_speed(sc)), None))
    t0 = time.perf_counter()
    log, m = runner.run_one(tiny, slow, 0, time_limit_s=0.2)
    assert time.perf_counter() - t0 < 2.0
    assert log is None and m["error"].startswith("timeout: run exceeded its time limit of 0.2 s")


def test_planner_solve_times_are_reported(tiny, throwaway):
    name = throwaway("test-planner", lambda sc, seed=0: (Planner(cruise_speed(sc)), None))
    log, m = runner.run_one(tiny, name, 0, reference=False)
    assert log.extra["planner_solve_times_s"] == [0.002] * log.steps
    assert m["planner_solves"] == log.steps
    assert m["planner_solve_s"] == pytest.approx(0.002 * log.steps)
    assert m["planner_solve_max_s"] == pytest.approx(0.002)
    assert (m["planner_failures"], m["planner_plan_min_separation_m"], m["planner_error_last"]) == \
        (2, 4.5, "infeasible")
    assert m["planner_fallbacks"] == 0  # not in this summary: the no-planner default


def test_sweep_exports_every_run_with_provenance_and_dep(serial_sweep, tiny):
    cols, rows = read_csv(serial_sweep / "results.csv")
    assert cols[:3] == ["scenario", "method", "seed"] and cols[3:] == list(METRIC_KEYS)
    assert sorted((r["method"], r["seed"]) for r in rows) == sorted((m, s) for m in METHODS for s in range(SEEDS))
    ref = {r["seed"]: r for r in rows if r["method"] == "none"}
    for r in rows:
        assert r["error"] is None and r["planner_error_last"] is None
        assert r["dep"] == pytest.approx(r["conflicts"] / ref[r["seed"]]["conflicts"] - 1.0)
        assert r["dep_episodes"] == pytest.approx(r["conflict_episodes"] / ref[r["seed"]]["conflict_episodes"] - 1.0)
    with ResultStore(serial_sweep / "results.sqlite") as store:
        recs = store.records()
    assert len(recs) == len(METHODS) * SEEDS
    p = recs[0].provenance
    assert p["fieldctl_version"] and p["numpy_version"] and p["casadi_version"] and p["osqp_version"]
    assert json.loads(p["versions"])["qpsolvers"] != "not installed"
    assert p["finished_at"].endswith("+00:00")
    assert {r.scenario_digest for r in recs} == {load_scenario(tiny).digest()}


def test_reference_runs_for_dep_even_when_none_is_not_listed(serial_sweep, tiny, tmp_path):
    path = runner.run_sweep([tiny], ["field"], 1, tmp_path, workers=1, progress=False)
    _, rows = read_csv(path)
    assert [r["method"] for r in rows] == ["field"]
    assert count_rows(tmp_path / "results.sqlite") == 2  # the none run is stored for DEP
    _, ref = read_csv(serial_sweep / "results.csv")
    (expected,) = [r["dep"] for r in ref if r["method"] == "field" and r["seed"] == 0]
    assert rows[0]["dep"] == expected and math.isfinite(expected)


def test_second_call_skips_stored_runs(serial_sweep, tiny, monkeypatch):
    before = (serial_sweep / "results.csv").read_text()

    def no_run(task):
        raise AssertionError(f"{task.key} ran again")

    monkeypatch.setattr(runner, "execute_task", no_run)
    runner.run_sweep([tiny], METHODS, SEEDS, serial_sweep, workers=1, progress=False)
    assert (serial_sweep / "results.csv").read_text() == before


def test_sweep_killed_half_way_loses_nothing_and_repeats_nothing(serial_sweep, tiny, tmp_path, monkeypatch):
    out = tmp_path / "killed"
    db = out / "results.sqlite"
    script = ("from comparisons.runner import run_sweep\n"
              f"run_sweep([{tiny!r}], {METHODS!r}, {SEEDS}, {str(out)!r}, workers=1, progress=False)\n")
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while count_rows(db) < 3:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the sweep stored nothing in 120 s"
            time.sleep(0.005)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # mid-sweep, with no chance to clean up
        proc.wait()
    stored = count_rows(db)
    total = len(METHODS) * SEEDS
    assert 3 <= stored < total, f"{stored} rows: the kill did not land half-way"
    assert not (out / "results.csv").exists()

    ran = []
    real = runner.execute_task
    monkeypatch.setattr(runner, "execute_task", lambda task: ran.append(task.key) or real(task))
    path = runner.run_sweep([tiny], METHODS, SEEDS, out, workers=1, progress=False)
    assert len(ran) == total - stored  # only the missing runs
    conn = sqlite3.connect(db)
    keys = conn.execute("SELECT scenario, scenario_digest, method, seed FROM runs").fetchall()
    conn.close()
    assert len(keys) == total and len(set(keys)) == total
    assert deterministic(path) == deterministic(serial_sweep / "results.csv")


def test_serial_and_parallel_sweeps_identical(serial_sweep, tiny, tmp_path):
    path = runner.run_sweep([tiny], METHODS, SEEDS, tmp_path, workers=2, progress=False)
    par = deterministic(path)
    assert len(par) == len(METHODS) * SEEDS
    assert par == deterministic(serial_sweep / "results.csv")


class CrashOnUnpickle(Scenario):
    """A scenario that kills the process that unpickles it, as a segfaulting solver would."""

    def __reduce__(self):
        return (os._exit, (7,))


def test_worker_crash_becomes_an_error_row_and_spares_other_runs(tiny):
    sc = load_scenario(tiny)
    crash = CrashOnUnpickle(**{f.name: getattr(sc, f.name) for f in dataclasses.fields(sc)})
    good = runner.Task(sc, sc.digest(), "none", 0, None)
    bad = runner.Task(crash, "crash", "none", 0, None)
    records = []
    runner._run_pool([good, bad], 1, records.append)
    by_digest = {r.scenario_digest: r for r in records}
    assert len(records) == 2 and set(by_digest) == {sc.digest(), "crash"}
    assert by_digest["crash"].metrics["error"].startswith("worker crashed: the process running it died")
    assert by_digest[sc.digest()].metrics["error"] is None and by_digest[sc.digest()].metrics["los_pairs"] == 6


def test_dask_scheduler_gives_the_same_numbers(serial_sweep, tiny, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        path = runner.run_sweep([tiny], METHODS, 2, tmp_path, scheduler=cluster.scheduler_address,
                                progress=False)
    ref = deterministic(serial_sweep / "results.csv")
    got = deterministic(path)
    assert set(got) == {k for k in ref if k[2] < 2}
    assert got == {k: ref[k] for k in got}


def test_sweep_input_errors(tiny, tmp_path):
    with pytest.raises(ValueError, match="seeds"):
        runner.run_sweep([tiny], ["none"], 0, tmp_path, progress=False)
    with pytest.raises(ValueError, match="workers"):
        runner.run_sweep([tiny], ["none"], 1, tmp_path, workers=0, progress=False)
    with pytest.raises(UnknownMethodError):
        runner.run_sweep([tiny], ["bogus"], 1, tmp_path, progress=False)


def test_store_rejects_duplicates_and_round_trips_exactly(tmp_path):
    rec = RunRecord("s", "d", "m", 0, {"a": 0.1 + 0.2, "b": float("nan"), "error": None}, {})
    with ResultStore(tmp_path / "x.sqlite") as store:
        assert store.count() == 0
        assert store.insert(rec) is True
        assert store.insert(rec) is False
        (back,) = store.records()
        assert store.count() == 1
    assert back.metrics["a"] == 0.1 + 0.2 and math.isnan(back.metrics["b"]) and back.metrics["error"] is None
    assert back.provenance["finished_at"]
    conn = sqlite3.connect(tmp_path / "x.sqlite")
    with conn:
        conn.execute("UPDATE meta SET value = '0' WHERE key = 'schema_version'")
    conn.close()
    with pytest.raises(ValueError, match="schema version 0"):
        ResultStore(tmp_path / "x.sqlite")


def test_sweep_killed_at_random_moments_resumes_to_the_same_results(serial_sweep, tiny, tmp_path):
    """Kill the sweep process at seeded random moments (mid-run, mid-commit, mid-export), three
    times over, then let it finish: every run is stored exactly once and the results equal an
    uninterrupted sweep's."""
    import random

    out = tmp_path / "random-kills"
    db = out / "results.sqlite"
    script = ("from comparisons.runner import run_sweep\n"
              f"run_sweep([{tiny!r}], {METHODS!r}, {SEEDS}, {str(out)!r}, workers=1, progress=False)\n")
    rng = random.Random(20261214)
    total = len(METHODS) * SEEDS
    for _ in range(3):
        proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(rng.uniform(1.0, 4.0))  # start-up takes about a second: some kills land before any run
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        if count_rows(db) >= total:
            break
    path = runner.run_sweep([tiny], METHODS, SEEDS, out, workers=1, progress=False)
    conn = sqlite3.connect(db)
    keys = conn.execute("SELECT scenario, scenario_digest, method, seed FROM runs").fetchall()
    conn.close()
    assert len(keys) == total and len(set(keys)) == total
    assert deterministic(path) == deterministic(serial_sweep / "results.csv")
    assert not list(out.glob(".*.tmp"))  # no torn temporary file left behind


# --------------------------------------------------------------------------------------------
# fingerprints: a resumed sweep never mixes code
def test_fingerprint_covers_the_method_the_simulator_the_metrics_versions_and_options(tiny):
    sc = load_scenario(tiny)
    fp_cbf, parts = runner.fingerprint(sc, "field+cbf")
    sources = parts["sources"]
    assert parts["method_module"] == "comparisons.methods.field_cbf"
    for module in ("comparisons.methods.field_cbf", "comparisons.methods.field", "comparisons.methods",
                   "fieldctl.simulator", "fieldctl.vehicle", "comparisons.metrics", "fieldctl.field",
                   "safety_filter.filter", "safety_filter.active_set", "safety_filter.solvers"):
        assert module in sources, module
    assert all(len(h) == 16 for h in sources.values())
    none_sources = runner.fingerprint(sc, "none")[1]["sources"]
    assert "comparisons.methods.none" in none_sources and not any(m.startswith("safety_filter") for m in none_sources)
    assert "comparisons.runner" not in sources and "comparisons.store" not in sources
    assert parts["versions"]["fieldctl"] and parts["versions"]["osqp"] and parts["options"] is None
    assert runner.fingerprint(sc, "field+cbf")[0] == fp_cbf  # a function of the code, not of the call
    # the method's options are in the fingerprint, and the whole scenario (every [methods.*]
    # table) in the key through its digest
    tuned = dataclasses.replace(sc, methods={"field+cbf": {"gamma": 2.0}})
    assert runner.fingerprint(tuned, "field+cbf")[0] != fp_cbf
    assert runner.fingerprint(tuned, "field+cbf")[1]["options"] == {"gamma": 2.0}
    assert runner.fingerprint(tuned, "none")[0] == runner.fingerprint(sc, "none")[0]
    assert tuned.digest() != sc.digest()
    assert dataclasses.replace(sc, methods={"cbf": {"gamma": 2.0}}).digest() != sc.digest()


def _edited(monkeypatch, module):
    """Make ``module``'s source hash differ, as an edit of its file would."""
    real = runner.module_hash
    monkeypatch.setattr(runner, "module_hash",
                        lambda name, path: ("edited" + real(name, path))[:16] if name == module else real(name, path))


def _counting(monkeypatch):
    ran = []
    real = runner.execute_task
    monkeypatch.setattr(runner, "execute_task", lambda task: ran.append(task.key[2:]) or real(task))
    return ran


def test_changed_fingerprint_recomputes_on_resume_and_reuse_is_announced(tiny, tmp_path, monkeypatch, capsys):
    out = tmp_path / "resume"
    runner.run_sweep([tiny], ["none", "field"], 1, out, workers=1, progress=False)
    first = (out / "results.csv").read_text()
    capsys.readouterr()
    ran = _counting(monkeypatch)
    runner.run_sweep([tiny], ["none", "field"], 1, out, workers=1, progress=False)
    err = capsys.readouterr().err
    assert ran == [] and err.count("\n") == 1
    assert "reusing 2 of 2 runs stored by the same code" in err and "--force" in err
    assert (out / "results.csv").read_text() == first  # the stored numbers, exactly

    _edited(monkeypatch, "comparisons.methods.field")  # the field method's source changed
    runner.run_sweep([tiny], ["none", "field"], 1, out, workers=1, progress=False)
    err = capsys.readouterr().err
    assert ran == [("field", 0)]  # only the edited method's row
    assert "reusing 1 of 2 runs" in err
    assert "1 stored runs were computed by other code (changed: comparisons.methods.field): recomputed" in err
    with ResultStore(out / "results.sqlite") as store:
        rows = store.records()
    assert len(rows) == 3  # the old field row is kept, the export is the new one's
    assert len({r.fingerprint for r in rows if r.method == "field"}) == 2
    _, exported = read_csv(out / "results.csv")
    assert [r["method"] for r in exported] == ["none", "field"] and math.isfinite(exported[1]["dep"])

    _edited(monkeypatch, "fieldctl.simulator")  # the simulator changed: every method's rows
    ran.clear()
    runner.run_sweep([tiny], ["none", "field"], 1, out, workers=1, progress=False)
    assert sorted(ran) == [("field", 0), ("none", 0)]
    # the field edit stays (monkeypatches stack); against the closest stored version of each run
    # (the edited field's row, the none row) only the simulator changed
    assert "2 stored runs were computed by other code (changed: fieldctl.simulator): recomputed" in \
        capsys.readouterr().err


def test_force_and_rerun_errors(tiny, throwaway, tmp_path, monkeypatch, capsys):
    fail_run = throwaway("test-fail-resume", lambda sc, seed=0: (Exploding(cruise_speed(sc)), None))
    out = tmp_path / "flags"
    runner.run_sweep([tiny], ["none", fail_run], 1, out, workers=1, progress=False)
    capsys.readouterr()
    ran = _counting(monkeypatch)
    runner.run_sweep([tiny], ["none", fail_run], 1, out, workers=1, progress=False)
    assert ran == []  # an error row is a result: reused, and said so
    assert "reusing 2 of 2 runs stored by the same code (scenario, method, seed and fingerprint match); " \
           "1 of them ended in error (--rerun-errors recomputes those)" in capsys.readouterr().err
    runner.run_sweep([tiny], ["none", fail_run], 1, out, workers=1, progress=False, rerun_errors=True)
    assert ran == [(fail_run, 0)]
    err = capsys.readouterr().err
    assert "recomputing 1 stored runs that ended in error (--rerun-errors)" in err and "reusing 1 of 2" in err
    ran.clear()
    runner.run_sweep([tiny], ["none", fail_run], 1, out, workers=1, progress=False, force=True)
    assert sorted(ran) == [("none", 0), (fail_run, 0)]
    assert "recomputing 2 stored runs (--force)" in capsys.readouterr().err
    assert count_rows(out / "results.sqlite") == 2  # recomputed rows replace their own, not add


def test_worker_running_other_code_is_stored_under_its_own_fingerprint(tiny, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(runner, "_own_fingerprint", lambda task: ("0123456789abcdef", {"sources": {}}))
    out = tmp_path / "other-code"
    runner.run_sweep([tiny], ["none"], 1, out, workers=1, progress=False)
    assert "1 runs were computed by code whose fingerprint differs from this process's" in capsys.readouterr().err
    with ResultStore(out / "results.sqlite") as store:
        (rec,) = store.records()
    assert rec.fingerprint == "0123456789abcdef"
    assert [r["method"] for r in read_csv(out / "results.csv")[1]] == ["none"]
    monkeypatch.undo()
    ran = _counting(monkeypatch)
    runner.run_sweep([tiny], ["none"], 1, out, workers=1, progress=False)
    assert ran == [("none", 0)]  # not this process's code: recomputed


SCHEMA_1 = """
CREATE TABLE runs (scenario TEXT NOT NULL, scenario_digest TEXT NOT NULL, method TEXT NOT NULL,
    seed INTEGER NOT NULL, error TEXT, metrics TEXT NOT NULL, fieldctl_version TEXT, numpy_version TEXT,
    scipy_version TEXT, casadi_version TEXT, osqp_version TEXT, python_version TEXT, host TEXT,
    finished_at TEXT NOT NULL, versions TEXT, PRIMARY KEY (scenario, scenario_digest, method, seed));
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
INSERT INTO meta VALUES ('schema_version', '1');
"""


def test_schema_1_store_is_migrated_and_its_rows_are_stale(tiny, tmp_path, monkeypatch, capsys):
    sc = load_scenario(tiny)
    out = tmp_path / "old"
    out.mkdir()
    conn = sqlite3.connect(out / "results.sqlite")
    conn.executescript(SCHEMA_1)
    with conn:  # a row an older fieldctl computed, with numbers this code would not give
        conn.execute("INSERT INTO runs VALUES (?, ?, 'none', 0, NULL, ?, '0.0.1', NULL, NULL, NULL, NULL, NULL, "
                     "'old-host', '2026-01-01T00:00:00+00:00', NULL)",
                     (sc.name, sc.digest(), json.dumps({"los_pairs": 99, "error": None})))
    conn.close()
    ran = _counting(monkeypatch)
    runner.run_sweep([tiny], ["none"], 1, out, workers=1, progress=False)
    err = capsys.readouterr().err
    assert ran == [("none", 0)]
    assert "migrated from store schema 1; its 1 stored runs have no fingerprint and are never reused" in err
    assert "1 stored runs have no fingerprint (stored before fingerprints, schema 1): treated as stale" in err
    assert "reusing" not in err
    (row,) = read_csv(out / "results.csv")[1]
    assert row["los_pairs"] == 6
    with ResultStore(out / "results.sqlite") as store:
        assert store.migrated_rows == 0  # migrated once
        recs = {r.fingerprint: r for r in store.records()}
    assert set(recs) == {"", runner.fingerprint(sc, "none")[0]}
    assert recs[""].metrics["los_pairs"] == 99 and recs[""].provenance["host"] == "old-host"  # kept, as history


def test_store_keys_rows_by_fingerprint(tmp_path):
    a = RunRecord("s", "d", "m", 0, {"x": 1.0, "error": None}, {}, "aaaa")
    b = RunRecord("s", "d", "m", 0, {"x": 2.0, "error": "boom"}, {"fingerprint_parts": {"sources": {}}}, "bbbb")
    with ResultStore(tmp_path / "x.sqlite") as store:
        assert store.insert(a) and store.insert(b) and not store.insert(a)
        assert store.done_keys() == {("s", "d", "m", 0)}
        assert store.stored_fingerprints() == {("s", "d", "m", 0): {"aaaa": (None, None),
                                                                     "bbbb": ("boom", {"sources": {}})}}
        assert store.insert(dataclasses.replace(a, metrics={"x": 3.0, "error": None}), replace=True)
        got = {r.store_key: r.metrics["x"] for r in store.records()}
    assert got == {("s", "d", "m", 0, "aaaa"): 3.0, ("s", "d", "m", 0, "bbbb"): 2.0}
