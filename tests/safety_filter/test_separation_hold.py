"""``separation_hold``: with ``"conflicts"`` the cone rows hold only pairs whose straight relative
path enters the keep-out; formation neighbours flying beside each other are left to the command."""

import numpy as np
import pytest

from comparisons.methods import build_method
from fieldctl.scenario import ScenarioError, load_scenario
from fieldctl.simulator import simulate
from safety_filter import CBFSafetyFilter, FilterConfig
from fieldctl.neighbours import NeighbourGraph
from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import SwarmView, make_vehicle


def scenario(positions, headings_deg, speed=15.0):
    pos = np.asarray(positions, float)
    hd = np.radians(headings_deg)
    dest = pos + 2000.0 * np.stack((np.cos(hd), np.sin(hd), np.zeros(len(pos))), axis=1)
    uavs = [dict(position=list(p), speed=speed, heading_deg=float(h), destination=list(d))
            for p, h, d in zip(pos.tolist(), headings_deg, dest.tolist())]
    return scenario_from_dict(dict(name="hold", uavs=uavs, simulation=dict(dt=0.05, t_max=20.0),
                                   jitter=dict(position_std=0.0, heading_std_deg=0.0)))


def states(sc):
    veh = make_vehicle(sc)
    return veh, veh.initial_state(*sc.initial_conditions(0))


def fresh(sc, st, src, dst):
    """The view in which ``src[k]`` hears ``dst[k]``'s current state (every link mutual)."""
    g = NeighbourGraph(np.asarray(src, np.intp), np.asarray(dst, np.intp), len(st), st[np.asarray(dst)],
                       np.zeros(len(src)), np.ones(len(src), bool))
    dest, rad = sc.destinations()
    return SwarmView(t=0.0, dt=sc.simulation.dt, state=st, neighbours=g, obstacles=sc.obstacles, destinations=dest,
                     destination_radius=rad, arrived=np.zeros(len(st), bool), active=np.ones(len(st), bool),
                     scenario=sc)


def make_filter(sc, veh, **options):
    f = CBFSafetyFilter(FilterConfig(**options))
    f.reset(sc, veh)
    return f


def side_by_side():
    """Two UAVs abreast 8 m apart, level at 15 m/s: no conflict (their relative velocity is zero)."""
    sc = scenario([(0.0, 0.0, 50.0), (0.0, 8.0, 50.0)], [0.0, 0.0])
    veh, st = states(sc)
    return sc, veh, st, fresh(sc, st, [0, 1], [1, 0])


@pytest.mark.parametrize("solver", ["active-set", "osqp"])
def test_a_pair_not_in_conflict_is_held_by_default_and_left_alone_with_conflicts(solver):
    sc, veh, st, v = side_by_side()
    towards = np.zeros((2, 3))
    towards[0, 1] = 0.3   # UAV 0 turns left, towards UAV 1 (chi' in rad/s)
    towards[1, 1] = -0.3  # UAV 1 turns right, towards UAV 0
    held = make_filter(sc, veh, solver=solver)
    _, rep = held.filter(v, towards)
    assert rep.intervened.all()  # the cone holds the pair on its boundary
    left = make_filter(sc, veh, solver=solver, separation_hold="conflicts")
    u, rep = left.filter(v, towards)
    assert not rep.intervened.any() and np.allclose(u, towards)


def test_a_pair_in_conflict_is_held_either_way():
    sc = scenario([(0.0, 0.0, 50.0), (60.0, 0.0, 50.0)], [0.0, 180.0])  # head-on, 60 m apart
    veh, st = states(sc)
    v = fresh(sc, st, [0, 1], [1, 0])
    straight = np.zeros((2, 3))
    for hold in ("all", "conflicts"):
        _, rep = make_filter(sc, veh, separation_hold=hold).filter(v, straight)
        assert rep.intervened.all(), hold


def test_fewer_interventions_on_the_papers_formation_flight_and_no_loss_of_separation():
    sc = load_scenario("paper-exp1")
    shares = {}
    for hold in ("all", "conflicts"):
        s = sc.with_overrides(methods={"cbf": {"separation_hold": hold}})
        controller, filt = build_method("field+cbf", s, 0)
        log = simulate(s, controller, filt, seed=0, method="field+cbf")
        flying = log.filter_reports["intervened"].size
        shares[hold] = log.filter_reports["intervened"].sum() / flying
        assert log.separation.los_pairs == 0 and np.isfinite(log.arrival_time).all()
    assert shares["conflicts"] < 0.5 * shares["all"], shares


def test_the_option_is_validated():
    with pytest.raises(ScenarioError, match=r"separation_hold: must be one of all, conflicts, got 'some'"):
        FilterConfig(separation_hold="some")
