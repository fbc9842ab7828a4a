"""Speed of the PettingZoo environment (comparisons.rl.make_env): environment steps per second.

    python benchmarks/bench_env.py [--sizes 16,256] [--steps 200] [--repeats 5] [--shield]

For each swarm size N, ``circle-N`` is reset and stepped ``--steps`` times with every live agent
commanding the scripted ``towards_goal``-like action (straight at its destination at 16 m/s,
computed from the observation batch, as a policy would), the whole step through the PettingZoo
API: dicts of actions in, the five dicts out. One repeat is timed per run after a warm-up
(numba's compiled kernels loaded); the table gives the median over ``--repeats`` and the range
(the machine is shared: quote the median), the per-step cost and the agent-steps per second.
``--shield`` flies every action through the CBF-QP filter as well.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from _common import machine_lines  # benchmarks/_common.py, beside this script
from comparisons.rl import make_env
from fieldctl.scenario import load_scenario


def scripted(batch: np.ndarray) -> np.ndarray:
    """Straight at the destination at 16 m/s (columns 8:12 of the observation layout)."""
    return batch[:, 8:11] / np.maximum(batch[:, 11:12], 1e-6) * 16.0


def time_run(env, steps: int, seed: int) -> tuple[float, int, int]:
    """(wall seconds, steps made, agent-steps made) of one episode of at most ``steps`` steps."""
    obs, _ = env.reset(seed=seed)
    made = agent_steps = 0
    start = time.perf_counter()
    while env.agents and made < steps:
        names = env.agents
        actions = dict(zip(names, scripted(np.stack([obs[a] for a in names]))))
        obs, *_ = env.step(actions)
        made += 1
        agent_steps += len(names)
    return time.perf_counter() - start, made, agent_steps


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="16,256", help="swarm sizes N (circle-N), comma separated")
    parser.add_argument("--steps", type=int, default=200, help="steps per timed run (default 200)")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per size (default 5)")
    parser.add_argument("--shield", action="store_true", help="through the CBF-QP safety filter too")
    args = parser.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    print("\n".join(machine_lines(("fieldctl", "numpy", "scipy", "numba", "gymnasium", "pettingzoo"))))
    print(f"# {args.steps} steps per run, median of {args.repeats} runs after a warm-up; "
          f"shield {'on' if args.shield else 'off'}")
    print("| N | steps/s (median) | steps/s (min .. max) | ms/step | agent-steps/s |")
    print("|---|---|---|---|---|")
    for n in sizes:
        env = make_env(load_scenario(f"circle-{n}"), shield=args.shield)
        time_run(env, min(args.steps, 20), 0)  # warm-up: numba's cached kernels, the first k-d tree
        rates, agent_rates = [], []
        for r in range(args.repeats):
            wall, made, agent_steps = time_run(env, args.steps, r)
            rates.append(made / wall)
            agent_rates.append(agent_steps / wall)
        med = float(np.median(rates))
        print(f"| {n} | {med:.0f} | {min(rates):.0f} .. {max(rates):.0f} | {1000.0 / med:.2f} | "
              f"{float(np.median(agent_rates)):.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
