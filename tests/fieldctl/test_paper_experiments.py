"""The paper's three experiments, flown by the field on the fixed-wing vehicle (Sect. 5).

What the paper reports, checked on our scenarios (coordinates are ours): every UAV reaches the
destination; after the aggregation phase no pair is closer than the 3 m protection radius; no UAV
enters an obstacle; every envelope limit holds at every logged step; the left- and right-side
rules pass the (tall) obstacles on opposite sides; in experiment 3 the swarm also changes altitude.
"""

import numpy as np
import pytest

from comparisons.metrics import compute_metrics
from fieldctl.field import FieldController
from fieldctl.obstacles import obstacle_distances
from fieldctl.scenario import load_scenario
from fieldctl.simulator import simulate

AGGREGATION_S = 20.0


def fly(name, seed=0):
    sc = load_scenario(name)
    ctrl = FieldController(sc.field_params, sc.protection_radius, sc.protection_height,
                           (sc.envelope.v_min, sc.envelope.v_max), mass=sc.airframe.mass)
    return sc, simulate(sc, ctrl, seed=seed)


def min_separation_after(log, sc, t0):
    p = log.states[log.t >= t0, :, :3]
    i, j = np.triu_indices(p.shape[1], 1)
    dh = np.abs(p[:, i, 2] - p[:, j, 2])
    dxy = np.hypot(p[:, i, 0] - p[:, j, 0], p[:, i, 1] - p[:, j, 1])
    return np.where(dh < sc.protection_height, dxy, np.inf).min()


def lateral_offsets(log, ob):
    """Each UAV's y relative to the obstacle when the swarm's mean x passes the obstacle."""
    k = np.argmin(np.abs(log.states[:, :, 0].mean(axis=1) - ob.center[0]))
    return log.states[k, :, 1] - ob.center[1]


@pytest.mark.parametrize("name", ["paper-exp1", "paper-exp2", "paper-exp3"])
@pytest.mark.parametrize("seed", [0, 1])
def test_paper_experiment(name, seed):
    sc, log = fly(name, seed)
    m = compute_metrics(log)
    assert m["arrived_fraction"] == 1.0
    assert min_separation_after(log, sc, AGGREGATION_S) >= sc.protection_radius
    assert m["min_obstacle_clearance_m"] > 0.0
    assert m["envelope_violations"] == 0
    assert m["los_pairs"] == 0


def test_left_and_right_rules_pass_on_opposite_sides():
    sc2, log2 = fly("paper-exp2")
    sc3, log3 = fly("paper-exp3")
    tall2 = [o for o in sc2.obstacles if o.height > 60]
    tall3 = [o for o in sc3.obstacles if o.height > 60]
    assert tall2 and tall3
    for ob in tall2:  # left-side rule: clockwise vortex, the swarm goes north of it (to its left)
        assert (lateral_offsets(log2, ob) > ob.radius).all()
    for ob in tall3:  # right-side rule: counter-clockwise, the swarm goes south (to its right)
        assert (lateral_offsets(log3, ob) < -ob.radius).all()


def fly_method(name, method, seed=0):
    from comparisons.methods import build_method
    sc = load_scenario(name)
    ctrl, filt = build_method(method, sc, seed)
    return sc, simulate(sc, ctrl, filt, seed=seed, method=method)


def assert_side_rule(sc, log):
    """Every UAV passes every tall obstacle on the side of the scenario's rule, as the field alone does."""
    tall = [o for o in sc.obstacles if o.height > 60]
    assert tall
    for ob in tall:
        off = lateral_offsets(log, ob)
        if sc.field_params.side_rule == "left":   # north of it, to the UAV's left
            assert (off > ob.radius).all(), (ob.center, off.round(1).tolist())
        else:                                     # right rule: south of it
            assert (off < -ob.radius).all(), (ob.center, off.round(1).tolist())


# the ten runs take about 10 s in all, so every seed is in the suite
@pytest.mark.parametrize("name", ["paper-exp2", "paper-exp3"])
@pytest.mark.parametrize("seed", range(5))
def test_field_cbf_keeps_the_side_rule(name, seed):
    sc, log = fly_method(name, "field+cbf", seed)
    assert_side_rule(sc, log)
    m = compute_metrics(log)
    assert m["arrived_fraction"] == 1.0
    assert m["min_obstacle_clearance_m"] > 0.0
    assert m["los_pairs"] == 0


def test_experiment3_changes_altitude_over_the_low_obstacle():
    sc, log = fly("paper-exp3")
    low = min(sc.obstacles, key=lambda o: o.height)
    k = np.argmin(np.abs(log.states[:, :, 0].mean(axis=1) - low.center[0]))
    start_alt = sc.uavs[0].position[2]
    assert log.states[k, :, 2].mean() > start_alt + 5.0
    assert (log.states[k, :, 2] > low.height).all()
    d, _ = obstacle_distances(sc.obstacles, log.states[k, :, :3])
    assert (d > 0).all()
