"""Scripted policies for the ``policy`` method and the environments of :mod:`comparisons.rl`.

    python examples/policies.py [OUT_DIR]

A policy is a function from a batch of observation rows (N, obs_dim), float32, in the layout of
docs/rl.md, to desired inertial velocities (N, 3) [m/s]. :func:`towards_goal` is a hand-written
numpy stand-in for a trained network: fly at cruise speed towards the destination, slowing on
the final approach, and steer away from heard neighbours closer than a few protection radii.
Use it as ``--set methods.policy.callable=examples.policies:towards_goal`` (from the repository
root; see docs/rl.md). Run as a script, it flies ``circle-8`` with it through the PettingZoo
environment and writes the tracks to ``OUT_DIR/policy_tracks.png``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

CRUISE_SPEED = 16.0
"""Commanded speed [m/s] away from the destination (inside the default 10-25 m/s band)."""
APPROACH_RADIUS = 60.0
"""Within this distance of the destination the speed scales down with it (to the band's floor)."""
AVOID_RADIUS = 15.0
"""Heard neighbours closer than this [m] push the command away from them."""
AVOID_GAIN = 12.0
"""Speed [m/s] of the push away from a neighbour at zero distance (fading to 0 at AVOID_RADIUS)."""


def towards_goal(obs: np.ndarray) -> np.ndarray:
    """Desired velocities (N, 3): towards the destination, pushed away from close heard neighbours.

    Parameters
    ----------
    obs : ndarray (N, obs_dim)
        Observation rows: columns 8:11 the destination relative to the UAV, column 11 its
        distance, then neighbour slots of 8 from column 14 (dx, dy, dz, dvx, dvy, dvz, age,
        valid); their number K follows from ``obs_dim`` and the default 4 obstacle slots.

    Returns
    -------
    ndarray (N, 3)

    Examples
    --------
    >>> obs = np.zeros((1, 110), np.float32)
    >>> obs[0, 8:12] = [100.0, 0.0, 0.0, 100.0]
    >>> towards_goal(obs).round(1).tolist()
    [[16.0, 0.0, 0.0]]
    """
    obs = np.asarray(obs, float)
    n, dim = obs.shape
    to_dest, dist = obs[:, 8:11], np.maximum(obs[:, 11], 1e-6)
    speed = CRUISE_SPEED * np.minimum(1.0, dist / APPROACH_RADIUS)
    v = to_dest / dist[:, None] * speed[:, None]
    k = max((dim - 14 - 8 * 4) // 8, 0)  # neighbour slots, for the default 4 obstacle slots
    if k:
        nb = obs[:, 14:14 + 8 * k].reshape(n, k, 8)
        rel, valid = nb[..., 0:3], nb[..., 7] > 0.5
        d = np.maximum(np.linalg.norm(rel, axis=2), 1e-6)
        push = np.where(valid & (d < AVOID_RADIUS), AVOID_GAIN * (1.0 - d / AVOID_RADIUS), 0.0)
        away = -(rel / d[..., None]) * push[..., None]
        away[..., 2] *= 0.3  # mostly sideways: climbing is slow for a fixed-wing
        v = v + away.sum(axis=1)
    return v


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", nargs="?", help="output folder (default: a new temporary folder)")
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="fieldctl-policies-"))
    out.mkdir(parents=True, exist_ok=True)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from comparisons.rl import make_env

    env = make_env("circle-8", seed=0)
    obs, _ = env.reset()
    names = env.possible_agents
    tracks, ret = [env.swarm.state[:, :2].copy()], dict.fromkeys(names, 0.0)
    while env.agents:
        batch = np.stack([obs[a] for a in env.agents])
        actions = dict(zip(env.agents, towards_goal(batch)))
        obs, rewards, _, _, _ = env.step(actions)
        for a, r in rewards.items():
            ret[a] += r
        tracks.append(env.swarm.state[:, :2].copy())
    xy = np.stack(tracks)
    arrived = int(np.count_nonzero(env.swarm.arrived))
    fig, ax = plt.subplots(figsize=(5, 5))
    for i in range(xy.shape[1]):
        ax.plot(xy[:, i, 0], xy[:, i, 1], lw=1.2)
        ax.plot(*xy[0, i], "o", color="k", ms=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"towards_goal on circle-8: {arrived}/{len(names)} arrived in {env.swarm.t:.1f} s")
    path = out / "policy_tracks.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"circle-8 with towards_goal: {arrived}/{len(names)} arrived in {env.swarm.t:.1f} s, "
          f"mean return {np.mean(list(ret.values())):.1f}")
    print(f"  wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
