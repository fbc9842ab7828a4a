"""The filter reads neighbours only as heard; responsibility from the link; row counts; slack judged.

Hand-built :class:`NeighbourGraph` objects carry the per-edge messages (``heard``, ``age``,
``mutual``) so that what a UAV heard can differ from the true states in ``view.state``.
"""

import dataclasses
import math

import numpy as np
import pytest

from comparisons.methods import build_method
from fieldctl.neighbours import NeighbourGraph
from fieldctl.scenario import load_scenario, scenario_from_dict
from fieldctl.simulator import SwarmView, make_vehicle, simulate
from fieldctl.vehicle import CHI, V
from safety_filter import CBFSafetyFilter, FilterConfig, FilterInputError
from safety_filter.filter import SLACK_TOL


def scenario(positions, headings_deg, speeds=15.0, methods=None, t_max=20.0):
    pos = np.asarray(positions, float)
    n = len(pos)
    speeds = np.broadcast_to(np.asarray(speeds, float), (n,))
    hd = np.radians(headings_deg)
    dest = pos + 2000.0 * np.stack((np.cos(hd), np.sin(hd), np.zeros(n)), axis=1)
    uavs = [dict(position=list(map(float, p)), speed=float(s), heading_deg=float(h), destination=list(map(float, d)))
            for p, s, h, d in zip(pos, speeds, headings_deg, dest)]
    doc = dict(name="heard", uavs=uavs, simulation=dict(dt=0.05, t_max=t_max),
               jitter=dict(position_std=0.0, heading_std_deg=0.0), methods=methods or {},
               field=dict(preset="gas", sensing_range=80.0))
    return scenario_from_dict(doc)


def states(sc):
    veh = make_vehicle(sc)
    pos, speed, heading = sc.initial_conditions(0)
    return veh, veh.initial_state(pos, speed, heading)


def graph(n, src, dst, heard, age=0.0, mutual=None):
    """A hand-built graph: edges ``src -> dst`` hearing ``heard`` (E, 6), ``age`` old."""
    src, dst = np.asarray(src, np.intp), np.asarray(dst, np.intp)
    if mutual is None:
        keys = set(zip(src.tolist(), dst.tolist()))
        mutual = [(j, i) in keys for i, j in zip(src.tolist(), dst.tolist())]
    ages = np.broadcast_to(np.asarray(age, float), src.shape).copy()
    return NeighbourGraph(src, dst, n, np.asarray(heard, float).reshape(-1, 6), ages, np.asarray(mutual, bool))


def view(sc, state, g, t=0.0):
    n = len(state)
    dest, rad = sc.destinations()
    return SwarmView(t=t, dt=sc.simulation.dt, state=state, neighbours=g, obstacles=sc.obstacles, destinations=dest,
                     destination_radius=rad, arrived=np.zeros(n, bool), active=np.ones(n, bool), scenario=sc)


def fresh(sc, st, src, dst):
    return view(sc, st, graph(len(st), src, dst, st[np.asarray(dst)]))


def make_filter(sc, veh, **options):
    f = CBFSafetyFilter(FilterConfig(**options))
    f.reset(sc, veh)
    return f


def cone(d, v, radius, soft=0.05):
    """The collision-cone value and drift of ``safety_filter.barriers.collision_cone`` with no offset, by hand."""
    pp = d @ d
    eps = soft * radius
    under = max(pp - radius**2, 0.0)
    root = math.sqrt(under + eps**2)
    length = root - eps
    vn = math.sqrt(v @ v)
    h = d @ v + vn * length
    k = vn / root if under > 0 else 0.0
    drift = (v + k * d) @ v
    return h, drift


HEAD_ON = ([[0, 0, 100], [60, 0, 100]], [0, 180])


# ------------------------------------------------------------------------------------------
# heard, never true
def test_the_true_state_of_a_neighbour_is_not_read():
    """Moving UAV 1's true state while UAV 0 hears the same message changes nothing for UAV 0."""
    sc = scenario(*HEAD_ON)
    veh, st = states(sc)
    f = make_filter(sc, veh)
    heard = st[[1, 0]].copy()
    u1, _ = f.filter(view(sc, st, graph(2, [0, 1], [1, 0], heard)), np.zeros((2, 3)))
    b1 = f.last["b"][0].copy()
    moved = st.copy()
    moved[1, :3] += [-30.0, 8.0, 2.0]        # UAV 1 is really somewhere else: UAV 0 has not heard it
    moved[1, CHI] += 0.7
    f = make_filter(sc, veh)                 # a fresh filter: no warm start from the first call
    u2, _ = f.filter(view(sc, moved, graph(2, [0, 1], [1, 0], heard)), np.zeros((2, 3)))
    np.testing.assert_array_equal(f.last["b"][0], b1)
    np.testing.assert_array_equal(u2[0], u1[0])


def test_a_graph_without_messages_is_refused():
    sc = scenario(*HEAD_ON)
    veh, st = states(sc)
    f = make_filter(sc, veh)
    bare = NeighbourGraph.build(st[:, :3], 80.0)     # edges, but nothing heard on them
    with pytest.raises(FilterInputError, match="no heard messages"):
        f.filter(view(sc, st, bare), np.zeros((2, 3)))


def test_a_stale_heard_state_changes_the_rows_and_the_command():
    sc = scenario(*HEAD_ON)
    veh, st = states(sc)
    f = make_filter(sc, veh)
    col = f.layout.n_env
    u_true, _ = f.filter(fresh(sc, st, [0, 1], [1, 0]), np.zeros((2, 3)))
    value_true = f.last["value"][0, col]
    stale = st[[1, 0]].copy()
    stale[0, 1] += 6.0                        # UAV 0 heard UAV 1 six metres further north
    u_stale, _ = f.filter(view(sc, st, graph(2, [0, 1], [1, 0], stale)), np.zeros((2, 3)))
    assert f.last["value"][0, col] != pytest.approx(value_true)
    assert abs(u_stale[0, 1] - u_true[0, 1]) > 1e-3


@pytest.mark.parametrize("solver", ["osqp", "active-set"])
def test_dead_reckoning_by_age_hand_computed(solver):
    """A neighbour heard 0.4 s ago, flying north at 15 m/s: rows from (50, 16, 100) and a wider ball."""
    sc = scenario([[0, 0, 100], [50, 10, 100]], [0, 90])
    veh, st = states(sc)
    f = make_filter(sc, veh, solver=solver, head_on_offset=0.0, look_ahead=None)
    tau = 0.4
    msg = np.array([[50.0, 10.0, 100.0, 15.0, 0.0, math.pi / 2]])
    f.filter(view(sc, st, graph(2, [0], [1], msg, age=tau)), np.zeros((2, 3)))
    e = f.last["edges"]
    np.testing.assert_allclose(e["neighbour"][0], [50.0, 16.0, 100.0, 0.0, 15.0, 0.0], atol=1e-12)
    a_max = f.bounds["accel"]
    k = f.config.separation_gain
    widened = f.sep_radius + max(1.0, f.vertical_scale) * a_max * tau * (tau + 1.0 / k) / 2.0
    assert e["radius"][0] == pytest.approx(widened, rel=1e-12)
    assert widened - f.sep_radius == pytest.approx(a_max * 0.4 * 1.4 / 2.0)   # s < 1 here: no vertical stretch
    # the row: the cone of the dead-reckoned neighbour on the widened ball, one-way (w = 1)
    d = np.array([50.0, 16.0, 0.0]) - st[0, :3] * [1, 1, 0]
    v_own = st[0, V] * np.array([math.cos(st[0, CHI]), math.sin(st[0, CHI]), 0.0])
    h, drift = cone(d, np.array([0.0, 15.0, 0.0]) - v_own, widened)
    col = f.layout.n_env
    assert f.last["value"][0, col] == pytest.approx(h, rel=1e-9)
    assert f._work["b"][0, col] == pytest.approx(-1.0 * (k * h + drift), rel=1e-9)
    # the same message fresh: the true-now position it implies is ignored, the rows differ
    f.filter(view(sc, st, graph(2, [0], [1], msg, age=0.0)), np.zeros((2, 3)))
    assert f.last["edges"]["radius"][0] == pytest.approx(f.sep_radius)
    np.testing.assert_allclose(f.last["edges"]["neighbour"][0, :3], [50.0, 10.0, 100.0])


def test_latency_changes_the_flown_trajectory():
    """cbf on circle-8+latency1 no longer flies the trajectory of circle-8 (they were bit-identical)."""
    logs = []
    for name in ("circle-8", "circle-8+latency1"):
        sc = load_scenario(name)
        sc = sc.with_overrides(simulation=dataclasses.replace(sc.simulation, t_max=8.0))
        c, f = build_method("cbf", sc)
        logs.append(simulate(sc, c, f))
    a, b = logs
    k = min(len(a.t), len(b.t))
    assert not np.array_equal(a.states[:k], b.states[:k])
    assert np.abs(a.states[:k, :, :3] - b.states[:k, :, :3]).max() > 0.1


# ------------------------------------------------------------------------------------------
# responsibility from the link
def test_mutual_pair_shares_half_one_way_link_takes_all():
    """Head-on on the axis, no offset, age 0: b = -w (k h + drift) with w = 1/2 mutual, 1 one-way."""
    sc = scenario(*HEAD_ON)
    veh, st = states(sc)
    f = make_filter(sc, veh, head_on_offset=0.0, look_ahead=None)
    k = f.config.separation_gain
    col = f.layout.n_env
    d = st[1, :3] - st[0, :3]
    vrel = np.array([-st[1, V] - st[0, V], 0.0, 0.0])
    h, drift = cone(d, vrel, f.sep_radius)
    assert h < 0.0                                  # on a collision course

    _, rep = f.filter(fresh(sc, st, [0, 1], [1, 0]), np.zeros((2, 3)))
    assert f.last["value"][0, col] == pytest.approx(h, rel=1e-9)
    assert f._work["b"][0, col] == pytest.approx(-0.5 * (k * h + drift), rel=1e-9)
    assert f._work["b"][1, col] == pytest.approx(-0.5 * (k * h + drift), rel=1e-9)
    assert rep.one_way_rows.tolist() == [0, 0] and rep.rows_dropped.tolist() == [0, 0]

    _, rep = f.filter(fresh(sc, st, [0], [1]), np.zeros((2, 3)))   # UAV 1 does not hear UAV 0
    assert f._work["b"][0, col] == pytest.approx(-1.0 * (k * h + drift), rel=1e-9)
    assert not f.last["used"][1, col]
    assert rep.one_way_rows.tolist() == [1, 0]

    # a graph that says the link is not mutual (the reverse message was lost) also gives 1
    _, rep = f.filter(view(sc, st, graph(2, [0, 1], [1, 0], st[[1, 0]], mutual=[False, True])), np.zeros((2, 3)))
    assert f._work["b"][0, col] == pytest.approx(-(k * h + drift), rel=1e-9)
    assert f._work["b"][1, col] == pytest.approx(-0.5 * (k * h + drift), rel=1e-9)
    assert rep.one_way_rows.tolist() == [1, 0]


def test_row_cap_drops_are_counted_and_make_the_link_one_way():
    """UAV 1 senses 0 and 2 but keeps one row: the more urgent 2. UAV 0's row for 1 is then one-way."""
    sc = scenario([[0, 0, 100], [60, 0, 100], [72, 0, 100]], [0, 0, 180])
    veh, st = states(sc)
    f = make_filter(sc, veh, max_neighbour_rows=1, head_on_offset=0.0, look_ahead=None)
    src, dst = [0, 1, 1, 2], [1, 0, 2, 1]
    _, rep = f.filter(fresh(sc, st, src, dst), np.zeros((3, 3)))
    col = f.layout.n_env
    assert f.last["ids"][1, col] == 2 and f.last["dropped_neighbours"] == 1
    assert rep.rows_dropped.tolist() == [0, 1, 0]
    assert rep.one_way_rows.tolist() == [1, 0, 0]
    assert f.last["edges"]["row"].tolist() == [True, False, True, True]
    k = f.config.separation_gain
    for i, j, w in ((0, 1, 1.0), (1, 2, 0.5), (2, 1, 0.5)):
        d = st[j, :3] - st[i, :3]
        vj = st[j, V] * np.array([math.cos(st[j, CHI]), math.sin(st[j, CHI]), 0.0])
        vi = st[i, V] * np.array([math.cos(st[i, CHI]), math.sin(st[i, CHI]), 0.0])
        h, drift = cone(d, vj - vi, f.sep_radius)
        assert f._work["b"][i, col] == pytest.approx(-w * (k * h + drift), rel=1e-9, abs=1e-9), (i, j)


def test_row_counts_reach_the_run_metrics():
    from comparisons.metrics import compute_metrics
    # in file, each keeping its nearest of the three it senses: 0 keeps 1, 1 keeps 2, 2 and 3 keep each other
    sc = scenario([[0, 0, 100], [30, 1, 100], [55, -1, 100], [70, 0, 100]], [0, 0, 0, 0], t_max=1.0,
                  methods={"cbf": {"max_neighbour_rows": 1}})
    c, f = build_method("cbf", sc)
    log = simulate(sc, c, f)
    m = compute_metrics(log)
    dropped = int(log.filter_reports["rows_dropped"].sum())
    assert dropped > 0 and m["filter_rows_dropped"] == dropped
    assert m["filter_one_way_rows"] == int(log.filter_reports["one_way_rows"].sum()) > 0
    assert log.filter_reports["rows_dropped"].shape == (log.steps, 4)
    np.testing.assert_array_equal(log.filter_reports["one_way_rows"][0], [1, 1, 0, 0])
    np.testing.assert_array_equal(log.filter_reports["rows_dropped"][0], [2, 2, 2, 2])   # all within 80 m


# ------------------------------------------------------------------------------------------
# slack judged
def close_head_on(sc):
    veh, st = states(sc)
    st[1, :3] = st[0, :3] + [9.0, 0.3, 0.0]        # 9 m apart, closing at 40 m/s: no turn can keep the cone
    st[:, V] = 20.0
    return veh, st


@pytest.mark.parametrize("solver", ["osqp", "active-set"])
def test_a_separation_row_that_must_be_relaxed_is_a_possible_violation(solver):
    sc = scenario(*HEAD_ON)
    veh, st = close_head_on(sc)
    f = make_filter(sc, veh, solver=solver)
    _, rep = f.filter(fresh(sc, st, [0, 1], [1, 0]), np.zeros((2, 3)))
    assert rep.barrier_relaxed.all() and rep.infeasible.all()
    assert not rep.inaccurate.any()
    assert np.all(rep.slack > SLACK_TOL)
    # far apart and diverging: nothing is relaxed
    _, st2 = states(scenario([[0, 0, 100], [60, 0, 100]], [180, 0]))
    _, rep = f.filter(fresh(sc, st2, [0, 1], [1, 0]), np.zeros((2, 3)))
    assert not rep.barrier_relaxed.any() and not rep.infeasible.any()


def test_an_envelope_row_relaxed_is_infeasible_but_not_a_barrier_relaxation():
    sc = scenario([[0, 0, 100]], [0])
    veh, st = states(sc)
    st[0, V] = sc.envelope.v_max + 6.0              # far over the speed limit: the row cannot be met
    f = make_filter(sc, veh)
    _, rep = f.filter(view(sc, st, graph(1, [], [], np.zeros((0, 6)))), np.zeros((1, 3)))
    assert rep.infeasible[0] and not rep.barrier_relaxed[0] and not rep.inaccurate[0]


def test_solver_inaccuracy_is_not_infeasibility():
    """OSQP at a loose tolerance returns "solved" with slack on a feasible QP: inaccurate, not
    infeasible, since the exact re-solve needs no slack. The infeasible close encounter stays
    infeasible under the same settings."""
    sc = scenario([[0, 0, 100], [70, 2, 100]], [0, 180])
    veh, st = states(sc)
    loose = make_filter(sc, veh, solver="osqp", eps_abs=1.0, eps_rel=1.0)
    exact = make_filter(sc, veh, solver="daqp")
    u_ref = np.zeros((2, 3))
    _, rep_exact = exact.filter(fresh(sc, st, [0, 1], [1, 0]), u_ref)
    assert not rep_exact.infeasible.any() and rep_exact.intervened.all()
    _, rep = loose.filter(fresh(sc, st, [0, 1], [1, 0]), u_ref)
    assert rep.inaccurate.all(), [rep.status[i] for i in range(2)]
    assert not rep.infeasible.any() and not rep.fallback.any() and not rep.barrier_relaxed.any()
    for i in range(2):
        assert rep.slack[i] > SLACK_TOL
        assert "solver inaccuracy" in rep.status[i]
    # really infeasible: judged so whatever the solver's accuracy
    veh, st2 = close_head_on(sc)
    _, rep = loose.filter(fresh(sc, st2, [0, 1], [1, 0]), u_ref)
    assert rep.infeasible.all() and not rep.inaccurate.any() and rep.barrier_relaxed.all()


def test_a_qp_osqp_leaves_unfinished_flies_the_exact_solution():
    """At its iteration cap OSQP gives no usable answer: the exact active-set solution is flown
    (no fallback, nothing relaxed), and its status says where it came from."""
    sc = scenario([[0, 0, 100], [70, 2, 100]], [0, 180])
    veh, st = states(sc)
    capped = make_filter(sc, veh, solver="osqp", max_iter=10)
    exact = make_filter(sc, veh, solver="daqp")
    u_ref = np.zeros((2, 3))
    u_exact, _ = exact.filter(fresh(sc, st, [0, 1], [1, 0]), u_ref)
    u, rep = capped.filter(fresh(sc, st, [0, 1], [1, 0]), u_ref)
    assert not rep.fallback.any() and not rep.infeasible.any() and not rep.barrier_relaxed.any()
    assert capped.rescued_total == 2
    for i in range(2):
        assert rep.status[i] == "exact active set (OSQP: maximum iterations reached)"
    np.testing.assert_allclose(u, u_exact, atol=1e-4)


def test_judged_figures_reach_the_run_metrics():
    from comparisons.metrics import compute_metrics
    sc = scenario([[0, 0, 100], [70, 2, 100]], [0, 180], t_max=2.0,
                  methods={"cbf": {"solver": "osqp", "eps_abs": 1.0, "eps_rel": 1.0}})
    c, f = build_method("cbf", sc)
    log = simulate(sc, c, f)
    m = compute_metrics(log)
    r = log.filter_reports
    assert m["filter_inaccurate"] == int(r["inaccurate"].sum()) > 0
    assert m["filter_barrier_relaxed"] == int(r["barrier_relaxed"].sum())
    assert m["filter_infeasible"] == int(r["infeasible"].sum())
    assert not (r["inaccurate"] & r["infeasible"]).any()
