"""Comparison tables and plots from a hand-made results.csv with hand-computed summaries."""

import json
import math

import pytest

from comparisons import tables
from comparisons.metrics import METRIC_KEYS
from comparisons.store import write_csv_atomic

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def row(method, seed, wall, error=None, **values):
    base = {k: float("nan") for k in METRIC_KEYS}
    base.update(scenario="circle-8", method=method, seed=seed, error=error, wall_time_s=wall, los_pairs=0,
                arrived_fraction=1.0, envelope_violations=0, min_separation_m=5.0, time_to_destination_s=30.0,
                compute_us_per_uav_step_p50=10.0)
    base.update(values)
    return base


@pytest.fixture
def sweep_dir(tmp_path):
    rows = [
        row("alpha", 0, 1.0, min_separation_m=4.0, time_to_destination_s=30.0),
        row("alpha", 1, 4.0, min_separation_m=6.0, time_to_destination_s=34.0),
        # beta: seed 0 loses separation, seed 1 failed (counts at the 100 s limit).
        row("beta", 0, 2.0, los_pairs=3, min_separation_m=1.0),
        row("beta", 1, float("nan"), error="simulation: RuntimeError: boom", los_pairs=float("nan"),
            arrived_fraction=float("nan"), envelope_violations=float("nan"), min_separation_m=float("nan"),
            time_to_destination_s=float("nan"), compute_us_per_uav_step_p50=float("nan")),
    ]
    write_csv_atomic(tmp_path / "results.csv", ["scenario", "method", "seed", *METRIC_KEYS], rows)
    (tmp_path / "sweep.json").write_text(json.dumps({
        "scenarios": [{"name": "circle-8", "protection_radius": 3.0}], "methods": ["alpha", "beta"], "seeds": 2,
        "time_limit_s": 100.0, "versions": {"fieldctl_version": "0.1.0", "numpy_version": "9.9"},
        "machine": {"cpu": "Test CPU 3000", "logical_cpus": "2", "os": "TestOS"},
        "finished_at": "2030-01-02T03:04:05+00:00"}))
    return tmp_path


def test_shifted_geometric_mean():
    assert tables.shifted_geometric_mean([1.0, 4.0]) == pytest.approx(math.sqrt(11 * 14) - 10)
    assert tables.shifted_geometric_mean([5.0]) == pytest.approx(5.0)
    assert tables.shifted_geometric_mean([0.0, 0.0], shift=1.0) == pytest.approx(0.0)
    assert math.isnan(tables.shifted_geometric_mean([]))


def test_success_needs_no_error_no_los_all_arrived_no_violation():
    ok = row("a", 0, 1.0)
    assert tables.is_success(ok)
    assert not tables.is_success(dict(ok, los_pairs=1))
    assert not tables.is_success(dict(ok, arrived_fraction=0.875))
    assert not tables.is_success(dict(ok, envelope_violations=2))
    assert not tables.is_success(dict(ok, error="timeout"))


def test_summary_means_success_and_runtime_ratio(sweep_dir):
    from comparisons.store import read_csv

    _, rows = read_csv(sweep_dir / "results.csv")
    s = {x["method"]: x for x in tables.summarize(rows, 100.0)}
    a, b = s["alpha"], s["beta"]
    assert a["min_separation_m"] == (5.0, pytest.approx(math.sqrt(2.0)), 2)
    assert a["time_to_destination_s"][0] == 32.0
    assert a["success"] == 1.0 and b["success"] == 0.0 and b["errors"] == 1
    assert b["min_separation_m"][2] == 1  # the failed run has no value
    shg_a = math.sqrt(11 * 14) - 10
    shg_b = math.sqrt(12 * 110) - 10
    assert a["runtime_shgeom_s"] == pytest.approx(shg_a) and b["runtime_shgeom_s"] == pytest.approx(shg_b)
    assert a["runtime_ratio"] == pytest.approx(1.0) and b["runtime_ratio"] == pytest.approx(shg_b / shg_a)


def test_write_tables_files(sweep_dir):
    paths = tables.write_tables(sweep_dir)
    assert [p.name for p in paths] == ["table.md", "table.tex", "min_separation.png", "time_to_destination.png",
                                       "compute_time.png"]
    md = (sweep_dir / "table.md").read_text()
    ratio = (math.sqrt(12 * 110) - 10) / (math.sqrt(11 * 14) - 10)
    assert "| alpha | 2 | 0 | 100 % | 1 (2.41 s) | 5 ± 1.41 |" in md
    assert f"| beta | 2 | 1 | 0 % | {ratio:.3g} (26.3 s) | 1 (1/2) |" in md
    assert "Test CPU 3000" in md and "numpy 9.9" in md and "2030-01-02" in md and "100 s" in md
    tex = (sweep_dir / "table.tex").read_text()
    assert r"5 $\pm$ 1.41" in tex and r"\begin{tabular}" in tex and "Test CPU 3000" in tex
    for p in paths[2:]:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000


def test_tex_escape():
    assert tables.tex_escape("field+cbf_2 & 50%") == r"field+cbf\_2 \& 50\%"


def test_write_tables_without_results_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="run the sweep first"):
        tables.write_tables(tmp_path)


def test_success_needs_every_obstacle_kept_out():
    from comparisons.tables import is_success

    ok = {"error": "", "los_pairs": 0, "arrived_fraction": 1.0, "envelope_violations": 0,
          "min_obstacle_clearance_m": 2.5}
    assert is_success(ok)
    assert is_success(ok | {"min_obstacle_clearance_m": ""})  # a scenario without obstacles
    assert not is_success(ok | {"min_obstacle_clearance_m": -0.1})
    assert not is_success(ok | {"los_pairs": 1})


def test_plot_survives_equal_values_whose_mean_rounds_outside_them(tmp_path):
    from comparisons.tables import _plot

    v = 57.7  # three equal floats whose mean is not exactly 57.7
    rows = [{"scenario": "s", "method": "m", "time_to_destination_s": v} for _ in range(3)]
    path = _plot(rows, "time_to_destination_s", "t", tmp_path / "t.png", False, {})
    assert path.stat().st_size > 1000


def test_failed_criteria_names_each_criterion_with_its_value():
    ok = row("a", 0, 1.0, min_obstacle_clearance_m=2.5, min_manned_clearance_m=float("nan"))
    assert tables.failed_criteria(ok) == [] and tables.is_success(ok)
    cases = [
        (dict(los_pairs=6), ["LoS pairs 6"]),
        (dict(arrived_fraction=0.875), ["arrived 0.88"]),
        (dict(arrived_fraction=0.9996), ["arrived 0.9996"]),  # never rounded up to 1.00
        (dict(envelope_violations=2), ["envelope violations 2"]),
        (dict(min_obstacle_clearance_m=-14.6), ["obstacle entered 14.60 m deep"]),
        # a manned zone is an obstacle too: entering it fails both
        (dict(min_obstacle_clearance_m=-1.2, min_manned_clearance_m=-1.2),
         ["obstacle entered 1.20 m deep", "manned zone entered 1.20 m deep"]),
        (dict(filter_barrier_relaxed=5), ["barriers relaxed at 5 UAV-steps"]),
        (dict(error="timeout: over", los_pairs=float("nan"), arrived_fraction=float("nan")), ["run error"]),
        (dict(los_pairs=float("nan")), ["LoS pairs n/a"]),
        (dict(los_pairs=1, arrived_fraction=0.5, filter_barrier_relaxed=3),
         ["LoS pairs 1", "arrived 0.50", "barriers relaxed at 3 UAV-steps"]),
    ]
    for changes, expected in cases:
        assert tables.failed_criteria(dict(ok, **changes)) == expected, changes
        assert not tables.is_success(dict(ok, **changes))
    # the relaxed-barrier count: missing, NaN or empty (a method without a filter) is 0
    for absent in ({}, {"filter_barrier_relaxed": float("nan")}, {"filter_barrier_relaxed": ""}):
        base = {k: v for k, v in ok.items() if k != "filter_barrier_relaxed"}
        assert tables.is_success(base | absent)
    # text cells read back from a CSV count the same
    assert tables.failed_criteria(dict(ok, los_pairs="2", min_obstacle_clearance_m="")) == ["LoS pairs 2"]


def test_table_headers_say_what_success_requires(sweep_dir):
    tables.write_tables(sweep_dir)
    md = (sweep_dir / "table.md").read_text()
    tex = (sweep_dir / "table.tex").read_text()
    assert "Success requires: " + tables.SUCCESS_REQUIRES in md
    assert "Success requires: " + tables.tex_escape(tables.SUCCESS_REQUIRES) in tex
    for text in (md, tex):
        assert "0 LoS pairs (separation judged in continuous time" in text and "0 relaxed barriers" in text
        assert "manned aircraft" in text
    assert " LoS pairs | barriers relaxed |" in md  # the relaxed barriers beside LoS
