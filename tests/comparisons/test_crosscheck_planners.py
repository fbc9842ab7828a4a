"""Crosscheck of ``nlp`` and ``milp`` against reference optima (comparisons/crosscheck/planners.py)."""

import math

import pytest

from comparisons.crosscheck.planners import CASES, first_plan, format_rows, planner_row
from comparisons.planning import verify_plan_separation


@pytest.fixture(scope="module")
def rows():
    return {(c, p): planner_row(c, p) for c in CASES for p in ("nlp", "milp")}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("planner", ["nlp", "milp"])
def test_cost_within_tolerance_of_the_reference(rows, case, planner):
    row = rows[(case, planner)]
    print("\n" + format_rows([row]))
    assert math.isfinite(row.cost) and row.reference_cost > 0.0
    assert row.within, f"{planner} on {case}: gap {row.relative_gap:+.4f}, tolerance {row.tolerance:.4f}"


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("planner", ["nlp", "milp"])
def test_every_plan_is_separated_in_continuous_time(rows, case, planner):
    row = rows[(case, planner)]
    assert row.separation_ok
    assert row.min_separation_m >= 3.0  # outside the protection zone, r_pr = 3 m
    assert row.min_separation_m >= row.separation_bound_m  # and as far as its own constraints promise
    assert row.reference_min_separation_m >= 3.0


def test_milp_references_are_proven_optima(rows):
    # the planner (HiGHS, 5 % gap) and the reference (CBC, zero gap) are different solvers
    for case in CASES:
        row = rows[(case, "milp")]
        assert row.tolerance == pytest.approx(0.05 / 0.95)
        assert abs(row.relative_gap) <= 1e-6  # here HiGHS reaches the optimum itself
        # and HiGHS run to a zero gap proves the same optimum as CBC
        proven, _, _ = first_plan(case, "milp", {"mip_gap": 0.0, "time_limit": 60.0})
        assert proven.gap <= 1e-9
        assert proven.objective == pytest.approx(row.reference_cost, rel=1e-6)


@pytest.mark.parametrize("case", CASES)
def test_nlp_gap_shrinks_with_the_grid(rows, case):
    # the planner's discretisation converges to the reference: halving the step shrinks the gap
    # (the sampled keep-out relaxes less), and the coarse plan is the cheaper one (a relaxation)
    row = rows[(case, "nlp")]
    half, _, sc = first_plan(case, "nlp", {"step": 0.25})
    gap_half = (half.objective - row.reference_cost) / row.reference_cost
    assert row.relative_gap < gap_half < 0.01
    assert abs(gap_half) < 0.6 * abs(row.relative_gap)
    assert verify_plan_separation(half, sc.protection_radius, sc.protection_height, 16).ok
