"""The QP layer (safety_filter.qp) and the filter's options (safety_filter.config)."""

import dataclasses

import numpy as np
import pytest
import qpsolvers

from comparisons.methods import build_method
from fieldctl.scenario import load_scenario
from fieldctl.simulator import Simulator, make_vehicle
from safety_filter import CBFSafetyFilter, FilterConfig, available_solvers
from safety_filter.qp import INF, OSQPBank, QPLayout, QpsolversBank, ruiz_equilibration
from safety_filter.solvers import check_solver


def random_qps(layout, count, rng, infeasible_share=0.3):
    """Random filter-like QPs: a box, unit rows, some of them contradictory."""
    nb = layout.n_barrier
    rows = rng.normal(size=(count, nb, 3))
    rows /= np.linalg.norm(rows, axis=2, keepdims=True)
    b = rng.normal(-1.0, 1.0, (count, nb))
    drop = rng.uniform(size=(count, nb)) < 0.3
    b[drop] = -np.inf
    bad = rng.uniform(size=count) < infeasible_share
    # two opposite rows that cannot both hold
    rows[bad, -1] = -rows[bad, -2]
    b[bad, -1] = 1.0
    b[bad, -2] = 1.0
    z_lo = np.tile([-2.0, -4.0, -1.5], (count, 1))
    z_hi = np.tile([4.0, 4.0, 9.0], (count, 1))
    z_ref = rng.uniform(z_lo, z_hi)
    return rows, b, z_lo, z_hi, z_ref


def test_layout_values_follow_the_sparsity_pattern():
    lay = QPLayout(n_env=3, n_sep=4, n_obs=2, n_geo=0)
    rng = np.random.default_rng(0)
    rows = rng.normal(size=(2, lay.n_barrier, 3))
    a = lay.pattern()
    for k in range(2):
        m = a.copy()
        m.data = lay.values(rows)[k]
        dense = m.toarray()
        np.testing.assert_allclose(dense[:3, :3], np.eye(3))
        np.testing.assert_allclose(dense[5:, :3], rows[k])
        # slack columns: s_env on the envelope rows, s_sep on the others
        np.testing.assert_allclose(dense[5:8, 4], 1.0)
        np.testing.assert_allclose(dense[8:, 3], 1.0)
        assert np.all(dense[5:8, 3] == 0) and np.all(dense[8:, 4] == 0)
        assert dense[3, 3] == 1.0 and dense[4, 4] == 1.0


def test_osqp_bank_agrees_with_daqp_and_uses_slack_only_when_needed():
    lay = QPLayout(n_env=2, n_sep=5, n_obs=1, n_geo=0)
    rng = np.random.default_rng(1)
    m = 60
    rows, b, z_lo, z_hi, z_ref = random_qps(lay, m, rng)
    lower, upper = lay.bounds(z_lo, z_hi, b)
    q = lay.linear_cost(z_ref, 300.0, 10.0)
    idx = np.arange(m)
    osqp_bank = OSQPBank(lay, m, slack_quadratic=100.0, eps_abs=1e-6, eps_rel=1e-6, max_iter=20000,
                         slack_linear=300.0, envelope_priority=10.0)
    x1, st1, t1 = osqp_bank.solve(idx, *osqp_bank.solver_data(q, lower, upper, lay.values(rows)))
    daqp_bank = QpsolversBank(lay, "daqp", slack_quadratic=100.0)
    x2, st2, t2 = daqp_bank.solve(idx, q, lower, upper, rows)
    assert osqp_bank.ok(st1).all() and daqp_bank.ok(st2).all()
    np.testing.assert_allclose(x1, x2, atol=1e-3)
    assert np.all(t1 > 0) and np.all(t2 > 0)
    # exact penalty: zero slack where the hard QP is feasible (no contradictory pair) ...
    hard_ok = []
    for k in range(m):
        use = np.isfinite(b[k])
        sol = qpsolvers.solve_qp(2 * np.eye(3), -2 * z_ref[k], -rows[k, use], -b[k, use], lb=z_lo[k], ub=z_hi[k],
                                 solver="daqp")
        hard_ok.append(sol is not None)
    hard_ok = np.array(hard_ok)
    assert hard_ok.sum() > 10 and (~hard_ok).sum() > 5
    assert np.all(x1[hard_ok, 3:] < 1e-4)
    # ... and a positive one where it is not
    assert np.all(x1[~hard_ok, 3:].max(axis=1) > 1e-3)


def test_slack_of_two_contradictory_rows_is_the_minimal_violation():
    """z1 >= 1 and -z1 >= 1: with equal penalties the violation splits evenly, 1 m/s^2 each."""
    lay = QPLayout(n_env=0, n_sep=2, n_obs=0, n_geo=0)
    rows = np.array([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]])
    b = np.array([[1.0, 1.0]])
    lower, upper = lay.bounds(np.array([[-5.0, -5.0, -5.0]]), np.array([[5.0, 5.0, 5.0]]), b)
    q = lay.linear_cost(np.zeros((1, 3)), 300.0)
    bank = OSQPBank(lay, 1, slack_quadratic=100.0, eps_abs=1e-7, eps_rel=1e-7, max_iter=20000, slack_linear=300.0)
    x, st, _ = bank.solve(np.array([0]), *bank.solver_data(q, lower, upper, lay.values(rows)))
    assert bank.ok(st)[0]
    assert x[0, 0] == pytest.approx(0.0, abs=1e-4)
    assert x[0, 3] == pytest.approx(1.0, abs=1e-4)


def test_solver_names():
    avail = available_solvers()
    assert avail[:2] == ["active-set", "osqp"]
    assert set(a for a in avail if ":" not in a) <= set(qpsolvers.available_solvers) | {"active-set", "osqp"}
    assert check_solver("daqp") == "daqp"
    with pytest.raises(ValueError, match=r"unknown or unavailable QP solver 'nosuch'.*available: active-set, osqp"):
        check_solver("nosuch")
    if "proxqp" not in qpsolvers.available_solvers:
        with pytest.raises(ValueError, match="not installed here"):
            CBFSafetyFilter(FilterConfig(solver="proxqp"))


@pytest.mark.parametrize("options, message", [
    ({"nosuch": 1}, r"methods\.cbf\.nosuch: unknown key"),
    ({"separation_gain": 0}, r"methods\.cbf\.separation_gain: must be > 0"),
    ({"separation_gain": "fast"}, r"methods\.cbf\.separation_gain: must be a number, got str 'fast'"),
    ({"max_neighbour_rows": 0}, r"methods\.cbf\.max_neighbour_rows: must be >= 1 and <= 256, got 0"),
    ({"horizontal_inflation": 1.0}, r"methods\.cbf\.horizontal_inflation: must be > 1\.0 and <= 3\.0, got 1\.0"),
    ({"turn_fraction": 1.5}, r"methods\.cbf\.turn_fraction: must be <= 1\.0 and > 0\.0, got 1\.5"),
    ({"envelope_priority": 0.5}, r"methods\.cbf\.envelope_priority: must be >= 1"),
    ({"look_ahead": -1.0}, r"methods\.cbf\.look_ahead: must be > 0"),
    ({"geofence": [0, 10, 5]}, r"methods\.cbf\.geofence: must be \[x_min, x_max, y_min, y_max\]"),
    ({"geofence": [10, 0, 0, 5]}, r"methods\.cbf\.geofence: needs x_min < x_max"),
    ({"cooperative": [True, "yes"]}, r"methods\.cbf\.cooperative: must be a list of true/false"),
])
def test_config_validation_names_the_key(options, message):
    with pytest.raises(ValueError, match=message):
        FilterConfig.from_options(options)


def test_scenario_options_reach_the_filter_and_are_validated():
    sc = load_scenario("circle-4")
    sc = dataclasses.replace(sc, methods={"cbf": {"solver": "daqp", "separation_gain": 4.0},
                                          "field+cbf": {"separation_gain": 3.0}})
    _, f = build_method("cbf", sc)
    assert f.config.solver == "daqp" and f.config.separation_gain == 4.0
    _, f2 = build_method("field+cbf", sc)
    assert f2.config.solver == "daqp" and f2.config.separation_gain == 3.0
    bad = dataclasses.replace(sc, methods={"field+cbf": {"weight_turn": -1}})
    with pytest.raises(ValueError, match=r'methods\."field\+cbf"\.weight_turn: must be > 0'):
        build_method("field+cbf", bad)


def test_reset_checks_gains_against_dt_and_flags_against_count():
    sc = load_scenario("circle-4")
    veh = make_vehicle(sc)
    with pytest.raises(ValueError, match=r"separation_gain: must satisfy separation_gain \* dt <= 1"):
        CBFSafetyFilter(FilterConfig(separation_gain=30.0)).reset(sc, veh)
    with pytest.raises(ValueError, match=r"cooperative: needs one flag per UAV \(4\), got 2"):
        CBFSafetyFilter(FilterConfig(cooperative=(True, False))).reset(sc, veh)
    with pytest.raises(ValueError, match="geofence: each side must be at least"):
        CBFSafetyFilter(FilterConfig(geofence=(0.0, 50.0, 0.0, 50.0))).reset(sc, veh)
    part = dataclasses.replace(sc, vehicle="particle")
    with pytest.raises(ValueError, match="needs a vehicle with virtual controls"):
        CBFSafetyFilter().reset(part, make_vehicle(part))


def test_unused_rows_are_relaxed_in_place():
    lay = QPLayout(n_env=1, n_sep=3, n_obs=0, n_geo=0)
    lower, upper = lay.bounds(np.zeros((1, 3)), np.ones((1, 3)), np.array([[0.5, -np.inf, -np.inf, 2.0]]))
    assert lower[0, 5] == 0.5 and lower[0, 8] == 2.0
    assert lower[0, 6] == -INF and lower[0, 7] == -INF
    assert np.all(upper[0, 3:] == INF)


def test_ruiz_equilibration_by_hand():
    """P = 2I, A = I, q = 0: the first pass scales the variables by 1/sqrt(2) (P dominates their
    KKT columns); then each pass takes A's entries e -> sqrt(e), so E = 2^(1/4 + ... + 1/2^10)."""
    d, e, c = ruiz_equilibration(2.0 * np.eye(3), np.zeros(3), np.eye(3), passes=10)
    np.testing.assert_allclose(d, 2.0 ** -0.5)
    np.testing.assert_allclose(e, 2.0 ** (0.5 - 2.0 ** -10))
    assert c == pytest.approx(1.0, rel=1e-12)
    # the cost scale: |q|_inf above the mean column norm of P sets c = 1 / |D q|_inf in one pass
    d, e, c = ruiz_equilibration(2.0 * np.eye(3), np.array([4.0, 0.0, 0.0]), np.eye(3), passes=1)
    assert c == pytest.approx(1.0 / (4.0 * 2.0 ** -0.5))


def test_equilibrated_qp_has_unit_rows_and_the_same_solution():
    lay = QPLayout(n_env=2, n_sep=5, n_obs=1, n_geo=0)
    eq = lay.equilibration(100.0, 300.0, 10.0)
    # fixed scales: one for the three weighted accelerations, one for the two slacks, and a cost
    # scale set by the slacks' penalty (3000 for s_env): Ruiz on the layout
    d, _, c = ruiz_equilibration(lay.cost_matrix(100.0).toarray(), np.array([0.0, 0.0, 0.0, 300.0, 3000.0]),
                                 lay.pattern().toarray())
    np.testing.assert_allclose(eq.col, d)
    assert eq.cost == pytest.approx(c) and 0.0 < c < 1e-2
    assert np.ptp(eq.col[:3]) == 0.0 and np.ptp(eq.col[3:]) == 0.0
    rng = np.random.default_rng(2)
    rows, b, z_lo, z_hi, z_ref = random_qps(lay, 20, rng)
    lower, upper = lay.bounds(z_lo, z_hi, b)
    q = lay.linear_cost(z_ref, 300.0, 10.0)
    bank = OSQPBank(lay, 20, 100.0, slack_linear=300.0, envelope_priority=10.0)
    q_e, lower_e, upper_e, values_e = bank.solver_data(q, lower, upper, lay.values(rows))
    a = lay.pattern()
    for k in range(20):
        m = a.copy()
        m.data = values_e[k]
        row_norm = np.abs(m.toarray()).max(axis=1)
        np.testing.assert_allclose(row_norm, 1.0)   # every row at unit infinity norm
        # a box row holds one 1 in a z column: E = 1 / col_z; its bounds scale alike
        np.testing.assert_allclose(lower_e[k, :3], z_lo[k] / eq.col[0])
        np.testing.assert_allclose(q_e[k], q[k] * eq.col)
    # unused rows stay infinite, and OSQP's answer on the equilibrated QP is the QP's own
    unused = lower == -INF
    assert unused.any() and np.all(lower_e[unused] == -INF) and np.all(upper_e[:, 3:] == INF)
    x, status, _ = bank.solve(np.arange(20), q_e, lower_e, upper_e, values_e)
    exact, st2, _ = QpsolversBank(lay, "daqp", slack_quadratic=100.0).solve(np.arange(20), q, lower, upper, rows)
    assert bank.ok(status).all()
    np.testing.assert_allclose(x[:, :3], exact[:, :3], atol=0.05)   # OSQP at its default 1e-5


def test_osqp_bank_is_handed_the_equilibrated_qp_the_filter_builds():
    """The kernel's QP data equal the layout's own QP of the same rows, equilibrated by the bank."""
    sc = load_scenario("circle-16").with_overrides(methods={"cbf": {"solver": "osqp"}})
    sc = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, t_max=3.0))
    controller, f = build_method("cbf", sc)
    handed, rows_used = [], []
    reset, step = f.reset, f.filter

    def reset_and_record(scenario, vehicle):
        reset(scenario, vehicle)
        solve = f.bank.solve

        def recording(idx, *data):
            handed.append([a.copy() for a in (idx, *data)])
            return solve(idx, *data)

        f.bank.solve = recording

    def step_and_check(view, u_ref):
        out = step(view, u_ref)
        idx, *got = handed.pop()
        idx_layout, q, lower, upper, rows = f.last_qps()
        np.testing.assert_array_equal(idx, idx_layout)
        for g, want in zip(got, f.bank.solver_data(q, lower, upper, f.layout.values(rows))):
            np.testing.assert_allclose(g, want, rtol=1e-15)
        rows_used.append(int((lower[:, 5:] > -INF).sum()))
        return out

    f.reset, f.filter = reset_and_record, step_and_check
    Simulator(sc, controller, f, seed=0, method="cbf").run()
    assert len(rows_used) > 50 and sum(rows_used) > 0   # steps with barrier rows in their QPs


def test_qps_osqp_leaves_unfinished_are_solved_exactly_not_flown_as_fallbacks():
    # at 25 ADMM iterations OSQP leaves most of circle-8's QPs unfinished: each is answered by
    # the exact active-set solver (its status says so), none flies the fallback
    from dataclasses import replace

    from comparisons.methods import build_method
    from fieldctl.scenario import load_scenario
    from fieldctl.simulator import simulate

    sc = load_scenario("circle-8").with_overrides(simulation={"t_max": 8.0}, methods={"cbf": {"solver": "osqp"}})
    controller, filt = build_method("field+cbf", sc, 0)
    filt.config = replace(filt.config, max_iter=25)
    log = simulate(sc, controller, filt, seed=0)
    assert filt.rescued_total > 100
    assert not log.filter_reports["fallback"].any()
    assert log.separation.los_pairs == 0
