"""Draw the potential/vortex field of scenarios, without flying them (the paper's Figs. 14, 19, 24).

    python examples/field_map.py [OUT_DIR] [--scenario NAME_OR_TOML ...] [--altitude H]

For each scenario (default: the three paper experiments, whose side rules differ: none, left,
right) ``OUT_DIR/field_<name>.png`` shows the destination attraction and the obstacle repulsion
with its vortex part on a grid at the swarm's cruise altitude (:func:`fieldctl.plots.plot_field`).
The script also prints, for each obstacle, the direction of the repulsion just west of it
(upstream for a swarm flying east): the left-side rule turns it north (clockwise from the outward
normal, eq. 18), the right-side rule south. Without OUT_DIR a fresh temporary folder is used.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from fieldctl.plots import field_controller_for, field_vectors, plot_field, save_figure
from fieldctl.scenario import ScenarioError, load_scenario


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", nargs="?", help="output folder (default: a new temporary folder)")
    parser.add_argument("--scenario", action="append", help="built-in name or TOML path (repeatable)")
    parser.add_argument("--altitude", type=float, default=None, help="grid altitude [m] (default: cruise)")
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="fieldctl-field-"))
    names = args.scenario or ["paper-exp1", "paper-exp2", "paper-exp3"]
    for name in names:
        try:
            scenario = load_scenario(name)
        except ScenarioError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        ctrl = field_controller_for(scenario)
        alt = args.altitude if args.altitude is not None else float(np.median([u.position[2] for u in scenario.uavs]))
        path = save_figure(plot_field(scenario, ctrl, altitude=alt), out / f"field_{scenario.name}.png")
        rule = ctrl.params.side_rule
        for k, ob in enumerate(scenario.obstacles):
            c = np.asarray(ob.center_at(0.0), float)[:2]
            probe = field_vectors(scenario, alt, [c[0] - ob.radius - 5.0], [c[1]], ctrl).obstacle[0, 0]
            heading = np.degrees(np.arctan2(probe[1], probe[0]))
            print(f"{scenario.name}: side rule {rule}, obstacle O{k + 1} at ({c[0]:g}, {c[1]:g}): repulsion 5 m "
                  f"west of it points at {heading:.0f} deg (|F| = {np.hypot(probe[0], probe[1]):.2f} N)")
        print(f"  -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
