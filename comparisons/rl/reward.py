"""The environments' reward: configurable terms with a documented default (docs/rl.md, "Reward").

Per agent and step (vectorised over the UAVs)::

    r = progress     * (distance to destination before the step - after it)      [per m]
      + arrival      * (arrived at this step)
      - separation   * (other UAVs inside its protection zone after the step)
      - obstacle     * (after the step, closer to an obstacle than the protection radius)
      - envelope     * (how far the commanded velocity lies outside the envelope)  [per m/s]
      - intervention * |u - u_ref| of the safety filter this step (shield only)
      - time         * 1

The envelope excess of a command ``a`` is ``max(0, v_min - |a|) + max(0, |a| - v_max)`` plus the
vertical part beyond the climb and descent limits (the particle: beyond its top speed): what
the autopilot silently clips. The separation and obstacle terms judge the true positions (a
training signal, not something the policy observes).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from fieldctl.errors import UserError


class RewardError(UserError):
    """A reward configuration that is not allowed; the message names the term."""


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward terms (module docstring); each a finite number >= 0.

    Parameters
    ----------
    progress : float
        Per metre of distance to the destination gained in the step.
    arrival : float
        Once, at the step the agent reaches its destination zone.
    separation : float
        Per other UAV inside the agent's protection zone, per step.
    obstacle : float
        Per step closer than the protection radius to an obstacle (or inside it).
    envelope : float
        Per m/s of the command outside the flight envelope, per step.
    intervention : float
        Per unit of the safety filter's change ``|u - u_ref|`` (mixed m/s^2 and rad/s, as the
        filter's QP), per step; only with the shield.
    time : float
        Per step, whatever happened (a push to finish sooner).

    Examples
    --------
    >>> RewardConfig(separation=5.0).separation
    5.0
    >>> RewardConfig.from_dict({"progres": 1.0})
    Traceback (most recent call last):
    ...
    comparisons.rl.reward.RewardError: reward.progres: unknown term; allowed: progress, arrival, separation, \
obstacle, envelope, intervention, time
    """

    progress: float = 0.1
    arrival: float = 10.0
    separation: float = 1.0
    obstacle: float = 1.0
    envelope: float = 0.05
    intervention: float = 0.05
    time: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0:
                raise RewardError(f"reward.{f.name}: must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, f.name, float(value))

    @classmethod
    def from_dict(cls, table: dict) -> "RewardConfig":
        """A configuration from a dict of terms (the others at their default)."""
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(table) - set(allowed))
        if unknown:
            raise RewardError(f"reward.{unknown[0]}: unknown term; allowed: {', '.join(allowed)}")
        return cls(**table)

    def to_dict(self) -> dict:
        return asdict(self)


def as_reward_config(reward) -> RewardConfig:
    """``reward`` as a :class:`RewardConfig` (None: the default; a dict: :meth:`RewardConfig.from_dict`)."""
    if reward is None:
        return RewardConfig()
    if isinstance(reward, RewardConfig):
        return reward
    if isinstance(reward, dict):
        return RewardConfig.from_dict(reward)
    raise RewardError(f"reward: must be a RewardConfig, a dict of terms or None, got {type(reward).__name__}")


def envelope_excess(scenario, v_des: np.ndarray) -> np.ndarray:
    """Per row (N,): how far [m/s] the commanded velocities lie outside the flight envelope."""
    speed = np.sqrt(np.einsum("ij,ij->i", v_des, v_des))
    if scenario.vehicle == "particle":
        return np.maximum(speed - scenario.particle.speed_max, 0.0)
    e = scenario.envelope
    band = np.maximum(e.v_min - speed, 0.0) + np.maximum(speed - e.v_max, 0.0)
    vz = v_des[:, 2]
    return band + np.maximum(vz - e.climb_rate_max, 0.0) + np.maximum(-vz - e.descent_rate_max, 0.0)


def step_reward(config: RewardConfig, *, progress_m, arrived_now, los_count, obstacle_near, excess_mps,
                change) -> tuple[np.ndarray, dict]:
    """The reward (N,) of a step and its terms (each (N,), signed as added), from per-UAV arrays."""
    n = len(progress_m)
    terms = {
        "progress": config.progress * progress_m,
        "arrival": config.arrival * arrived_now,
        "separation": -config.separation * los_count,
        "obstacle": -config.obstacle * obstacle_near,
        "envelope": -config.envelope * excess_mps,
        "intervention": -config.intervention * change,
        "time": np.full(n, -config.time),
    }
    terms = {k: np.broadcast_to(v, n) for k, v in terms.items()}  # every term (N,), also a scalar change
    return sum(terms.values()), terms


__all__ = ["RewardConfig", "RewardError", "as_reward_config", "envelope_excess", "step_reward"]
