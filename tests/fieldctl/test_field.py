"""The potential/vortex field (eqs. 4-20) against hand-computed values."""

import dataclasses

import numpy as np
import pytest

from fieldctl.field import FieldController, FieldParams, pair_force_magnitude, rotate_horizontal
from fieldctl.neighbours import NeighbourGraph
from fieldctl.obstacles import Cylinder
from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import simulate


def controller(**kw):
    params = FieldParams(**({"preset": "liquid", "a": 1.0, "b": 1.0, "equilibrium_distance": 6.0} | kw))
    return FieldController(params, protection_radius=3.0, protection_height=3.0, speed_band=(10.0, 25.0))


def test_pair_force_hand_computed():
    # alpha 2, beta 3, a = b = 1, r_cr 6, P 1 -> G = P r_cr^alpha = 36
    p = FieldParams(preset="liquid", a=1.0, b=1.0, equilibrium_distance=6.0)
    assert pair_force_magnitude(3.0, p) == pytest.approx(36 / 9 - 36 * 6 / 27)  # 4 - 8 = -4
    assert pair_force_magnitude(6.0, p) == pytest.approx(0.0, abs=1e-12)  # eq. 4: balance at r_cr
    assert pair_force_magnitude(12.0, p) == pytest.approx(0.25 - 0.125)
    # with a != b the balance moves to r_cr (b/a)^(1/(beta-alpha))
    q = dataclasses.replace(p, a=1.0, b=8.0)
    assert pair_force_magnitude(48.0, q) == pytest.approx(0.0, abs=1e-12)


def test_presets_resolve_and_overrides_win():
    r = FieldParams(preset="solid", beta=5.0).resolved()
    assert (r.alpha, r.beta, r.a, r.b) == (2.0, 5.0, 1.0, 1.0)
    assert FieldParams(preset="gas").resolved().a == 0.0


def test_neighbour_force_vector_form_and_spheroidal_distance():
    c = controller(pair_force_cap=None)
    pos = np.array([[0.0, 0.0, 100.0], [12.0, 0.0, 100.0]])
    g = NeighbourGraph.build(pos, 60.0)
    f = c.neighbour_forces(pos, g)
    # attraction at r = 12 is +0.125 towards the other UAV: i at the origin is pulled along +x
    np.testing.assert_allclose(f[0], [0.125, 0, 0], atol=1e-12)
    np.testing.assert_allclose(f[1], [-0.125, 0, 0], atol=1e-12)
    # with r_pr / h_pr = 2 a vertical offset of 3 m counts as 6 m, which is r_cr: no force
    c2 = FieldController(FieldParams(preset="liquid", a=1.0, b=1.0, equilibrium_distance=6.0, pair_force_cap=None),
                         protection_radius=4.0, protection_height=2.0, speed_band=(10, 25))
    pos2 = np.array([[0.0, 0.0, 100.0], [0.0, 0.0, 103.0]])
    f2 = c2.neighbour_forces(pos2, NeighbourGraph.build(pos2, 60.0))
    np.testing.assert_allclose(f2, 0.0, atol=1e-12)


def test_pair_force_cap():
    c = controller(pair_force_cap=2.0)
    pos = np.array([[0.0, 0.0, 100.0], [1.0, 0.0, 100.0]])
    f = c.neighbour_forces(pos, NeighbourGraph.build(pos, 60.0))
    np.testing.assert_allclose(f[0], [-2.0, 0, 0])


def test_sensing_range_is_respected():
    c = controller()
    pos = np.array([[0.0, 0.0, 100.0], [10.0, 0.0, 100.0], [500.0, 0.0, 100.0]])
    near = NeighbourGraph.build(pos[:2], 60.0)
    all3 = NeighbourGraph.build(pos, 60.0)
    np.testing.assert_allclose(c.neighbour_forces(pos, all3)[0], c.neighbour_forces(pos[:2], near)[0])
    assert c.neighbour_forces(pos, all3)[2] == pytest.approx(np.zeros(3))


def test_destination_pull_constant_magnitude():
    c = controller(destination_pull=1.5)
    pos = np.array([[0.0, 0.0, 50.0], [100.0, 100.0, 50.0]])
    dest = np.array([[300.0, 400.0, 50.0], [100.0, 100.0, 60.0]])
    f = c.destination_forces(pos, dest, np.zeros(2, bool))
    np.testing.assert_allclose(f[0], [0.9, 1.2, 0.0])
    np.testing.assert_allclose(f[1], [0.0, 0.0, 1.5])


def test_obstacle_repulsion_from_boundary():
    c = controller(obstacle_gain=2.0, obstacle_range=60.0, side_rule="none")
    ob = (Cylinder(center=(0.0, 0.0), radius=6.0, height=100.0),)
    pos = np.array([[-26.0, 0.0, 50.0], [0.0, -66.0 - 1.0, 50.0]])
    f = c.obstacle_forces(pos, ob, 0.0)
    # boundary distance 20 m: 2 P (60 / 20 - 1) = 4, pointing away (-x)
    np.testing.assert_allclose(f[0], [-4.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(f[1], 0.0, atol=1e-12)  # beyond the influence range


def test_side_rules_turn_the_repulsion_opposite_ways():
    pos = np.array([[-36.0, 0.0, 50.0]])  # boundary distance 30 m = d0 / 2: the full vortex angle
    ob = (Cylinder(center=(0.0, 0.0), radius=6.0, height=100.0),)
    left = controller(side_rule="left", vortex_angle_deg=45.0).obstacle_forces(pos, ob, 0.0)[0]
    right = controller(side_rule="right", vortex_angle_deg=45.0).obstacle_forces(pos, ob, 0.0)[0]
    mag = 2.0 * (60.0 / 30.0 - 1.0)
    # the repulsion points -x; clockwise by 45 deg gives (-cos, +sin): pushed to the north (left of an
    # eastbound UAV); counter-clockwise gives the south
    np.testing.assert_allclose(left, mag * np.array([-np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0]), atol=1e-12)
    np.testing.assert_allclose(right, mag * np.array([-np.cos(np.pi / 4), -np.sin(np.pi / 4), 0.0]), atol=1e-12)
    # in the near field the vortex fades: at 15 m from the boundary half the angle
    near = controller(side_rule="left", vortex_angle_deg=45.0).obstacle_forces(np.array([[-21.0, 0, 50]]), ob, 0.0)[0]
    assert np.degrees(np.arctan2(near[1], -near[0])) == pytest.approx(22.5)


def test_rotate_horizontal():
    np.testing.assert_allclose(rotate_horizontal(np.array([[1.0, 0.0, 2.0]]), np.pi / 2), [[0.0, 1.0, 2.0]], atol=1e-15)


def test_command_direction_and_speed():
    c = controller(cruise_speed=12.0)
    from types import SimpleNamespace

    state = np.array([[0.0, 0.0, 50.0, 12.0, 0.0, 0.0]])
    view = SimpleNamespace(state=state, neighbours=NeighbourGraph.from_states(state, 60.0), obstacles=(),
                           destinations=np.array([[1000.0, 0.0, 50.0]]), arrived=np.zeros(1, bool), t=0.0)
    v = c.command(view)
    np.testing.assert_allclose(v, [[12.0, 0.0, 0.0]])  # F = P along the velocity: cruise speed
    view.destinations[:] = [[-1000.0, 0.0, 50.0]]
    v = c.command(view)
    np.testing.assert_allclose(v, [[-10.0, 0.0, 0.0]])  # pulled backwards: slowest speed, turning round


def pair_scenario(vehicle="fixed-wing"):
    # two UAVs far from their (parallel) destinations: the relative motion is the pair force alone
    def uav(y):
        return {"position": [0, y, 100], "speed": 15, "heading_deg": 0, "destination": [50000, y, 100]}

    return scenario_from_dict({"name": "pair", "vehicle": vehicle, "uavs": [uav(0), uav(25)],
                               "field": {"preset": "liquid", "equilibrium_distance": 12, "cruise_speed": 15},
                               "simulation": {"dt": 0.05, "t_max": 60},
                               "jitter": {"position_std": 0, "heading_std_deg": 0}})


def test_two_uavs_settle_at_equilibrium_distance():
    sc = pair_scenario()
    c = FieldController(sc.field_params, 3, 3, (10, 25))
    log = simulate(sc, c)
    d = np.linalg.norm(log.states[-1, 0, :3] - log.states[-1, 1, :3])
    assert d == pytest.approx(12.0, rel=0.02)


def test_two_particles_from_rest_settle_at_equilibrium_distance():
    # the paper's virtual world: particles at rest, no destination pull (P acts on both alike)
    base = pair_scenario("particle")
    sc = dataclasses.replace(base, uavs=tuple(dataclasses.replace(u, speed=0.0) for u in base.uavs))
    params = dataclasses.replace(sc.field_params, cruise_speed=None)

    class PairOnly(FieldController):
        def destination_forces(self, positions, destinations, arrived):
            return np.zeros_like(positions)

        def command(self, view):
            return self.neighbour_forces(view.state[:, :3], view.neighbours) * 5.0

    log = simulate(sc, PairOnly(params, 3, 3, (0.0, 25.0)))
    d = np.linalg.norm(log.states[-1, 0, :3] - log.states[-1, 1, :3])
    assert d == pytest.approx(12.0, rel=0.02)


def test_two_swarms_repel_but_do_not_attract():
    c = controller(pair_force_cap=None)
    c.swarm_ids = np.array([0, 1])
    pos = np.array([[0.0, 0.0, 100.0], [12.0, 0.0, 100.0]])
    f = c.neighbour_forces(pos, NeighbourGraph.build(pos, 60.0))
    np.testing.assert_allclose(f[0], [-36 * 6 / 12**3, 0, 0])  # repulsion only: -0.125


def test_heard_positions_are_used_for_neighbours():
    c = controller(pair_force_cap=None)
    own = np.array([[0.0, 0.0, 100.0], [12.0, 0.0, 100.0]])
    heard = own + [[0.0, 0.0, 0.0], [-6.0, 0.0, 0.0]]  # UAV 1's broadcast is 6 m behind its position
    broadcast = np.column_stack((heard, np.tile([15.0, 0.0, 0.0], (2, 1))))
    f = c.neighbour_forces(own, NeighbourGraph.build(own, 60.0).with_messages(broadcast, 0.4))
    np.testing.assert_allclose(f[0], [0.0, 0.0, 0.0], atol=1e-12)  # UAV 0 hears it at r_cr


def test_moving_obstacle_repels_from_its_predicted_closest_approach():
    c = controller(obstacle_gain=2.0, obstacle_range=60.0)
    # a zone 300 m south crossing northwards at 40 m/s; the UAV flies east at 12 m/s towards the
    # crossing point: now far beyond the obstacle range, but its predicted closest approach is close
    manned = (Cylinder(center=(100.0, -300.0), radius=30.0, base=35.0, height=65.0, velocity=(0.0, 40.0)),)
    pos = np.array([[0.0, 0.0, 50.0]])
    vel = np.array([[12.0, 0.0, 0.0]])
    static_view = c.obstacle_forces(pos, manned, 0.0)
    predicted = c.obstacle_forces(pos, manned, 0.0, vel)
    np.testing.assert_allclose(static_view, 0.0)
    assert np.linalg.norm(predicted) > 0.0
    # a UAV flying away from the track is not repelled
    away = c.obstacle_forces(np.array([[0.0, 0.0, 50.0]]), manned, 0.0, np.array([[-12.0, 0.0, 0.0]]))
    assert np.linalg.norm(away) < np.linalg.norm(predicted)


def test_obstacle_distances_within_is_none_only_when_nothing_is_near():
    from fieldctl.obstacles import Prism, Sphere, obstacle_distances, obstacle_distances_within

    rng = np.random.default_rng(8)
    sets = [(Cylinder((0.0, 0.0), 10.0, height=80.0), Cylinder((90.0, 5.0), 6.0, velocity=(1.0, 0.0))),
            (Sphere((0.0, 0.0, 50.0), 8.0), Prism(((-10.0, -10.0), (10.0, -10.0), (0.0, 15.0)), height=60.0))]
    for obstacles in sets:
        for _ in range(300):
            pts = rng.normal(size=(6, 3)) * [90, 90, 40] + [0, 0, 40]
            t, within = float(rng.uniform(0, 10)), float(rng.uniform(5, 60))
            dist, normal = obstacle_distances(obstacles, pts, t)
            found = obstacle_distances_within(obstacles, pts, within, t)
            if found is None:
                assert dist.min() > within
            else:
                np.testing.assert_array_equal(found[0], dist)
                np.testing.assert_array_equal(found[1], normal)


def test_obstacle_force_is_zero_out_of_range_and_continuous_at_its_edge():
    c = controller(obstacle_gain=2.0, obstacle_range=60.0, side_rule="left")
    ob = (Cylinder((0.0, 0.0), 10.0),)
    far = c.obstacle_forces(np.array([[0.0, 70.5, 50.0], [0.0, -300.0, 50.0]]), ob, 0.0, np.zeros((2, 3)))
    np.testing.assert_array_equal(far, 0.0)
    edge = c.obstacle_forces(np.array([[0.0, 69.9, 50.0]]), ob, 0.0, np.zeros((1, 3)))
    assert 0.0 < np.linalg.norm(edge) < 2.0 * (60.0 / 59.9 - 1.0) + 1e-9
