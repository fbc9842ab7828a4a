"""Simulator step time against the number of UAVs, and the fitted scaling exponent.

Random traffic at constant density (``traffic-N``: one UAV per hectare, so each UAV senses about
the same number of neighbours at any N), flown for a fixed number of steps with the method given.
Reports the median step time over the steps after a warm-up, per UAV, and the least-squares slope
of log(step time) against log(N) between the smallest and largest N (target: <= 1.1 from 100 to
3,200 UAVs). Logging is decimated (``log_every``) so that memory stays flat.

    python benchmarks/bench_sim_scaling.py [--sizes 100,200,400,800,1600,3200] [--steps 40] [--method field]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time

import numpy as np

from comparisons.methods import build_method
from fieldctl.scenario import load_scenario
from fieldctl.simulator import simulate


class StepTimer:
    """Wraps a controller to time each simulator step from one command call to the next."""

    def __init__(self, inner):
        self.inner = inner
        self.name = inner.name
        self.stamps = []

    def reset(self, scenario, rng):
        self.inner.reset(scenario, rng)

    def command(self, view):
        self.stamps.append(time.perf_counter())
        return self.inner.command(view)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,200,400,800,1600,3200")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--method", default="field")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"# simulator step time vs N: traffic-N with {args.method}, {args.steps} steps after {args.warmup} "
          f"warm-up; {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"{time.strftime('%Y-%m-%d %H:%M')}")
    print("| N | median step [ms] | p90 step [ms] | per UAV [us] | sensing edges per UAV |")
    print("|---|---|---|---|---|")
    medians = []
    for n in sizes:
        sc = load_scenario(f"traffic-{n}")
        steps = args.steps + args.warmup
        sc = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, t_max=steps * sc.simulation.dt,
                                                                      log_every=steps))
        controller, filt = build_method(args.method, sc, 0)
        timer = StepTimer(controller)
        simulate(sc, timer, filt, seed=0, method=args.method)
        dts = np.diff(timer.stamps)[args.warmup:]
        med = float(np.median(dts))
        medians.append(med)
        from fieldctl.neighbours import NeighbourGraph

        pos = np.array([u.position for u in sc.uavs])
        edges = len(NeighbourGraph.build(pos, sc.field_params.sensing_range).src) / n
        print(f"| {n} | {med * 1e3:.2f} | {np.percentile(dts, 90) * 1e3:.2f} | {med / n * 1e6:.1f} | {edges:.1f} |")
    slope = float(np.polyfit(np.log(sizes), np.log(medians), 1)[0])
    print(f"fitted exponent (log step time vs log N, N = {sizes[0]} .. {sizes[-1]}): {slope:.3f} "
          f"(target <= 1.1: {'met' if slope <= 1.1 else 'missed'})")


if __name__ == "__main__":
    main()
