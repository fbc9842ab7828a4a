"""The Python API: RunLog.to_dataframe, fieldctl.load_run and the packages' exports."""

import importlib
import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import fieldctl
from fieldctl.cli import main
from fieldctl.errors import UserError
from fieldctl.field import FieldController
from fieldctl.output import FILTER_COLUMNS, TRAJECTORY_COLUMNS, TRAJECTORY_DTYPES, write_trajectory_csv
from fieldctl.runs import Run, load_run
from fieldctl.scenario import load_scenario
from fieldctl.simulator import simulate
from fieldctl.vehicle import CHI, GAMMA

T_MAX = 25.0  # circle-4 arrives at about 19 s: rows before and after the arrivals


def field_for(sc):
    return FieldController(sc.field_params, sc.protection_radius, sc.protection_height,
                           (sc.envelope.v_min, sc.envelope.v_max))


@pytest.fixture(scope="module")
def circle_log():
    sc = load_scenario("circle-4").with_overrides(simulation={"t_max": T_MAX})
    return simulate(sc, field_for(sc), seed=0, method="field")


def as_contract(frame):
    """A table read back with pandas, in the dtypes of the data contract (``arrived`` 0/1 -> bool)."""
    return frame.astype(TRAJECTORY_DTYPES)


def test_to_dataframe_is_the_csv_read_back(circle_log, tmp_path):
    df = circle_log.to_dataframe()
    path = write_trajectory_csv(circle_log, tmp_path / "trajectory.csv")
    read = pd.read_csv(path)
    assert tuple(df.columns) == tuple(read.columns) == TRAJECTORY_COLUMNS
    assert {c: str(d) for c, d in df.dtypes.items()} == TRAJECTORY_DTYPES
    assert str(read["uav"].dtype) == "int64" and set(read["arrived"]) == {0, 1}  # the file's integers
    assert (read.dtypes[[c for c in TRAJECTORY_COLUMNS if TRAJECTORY_DTYPES[c] == "float64"]] == "float64").all()
    # the file keeps 10 significant digits (t 4 decimals), the frame full precision
    pd.testing.assert_frame_equal(df, as_contract(read), check_exact=False, rtol=1e-9, atol=1e-12)
    assert df["arrived"].any() and not df["arrived"].all()
    assert df[["phi", "n", "T"]][df["t"] == 0].isna().all().all()  # no control has acted at t = 0


def test_to_dataframe_rows_and_column_order(circle_log):
    df = circle_log.to_dataframe()
    k, n = circle_log.states.shape[:2]
    assert len(df) == k * n and list(df["uav"][:n]) == list(range(n))
    np.testing.assert_array_equal(df["chi"].to_numpy(), circle_log.states[:, :, CHI].reshape(-1))
    np.testing.assert_array_equal(df["gamma"].to_numpy(), circle_log.states[:, :, GAMMA].reshape(-1))
    df.loc[:, "x"] = 0.0  # a copy: the log is left alone
    assert np.abs(circle_log.states[:, :, 0]).max() > 0


@pytest.fixture(scope="module")
def filtered_run(tmp_path_factory):
    """A short real run of a filtered method through the command line, and the same run in Python."""
    from comparisons.runner import run_one

    out = tmp_path_factory.mktemp("runs") / "c4"
    assert main(["run", "circle-4", "--method", "field+cbf", "--set", "simulation.t_max=5", "--out", str(out),
                 "--format", "csv"]) == 0
    sc = load_scenario("circle-4").with_overrides(simulation={"t_max": 5.0})
    log, metrics = run_one(sc, "field+cbf", 0, reference=False)
    return out, log, metrics


def test_load_run_round_trip(filtered_run):
    out, log, metrics = filtered_run
    run = fieldctl.load_run(out)
    assert isinstance(run, Run) and run.path == out and run.error is None
    pd.testing.assert_frame_equal(run.trajectory, log.to_dataframe(), check_exact=False, rtol=1e-9, atol=1e-12)
    assert run.metrics == json.loads((out / "metrics.json").read_text())
    assert run.metrics["steps"] == metrics["steps"] and run.metrics["los_pairs"] == metrics["los_pairs"]
    assert run.scenario["name"] == "circle-4" and run.scenario["seed"] == 0
    assert run.scenario["simulation"]["t_max"] == 5.0
    assert run.figures == ()
    f = run.filter
    assert tuple(f.columns[:len(FILTER_COLUMNS)]) == FILTER_COLUMNS
    families = log.extra["filter_families"]
    assert list(f.columns[len(FILTER_COLUMNS):]) == ([f"active_{x}" for x in families]
                                                     + [f"relaxed_{x}" for x in families])
    assert str(f["uav"].dtype) == "int64" and str(f["change"].dtype) == "float64"
    assert all(str(f[c].dtype) == "bool" for c in ("intervened", "infeasible", "fallback", *f.columns[7:]))
    assert len(f) == log.count * np.asarray(log.filter_reports["change"]).shape[0]
    np.testing.assert_array_equal(f["intervened"].to_numpy(),
                                  np.asarray(log.filter_reports["intervened"]).reshape(-1).astype(bool))
    assert "c4" in repr(run) and "filter=yes" in repr(run)


def test_load_run_of_a_method_without_filter(circle_log, tmp_path):
    write_trajectory_csv(circle_log, tmp_path / "trajectory.csv")
    (tmp_path / "metrics.json").write_text('{"steps": 3, "error": null, "min_separation_m": null}')
    (tmp_path / "summary.png").write_bytes(b"")
    run = load_run(str(tmp_path))
    assert run.filter is None and run.scenario is None and run.metrics["min_separation_m"] is None
    assert run.figures == (tmp_path / "summary.png",)


def test_load_run_prefers_parquet(filtered_run, monkeypatch, tmp_path):
    out, log, _ = filtered_run
    for name in ("trajectory.csv", "metrics.json"):
        (tmp_path / name).write_bytes((out / name).read_bytes())
    (tmp_path / "trajectory.parquet").write_bytes(b"PAR1")
    wanted = log.to_dataframe().assign(x=lambda d: d["x"] + 1.0)
    wanted["arrived"] = wanted["arrived"].astype("int64")  # a writer may store the flag as a number
    seen = []

    def read_parquet(path, *args, **kwargs):
        seen.append(path)
        return wanted.copy()

    monkeypatch.setattr(pd, "read_parquet", read_parquet)
    run = load_run(tmp_path)
    assert seen == [tmp_path / "trajectory.parquet"]
    pd.testing.assert_frame_equal(run.trajectory, as_contract(wanted))

    def no_engine(path, *args, **kwargs):
        raise ImportError("Unable to find a usable engine")

    monkeypatch.setattr(pd, "read_parquet", no_engine)  # no engine: the CSV of the same table
    pd.testing.assert_frame_equal(load_run(tmp_path).trajectory, log.to_dataframe(), check_exact=False, rtol=1e-9,
                                  atol=1e-12)
    (tmp_path / "trajectory.csv").unlink()
    with pytest.raises(ImportError, match="pyarrow"):
        load_run(tmp_path)

    monkeypatch.setattr(pd, "read_parquet", lambda path, *a, **k: wanted.drop(columns=["gamma"]))
    with pytest.raises(UserError, match=r"trajectory\.parquet: expected the columns t, uav, x"):
        load_run(tmp_path)


def test_load_run_missing_folder(tmp_path):
    where = tmp_path / "nowhere"
    with pytest.raises(UserError) as err:
        load_run(where)
    assert str(err.value) == f"{where}: no such run folder (expected the --out DIR of `fieldctl run`)"


def test_load_run_folder_without_trajectory(tmp_path):
    (tmp_path / "scenario.json").write_text("{}")
    with pytest.raises(UserError) as err:
        load_run(tmp_path)
    assert str(err.value) == (f"{tmp_path}: not a run folder: expected trajectory.csv (or trajectory.parquet), "
                              "as `fieldctl run ... --out DIR` writes")
    (tmp_path / "metrics.json").write_text('{"error": "SimulationError: non-finite state"}')
    with pytest.raises(UserError, match="the failed run's error: SimulationError: non-finite state"):
        load_run(tmp_path)


def test_load_run_unreadable_metrics_and_tables(circle_log, tmp_path):
    write_trajectory_csv(circle_log, tmp_path / "trajectory.csv")
    with pytest.raises(UserError, match=r"expected metrics\.json beside the trajectory"):
        load_run(tmp_path)
    (tmp_path / "metrics.json").write_text("{not json")
    with pytest.raises(UserError, match=rf"^{tmp_path / 'metrics.json'}: not readable as JSON"):
        load_run(tmp_path)
    (tmp_path / "metrics.json").write_text("[1, 2]")
    with pytest.raises(UserError, match="expected a JSON object"):
        load_run(tmp_path)
    (tmp_path / "metrics.json").write_text("{}")
    (tmp_path / "trajectory.csv").write_text("a,b\n1,2\n")
    with pytest.raises(UserError, match=r"trajectory\.csv: expected the columns t, uav, x, y, h, V, gamma, chi"):
        load_run(tmp_path)
    (tmp_path / "file").write_text("")
    with pytest.raises(UserError, match="not a folder"):
        load_run(tmp_path / "file")


PACKAGES = ("fieldctl", "safety_filter", "comparisons")


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_is_importable(package):
    module = importlib.import_module(package)
    assert module.__all__ and len(set(module.__all__)) == len(module.__all__)
    for name in module.__all__:
        assert getattr(module, name) is not None, name
        assert name in dir(module)
    namespace: dict = {}
    exec(f"from {package} import *", namespace)
    assert set(module.__all__) <= set(namespace)
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        module.no_such_name  # noqa: B018


def test_importing_fieldctl_is_cheap_and_keeps_the_layering():
    code = ("import sys, fieldctl\n"
            "assert not {'numpy', 'numba', 'scipy', 'pandas'} & set(sys.modules), sorted(sys.modules)\n"
            "for name in fieldctl.__all__: getattr(fieldctl, name)\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('safety_filter', 'comparisons', 'matplotlib', "
            "'casadi', 'pandas')]\n"
            "assert not bad, bad\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
