"""CBFSafetyFilter on hand-made swarm views: reports, feasibility, bad numbers, rules, obstacles."""

import dataclasses
import math

import numpy as np
import pytest

from fieldctl.neighbours import NeighbourGraph
from fieldctl.obstacles import obstacle_distances
from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import FilterStepReport, SwarmView, make_vehicle, simulate
from fieldctl.vehicle import CHI, GAMMA, H, V
from comparisons.methods import build_method
from safety_filter import CBFSafetyFilter, FilterConfig, FilterInputError
from safety_filter import barriers as B


def scenario(positions, headings_deg, speeds=15.0, obstacles=(), t_max=30.0, methods=None, destinations=None):
    pos = np.asarray(positions, float)
    n = len(pos)
    speeds = np.broadcast_to(np.asarray(speeds, float), (n,))
    if destinations is None:
        hd = np.radians(headings_deg)
        destinations = pos + 2000.0 * np.stack((np.cos(hd), np.sin(hd), np.zeros(n)), axis=1)
    uavs = [dict(position=list(map(float, p)), speed=float(s), heading_deg=float(h), destination=list(map(float, d)))
            for p, s, h, d in zip(pos, speeds, headings_deg, destinations)]
    doc = dict(name="unit", uavs=uavs, obstacles=list(obstacles), simulation=dict(dt=0.05, t_max=t_max),
               jitter=dict(position_std=0.0, heading_std_deg=0.0), methods=methods or {},
               field=dict(preset="gas", sensing_range=80.0))
    return scenario_from_dict(doc)


def view_of(sc, state, t=0.0, active=None):
    n = len(state)
    active = np.ones(n, bool) if active is None else active
    dest, rad = sc.destinations()
    graph = NeighbourGraph.build(np.nan_to_num(state[:, :3], nan=1e9), sc.field_params.sensing_range,
                                 active).with_messages(state)
    return SwarmView(t=t, dt=sc.simulation.dt, state=state, neighbours=graph, obstacles=sc.obstacles,
                     destinations=dest, destination_radius=rad, arrived=np.zeros(n, bool), active=active, scenario=sc)


def initial_state(sc):
    veh = make_vehicle(sc)
    pos, speed, heading = sc.initial_conditions(0)
    return veh, veh.initial_state(pos, speed, heading)


def setup_filter(sc, **options):
    veh, st = initial_state(sc)
    f = CBFSafetyFilter(FilterConfig(**options))
    f.reset(sc, veh)
    return f, veh, st


def los_pairs(log):
    sc = log.scenario
    p = log.states[:, :, :3]
    i, j = np.triu_indices(p.shape[1], 1)
    dh = np.linalg.norm(p[:, i, :2] - p[:, j, :2], axis=2)
    dv = np.abs(p[:, i, 2] - p[:, j, 2])
    return int(((dh < sc.protection_radius) & (dv < sc.protection_height)).any(axis=0).sum())


# ------------------------------------------------------------------------------------------
def test_report_fields_for_every_uav():
    sc = scenario([[0, 0, 100], [70, 2, 100], [300, 300, 100]], [0, 180, 90])
    f, veh, st = setup_filter(sc)
    u_ref = np.zeros((3, 3))
    u, rep = f.filter(view_of(sc, st), u_ref)
    assert isinstance(rep, FilterStepReport)
    for key in ("intervened", "infeasible", "fallback", "slack", "solve_time_s"):
        assert getattr(rep, key).shape == (3,)
    assert rep.intervened.dtype == bool and rep.fallback.dtype == bool
    assert len(rep.status) == len(rep.active_barriers) == len(rep.violated_barriers) == 3
    assert np.all(rep.solve_time_s > 0.0)  # each UAV's own QP was solved and timed
    assert np.all(rep.slack >= 0.0)
    # the head-on pair is on a collision course: their rows are active, the lone UAV is untouched
    assert rep.intervened[0] and rep.intervened[1] and not rep.intervened[2]
    assert "separation:1" in rep.active_barriers[0] and "separation:0" in rep.active_barriers[1]
    assert "separation:1" in rep.violated_barriers[0]  # h < 0: the pair starts inside the cone
    assert rep.status[2] == "active set: solved"
    np.testing.assert_array_equal(u[2], u_ref[2])
    lo, hi = veh.rate_bounds(st)
    assert np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12)


def test_a_report_read_later_keeps_its_own_step():
    """The report's texts are made when read: a report kept across steps still describes its step."""
    sc = scenario([[0, 0, 100], [70, 2, 100], [300, 300, 100]], [0, 180, 90])
    f, veh, st = setup_filter(sc)
    _, first = f.filter(view_of(sc, st), np.zeros((3, 3)))
    f.filter(view_of(sc, st, active=np.array([True, True, False])), np.zeros((3, 3)))  # UAV 2 lost
    assert first.status[2] == "active set: solved"  # not "inactive", which the later step would say
    assert "separation:1" in first.active_barriers[0] and first.active_barriers[2] == ()


def test_head_on_pair_both_turn_right():
    sc = scenario([[0, 0, 100], [70, 0, 100]], [0, 180])
    f, veh, st = setup_filter(sc)
    u, rep = f.filter(view_of(sc, st), np.zeros((2, 3)))
    assert u[0, 1] < 0.0 and u[1, 1] < 0.0  # chi' < 0: right turns for both


def test_symmetric_head_on_resolves_port_to_port_without_deadlock():
    """Exactly head-on, same speed and altitude, no jitter: both turn right and pass each other."""
    sc = scenario([[0, 0, 100], [200, 0, 100]], [0, 180], t_max=30.0,
                  destinations=[[300.0, 0.0, 100.0], [-100.0, 0.0, 100.0]])
    c, f = build_method("cbf", sc)
    log = simulate(sc, c, f)
    assert los_pairs(log) == 0
    assert np.all(np.isfinite(log.arrival_time))
    p = log.states[:, :, :3]
    k = int(np.argmin(np.linalg.norm(p[:, 0, :2] - p[:, 1, :2], axis=1)))
    # at the closest approach UAV 0 (flying east) is south of UAV 1 (flying west): each kept the
    # other on its left, the result of two right turns
    assert p[k, 0, 1] < p[k, 1, 1] - 1.0
    assert p[:, 0, 1].min() < -1.0 and p[:, 1, 1].max() > 1.0


def test_qp_is_feasible_on_the_constructions_safe_set():
    """Level flight inside the envelope, every sensed pair outside its collision cone and every
    obstacle barrier non-negative: the QP needs no slack (straight flight and the backup turn are
    admissible), for any reference inside the rate box."""
    rng = np.random.default_rng(4)
    cyl = dict(type="cylinder", center=[0.0, 0.0], radius=8.0, height=100.0)
    sc = scenario([[-100, -100, 50], [-100, 100, 50], [100, -100, 50], [100, 100, 50]], [0, 0, 0, 0], obstacles=[cyl])
    f, veh, _ = setup_filter(sc, look_ahead=None)
    checked = 0
    while checked < 150:
        st = np.zeros((4, 6))
        st[:, :2] = rng.uniform(-60, 60, (4, 2))
        st[:, H] = 50.0 + rng.uniform(-4, 4, 4)
        st[:, V] = rng.uniform(11, 24, 4)
        st[:, CHI] = rng.uniform(-math.pi, math.pi, 4)
        view = view_of(sc, st)
        fr = B.frame(st)
        src, dst = view.neighbours.src, view.neighbours.dst
        sep = B.separation(st[dst, :3] - st[src, :3], fr.velocity[dst] - fr.velocity[src], fr.take(src),
                           f.vertical_scale, f.sep_radius, f.sep_offset)
        dist, _ = obstacle_distances(sc.obstacles, st[:, :3])
        c = np.array([0.0, 0.0, 0.0])
        r = 8.0 + f.obs_margin + f.margin_obs
        cone = B.cone_obstacle(c - st[:, :3] * [1, 1, 0], -fr.velocity, fr, r, f.config.head_on_offset * r, True)
        if np.any(sep.value < 0) or np.any(cone.value < 0) or np.any(dist < 10.0):
            continue
        lo, hi = veh.rate_bounds(st)
        u_ref = lo + (hi - lo) * rng.uniform(0, 1, (4, 3))
        u, rep = f.filter(view, u_ref)
        assert not rep.infeasible.any(), rep.status
        assert np.all(rep.slack < 1e-2)
        checked += 1


def test_non_cooperative_neighbour_is_left_alone_and_gets_full_responsibility():
    sc = scenario([[0, 0, 100], [70, 0.5, 100]], [0, 180])
    f_coop, veh, st = setup_filter(sc)
    f_non, _, _ = setup_filter(sc, cooperative=(True, False))
    u_ref = np.zeros((2, 3))
    u1, rep1 = f_coop.filter(view_of(sc, st), u_ref)
    u2, rep2 = f_non.filter(view_of(sc, st), u_ref)
    np.testing.assert_array_equal(u2[1], u_ref[1])
    assert rep2.status[1] == "not filtered (non-cooperative)" and rep2.solve_time_s[1] == 0.0
    # UAV 0 takes the whole constraint: its separation row asks exactly twice as much
    col = f_coop.layout.n_env
    assert f_non.last["b"][0, col] == pytest.approx(2.0 * f_coop.last["b"][0, col])
    assert abs(u2[0, 1]) >= abs(u1[0, 1])
    # and in closed loop the pair stays separated with the intruder flying straight
    c, _ = build_method("cbf", sc)
    log = simulate(sc.with_overrides(simulation=dataclasses.replace(sc.simulation, t_max=12.0)), c, f_non)
    assert los_pairs(log) == 0
    np.testing.assert_allclose(log.states[:, 1, CHI], log.states[0, 1, CHI], atol=0.05)


# ------------------------------------------------------------------------------------------
# bad numbers
def test_nan_state_is_a_clear_error():
    sc = scenario([[0, 0, 100], [70, 0, 100]], [0, 180])
    f, veh, st = setup_filter(sc)
    st[1, V] = np.nan
    with pytest.raises(FilterInputError, match=r"UAV 1 has a non-finite state"):
        f.filter(view_of(sc, st), np.zeros((2, 3)))
    _, _, st = setup_filter(sc)
    with pytest.raises(FilterInputError, match=r"reference command of UAV 0 is non-finite"):
        f.filter(view_of(sc, st), np.array([[np.nan, 0, 0], [0, 0, 0]]))
    assert issubclass(FilterInputError, ValueError)


def test_nan_neighbour_triggers_the_fallback_not_a_nan_command():
    sc = scenario([[0, 0, 100], [40, 0, 100]], [0, 180])
    f, veh, st = setup_filter(sc, cooperative=(True, False))
    st[1, GAMMA] = np.nan  # a non-cooperative intruder broadcasting garbage
    view = view_of(sc, st)
    u, rep = f.filter(view, np.zeros((2, 3)))
    assert np.all(np.isfinite(u[0]))
    assert rep.fallback[0] and rep.status[0] == "fallback: neighbour 1 reports a non-finite state"


def test_zero_speed_flies_the_fallback_inside_the_box():
    sc = scenario([[0, 0, 100], [40, 0, 100]], [0, 180])
    f, veh, st = setup_filter(sc)
    st[0, V] = 0.0
    u, rep = f.filter(view_of(sc, st), np.zeros((2, 3)))
    assert np.all(np.isfinite(u))
    assert rep.fallback[0] and "below 1 m/s" in rep.status[0]
    probe = st.copy()
    probe[0, V] = sc.envelope.v_min  # at zero speed eq. 1's box is degenerate; the fallback uses v_min's
    lo, hi = veh.rate_bounds(probe)
    assert np.all(u[0] >= lo[0]) and np.all(u[0] <= hi[0])
    assert u[0, 0] > 0.0  # accelerating back towards the speed band
    assert np.all(np.isfinite(rep.slack)) and np.all(np.isfinite(rep.solve_time_s))


def test_neighbour_at_the_same_position_splits_the_pair():
    sc = scenario([[0, 0, 100], [60, 0, 100]], [0, 180])
    f, veh, st = setup_filter(sc)
    st[1, :3] = st[0, :3]
    u, rep = f.filter(view_of(sc, st), np.zeros((2, 3)))
    assert np.all(np.isfinite(u))
    assert rep.fallback.all() and rep.infeasible.all() and rep.intervened.all()
    assert "same position" in rep.status[0]
    lo, hi = veh.rate_bounds(st)
    # maximum-bank turns to the right, the lower-numbered UAV climbs and the other descends
    np.testing.assert_allclose(u[:, 1], lo[:, 1])
    assert u[0, 2] > 0.0 > u[1, 2]


# ------------------------------------------------------------------------------------------
# obstacles and geofence in closed loop (one UAV flying straight at each)
def fly_at(obstacle, altitude=50.0, t_max=30.0, methods=None):
    sc = scenario([[0, 0, altitude]], [0], obstacles=[obstacle], t_max=t_max, methods=methods,
                  destinations=[[400.0, 0.0, altitude]])
    c, f = build_method("cbf", sc)
    log = simulate(sc, c, f)
    dist, _ = obstacle_distances(sc.obstacles, log.states[:, 0, :3])
    return sc, log, dist[:, 0]


@pytest.mark.parametrize("obstacle", [
    dict(type="cylinder", center=[200.0, 0.0], radius=10.0, height=100.0),
    dict(type="sphere", center=[200.0, 0.0, 50.0], radius=10.0),
    dict(type="prism", vertices=[[190.0, -20.0], [210.0, -20.0], [210.0, 20.0], [190.0, 20.0]], height=100.0),
], ids=["cylinder", "sphere", "prism"])
def test_obstacles_are_kept_out(obstacle):
    sc, log, dist = fly_at(obstacle)
    assert log.error is None
    assert dist.min() > sc.protection_radius  # the protection zone stays clear of the obstacle
    assert np.isfinite(log.arrival_time[0])
    assert not log.filter_reports["fallback"].any()
    c, _ = build_method("none", sc)
    d_none = obstacle_distances(sc.obstacles, simulate(sc, c).states[:, 0, :3])[0][:, 0]
    assert d_none.min() < 0.0  # without the filter the UAV flies into it


def test_low_cylinder_is_overflown_without_a_turn():
    sc, log, dist = fly_at(dict(type="cylinder", center=[200.0, 0.0], radius=10.0, height=44.0))
    assert dist.min() > sc.protection_height
    assert np.abs(log.states[:, 0, 1]).max() < 0.5


def test_geofence_holds_a_uav_whose_goal_lies_outside():
    sc = scenario([[0, 0, 60]], [-45.0], t_max=50.0, destinations=[[2000.0, -2000.0, 60.0]],
                  methods={"cbf": {"geofence": [-300.0, 300.0, -300.0, 300.0]}})
    c, f = build_method("cbf", sc)
    seen = set()
    inner = f.filter

    def record(view, u_ref):
        u, rep = inner(view, u_ref)
        seen.update(rep.active_barriers[0])
        return u, rep

    f.filter = record
    log = simulate(sc, c, f)
    x, y = log.states[:, 0, 0], log.states[:, 0, 1]
    assert x.max() < 300.0 - sc.protection_radius
    assert np.abs(y).max() < 300.0 - sc.protection_radius
    assert "geofence:y_min" in seen
    assert x.max() > 200.0 and y.min() < -280.0  # it was held in the corner it flew at
    assert not log.filter_reports["fallback"].any()


def test_qpsolvers_backend_flies_the_same_encounter():
    sc = scenario([[0, 0, 100], [70, 1.0, 100]], [0, 180], t_max=6.0, methods={"cbf": {"solver": "daqp"}})
    c, f = build_method("cbf", sc)
    log = simulate(sc, c, f)
    assert f.config.solver == "daqp"
    assert los_pairs(log) == 0
    assert np.all(log.filter_reports["solve_time_s"] > 0)
    assert not log.filter_reports["fallback"].any()


def test_filter_is_quiet(capfd):
    sc = scenario([[0, 0, 100], [70, 1.0, 100]], [0, 180], t_max=2.0)
    c, f = build_method("cbf", sc)
    simulate(sc, c, f)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_run_log_carries_the_per_step_reports():
    sc = scenario([[0, 0, 100], [70, 1.0, 100], [0, 70, 100]], [0, 180, -90], t_max=3.0)
    c, f = build_method("cbf", sc)
    log = simulate(sc, c, f)
    rep = log.filter_reports
    for key in ("intervened", "infeasible", "fallback", "slack", "solve_time_s"):
        assert rep[key].shape == (log.steps, 3)
    assert rep["intervened"].any()
    # the recorded solve time is each UAV's own QP, a few tens of microseconds, not the step
    per_uav = rep["solve_time_s"]
    assert np.all(per_uav > 0) and np.median(per_uav) < 2e-3
    assert np.all(per_uav.sum(axis=1) <= log.filter_time_s + 1e-9)
