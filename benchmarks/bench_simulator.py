"""Simulator speed: ``paper-exp1`` end to end with the field, simulated seconds per wall second.

Target: at least 300x faster than real time on one core. Prints the median and the
spread over repeated runs (the machine is shared: quote the median), and the per-step cost.
``--stages`` adds, in extra runs after the timed ones, the median cost per step of each stage
(each stage's function wrapped in a timer, so these runs are slower than the timed ones; a stage
includes the stages indented under it).

    python benchmarks/bench_simulator.py [--repeats 9] [--scenario paper-exp1] [--method field] [--stages]
                                         [--t-max SECONDS] [--solver NAME]

``--t-max`` shortens the run (large swarms: ``--scenario circle-1000 --method field+cbf --t-max 5
--stages`` gives the share of the continuous-time separation check in a step at N = 1,000).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import platform
import time
from contextlib import ExitStack

import numpy as np

from comparisons.methods import build_method
from fieldctl.scenario import load_scenario
from fieldctl.simulator import simulate


# (label, depth, module, class, methods): the stages of a step, wrapped in timers by --stages (the
# first of the methods the class defines: the field's resultant calls _obstacle_forces where it has one).
STAGES = (
    ("neighbour graph (NeighbourGraph.build)", 0, "fieldctl.neighbours", "NeighbourGraph", ("build",)),
    ("controller.command", 0, None, None, ("command",)),
    ("neighbour forces", 1, "fieldctl.field", "FieldController", ("neighbour_forces",)),
    ("obstacle forces", 1, "fieldctl.field", "FieldController", ("_obstacle_forces", "obstacle_forces")),
    ("destination forces", 1, "fieldctl.field", "FieldController", ("destination_forces",)),
    ("autopilot.rates", 0, "fieldctl.autopilot", "FixedWingAutopilot", ("rates",)),
    ("safety filter", 0, None, None, ("filter",)),
    ("vehicle.controls_for_rates", 0, "fieldctl.vehicle", "FixedWing", ("controls_for_rates",)),
    ("vehicle.step (RK4, eq. 1)", 0, "fieldctl.vehicle", "FixedWing", ("step",)),
    ("continuous-time separation (SeparationMonitor.update)", 0, "fieldctl.separation", "SeparationMonitor",
     ("update",)),
)


class _Timed:
    """Wraps one method of a class (or one instance's method) and adds up its wall time."""

    def __init__(self, owner, name: str, stack: ExitStack):
        self.total = 0.0
        if isinstance(owner, type):
            raw = owner.__dict__[name]
            if isinstance(raw, (classmethod, staticmethod)):
                fn = raw.__func__
                wrap = type(raw)(self._wrap(fn))
            else:
                wrap = self._wrap(raw)
            setattr(owner, name, wrap)
            stack.callback(setattr, owner, name, raw)
        else:
            setattr(owner, name, self._wrap(getattr(owner, name)))
            stack.callback(delattr, owner, name)

    def _wrap(self, fn):
        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.total += time.perf_counter() - t0
        return timed


def stage_breakdown(sc, method: str, repeats: int) -> None:
    """Median cost per step [us] of each stage of :data:`STAGES`, over ``repeats`` extra runs."""
    rows = {label: [] for label, *_ in STAGES}
    totals, steps = [], 1
    for _ in range(repeats):
        controller, filt = build_method(method, sc, 0)
        with ExitStack() as stack:
            timers = {}
            for label, _depth, module, cls, names in STAGES:
                if module is None:
                    owner = controller if names[0] == "command" else filt
                    name = names[0]
                    if owner is None:
                        continue
                else:
                    owner = getattr(importlib.import_module(module), cls)
                    name = next((m for m in names if m in owner.__dict__), None)
                    if name is None:
                        continue
                timers[label] = _Timed(owner, name, stack)
            w0 = time.perf_counter()
            log = simulate(sc, controller, filt, seed=0, method=method)
            totals.append(time.perf_counter() - w0)
        steps = log.steps
        for label, tm in timers.items():
            rows[label].append(tm.total)
    def per(xs):
        return np.median(xs) / steps * 1e6

    print(f"\n# stages (median over {repeats} instrumented runs), us per step; a stage includes those under it")
    print("| stage | us/step |")
    print("|---|---|")
    top = 0.0
    for label, depth, *_ in STAGES:
        if rows[label]:
            print(f"| {'- ' * depth}{label} | {per(rows[label]):.1f} |")
            if depth == 0:
                top += np.median(rows[label])
    print(f"| rest of the step (simulator loop, logging, timers) | {(np.median(totals) - top) / steps * 1e6:.1f} |")
    print(f"| whole step (instrumented) | {per(totals):.1f} |")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--scenario", default="paper-exp1")
    ap.add_argument("--method", default="field")
    ap.add_argument("--stages", action="store_true", help="add a per-stage breakdown (extra, instrumented runs)")
    ap.add_argument("--t-max", type=float, default=None, help="simulated seconds per run (default: the scenario's)")
    ap.add_argument("--solver", default=None,
                    help="the safety filter's QP solver ([methods.cbf] solver; default: the filter's, active-set)")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    if args.solver is not None:
        sc = sc.with_overrides(methods={**sc.methods, "cbf": {**sc.methods.get("cbf", {}), "solver": args.solver}})
    if args.t_max is not None:
        sc = sc.with_overrides(simulation=dataclasses.replace(sc.simulation, t_max=args.t_max))
    walls, cpus = [], []
    for _ in range(args.repeats):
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
    print(f"| x real time (wall) | {sim_s / np.median(walls):.0f} | {sim_s / walls.max():.0f} | "
          f"{sim_s / walls.min():.0f} |")
    print(f"| x real time (CPU time) | {sim_s / np.median(cpus):.0f} | {sim_s / cpus.max():.0f} | "
          f"{sim_s / cpus.min():.0f} |")
    print(f"| wall per step [us] | {np.median(walls) / log.steps * 1e6:.0f} | {walls.min() / log.steps * 1e6:.0f} | "
          f"{walls.max() / log.steps * 1e6:.0f} |")
    print(f"target: >= 300x real time; median {'meets' if sim_s / np.median(walls) >= 300 else 'misses'} it")
    if args.stages:
        stage_breakdown(sc, args.method, args.repeats)


if __name__ == "__main__":
    main()
