"""How the filter hands OSQP its QPs: a fixed Ruiz equilibration against OSQP's own, per update.

OSQP (>= 1.0) re-runs its Ruiz equilibration inside every update of ``A``, which the filter makes
for every UAV at every step; :class:`safety_filter.qp.OSQPBank` instead fixes the column and
cost scales once and scales each QP's rows to unit norm as it hands it over
(:meth:`safety_filter.qp.QPLayout.equilibration`). This benchmark records the QPs that the
``cbf`` method's filter builds in ``bench_filter.py``'s random traffic (N UAVs, default 64) and
replays them, in order and warm-started, on fresh per-UAV solvers both ways:

* ``osqp scaling``: the QP as it is, OSQP's own Ruiz scaling (10 passes) on every update;
* ``fixed``: the same QP as the filter hands it (``OSQPBank.solver_data``), scaling off.

Both loops time the same calls (update the data in place, solve, read the solution). Reported
per way: OSQP's iterations, the time per QP, and the distance of the command (the weighted
accelerations) from the exact optimum of the same QP (the filter's ``active-set`` solver,
exact to round-off), all as p50 / mean / p99 over the QPs, and the solves OSQP did not finish.

Usage::

    python benchmarks/bench_osqp_equilibration.py [--count 64] [--steps 60] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench_filter import traffic_scenario
from comparisons.methods import build_method
from fieldctl.simulator import Simulator
from safety_filter import kernels
from safety_filter.qp import INF, OSQP_OK, osqp_settings


def record_qps(count: int, steps: int):
    """Fly the traffic with ``cbf`` and its ``osqp`` solver; return the filter and every step's QPs
    (:meth:`CBFSafetyFilter.last_qps`)."""
    sc = traffic_scenario(count, steps=steps).with_overrides(methods={"cbf": {"solver": "osqp"}})
    controller, filt = build_method("cbf", sc)
    records = []
    step = filt.filter

    def step_and_record(view, u_ref):
        out = step(view, u_ref)
        records.append(filt.last_qps())
        return out

    filt.filter = step_and_record
    Simulator(sc, controller, filt, seed=0, method="cbf").run()
    return filt, records


def replay(solvers, data, col):
    """Update, solve and read every QP of ``data`` in order; per QP: iterations, seconds, z, status."""
    clock = time.perf_counter
    iters, spent, z, ok = [], [], [], []
    for idx, q, lower, upper, values in data:
        for r, i in enumerate(idx.tolist()):
            s = solvers[i]
            t0 = clock()
            s.update_data_vec(q=q[r], l=lower[r], u=upper[r])
            s.update_data_mat(P_x=None, P_i=None, A_x=values[r], A_i=None)
            s.solve()
            x = s.solution.x
            spent.append(clock() - t0)
            iters.append(s.info.iter)
            ok.append(s.info.status_val in OSQP_OK)
            z.append(x[:3] * col[:3])
    return np.array(iters), np.array(spent), np.array(z), np.array(ok)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=64)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    import osqp

    filt, records = record_qps(args.count, args.steps)
    lay, cfg, bank = filt.layout, filt.config, filt.bank
    raw = [(idx, q, lower, upper, lay.values(rows)) for idx, q, lower, upper, rows in records]
    fixed = [(idx, *bank.solver_data(q, lower, upper, values)) for idx, q, lower, upper, values in raw]
    exact = np.concatenate([kernels.solve_batch(np.ascontiguousarray(rows), lower, upper, q, cfg.slack_quadratic,
                                                lay.n_env, 200)[0][:, :3] for _, q, lower, upper, rows in records])
    settings = osqp_settings(cfg.eps_abs, cfg.eps_rel, cfg.max_iter)
    lower0, upper0 = lay.bounds(np.full((1, 3), -1.0), np.full((1, 3), 1.0), np.full((1, lay.n_barrier), -INF))

    def osqp_own():
        s = osqp.OSQP()
        s.setup(P=lay.cost_matrix(cfg.slack_quadratic), q=np.zeros(5), A=lay.pattern(), l=lower0[0], u=upper0[0],
                **settings)
        return s._solver

    print(f"# bench_osqp_equilibration: osqp {osqp.__version__}, traffic of {args.count} UAVs, {args.steps} steps, "
          f"{len(exact)} QPs, eps_abs {cfg.eps_abs:g}, eps_rel {cfg.eps_rel:g}, {time.strftime('%Y-%m-%d')}")
    print(f"{'way':14} {'iterations p50/mean/p99':>24} {'time us p50/mean/p99':>22} "
          f"{'|dz| to exact p50/p99/max':>27} {'unfinished':>11}")
    unit = np.ones(5)
    for _ in range(args.repeats):   # the two ways alternate, so that both see the same machine
        for name, make, data, col in (("osqp scaling", osqp_own, raw, unit),
                                      ("fixed", lambda: bank.new_solver()._solver, fixed, bank.equilibration.col)):
            it, t, z, ok = replay([make() for _ in range(args.count)], data, col)
            err = np.abs(z - exact).max(axis=1)
            t = t * 1e6
            print(f"{name:14} {np.median(it):8.0f} {it.mean():7.1f} {np.percentile(it, 99):7.0f} "
                  f"{np.median(t):8.1f} {t.mean():6.1f} {np.percentile(t, 99):6.0f} "
                  f"{np.median(err):9.1e} {np.percentile(err, 99):8.1e} {err.max():8.2f} {int((~ok).sum()):11d}",
                  flush=True)


if __name__ == "__main__":
    main()
