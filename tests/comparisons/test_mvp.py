"""The ``mvp`` baseline: MVP resolution vectors by hand, and closed-loop encounters."""

import dataclasses
import math

import numpy as np
import pytest

from comparisons.conflicts import all_pairs, detect_conflicts
from comparisons.methods import build_method, get_method
from comparisons.methods.mvp import MVPController, MVPOptions, cap_velocity, mvp_velocity_changes
from fieldctl.neighbours import NeighbourGraph
from fieldctl.scenario import ScenarioError, load_scenario, scenario_from_dict
from fieldctl.simulator import SwarmView

from _cases import fly, separation
from _cases import two_uav_encounter as encounter


# ---- the MVP vector by hand (R = 3 m, R' = 1.05 R = 3.15 m, H' = 3.15 m) -------------------

def test_headon_resolution_vector_by_hand():
    # A at the origin east at 15 m/s, B 60 m ahead west at 15 m/s: t_cpa = 60 / 30 = 2 s and the
    # miss vector is zero, so the head-on guard sets m = 0.00315 m to A's left, (0, 1).
    # Tangent correction c = cos(asin(3.15/60) - asin(0.00315/60)) = cos(0.0525241 - 0.0000525)
    # = 0.9986237; change (R'/c - m_h) / t_cpa = (3.154341 - 0.00315) / 2 = 1.575596 m/s, against m.
    pos = np.array([[0.0, 0.0, 100.0], [60.0, 0.0, 100.0]])
    vel = np.array([[15.0, 0.0, 0.0], [-15.0, 0.0, 0.0]])
    cs = detect_conflicts(pos, vel, [0, 1], [1, 0], 3.0, 3.0, 10.0)
    assert cs.conflict.all()
    dv = mvp_velocity_changes(cs, 1.05, 1.05, min_solve_time=0.05)
    np.testing.assert_allclose(dv[0, :2], [0.0, -1.575596], atol=1e-6)  # A turns right (south)
    np.testing.assert_allclose(dv[1, :2], [0.0, 1.575596], atol=1e-6)  # B turns right (north)
    # vertical: co-altitude, so the lower index climbs: half of H' = 3.15 m over t_in = 2 - 3/30 = 1.9 s
    np.testing.assert_allclose(dv[:, 2], [0.5 * 3.15 / 1.9, -0.5 * 3.15 / 1.9])


def test_crossing_resolution_vector_by_hand():
    # A east at 15 m/s from the origin, B north at 15 m/s from (30, -28):
    # d = (30, -28), dv = (-15, 15), t_cpa = 870 / 450 = 1.933333 s, m = (1, 1), m_h = 1.414214,
    # |d| = 41.036569, c = cos(asin(3.15/|d|) - asin(m_h/|d|)) = cos(0.0768356 - 0.0344697) = 0.9991026,
    # gain R'/c - m_h = 3.152829 - 1.414214 = 1.738616, change -gain m / (t_cpa m_h) = -0.635890 (1, 1).
    pos = np.array([[0.0, 0.0, 100.0], [30.0, -28.0, 100.0]])
    vel = np.array([[15.0, 0.0, 0.0], [0.0, 15.0, 0.0]])
    cs = detect_conflicts(pos, vel, [0, 1], [1, 0], 3.0, 3.0, 10.0)
    dv = mvp_velocity_changes(cs, 1.05, 1.05, min_solve_time=0.05)
    np.testing.assert_allclose(dv[0, :2], [-0.635890, -0.635890], atol=1e-6)
    np.testing.assert_allclose(dv[1, :2], [0.635890, 0.635890], atol=1e-6)
    # t_in = t_cpa - sqrt(9 - 2) / |dv| = 1.933333 - 0.124722 = 1.808611 s; 0.5 * 3.15 / t_in = 0.870834
    np.testing.assert_allclose(dv[:, 2], [0.870834, -0.870834], atol=1e-6)


def test_inside_zone_uses_the_plain_intrusion():
    # 2 m apart, diverging slowly sideways: inside R', so the change is (R' - m_h) m / (|t_cpa| m_h)
    pos = np.array([[0.0, 0.0, 100.0], [0.0, 2.0, 100.0]])
    vel = np.array([[15.0, 0.0, 0.0], [14.0, 0.5, 0.0]])
    cs = detect_conflicts(pos, vel, [0], [1], 3.0, 3.0, 10.0)
    m = cs.miss_vector[0]
    m_h = np.hypot(*m)
    t = abs(cs.t_cpa[0])
    dv = mvp_velocity_changes(cs, 1.05, 1.05, min_solve_time=0.05)
    np.testing.assert_allclose(dv[0, :2], -(3.15 - m_h) * m / (max(t, 0.05) * m_h))


def test_vertical_change_away_from_the_intruder():
    # B 2 m above and level: the missing height is 3.15 - 2 = 1.15 m; A goes down, B up
    pos = np.array([[0.0, 0.0, 100.0], [60.0, 0.5, 102.0]])
    vel = np.array([[15.0, 0.0, 0.0], [-15.0, 0.0, 0.0]])
    cs = detect_conflicts(pos, vel, [0, 1], [1, 0], 3.0, 3.0, 10.0)
    dv = mvp_velocity_changes(cs, 1.05, 1.05, 0.05)
    assert dv[0, 2] == pytest.approx(-0.5 * 1.15 / cs.t_in[0])
    assert dv[1, 2] == pytest.approx(0.5 * 1.15 / cs.t_in[1])


def test_resolution_is_antisymmetric_in_the_pair():
    # both UAVs of a pair compute from the same geometry, so their changes are opposite:
    # they never both turn the same way or both climb (random traffic, head-on guard included)
    rng = np.random.default_rng(7)
    pos = rng.uniform(-40, 40, (10, 3)) * [1.0, 1.0, 0.05] + [0.0, 0.0, 100.0]
    vel = rng.uniform(-15, 15, (10, 3)) * [1.0, 1.0, 0.1]
    pos[9, :2] = pos[8, :2] + [30.0, 0.0]  # an exact head-on pair too
    pos[9, 2] = pos[8, 2]
    vel[8], vel[9] = [15.0, 0.0, 0.0], [-15.0, 0.0, 0.0]
    i, j = all_pairs(10)
    a = mvp_velocity_changes(detect_conflicts(pos, vel, i, j, 3.0, 3.0, 10.0))
    b = mvp_velocity_changes(detect_conflicts(pos, vel, j, i, 3.0, 3.0, 10.0))
    np.testing.assert_allclose(a, -b, atol=1e-9)


def test_cap_velocity():
    vel = np.array([[30.0, 40.0, 5.0], [3.0, 4.0, -9.0]])
    out = cap_velocity(vel, 10.0, 25.0, 3.0, 2.0)
    np.testing.assert_allclose(out[0], [15.0, 20.0, 3.0])
    np.testing.assert_allclose(out[1], [6.0, 8.0, -2.0])


def view_of(scenario, state, t=0.0):
    dest, rad = scenario.destinations()
    n = len(state)
    return SwarmView(t=t, dt=scenario.simulation.dt, state=state,
                     neighbours=NeighbourGraph.from_states(state, scenario.field_params.sensing_range),
                     obstacles=(), destinations=dest, destination_radius=rad, arrived=np.zeros(n, bool),
                     active=np.ones(n, bool), scenario=scenario)


def test_controller_holds_then_returns_to_the_goal_command():
    sc = encounter("headon", jitter=False)
    ctrl, _ = build_method("mvp", sc)
    assert isinstance(ctrl, MVPController)
    # 60 m apart head-on: in conflict, both resolve to their right
    state = np.array([[-30.0, 0.0, 100.0, 16.0, 0.0, 0.0], [30.0, 0.0, 100.0, 16.0, 0.0, np.pi]])
    cmd = ctrl.command(view_of(sc, state))
    assert cmd[0, 1] < -1.0 and cmd[1, 1] > 1.0
    assert np.all(np.hypot(cmd[:, 0], cmd[:, 1]) >= sc.envelope.v_min)
    # past CPA and 40 m apart: both return to the goal command (straight at the destination)
    state2 = np.array([[20.0, -3.0, 100.0, 16.0, 0.0, 0.0], [-20.0, 3.0, 100.0, 16.0, 0.0, np.pi]])
    cmd2 = ctrl.command(view_of(sc, state2, t=0.05))
    dest, _ = sc.destinations()
    to_dest = (dest - state2[:, :3]) / np.linalg.norm(dest - state2[:, :3], axis=1, keepdims=True)
    np.testing.assert_allclose(cmd2 / np.linalg.norm(cmd2, axis=1, keepdims=True), to_dest, atol=1e-9)


def test_registered():
    spec = get_method("mvp")
    assert not spec.centralized
    ctrl, filt = spec.build(load_scenario("circle-8"), 0)
    assert filt is None and ctrl.name == "mvp"


@pytest.mark.parametrize("table, message", [
    ({"look_ahead": 10.0}, r"methods\.mvp\.look_ahead: unknown key"),
    ({"lookahead": -1.0}, r"methods\.mvp\.lookahead: must be > 0"),
    ({"lookahead": True}, r"methods\.mvp\.lookahead: must be a number, got bool True"),
    ({"resolution": "sideways"}, r"methods\.mvp\.resolution: must be one of horizontal, combined, vertical"),
    ({"resolution_margin": 0.9}, r"methods\.mvp\.resolution_margin: must be >= 1.0"),
    ({"detection_interval": 11.0}, r"methods\.mvp\.detection_interval: must be <= 10.0"),
])
def test_options_are_validated(table, message):
    with pytest.raises(ScenarioError, match=message):
        build_method("mvp", encounter("headon", methods={"mvp": table}))


def test_options_from_scenario():
    opt = MVPOptions.from_scenario(encounter("headon", methods={"mvp": {"lookahead": 15, "resolution": "combined"}}))
    assert opt.lookahead == 15 and opt.resolution == "combined"


# ---- closed loop ------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["headon", "crossing"])
def test_two_uav_encounters_stay_separated(kind):
    sc = encounter(kind)
    base, _ = fly("none", sc)
    sep0, los0, _ = separation(base)
    assert los0 == 1, "the encounter must be a real conflict without resolution"
    log, ctrl = fly("mvp", sc)
    sep, los, arrived = separation(log)
    print(f"\n{kind}: none min sep {sep0:.2f} m; mvp min sep {sep:.2f} m, LoS pairs {los}, arrived {arrived:.2f}")
    assert log.error is None
    assert los == 0 and sep >= sc.protection_radius
    assert arrived == 1.0
    assert ctrl.stats["conflict_pair_steps"] > 0
    # horizontal resolution only (BlueSky's default): the altitude stays near 100 m
    assert np.max(np.abs(log.states[:, :, 2] - 100.0)) < sc.protection_height


def test_exact_headon_without_jitter_breaks_the_symmetry():
    sc = encounter("headon", jitter=False)
    log, _ = fly("mvp", sc)
    sep, los, arrived = separation(log)
    assert los == 0 and arrived == 1.0
    # both turned right: A (eastbound) passed south of B
    k = int(np.argmin(np.abs(log.states[:, 0, 0] - log.states[:, 1, 0])))
    assert log.states[k, 0, 1] < log.states[k, 1, 1]


def test_circle8_fewer_losses_than_no_resolution():
    sc = load_scenario("circle-8")
    base, _ = fly("none", sc)
    _, los0, _ = separation(base)
    results = {}
    for mode in ("horizontal", "combined"):
        scm = dataclasses.replace(sc, methods={"mvp": {"resolution": mode}})
        log, _ = fly("mvp", scm)
        results[mode] = separation(log)
    print(f"\ncircle-8: none LoS pairs {los0}; " + "; ".join(
        f"mvp {m}: min sep {r[0]:.2f} m, LoS pairs {r[1]}, arrived {r[2]:.2f}" for m, r in results.items()))
    for _, los, arrived in results.values():
        assert los < los0
        assert arrived == 1.0


# ---- obstacles ------------------------------------------------------------------------------

def test_single_uav_goes_round_a_cylinder_on_its_path():
    # one UAV at 14 m/s straight at a 6 m cylinder 150 m ahead (0.5 m off its track): flown
    # without resolution it would hit it; with mvp it keeps out and still arrives
    from fieldctl.obstacles import obstacle_distances
    doc = dict(name="cyl", uavs=[dict(position=[-150.0, 0.0, 100.0], speed=14.0, heading_deg=0.0,
                                      destination=[150.0, 0.0, 100.0])],
               obstacles=[dict(type="cylinder", center=[0.0, 0.5], radius=6.0, height=200.0)],
               destination_radius=15.0, simulation=dict(dt=0.05, t_max=35.0),
               field=dict(preset="gas", equilibrium_distance=20.0, sensing_range=80.0))
    sc = scenario_from_dict(doc)
    base, _ = fly("none", sc)
    clear0 = float(np.min(obstacle_distances(sc.obstacles, base.states[:, 0, :3])[0]))
    assert clear0 < 0.0, "the straight track must cross the cylinder"
    log, ctrl = fly("mvp", sc)
    clear = float(np.min(obstacle_distances(sc.obstacles, log.states[:, 0, :3])[0]))
    print(f"\nmvp: clearance none {clear0:.2f} m, mvp {clear:.2f} m, {ctrl.stats}")
    assert log.error is None
    assert clear > 0.0
    assert np.isfinite(log.arrival_time[0])


def test_sensed_obstacle_discs_by_hand():
    from comparisons.methods.mvp import sensed_obstacle_discs
    from fieldctl.obstacles import Cylinder, Sphere
    obs = (Cylinder(center=(50.0, 0.0), radius=6.0, height=40.0),  # top 40 m
           Sphere(center=(0.0, 50.0, 105.0), radius=5.0),
           Cylinder(center=(-200.0, 0.0), radius=6.0, height=200.0, velocity=(10.0, 0.0)))
    # UAV at h = 100: the cylinder's top is 60 m below the band (ignored); the sphere's centre is
    # 5 m up, g = 5 - 3 = 2 m, disc sqrt(25 - 4) = 4.583 m; the moving cylinder's boundary is
    # 194 m away, beyond its reach 80 + |v| 10 s = 180 m, so it is not sensed
    d = sensed_obstacle_discs(obs, np.array([[0.0, 0.0, 100.0]]), 0.0, 80.0, 3.0)
    assert list(d.obstacle) == [1]
    np.testing.assert_allclose(d.radius, [math.sqrt(21.0)])
    np.testing.assert_allclose(d.rel_pos, [[0.0, 50.0]])
    # at h = 42 the first cylinder's top is within h_pr; at t = 2 s the moving one is 174 m away
    d = sensed_obstacle_discs(obs, np.array([[0.0, 0.0, 42.0]]), 2.0, 80.0, 3.0)
    assert list(d.obstacle) == [0, 2]
    np.testing.assert_allclose(d.rel_pos, [[50.0, 0.0], [-180.0, 0.0]])
    np.testing.assert_allclose(d.velocity, [[0.0, 0.0], [10.0, 0.0]])
