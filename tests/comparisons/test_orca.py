"""The ``orca`` baseline: ORCA half-planes and LPs by hand, the envelope cut, closed loop."""

import dataclasses
import math

import numpy as np
import pytest

from comparisons.methods import build_method, get_method
from comparisons.methods.orca import (ORCAController, ORCAOptions, envelope_lines, linear_program2,
                                      linear_program3, orca_lines)
from fieldctl.scenario import ScenarioError, load_scenario, scenario_from_dict
from fieldctl.simulator import simulate

from _cases import fly, separation
from _cases import two_uav_encounter as encounter


def single(point, direction):
    return np.asarray(point, float)[None, :, :], np.asarray(direction, float)[None, :, :]


# ---- ORCA half-plane and LP, two agents by hand ---------------------------------------------

def test_headon_half_plane_and_lp_by_hand():
    # A at the origin with v = (1, 0), B at (10, 0) with v = (-1, 0); R = 2, tau = 10.
    # p = (10, 0), v_rel = (2, 0), w = v_rel - p / tau = (1, 0): w . p > 0, so project on a leg;
    # det(p, w) = 0 picks the right leg: sin(a) = R/|p| = 0.2, cos(a) = sqrt(0.96) = 0.979796,
    # direction -(cos a, -sin a) = (-0.979796, 0.2). u = (v_rel . d) d - v_rel = (-0.08, -0.391918),
    # point v_A + u / 2 = (0.96, -0.195959). The half-plane is 0.2 v_x + 0.979796 v_y <= 0 (through the
    # origin, by symmetry), so the LP from v_pref = (1, 0) projects onto it: (1, 0) - 0.2 (0.2, 0.979796).
    c = math.sqrt(0.96)
    point, direction = orca_lines(np.array([[10.0, 0.0]]), np.array([[2.0, 0.0]]), np.array([[1.0, 0.0]]),
                                  radius=2.0, time_horizon=10.0, time_step=0.1)
    np.testing.assert_allclose(direction[0], [-c, 0.2], atol=1e-12)
    np.testing.assert_allclose(point[0], [1.0 - 0.04, -0.2 * c], atol=1e-12)
    P, D = single(point, direction)
    fail, v = linear_program2(P, D, np.ones((1, 1), bool), np.array([2.0]), np.array([[1.0, 0.0]]))
    assert fail[0] == 1
    np.testing.assert_allclose(v[0], [0.96, -0.2 * c], atol=1e-12)  # A turns right (south)
    # B's mirrored problem: it turns right too (north), so the pair passes
    point_b, dir_b = orca_lines(np.array([[-10.0, 0.0]]), np.array([[-2.0, 0.0]]), np.array([[-1.0, 0.0]]),
                                2.0, 10.0, 0.1)
    P, D = single(point_b, dir_b)
    _, vb = linear_program2(P, D, np.ones((1, 1), bool), np.array([2.0]), np.array([[-1.0, 0.0]]))
    np.testing.assert_allclose(vb[0], [-0.96, 0.2 * c], atol=1e-12)


def test_cutoff_circle_half_plane_by_hand():
    # Same pair with tau = 2: w = (2, 0) - (5, 0) = (-3, 0), w . p = -30 < 0 and 900 > R^2 |w|^2 = 36,
    # so project on the cut-off circle (centre p / tau = (5, 0), radius R / tau = 1): the nearest
    # boundary point to v_rel is (4, 0), u = (2, 0), point (1, 0) + (1, 0) = (2, 0), direction (0, 1):
    # A may speed up to v_x <= 2 (a collision would take longer than tau).
    point, direction = orca_lines(np.array([[10.0, 0.0]]), np.array([[2.0, 0.0]]), np.array([[1.0, 0.0]]),
                                  2.0, 2.0, 0.1)
    np.testing.assert_allclose(point[0], [2.0, 0.0])
    np.testing.assert_allclose(direction[0], [0.0, 1.0])
    P, D = single(point, direction)
    _, v = linear_program2(P, D, np.ones((1, 1), bool), np.array([5.0]), np.array([[1.0, 0.0]]))
    np.testing.assert_allclose(v[0], [1.0, 0.0])  # the preferred velocity is allowed
    _, v = linear_program2(P, D, np.ones((1, 1), bool), np.array([5.0]), np.array([[3.0, 1.0]]))
    np.testing.assert_allclose(v[0], [2.0, 1.0])


def test_inside_zone_uses_the_time_step():
    # 1 m apart (R = 2), at rest: w = -p / dt = (-10, 0) for dt = 0.1; u = (R/dt - |w|) unit(w) = (-10, 0):
    # A must back off at 5 m/s (its half)
    point, direction = orca_lines(np.array([[1.0, 0.0]]), np.zeros((1, 2)), np.zeros((1, 2)), 2.0, 10.0, 0.1)
    np.testing.assert_allclose(point[0], [-5.0, 0.0])
    np.testing.assert_allclose(direction[0], [0.0, 1.0])


def test_linear_program3_minimizes_the_worst_violation():
    # v_x >= 1 and v_x <= -1 cannot both hold: the least-violating velocities have v_x = 0
    P = np.array([[[1.0, 0.0], [-1.0, 0.0]]])
    D = np.array([[[0.0, -1.0], [0.0, 1.0]]])
    valid = np.ones((1, 2), bool)
    fail, v = linear_program2(P, D, valid, np.array([3.0]), np.array([[2.0, 0.5]]))
    assert fail[0] == 1
    v3 = linear_program3(P, D, valid, 0, fail, np.array([3.0]), v)
    assert v3[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert np.hypot(*v3[0]) <= 3.0 + 1e-9


def _closest_feasible_by_enumeration(P, D, radius, pref):
    """Exact reference for the LP: the optimum of a projection onto a convex polygon-and-disc set
    is one of the candidates below (pref itself, a projection onto a line or the circle, a vertex of
    two lines, or a line-circle intersection); take the nearest feasible one."""
    def feasible(x):
        return x @ x <= radius**2 + 1e-9 and all(d[0] * (x[1] - p[1]) - d[1] * (x[0] - p[0]) >= -1e-9
                                                 for p, d in zip(P, D))
    cands = [pref, pref / max(np.linalg.norm(pref), 1e-12) * radius]
    for p, d in zip(P, D):
        cands.append(p + d * (d @ (pref - p)))
        b = p @ d
        disc = b * b - (p @ p - radius**2)
        if disc >= 0:
            cands += [p + d * (-b + math.sqrt(disc)), p + d * (-b - math.sqrt(disc))]
    for a in range(len(P)):
        for b in range(a + 1, len(P)):
            m = np.array([D[a], -D[b]]).T
            if abs(np.linalg.det(m)) > 1e-12:
                t = np.linalg.solve(m, P[b] - P[a])
                cands.append(P[a] + t[0] * D[a])
    ok = [c for c in cands if feasible(c)]
    if not ok:
        return None
    return min(ok, key=lambda c: np.sum((c - pref) ** 2))


def test_linear_program2_matches_an_exact_enumeration():
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(40):
        k = int(rng.integers(1, 6))
        ang = rng.uniform(0, 2 * np.pi, k)
        D = np.stack((np.cos(ang), np.sin(ang)), axis=1)
        P = rng.uniform(-3, 3, (k, 2))
        pref = rng.uniform(-8, 8, 2)
        radius = 6.0
        fail, v = linear_program2(P[None], D[None], np.ones((1, k), bool), np.array([radius]), pref[None])
        ref = _closest_feasible_by_enumeration(P, D, radius, pref)
        if fail[0] < k:
            assert ref is None, "the LP reported infeasible lines that have a common point"
            continue
        assert ref is not None
        np.testing.assert_allclose(v[0], ref, atol=1e-7)
        checked += 1
    assert checked >= 15


# ---- the fixed-wing cut ---------------------------------------------------------------------

def test_envelope_lines_bound_heading_and_speed():
    # heading 0, V_lo = 12 m/s, cone +/- 20 degrees, disc 17 m/s. A preferred velocity 90 degrees
    # to the left, (0, 14), is closest to the corner of the tangent and the left edge:
    # (12, 12 tan 20deg) = (12, 4.367642).
    P, D, valid = envelope_lines(np.array([0.0]), np.array([12.0]), np.array([math.radians(20.0)]))
    fail, v = linear_program2(P, D, valid, np.array([17.0]), np.array([[0.0, 14.0]]))
    assert fail[0] == 3
    np.testing.assert_allclose(v[0], [12.0, 12.0 * math.tan(math.radians(20.0))], atol=1e-9)
    # straight ahead but too fast: the disc caps the speed
    _, v = linear_program2(P, D, valid, np.array([17.0]), np.array([[30.0, 0.0]]))
    np.testing.assert_allclose(v[0], [17.0, 0.0], atol=1e-9)
    # every admitted velocity keeps at least V_lo and stays within the cone
    rng = np.random.default_rng(2)
    prefs = rng.uniform(-20, 20, (200, 2))
    n = len(prefs)
    Pn, Dn, vn = (np.repeat(a, n, axis=0) for a in (P, D, valid))
    _, vs = linear_program2(Pn, Dn, vn, np.full(n, 17.0), prefs)
    speed = np.hypot(vs[:, 0], vs[:, 1])
    assert np.all(speed >= 12.0 - 1e-9) and np.all(speed <= 17.0 + 1e-9)
    assert np.all(np.abs(np.arctan2(vs[:, 1], vs[:, 0])) <= math.radians(20.0) + 1e-9)


def test_wide_cone_is_dropped():
    P, D, valid = envelope_lines(np.array([0.3]), np.array([10.0]), np.array([math.radians(120.0)]))
    np.testing.assert_array_equal(valid[0], [True, False, False])


def test_controller_commands_stay_inside_the_reachable_set():
    sc = load_scenario("circle-8")
    ctrl, _ = build_method("orca", sc)
    assert isinstance(ctrl, ORCAController)
    cmds = []
    orig = ctrl.command

    def record(view):
        c = orig(view)
        cmds.append((view.state.copy(), c.copy()))
        return c

    ctrl.command = record
    simulate(dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, t_max=12.0)), ctrl)
    env = sc.envelope
    for state, c in cmds:
        speed = np.hypot(c[:, 0], c[:, 1])
        assert np.all(speed >= env.v_min - 1e-9) and np.all(speed <= env.v_max + 1e-9)
        lo, hi = ctrl.vehicle.rate_bounds(state)
        turn = np.abs(np.angle(np.exp(1j * (np.arctan2(c[:, 1], c[:, 0]) - state[:, 5]))))
        assert np.all(turn <= hi[:, 1] * ctrl.options.reach_horizon + 1e-6)


@pytest.mark.parametrize("table, message", [
    ({"horizon": 5.0}, r"methods\.orca\.horizon: unknown key"),
    ({"time_horizon": 0.0}, r"methods\.orca\.time_horizon: must be > 0"),
    ({"responsibility": 1.5}, r"methods\.orca\.responsibility: must be <= 1.0"),
    ({"max_neighbours": 2.5}, r"methods\.orca\.max_neighbours: must be a whole number"),
    ({"envelope_cut": 1}, r"methods\.orca\.envelope_cut: must be true or false"),
])
def test_options_are_validated(table, message):
    with pytest.raises(ScenarioError, match=message):
        build_method("orca", encounter("headon", methods={"orca": table}))


def test_options_from_scenario():
    opt = ORCAOptions.from_scenario(encounter("headon", methods={"orca": {"max_neighbours": 4.0}}))
    assert opt.max_neighbours == 4 and isinstance(opt.max_neighbours, int)


def test_registered():
    spec = get_method("orca")
    assert not spec.centralized and spec.name == "orca"


# ---- closed loop ------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["headon", "crossing"])
def test_two_uav_encounters_stay_separated(kind):
    sc = encounter(kind)
    base, _ = fly("none", sc)
    assert separation(base)[1] == 1, "the encounter must be a real conflict without resolution"
    log, ctrl = fly("orca", sc)
    sep, los, arrived = separation(log)
    print(f"\n{kind}: orca min sep {sep:.2f} m, LoS pairs {los}, arrived {arrived:.2f}, {ctrl.stats}")
    assert log.error is None
    assert los == 0 and sep >= sc.protection_radius
    assert arrived == 1.0
    assert ctrl.stats["half_planes"] > 0
    env = sc.envelope
    assert np.all(log.states[:, :, 3] >= env.v_min - 0.5) and np.all(log.states[:, :, 3] <= env.v_max + 0.5)
    # vertical: the goal altitude is held
    assert np.max(np.abs(log.states[:, :, 2] - 100.0)) < sc.protection_height


def test_exact_headon_without_jitter_both_turn_right():
    log, _ = fly("orca", encounter("headon", jitter=False))
    sep, los, arrived = separation(log)
    assert los == 0 and arrived == 1.0
    k = int(np.argmin(np.abs(log.states[:, 0, 0] - log.states[:, 1, 0])))
    assert log.states[k, 0, 1] < log.states[k, 1, 1]  # eastbound A passes south of westbound B


def test_circle8_fewer_losses_than_no_resolution():
    sc = load_scenario("circle-8")
    base, _ = fly("none", sc)
    _, los0, _ = separation(base)
    log, ctrl = fly("orca", sc)
    sep, los, arrived = separation(log)
    print(f"\ncircle-8: none LoS pairs {los0}; orca min sep {sep:.2f} m, LoS pairs {los}, arrived {arrived:.2f}, "
          f"{ctrl.stats}")
    assert los < los0 and arrived == 1.0


# ---- obstacles ------------------------------------------------------------------------------

def test_single_uav_goes_round_a_cylinder_on_its_path():
    # one UAV at 14 m/s straight at a 6 m cylinder 150 m ahead (0.5 m off its track): flown
    # without resolution it would hit it; with orca it keeps out and still arrives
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
    log, ctrl = fly("orca", sc)
    clear = float(np.min(obstacle_distances(sc.obstacles, log.states[:, 0, :3])[0]))
    print(f"\norca: clearance none {clear0:.2f} m, orca {clear:.2f} m, {ctrl.stats}")
    assert log.error is None
    assert clear > 0.0
    assert np.isfinite(log.arrival_time[0])
