"""The scaling study: rows per method and N, the stop rule at the stated limits, the plot."""

import math
import time

import pytest

from comparisons import scaling
from comparisons.methods import REGISTRY, register
from comparisons.methods.none import StraightToGoal
from comparisons.store import read_csv
from fieldctl.guidance import cruise_speed

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class Slow(StraightToGoal):
    def command(self, view):
        time.sleep(0.03)
        return super().command(view)


@pytest.fixture
def slow_method():
    name = "test-scaling-slow"
    register(name, "sleeps 30 ms per step")(lambda sc, seed=0: (Slow(cruise_speed(sc)), None))
    yield name
    REGISTRY.pop(name, None)


def test_scaling_rows_and_plot(tmp_path):
    path = scaling.run_scaling(["none", "field"], [4, 2], tmp_path, t_max_s=2.0, progress=False)
    cols, rows = read_csv(path)
    assert cols == list(scaling.COLUMNS)
    assert [(r["method"], r["uav_count"]) for r in rows] == [("none", 2), ("none", 4), ("field", 2), ("field", 4)]
    for r in rows:
        assert r["status"] == "ok" and r["error"] is None
        assert r["steps"] == 40 and r["sim_time_s"] == pytest.approx(2.0)
        assert 0 < r["step_ms_p50"] <= r["step_ms_p99"] <= r["step_ms_max"]
        assert r["us_per_uav_step_p50"] == pytest.approx(r["step_ms_p50"] * 1e3 / r["uav_count"])
        assert r["planner_solves"] == 0 and math.isnan(r["planner_solve_max_s"])
    png = (tmp_path / "scaling.png").read_bytes()
    assert png.startswith(PNG_MAGIC) and len(png) > 5000
    # which limit binds first: the run's normalised margins, the tightest per method and N
    for r in rows:
        assert math.isfinite(r["margin_separation_min_norm"]) and math.isfinite(r["margin_alt_floor_min_norm"])
        assert r["tightest_separation_min_norm"] == r["margin_separation_min_norm"]  # one seed
        tight = {k.removeprefix("tightest_").removesuffix("_min_norm"): v for k, v in r.items()
                 if k.startswith("tightest_") and math.isfinite(v)}
        assert r["binding_limit"] == min(tight, key=tight.get)
    png = (tmp_path / "scaling_margins.png").read_bytes()
    assert png.startswith(PNG_MAGIC) and len(png) > 5000


def test_method_stops_growing_at_the_solve_limit(tmp_path):
    path = scaling.run_scaling(["none"], [2, 4, 8], tmp_path, t_max_s=1.0, solve_limit_s=1e-9, progress=False)
    _, rows = read_csv(path)
    assert [(r["uav_count"], r["status"]) for r in rows] == [(2, "over solve limit"), (4, "skipped"), (8, "skipped")]
    assert "over the per-solve limit of 1e-09 s" in rows[0]["error"]
    assert rows[1]["error"] == "not run: over solve limit at N = 2"


def test_method_stops_growing_at_the_run_limit(tmp_path, slow_method):
    t0 = time.perf_counter()
    path = scaling.run_scaling([slow_method, "none"], [2, 4], tmp_path, t_max_s=5.0, time_limit_s=1.5,
                               progress=False)
    assert time.perf_counter() - t0 < 10.0
    _, rows = read_csv(path)
    status = {(r["method"], r["uav_count"]): r["status"] for r in rows}
    assert status == {(slow_method, 2): "over run limit", (slow_method, 4): "skipped", ("none", 2): "ok",
                      ("none", 4): "ok"}


def test_pool_gives_the_same_rows(tmp_path):
    path = scaling.run_scaling(["none", "field"], [2, 3], tmp_path, t_max_s=1.0, workers=2, progress=False)
    _, rows = read_csv(path)
    assert [(r["method"], r["uav_count"], r["status"], r["steps"]) for r in rows] == \
        [("none", 2, "ok", 20), ("none", 3, "ok", 20), ("field", 2, "ok", 20), ("field", 3, "ok", 20)]


def test_bad_sizes_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="sizes"):
        scaling.run_scaling(["none"], [1, 2], tmp_path, progress=False)
