"""What a UAV hears: the edges' messages (heard state, age, mutual) and the simulator's message memory."""

import dataclasses

import numpy as np
import pytest

from fieldctl.cli import main
from fieldctl.neighbours import NeighbourGraph, edge_keys, find_keys, mutual_edges
from fieldctl.output import read_trajectory_csv
from fieldctl.scenario import ScenarioError, load_scenario, scenario_from_dict
from fieldctl.flight import _Messages
from fieldctl.simulator import simulate
from _spy import Spy


def states_of(positions):
    pos = np.asarray(positions, float)
    return np.column_stack((pos, np.full(len(pos), 15.0), np.zeros(len(pos)), np.arange(len(pos)) * 0.1))


def edges(g):
    return list(zip(g.src.tolist(), g.dst.tolist()))


# ---- the graph's per-edge messages ------------------------------------------------------------

def test_from_states_hears_each_neighbour_fresh():
    st = states_of([[0, 0, 50], [10, 0, 50], [100, 0, 50]])
    g = NeighbourGraph.from_states(st, 30.0)
    assert sorted(edges(g)) == [(0, 1), (1, 0)]
    np.testing.assert_array_equal(g.heard, st[g.dst])
    np.testing.assert_array_equal(g.age, [0.0, 0.0])
    assert g.mutual.tolist() == [True, True] and g.has_messages


def test_with_messages_takes_the_broadcast_of_the_destination_and_its_age():
    st = states_of([[0, 0, 50], [10, 0, 50], [20, 0, 50]])
    sent = st + 1.0  # what each one broadcast, a while ago
    g = NeighbourGraph.build(st[:, :3], 15.0)
    assert not g.has_messages and g.heard is None and g.age is None
    h = g.with_messages(sent, 0.5)
    np.testing.assert_array_equal(h.heard, sent[h.dst])
    np.testing.assert_array_equal(h.age, np.full(len(h.src), 0.5))
    per_edge = h.with_messages(sent, np.arange(len(h.src), dtype=float))
    np.testing.assert_array_equal(per_edge.age, np.arange(len(h.src)))
    with pytest.raises(ValueError, match="broadcast"):
        g.with_messages(sent[:2])


def test_subset_keeps_messages_aligned_and_recomputes_mutual():
    st = states_of([[0, 0, 50], [10, 0, 50], [20, 0, 50]])
    g = NeighbourGraph.from_states(st, 15.0).with_messages(st * 2.0, 0.25)
    keep = ~((g.src == 1) & (g.dst == 0))  # 1 no longer hears 0
    s = g.subset(keep)
    np.testing.assert_array_equal(s.heard, (st * 2.0)[s.dst])
    np.testing.assert_array_equal(s.age, np.full(len(s.src), 0.25))
    expect = {(a, b): (b, a) in set(edges(s)) for a, b in edges(s)}
    assert dict(zip(edges(s), s.mutual.tolist())) == expect
    assert dict(zip(edges(s), s.mutual.tolist()))[(0, 1)] is False


def test_mutual_on_a_capped_asymmetric_graph():
    # 0 is the nearest neighbour of 1 and 2, but 0's single slot goes to 1: 2 -> 0 is one-way
    pos = np.array([[0.0, 0, 0], [5, 0, 0], [-7, 0, 0], [30, 0, 0]])
    g = NeighbourGraph.build(pos, 50.0, max_neighbours=1)
    assert sorted(edges(g)) == [(0, 1), (1, 0), (2, 0), (3, 1)]
    m = dict(zip(edges(g), g.mutual.tolist()))
    assert m == {(0, 1): True, (1, 0): True, (2, 0): False, (3, 1): False}
    rng = np.random.default_rng(4)
    for _ in range(50):
        pts = rng.normal(size=(int(rng.integers(2, 60)), 3)) * 20
        g = NeighbourGraph.build(pts, 40.0, max_neighbours=int(rng.integers(1, 6)))
        both = set(edges(g))
        assert g.mutual.tolist() == [(b, a) in both for a, b in edges(g)]
        assert mutual_edges(g.src, g.dst, g.count).tolist() == g.mutual.tolist()


def test_find_keys_is_a_binary_search():
    keys = np.sort(edge_keys([0, 2, 1, 3], [1, 0, 2, 2], 4))
    found, at = find_keys(keys, edge_keys([2, 1, 3], [0, 0, 3], 4))
    assert found.tolist() == [True, False, False]
    assert keys[at[0]] == 2 * 4 + 0
    assert find_keys(np.zeros(0, np.int64), np.array([3]))[0].tolist() == [False]


# ---- the simulator's message memory -----------------------------------------------------------

def pair_graph():
    return NeighbourGraph.build(np.array([[0.0, 0, 50], [10, 0, 50]]), 30.0)


def test_a_dropped_message_is_carried_with_its_age_until_it_is_stale():
    dt = 0.1
    mem = _Messages(2, dt, lag_steps=2, stale_after_s=0.45)
    g = pair_graph()  # edges 0 -> 1 and 1 -> 0
    bc = [states_of([[0, 0, 50], [10 + k, 0, 50]]) for k in range(10)]  # what each sent at step k
    # step 0: never heard before and dropped: absent
    h = mem.hear(g, bc[0], np.array([False, False]), 0)
    assert len(h.src) == 0
    # step 1: both delivered, latency 2 steps
    h = mem.hear(g, bc[1], np.array([True, True]), 1)
    assert sorted(edges(h)) == [(0, 1), (1, 0)]
    np.testing.assert_allclose(h.age, [0.2, 0.2])
    sent_step1 = bc[1]
    # steps 2 and 3: 0 -> 1 dropped: 0 keeps what it heard at step 1, older by dt each step
    for step, age in ((2, 0.3), (3, 0.4)):
        h = mem.hear(g, bc[step], np.array([False, True]), step)
        e = edges(h).index((0, 1))
        np.testing.assert_array_equal(h.heard[e], sent_step1[1])
        assert h.age[e] == pytest.approx(age)
        assert h.age[edges(h).index((1, 0))] == pytest.approx(0.2)
        assert h.mutual.tolist() == [True, True]
    # step 4: the carried message would be 0.5 s old > 0.45 s: gone; the reverse edge is one-way
    h = mem.hear(g, bc[4], np.array([False, True]), 4)
    assert edges(h) == [(1, 0)] and h.mutual.tolist() == [False]
    # step 5: a message gets through again: fresh, latency old
    h = mem.hear(g, bc[5], np.array([True, True]), 5)
    e = edges(h).index((0, 1))
    np.testing.assert_array_equal(h.heard[e], bc[5][1])
    assert h.age[e] == pytest.approx(0.2)


def test_a_link_out_of_the_graph_keeps_its_last_message_within_the_bound():
    mem = _Messages(2, 0.1, lag_steps=0, stale_after_s=0.35)
    g = pair_graph()
    empty = g.subset(np.array([False, False]))  # out of range for a step
    bc = states_of([[0, 0, 50], [10, 0, 50]])
    mem.hear(g, bc, np.array([True, True]), 0)
    assert len(mem.hear(empty, bc + 1, np.zeros(0, bool), 1).src) == 0
    h = mem.hear(g, bc + 2, np.array([False, False]), 2)  # back in range, dropped: carried from step 0
    np.testing.assert_array_equal(h.heard, bc[h.dst])
    np.testing.assert_allclose(h.age, [0.2, 0.2])
    assert len(mem.keys) == 2  # O(links): one entry per link


def faulty(name="circle-8", t_max=8.0, **faults):
    sc = load_scenario(name)
    return dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, t_max=t_max),
                               faults=dataclasses.replace(sc.faults, **faults))


def test_every_heard_state_is_the_broadcast_of_its_age_and_never_stale():
    sc = faulty(drop_probability=0.6, latency_s=0.2, stale_after_s=0.5)
    spy = Spy()
    log = simulate(sc, spy)
    dt = sc.simulation.dt
    carried = 0
    for k, v in enumerate(spy.views):
        g = v.neighbours
        assert np.all(g.age <= 0.5 + 1e-9) and np.all(g.age >= 0.2 - 1e-9)
        back = np.rint(g.age / dt).astype(int)
        sent = np.maximum(k - back, 0)  # before the run began, every UAV broadcast its initial state
        np.testing.assert_array_equal(g.heard, log.states[sent, g.dst])
        both = set(edges(g))
        assert g.mutual.tolist() == [(b, a) in both for a, b in edges(g)]
        carried += int(np.count_nonzero(g.age > 0.2 + 1e-9))
    assert carried > 0
    # the same faults, the same seed: the same messages
    again = Spy()
    simulate(sc, again)
    for a, b in zip(spy.views, again.views):
        np.testing.assert_array_equal(a.neighbours.heard, b.neighbours.heard)
        np.testing.assert_array_equal(a.neighbours.age, b.neighbours.age)


def test_without_faults_every_link_in_range_is_heard_fresh():
    sc = faulty()
    spy = Spy()
    log = simulate(sc, spy)
    for k, v in enumerate(spy.views):
        g = v.neighbours
        ref = NeighbourGraph.build(log.states[k, :, :3], sc.field_params.sensing_range)
        assert edges(g) == edges(ref)
        np.testing.assert_array_equal(g.heard, log.states[k, g.dst])
        assert np.all(g.age == 0.0) and np.all(g.mutual)
        assert v.global_state is None


def test_a_centralized_controller_gets_the_global_picture():
    class Central(Spy):
        centralized = True

    sc = faulty(latency_s=0.5, drop_probability=0.5)
    spy = Central()
    log = simulate(sc, spy)
    np.testing.assert_array_equal(spy.views[10].global_state, log.states[10])


def test_staleness_bound_is_validated():
    doc = {"name": "x", "uavs": [{"position": [0, 0, 50], "speed": 12, "heading_deg": 0,
                                  "destination": [500, 0, 50]}]}
    assert scenario_from_dict(doc).faults.stale_after_s == 1.0
    assert scenario_from_dict(dict(doc, faults={"stale_after_s": 0.3})).faults.stale_after_s == 0.3
    assert scenario_from_dict(doc).faults.any is False
    with pytest.raises(ScenarioError, match=r"faults\.stale_after_s: must be >= 0"):
        scenario_from_dict(dict(doc, faults={"stale_after_s": -1.0}))
    with pytest.raises(ScenarioError, match=r"faults\.stale_after_s: must be a number"):
        scenario_from_dict(dict(doc, faults={"stale_after_s": "1 s"}))


def test_cli_run_with_latency_flies_another_trajectory(tmp_path, capsys):
    assert main(["run", "circle-8", "--method", "field", "--out", str(tmp_path / "a"), "--format", "csv"]) == 0
    assert main(["run", "circle-8+latency1", "--method", "field", "--out", str(tmp_path / "b"), "--format", "csv"]) == 0
    capsys.readouterr()
    a = read_trajectory_csv(tmp_path / "a" / "trajectory.csv")
    b = read_trajectory_csv(tmp_path / "b" / "trajectory.csv")
    n = min(len(a["x"]), len(b["x"]))
    assert not np.array_equal(a["x"][:n], b["x"][:n])
    assert np.max(np.abs(a["y"][:n] - b["y"][:n])) > 0.1
