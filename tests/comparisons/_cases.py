"""Encounters and checks shared by the baseline tests (tests/comparisons/test_*.py).

The checks here recompute separation by brute force over all pairs, independently of
``comparisons.metrics``, so the tests do not grade a method with the code under test.
"""

import dataclasses
import math

import numpy as np

from comparisons.methods import build_method
from fieldctl.scenario import Jitter, Scenario, SimulationSettings, UAVSpec, scenario_from_dict
from fieldctl.simulator import FilterStepReport, simulate


def two_uav_encounter(kind: str, jitter: bool = True, methods=None, altitude=100.0):
    """Two UAVs 300 m apart at 14 m/s: ``headon`` (opposite tracks) or ``crossing`` (90 degrees)."""
    a = dict(position=[-150.0, 0.0, altitude], speed=14.0, heading_deg=0.0, destination=[150.0, 0.0, altitude])
    if kind == "headon":
        b = dict(position=[150.0, 0.0, altitude], speed=14.0, heading_deg=180.0,
                 destination=[-150.0, 0.0, altitude])
    else:
        b = dict(position=[0.0, -150.0, altitude], speed=14.0, heading_deg=90.0, destination=[0.0, 150.0, altitude])
    doc = dict(name=kind, uavs=[a, b], destination_radius=15.0, simulation=dict(dt=0.05, t_max=40.0),
               field=dict(preset="gas", equilibrium_distance=20.0, sensing_range=80.0), methods=methods or {})
    sc = scenario_from_dict(doc)
    return sc if jitter else dataclasses.replace(sc, jitter=Jitter(0.0, 0.0))


def fly(method, scenario, seed=0):
    ctrl, filt = build_method(method, scenario, seed)
    return simulate(scenario, ctrl, filt, seed=seed, method=method), ctrl


def separation(log):
    """(min horizontal distance while vertically within h_pr, LoS pairs, arrived fraction)."""
    sc = log.scenario
    pos = log.states[:, :, :3]
    i, j = np.triu_indices(pos.shape[1], 1)
    dxy = np.linalg.norm(pos[:, i, :2] - pos[:, j, :2], axis=2)
    close = np.abs(pos[:, i, 2] - pos[:, j, 2]) < sc.protection_height
    min_sep = float(np.min(np.where(close, dxy, np.inf)))
    los_pairs = int(np.any(close & (dxy < sc.protection_radius), axis=0).sum())
    return min_sep, los_pairs, float(np.mean(np.isfinite(log.arrival_time)))


def planner_encounter(kind: str, method: str, short: dict, methods=None, t_max=None) -> Scenario:
    """``head-on``: two UAVs 240 m apart flying at each other; ``crossing``: four on a circle of
    radius 110 m flying to the antipodes (every pair meets near the centre)."""
    if kind == "head-on":
        uavs = (UAVSpec((-120.0, 0.0, 100.0), 15.0, 0.0, (120.0, 0.0, 100.0)),
                UAVSpec((120.0, 0.0, 100.0), 15.0, 180.0, (-120.0, 0.0, 100.0)))
    else:
        ang = np.arange(4) * math.pi / 2 + 0.1
        uavs = tuple(UAVSpec((110 * math.cos(a), 110 * math.sin(a), 100.0), 15.0, math.degrees(a + math.pi),
                             (-110 * math.cos(a), -110 * math.sin(a), 100.0)) for a in ang)
    return Scenario(name=kind, uavs=uavs, destination_radius=15.0, jitter=Jitter(0.3, 1.0),
                    simulation=SimulationSettings(dt=0.05, t_max=t_max or 20.0),
                    methods={method: dict(short, **(methods or {}))})


def min_separation(log):
    """Smallest horizontal distance between two UAVs while vertically within h_pr."""
    return separation(log)[0]


class EnvelopeAbuse:
    """A deliberately bad "filter" that drives the envelope: full thrust (UAV 0), a 90 deg/s turn
    reversed every 0.5 s (UAV 1), full pull-up (UAV 2), full push-over (UAV 3), and full
    deceleration for the UAVs in ``decelerate``; the others fly their reference."""

    def __init__(self, decelerate=()):
        self.decelerate = list(decelerate)

    def reset(self, scenario, vehicle):
        pass

    def filter(self, view, u_ref):
        u = u_ref.copy()
        u[0, 0] = 20.0
        u[1, 1] = math.radians(90.0) * (1.0 if int(view.t / 0.5) % 2 == 0 else -1.0)
        u[2, 2] = 1.0
        u[3, 2] = -1.0
        u[self.decelerate, 0] = -20.0
        z = np.zeros(len(u))
        return u, FilterStepReport(intervened=z > 0, infeasible=z > 0, fallback=z > 0, slack=z,
                                   solve_time_s=z + 1e-6)
