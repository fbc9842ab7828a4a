"""Continuous-time separation (fieldctl.separation) against hand-computed closest approaches."""

import dataclasses
import math

import numpy as np
import pytest


from fieldctl.scenario import load_scenario
from fieldctl.separation import SeparationMonitor, interpolation_error_bound, segment_approach, track_separation
from fieldctl.simulator import simulate
from fieldctl.vehicle import FixedWing

R, H = 3.0, 1.0


def one(d0, d1, r=R, h=H):
    res = segment_approach(np.array([d0], float), np.array([d1], float), r, h)
    return float(res.min_horizontal[0]), float(res.min_scaled[0]), float(res.los_fraction[0])


def test_head_on_passes_through_and_is_in_los_for_the_middle_three_tenths():
    # x(s) = 10 - 20 s: |x| < 3 for s in (0.35, 0.65)
    min_h, min_s, frac = one((10, 0, 0), (-10, 0, 0))
    assert min_h == 0.0 and min_s == 0.0
    assert frac == pytest.approx(0.3)


def test_crossing_with_offset():
    # d(s) = (-10 + 20 s, 12 - 20 s): closest at s = 0.55, d = (1, 1); |d|^2 < 9 where
    # 800 s^2 - 880 s + 235 < 0, i.e. s in (880 -+ sqrt(22400)) / 1600
    min_h, _, frac = one((-10, 12, 0), (10, -8, 0))
    assert min_h == pytest.approx(math.sqrt(2.0))
    assert frac == pytest.approx(2.0 * math.sqrt(22400.0) / 1600.0)


def test_parallel_inside_and_outside():
    assert one((0, 2, 0.5), (0, 2, 0.5)) == pytest.approx((2.0, math.hypot(2.0, 1.5) / 3.0, 1.0))
    min_h, _, frac = one((0, 4, 0), (0, 4, 0))
    assert min_h == 4.0 and frac == 0.0


def test_vertical_overlap_ending_mid_step():
    # dh(s) = 4 s: co-altitude for s < 1/4, horizontal 1 m throughout
    assert one((1, 0, 0), (1, 0, 4))[::2] == pytest.approx((1.0, 0.25))
    # x(s) = 5 - 10 s: the horizontal closest point (s = 1/2) lies after the overlap ends, so the
    # co-altitude minimum is at s = 1/4 (x = 2.5), and LoS lasts from s = 0.2 to 0.25
    min_h, min_s, frac = one((5, 0, 0), (-5, 0, 4))
    assert min_h == pytest.approx(2.5)
    assert frac == pytest.approx(0.05)
    # spheroidal: |(5 - 10 s, 0, 3 * 4 s)|^2 is least at s = 100 / 488
    s = 100.0 / 488.0
    assert min_s == pytest.approx(math.hypot(5 - 10 * s, 12 * s) / 3.0)


def test_never_co_altitude_has_no_horizontal_minimum():
    min_h, min_s, frac = one((0.5, 0, 5), (0.5, 0, 3))
    assert min_h == math.inf and frac == 0.0
    assert min_s == pytest.approx(math.hypot(0.5, 9.0) / 3.0)


def test_grazing_pass_between_two_samples_is_caught():
    # Two UAVs head-on with a 2.9 m lateral offset; samples 1 s apart at +-10 m along track.
    pos = np.array([[[-10.0, 0.0, 50.0], [10.0, 2.9, 50.0]],
                    [[10.0, 0.0, 50.0], [-10.0, 2.9, 50.0]]])
    t = np.array([0.0, 1.0])
    sampled = min(math.hypot(*(p[0, :2] - p[1, :2])) for p in pos)
    assert sampled > R  # the samples alone see no LoS
    s = track_separation(t, pos, R, H)
    assert s.los_pairs == 1 and s.min_separation_m == pytest.approx(2.9)
    # |dx| < sqrt(9 - 2.9^2) for dx(s) = 20 - 40 s
    assert s.los_time_s == pytest.approx(2.0 * math.sqrt(9.0 - 2.9**2) / 40.0)
    assert s.intrusion_severities(R) == pytest.approx([(3.0 - 2.9) / 3.0])


def test_monitor_masks_uavs_not_flying_and_keeps_pair_keys():
    mon = SeparationMonitor(3, R, H)
    p = np.array([[0.0, 0, 50], [1.0, 0, 50], [2.0, 0, 50]])
    mon.update(p, p, 1.0, np.array([True, False, True]))
    s = mon.summary()
    assert s.los_keys.tolist() == [0 * 3 + 2] and s.min_separation_m == 2.0
    assert s.los_pair_time_s.tolist() == [1.0]


def test_wide_search_finds_a_far_minimum_and_many_uavs_match_brute_force():
    rng = np.random.default_rng(3)
    n = 40  # above the 16 of the pairwise path: the k-d tree path
    p0 = rng.uniform([-60, -60, 48], [60, 60, 52], (n, 3))
    p1 = p0 + rng.normal(0, 3.0, (n, 3)) * [1, 1, 0.2]
    mon = SeparationMonitor(n, R, H)
    mon.update(p0, p1, 0.5)
    s = mon.summary()
    i, j = np.triu_indices(n, 1)
    res = segment_approach(p0[j] - p0[i], p1[j] - p1[i], R, H)
    assert s.min_separation_m == pytest.approx(float(res.min_horizontal.min()))
    assert s.min_scaled_separation == pytest.approx(float(res.min_scaled.min()))
    assert s.los_pairs == int((res.los_fraction > 0).sum())
    assert s.los_time_s == pytest.approx(float(res.los_fraction.sum()) * 0.5)
    # far apart: only the widening search can find the 500 m
    far = SeparationMonitor(2, R, H)
    q = np.array([[0.0, 0, 50], [500.0, 0, 50]])
    far.update(q, q, 1.0)
    assert far.summary().min_separation_m == pytest.approx(500.0)


def test_interpolation_bound_of_the_default_airframe():
    a = FixedWing().acceleration_bound()
    assert 20.0 < a < 50.0
    assert interpolation_error_bound(a, 0.05) == pytest.approx(a * 0.05**2 / 4.0)


def _separation_keys(log):
    s = log.separation
    return (s.min_separation_m, s.min_scaled_separation, s.los_keys.tolist(), s.los_time_s)


def test_log_every_changes_no_separation_metric():
    from comparisons.metrics import compute_metrics
    from comparisons.methods.none import build

    sc = load_scenario("circle-8")
    sc10 = sc.with_overrides(simulation=dataclasses.replace(sc.simulation, log_every=10))
    logs = [simulate(s, build(s, 0)[0], None, seed=0) for s in (sc, sc10)]
    assert len(logs[1].t) < len(logs[0].t) / 5
    assert _separation_keys(logs[0]) == _separation_keys(logs[1])
    keys = ("min_separation_m", "min_scaled_separation", "los_pairs", "los_time_s", "intrusion_severity_max")
    m0, m1 = (compute_metrics(lg) for lg in logs)
    assert [m0[k] for k in keys] == [m1[k] for k in keys]
    assert m0["los_pairs"] > 0  # the straight-line reference collides: the check is not vacuous


def test_kept_candidate_list_misses_no_pair_over_many_steps():
    """Random motion of 40 UAVs over 60 steps (some lost midway) against every pair at every step."""
    rng = np.random.default_rng(11)
    n, steps, dt = 40, 60, 0.1
    pos = rng.uniform([-40, -40, 49], [40, 40, 51], (n, 3))
    vel = rng.normal(0.0, 8.0, (n, 3)) * [1, 1, 0.05]
    mon = SeparationMonitor(n, R, H)
    best, los, los_t = math.inf, set(), 0.0
    i, j = np.triu_indices(n, 1)
    flying = np.ones(n, bool)
    for k in range(steps):
        if k == 30:
            flying[:5] = False
        vel += rng.normal(0.0, 4.0, (n, 3)) * [1, 1, 0.05] * dt
        new = np.where(flying[:, None], pos + vel * dt, pos)
        mon.update(pos, new, dt, flying.copy())
        res = segment_approach(pos[j] - pos[i], new[j] - new[i], R, H)
        ok = flying[i] & flying[j]
        best = min(best, float(res.min_horizontal[ok].min()))
        hit = ok & (res.los_fraction > 0)
        los |= {(int(a), int(b)) for a, b in zip(i[hit], j[hit])}
        los_t += float(res.los_fraction[hit].sum()) * dt
        pos = new
    s = mon.summary()
    assert s.min_separation_m == pytest.approx(best)
    assert s.los_pairs == len(los) > 0
    assert s.los_time_s == pytest.approx(los_t)


def test_the_module_examples_hold():
    import doctest

    import fieldctl.separation

    result = doctest.testmod(fieldctl.separation)
    assert result.attempted >= 5 and result.failed == 0
