"""Build a scenario from a TOML text, fly it with the field controller, print a few numbers.

    python examples/custom_scenario.py [OUT_DIR]

Six UAVs in a solid swarm with the right-side rule fly east past a polygonal restricted area
(a prism), a low building they may overfly, and a bad-weather cell drifting north. The TOML
below uses the schema of docs/scenarios.md; ``scenario_from_dict`` validates
it exactly as ``fieldctl run my.toml`` would. Three figures of :mod:`fieldctl.plots` go to OUT_DIR
(default: a fresh temporary folder): ``trajectories_2d.png``, ``trajectories_3d.png`` and
``summary.png`` (``save_run_figures`` would write them all).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser from PyPI
    import tomli as tomllib

import numpy as np

from fieldctl.plots import (field_controller_for, pair_distances, plot_summary, plot_trajectories_2d,
                            plot_trajectories_3d, save_figure)
from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import simulate

SCENARIO_TOML = """
name = "custom-restricted-area"
description = "Six UAVs past a restricted area, a low building and a drifting weather cell"

[simulation]
dt = 0.05
t_max = 90.0

[separation]
protection_radius = 3.0
protection_height = 3.0

[envelope]
v_min = 10.0
v_max = 25.0
bank_max_deg = 35.0

[field]
preset = "solid"
side_rule = "right"
equilibrium_distance = 8.0

[destination]
center = [700.0, 40.0, 60.0]
radius = 30.0

[[obstacles]]
type = "prism"
vertices = [[200.0, -30.0], [260.0, -20.0], [250.0, 25.0], [210.0, 15.0]]
height = 150.0

[[obstacles]]
type = "cylinder"
center = [420.0, 20.0]
radius = 10.0
height = 45.0

[[obstacles]]
type = "cylinder"
center = [560.0, -40.0]
radius = 15.0
height = 200.0
velocity = [0.0, 1.0]

[[uavs]]
position = [0.0, 0.0, 60.0]
speed = 15.0

[[uavs]]
position = [-10.0, 12.0, 60.0]
speed = 15.0

[[uavs]]
position = [-10.0, -12.0, 60.0]
speed = 15.0

[[uavs]]
position = [-22.0, 0.0, 60.0]
speed = 15.0

[[uavs]]
position = [-22.0, 20.0, 60.0]
speed = 15.0

[[uavs]]
position = [-22.0, -20.0, 60.0]
speed = 15.0
"""


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", nargs="?", help="output folder (default: a new temporary folder)")
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="fieldctl-custom-"))
    scenario = scenario_from_dict(tomllib.loads(SCENARIO_TOML), "custom_scenario.py")
    log = simulate(scenario, field_controller_for(scenario), seed=0, method="field")
    _, _, dh, dv = pair_distances(log)
    level = np.where(dv < scenario.protection_height, dh, np.inf)
    arrived = np.isfinite(log.arrival_time)
    print(f"{scenario.name}: {scenario.count} UAVs, {len(scenario.obstacles)} obstacles, flown for {log.t[-1]:.1f} s "
          f"({log.steps} steps, {log.wall_time_s:.2f} s wall)")
    print(f"  arrived: {np.count_nonzero(arrived)}/{scenario.count}"
          + (f", last at t = {np.nanmax(log.arrival_time):.1f} s" if arrived.any() else ""))
    print(f"  closest pair within h_pr vertically: {level.min():.2f} m (protection radius "
          f"{scenario.protection_radius:g} m)")
    print(f"  altitude range flown: {log.states[:, :, 2].min():.1f} to {log.states[:, :, 2].max():.1f} m")
    for name, make in (("trajectories_2d", plot_trajectories_2d), ("trajectories_3d", plot_trajectories_3d),
                       ("summary", plot_summary)):
        print(f"  wrote {save_figure(make(log), out / f'{name}.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
