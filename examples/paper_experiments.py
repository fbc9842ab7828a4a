"""Fly the paper's three experiments with the field controller and save their figures.

    python examples/paper_experiments.py [OUT_DIR] [--gif] [--t-max SECONDS] [--seed S] [--only NAME ...]

For each of ``paper-exp1`` (liquid swarm, no side rule), ``paper-exp2`` (solid, left-side rule)
and ``paper-exp3`` (solid, right-side rule, obstacles of different heights) the fixed-wing swarm
is flown once and ``OUT_DIR/<experiment>/`` receives the figures of :mod:`fieldctl.plots`
(``field.png``, ``trajectories_2d.png``, ``trajectories_3d.png``, ``speed.png``, ``heading.png``,
``separation.png``, ``bank.png``, ``climb_rate.png``, ``summary.png``; ``flight.gif`` with
``--gif``). One line per experiment reports the time at which the last UAV reached the
destination zone (the paper reports 1650 s, 1550 s and 1500 s for its own, unpublished,
coordinates and time scale), the smallest separation between UAVs within h_pr vertically and
the smallest obstacle clearance (negative: inside an obstacle). Without OUT_DIR a fresh
temporary folder is used and printed. Runs headless (Agg canvas, no window).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fieldctl.obstacles import obstacle_distances
from fieldctl.plots import field_controller_for, pair_distances, save_run_figures
from fieldctl.scenario import load_scenario
from fieldctl.simulator import simulate

EXPERIMENTS = ("paper-exp1", "paper-exp2", "paper-exp3")
PAPER_TIMES_S = {"paper-exp1": 1650.0, "paper-exp2": 1550.0, "paper-exp3": 1500.0}


def summarize(log) -> dict:
    """A few numbers of a run: last arrival, closest same-level pair, closest obstacle approach."""
    sc = log.scenario
    _, _, dh, dv = pair_distances(log)
    level = np.where(dv < sc.protection_height, dh, np.inf)
    min_sep = float(level.min()) if np.isfinite(level).any() else float("nan")
    if sc.obstacles:
        dist, _ = obstacle_distances(sc.obstacles, log.states[:, :, :3].reshape(-1, 3))
        clearance = float(dist.min())
    else:
        clearance = float("inf")
    arrival = log.arrival_time
    return {
        "arrived": int(np.count_nonzero(np.isfinite(arrival))),
        "count": log.count,
        "time_to_destination_s": float(np.nanmax(arrival)) if np.isfinite(arrival).all() else float("nan"),
        "min_separation_m": min_sep,
        "min_obstacle_clearance_m": clearance,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", nargs="?", help="output folder (default: a new temporary folder)")
    parser.add_argument("--gif", action="store_true", help="also write flight.gif (slower)")
    parser.add_argument("--t-max", type=float, default=None, help="shorten each flight to this many seconds")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", action="append", choices=EXPERIMENTS, help="fly only this experiment (repeatable)")
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="fieldctl-paper-"))
    out.mkdir(parents=True, exist_ok=True)
    for name in args.only or EXPERIMENTS:
        scenario = load_scenario(name)
        if args.t_max is not None:
            scenario = dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation,
                                                                                    t_max=args.t_max))
        t0 = time.perf_counter()
        log = simulate(scenario, field_controller_for(scenario), seed=args.seed, method="field")
        t1 = time.perf_counter()
        files = save_run_figures(log, out / name, animate=args.gif)
        t2 = time.perf_counter()
        s = summarize(log)
        print(f"{name}: {s['arrived']}/{s['count']} arrived, time to destination "
              f"{s['time_to_destination_s']:.1f} s (paper: {PAPER_TIMES_S[name]:.0f} s, other coordinates), "
              f"min separation {s['min_separation_m']:.2f} m, min obstacle clearance "
              f"{s['min_obstacle_clearance_m']:.2f} m; flown in {t1 - t0:.1f} s, {len(files)} figures in "
              f"{t2 - t1:.1f} s" + (f"; error: {log.error}" if log.error else ""))
    print(f"figures in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
