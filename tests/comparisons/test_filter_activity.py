"""The safety filter's activity (issue 17): per barrier family, its change to the nominal command,
the per-step record (filter.csv) and its figure (filter_activity.png)."""

import dataclasses
import math

import numpy as np
import pytest

from comparisons import metrics as M
from fieldctl.output import FILTER_COLUMNS, read_trajectory_csv, write_filter_csv
from fieldctl.plots import FIGURE_FILES, save_run_figures
from fieldctl.scenario import SimulationSettings
from fieldctl.simulator import BARRIER_FAMILIES

from _cases import fly, two_uav_encounter


@pytest.fixture(scope="module")
def headon():
    """Two UAVs flying at each other (no jitter): the separation barrier must act."""
    sc = two_uav_encounter("headon", jitter=False)
    sc = dataclasses.replace(sc, simulation=SimulationSettings(dt=0.05, t_max=20.0, log_every=2))
    return {m: fly(m, sc)[0] for m in ("field+cbf", "field")}


def test_report_has_the_family_record_every_simulation_step(headon):
    log = headon["field+cbf"]
    rep = log.filter_reports
    assert log.extra["filter_families"] == BARRIER_FAMILIES
    assert rep["active"].shape == (log.steps, 2, len(BARRIER_FAMILIES)) and rep["active"].dtype == bool
    assert rep["relaxed_family"].shape == rep["active"].shape
    assert rep["change"].shape == (log.steps, 2)
    # change is |u - u_ref| of the flown virtual controls: at the logged steps it matches the log
    # (logged row j >= 1 holds the controls of simulation step j * log_every - 1)
    rows = np.arange(1, len(log.t) - 1)
    steps = rows * log.scenario.simulation.log_every - 1
    np.testing.assert_allclose(rep["change"][steps],
                               np.linalg.norm(log.rates[rows] - log.rates_ref[rows], axis=2), atol=1e-12)
    # a family is relaxed only where it is active (a missed row counts as active)
    assert not np.any(rep["relaxed_family"] & ~rep["active"])


def test_shares_and_change_of_a_head_on(headon):
    log = headon["field+cbf"]
    m = M.compute_metrics(log)
    for fam in BARRIER_FAMILIES:
        for part in ("active", "relaxed"):
            v = m[f"filter_{part}_share_{fam}"]
            assert 0.0 <= v <= 1.0, (fam, part, v)
    assert m["filter_active_share_separation"] > 0.0
    assert m["filter_active_share_obstacle"] == 0.0 and m["filter_active_share_geofence"] == 0.0  # no such rows
    # hand recomputation from the per-step arrays (both UAVs fly throughout)
    ch = log.filter_reports["change"]
    assert m["filter_change_mean"] == pytest.approx(float(ch.mean()))
    assert m["filter_change_p99"] == pytest.approx(float(np.percentile(ch, 99)))
    sep = BARRIER_FAMILIES.index("separation")
    assert m["filter_active_share_separation"] == pytest.approx(float(log.filter_reports["active"][:, :, sep].mean()))
    assert m["filter_change_mean"] > 0.0
    # the renamed effort keeps the old definition; control_effort is the flown controls' own
    u, ur = log.rates, log.rates_ref
    w = M.time_weights(log.t)
    old = np.nansum(np.sum((u - ur) ** 2, axis=2) * w[:, None])
    assert m["filter_change_effort"] == pytest.approx(old) and m["filter_change_effort"] > 0.0
    assert m["control_effort"] == pytest.approx(np.nansum(np.sum(u ** 2, axis=2) * w[:, None]))
    assert m["control_effort"] > 0.0


def test_method_without_filter_gives_nan(headon):
    log = headon["field"]
    m = M.compute_metrics(log)
    assert "change" not in log.filter_reports and "filter_families" not in log.extra
    for key in ("filter_change_mean", "filter_change_p99",
                *[f"filter_{p}_share_{f}" for f in BARRIER_FAMILIES for p in ("active", "relaxed")]):
        assert math.isnan(m[key]), key
    assert m["filter_change_effort"] == 0.0 and m["control_effort"] > 0.0
    e = M.empty_metrics("boom")
    assert math.isnan(e["filter_change_mean"]) and math.isnan(e["filter_active_share_separation"])
    assert tuple(e) == M.METRIC_KEYS


def test_a_filter_without_family_record_is_unknown_not_zero(headon):
    log = headon["field+cbf"]
    reports = {k: v for k, v in log.filter_reports.items() if k not in ("active", "relaxed_family")}
    bare = dataclasses.replace(log, filter_reports=reports, extra={})
    m = M.compute_metrics(bare)
    assert math.isnan(m["filter_active_share_separation"]) and math.isnan(m["filter_relaxed_share_speed_min"])
    assert m["filter_change_mean"] == pytest.approx(float(log.filter_reports["change"].mean()))


def test_the_osqp_solver_reports_the_same_families():
    from comparisons.methods import build_method
    from fieldctl.simulator import simulate

    sc = two_uav_encounter("headon", jitter=False)
    sc = dataclasses.replace(sc, simulation=SimulationSettings(dt=0.05, t_max=16.0),
                             methods={"cbf": {"solver": "osqp"}})
    ctrl, filt = build_method("field+cbf", sc)
    assert filt.config.solver == "osqp"
    log = simulate(sc, ctrl, filt, seed=0, method="field+cbf")
    assert log.extra["filter_families"] == BARRIER_FAMILIES
    m = M.compute_metrics(log)
    assert 0.0 < m["filter_active_share_separation"] <= 1.0


def test_filter_csv_and_figure(headon, tmp_path):
    log = headon["field+cbf"]
    path = write_filter_csv(log, tmp_path / "filter.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert tuple(header[:len(FILTER_COLUMNS)]) == FILTER_COLUMNS
    assert header[len(FILTER_COLUMNS):] == ([f"active_{f}" for f in BARRIER_FAMILIES]
                                            + [f"relaxed_{f}" for f in BARRIER_FAMILIES])
    col = read_trajectory_csv(path)
    assert len(col["t"]) == log.steps * 2          # one row per UAV per simulation step
    np.testing.assert_allclose(col["change"], log.filter_reports["change"].ravel(), rtol=1e-5, atol=1e-9)
    assert col["active_separation"].sum() == log.filter_reports["active"][:, :, 0].sum()
    assert write_filter_csv(headon["field"], tmp_path / "none.csv") is None
    assert not (tmp_path / "none.csv").exists()

    names = [p.name for p in save_run_figures(log, tmp_path / "cbf")]
    assert FIGURE_FILES["filter_activity"] in names and (tmp_path / "cbf" / "filter_activity.png").stat().st_size
    names = [p.name for p in save_run_figures(headon["field"], tmp_path / "field")]
    assert FIGURE_FILES["filter_activity"] not in names


def test_cli_run_writes_filter_csv_only_for_filtered_methods(tmp_path):
    from fieldctl.cli import main

    out = tmp_path / "run"
    assert main(["run", "circle-4", "--method", "field+cbf", "--set", "simulation.t_max=3", "--out", str(out),
                 "--format", "csv"]) == 0
    col = read_trajectory_csv(out / "filter.csv")
    assert set(np.unique(col["uav"]).astype(int)) == set(range(4))
    assert col["t"].max() == pytest.approx(3.0 - 0.05)
    assert "active_separation" in col
    assert main(["run", "circle-4", "--method", "field", "--set", "simulation.t_max=3", "--out", str(out),
                 "--format", "csv"]) == 0
    assert not (out / "filter.csv").exists()      # the filtered run's record is not left beside it


def test_family_columns_follow_the_row_names():
    """Each row's family (from the filter's own row names) is the column it lands in."""
    from fieldctl.obstacles import Cylinder
    from fieldctl.simulator import make_vehicle
    from safety_filter import CBFSafetyFilter, FilterConfig

    sc = dataclasses.replace(two_uav_encounter("headon", jitter=False), obstacles=(Cylinder((0.0, 60.0), 10.0),))
    filt = CBFSafetyFilter(FilterConfig(geofence=(-5000.0, 5000.0, -5000.0, 5000.0)))
    filt.reset(sc, make_vehicle(sc))
    lay = filt.layout
    assert lay.n_obs > 0 and lay.n_geo == 4
    rows = np.random.default_rng(1).random((2, lay.n_barrier)) > 0.7
    got = filt._per_family(rows)
    want = np.zeros((2, len(BARRIER_FAMILIES)), bool)
    for r in range(lay.n_barrier):
        fam = filt._row_name(r, 0).split(":")[0]
        want[:, BARRIER_FAMILIES.index(fam)] |= rows[:, r]
    np.testing.assert_array_equal(got, want)
