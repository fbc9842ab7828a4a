"""The built-in scenarios made in code: ``circle-N``, ``traffic-N`` and the two crossing swarms."""

from __future__ import annotations

import re

import numpy as np
from scipy.spatial import cKDTree

from ..field import FieldParams
from .model import Scenario
from .parts import ScenarioError, SimulationSettings, UAVSpec

CIRCLE_RE = re.compile(r"^circle-(\d+)$")


def circle_scenario(count: int) -> Scenario:
    """``circle-N``: N UAVs evenly on a circle at one altitude, each flying to its antipode.

    The radius is ``max(150, 6 N)`` m so that neighbours start about 37 m or more apart along the
    circle; they start at 15 m/s and cruise at the default 16 m/s (40 % up the band [10, 25] m/s),
    so every pair meets near the centre: the super-conflict.
    Destinations are per UAV (traffic, not a formation), so the field uses the ``gas`` preset.
    The destination zones (25 m) are larger than the tightest turn at V_min (17.7 m at 10 m/s and
    30 deg of bank), so a UAV that slows on its final approach cannot orbit outside its zone.
    """
    if not 2 <= count <= 100000:
        raise ScenarioError(f"circle-{count}: the number of UAVs must be between 2 and 100000, got {count}")
    radius = max(150.0, 6.0 * count)
    ang = 2.0 * np.pi * np.arange(count) / count
    alt = 100.0
    uavs = tuple(
        UAVSpec(position=(float(radius * np.cos(a)), float(radius * np.sin(a)), alt), speed=15.0,
                heading_deg=float(np.degrees(a + np.pi)),
                destination=(float(-radius * np.cos(a)), float(-radius * np.sin(a)), alt))
        for a in ang)
    t_max = 2.0 * radius / 10.0 + 120.0
    return Scenario(name=f"circle-{count}", uavs=uavs,
                    description=f"{count} UAVs on a circle of radius {radius:.0f} m flying to antipodal points",
                    destination_radius=25.0,
                    field_params=FieldParams(preset="gas", equilibrium_distance=20.0, sensing_range=80.0),
                    simulation=SimulationSettings(dt=0.05, t_max=t_max))


SWARMS_RE = re.compile(r"^swarms-(headon|90)$")
TRAFFIC_RE = re.compile(r"^traffic-(\d+)$")


def traffic_scenario(count: int) -> Scenario:
    """``traffic-N``: random traffic, N UAVs in a square airspace at constant density.

    The square's side is ``100 sqrt(N)`` m (one UAV per hectare), altitudes 80-120 m; each UAV
    flies to a random point of the square at least 40 % of the side away. Positions are drawn
    from a fixed generator (the scenario is the same every time; the run seed jitters it) and
    kept at least 20 m apart. Per-UAV destinations: the ``gas`` preset, as in ``circle-N``.
    """
    if not 2 <= count <= 100000:
        raise ScenarioError(f"traffic-{count}: the number of UAVs must be between 2 and 100000, got {count}")
    rng = np.random.default_rng(20261214 + count)
    side = 100.0 * np.sqrt(count)
    pos = rng.uniform(0.0, side, (count, 2))
    for _ in range(50):  # push apart the few that start closer than 20 m
        pairs = cKDTree(pos).query_pairs(20.0, output_type="ndarray")
        if len(pairs) == 0:
            break
        pos[pairs[:, 1]] = rng.uniform(0.0, side, (len(pairs), 2))
    dest = rng.uniform(0.0, side, (count, 2))
    far = np.linalg.norm(dest - pos, axis=1) < 0.4 * side
    while far.any():
        dest[far] = rng.uniform(0.0, side, (int(far.sum()), 2))
        far = np.linalg.norm(dest - pos, axis=1) < 0.4 * side
    alt = rng.uniform(80.0, 120.0, count)
    heading = np.degrees(np.arctan2(dest[:, 1] - pos[:, 1], dest[:, 0] - pos[:, 0]))
    uavs = tuple(UAVSpec(position=(float(p[0]), float(p[1]), float(h)), speed=15.0, heading_deg=float(hd),
                         destination=(float(d[0]), float(d[1]), float(h)))
                 for p, d, h, hd in zip(pos, dest, alt, heading))
    longest = float(np.max(np.linalg.norm(dest - pos, axis=1)))
    return Scenario(name=f"traffic-{count}", uavs=uavs, destination_radius=25.0,
                    description=f"{count} UAVs of random traffic in a {side:.0f} m square airspace",
                    field_params=FieldParams(preset="gas", equilibrium_distance=20.0, sensing_range=80.0),
                    simulation=SimulationSettings(dt=0.1, t_max=longest / 10.0 + 120.0))


def two_swarms(kind: str) -> Scenario:
    """``swarms-headon`` / ``swarms-90``: two swarms of 8 crossing head-on or at 90 degrees.

    Each swarm starts as a 4 x 2 block at the equilibrium spacing (14 m), 300 m from the common
    crossing point, and flies to a zone 300 m beyond it. The field is ``solid`` within a swarm;
    between swarms the UAVs repel without attraction (:meth:`fieldctl.field.FieldController.reset`).
    """
    spacing = 14.0
    block = np.array([(dx, dy) for dx in (-1.5, -0.5, 0.5, 1.5) for dy in (-0.5, 0.5)]) * spacing
    angles = (0.0, np.pi) if kind == "headon" else (0.0, np.pi / 2)
    uavs = []
    for swarm, ang in enumerate(angles):
        fwd = np.array([np.cos(ang), np.sin(ang)])
        left = np.array([-fwd[1], fwd[0]])
        centre = -300.0 * fwd
        dest = 300.0 * fwd
        for bx, by in block:
            p = centre + bx * fwd + by * left
            uavs.append(UAVSpec(position=(float(p[0]), float(p[1]), 80.0), speed=12.0,
                                heading_deg=float(np.degrees(ang)), destination=(float(dest[0]), float(dest[1]), 80.0),
                                swarm=swarm))
    label = "head-on" if kind == "headon" else "at 90 degrees"
    return Scenario(name=f"swarms-{kind}", uavs=tuple(uavs), destination_radius=30.0,
                    description=f"two swarms of 8 crossing {label}, each to its own destination zone",
                    field_params=FieldParams(preset="solid", equilibrium_distance=spacing, cruise_speed=12.0),
                    simulation=SimulationSettings(dt=0.1, t_max=150.0), cruise_speed=12.0)
