"""Benchmark of the CBF-QP safety filter: solve time per UAV per step, and the filter's overhead.

For each swarm size (default 8, 64, 512) a random traffic scenario is flown with the ``cbf``
method (go-to-goal through the filter) for a fixed number of steps: UAVs spread uniformly over a
square with about one UAV per ``spacing`` x ``spacing`` m, random headings and destinations
across the square, so that most UAVs sense several neighbours and many of their QPs have active
rows. Reported per size:

* ``solve p50 / p99``: the per-UAV QP time of the filter's reports (``solve_time_s``: OSQP's
  in-place update and warm-started solve of that UAV, as the filter runs it), over every
  UAV-step;
* ``step``: the wall time of the whole ``filter()`` call per step (barrier rows for every UAV,
  the QPs, the fallback, the report), and per UAV; the benchmark's own copying of the QPs for
  the replay below is timed and taken out;
* ``QP loop``: the wall time of the filter's loop over the per-UAV solvers (its share of the step);
* ``bare``: the same QPs replayed on fresh per-UAV OSQP solvers in the same order (so the warm
  starts match), set up as the filter's and handed the same equilibrated data, timing only the
  calls any user of OSQP makes per QP: update the data in place, solve, read the solution;
  ``bare solve`` times only ``solve()`` (no cold retry in either);
* ``ratio``: the whole step over the bare update-and-solve (target: within 1.5x), and over the
  bare solve alone;
* ``ratio/in-step``: the whole step over the same OSQP calls timed inside that step (the sum of
  the step's ``solve_time_s``). The replay above runs its solvers back to back, with their
  data in cache; inside a simulation every step's solves start after the rest of the step has
  run, and at N = 8 they take about a fifth longer on the same QPs. This ratio compares the
  step with its own solves, so it is the filter's overhead alone.

Step, loop and bare times are medians over the steps (the machine may be shared: a median is
less sensitive to the process being preempted than a mean).

Runs on one core in one process. Usage::

    python benchmarks/bench_filter.py [--sizes 8,64,512] [--steps 60] [--solver osqp]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import Simulator
from comparisons.methods import build_method


def traffic_scenario(count: int, spacing: float = 35.0, steps: int = 60, seed: int = 1):
    """Random traffic: ``count`` UAVs over a square of side ``spacing * sqrt(count)``."""
    rng = np.random.default_rng(seed)
    side = spacing * np.sqrt(count)
    pos = rng.uniform(0.0, side, (count, 2))
    dest = rng.uniform(0.0, side, (count, 2))
    far = np.linalg.norm(dest - pos, axis=1) < 0.3 * side
    dest[far] = side - pos[far]
    uavs = [dict(position=[float(p[0]), float(p[1]), float(100.0 + rng.uniform(-3.0, 3.0))], speed=15.0,
                 heading_deg=float(np.degrees(np.arctan2(d[1] - p[1], d[0] - p[0]))),
                 destination=[float(d[0]), float(d[1]), 100.0]) for p, d in zip(pos, dest)]
    doc = dict(name=f"traffic-{count}", uavs=uavs, destination_radius=10.0,
               field=dict(preset="gas", equilibrium_distance=20.0, sensing_range=80.0),
               simulation=dict(dt=0.05, t_max=steps * 0.05), jitter=dict(position_std=0.0, heading_std_deg=0.0))
    return scenario_from_dict(doc, f"traffic-{count}")


def replay_bare(bank, count, records):
    """Replay recorded QPs on fresh per-UAV OSQP solvers; returns per-step (update+solve, solve) times.

    The solvers are set up as the filter's ``bank`` sets up its own; the records are the data the
    filter handed the bank, which is what OSQP is handed (equilibrated; :meth:`OSQPBank.solver_data`).
    """
    raw = [bank.new_solver()._solver for _ in range(count)]
    clock = time.perf_counter
    full, solve_only = [], []
    for idx, q, lo, up, ax in records:
        t_full = t_solve = 0.0
        for r in range(len(idx)):
            s = raw[idx[r]]
            t0 = clock()
            s.update_data_vec(q=q[r], l=lo[r], u=up[r])
            s.update_data_mat(P_x=None, P_i=None, A_x=ax[r], A_i=None)
            t1 = clock()
            s.solve()
            t2 = clock()
            _ = s.solution.x  # reading the solution out is part of the timed call
            t3 = clock()
            t_full += t3 - t0
            t_solve += t2 - t1
        full.append(t_full)
        solve_only.append(t_solve)
    return np.array(full), np.array(solve_only)


def bench(count: int, steps: int, solver: str):
    sc = traffic_scenario(count, steps=steps)
    sc = sc.with_overrides(methods={"cbf": {"solver": solver}})
    controller, filt = build_method("cbf", sc)
    step_times, records, loop_times = [], [], []
    inner = filt.filter

    copying = [0.0]

    def timed(view, u_ref):
        copying[0] = 0.0
        t0 = time.perf_counter()
        out = inner(view, u_ref)
        # the recording below is the benchmark's, not the filter's: its copies are taken out
        step_times.append(time.perf_counter() - t0 - copying[0])
        return out

    filt.filter = timed
    sim = Simulator(sc, controller, filt, seed=0, method="cbf")
    orig_reset = filt.reset

    def reset(scenario, vehicle):
        orig_reset(scenario, vehicle)
        bank = filt.bank
        solve = bank.solve

        def recording(idx, q, lower, upper, data):
            t_copy = time.perf_counter()
            records.append((np.array(idx), q.copy(), lower.copy(), upper.copy(), np.array(data, copy=True)))
            copying[0] += time.perf_counter() - t_copy
            t0 = time.perf_counter()
            out = solve(idx, q, lower, upper, data)
            loop_times.append(time.perf_counter() - t0)
            return out

        bank.solve = recording

    filt.reset = reset
    log = sim.run()
    rep = log.filter_reports
    st = rep["solve_time_s"]
    per_uav = st[st > 0] * 1e6
    step = np.array(step_times)
    out = dict(count=count, steps=len(step), solve_p50=np.percentile(per_uav, 50), solve_p99=np.percentile(per_uav, 99),
               step_ms=np.median(step) * 1e3, step_per_uav_us=np.median(step) / count * 1e6,
               loop_ms=np.median(loop_times) * 1e3,
               intervened=float(rep["intervened"].mean()), infeasible=float(rep["infeasible"].mean()),
               fallback=int(rep["fallback"].sum()))
    if solver == "osqp":
        full, solve_only = replay_bare(filt.bank, count, records)
        out["bare_ms"] = np.median(full) * 1e3
        out["bare_solve_ms"] = np.median(solve_only) * 1e3
        out["ratio"] = np.median(step) / np.median(full)
        out["ratio_solve"] = np.median(step) / np.median(solve_only)
    out["ratio_in_step"] = np.median(step) / np.median(st.sum(axis=1))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="8,64,512")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--solver", default="osqp")
    args = ap.parse_args(argv)
    import osqp
    import qpsolvers

    print(f"# bench_filter: {platform.platform()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}, osqp {osqp.__version__}, qpsolvers {qpsolvers.__version__}, "
          f"solver {args.solver}, {args.steps} steps, {time.strftime('%Y-%m-%d')}")
    head = (f"{'N':>5} {'solve p50 us':>13} {'solve p99 us':>13} {'step ms':>9} {'step/UAV us':>12} "
            f"{'QP loop ms':>11} {'bare ms':>8} {'bare solve ms':>14} {'ratio':>6} {'ratio/solve':>12} "
            f"{'ratio/in-step':>14} {'interv':>7} {'infeas':>7} {'fallb':>6}")
    print(head)
    for n in (int(s) for s in args.sizes.split(",")):
        r = bench(n, args.steps, args.solver)
        bare = (f"{r['bare_ms']:8.2f} {r['bare_solve_ms']:14.2f} {r['ratio']:6.2f} {r['ratio_solve']:12.2f}"
                if "ratio" in r else f"{'-':>8} {'-':>14} {'-':>6} {'-':>12}")
        print(f"{n:5d} {r['solve_p50']:13.1f} {r['solve_p99']:13.1f} {r['step_ms']:9.2f} "
              f"{r['step_per_uav_us']:12.1f} {r['loop_ms']:11.2f} {bare} {r['ratio_in_step']:14.2f} "
              f"{100 * r['intervened']:6.1f}% {100 * r['infeasible']:6.1f}% {r['fallback']:6d}", flush=True)


if __name__ == "__main__":
    main()
