"""The ``milp`` planner (CasADi MILP with Big-M separation; HiGHS, CBC) on small encounters built here."""

import math

import numpy as np
import pytest

from comparisons.methods import build_method, get_method
from comparisons.methods.milp import MILPOptions, MILPPlanner, _faces, milp_options
from comparisons.planning import plan_envelope_report, straight_line_plan, verify_plan_separation
from fieldctl.scenario import Scenario
from fieldctl.simulator import simulate

from _cases import min_separation, planner_encounter

SHORT = {"horizon": 8.0, "step": 1.0, "replan_period": 3.0, "time_limit": 10.0, "mip_gap": 0.2}


def encounter(kind: str, methods=None, t_max=None) -> Scenario:
    return planner_encounter(kind, "milp", SHORT, methods, t_max)


def first_plan(sc: Scenario):
    planner = MILPPlanner(milp_options(sc))
    planner.reset(sc)
    pos, speed, heading = sc.initial_conditions(0)
    state = planner.vehicle.initial_state(pos, speed, heading)
    n = len(state)
    return planner, state, planner.plan(0.0, state, np.ones(n, bool), np.zeros(n, bool))


def test_registered_as_centralized_and_options_validated():
    assert get_method("milp").centralized
    with pytest.raises(ValueError, match=r"methods\.milp\.bogus: unknown key; allowed keys: .*time_limit"):
        build_method("milp", encounter("head-on", methods={"bogus": 1}))
    with pytest.raises(ValueError, match=r"methods\.milp\.solver: must be one of highs, cbc, got 'gurobi'"):
        build_method("milp", encounter("head-on", methods={"solver": "gurobi"}))
    with pytest.raises(ValueError, match=r"methods\.milp\.polygon_sides: must be >= 4"):
        build_method("milp", encounter("head-on", methods={"polygon_sides": 3}))
    assert milp_options(encounter("head-on")) == MILPOptions(**SHORT)


def test_faces_pick_the_disjunct_both_segment_ends_satisfy():
    # relative positions over 3 knots: +x side, then crossing to +y side
    rel = np.array([[[10.0, 1.0], [8.0, 7.0], [-1.0, 9.0]]])
    # segment 0: min(+x) = 8, min(+y) = 1 -> +x (0); segment 1: min(+x) = -1, min(+y) = 7 -> +y (2)
    assert _faces(rel).tolist() == [[0, 2]]


@pytest.mark.parametrize("kind", ["head-on", "crossing"])
def test_plan_is_separation_safe_and_inside_the_envelope(kind):
    sc = encounter(kind)
    planner, state, plan = first_plan(sc)
    assert plan.ok, plan.error
    assert plan.interpolation == "linear"
    n = sc.count
    assert plan.pairs_constrained == n * (n - 1) // 2
    # independent of the solver: exact closest approach on every straight Euler segment
    check = verify_plan_separation(plan, sc.protection_radius, sc.protection_height)
    assert check.ok and check.min_separation_m >= sc.protection_radius
    ref = straight_line_plan(0.0, state, planner.destinations, planner.destination_radius, np.zeros(n, bool),
                             planner.speed, planner.limits, 1.0, plan.times.size)
    assert not verify_plan_separation(ref, sc.protection_radius, sc.protection_height).ok
    # the Big-M squares keep every segment outside the circle of the keep-out half-width
    # (less any margin given up, which is reported as slack, down to its hard floor)
    floor = planner.r_pr + 0.25 * (planner.keep_radius - planner.r_pr)
    assert check.min_separation_m >= planner.keep_radius - plan.slack - 1e-6 >= floor - 1e-6
    env = sc.envelope
    speed = np.linalg.norm(plan.velocities[:, :, :2], axis=2)
    assert np.all(speed >= env.v_min) and np.all(speed <= env.v_max)
    assert np.all(speed[1:] >= planner.limits.v_lo - 1e-6) and np.all(speed <= planner.limits.v_hi + 1e-6)
    # turn bound: the horizontal acceleration stays in the polygon of radius a_max, so the
    # heading rate |a x v| / |v|^2 <= a_max / |v|, within the vehicle's chi'_max(V)
    acc = np.diff(plan.velocities[:, :, :2], axis=0) / 1.0
    lateral = np.abs(acc[..., 0] * plan.velocities[:-1, :, 1] - acc[..., 1] * plan.velocities[:-1, :, 0]) / speed[:-1]
    assert np.all(lateral <= planner.limits.lateral_accel * (1 + 1e-6))
    assert plan_envelope_report(plan, planner.vehicle)["turn_ratio_max"] <= 1.0


@pytest.mark.parametrize("kind", ["head-on", "crossing"])
def test_closed_loop_keeps_separation_and_arrives(kind):
    sc = encounter(kind)
    controller, safety_filter = build_method("milp", sc)
    assert safety_filter is None
    log = simulate(sc, controller, seed=0)
    assert log.error is None
    assert min_separation(log) >= sc.protection_radius
    assert np.all(np.isfinite(log.arrival_time))
    assert len(controller.solve_times) == len(controller.plan_times) >= 2
    assert all(e is None for e in controller.errors), controller.errors
    assert all(v == 0 for v in controller.plan_violations)
    gaps = np.array(controller.gaps)
    assert np.all(np.isnan(gaps) | (gaps >= 0.0))


def test_cbc_solves_the_head_on():
    sc = encounter("head-on", methods={"solver": "cbc"})
    _, _, plan = first_plan(sc)
    assert plan.ok, plan.error
    assert math.isnan(plan.gap)  # CBC through CasADi reports no bound
    assert verify_plan_separation(plan, sc.protection_radius, sc.protection_height).ok


@pytest.mark.parametrize("time_limit", [1e-6, 0.05])
def test_time_limit_keeps_an_incumbent_or_records_the_error(time_limit):
    sc = encounter("crossing", methods={"time_limit": time_limit, "max_rounds": 1}, t_max=4.0)
    controller, _ = build_method("milp", sc)
    log = simulate(sc, controller, seed=0)
    assert log.error is None and log.t[-1] == pytest.approx(4.0)  # the run completes either way
    assert len(controller.statuses) == 2
    for plan, err in zip(controller.plans, controller.errors):
        if err is None:
            # an incumbent: feasible and integral by the planner's own check, safe by the independent one
            assert plan.ok and plan.check is not None and plan.check.ok
        else:
            assert "no incumbent" in err and not plan.ok
    assert controller.fallbacks == sum(e is not None for e in controller.errors)
    if time_limit < 1e-3:
        # nothing can be solved in a microsecond: both plans fail, the UAVs fly the goal command
        assert controller.fallbacks == 2 and controller.plan is None
        assert controller.summary()["planner_error_last"].startswith("HiGHS Time limit reached: no incumbent")
        dest, _ = sc.destinations()
        to_dest = dest - log.states[-1, :, :3]
        bearing = np.arctan2(to_dest[:, 1], to_dest[:, 0])
        err = (log.states[-1, :, 5] - bearing + np.pi) % (2 * np.pi) - np.pi
        assert np.all(np.abs(err) < math.radians(5.0))  # straight at the destination
