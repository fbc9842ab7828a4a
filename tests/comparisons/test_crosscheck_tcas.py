"""Crosscheck of ``tcas`` on hand-worked encounters (comparisons/crosscheck/tcas.py)."""

import math

import pytest

from comparisons.crosscheck.tcas import CASES, DMOD, HMD, TAU, ZTHR, format_rows, tcas_rows
from comparisons.methods.tcas import scaled_thresholds


@pytest.fixture(scope="module")
def rows():
    return {r.case: r for r in tcas_rows()}


def test_hand_thresholds_are_the_scaled_sl5():
    th = scaled_thresholds(5, 3.0, 3.0, 3.0)
    assert (th.dmod, th.hmd, th.zthr, th.tau) == pytest.approx((DMOD, HMD, ZTHR, TAU))
    assert DMOD**2 == pytest.approx(402.05, abs=0.01)


@pytest.mark.parametrize("name", [c.name for c in CASES])
def test_row_agrees_with_the_hand_worked_advisory(rows, name):
    row = rows[name]
    print("\n" + format_rows([row]))
    assert row.ours == row.expected
    assert not row.expected_threats or row.our_threats == row.expected_threats
    assert math.isfinite(row.tau_mod_ours)
    assert row.tau_mod_ours == pytest.approx(row.tau_mod_hand, abs=2e-3)
    assert row.agrees


def test_modified_tau_issues_the_ra_where_plain_tau_would_not(rows):
    # 201.5 m closing at 32 m/s: plain tau 6.297 s > TAU, modified tau 6.235 s <= TAU: RA
    assert 201.5 / 32.0 > TAU
    assert rows["headon-201.5"].tau_mod_ours <= TAU < rows["headon-202.5"].tau_mod_ours
    assert rows["headon-201.5"].ours != "A none, B none"


def test_domino_third_uav_climbs_away_from_the_climbing_one(rows):
    # C's RA is issued between 1.7 s and 1.8 s (hand: 1.75 s), and it climbs with A rather than
    # descending into it
    assert rows["domino t=1.7"].ours.endswith("C none")
    assert rows["domino t=1.8"].ours.endswith("C climb")
    assert rows["domino t=2.5"].ours.endswith("C climb")
