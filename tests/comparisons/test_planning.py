"""The centralized planners' shared pieces (comparisons.planning), on hand-made plans."""

import math
from dataclasses import replace

import numpy as np
import pytest

from comparisons.planning import (CentralizedPlanner, Plan, PlannerOptions, PlanTracker, close_pairs,
                                  failed_plan, planning_limits, segment_closest_approach,
                                  straight_line_plan, verify_plan_obstacles, verify_plan_separation)
from fieldctl.guidance import goal_velocity
from fieldctl.obstacles import Cylinder
from fieldctl.scenario import Jitter, Scenario, SimulationSettings, UAVSpec
from fieldctl.scenario.options import options_from_table
from fieldctl.simulator import make_vehicle, simulate
from fieldctl.vehicle import G0, FixedWing


def linear_plan(times, positions, velocities=None):
    positions = np.asarray(positions, float)
    if velocities is None:
        velocities = np.zeros_like(positions)
        velocities[:-1] = np.diff(positions, axis=0) / np.diff(times)[:, None, None]
        velocities[-1] = velocities[-2]
    return Plan(times=np.asarray(times, float), positions=positions, velocities=np.asarray(velocities, float),
                planned=np.ones(positions.shape[1], bool), interpolation="linear")


# ------------------------------------------------------------------------------------------
def test_segment_closest_approach_by_hand():
    # head-on pass at 1 m lateral offset: closest at s = 0.5, 1 m apart
    h, s = segment_closest_approach(np.array([10.0, 1.0, 0.0]), np.array([-10.0, 1.0, 0.0]), 3.0, 3.0)
    assert h == pytest.approx(1.0)
    assert s == pytest.approx(1.0)
    # vertical 5 -> -5 m: |dh| < 3 for s in (0.2, 0.8), which contains the horizontal minimum
    h, s = segment_closest_approach(np.array([10.0, 1.0, 5.0]), np.array([-10.0, 1.0, -5.0]), 3.0, 3.0)
    assert h == pytest.approx(1.0)
    assert s == pytest.approx(1.0)
    # vertical window (0.7, 1] only: the horizontal minimum is at its edge s = 0.7, |x| = 4
    h, _ = segment_closest_approach(np.array([10.0, 0.0, 10.0]), np.array([-10.0, 0.0, 0.0]), 3.0, 3.0)
    assert h == pytest.approx(4.0)
    # never within 3 m vertically: no horizontal separation counts
    h, s = segment_closest_approach(np.array([10.0, 1.0, 10.0]), np.array([-10.0, 1.0, 4.0]), 3.0, 3.0)
    assert h == math.inf
    # scaled distance with r/h = 2: (x, 1, 2 z); z = 4 at x = 0 (s = 0.5): sqrt(1 + 64)
    _, s = segment_closest_approach(np.array([10.0, 1.0, 4.0]), np.array([-10.0, 1.0, 4.0]), 6.0, 3.0)
    assert s == pytest.approx(math.sqrt(65.0))


def test_verify_catches_a_crossing_between_far_apart_samples():
    # two knots 1 s apart; at both knots the UAVs are 40 m apart, in between they pass at 0.5 m
    pos = [[[-20.0, 0.0, 100.0], [20.0, 0.5, 100.0]], [[20.0, 0.0, 100.0], [-20.0, 0.5, 100.0]]]
    plan = linear_plan([0.0, 1.0], pos)
    assert np.linalg.norm(plan.positions[0, 0] - plan.positions[0, 1]) > 39.0
    assert np.linalg.norm(plan.positions[1, 0] - plan.positions[1, 1]) > 39.0
    check = verify_plan_separation(plan, 3.0, 3.0)
    assert not check.ok
    assert check.min_separation_m == pytest.approx(0.5)
    assert check.violating_pairs.tolist() == [[0, 1]]
    # LoS while |40 - 80 t| < sqrt(3^2 - 0.5^2): t in (0.463, 0.537); the first of the 8 pieces
    # per interval that holds it starts at 0.375 s
    assert check.violation_times.tolist() == [0.375]


def test_verify_parallel_tracks_and_vertical_separation():
    times = [0.0, 5.0, 10.0]
    pos = np.zeros((3, 3, 3))
    for k, t in enumerate(times):
        pos[k, 0] = [15.0 * t, 0.0, 100.0]
        pos[k, 1] = [15.0 * t, 5.0, 100.0]       # 5 m to the side: clear
        pos[k, 2] = [15.0 * t, 0.0, 104.0]       # right above UAV 0 but 4 m up: clear (h_pr = 3)
    check = verify_plan_separation(linear_plan(times, pos), 3.0, 3.0)
    assert check.ok
    assert check.min_separation_m == pytest.approx(math.hypot(5.0, 0.0))  # pairs (0,1); (1,2) is 4 m up
    assert check.min_scaled_m == pytest.approx(4.0)
    lookup = {tuple(p): d for p, d in zip(check.pairs.tolist(), check.pair_min_separation_m)}
    assert lookup[(0, 2)] == math.inf
    assert lookup[(0, 1)] == pytest.approx(5.0)


def test_verify_judges_the_pieces_with_segment_approach(monkeypatch):
    # One knot interval, UAV 1 climbing past UAV 0: relative position from (2, 0, 0) to (2, 0, 10)
    # over 1 s. Horizontally 2 m throughout; |dh| < 3 for the first 0.3 s only, so the pair is in
    # LoS, closest 2 m, and the vertical overlap ends inside the first half of the interval.
    # UAV 2 passes over UAV 0, descending from 10 m to 4 m above it: (10, 1, 10) -> (-10, 1, 4),
    # never within 3 m vertically (inf). The pieces are the 8 straight sub-pieces of the interval.
    import comparisons.planning as planning
    from fieldctl.separation import segment_approach

    calls = []

    def counting(d0, d1, r_pr, h_pr):
        calls.append(len(d0))
        return segment_approach(d0, d1, r_pr, h_pr)

    monkeypatch.setattr(planning, "segment_approach", counting)
    pos = [[[0.0, 0.0, 100.0], [2.0, 0.0, 100.0], [10.0, 1.0, 110.0]],
           [[0.0, 0.0, 100.0], [2.0, 0.0, 110.0], [-10.0, 1.0, 104.0]]]
    check = verify_plan_separation(linear_plan([0.0, 1.0], pos), 3.0, 3.0)
    assert calls == [8 * 3]  # one vectorized call: 8 pieces x 3 pairs
    lookup = {tuple(p): d for p, d in zip(check.pairs.tolist(), check.pair_min_separation_m)}
    assert lookup[(0, 1)] == pytest.approx(2.0)
    assert lookup[(0, 2)] == math.inf
    # pair (1, 2): relative (8, 1, 10) -> (-12, 1, -6); |dh| < 3 for s in (7/16, 13/16), where x
    # runs from -0.75 to -8.25: the closest is at s = 7/16, sqrt(0.75^2 + 1) = 1.25 m
    assert lookup[(1, 2)] == pytest.approx(1.25)
    assert check.violating_pairs.tolist() == [[0, 1], [1, 2]]
    # LoS of (0, 1) from t = 0; of (1, 2) from s = 7/16 = 0.4375, in the piece starting at 0.375
    assert check.violation_times.tolist() == [0.0, 0.375]
    # the same figures as segment_approach on the whole straight segment, by hand
    whole = segment_approach(np.array([[2.0, 0.0, 0.0], [-8.0, -1.0, -10.0]]),
                             np.array([[2.0, 0.0, 10.0], [12.0, -1.0, 6.0]]), 3.0, 3.0)
    assert whole.min_horizontal.tolist() == pytest.approx([2.0, 1.25])
    assert whole.los_fraction[0] == pytest.approx(0.3)


def test_hermite_plan_is_checked_on_its_curve_not_its_chords():
    # UAV 0 leaves the origin at +10 m/s and is back at t = 1 s at -10 m/s: its Hermite curve is
    # x(tau) = 10 (tau - tau^2), out to 2.5 m at tau = 0.5. UAV 1 sits at x = 3.5 m.
    times = [0.0, 1.0]
    pos = np.array([[[0.0, 0.0, 50.0], [3.5, 0.0, 50.0]], [[0.0, 0.0, 50.0], [3.5, 0.0, 50.0]]])
    vel = np.array([[[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[-10.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    plan = Plan(times=times, positions=pos, velocities=vel, planned=np.ones(2, bool), interpolation="hermite")
    np.testing.assert_allclose(plan.position_at(0.5)[0], [2.5, 0.0, 50.0])
    np.testing.assert_allclose(plan.velocity_at(0.5)[0], [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(plan.velocity_at(0.0)[0], [10.0, 0.0, 0.0])
    chords = verify_plan_separation(plan, 3.0, 3.0, substeps=1)
    curve = verify_plan_separation(plan, 3.0, 3.0, substeps=16)
    assert chords.ok and chords.min_separation_m == pytest.approx(3.5)
    assert not curve.ok and curve.min_separation_m == pytest.approx(1.0, abs=1e-9)


def test_plan_validation_and_interpolation():
    with pytest.raises(ValueError, match="increasing"):
        Plan(times=[0.0, 0.0], positions=np.zeros((2, 1, 3)), velocities=np.zeros((2, 1, 3)), planned=[True])
    with pytest.raises(ValueError, match="shape"):
        Plan(times=[0.0, 1.0], positions=np.zeros((2, 2, 3)), velocities=np.zeros((2, 1, 3)), planned=[True])
    plan = linear_plan([0.0, 2.0], [[[0.0, 0.0, 10.0]], [[20.0, 10.0, 10.0]]])
    np.testing.assert_allclose(plan.position_at(0.5), [[5.0, 2.5, 10.0]])
    np.testing.assert_allclose(plan.position_at(9.0), [[20.0, 10.0, 10.0]])  # clamped
    assert plan.covers(2.0) and not plan.covers(2.1)


def test_close_pairs_and_obstacle_check():
    times = [0.0, 10.0]
    pos = np.array([[[0.0, 0.0, 50.0], [0.0, 20.0, 50.0], [0.0, 60.0, 50.0]],
                    [[100.0, 0.0, 50.0], [100.0, 20.0, 50.0], [100.0, 60.0, 50.0]]])
    plan = linear_plan(times, pos)
    assert close_pairs(plan, 21.0, 3.0) == {(0, 1)}
    assert close_pairs(plan, 19.0, 3.0) == set()
    ob = Cylinder(center=(50.0, 8.0), radius=5.0, height=100.0)
    oc = verify_plan_obstacles(plan, (ob,), clearance=6.0, substeps=20)
    # UAV 0 passes 8 m from the centre (3 m from the boundary), UAV 1 12 m (7 m)
    assert oc.min_distance[0, 0] == pytest.approx(3.0)
    assert oc.min_distance[1, 0] == pytest.approx(7.0)
    assert oc.close.tolist() == [[0, 0]]


# ------------------------------------------------------------------------------------------
def small_scenario(uavs, t_max=20.0, methods=None, **kw):
    return Scenario(name="test", uavs=tuple(uavs), destination_radius=15.0, jitter=Jitter(0.0, 0.0),
                    simulation=SimulationSettings(dt=0.05, t_max=t_max), methods=methods or {}, **kw)


def test_planning_limits_from_the_vehicle_by_hand():
    veh = FixedWing()
    lim = planning_limits(veh, envelope_fraction=0.5, speed_margin=1.0)
    env = veh.envelope
    assert (lim.v_lo, lim.v_hi) == (env.v_min + 1.0, env.v_max - 1.0)
    # the tightest lateral acceleration is at the steepest planned flight-path angle,
    # a_lo = cos(gamma) - pushover (> n_min here), chi'_max V cos(gamma) = g a_lo tan(phi_max)
    gam = math.asin(max(env.climb_rate_max, env.descent_rate_max) / lim.v_lo)
    expected = G0 * (math.cos(gam) - FixedWing.pushover) * math.tan(math.radians(env.bank_max_deg))
    assert lim.lateral_accel == pytest.approx(0.5 * expected)
    assert lim.turn_rate(12.0) == pytest.approx(0.5 * expected / 12.0)
    assert lim.excess_lo < 0.0 < lim.excess_hi
    assert lim.normal_lo == pytest.approx(0.5 * -G0 * FixedWing.pushover)
    assert lim.climb_rate == pytest.approx(0.5 * env.climb_rate_max)


def test_straight_line_plan_turns_within_the_bound_towards_the_goal():
    veh = FixedWing()
    lim = planning_limits(veh, 0.75, 1.0)
    # heading north, destination due east: it must turn right by 90 degrees
    state = veh.initial_state(np.array([[0.0, 0.0, 100.0]]), np.array([15.0]), np.array([math.pi / 2]))
    dest = np.array([[400.0, 0.0, 100.0]])
    plan = straight_line_plan(0.0, state, dest, np.array([15.0]), np.zeros(1, bool), 16.0, lim, 0.5, 41)
    np.testing.assert_allclose(plan.positions[0], state[:, :3])
    chi = plan.states[:, 0, 5]
    rate = np.abs(np.diff(chi)) / 0.5
    assert np.all(rate <= lim.turn_rate(plan.states[:-1, 0, 3]) * (1 + 1e-9))
    to_dest = dest[0] - plan.positions[-1, 0]
    bearing = math.atan2(to_dest[1], to_dest[0])
    assert abs(chi[-1] - bearing) < math.radians(2.0)  # now heading at the destination
    assert rate[0] == pytest.approx(lim.turn_rate(15.0), rel=0.05)  # the 90-degree turn at the bound
    assert plan.states[-1, 0, 3] == pytest.approx(16.0, abs=0.2)
    assert plan.status == "straight-line" and plan.ok


def test_options_are_validated_with_clear_messages():
    with pytest.raises(ValueError, match=r"methods\.x\.bogus: unknown key; allowed keys: horizon"):
        options_from_table(PlannerOptions, {"bogus": 1}, "methods.x")
    with pytest.raises(ValueError, match=r"methods\.x\.step: must be > 0"):
        options_from_table(PlannerOptions, {"step": 0.0}, "methods.x")
    with pytest.raises(ValueError, match=r"methods\.x\.max_rounds: must be a whole number"):
        options_from_table(PlannerOptions, {"max_rounds": 1.5}, "methods.x")
    with pytest.raises(ValueError, match="replan_period"):
        options_from_table(PlannerOptions, {"horizon": 4.0, "replan_period": 4.0}, "methods.x")
    with pytest.raises(ValueError, match="must be a table"):
        options_from_table(PlannerOptions, [1], "methods.x")
    opts = options_from_table(PlannerOptions, {"horizon": 8, "max_rounds": 2}, "methods.x")
    assert opts.horizon == 8.0 and opts.max_rounds == 2 and opts.knots == 8 * 2 + 1


class StraightPlanner(CentralizedPlanner):
    """A planner whose 'optimum' is the straight-line plan; fails from the n-th plan on."""

    def __init__(self, options, fail_from=10**9, raise_from=10**9):
        super().__init__(options)
        self.calls = 0
        self.fail_from, self.raise_from = fail_from, raise_from

    def solve(self, t, state, active, reference, pairs, obstacle_pairs):
        self.calls += 1
        if self.calls >= self.raise_from:
            raise RuntimeError("solver exploded")
        if self.calls >= self.fail_from:
            return failed_plan(t, len(state), "Infeasible", "made-up infeasibility", planned=active)
        return replace(reference, status="Optimal", positions=reference.positions.copy(),
                       velocities=reference.velocities.copy())


def test_tracker_flies_the_plan_then_falls_back_to_the_goal_command():
    uav = UAVSpec(position=(0.0, 0.0, 100.0), speed=15.0, heading_deg=90.0, destination=(300.0, 0.0, 100.0))
    sc = small_scenario([uav], t_max=12.0)
    opts = PlannerOptions(horizon=6.0, step=0.5, replan_period=3.0, position_gain=0.8, lead_time=0.6)
    tracker = PlanTracker(StraightPlanner(opts, fail_from=2), "straight")
    log = simulate(sc, tracker, seed=0)
    # plans at t = 0, 3, 6, 9; the first succeeds, the others fail and are recorded
    assert tracker.plan_times == pytest.approx([0.0, 3.0, 6.0, 9.0])
    assert tracker.errors[0] is None and all(e == "made-up infeasibility" for e in tracker.errors[1:])
    assert tracker.fallbacks == 3 and tracker.status == "Infeasible"
    assert len(tracker.solve_times) == 4 and all(s >= 0.0 for s in tracker.solve_times)
    summary = tracker.summary()
    assert summary["planner_plans"] == 4 and summary["planner_failures"] == 3
    assert summary["planner_error_last"] == "made-up infeasibility"
    plan = tracker.plans[0]
    # while the first plan lasts (t <= 6 s) the UAV stays on it
    k = np.searchsorted(log.t, 5.5)
    assert np.linalg.norm(log.states[k, 0, :3] - plan.position_at(log.t[k])) < 1.0
    # the command law by hand, at t = 2 s on the first plan
    view_state = log.states[np.searchsorted(log.t, 2.0)]
    tracker.plan, tracker._next_replan = plan, math.inf
    view = type("V", (), {"t": 2.0, "state": view_state, "destinations": np.array([uav.destination]),
                          "arrived": np.zeros(1, bool), "active": np.ones(1, bool)})
    expected = plan.velocity_at(2.6) + 0.8 * (plan.position_at(2.0) - view_state[:, :3])
    np.testing.assert_allclose(tracker.command(view), expected)
    # after the plan's end: the goal command
    view.t = 7.0
    np.testing.assert_allclose(tracker.command(view),
                               goal_velocity(view_state[:, :3], view.destinations, view.arrived, tracker.speed))


def test_tracker_records_a_planner_exception_instead_of_raising():
    uav = UAVSpec(position=(0.0, 0.0, 100.0), speed=15.0, heading_deg=0.0, destination=(300.0, 0.0, 100.0))
    sc = small_scenario([uav], t_max=4.0)
    tracker = PlanTracker(StraightPlanner(PlannerOptions(horizon=4.0, step=0.5, replan_period=2.0), raise_from=1),
                          "straight")
    log = simulate(sc, tracker, seed=0)
    assert log.error is None and log.t[-1] == pytest.approx(4.0)
    assert tracker.statuses == ["exception", "exception"]
    assert tracker.errors[0] == "RuntimeError: solver exploded"
    assert tracker.plan is None and tracker.fallbacks == 2
    # it flew the goal command: straight east
    assert abs(log.states[-1, 0, 1]) < 1.0 and log.states[-1, 0, 0] > 50.0


def test_planner_rejects_the_particle_vehicle():
    uav = UAVSpec(position=(0.0, 0.0, 100.0), speed=5.0, destination=(300.0, 0.0, 100.0))
    sc = small_scenario([uav], vehicle="particle")
    with pytest.raises(ValueError, match="fixed-wing"):
        planning_limits(make_vehicle(sc))
