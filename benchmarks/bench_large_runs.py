"""Benchmark: large single runs through the command line, their wall time and peak memory.

Each scenario (default ``circle-1000``, ``traffic-2000`` and ``traffic-10000``) is flown once by
``fieldctl run SCENARIO --method METHOD --out DIR --no-progress`` in a child process, exactly as a
user runs it (the reference ``none`` run, the streamed trajectory and metrics included). Reported
per scenario: the wall time of the whole command, its peak resident memory (the child's
``ru_maxrss``), the simulation's own steps per second (from the command's last line), and from
``metrics.json`` the safety figures: LoS pairs (continuous time), the closest pair, the share of
UAVs arrived, flown envelope violations, the UAV-steps whose filter needed slack and its
fallbacks. The targets of the project for ``circle-1000`` are a peak of 1.0 GB, and for
``traffic-10000`` 30 minutes and 4 GB with 0 LoS and every UAV arrived.

The runs' folders are temporary unless ``--keep DIR`` is given. One child at a time; the first
one may compile the kernels (its last line says so). Usage::

    python benchmarks/bench_large_runs.py [--scenarios circle-1000,traffic-2000,traffic-10000]
        [--method field+cbf] [--set KEY=VALUE ...] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import machine_lines

RUN_LINE = re.compile(r"fieldctl: run: (\d+) steps in ([\d.]+) s.*?, (\d+) steps/s")


def fly(scenario: str, method: str, out: Path, overrides: list[str]) -> dict:
    """One ``fieldctl run`` in a child process; its wall time, peak memory and metrics."""
    cmd = [sys.executable, "-m", "fieldctl.cli", "run", scenario, "--method", method, "--out", str(out),
           "--no-progress", *[a for kv in overrides for a in ("--set", kv)]]
    with tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)   # this child's own rusage (its peak resident memory)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        stderr = err.read()
    if proc.returncode not in (0, 1) or not (out / "metrics.json").exists():
        raise RuntimeError(f"{scenario}: fieldctl run exited {proc.returncode}\n{stderr[-2000:]}")
    m = json.loads((out / "metrics.json").read_text())
    found = RUN_LINE.search(stderr)
    return dict(scenario=scenario, wall_s=wall, peak_gb=usage.ru_maxrss / 1e6,   # ru_maxrss: kB on Linux
                steps_per_s=float(found.group(3)) if found else float("nan"), metrics=m)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="circle-1000,traffic-2000,traffic-10000")
    ap.add_argument("--method", default="field+cbf")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--keep", default=None, help="keep each run's folder under this folder")
    args = ap.parse_args(argv)
    for line in machine_lines(("numpy", "numba", "osqp", "pyarrow")):
        print(line)
    print(f"# method {args.method}" + "".join(f", --set {kv}" for kv in args.overrides))
    print("| scenario | wall [min] | peak memory [GB] | sim steps/s | LoS pairs | closest pair [m] | arrived "
          "| envelope violations | slack UAV-steps | fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.keep) if args.keep else Path(tmp)
        for name in args.scenarios.split(","):
            r = fly(name, args.method, root / name, args.overrides)
            m = r["metrics"]
            peak = f"{r['peak_gb']:.2f}"
            print(f"| {name} | {r['wall_s'] / 60:.1f} | {peak} | {r['steps_per_s']:.0f} | {m['los_pairs']} | "
                  f"{m['min_separation_m']:.2f} | {m['arrived_fraction']:.3f} | {m['envelope_violations']} | "
                  f"{m.get('filter_infeasible')} | {m.get('filter_fallbacks')} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
