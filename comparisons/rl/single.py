"""A Gymnasium single-agent environment: one learning UAV among others flown by a named method.

:func:`make_single_env` puts the learner on UAV ``agent`` of the scenario; every other UAV is
flown by ``method`` from the registry (default ``field+cbf``, its controller and its safety
filter), on the same step as the learner (:class:`~comparisons.rl.swarm.SwarmStepper`), with the
same view of the swarm as in a simulator run. The learner's observation, action and reward are
those of :func:`comparisons.rl.make_env`.

One safety filter flies per step. The method's own filter (if it has one) filters the other
UAVs; the learner's command goes through it only with ``shield=True``. A method without a
filter (``field``, ``none``, ``orca`` ...) and ``shield=True`` give the learner the shield of
:func:`comparisons.rl.env.shield_filter` and leave the others unfiltered.

The episode ends when the learner arrives or is lost (terminated) or at ``t_max`` (truncated).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from fieldctl.scenario import as_scenario

from ..methods import build_method
from .env import SwarmCore, action_limit, shield_filter
from .observation import DEFAULT_K_NEIGHBOURS, DEFAULT_K_OBSTACLES, ObservationError


class SingleAgentEnv(gym.Env):
    """One learning UAV among a swarm flown by a method (see :func:`make_single_env`).

    Attributes
    ----------
    agent : int
        The learner's UAV index.
    controller, swarm, layout
        The other UAVs' controller, the flight (:class:`~comparisons.rl.swarm.SwarmStepper`),
        the observation layout.
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario, agent: int = 0, method: str = "field+cbf", shield: bool = False,
                 seed: int | None = None, k_neighbours: int = DEFAULT_K_NEIGHBOURS,
                 k_obstacles: int = DEFAULT_K_OBSTACLES, reward=None):
        sc = as_scenario(scenario)
        if isinstance(agent, bool) or not isinstance(agent, (int, np.integer)) or not 0 <= agent < sc.count:
            raise ObservationError(f"agent: must be a UAV index in 0 .. {sc.count - 1}, got {agent!r}")
        self.agent = int(agent)
        self.method = method
        self.controller, method_filter = build_method(method, sc, 0)
        self.centralized = bool(getattr(self.controller, "centralized", False))
        others = np.ones(sc.count, bool)
        others[self.agent] = False
        if method_filter is not None:
            flt, filtered = method_filter, others.copy()
            filtered[self.agent] = shield
        elif shield:
            flt, filtered = shield_filter(sc), ~others
        else:
            flt, filtered = None, None
        self._filtered = filtered
        self.core = SwarmCore(sc, bool(shield), k_neighbours, k_obstacles, reward, safety_filter=flt)
        self.scenario, self.swarm, self.layout = sc, self.core.swarm, self.core.layout
        low, high = self.layout.bounds()
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        lim = action_limit(sc)
        self.action_space = gym.spaces.Box(-lim, lim, shape=(3,), dtype=np.float32)
        self._pending_seed = seed

    def _view(self):
        view = self.swarm.view
        if self.centralized:  # a centralized method reads every UAV's own estimate, as in the simulator
            view.global_state = view.state
        return view

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode (``seed``: the simulator's seed; the same seed, the same episode)."""
        if seed is None and self._pending_seed is not None:
            seed = self._pending_seed
        self._pending_seed = None
        super().reset(seed=seed)
        ep_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31 - 1))
        self.episode_seed = ep_seed
        obs = self.core.start(ep_seed, self._filtered)
        self.controller.reset(self.scenario, self.swarm.rng)
        return obs[self.agent], self.core.infos([self.agent])[self.agent]

    def step(self, action):
        """Fly one step: the learner's desired velocity (clipped to the action box), the others' method."""
        i = self.agent
        v_des = np.array(self.controller.command(self._view()), float)
        if self.swarm.arrived[i]:  # (not reached inside an episode: arrival ends it)
            v_des[i] = self.core.loiter()[i]
        else:
            v_des[i] = np.clip(np.asarray(action, float).reshape(3), -self.core.limit, self.core.limit)
        obs, reward, terms, _ = self.core.advance(v_des)
        sw = self.swarm
        terminated = bool(sw.arrived[i] or not sw.active[i])
        truncated = bool(not terminated and sw.truncated)
        info = self.core.infos([i], terms)[i]
        return obs[i], float(reward[i]), terminated, truncated, info

    def render(self):
        return None


def make_single_env(scenario, agent: int = 0, method: str = "field+cbf", shield: bool = False,
                    seed: int | None = None, k_neighbours: int = DEFAULT_K_NEIGHBOURS,
                    k_obstacles: int = DEFAULT_K_OBSTACLES, reward=None) -> SingleAgentEnv:
    """A Gymnasium environment: UAV ``agent`` learns, the others fly ``method``.

    Parameters
    ----------
    scenario : str or Scenario
        As for :func:`comparisons.rl.make_env`.
    agent : int
        The learner's UAV index.
    method : str
        A registered method (or plugin) flying the other UAVs.
    shield : bool
        Fly the learner's command through a safety filter (module docstring).
    seed : int, optional
        Seed of the first reset without one.
    k_neighbours, k_obstacles, reward
        As for :func:`comparisons.rl.make_env`.

    Returns
    -------
    SingleAgentEnv

    Examples
    --------
    >>> env = make_single_env("circle-4", agent=1, method="field")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, env.action_space.shape
    ((110,), (3,))
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> terminated, truncated
    (False, False)
    """
    return SingleAgentEnv(scenario, agent=agent, method=method, shield=shield, seed=seed,
                          k_neighbours=k_neighbours, k_obstacles=k_obstacles, reward=reward)


__all__ = ["SingleAgentEnv", "make_single_env"]
