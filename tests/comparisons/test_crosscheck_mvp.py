"""``mvp`` against BlueSky on the super conflict, short form (N = 8): comparisons/crosscheck/mvp.py.

BlueSky's side must reproduce the reference run within a few percent; ours must meet the
tolerances there and agree encounter by encounter on random pairwise encounters.
"""

import math

import numpy as np
import pytest

# no importorskip: bluesky-simulator is in the test extra, so this check cannot skip in CI
from comparisons.crosscheck import mvp as xc


@pytest.fixture(scope="module")
def rows():
    return xc.crosscheck(8)


def test_scaling_keeps_the_dimensionless_numbers():
    sn = xc.scaled_numbers()
    assert sn["zone_over_turn"] == pytest.approx(1.92, abs=0.01)
    turn = xc.OUR_SPEED**2 / (xc.G0 * math.tan(math.radians(xc.OUR_BANK_DEG)))
    assert sn["r_pr"] / turn == pytest.approx(sn["zone_over_turn"])
    assert sn["radius"] / sn["r_pr"] == pytest.approx(4.0)
    assert sn["lookahead"] / sn["t_c"] == pytest.approx(300.0 / (20 * 1852.0 / sn["v_bs"]))
    assert sn["lookahead"] / sn["t_c"] == pytest.approx(1.2, abs=0.01)
    assert sn["detection_interval"] / sn["t_c"] == pytest.approx(0.004, abs=0.001)
    assert (sn["v_min"], sn["v_max"]) == pytest.approx((0.97 * xc.OUR_SPEED, 1.07 * xc.OUR_SPEED))


def test_figures_are_computed(rows):
    assert [r.side for r in rows] == ["BlueSky", "ours"]
    for r in rows:
        assert r.n == 8
        for v in (r.heading_dev_max_deg, r.closest_over_r, r.los_pair_time_over_tc, *r.arrival_delay_pct):
            assert np.isfinite(v)
        assert r.los_pairs >= 0
    td = rows[1].track_diff_over_r
    assert td.shape == (8,) and np.all(np.isfinite(td)) and np.all(td >= 0.0)


def test_bluesky_reproduces_the_reference(rows):
    """Issue 12: max heading deviation 25.4 deg, closest pair 4.999 NM, 3 pairs graze (BlueSky's own
    count) for 7.4 pair-s, arrival +3.4 to +4.4 % (515.8-520.5 s against 499 s), 281.8-307.3 kt."""
    b = rows[0]
    assert b.heading_dev_max_deg == pytest.approx(25.4, rel=0.05)
    assert b.closest_over_r == pytest.approx(4.999 / 5.0, abs=5e-4)
    assert b.extra["own_los"] == 3
    assert 1 <= b.los_pairs <= 3  # our continuous-time judge: the pairs really below 5 NM
    # LoS pair-seconds: 7.4 s in the reference (BlueSky's count); here judged in continuous time
    assert 0.0 < b.los_pair_time_over_tc * 20 * 1852.0 / 148.5 < 8.0
    # arrival (within 0.01 zone radii, ~0.6 s before the antipode): 515.1-518.4 s against 498.8 s
    lo, hi = b.arrival_delay_pct
    assert 3.0 <= lo <= hi <= 4.5
    assert b.all_arrived
    gs_lo, gs_hi = b.extra["gs_kts"]
    assert gs_lo == pytest.approx(281.8, rel=0.02) and gs_hi == pytest.approx(307.3, rel=0.02)


def test_ours_tracks_bluesky_on_the_reference(rows):
    """On the reference geometry ours meets issue 12's tolerances today (no fix was needed)."""
    b, o = rows
    assert abs(o.heading_dev_max_deg - b.heading_dev_max_deg) <= 10.0
    assert abs(o.arrival_delay_pct[1] - b.arrival_delay_pct[1]) <= 3.0
    assert abs(o.arrival_delay_pct[0] - b.arrival_delay_pct[0]) <= 3.0
    assert o.all_arrived
    assert o.los_pair_time_over_tc <= 2.0 * b.los_pair_time_over_tc
    assert o.closest_over_r > 0.99
    assert np.max(o.track_diff_over_r) < 0.5


@pytest.fixture(scope="module")
def pairs():
    return xc.pairwise(2)


def test_pair_layout_is_the_geometry_asked_for():
    """The straight-line tracks of a layout pass at the stated miss distance at the stated time."""
    g = xc.PairGeometry(angle_deg=120.0, miss_over_r=0.5, t_cpa_over_tc=0.6, rotation_deg=30.0)
    start, goal, t_goal = g.layout(zone_r=10.0, speed=2.0, t_c=50.0)
    t0 = 0.6 * 50.0
    v = (goal - start) / t_goal
    assert np.allclose(np.hypot(*v.T), 2.0)
    assert math.degrees(math.atan2(v[1, 1], v[1, 0]) - math.atan2(v[0, 1], v[0, 0])) % 360.0 == pytest.approx(120.0)
    d, dv = start[1] - start[0], v[1] - v[0]
    t_cpa = -d @ dv / (dv @ dv)
    assert t_cpa == pytest.approx(t0)
    assert np.hypot(*(d + dv * t_cpa)) == pytest.approx(5.0)
    assert np.hypot(*(start[1] - start[0])) >= 1.5 * 10.0


def test_pairwise_encounters_agree_with_bluesky(pairs):
    """Random pairwise encounters: no LoS on either side, all arrive, and per encounter ours is
    within the tolerances of BlueSky's (heading 10 deg, closest approach 0.1 zone radii), at both
    speed bands (the scaled one and BlueSky's speed freedom; see the module docstring)."""
    for _, b, ours in pairs:
        assert not b.los and b.arrived
        for band in ("scaled", "bluesky"):
            o = ours[band]
            assert not o.los and o.arrived, band
            assert abs(o.heading_dev_max_deg - b.heading_dev_max_deg) <= xc.PAIR_TOLERANCE["heading_dev_max_deg"]
            assert abs(o.closest_over_r - b.closest_over_r) <= 0.1
            assert 1.0 <= o.closest_over_r <= 1.2
    for band in ("scaled", "bluesky"):
        s = xc.pairwise_summary(pairs, band)
        assert s["count"] == 2 and s["ours"]["los"] == 0 and s["band"] == band
