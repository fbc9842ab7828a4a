"""Benchmark: the per-UAV OSQP safety filter against the batched (compiled active-set) one, side by side.

For each swarm size N (default 64, 256, 1024, 4096) the random traffic scenario of
``bench_filter.py`` (about one UAV per 35 m x 35 m, random headings and destinations, so most
UAVs sense several neighbours and most QPs have active rows) is flown with the ``cbf`` method for
``--steps`` steps. At every step the simulator's view and reference command are handed to BOTH
filters, a :class:`safety_filter.CBFSafetyFilter` (per-UAV OSQP, the reference) and a
:class:`safety_filter.batched.BatchedCBFSafetyFilter`, in alternating order (A B on even steps,
B A on odd ones, so neither always runs on a warm cache); the reference's command is the one
flown, so both see identical views (OSQP warm-starts from its own previous solve on the same
trajectory; the active-set pass needs no warm start). Reported per size (medians over the steps
after the first ``--warmup``; the machine may be shared, and a median is less sensitive to
preemption than a mean):

* ``osqp`` / ``batched``: the wall time of the whole ``filter()`` call per UAV per step [us]
  (barrier rows, QPs, fallback and report: the row building is common to both);
* ``QP``: the solver's share of it, the sum of the report's ``solve_time_s`` per UAV per step
  (for the batched filter: the compiled active-set pass plus any OSQP re-solve);
* ``speed-up``: osqp / batched, for the whole call and for the QP part;
* ``max |du|``: the largest difference of the two commands over every UAV-step (u = (V', chi',
  gamma') in m/s^2, rad/s, rad/s), and its 99th percentile;
* ``re-solved``: UAV-steps handed from the batched pass to the OSQP path (not solved there);
  ``fallb o/b``: fallback UAV-steps of each filter; and, per size, the solver statuses at the
  largest difference.

The batched pass is exact; OSQP stops at its termination criterion with the filter's
``eps_abs``/``eps_rel`` (option ``--eps`` overrides both). That criterion's dual tolerance is
relative to ``|q|_inf``, which the exact slack penalty makes 3000, so at the default 1e-3 OSQP's
acceleration is only accurate to about ``eps_rel * 3000 / 2`` m/s^2: the two filters' commands
then differ by that much although both are "solved"; with ``--eps 1e-7`` they agree to about 1e-3.

Runs on one core in one process. Usage::

    python benchmarks/bench_batched_filter.py [--sizes 64,256,1024,4096] [--steps 30] [--warmup 3]
        [--eps 1e-3] [--max-iter 100]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_filter import traffic_scenario  # noqa: E402  (the same traffic as the filter benchmark)

from comparisons.methods import build_method  # noqa: E402
from fieldctl.simulator import Simulator  # noqa: E402
from safety_filter.batched import BatchedCBFSafetyFilter  # noqa: E402


class SideBySide:
    """A filter that runs the reference and the batched filter on each view, timing both, and flies the reference."""

    def __init__(self, reference, batched):
        self.ref, self.bat = reference, batched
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
                              du=du, resolved=len(self.bat.last["batched_resolved"]),
                              fb_ref=int(ra.fallback.sum()), fb_bat=int(rb.fallback.sum())))
        return ua, ra


def bench(count: int, steps: int, warmup: int, eps: float | None, max_iter: int):
    sc = traffic_scenario(count, steps=steps)
    if eps is not None:
        sc = sc.with_overrides(methods={"cbf": {"eps_abs": eps, "eps_rel": eps}})
    controller, ref = build_method("cbf", sc)
    side = SideBySide(ref, BatchedCBFSafetyFilter(ref.config, max_iter=max_iter))
    log = Simulator(sc, controller, side, seed=0, method="cbf").run()
    if log.error is not None:
        raise RuntimeError(f"N = {count}: the run failed: {log.error}")
    rows = side.rows[warmup:]
    if not rows:
        raise ValueError(f"--steps ({steps}) must exceed --warmup ({warmup})")
    med = {k: float(np.median([r[k] for r in rows])) / count * 1e6 for k in ("t_ref", "t_bat", "qp_ref", "qp_bat")}
    du = np.concatenate([r["du"] for r in side.rows])
    return dict(count=count, steps=len(rows), **med, du_max=float(du.max()), du_p99=float(np.percentile(du, 99)),
                resolved=sum(r["resolved"] for r in side.rows), uav_steps=count * len(side.rows),
                fallback=(sum(r["fb_ref"] for r in side.rows), sum(r["fb_bat"] for r in side.rows)),
                worst=max(r["worst"] for r in side.rows))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="64,256,1024,4096")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--eps", type=float, default=None, help="eps_abs = eps_rel of both solvers (default: the filter's)")
    ap.add_argument("--max-iter", type=int, default=100, help="cap on the rows the batched pass adds per QP")
    args = ap.parse_args(argv)
    import osqp

    print(f"# bench_batched_filter: {platform.platform()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}, osqp {osqp.__version__}, {args.steps} steps ({args.warmup} warm-up), "
          f"eps {args.eps if args.eps is not None else 'filter default'}, batched max_iter {args.max_iter}, "
          f"{time.strftime('%Y-%m-%d')}")
    print(f"{'N':>5} {'osqp us/UAV':>12} {'batched us/UAV':>15} {'speed-up':>9} {'QP osqp':>8} {'QP batched':>11} "
          f"{'QP speed-up':>12} {'max|du|':>9} {'p99|du|':>9} {'re-solved':>14} {'fallb o/b':>10}")
    worst = []
    for n in (int(s) for s in args.sizes.split(",")):
        r = bench(n, args.steps, args.warmup, args.eps, args.max_iter)
        worst.append((n, r["worst"]))
        print(f"{n:5d} {r['t_ref']:12.1f} {r['t_bat']:15.1f} {r['t_ref'] / r['t_bat']:9.2f} {r['qp_ref']:8.1f} "
              f"{r['qp_bat']:11.1f} {r['qp_ref'] / r['qp_bat']:12.2f} {r['du_max']:9.2e} {r['du_p99']:9.2e} "
              f"{r['resolved']:6d}/{r['uav_steps']:<7d} {r['fallback'][0]:4d}/{r['fallback'][1]:<5d}",
              flush=True)

    for n, (d, k, i, sa, sb) in worst:
        print(f"# N = {n}: largest |du| {d:.3g} at step {k}, UAV {i}: osqp '{sa}' / batched '{sb}'")


if __name__ == "__main__":
    main()
