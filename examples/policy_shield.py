"""Evaluate a scripted policy with and without the CBF shield on circle-16, and print the table.

    python examples/policy_shield.py [OUT_DIR] [--seeds N] [--t-max SECONDS]

The policy is :func:`policies.towards_goal` (examples/policies.py), flown by the ``policy``
method (docs/rl.md) twice: as it is, and with ``shield = true``, where the CBF-QP safety filter of
``field+cbf`` may change every command before it is flown. Both go through
:func:`comparisons.runner.run_sweep` as two variants of ``circle-16`` (named
``circle-16-no-shield`` and ``circle-16-shield``) and :func:`comparisons.tables.write_tables`
writes ``table.md`` (printed), ``table.tex`` and the comparison plots to OUT_DIR (default: a fresh
temporary folder). The shield trades a little time to destination for separation.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # so that "examples.policies" imports, wherever this is started from
    sys.path.insert(0, str(ROOT))

from comparisons.runner import run_sweep  # noqa: E402 - after the path is set
from comparisons.tables import write_tables  # noqa: E402
from fieldctl.scenario import load_scenario  # noqa: E402

POLICY = "examples.policies:towards_goal"


def variants(t_max: float):
    """The two scenarios: circle-16 flown by the policy without and with the shield."""
    base = load_scenario("circle-16").with_overrides(simulation={"t_max": t_max})
    return [base.with_overrides(name=f"circle-16-{label}", methods={"policy": {"callable": POLICY, "shield": shield}})
            for label, shield in (("no-shield", False), ("shield", True))]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", nargs="?", help="output folder (default: a new temporary folder)")
    parser.add_argument("--seeds", type=int, default=2, help="seeds per variant (default 2)")
    parser.add_argument("--t-max", type=float, default=60.0, help="flight time limit [s] (default 60)")
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="fieldctl-policy-shield-"))
    run_sweep(variants(args.t_max), ["policy"], args.seeds, out, workers=1, progress=False)
    paths = write_tables(out)
    print((out / "table.md").read_text(encoding="utf-8"))
    print(f"wrote {', '.join(p.name for p in paths)} in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
