"""Every decentralized method reads its neighbours only as heard, and what it heard matters.

* locality: with the edges' heard table held fixed, changing the rows ``view.state[j]`` of the
  other UAVs leaves UAV i's command unchanged, so a method cannot read another UAV's own state;
* latency: a stale broadcast (the same own states, the neighbours heard as they were 1 s ago)
  changes the command, and a run with latency flies another trajectory.
"""

import dataclasses

import numpy as np
import pytest

from comparisons.methods import build_method, get_method
from fieldctl.neighbours import NeighbourGraph
from fieldctl.scenario import load_scenario
from fieldctl.simulator import SwarmView, simulate
from fieldctl.vehicle import velocity_vectors

METHODS = ("field", "mvp", "orca", "tcas")


def view_of(sc, state, graph, t=0.0):
    dest, rad = sc.destinations()
    n = len(state)
    return SwarmView(t=t, dt=sc.simulation.dt, state=state, neighbours=graph, obstacles=sc.obstacles,
                     destinations=dest, destination_radius=rad, arrived=np.zeros(n, bool),
                     active=np.ones(n, bool), scenario=sc)


def command(method, sc, view):
    ctrl, _ = build_method(method, sc, 0)
    ctrl.reset(sc, np.random.default_rng(0))
    return np.asarray(ctrl.command(view), float)


def converging(sc, radius=22.0):
    """The circle's UAVs close to the centre, converging: every one is in conflict with several."""
    n = sc.count
    ang = 2.0 * np.pi * np.arange(n) / n
    rng = np.random.default_rng(3)
    pos = np.column_stack((radius * np.cos(ang), radius * np.sin(ang), 100.0 + rng.uniform(-1.0, 1.0, n)))
    chi = np.angle(np.exp(1j * (ang + np.pi + rng.uniform(-0.2, 0.2, n))))
    gamma = rng.uniform(-0.05, 0.05, n)
    return np.column_stack((pos, np.full(n, 16.0), gamma, chi))


def test_the_methods_are_decentralized():
    for m in METHODS:
        assert not get_method(m).centralized


@pytest.mark.parametrize("method", METHODS)
def test_a_command_does_not_read_the_other_uavs_own_states(method):
    sc = load_scenario("circle-8")
    state = converging(sc)
    graph = NeighbourGraph.from_states(state, sc.field_params.sensing_range)
    assert np.all(np.bincount(graph.src, minlength=sc.count) == sc.count - 1)
    ref = command(method, sc, view_of(sc, state, graph))
    rng = np.random.default_rng(11)
    for i in range(sc.count):
        other = state.copy()
        j = np.arange(sc.count) != i
        other[j, :3] += rng.normal(0.0, 15.0, (sc.count - 1, 3))
        other[j, 3] = rng.uniform(11.0, 24.0, sc.count - 1)
        other[j, 5] = rng.uniform(-np.pi, np.pi, sc.count - 1)
        cmd = command(method, sc, view_of(sc, other, graph))
        np.testing.assert_array_equal(cmd[i], ref[i], err_msg=f"{method}: UAV {i}'s command read another UAV's state")
    # and the heard table does reach the command (the test is not vacuous)
    moved = dataclasses.replace(graph, heard=graph.heard + [5.0, -5.0, 1.0, 0.0, 0.0, 0.0])
    assert not np.array_equal(command(method, sc, view_of(sc, state, moved)), ref)


def headon_pair():
    # own UAV 0 level at 100 m; UAV 1 60 m ahead, 1 m to the side, head-on, climbing at 1 m/s
    climb = np.arcsin(1.0 / 16.0)
    return np.array([[-30.0, 0.0, 100.0, 16.0, 0.0, 0.0], [30.0, 1.0, 100.5, 16.0, climb, np.pi]])


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", ["circle", "headon"])
def test_a_stale_broadcast_changes_the_command(method, case):
    sc = load_scenario("circle-8")
    if case == "circle":
        state = converging(sc)
    else:
        state = headon_pair()
        sc = dataclasses.replace(sc, uavs=sc.uavs[:2])
    age = 1.0
    old = state.copy()
    old[:, :3] -= velocity_vectors(state) * age  # where each one was (and what it sent) 1 s ago
    fresh = NeighbourGraph.from_states(state, sc.field_params.sensing_range)
    stale = NeighbourGraph.build(state[:, :3], sc.field_params.sensing_range).with_messages(old, age)
    a = command(method, sc, view_of(sc, state, fresh))
    b = command(method, sc, view_of(sc, state, stale))
    assert np.max(np.abs(a - b)) > 1e-3, f"{method}: latency does not reach the command"


@pytest.mark.parametrize("method", METHODS)
def test_a_run_with_latency_flies_another_trajectory(method):
    def run(name):
        sc = load_scenario(name)
        sc = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, t_max=12.0))
        return simulate(sc, build_method(method, sc, 0)[0], seed=0).states

    a, b = run("circle-8"), run("circle-8+latency1")
    k = min(len(a), len(b))
    assert np.max(np.abs(a[:k, :, :3] - b[:k, :, :3])) > 0.1
