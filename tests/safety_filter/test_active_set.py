"""The ``active-set`` solver against ``osqp``, the pass on hand-computed QPs, the solver registry, and closed loop.

Tolerances. OSQP stops at a criterion whose dual tolerance is relative to ``|q|_inf`` (3000
here: the envelope's exact slack penalty), so a "solved" acceleration is only accurate to about
``eps_rel * 3000 / 2``. The equivalence tests therefore run the OSQP filter at
``eps_abs = eps_rel = 1e-7`` (accurate to about 2e-4 m/s^2) and require the commands to agree within
``U_TOL = 1e-3`` (in m/s^2 for V', rad/s for chi' and gamma'). The active-set pass is exact, so it
must agree with another exact active-set solver (DAQP through the filter's qpsolvers path) to
``EXACT_TOL``.
"""

import dataclasses

import numpy as np
import pytest

from comparisons.methods import build_method
from fieldctl.neighbours import NeighbourGraph
from fieldctl.scenario import ScenarioError, load_scenario, scenario_from_dict
from fieldctl.simulator import SwarmView, make_vehicle, simulate
from fieldctl.vehicle import CHI, GAMMA, H, V
from safety_filter import CBFSafetyFilter, FilterConfig, available_solvers, register_solver
from safety_filter import solvers
from safety_filter.active_set import ActiveSetBank
from safety_filter.filter import ACTIVE_TOL
from safety_filter.qp import INF, QPLayout

U_TOL = 1e-3
EXACT_TOL = 1e-6
TIGHT = dict(eps_abs=1e-7, eps_rel=1e-7)


def random_scenario(count=48, side=220.0, seed=3):
    """``count`` UAVs over a square of ``side`` m (several neighbours each within the 80 m sensing range)."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, side, (count, 2))
    uavs = [dict(position=[float(p[0]), float(p[1]), 100.0], speed=15.0, heading_deg=0.0,
                 destination=[float(side - p[0]), float(side - p[1]), 100.0]) for p in pos]
    doc = dict(name="active-set-random", uavs=uavs, simulation=dict(dt=0.05, t_max=5.0),
               jitter=dict(position_std=0.0, heading_std_deg=0.0),
               field=dict(preset="gas", sensing_range=80.0))
    return scenario_from_dict(doc)


def random_view(sc, veh, rng):
    """A view with random headings, speeds, flight-path angles and altitudes inside the envelope."""
    env = sc.envelope
    pos, speed, heading = sc.initial_conditions(0)
    st = veh.initial_state(pos, speed, heading)
    n = len(st)
    st[:, V] = rng.uniform(env.v_min + 0.5, env.v_max - 0.5, n)
    st[:, CHI] = rng.uniform(-np.pi, np.pi, n)
    st[:, GAMMA] = rng.uniform(-0.05, 0.05, n)
    st[:, H] += rng.uniform(-4.0, 4.0, n)
    dest, rad = sc.destinations()
    active = np.ones(n, bool)
    graph = NeighbourGraph.from_states(st, sc.field_params.sensing_range, active)
    view = SwarmView(t=0.0, dt=sc.simulation.dt, state=st, neighbours=graph, obstacles=sc.obstacles,
                     destinations=dest, destination_radius=rad, arrived=np.zeros(n, bool), active=active, scenario=sc)
    lo, hi = veh.rate_bounds(st)
    return view, rng.uniform(lo, hi)


def filters(sc, veh):
    ref = CBFSafetyFilter(FilterConfig(solver="osqp", **TIGHT))
    bat = CBFSafetyFilter(FilterConfig(solver="active-set", **TIGHT))
    exact = CBFSafetyFilter(FilterConfig(solver="daqp"))
    for f in (ref, bat, exact):
        f.reset(sc, veh)
    return ref, bat, exact


def well_conditioned(f, view, report):
    """UAVs none of whose rows or rate-box bounds sits within 30 % of the filter's active threshold.

    The box is compared in the QP's coordinates ``z = scale * u`` (unit weights: ``scale = (1,
    V cos(gamma), V)``, as :meth:`CBFSafetyFilter.filter` builds it).
    """
    last = f.last
    d = np.abs(last["deficit"])
    b = np.where(np.isfinite(last["b"]), last["b"], 0.0)
    tol = ACTIVE_TOL * np.maximum(1.0, np.abs(b))
    near = (np.isfinite(d) & (np.abs(d - tol) < 0.3 * tol)).any(axis=1)
    st = view.state
    v = np.maximum(st[:, V], 1.0)
    scale = np.column_stack((np.ones(len(st)), v * np.maximum(np.cos(st[:, GAMMA]), 0.05), v))
    lo, hi = f.vehicle.rate_bounds(st)
    for bound in (lo * scale, hi * scale):
        tb = ACTIVE_TOL * np.maximum(1.0, np.abs(bound))
        near |= (np.abs(np.abs(last["z"] - bound) - tb) < 0.3 * tb).any(axis=1)
    return ~near & ~report.infeasible & ~report.fallback


# ------------------------------------------------------------------------------------------
def test_active_set_equals_per_uav_osqp_on_random_views():
    sc = random_scenario()
    veh = make_vehicle(sc)
    ref, bat, exact = filters(sc, veh)
    rng = np.random.default_rng(11)
    n_same = n_cond = n_active = n_resolved = 0
    for _ in range(4):
        view, u_ref = random_view(sc, veh, rng)
        assert np.median(np.bincount(view.neighbours.src, minlength=sc.count)) >= 3
        ua, ra = ref.filter(view, u_ref)
        ub, rb = bat.filter(view, u_ref)
        ue, re_ = exact.filter(view, u_ref)
        # every UAV solved by the active-set pass itself, exactly
        resolved = bat.last["resolved"]
        n_resolved += len(resolved)
        mine = np.flatnonzero(~rb.fallback)
        assert all(rb.status[i].startswith("active set: solved") for i in mine)
        assert np.abs(ub - ua).max() <= U_TOL
        assert np.abs(ub - ue).max() <= EXACT_TOL and np.abs(ua - ue).max() <= U_TOL
        # the same report wherever the answer is not borderline
        np.testing.assert_array_equal(ra.fallback, rb.fallback)
        np.testing.assert_array_equal(ra.infeasible, rb.infeasible)
        np.testing.assert_allclose(rb.slack, ra.slack, atol=U_TOL)
        cond = well_conditioned(ref, view, ra)
        for i in np.flatnonzero(cond):
            n_cond += 1
            n_active += bool(ra.active_barriers[i])
            n_same += set(ra.active_barriers[i]) == set(rb.active_barriers[i])
        assert rb.intervened.sum() > 0.3 * sc.count  # the views exercise the filter
    assert n_resolved == 0
    assert n_cond > 0.7 * 4 * sc.count and n_active > 0.3 * n_cond
    assert n_same == n_cond


def test_active_set_on_hand_computed_qps():
    """One row ``z_V >= 2`` from ``z_ref = (1, 0, 0)``; a row the box cannot meet (slack 2); and three
    rows that only a shared slack reconciles: ``z_V >= 2``, ``z_chi >= 1``, ``z_V + z_chi <= 2.5``."""
    lay = QPLayout(n_env=1, n_sep=3, n_obs=0, n_geo=0)
    bank = ActiveSetBank(lay, 3, slack_quadratic=100.0)
    z_ref = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    rows = np.zeros((3, 4, 3))
    b = np.full((3, 4), -INF)
    rows[0, 1] = [1.0, 0.0, 0.0]          # separation row: z_V + s_sep >= 2
    b[0, 1] = 2.0
    rows[1, 1] = [1.0, 0.0, 0.0]          # separation row: z_V + s_sep >= 5, but z_V <= 3
    b[1, 1] = 5.0
    rows[2, 1], rows[2, 2] = [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]
    rows[2, 3] = [-1.0, -1.0, 0.0] / np.sqrt(2.0)
    b[2, 1:] = [2.0, 1.0, -2.5 / np.sqrt(2.0)]
    lower, upper = lay.bounds(np.full((3, 3), -3.0), np.full((3, 3), 3.0), b)
    q = lay.linear_cost(z_ref, 300.0, 10.0)
    x, status, times = bank.solve(np.arange(3), q, lower, upper, rows)
    assert bank.ok(status).all() and np.all(times > 0.0)
    np.testing.assert_allclose(x[0], [2.0, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    # z_V = 3 (the box), s_sep = 5 - 3 = 2: the penalty 300 s + 100 s^2 is paid; s_env = 0
    np.testing.assert_allclose(x[1], [3.0, 0.0, 0.0, 2.0, 0.0], atol=1e-12)
    # the three rows share the separation slack s: z_V >= 2 - s, z_chi >= 1 - s and
    # z_V + z_chi <= 2.5 + sqrt(2) s are inconsistent at s = 0; with all three tight
    # 3 - 2 s = 2.5 + sqrt(2) s, so s = 0.5 / (2 + sqrt(2)), and the KKT multipliers
    # (l3 = (300 + 200 s - 2 (z_V + z_chi)) / (1 + sqrt(2)) ~ 134, l1 = 2 z_V + l3 / sqrt(2), ...) are positive
    s = 0.5 / (2.0 + np.sqrt(2.0))
    np.testing.assert_allclose(x[2], [2.0 - s, 1.0 - s, 0.0, s, 0.0], atol=1e-12)


def test_active_set_reports_an_empty_box_and_osqp_confirms():
    """A rate box with ``z_lo > z_hi``: the pass reports infeasible, and OSQP's re-solve rejects the data."""
    lay = QPLayout(n_env=1, n_sep=1, n_obs=0, n_geo=0)
    bank = ActiveSetBank(lay, 1, slack_quadratic=100.0)
    lower, upper = lay.bounds(np.array([[2.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 1.0]]), np.full((1, 2), -INF))
    q = lay.linear_cost(np.zeros((1, 3)), 300.0, 10.0)
    _, status, _ = bank.solve(np.arange(1), q, lower, upper, np.zeros((1, 2, 3)))
    assert bank.status_text(status[0]).startswith(
        "active set: infeasible; osqp re-solve: problem data rejected")
    assert not bank.ok(status).any() and bank.resolved == 1


def test_unconverged_uavs_are_re_solved_by_osqp_and_counted():
    sc = random_scenario(count=16, side=120.0, seed=8)
    veh = make_vehicle(sc)
    ref = CBFSafetyFilter(FilterConfig(solver="osqp"))
    bat = CBFSafetyFilter(FilterConfig())
    ref.reset(sc, veh)
    bat.reset(sc, veh)
    cfg = bat.config
    bat.bank = ActiveSetBank(bat.layout, sc.count, cfg.slack_quadratic, cfg.eps_abs, cfg.eps_rel, max_iter=1,
                             reference_max_iter=cfg.max_iter, slack_linear=cfg.slack_linear,
                             envelope_priority=cfg.envelope_priority)
    view, u_ref = random_view(sc, veh, np.random.default_rng(4))
    ua, ra = ref.filter(view, u_ref)
    ub, rb = bat.filter(view, u_ref)
    # one step adds one row: a UAV whose reference meets every row is solved by the first scan,
    # every other one goes to its own OSQP solver, which starts cold like the reference's, so
    # all the answers are the reference's
    resolved = bat.last["resolved"]
    assert len(resolved) == bat.bank.resolved and set(np.flatnonzero(ra.intervened)) <= set(resolved.tolist())
    assert all(rb.status[i].startswith("active set: iteration limit; osqp re-solve: solved") for i in resolved)
    assert all(rb.status[i] == "active set: solved" for i in set(range(sc.count)) - set(resolved.tolist()))
    np.testing.assert_allclose(ub, ua, atol=1e-9)
    np.testing.assert_array_equal(ra.intervened, rb.intervened)
    assert np.all(rb.solve_time_s > 0.0)


def test_options_are_validated():
    with pytest.raises(ValueError, match="max_iter"):
        ActiveSetBank(QPLayout(n_env=1, n_sep=1, n_obs=0, n_geo=0), 1, slack_quadratic=100.0, max_iter=0)
    with pytest.raises(ValueError, match="max_iter"):
        ActiveSetBank(QPLayout(n_env=1, n_sep=1, n_obs=0, n_geo=0), 1, slack_quadratic=100.0, max_iter=1.5)
    with pytest.raises(ValueError, match="slack_quadratic"):
        ActiveSetBank(QPLayout(n_env=1, n_sep=1, n_obs=0, n_geo=0), 1, slack_quadratic=0.0)


def test_the_default_solver_is_active_set_and_each_name_picks_its_bank():
    sc = random_scenario(count=4, side=60.0)
    veh = make_vehicle(sc)
    banks = {}
    for name in (None, "active-set", "osqp", "daqp", "qpsolvers:osqp"):
        f = CBFSafetyFilter(FilterConfig() if name is None else FilterConfig(solver=name))
        f.reset(sc, veh)
        banks[name] = type(f.bank).__name__
    assert banks == {None: "ActiveSetBank", "active-set": "ActiveSetBank", "osqp": "OSQPBank",
                     "daqp": "QpsolversBank", "qpsolvers:osqp": "QpsolversBank"}
    assert available_solvers()[:2] == ["active-set", "osqp"]


def test_an_unknown_solver_is_a_scenario_error_listing_the_available_ones():
    with pytest.raises(ScenarioError, match=r"methods.cbf.solver: unknown or unavailable QP solver 'nosuch'; "
                                            r"available: active-set, osqp, "):
        FilterConfig.from_options({"solver": "nosuch"})


def test_a_registered_solver_is_chosen_by_its_name(monkeypatch):
    monkeypatch.setattr(solvers, "_REGISTRY", dict(solvers._REGISTRY))   # the registration ends with the test
    calls = []

    def factory(layout, count, cfg):
        calls.append((count, cfg.solver))
        return ActiveSetBank(layout, count, cfg.slack_quadratic)

    register_solver("my-active-set", factory)
    sc = random_scenario(count=4, side=60.0)
    veh = make_vehicle(sc)
    f = CBFSafetyFilter(FilterConfig.from_options({"solver": "my-active-set"}))
    f.reset(sc, veh)
    view, u_ref = random_view(sc, veh, np.random.default_rng(0))
    u, rep = f.filter(view, u_ref)
    assert calls == [(4, "my-active-set")] and np.isfinite(u).all() and "my-active-set" in available_solvers()
    with pytest.raises(ValueError, match="built in"):
        register_solver("osqp", factory)


def test_cbf_with_the_active_set_solver_keeps_circle_16_separated():
    """circle-16 through the crossing (16 s: every pair meets near the centre at about 10 s)."""
    sc = load_scenario("circle-16")
    sc = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, t_max=16.0))
    controller, filt = build_method("cbf", sc)
    assert filt.config.solver == "active-set"
    log = simulate(sc, controller, filt, seed=0, method="cbf")
    assert log.error is None
    p = log.states[:, :, :3]
    i, j = np.triu_indices(p.shape[1], 1)
    dh = np.linalg.norm(p[:, i, :2] - p[:, j, :2], axis=2)
    dv = np.abs(p[:, i, 2] - p[:, j, 2])
    assert not ((dh < sc.protection_radius) & (dv < sc.protection_height)).any()
    assert dh.min() < 30.0  # the pairs did meet
    rep = log.filter_reports
    assert rep["intervened"].any() and not rep["fallback"].any()
    assert np.all(rep["solve_time_s"] > 0.0)
