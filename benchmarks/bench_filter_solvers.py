"""Benchmark: the safety filter with its ``osqp`` solver against its ``active-set`` solver, side by side.

For each swarm size N (default 64, 256, 1024, 4096) the random traffic scenario of
``bench_filter.py`` (about one UAV per 35 m x 35 m, random headings and destinations, so most
UAVs sense several neighbours and most QPs have active rows) is flown with the ``cbf`` method for
``--steps`` steps. At every step the simulator's view and reference command are handed to BOTH
filters, a :class:`safety_filter.CBFSafetyFilter` with ``solver = "osqp"`` (per-UAV OSQP, the
reference) and one with ``solver = "active-set"`` (the default), in alternating order (A B on even steps,
B A on odd ones, so neither always runs on a warm cache); the reference's command is the one
flown, so both see identical views (OSQP warm-starts from its own previous solve on the same
trajectory; the active-set pass needs no warm start). Reported per size (medians over the steps
after the first ``--warmup``; the machine may be shared, and a median is less sensitive to
preemption than a mean):

* ``osqp`` / ``active-set``: the wall time of the whole ``filter()`` call per UAV per step [us]
  (barrier rows, QPs, fallback and report: the row building is common to both);
* ``QP``: the solver's share of it, the sum of the report's ``solve_time_s`` per UAV per step
  (for ``active-set``: its share of the compiled pass plus any OSQP re-solve);
* ``solve p50``: the median of the per-UAV ``solve_time_s`` over every UAV-step;
* ``speed-up``: osqp / active-set, for the whole call and for the QP part;
* ``max |du|``: the largest difference of the two commands over every UAV-step (u = (V', chi',
  gamma') in m/s^2, rad/s, rad/s), and its 99th percentile;
* ``re-solved``: UAV-steps handed from the active-set pass to the OSQP path (not solved there);
  ``fallb o/b``: fallback UAV-steps of each filter; and, per size, the solver statuses at the
  largest difference.

The active-set pass is exact; OSQP stops at its termination criterion with the filter's
``eps_abs``/``eps_rel`` (option ``--eps`` overrides both). That criterion's dual tolerance is
relative to ``|q|_inf``, which the exact slack penalty makes 3000, so at the default 1e-3 OSQP's
acceleration is only accurate to about ``eps_rel * 3000 / 2`` m/s^2: the two filters' commands
then differ by that much although both are "solved"; with ``--eps 1e-7`` they agree to about 1e-3.

Runs on one core in one process. Usage::

    python benchmarks/bench_filter_solvers.py [--sizes 64,256,1024,4096] [--steps 30] [--warmup 3]
        [--eps 1e-3]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_filter import traffic_scenario  # noqa: E402  (the same traffic as the filter benchmark)

from comparisons.methods import build_method  # noqa: E402
from fieldctl.simulator import Simulator  # noqa: E402
from safety_filter import CBFSafetyFilter  # noqa: E402


class SideBySide:
    """A filter that runs the osqp and the active-set filter on each view, timing both, and flies the osqp one."""

    def __init__(self, reference, active_set):
        self.ref, self.bat = reference, active_set
        self.rows = []

    def reset(self, scenario, vehicle):
        self.ref.reset(scenario, vehicle)
        self.bat.reset(scenario, vehicle)
        self.k = 0

    def _run(self, f, view, u_ref):
        t0 = time.perf_counter()
        u, rep = f.filter(view, u_ref)
        return u, rep, time.perf_counter() - t0

    def filter(self, view, u_ref):
        if self.k % 2 == 0:
            ua, ra, ta = self._run(self.ref, view, u_ref)
            ub, rb, tb = self._run(self.bat, view, u_ref)
        else:
            ub, rb, tb = self._run(self.bat, view, u_ref)
            ua, ra, ta = self._run(self.ref, view, u_ref)
        self.k += 1
        du = np.abs(ua - ub).max(axis=1)
        w = int(np.argmax(du))
        self.rows.append(dict(worst=(float(du[w]), self.k - 1, w, ra.status[w], rb.status[w]), t_ref=ta, t_bat=tb,
                              qp_ref=float(ra.solve_time_s.sum()), qp_bat=float(rb.solve_time_s.sum()),
                              du=du, resolved=len(self.bat.last["resolved"]),
                              solve_ref=ra.solve_time_s[ra.solve_time_s > 0],
                              solve_bat=rb.solve_time_s[rb.solve_time_s > 0],
                              fb_ref=int(ra.fallback.sum()), fb_bat=int(rb.fallback.sum())))
        return ua, ra


def bench(count: int, steps: int, warmup: int, eps: float | None):
    sc = traffic_scenario(count, steps=steps)
    tol = {} if eps is None else {"eps_abs": eps, "eps_rel": eps}
    sc = sc.with_overrides(methods={"cbf": {"solver": "osqp", **tol}})
    controller, ref = build_method("cbf", sc)
    side = SideBySide(ref, CBFSafetyFilter(replace(ref.config, solver="active-set")))
    log = Simulator(sc, controller, side, seed=0, method="cbf").run()
    if log.error is not None:
        raise RuntimeError(f"N = {count}: the run failed: {log.error}")
    rows = side.rows[warmup:]
    if not rows:
        raise ValueError(f"--steps ({steps}) must exceed --warmup ({warmup})")
    med = {k: float(np.median([r[k] for r in rows])) / count * 1e6 for k in ("t_ref", "t_bat", "qp_ref", "qp_bat")}
    du = np.concatenate([r["du"] for r in side.rows])
    p50 = {k: float(np.median(np.concatenate([r[k] for r in rows]))) * 1e6 for k in ("solve_ref", "solve_bat")}
    return dict(count=count, steps=len(rows), **med, **p50, du_max=float(du.max()), du_p99=float(np.percentile(du, 99)),
                resolved=sum(r["resolved"] for r in side.rows), uav_steps=count * len(side.rows),
                fallback=(sum(r["fb_ref"] for r in side.rows), sum(r["fb_bat"] for r in side.rows)),
                worst=max(r["worst"] for r in side.rows))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="64,256,1024,4096")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--eps", type=float, default=None, help="eps_abs = eps_rel of both solvers (default: the filter's)")
    args = ap.parse_args(argv)
    import osqp

    print(f"# bench_filter_solvers: {platform.platform()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}, osqp {osqp.__version__}, {args.steps} steps ({args.warmup} warm-up), "
          f"eps {args.eps if args.eps is not None else 'filter default'}, "
          f"{time.strftime('%Y-%m-%d')}")
    print(f"{'N':>5} {'osqp us/UAV':>12} {'active-set us/UAV':>18} {'speed-up':>9} {'QP osqp':>8} "
          f"{'QP active-set':>14} {'QP speed-up':>12} {'solve p50 osqp':>15} {'solve p50 active-set':>21} "
          f"{'max|du|':>9} {'p99|du|':>9} {'re-solved':>14} {'fallb o/a':>10}")
    worst = []
    for n in (int(s) for s in args.sizes.split(",")):
        r = bench(n, args.steps, args.warmup, args.eps)
        worst.append((n, r["worst"]))
        print(f"{n:5d} {r['t_ref']:12.1f} {r['t_bat']:18.1f} {r['t_ref'] / r['t_bat']:9.2f} {r['qp_ref']:8.1f} "
              f"{r['qp_bat']:14.1f} {r['qp_ref'] / r['qp_bat']:12.2f} {r['solve_ref']:15.1f} {r['solve_bat']:21.2f} "
              f"{r['du_max']:9.2e} {r['du_p99']:9.2e} "
              f"{r['resolved']:6d}/{r['uav_steps']:<7d} {r['fallback'][0]:4d}/{r['fallback'][1]:<5d}",
              flush=True)

    for n, (d, k, i, sa, sb) in worst:
        print(f"# N = {n}: largest |du| {d:.3g} at step {k}, UAV {i}: osqp '{sa}' / active-set '{sb}'")


if __name__ == "__main__":
    main()
