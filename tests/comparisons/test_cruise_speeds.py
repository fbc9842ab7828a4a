"""Fair comparison: every method flies each UAV at the scenario's cruise speed.

Two UAVs 1.5 km apart (no interaction: beyond every sensing range), parallel tracks to
destinations far ahead, both starting at 16 m/s; UAV 0 is given a cruise speed of 12 m/s and
UAV 1 one of 21 m/s in ``[[uavs]]``. After the transient each UAV must hold its own speed.
"""

import numpy as np
import pytest

from comparisons.methods import build_method
from comparisons.planning import PlanTracker
from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import simulate

CRUISE = (12.0, 21.0)
T_MAX = 40.0
STEADY_FROM = 25.0  # [s]: the transient from 16 m/s is over well before
TOLERANCE = 0.2  # [m/s]
PLANNER_OPTIONS = {"horizon": 8.0, "step": 0.5, "replan_period": 3.0}


def two_cruise_speeds(methods=None):
    def uav(y, v):
        return {"position": [0.0, y, 100.0], "speed": 16.0, "heading_deg": 0.0,
                "destination": [5000.0, y, 100.0], "cruise_speed": v}

    return scenario_from_dict({
        "name": "two-cruise-speeds", "uavs": [uav(0.0, CRUISE[0]), uav(1500.0, CRUISE[1])],
        "destination_radius": 25.0, "simulation": {"dt": 0.1, "t_max": T_MAX},
        "jitter": {"position_std": 0.0, "heading_std_deg": 0.0}, "methods": methods or {}})


def steady_speeds(method, scenario):
    ctrl, filt = build_method(method, scenario, 0)
    log = simulate(scenario, ctrl, filt, seed=0, method=method)
    assert log.error is None, log.error
    steady = log.t >= STEADY_FROM
    assert steady.sum() > 50
    speeds = log.states[steady][:, :, 3]  # (K, N): V of each UAV over the steady window
    return speeds, ctrl


def test_scenario_gives_each_uav_its_cruise_speed():
    sc = two_cruise_speeds()
    np.testing.assert_array_equal(sc.cruise_speeds(), CRUISE)
    assert sc.default_cruise_speed() == pytest.approx(16.0)  # 40 % up [10, 25]: no default given


@pytest.mark.parametrize("method", ["none", "field", "field+cbf", "cbf", "mvp", "orca", "tcas"])
def test_decentralized_method_flies_each_uav_at_its_cruise_speed(method):
    speeds, _ = steady_speeds(method, two_cruise_speeds())
    for i, v in enumerate(CRUISE):
        assert np.max(np.abs(speeds[:, i] - v)) < TOLERANCE, (method, i, speeds[:, i].min(), speeds[:, i].max())


@pytest.mark.parametrize("method", ["nlp", "milp"])
def test_planner_plans_and_flies_each_uav_at_its_cruise_speed(method):
    sc = two_cruise_speeds({method: PLANNER_OPTIONS})
    speeds, tracker = steady_speeds(method, sc)
    assert isinstance(tracker, PlanTracker)
    # what it plans: the planned cruise speed of each UAV (inside the planned band [11, 24])
    np.testing.assert_allclose(tracker.planner.speed, CRUISE)
    plan = tracker.plan
    assert plan is not None and plan.ok and plan.t_start > STEADY_FROM - 5.0, tracker.status
    planned = np.linalg.norm(plan.velocities[:, :, :2], axis=2)  # (K, N) horizontal speed per knot
    np.testing.assert_allclose(planned, np.broadcast_to(CRUISE, planned.shape), atol=TOLERANCE)
    # what it flies
    for i, v in enumerate(CRUISE):
        assert np.max(np.abs(speeds[:, i] - v)) < 2 * TOLERANCE, (method, i, speeds[:, i].min(), speeds[:, i].max())
