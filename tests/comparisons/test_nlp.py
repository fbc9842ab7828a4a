"""The ``nlp`` planner (CasADi direct collocation, IPOPT) on small encounters built here."""

import numpy as np
import pytest

from comparisons.methods import build_method, get_method
from comparisons.methods.nlp import NLPOptions, NLPPlanner, nlp_options
from comparisons.planning import plan_envelope_report, straight_line_plan, verify_plan_separation
from fieldctl.scenario import Scenario
from fieldctl.simulator import simulate

from _cases import min_separation, planner_encounter

SHORT = {"horizon": 8.0, "step": 0.5, "replan_period": 3.0, "max_cpu_time": 10.0}


def encounter(kind: str, methods=None, t_max=None) -> Scenario:
    return planner_encounter(kind, "nlp", SHORT, methods, t_max)


def first_plan(sc: Scenario):
    planner = NLPPlanner(nlp_options(sc))
    planner.reset(sc)
    pos, speed, heading = sc.initial_conditions(0)
    state = planner.vehicle.initial_state(pos, speed, heading)
    n = len(state)
    return planner, planner.plan(0.0, state, np.ones(n, bool), np.zeros(n, bool))


def test_registered_as_centralized_and_options_validated():
    spec = get_method("nlp")
    assert spec.centralized
    sc = encounter("head-on", methods={"bogus": 1})
    with pytest.raises(ValueError, match=r"methods\.nlp\.bogus: unknown key; allowed keys: .*max_cpu_time"):
        build_method("nlp", sc)
    with pytest.raises(ValueError, match=r"methods\.nlp\.separation_substeps: must be >= 1"):
        build_method("nlp", encounter("head-on", methods={"separation_substeps": 0}))
    assert nlp_options(encounter("head-on")) == NLPOptions(**SHORT)


@pytest.mark.parametrize("kind", ["head-on", "crossing"])
def test_plan_is_separation_safe_and_inside_the_envelope(kind):
    sc = encounter(kind)
    planner, plan = first_plan(sc)
    assert plan.ok, plan.error
    assert plan.status.startswith("Solve_Succeeded") and plan.solve_time_s > 0.0
    n = sc.count
    assert plan.pairs_constrained == n * (n - 1) // 2  # every pair meets inside the horizon
    # independent of the solver: dense Hermite curve, exact closest approach per piece
    check = verify_plan_separation(plan, sc.protection_radius, sc.protection_height, substeps=16)
    assert check.ok and check.min_separation_m >= sc.protection_radius
    # the straight-line plan itself would not be: the planner resolved a real conflict
    pos, speed, heading = sc.initial_conditions(0)
    ref = straight_line_plan(0.0, planner.vehicle.initial_state(pos, speed, heading), planner.destinations,
                             planner.destination_radius, np.zeros(n, bool), planner.speed, planner.limits,
                             0.5, plan.times.size)
    assert not verify_plan_separation(ref, sc.protection_radius, sc.protection_height).ok
    # envelope at every knot, from the plan's velocities against the vehicle's own bounds
    env = sc.envelope
    rep = plan_envelope_report(plan, planner.vehicle)
    assert env.v_min <= rep["speed_min"] and rep["speed_max"] <= env.v_max
    assert rep["turn_ratio_max"] <= 1.0
    assert rep["climb_rate_max"] <= env.climb_rate_max and rep["descent_rate_max"] <= env.descent_rate_max
    # and the planner's own, tighter band on its states and controls
    lim = planner.limits
    v = plan.states[1:, :, 3]
    assert np.all(v >= lim.v_lo - 1e-6) and np.all(v <= lim.v_hi + 1e-6)
    turn = np.abs(plan.rates[:, :, 1]) * plan.states[:, :, 3] * np.cos(plan.states[:, :, 4])
    assert np.all(turn <= lim.lateral_accel * (1 + 1e-6))


@pytest.mark.parametrize("kind", ["head-on", "crossing"])
def test_closed_loop_keeps_separation_and_arrives(kind):
    sc = encounter(kind)
    controller, safety_filter = build_method("nlp", sc)
    assert safety_filter is None
    log = simulate(sc, controller, seed=0)
    assert log.error is None
    assert min_separation(log) >= sc.protection_radius
    assert np.all(np.isfinite(log.arrival_time))
    assert len(controller.solve_times) == len(controller.plan_times) >= 2
    assert controller.error is None and all(e is None for e in controller.errors)
    assert all(v == 0 for v in controller.plan_violations)
    summary = controller.summary()
    assert summary["planner_failures"] == 0 and summary["planner_plans"] == len(controller.solve_times)


def test_time_limit_is_recorded_not_raised():
    sc = encounter("crossing", methods={"max_cpu_time": 1e-4}, t_max=4.0)
    controller, _ = build_method("nlp", sc)
    log = simulate(sc, controller, seed=0)
    assert log.error is None and log.t[-1] == pytest.approx(4.0)
    assert controller.statuses and all("CpuTime" in s for s in controller.statuses)
    for plan, err in zip(controller.plans, controller.errors):
        if err is None:  # a usable iterate must then satisfy the constraints and the check
            assert "feasible iterate" in plan.status and plan.check is not None
        else:
            assert "IPOPT Maximum_CpuTime_Exceeded" in err and not plan.ok
    assert controller.fallbacks == sum(e is not None for e in controller.errors)
