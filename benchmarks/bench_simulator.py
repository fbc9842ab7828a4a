"""Simulator speed: ``paper-exp1`` end to end with the field, simulated seconds per wall second.

Target (issue 2): at least 300x faster than real time on one core. Prints the median and the
spread over repeated runs (the machine is shared: quote the median), and the per-step cost.

    python benchmarks/bench_simulator.py [--repeats 9] [--scenario paper-exp1] [--method field]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from comparisons.methods import build_method
from fieldctl.scenario import load_scenario
from fieldctl.simulator import simulate


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--scenario", default="paper-exp1")
    ap.add_argument("--method", default="field")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    walls, cpus = [], []
    for r in range(args.repeats):
        controller, filt = build_method(args.method, sc, 0)
        w0, c0 = time.perf_counter(), time.process_time()
        log = simulate(sc, controller, filt, seed=0, method=args.method)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    sim_s = float(log.t[-1])
    walls, cpus = np.array(walls), np.array(cpus)
    print(f"# {args.scenario} / {args.method}: {sc.count} UAVs, dt {sc.simulation.dt} s, {log.steps} steps, "
          f"{sim_s:.1f} s simulated; {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print("| figure | median | min | max |")
    print("|---|---|---|---|")
    print(f"| wall time per run [s] | {np.median(walls):.3f} | {walls.min():.3f} | {walls.max():.3f} |")
    print(f"| x real time (wall) | {sim_s / np.median(walls):.0f} | {sim_s / walls.max():.0f} | {sim_s / walls.min():.0f} |")
    print(f"| x real time (CPU time) | {sim_s / np.median(cpus):.0f} | {sim_s / cpus.max():.0f} | {sim_s / cpus.min():.0f} |")
    print(f"| wall per step [us] | {np.median(walls) / log.steps * 1e6:.0f} | {walls.min() / log.steps * 1e6:.0f} | "
          f"{walls.max() / log.steps * 1e6:.0f} |")
    print(f"target: >= 300x real time; median {'meets' if sim_s / np.median(walls) >= 300 else 'misses'} it")


if __name__ == "__main__":
    main()
