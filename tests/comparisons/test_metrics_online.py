"""The metrics judged as a run streams (comparisons.metrics.track): fed chunk by chunk, their
tallies give the metrics of the whole log (integers, minima and maxima exactly, sums up to
rounding), whatever the chunk size, with a UAV lost mid-run too; and a few tallies by hand."""

import math

import numpy as np
import pytest

import fieldctl.simulator as simulator
from comparisons.methods import build_method
from comparisons.metrics import METRIC_KEYS, STRING_KEYS, TIMING_KEYS, compute_metrics
from comparisons.metrics._common import Chunk
from comparisons.metrics.envelope import EnvelopeTally
from comparisons.metrics.paths import EffortTally, PathTally
from comparisons.metrics.track import TrackMetrics
from fieldctl.scenario import load_scenario
from fieldctl.simulator import THINNED_ROWS, simulate

T_MAX = 10.0  # circle-4 meets at the centre at about 8 s: conflicts, the filter intervenes


def fly(sc, track=None, method="field+cbf"):
    controller, safety_filter = build_method(method, sc, 0)
    return simulate(sc, controller, safety_filter, seed=0, method=method, track=track)


def summed(key: str) -> bool:
    """Keys that are sums of floats over the rows (times, integrals, lengths and their ratios)."""
    return (key.endswith(("_time_s", "_time_near_s")) or key in ("work_J", "control_effort", "filter_change_effort",
                                                                  "path_efficiency", "extra_distance_pct"))


def differences(full: dict, lean: dict) -> list:
    out = []
    for k in METRIC_KEYS:
        if k in TIMING_KEYS:
            continue
        a, b = full[k], lean[k]
        if k in STRING_KEYS or isinstance(a, (int, np.integer)):
            same = a == b and type(a) is type(b)
        elif math.isnan(a):
            same = math.isnan(b)
        elif summed(k):
            same = math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)
        else:
            same = a == b  # minima, maxima, counts as floats: exactly
        if not same:
            out.append((k, a, b))
    return out


@pytest.fixture(scope="module", params=["circle-4", "circle-4+lose1"])
def full(request):
    sc = load_scenario(request.param).with_overrides(simulation={"t_max": T_MAX})
    return sc, fly(sc), None


@pytest.mark.parametrize("rows", [1, 3, None])  # chunks of one row, of a few, the whole log
def test_streamed_metrics_are_the_whole_logs(full, rows, monkeypatch):
    sc, log, _ = full
    n = sc.count
    monkeypatch.setattr(simulator, "TRACK_CHUNK_ROWS", n * (rows or 10**6))
    lean = fly(sc, TrackMetrics(sc))
    assert lean.track_summary is not None and lean.steps == log.steps
    assert len(lean.t) <= THINNED_ROWS + 2 and lean.t[0] == 0.0 and lean.t[-1] == log.t[-1]
    m_full, m_lean = compute_metrics(log), compute_metrics(lean)
    assert differences(m_full, m_lean) == []
    assert m_full["conflicts"] > 0 and m_full["filter_interventions"] > 0 and math.isfinite(m_full["swarm_order"])
    if rows is None:  # one chunk: the very computation of the batch functions
        assert [k for k in METRIC_KEYS if k not in TIMING_KEYS and summed(k)
                and not (m_full[k] == m_lean[k] or math.isnan(m_full[k]) and math.isnan(m_lean[k]))] == []


def test_a_lost_uavs_rows_are_left_out_as_in_the_log(monkeypatch):
    """The loss comes due at a logged row's time: that row is handed over only after it."""
    sc = load_scenario("circle-4+lose1").with_overrides(simulation={"t_max": T_MAX})
    monkeypatch.setattr(simulator, "TRACK_CHUNK_ROWS", sc.count)
    lean = fly(sc, TrackMetrics(sc), method="field")
    assert np.isfinite(lean.removal_time).sum() == 1
    assert differences(compute_metrics(fly(sc, method="field")), compute_metrics(lean)) == []


def test_swarm_metrics_off():
    sc = load_scenario("circle-4").with_overrides(simulation={"t_max": 3.0})
    m = compute_metrics(fly(sc, TrackMetrics(sc, swarm=False), method="field"))
    assert math.isnan(m["swarm_order"]) and math.isnan(m["formation_shape_error"]) and m["steps"] > 0


# --------------------------------------------------------------------------------------------
# by hand: two UAVs flying along x at 10 m/s, logged at t = 0, 1, 2, 3, one row per chunk
def hand_chunks():
    t = np.arange(4.0)
    states = np.zeros((4, 2, 6))
    states[:, :, 0] = 10.0 * t[:, None]  # x
    states[:, :, 2] = 100.0  # h
    states[:, :, 3] = [[10.0, 10.0], [10.0, 12.0], [10.0, 40.0], [10.0, 10.0]]  # V: UAV 1 too fast at row 2
    controls = np.full((4, 2, 3), np.nan)
    controls[1:] = [0.0, 1.0, 5.0]  # phi, n, T = 5 N
    rates = np.full((4, 2, 3), np.nan)
    rates[1:] = [1.0, 2.0, 0.0]  # |u|^2 = 5
    rates_ref = np.array(rates)
    rates_ref[1:, :, 0] = 0.0  # |u - u_ref|^2 = 1
    fly = np.ones((4, 2), bool)
    chunks, prev = [], None
    for k in range(4):
        c = Chunk(t[k:k + 1], states[k:k + 1], controls[k:k + 1], rates_ref[k:k + 1], rates[k:k + 1],
                  fly[k:k + 1], k, prev)
        chunks.append(c)
        prev = c.last()
    return chunks


def test_effort_by_hand():
    sc = load_scenario("circle-4")
    tally = EffortTally(sc)
    for c in hand_chunks():
        tally.add(c)
    # work: T V dt with V the mean of the interval's ends: UAV 0 3 * 5 * 10; UAV 1 5 * (11 + 26 + 25)
    assert tally.work == pytest.approx(150.0 + 5.0 * 62.0, rel=1e-15)
    assert tally.control == pytest.approx(2 * 3 * 5.0, rel=1e-15)  # 2 UAVs, 3 s, |u|^2 = 5
    assert tally.change == pytest.approx(2 * 3 * 1.0, rel=1e-15)


def test_paths_and_envelope_by_hand():
    sc = load_scenario("circle-4")
    paths, env = PathTally(2), EnvelopeTally(sc)
    arrival = np.array([np.nan, 2.0])  # UAV 1 arrives at t = 2: its segments after that are not counted
    for c in hand_chunks():
        paths.add(c, arrival)
        env.add(c)
    np.testing.assert_array_equal(paths.flown, [30.0, 20.0])
    res = env.result()
    v_max = sc.envelope.v_max
    assert res["V_count"] == 1 and res["V_time_s"] == 1.0 and res["V_excess"] == 40.0 - v_max
    assert res["total"] == 1 + res["h_count"] + res["climb_rate_count"] + res["descent_rate_count"]


@pytest.mark.parametrize("kind", ["normal", "mostly-zero", "ties", "with-nan"])
def test_spilled_sample_percentiles_are_numpys(kind):
    """The filter's solve times and changes of a streamed run wait on disk: the percentiles of the
    filter_* keys are numpy's to the bit, whatever the ties, the zeros and the NaNs."""
    from fieldctl.stream import SpilledSample

    rng = np.random.default_rng(7)
    n = 70_001
    a = {"normal": rng.normal(size=n), "mostly-zero": np.where(rng.random(n) < 0.9, 0.0, rng.exponential(size=n)),
         "ties": rng.integers(0, 3, n) * 1e-6,
         "with-nan": np.where(rng.random(n) < 0.1, np.nan, rng.normal(size=n))}[kind]
    sample = SpilledSample()
    for lo in range(0, n, 9_999):
        sample.append(a[lo:lo + 9_999])
    finite = a[np.isfinite(a)]
    for q in (0, 1, 50, 99, 99.9, 100):
        assert sample.percentile(q) == np.percentile(finite, q)
    assert sample.mean() == pytest.approx(finite.mean(), rel=1e-12)
    np.testing.assert_array_equal(sample.values(), a)
    assert math.isnan(SpilledSample().percentile(50))
