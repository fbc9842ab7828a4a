"""The filter on the built-in scenarios: circle-16 and circle-32 (the super-conflict) and the paper's experiments.

Fixed-wing limits of the circle generator: V in [10, 25] m/s, bank <= 30 deg, r_pr = h_pr = 3 m.
"""

import dataclasses

import numpy as np
import pytest

from comparisons.methods import build_method
from fieldctl.obstacles import obstacle_distances
from fieldctl.scenario import load_scenario
from fieldctl.simulator import simulate
from fieldctl.vehicle import GAMMA, H, V


def los_pairs(log):
    """Unique pairs that were ever inside the protection zone (horizontal < r_pr while vertical < h_pr)."""
    sc = log.scenario
    p = log.states[:, :, :3]
    i, j = np.triu_indices(p.shape[1], 1)
    dh = np.linalg.norm(p[:, i, :2] - p[:, j, :2], axis=2)
    dv = np.abs(p[:, i, 2] - p[:, j, 2])
    inside = (dh < sc.protection_radius) & (dv < sc.protection_height)
    return int(inside.any(axis=0).sum()), float(np.where(dv < sc.protection_height, dh, np.inf).min())


def envelope_excess(log):
    """Worst excess beyond each state limit of the envelope (<= 0: inside) and the controls' limits."""
    env = log.scenario.envelope
    s = log.states
    vs = s[:, :, V] * np.sin(s[:, :, GAMMA])
    c = log.controls[1:]
    return {"V": max(env.v_min - s[:, :, V].min(), s[:, :, V].max() - env.v_max),
            "climb": vs.max() - env.climb_rate_max, "descent": -vs.min() - env.descent_rate_max,
            "h": max(env.h_min - s[:, :, H].min(), s[:, :, H].max() - env.h_max),
            "phi": np.abs(c[:, :, 0]).max() - env.bank_max,
            "n": max(env.n_min - c[:, :, 1].min(), c[:, :, 1].max() - env.n_max),
            "T": max(-c[:, :, 2].min(), c[:, :, 2].max() - env.thrust_max)}


def check_safe_run(log):
    assert log.error is None
    pairs, dmin = los_pairs(log)
    assert pairs == 0, f"{pairs} pairs lost separation (min horizontal {dmin:.2f} m)"
    assert np.all(np.isfinite(log.arrival_time)), "a UAV did not arrive (deadlock or time-out)"
    worst = envelope_excess(log)
    assert all(v <= 1e-9 for v in worst.values()), worst
    rep = log.filter_reports
    assert rep["solve_time_s"].shape == (log.steps, log.count)
    assert np.all(rep["solve_time_s"] > 0.0)
    return dmin


@pytest.mark.parametrize("method", ["cbf", "field+cbf"])
def test_circle_16_is_resolved(method):
    sc = load_scenario("circle-16")
    controller, filt = build_method(method, sc)
    log = simulate(sc, controller, filt, seed=0, method=method)
    dmin = check_safe_run(log)
    assert dmin > sc.protection_radius
    # the run ends because everyone arrived, well before the time limit: no deadlock
    assert log.steps * sc.simulation.dt < 0.6 * sc.simulation.t_max


def test_circle_16_without_resolution_loses_separation():
    sc = load_scenario("circle-16")
    controller, filt = build_method("none", sc)
    assert filt is None
    pairs, dmin = los_pairs(simulate(sc, controller, None, seed=0, method="none"))
    assert pairs > 50 and dmin < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("method", ["cbf", "field+cbf", "none"])
def test_circle_32(method):
    sc = load_scenario("circle-32")
    controller, filt = build_method(method, sc)
    log = simulate(sc, controller, filt, seed=0, method=method)
    if method == "none":
        pairs, _ = los_pairs(log)
        assert pairs > 200
        return
    check_safe_run(log)
    assert log.steps * sc.simulation.dt < sc.simulation.t_max


@pytest.mark.parametrize("name", ["paper-exp1", "paper-exp2", "paper-exp3"])
def test_paper_experiments_run_with_the_filter(name):
    """The first 40 s of each experiment (past the first obstacle): no loss of
    separation, no obstacle intrusion, the envelope kept, no fallback."""
    sc = load_scenario(name)
    sc = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, t_max=40.0))
    controller, filt = build_method("field+cbf", sc)
    log = simulate(sc, controller, filt, seed=0, method="field+cbf")
    assert log.error is None
    assert los_pairs(log)[0] == 0
    dist, _ = obstacle_distances(sc.obstacles, log.states.reshape(-1, 6)[:, :3])
    assert dist.min() > 0.0
    worst = envelope_excess(log)
    assert all(v <= 1e-9 for v in worst.values()), worst
    assert not log.filter_reports["fallback"].any()
