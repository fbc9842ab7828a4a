"""The referee against an independent check of what a run wrote.

For every method on ``circle-8``, ``circle-16`` and ``paper-exp1..3`` (seed 0), the separation
metrics of ``metrics.json`` are compared with a check of ``trajectory.csv`` written here from
scratch: every pair at 33 evenly spaced points of every interval between two rows, positions
linear in between. The referee judges the same motion exactly, so it may find more (a pass
between two of the check's points) but never less: its ``los_pairs`` is at least the check's and
its ``min_separation_m`` at most the check's closest approach.
"""

import json
import math

import numpy as np
import pytest

from comparisons.runner import run_one
from fieldctl.output import read_trajectory_csv, write_trajectory_csv

SCENARIOS = ("circle-8", "circle-16", "paper-exp1", "paper-exp2", "paper-exp3")
FAST = ("none", "field", "field+cbf", "cbf", "mvp", "tcas", "orca")
PLANNERS = ("nlp", "milp")


def between_sample_check(columns: dict, n: int, r_pr: float, h_pr: float, points: int = 33):
    """(LoS pairs, closest co-altitude horizontal distance) of a trajectory table, by brute force."""
    t = np.unique(columns["t"])
    k = len(t)
    order = np.lexsort((columns["uav"], columns["t"]))
    pos = np.stack([columns[c][order] for c in ("x", "y", "h")], axis=1).reshape(k, n, 3)
    i, j = np.triu_indices(n, 1)
    rel = pos[:, j] - pos[:, i]  # (K, P, 3)
    r0, r1 = rel[:-1], rel[1:]
    los = np.zeros(len(i), bool)
    closest = math.inf
    for f in np.linspace(0.0, 1.0, points):
        d = r0 + f * (r1 - r0)
        dxy = np.hypot(d[..., 0], d[..., 1])
        co = np.abs(d[..., 2]) < h_pr
        if co.any():
            closest = min(closest, float(dxy[co].min()))
        los |= np.any(co & (dxy < r_pr), axis=0)
    return int(los.sum()), closest


def referee_case(tmp_path, scenario: str, method: str):
    log, metrics = run_one(scenario, method, 0, reference=False)
    assert metrics["error"] is None, metrics["error"]
    path = write_trajectory_csv(log, tmp_path / "trajectory.csv")
    sc = log.scenario
    n_los, closest = between_sample_check(read_trajectory_csv(path), sc.count, sc.protection_radius,
                                          sc.protection_height)
    doc = json.loads(json.dumps(metrics, default=float))
    assert doc["los_pairs"] >= n_los
    if math.isfinite(closest):
        # the file keeps 10 significant digits: allow its rounding, nothing more
        assert doc["min_separation_m"] <= closest + 1e-5
    return doc, n_los, closest


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("method", FAST)
def test_referee_never_sees_less_than_the_file_shows(tmp_path, scenario, method):
    referee_case(tmp_path, scenario, method)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", [s if s == "circle-8" else pytest.param(s, marks=pytest.mark.long)
                                      for s in SCENARIOS])
@pytest.mark.parametrize("method", PLANNERS)
def test_referee_on_the_planners(tmp_path, scenario, method):
    """circle-8 in the suite; every scenario with ``-m long`` (minutes of solver time)."""
    referee_case(tmp_path, scenario, method)
