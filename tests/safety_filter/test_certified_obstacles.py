"""The certified keep-out of static solids (safety_filter/filter.py, "Obstacles").

:func:`safety_filter.barriers.evasive_circle`: a hand-computed value, its Lie derivative along
eq. 1, and the certificate itself: from states on the boundary the backup turn (flown in
continuous time, by the vehicle model, through the rate box) keeps the footprint clear for a whole
revolution; from sampled states inside the safe set the filter's QP holds every obstacle row with
zero slack. In closed loop: the swarm flies a corridor between two prism buildings without
entering either, with a manned aircraft crossing.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from comparisons.methods import build_method
from comparisons.metrics import compute_metrics
from fieldctl.obstacles import Cylinder, Prism, obstacle_distances
from fieldctl.scenario import load_scenario, scenario_from_dict
from fieldctl.simulator import make_vehicle, simulate
from fieldctl.vehicle import CHI, GAMMA, V
from safety_filter import CBFSafetyFilter
from safety_filter import barriers as bar
from safety_filter.obstacle_rows import BACKUPS

from .test_filter_unit import view_of

A_TURN = 4.5
DISC = Cylinder(center=(100.0, 0.0), radius=10.0, height=100.0)
BOX = Prism(vertices=((60.0, -20.0), (90.0, -20.0), (90.0, 25.0), (60.0, 25.0)), height=100.0)


def footprint_of(solid, t=0.0):
    def footprint(points):
        return solid.signed_distance(np.column_stack((points, np.full(len(points), 50.0))), t)
    return footprint


def reach_of(state, solid):
    return np.hypot(*(state[:, :2] - solid.center_at(0.0)).T) + 2.0 * solid.radius + 200.0


def circle_rows(state, solid, side, margin=2.0, velocity=(0.0, 0.0)):
    fr = bar.frame(state)
    side = np.broadcast_to(np.asarray(side, float), (len(state),))
    w = np.tile(np.asarray(velocity, float), (len(state), 1))
    return bar.evasive_circle(state[:, :3], fr, footprint_of(solid), w, reach_of(state, solid), A_TURN, side, margin)


def test_hand_value_heading_east():
    # at the origin heading east at 15 m/s: rho = 15^2 / 4.5 = 50 m; the left circle's centre is
    # (0, 50), |(0, 50) - (100, 0)| - 10 = 111.803 - 10, so h = 101.803 - 50 - 2; the right one
    # mirrors it. The gradient g = (c - o) / |c - o| = (-100, +-50) / 111.803: flying east closes
    # at v_h (g . e_h) = -15 * 100 / 111.803; chi' gain -s rho (g . e_h); V' gain
    # (s g . e_chi - 1) 2 v_h / a with s g . e_chi = 50 / 111.803 for either turn.
    state = np.array([[0.0, 0.0, 50.0, 15.0, 0.0, 0.0]])
    dist = math.hypot(100.0, 50.0)
    g_e = -100.0 / dist
    for side in (1.0, -1.0):
        rows = circle_rows(state, DISC, side)
        assert rows.value[0] == pytest.approx(dist - 10.0 - 50.0 - 2.0)
        assert rows.drift[0] == pytest.approx(15.0 * g_e)
        assert rows.gain[0, 1] == pytest.approx(-side * 50.0 * g_e)
        assert rows.gain[0, 0] == pytest.approx((50.0 / dist - 1.0) * 2.0 * 15.0 / A_TURN)
        assert rows.gain[0, 2] == pytest.approx(0.0)


def states(m=60, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack((rng.uniform(-60, 40, (m, 1)), rng.uniform(-60, 60, (m, 1)), np.full(m, 50.0),
                            rng.uniform(10, 25, m), rng.uniform(-0.2, 0.2, m), rng.uniform(-3, 3, m)))


@pytest.mark.parametrize("solid", [DISC, BOX], ids=["cylinder", "prism"])
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_lie_derivative_matches_finite_differences(solid, side):
    st_ = states()
    u = np.random.default_rng(1).normal(0, 0.3, (len(st_), 3))
    rows = circle_rows(st_, solid, side)
    fr = bar.frame(st_)
    sd = np.zeros_like(st_)
    sd[:, :3] = fr.velocity
    sd[:, V], sd[:, CHI], sd[:, GAMMA] = u[:, 0], u[:, 1], u[:, 2]
    eps = 1e-6
    num = (circle_rows(st_ + eps * sd, solid, side).value - circle_rows(st_ - eps * sd, solid, side).value) / (2 * eps)
    # away from the prism's corners' normal switch, where d is not differentiable
    np.testing.assert_allclose(rows.drift + np.einsum("mk,mk->m", rows.gain, u), num, rtol=1e-5, atol=1e-5)


def test_backup_turn_holds_the_barrier():
    # the backup: chi' = s a / v_h at V' = gamma' = 0 gives dh/dt = 0, for any state and side
    st_ = states()
    fr = bar.frame(st_)
    for solid in (DISC, BOX):
        for side in (1.0, -1.0):
            rows = circle_rows(st_, solid, side)
            u = np.column_stack((np.zeros(len(st_)), side * A_TURN / (fr.speed * fr.cos_gamma), np.zeros(len(st_))))
            np.testing.assert_allclose(rows.drift + np.einsum("mk,mk->m", rows.gain, u), 0.0, atol=1e-9)


def straight_rows(state, solid, margin=2.0, velocity=(0.0, 0.0)):
    fr = bar.frame(state)
    w = np.tile(np.asarray(velocity, float), (len(state), 1))
    return bar.straight_clearance(state[:, :3], fr, footprint_of(solid), w, reach_of(state, solid), margin)


def test_straight_clearance_hand_values():
    # heading east at 15 m/s past the disc (centre (100, 0), radius 10): from (0, -25) the ray's
    # closest approach is 25 m abeam, so h = 25 - 10 - 2, found at t* = 100 m; turning left
    # (towards the disc) closes it: dh/dchi = t* (g . e_chi) = 100 * (-1)
    state = np.array([[0.0, -25.0, 50.0, 15.0, 0.0, 0.0]])
    rows = straight_rows(state, DISC)
    assert rows.value[0] == pytest.approx(13.0, abs=1e-6)
    assert rows.drift[0] == pytest.approx(0.0, abs=1e-4)
    assert rows.gain[0, 1] == pytest.approx(-100.0, rel=1e-5)
    np.testing.assert_allclose(rows.gain[0, [0, 2]], 0.0)
    # flying away from it: the minimum is at the start, |p - c| - R - margin, and it opens
    away = np.array([[0.0, -25.0, 50.0, 15.0, 0.0, math.pi]])
    rows = straight_rows(away, DISC)
    assert rows.value[0] == pytest.approx(math.hypot(100.0, 25.0) - 12.0)
    assert rows.drift[0] == pytest.approx(15.0 * 100.0 / math.hypot(100.0, 25.0))
    assert rows.gain[0, 1] == pytest.approx(0.0)
    # straight at the prism's face x = 60 from (0, 0): the ray crosses it, h = -(the depth reached)
    at_box = np.array([[0.0, 0.0, 50.0, 15.0, 0.0, 0.0]])
    assert straight_rows(at_box, BOX).value[0] < -10.0


@pytest.mark.parametrize("solid", [DISC, BOX], ids=["cylinder", "prism"])
def test_straight_clearance_lie_derivative(solid):
    # rays that miss the solid (a unique interior minimum or the start): the envelope theorem
    st_ = states(seed=3)
    st_ = st_[straight_rows(st_, solid).value > 1.0]
    u = np.random.default_rng(2).normal(0, 0.3, (len(st_), 3))
    rows = straight_rows(st_, solid)
    fr = bar.frame(st_)
    sd = np.zeros_like(st_)
    sd[:, :3] = fr.velocity
    sd[:, V], sd[:, CHI], sd[:, GAMMA] = u[:, 0], u[:, 1], u[:, 2]
    eps = 1e-5
    num = (straight_rows(st_ + eps * sd, solid).value - straight_rows(st_ - eps * sd, solid).value) / (2 * eps)
    np.testing.assert_allclose(rows.drift + np.einsum("mk,mk->m", rows.gain, u), num, rtol=1e-3, atol=1e-3)


# ------------------------------------------------------------------------------------------
# the certificate through the filter and the vehicle model
SCENARIO = {
    "name": "certificate", "vehicle": "fixed-wing",
    "simulation": {"dt": 0.1, "t_max": 60.0},
    "separation": {"protection_radius": 3.0, "protection_height": 3.0},
    "airframe": {"mass": 1.0}, "envelope": {"v_min": 10.0, "v_max": 25.0, "bank_max_deg": 30.0},
    "destination": {"center": [900.0, 0.0, 50.0], "radius": 30.0},
    "obstacles": [{"type": "cylinder", "center": [100.0, 0.0], "radius": 10.0, "height": 100.0},
                  {"type": "prism", "vertices": [[150.0, 30.0], [190.0, 30.0], [190.0, 70.0], [150.0, 70.0]],
                   "height": 100.0}],
    "uavs": [{"position": [0.0, 0.0, 50.0], "speed": 12.0, "heading_deg": 0.0}],
}


def one_uav_filter():
    sc = scenario_from_dict(SCENARIO, "certificate")
    f = CBFSafetyFilter()
    veh = make_vehicle(sc)
    f.reset(sc, veh)
    return sc, f, veh


def certified_value(f, state):
    """max over the backups of the smallest piece value over the static solids (the safe set's h)."""
    fr = bar.frame(state)
    best = -np.inf
    for code in BACKUPS:
        worst = np.inf
        for ob in f.obstacles:
            rows = f.obstacle_rows.piece_rows(ob, np.arange(len(state)), state, fr, 0.0, code)
            worst = min(worst, float(rows.value[0]))
        best = max(best, worst)
    return best


@settings(max_examples=60, deadline=None, derandomize=True)
@given(x=st.floats(0.0, 200.0), y=st.floats(-60.0, 100.0), speed=st.floats(10.5, 24.5),
       chi=st.floats(-math.pi, math.pi), turn=st.floats(-1.0, 1.0))
def test_inside_the_safe_set_the_qp_needs_no_obstacle_slack(x, y, speed, chi, turn):
    sc, f, veh = one_uav_filter()
    state = np.array([[x, y, 50.0, speed, 0.0, chi]])
    if not certified_value(f, state) >= 0.0:
        return
    # a reference that turns hard, towards the solids or away
    u_ref = np.array([[0.0, turn, 0.0]])
    _, rep = f.filter(view_of(sc, state), u_ref)
    obstacle = list(f.barrier_families).index("obstacle")
    assert not rep.relaxed_family[0, obstacle], rep.status[0]
    assert not rep.fallback[0]


@settings(max_examples=25, deadline=None, derandomize=True)
@given(bearing=st.floats(-math.pi, math.pi), speed=st.floats(10.5, 24.5), side=st.sampled_from([1.0, -1.0]))
def test_on_the_boundary_the_backup_clears_the_solid_in_continuous_time(bearing, speed, side):
    # a state with h = 0 for one turn of one solid (the cylinder), found along a ray towards it;
    # the backup flown by the vehicle model at 100 sub-steps per second for a whole revolution
    sc, f, veh = one_uav_filter()
    disc = f.obstacles[0]
    chi = bearing + math.pi + 0.3 * side     # heading roughly at the disc, offset to one side
    lo_r, hi_r = 12.0, 400.0
    for _ in range(60):                      # bisection on the distance for h = 0
        mid = 0.5 * (lo_r + hi_r)
        p = np.array(disc.center) + mid * np.array([math.cos(bearing), math.sin(bearing)])
        state = np.array([[p[0], p[1], 50.0, speed, 0.0, chi]])
        fr = bar.frame(state)
        h = f.obstacle_rows.piece_rows(disc, np.arange(1), state, fr, 0.0, side).value[0]
        lo_r, hi_r = (mid, hi_r) if h < 0 else (lo_r, mid)
    p = np.array(disc.center) + hi_r * np.array([math.cos(bearing), math.sin(bearing)])
    x = np.array([p[0], p[1], 50.0, speed, 0.0, chi])
    rho = speed**2 / f.turn_accel
    dt = 0.01
    clearance = np.inf
    for _ in range(int(2 * math.pi * rho / speed / dt) + 1):
        u = np.array([[0.0, side * f.turn_accel / x[V], 0.0]])
        lo, hi = veh.rate_bounds(x[None, :])
        assert np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9)    # the backup is in the rate box
        x[:3] += dt * x[V] * np.array([math.cos(x[CHI]), math.sin(x[CHI]), 0.0])
        x[CHI] += dt * u[0, 1]
        d, _ = obstacle_distances((disc,), x[None, :3])
        clearance = min(clearance, float(d[0, 0]))
    assert clearance >= f.obs_margin - 0.05


# ------------------------------------------------------------------------------------------
# closed loop: a corridor between two prism buildings
def corridor(width, manned=False):
    half = 0.5 * width
    doc = dict(SCENARIO, name="corridor", obstacles=[
        {"type": "prism", "vertices": [[200.0, half], [320.0, half], [320.0, half + 80.0], [200.0, half + 80.0]],
         "height": 120.0},
        {"type": "prism", "vertices": [[200.0, -half - 80.0], [320.0, -half - 80.0], [320.0, -half], [200.0, -half]],
         "height": 120.0}])
    doc["simulation"] = {"dt": 0.1, "t_max": 120.0}
    doc["destination"] = {"center": [650.0, 0.0, 50.0], "radius": 30.0}
    doc["uavs"] = [{"position": [float(x), float(y), 50.0], "speed": 12.0, "heading_deg": 0.0}
                   for x in (-14.0, 0.0) for y in (-14.0, 0.0, 14.0)]
    doc["field"] = {"preset": "liquid", "equilibrium_distance": 14.0}
    name = "corridor+manned" if manned else "corridor"
    sc = scenario_from_dict(doc, name)
    if manned:
        from fieldctl.scenario import apply_variant
        sc = apply_variant(sc, "manned")
    return sc


@pytest.mark.parametrize("manned", [False, True], ids=["corridor", "corridor+manned"])
def test_the_swarm_flies_a_corridor_without_entering_a_building(manned):
    sc = corridor(90.0, manned)
    controller, filt = build_method("field+cbf", sc, 0)
    log = simulate(sc, controller, filt, seed=0)
    assert log.error is None
    statics = tuple(ob for ob in sc.obstacles if ob.kind == "prism")
    d, _ = obstacle_distances(statics, log.states.reshape(-1, 6)[:, :3])
    assert d.min() > 0.0                              # no building entered
    assert log.separation.los_pairs == 0
    assert np.isfinite(log.arrival_time).all()        # every UAV through and arrived
    # the buildings' rows (the certified ones) never needed slack
    obstacle = list(filt.barrier_families).index("obstacle")
    if not manned:
        assert not log.filter_reports["relaxed_family"][:, :, obstacle].any()
        assert not log.filter_reports["certified_relaxed"].any()
        assert not log.filter_reports["outside_safe_set"].any()
        m = compute_metrics(log)
        assert m["filter_certified_relaxed"] == 0 and m["filter_outside_safe_set"] == 0


def test_a_uav_too_close_to_turn_is_reported_outside_the_safe_set():
    # 12 m short of the disc's keep-out, heading straight at it at 20 m/s (turn radius 92 m):
    # no backup clears it, and the report says so; at 300 m it is inside
    sc, f, veh = one_uav_filter()
    near = np.array([[100.0 - 10.0 - 3.0 - 12.0, 0.0, 50.0, 20.0, 0.0, 0.0]])
    _, rep = f.filter(view_of(sc, near), np.zeros((1, 3)))
    assert rep.outside_safe_set[0] and certified_value(f, near) < 0.0
    far = near.copy()
    far[0, 0] = -200.0
    _, rep = f.filter(view_of(sc, far), np.zeros((1, 3)))
    assert not rep.outside_safe_set[0] and certified_value(f, far) >= 0.0


def test_paper_exp1_manned_enters_no_obstacle():
    # the run of the issue that put a UAV 2.7 m inside the first cylinder (seed 1)
    sc = load_scenario("paper-exp1+manned")
    controller, filt = build_method("field+cbf", sc, 1)
    log = simulate(sc, controller, filt, seed=1)
    statics = tuple(ob for ob in sc.obstacles if not ob.label.startswith("manned"))
    d, _ = obstacle_distances(statics, log.states.reshape(-1, 6)[:, :3])
    assert d.min() > 0.0


@pytest.mark.parametrize("piece", ["left", "right", "straight"])
def test_moving_solid_lie_derivatives_include_its_motion(piece):
    # a weather cell drifting at 3 m/s: the rows' drift carries -g . w, checked against h along
    # the flight and the cell's motion together (t advances with the state)
    cell = Cylinder(center=(100.0, 0.0), radius=10.0, height=100.0, velocity=(0.0, 3.0))
    st_ = states(seed=5)
    u = np.random.default_rng(4).normal(0, 0.3, (len(st_), 3))
    fr = bar.frame(st_)
    w = np.tile([0.0, 3.0], (len(st_), 1))

    def rows_at(state, t):
        f = bar.frame(state)
        reach = np.hypot(*(state[:, :2] - cell.center_at(t)).T) + 220.0
        if piece == "straight":
            return bar.straight_clearance(state[:, :3], f, footprint_of(cell, t), w, reach, 2.0)
        side = np.full(len(state), 1.0 if piece == "left" else -1.0)
        return bar.evasive_circle(state[:, :3], f, footprint_of(cell, t), w, reach, A_TURN, side, 2.0)

    keep = rows_at(st_, 0.0).value > 1.0     # away from the kinks of the minimum over the path
    st_, u, w = st_[keep], u[keep], w[keep]
    fr = bar.frame(st_)
    rows = rows_at(st_, 0.0)
    sd = np.zeros_like(st_)
    sd[:, :3] = fr.velocity
    sd[:, V], sd[:, CHI], sd[:, GAMMA] = u[:, 0], u[:, 1], u[:, 2]
    eps = 1e-5
    num = (rows_at(st_ + eps * sd, eps).value - rows_at(st_ - eps * sd, -eps).value) / (2 * eps)
    np.testing.assert_allclose(rows.drift + np.einsum("mk,mk->m", rows.gain, u), num, rtol=1e-3, atol=2e-3)
