"""Streamed run output (fieldctl.stream): the Parquet and CSV files written in chunks hold the
tables of the in-memory log, carry the run's metadata, are never left half-written, and the
filter's running figures give the metrics of its per-step reports."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from comparisons.methods import build_method
from comparisons.metrics import TIMING_KEYS, compute_metrics
from fieldctl.cli import main
from fieldctl.output import filter_table, write_filter_csv, write_trajectory_csv
from fieldctl.runs import load_run
from fieldctl.scenario import load_scenario
from fieldctl.simulator import Simulator, simulate
from fieldctl.stream import RunFiles, read_metadata, run_metadata

T_MAX = 12.0  # circle-4 meets at the centre at about 8 s: the filter intervenes
CHUNK = 37  # rows per chunk: many chunks, none aligned with a step's 4 rows


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("circle-4").with_overrides(simulation={"t_max": T_MAX})


def fly(sc, method="field+cbf", sink=None, seed=0):
    controller, safety_filter = build_method(method, sc, seed)
    return simulate(sc, controller, safety_filter, seed=seed, method=method, sink=sink)


@pytest.fixture(scope="module")
def runs(scenario, tmp_path_factory):
    """The in-memory run, and the same run streamed to Parquet and to CSV."""
    root = tmp_path_factory.mktemp("stream")
    full = fly(scenario)
    streamed = {}
    for fmt in ("parquet", "csv"):
        sink = RunFiles(root / fmt, fmt, run_metadata(scenario, "field+cbf", 0), chunk_rows=CHUNK)
        streamed[fmt] = (root / fmt, fly(scenario, sink=sink), sink)
    return full, streamed


def test_parquet_holds_the_dataframe_of_the_log(runs):
    full, streamed = runs
    folder, _, sink = streamed["parquet"]
    assert sink.written == ["trajectory.parquet", "filter.parquet"]
    table = pd.read_parquet(folder / "trajectory.parquet")
    pd.testing.assert_frame_equal(table, full.to_dataframe())  # exact: full precision, the same dtypes
    names, rows = filter_table(full)
    record = pd.read_parquet(folder / "filter.parquet")
    assert tuple(record.columns) == names
    np.testing.assert_array_equal(record.to_numpy(dtype=float), rows)
    assert str(record["uav"].dtype) == "int64" and str(record["intervened"].dtype) == "bool"
    assert sorted(p.name for p in folder.iterdir()) == ["filter.parquet", "trajectory.parquet"]  # no temporary


def test_csv_is_the_csv_of_the_log_byte_for_byte(runs, tmp_path):
    full, streamed = runs
    folder, _, sink = streamed["csv"]
    assert sink.written == ["trajectory.csv", "filter.csv"]
    ref = write_trajectory_csv(full, tmp_path / "trajectory.csv")
    assert (folder / "trajectory.csv").read_bytes() == ref.read_bytes()
    ref = write_filter_csv(full, tmp_path / "filter.csv")
    assert (folder / "filter.csv").read_bytes() == ref.read_bytes()


def test_parquet_metadata(runs, scenario):
    _, streamed = runs
    folder = streamed["parquet"][0]
    for name in ("trajectory.parquet", "filter.parquet"):
        meta = read_metadata(folder / name)
        assert meta["scenario"] == "circle-4" and meta["scenario_hash"] == scenario.digest()
        assert meta["method"] == "field+cbf" and meta["seed"] == "0"
        versions = json.loads(meta["versions"])
        assert {"fieldctl", "numpy", "pyarrow", "python"} <= set(versions)


def same(a, b):
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def test_streamed_log_keeps_the_filter_figures_not_the_reports(runs):
    full, streamed = runs
    m_full = compute_metrics(full)
    for _, lean, _ in streamed.values():
        assert lean.filter_reports == {} and lean.filter_summary["steps"] == full.steps
        assert lean.extra["filter_families"] == full.extra["filter_families"]
        m_lean = compute_metrics(lean)
        assert [k for k in m_full if k not in TIMING_KEYS and not same(m_full[k], m_lean[k])] == []
        np.testing.assert_array_equal(lean.states, full.states)
    assert m_full["filter_interventions"] > 0 and m_full["filter_active_share_separation"] > 0  # not all zeros


def test_filter_figures_with_a_lost_uav(tmp_path):
    sc = load_scenario("circle-4+lose1").with_overrides(simulation={"t_max": 8.0})
    assert sc.faults.losses
    full = fly(sc)
    lean = fly(sc, sink=RunFiles(tmp_path, "parquet"))
    m_full, m_lean = compute_metrics(full), compute_metrics(lean)
    assert [k for k in m_full if k not in TIMING_KEYS and not same(m_full[k], m_lean[k])] == []


def test_keep_filter_reports(scenario, tmp_path):
    log = fly(scenario, sink=RunFiles(tmp_path, "csv", keep_filter_reports=True))
    assert log.filter_summary is None and log.filter_reports["change"].shape == (log.steps, 4)


class Explodes:
    """The field's controller until ``at`` seconds, then an error (a run that fails mid-way)."""

    def __init__(self, inner, at, error=RuntimeError):
        self.inner, self.at, self.error = inner, at, error
        self.name = "explodes"

    def reset(self, *args):
        return self.inner.reset(*args)

    def command(self, view):
        if view.t >= self.at:
            raise self.error("boom")
        return self.inner.command(view)


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_a_failed_run_leaves_no_half_written_file(scenario, tmp_path, fmt, error):
    fly(scenario, sink=RunFiles(tmp_path, fmt, chunk_rows=CHUNK))  # an earlier run's files
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert set(before) == {f"trajectory.{fmt}", f"filter.{fmt}"}
    controller, safety_filter = build_method("field+cbf", scenario, 0)
    sink = RunFiles(tmp_path, fmt, chunk_rows=CHUNK)
    with pytest.raises(error, match="boom"):
        Simulator(scenario, Explodes(controller, 2.0, error), safety_filter, sink=sink).run()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # untouched, no temporary left


def test_run_one_streams_the_methods_run_and_not_the_reference_run(scenario, tmp_path):
    from comparisons.runner import run_one

    sink = RunFiles(tmp_path, "parquet", keep_log=True)
    log, metrics = run_one(scenario, "field", 0, sink=sink)
    assert sink.written == ["trajectory.parquet"] and log.method == "field" and log.filter_summary is None
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "trajectory.parquet"), log.to_dataframe())
    assert math.isfinite(metrics["dep"])  # the reference run was flown (for DEP), unstreamed
    assert log.track_summary is None
    # by default the metrics are judged as the run streams: the log keeps a thinned copy of the rows
    lean, lean_metrics = run_one(scenario, "field", 0, sink=RunFiles(tmp_path / "lean", "parquet"))
    assert lean.track_summary is not None and 2 <= len(lean.t) < len(log.t) and lean.t[-1] == log.t[-1]
    assert pd.read_parquet(tmp_path / "lean" / "trajectory.parquet").shape == (len(log.t) * 4, 12)
    assert [k for k in metrics if k not in TIMING_KEYS and not same(metrics[k], lean_metrics[k])] == []


def test_cli_run_writes_parquet_by_default_and_csv_on_request(tmp_path, capsys):
    out = tmp_path / "c4"
    args = ["run", "circle-4", "--method", "field+cbf", "--set", f"simulation.t_max={T_MAX}", "--out", str(out)]
    assert main(args) == 0
    assert "wrote trajectory.parquet, filter.parquet, scenario.json, metrics.json" in capsys.readouterr().out
    run = load_run(out)
    assert run.metadata["method"] == "field+cbf" and run.metadata["scenario"] == "circle-4"
    sc = load_scenario("circle-4").with_overrides(simulation={"t_max": T_MAX})
    full = fly(sc)
    pd.testing.assert_frame_equal(run.trajectory, full.to_dataframe())
    assert len(run.filter) == full.steps * 4 and str(run.filter["slack"].dtype) == "float64"
    m = compute_metrics(full)
    assert all(same(run.metrics[k], m[k]) or (run.metrics[k] is None and math.isnan(m[k]))
               for k in m if k not in TIMING_KEYS and k != "dep" and k != "dep_episodes")

    assert main(args + ["--format", "csv"]) == 0
    assert "wrote trajectory.csv, filter.csv, scenario.json, metrics.json" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["filter.csv", "metrics.json", "scenario.json",
                                                     "trajectory.csv"]  # the Parquet files are gone
    assert (out / "trajectory.csv").read_bytes() == write_trajectory_csv(full, tmp_path / "t.csv").read_bytes()
    run = load_run(out)
    assert run.metadata == {}
    pd.testing.assert_frame_equal(run.trajectory, full.to_dataframe(), check_exact=False, rtol=1e-9, atol=1e-12)

    assert main(["run", "circle-4", "--method", "field", "--set", f"simulation.t_max={T_MAX}", "--out", str(out)]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "scenario.json", "trajectory.parquet"]
