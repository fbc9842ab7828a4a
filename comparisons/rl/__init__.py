"""comparisons.rl: learned policies on the project's simulator, through PettingZoo and Gymnasium.

* :func:`make_env`: the swarm of a scenario as a PettingZoo ``ParallelEnv``, one agent per UAV
  (:mod:`comparisons.rl.env`);
* :func:`make_single_env`: a Gymnasium environment, one learning UAV among others flown by a
  registered method (:mod:`comparisons.rl.single`);
* :func:`build_observations` and :class:`ObservationLayout`: the one observation builder, shared
  with the ``policy`` method (:mod:`comparisons.methods.policy`), which evaluates a trained
  policy like any other method (:mod:`comparisons.rl.observation`);
* :class:`RewardConfig`: the reward's terms and their default weights (:mod:`comparisons.rl.reward`).

The environments need the ``rl`` extra (``pip install fieldctl[rl]``: gymnasium, pettingzoo);
the observation builder and the ``policy`` method do not. Each name is imported on first use,
so ``import comparisons.rl.observation`` loads neither package. See docs/rl.md.
"""

from __future__ import annotations

from fieldctl.lazy import lazy_exports

_EXPORTS = {
    "make_env": "env", "FieldctlParallelEnv": "env",
    "make_single_env": "single", "SingleAgentEnv": "single",
    "build_observations": "observation", "ObservationLayout": "observation", "ObservationError": "observation",
    "RewardConfig": "reward", "RewardError": "reward",
    "SwarmStepper": "swarm",
}

__all__ = list(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
