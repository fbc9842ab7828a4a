"""The barriers of safety_filter.barriers: hand-computed values, Lie derivatives against eq. 1, safe sets."""

import math

import numpy as np
import pytest

from fieldctl.vehicle import CHI, GAMMA, V, FixedWing
from safety_filter import barriers as B


def level_state(x=0.0, y=0.0, h=50.0, speed=15.0, chi=0.0, gamma=0.0):
    return np.array([[x, y, h, speed, gamma, chi]])


# ------------------------------------------------------------------------------------------
# hand-computed values
def test_frame_vectors_match_eq1_kinematics():
    st = level_state(speed=20.0, chi=math.radians(30.0), gamma=math.radians(10.0))
    fr = B.frame(st)
    cg, sg = math.cos(math.radians(10)), math.sin(math.radians(10))
    cc, sc = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(fr.velocity[0], [20 * cg * cc, 20 * cg * sc, 20 * sg])
    np.testing.assert_allclose(fr.e_chi[0], [-sc, cc, 0.0])
    np.testing.assert_allclose(fr.e_gamma[0], [-sg * cc, -sg * sc, cg])
    # orthonormal
    m = np.stack((fr.e_v[0], fr.e_chi[0], fr.e_gamma[0]))
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)


def test_envelope_barrier_values():
    st = level_state(speed=12.0, gamma=math.asin(2.0 / 12.0), h=20.0)  # climbing at 2 m/s
    fr = B.frame(st)
    assert B.speed_min(fr, 10.0).value[0] == pytest.approx(2.0)
    assert B.speed_max(fr, 25.0).value[0] == pytest.approx(13.0)
    assert B.climb_rate(fr, 3.0).value[0] == pytest.approx(1.0)
    assert B.descent_rate(fr, 3.0).value[0] == pytest.approx(5.0)
    # ceiling at 30 m with push-over 1 m/s^2: 10 m left minus 2^2 / (2 * 1) = 8 m
    assert B.altitude_ceiling(st[:, 2], fr, 30.0, 1.0).value[0] == pytest.approx(8.0)
    # floor: climbing, no braking distance: 20 - 5 = 15 m
    assert B.altitude_floor(st[:, 2], fr, 5.0, 4.0).value[0] == pytest.approx(15.0)
    # descending at 2 m/s towards a floor 10 m below with a 4 m/s^2 pull-up: 10 - 4 / 8 = 9.5 m
    down = B.frame(level_state(speed=20.0, gamma=-math.asin(0.1), h=20.0))
    assert B.altitude_floor(np.array([20.0]), down, 10.0, 4.0).value[0] == pytest.approx(9.5)


def test_collision_cone_hand_value_head_on():
    # centre 5 m ahead, closing at 2 m/s, radius 3: h = p.v + |v| sqrt(|p|^2 - R^2) = -10 + 2 * 4
    d = np.array([[5.0, 0.0, 0.0]])
    dd = np.array([[-2.0, 0.0, 0.0]])
    h, drift, gain, length = B.collision_cone(d, dd, 3.0, 0.0, -np.eye(3), soft=0.0)
    assert length[0] == pytest.approx(4.0)
    assert h[0] == pytest.approx(-2.0)
    # dh/dp = v + |v| p / L = (-2 + 2 * 5/4, 0, 0) = (0.5, 0, 0); drift = dh/dp . v = -1
    assert drift[0] == pytest.approx(-1.0)
    # dh/dv = p + L v_hat = (5 - 4, 0, 0); own acceleration enters as -a
    np.testing.assert_allclose(gain[0], [-1.0, 0.0, 0.0])
    # a miss: the centre passes 4 m abeam of a 3 m ball -> outside the cone, h > 0
    h2, *_ = B.collision_cone(np.array([[10.0, 4.0, 0.0]]), dd, 3.0, 0.0, -np.eye(3), soft=0.0)
    assert h2[0] > 0.0


def test_collision_cone_regularisation_is_conservative():
    rng = np.random.default_rng(3)
    d = rng.uniform(-20, 20, (500, 3))
    dd = rng.uniform(-10, 10, (500, 3))
    exact, *_ = B.collision_cone(d, dd, 3.0, 0.0, -np.eye(3), soft=0.0)
    soft, *_ = B.collision_cone(d, dd, 3.0, 0.0, -np.eye(3), soft=0.05)
    assert np.all(soft <= exact + 1e-12)


def test_turning_wall_hand_value():
    # level flight at 15 m/s, 30 deg onto a wall 20 m away, a_n = 4.5: R_t = 50 m
    st = level_state(speed=15.0, chi=0.0)
    fr = B.frame(st)
    normal = np.array([[-math.sin(math.radians(30)), -math.cos(math.radians(30)), 0.0]])
    # the approach sine is -e_v . n = sin(30 deg)
    rows = B.turning_wall(np.array([20.0]), normal, np.zeros((1, 3)), fr, np.array([4.5]))
    exact = 20.0 - 50.0 * (1.0 - math.cos(math.radians(30)))  # 13.30 m
    s = (0.5 + 0.04) / 1.04  # the approach sine stretched by the allowance q0 = 0.04
    assert rows.value[0] == pytest.approx(20.0 - 50.0 * (1.0 - math.sqrt(1.0 - s * s)))  # 12.73 m
    assert rows.value[0] < exact  # conservative
    # the wall lies ahead and to the left (towards -n = (0.5, 0.87)), so turning right (chi' < 0) helps
    assert rows.gain[0, 1] < 0.0
    # flying away from it: no turning distance
    away = B.turning_wall(np.array([20.0]), -normal, np.zeros((1, 3)), fr, np.array([4.5]))
    assert away.value[0] == pytest.approx(20.0)
    np.testing.assert_allclose(away.gain[0], 0.0)


def test_turning_wall_head_on_turns_right():
    fr = B.frame(level_state(speed=15.0, chi=0.0))
    rows = B.turning_wall(np.array([60.0]), np.array([[-1.0, 0.0, 0.0]]), np.zeros((1, 3)), fr, np.array([4.5]))
    # exact head-on: the gain asks for chi' < 0 (a right turn)
    assert rows.gain[0, 1] < 0.0


# ------------------------------------------------------------------------------------------
# Lie derivatives against eq. 1 (finite differences along the model's own derivatives)
@pytest.fixture(scope="module")
def random_pair():
    veh = FixedWing()
    rng = np.random.default_rng(7)
    n = 300
    st = np.zeros((n, 6))
    st[:, :3] = rng.uniform(-20, 20, (n, 3)) + [0, 0, 60]
    st[:, V] = rng.uniform(10, 25, n)
    st[:, GAMMA] = rng.uniform(-0.15, 0.15, n)
    st[:, CHI] = rng.uniform(-3, 3, n)
    lo, hi = veh.rate_bounds(st)
    u = lo + (hi - lo) * rng.uniform(0, 1, (n, 3))
    xdot = veh.derivatives(st, veh.controls_for_rates(st, u))
    st2 = st.copy()
    st2[:, :3] += rng.uniform(-15, 15, (n, 3))
    st2[:, V] = rng.uniform(10, 25, n)
    st2[:, CHI] = rng.uniform(-3, 3, n)
    st2[:, GAMMA] = rng.uniform(-0.1, 0.1, n)
    xdot2 = np.zeros_like(st2)
    xdot2[:, :3] = B.frame(st2).velocity  # the neighbour holds its velocity
    return st, u, xdot, st2, xdot2


BARRIERS = {
    "speed_min": lambda a, b: B.speed_min(B.frame(a), 10.0),
    "speed_max": lambda a, b: B.speed_max(B.frame(a), 25.0),
    "climb_rate": lambda a, b: B.climb_rate(B.frame(a), 3.0),
    "descent_rate": lambda a, b: B.descent_rate(B.frame(a), 3.0),
    "altitude_floor": lambda a, b: B.altitude_floor(a[:, 2], B.frame(a), 5.0, 7.0),
    "altitude_ceiling": lambda a, b: B.altitude_ceiling(a[:, 2], B.frame(a), 400.0, 1.2),
    "separation": lambda a, b: B.separation(b[:, :3] - a[:, :3], B.frame(b).velocity - B.frame(a).velocity,
                                            B.frame(a), 0.66, 3.9, 0.6),
    "sphere": lambda a, b: B.cone_obstacle(np.array([5.0, 3.0, 62.0]) - a[:, :3], -B.frame(a).velocity,
                                           B.frame(a), 4.0, 0.5, False),
    "cylinder": lambda a, b: B.cone_obstacle(np.array([5.0, 3.0, 0.0]) - a[:, :3], -B.frame(a).velocity,
                                             B.frame(a), 4.0, 0.5, True),
    "vertical_wall": lambda a, b: B.turning_wall((a[:, :3] - [-30.0, -30.0, 0.0]) @ np.array([0.6, 0.8, 0.0]),
                                                 np.tile([0.6, 0.8, 0.0], (len(a), 1)), np.zeros((len(a), 3)),
                                                 B.frame(a), np.full(len(a), 4.3)),
    "inclined_wall": lambda a, b: B.turning_wall((a[:, :3] - [-30.0, -30.0, 0.0]) @ np.array([0.48, 0.64, 0.6]),
                                                 np.tile([0.48, 0.64, 0.6], (len(a), 1)), np.zeros((len(a), 3)),
                                                 B.frame(a), np.full(len(a), 4.3), horizontal=False),
}


@pytest.mark.parametrize("name", sorted(BARRIERS))
def test_lie_derivative_matches_eq1(name, random_pair):
    st, u, xdot, st2, xdot2 = random_pair
    fun = BARRIERS[name]
    rows = fun(st, st2)
    predicted = rows.drift + np.einsum("mk,mk->m", rows.gain, u)
    eps = 1e-6
    ahead = fun(st + eps * xdot, st2 + eps * xdot2).value
    behind = fun(st - eps * xdot, st2 - eps * xdot2).value
    numeric = (ahead - behind) / (2 * eps)
    scale = max(1.0, float(np.abs(numeric).max()))
    assert np.max(np.abs(predicted - numeric)) < 1e-6 * scale


# ------------------------------------------------------------------------------------------
# safe sets
def test_separation_is_symmetric_for_the_pair():
    rng = np.random.default_rng(11)
    n = 200
    a = np.zeros((n, 6))
    b = np.zeros((n, 6))
    for s in (a, b):
        s[:, :3] = rng.uniform(-30, 30, (n, 3))
        s[:, V] = rng.uniform(10, 25, n)
        s[:, CHI] = rng.uniform(-3, 3, n)
        s[:, GAMMA] = rng.uniform(-0.1, 0.1, n)
    fa, fb = B.frame(a), B.frame(b)
    ij = B.separation(b[:, :3] - a[:, :3], fb.velocity - fa.velocity, fa, 0.7, 4.0, 0.6)
    ji = B.separation(a[:, :3] - b[:, :3], fa.velocity - fb.velocity, fb, 0.7, 4.0, 0.6)
    np.testing.assert_allclose(ij.value, ji.value, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(ij.drift, ji.drift, rtol=1e-10, atol=1e-9)


def test_cone_without_offset_is_kept_by_straight_flight():
    """C3BF on its safe set: the drift is >= 0, so zero acceleration keeps dh/dt >= 0."""
    rng = np.random.default_rng(5)
    n = 20000
    d = rng.uniform(-40, 40, (n, 3))
    dd = rng.uniform(-30, 30, (n, 3))
    h, drift, _, _ = B.collision_cone(d, dd, 4.0, 0.0, -np.eye(3), soft=0.05)
    safe = h >= 0.0
    assert safe.sum() > 1000
    assert np.all(drift[safe] >= -1e-9)


def test_offset_ball_contains_the_protection_ball():
    """The right-hand-rule ball (radius R + e, centre e to the left) contains the true ball, so its
    safe set (relative velocity outside its cone) lies inside the true safe set."""
    rng = np.random.default_rng(9)
    n = 20000
    d = rng.uniform(-40, 40, (n, 3))
    dd = rng.uniform(-30, 30, (n, 3))
    shifted, *_ = B.collision_cone(d, dd, 4.0, 1.0, -np.eye(3), soft=0.0)
    true, *_ = B.collision_cone(d, dd, 4.0, 0.0, -np.eye(3), soft=0.0)
    outside = np.linalg.norm(d, axis=1) > 5.0
    assert np.all(true[outside & (shifted >= 0.0)] >= -1e-9)


def test_right_hand_rule_breaks_the_head_on_symmetry():
    """Exactly head-on, both UAVs' separation rows ask for a right turn (chi' < 0)."""
    a = level_state(x=0.0, chi=0.0)
    b = level_state(x=60.0, chi=math.pi)
    fa, fb = B.frame(a), B.frame(b)
    ij = B.separation(b[:, :3] - a[:, :3], fb.velocity - fa.velocity, fa, 0.7, 4.0, 0.6)
    ji = B.separation(a[:, :3] - b[:, :3], fa.velocity - fb.velocity, fb, 0.7, 4.0, 0.6)
    assert ij.gain[0, 1] < 0.0 and ji.gain[0, 1] < 0.0
    plain = B.separation(b[:, :3] - a[:, :3], fb.velocity - fa.velocity, fa, 0.7, 4.0, 0.0)
    assert abs(plain.gain[0, 1]) < 1e-9  # without the rule the linearisation cannot choose a side


def test_backup_turn_keeps_the_wall_barrier():
    """Flying the evasive turn (maximum rate away from the wall, constant speed) gives dh/dt >= 0."""
    veh = FixedWing()
    rng = np.random.default_rng(2)
    n = 2000
    st = np.zeros((n, 6))
    st[:, V] = rng.uniform(10, 25, n)
    st[:, CHI] = rng.uniform(-math.pi, math.pi, n)
    st[:, 2] = 50.0
    fr = B.frame(st)
    lo, hi = veh.rate_bounds(st)
    a_lat = st[:, V] * hi[:, 1]
    normal = np.tile([-1.0, 0.0, 0.0], (n, 1))
    rows = B.turning_wall(rng.uniform(0, 80, n), normal, np.zeros((n, 3)), fr, 0.9 * a_lat)
    side = np.einsum("mk,mk->m", fr.e_chi, normal)
    turn = np.where(side > 1e-3, hi[:, 1], lo[:, 1])
    u = np.stack((np.zeros(n), turn, np.zeros(n)), axis=1)
    assert np.all(rows.drift + np.einsum("mk,mk->m", rows.gain, u) >= -1e-9)


def test_pull_up_keeps_the_floor_barrier():
    veh = FixedWing()
    st = level_state(speed=15.0, gamma=-math.asin(2.5 / 15.0), h=12.0)
    fr = B.frame(st)
    lo, hi = veh.rate_bounds(st)
    a_up = 0.9 * 15.0 * hi[0, 2] * math.cos(st[0, GAMMA])
    rows = B.altitude_floor(st[:, 2], fr, 5.0, a_up)
    u = np.array([[0.0, 0.0, hi[0, 2]]])
    assert rows.drift[0] + rows.gain[0] @ u[0] >= 0.0
    # and flying level on (no pull-up) does not: the descent must be arrested
    assert rows.drift[0] < 0.0
