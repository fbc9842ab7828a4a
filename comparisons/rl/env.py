"""A PettingZoo ``ParallelEnv`` over the project's simulator: one agent per UAV (docs/rl.md).

:func:`make_env` builds it from a scenario name (with ``+VARIANT`` suffixes), a TOML path or a
:class:`~fieldctl.scenario.Scenario`. Every step, each live agent ``"uav_<i>"`` sends a desired
inertial velocity (3,), which is flown exactly as a method's command is flown by the simulator
(:class:`~comparisons.rl.swarm.SwarmStepper`: the autopilot, with ``shield=True`` the CBF-QP
safety filter of ``field+cbf``, the vehicle model), and receives the observation row of
:func:`~comparisons.rl.observation.build_observations`, the reward of
:class:`~comparisons.rl.reward.RewardConfig` and its info.

An agent leaves (terminated) when it reaches its destination zone or is lost (``loseK``); an
arrived UAV goes on flying the project's loiter guidance (:func:`fieldctl.guidance.goal_velocity`)
and stays visible to the others, as in the simulator; a lost one is removed. At ``t_max`` every
remaining agent is truncated. The step works on arrays over the UAVs; the dicts exist only at
the API boundary.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from fieldctl.guidance import goal_velocity
from fieldctl.scenario import as_scenario
from fieldctl.vehicle import row_norm
from safety_filter import CBFSafetyFilter

from ..methods.field_cbf import filter_config
from .observation import (DEFAULT_K_NEIGHBOURS, DEFAULT_K_OBSTACLES, ObservationError, ObservationLayout,
                          action_limit, build_observations)
from .reward import RewardConfig, as_reward_config, envelope_excess, step_reward
from .swarm import SwarmStepper

AGENT_PREFIX = "uav_"


def shield_filter(scenario):
    """The shield: the CBF-QP filter of ``field+cbf`` with the scenario's ``[methods.cbf]`` options."""
    return CBFSafetyFilter(filter_config(scenario))


class SwarmCore:
    """What the parallel and the single-agent environments share: the stepper, observations, rewards.

    Not an environment itself; see :class:`FieldctlParallelEnv` and
    :class:`comparisons.rl.single.SingleAgentEnv`.
    """

    def __init__(self, scenario, shield: bool, k_neighbours: int, k_obstacles: int, reward, safety_filter=None):
        self.scenario = as_scenario(scenario)
        if not isinstance(shield, bool):
            raise ObservationError(f"shield: must be True or False, got {shield!r}")
        self.shield = shield
        if shield and self.scenario.vehicle == "particle":
            raise ObservationError(f"shield: the CBF-QP filter needs the fixed-wing vehicle; scenario "
                                   f"{self.scenario.name!r} flies the particle")
        self.layout = ObservationLayout(k_neighbours, k_obstacles)
        self.reward_config: RewardConfig = as_reward_config(reward)
        if safety_filter is None and shield:
            safety_filter = shield_filter(self.scenario)
        self.swarm = SwarmStepper(self.scenario, safety_filter)
        self.cruise = self.scenario.cruise_speeds()
        self.limit = action_limit(self.scenario)
        self._r_pr = self.scenario.protection_radius

    def start(self, seed: int, filtered=None) -> np.ndarray:
        view = self.swarm.reset(seed, filtered)
        self._dist = row_norm(view.state[:, :3] - self.swarm.destinations)
        return build_observations(view, self.layout)

    def loiter(self) -> np.ndarray:
        """The guidance command (N, 3) of every UAV: the loiter of the arrived ones."""
        view = self.swarm.view
        return goal_velocity(view.state[:, :3], view.destinations, view.arrived, self.cruise)

    def advance(self, v_des: np.ndarray):
        """Fly ``v_des`` (N, 3) for a step; returns (observations, rewards, terms, arrived_now)."""
        sw = self.swarm
        arrived_before = sw.arrived.copy()
        excess = envelope_excess(self.scenario, v_des)
        view = sw.step(v_des)
        dist = row_norm(view.state[:, :3] - sw.destinations)
        progress = self._dist - dist
        self._dist = dist
        arrived_now = sw.arrived & ~arrived_before
        reward, terms = step_reward(self.reward_config, progress_m=progress, arrived_now=arrived_now,
                                    los_count=sw.los_count(), obstacle_near=sw.obstacle_clearance() < self._r_pr,
                                    excess_mps=excess, change=sw.change)
        return build_observations(view, self.layout), reward, terms, arrived_now

    def infos(self, rows, terms=None) -> dict:
        """Per-agent info dicts of ``rows``: the filter's intervention, arrival, loss, the reward's terms."""
        sw = self.swarm
        rows = np.asarray(rows, np.intp)
        # one conversion per column, not per agent: at 256 agents the dicts are most of a step
        cols = (rows.tolist(), sw.intervened[rows].tolist(), sw.change[rows].tolist(), sw.arrived[rows].tolist(),
                (~sw.active[rows]).tolist())
        t = sw.t
        out = {i: {"intervened": a, "change_norm": c, "arrived": r, "lost": lo, "t": t}
               for i, a, c, r, lo in zip(*cols)}
        if terms is not None:
            names = list(terms)
            values = zip(*(terms[k][rows].tolist() for k in names))
            for i, vals in zip(cols[0], values):
                out[i]["reward_terms"] = dict(zip(names, vals))
        return out


class FieldctlParallelEnv(ParallelEnv):
    """The swarm as a PettingZoo parallel environment (built by :func:`make_env`; see the module docstring).

    Attributes
    ----------
    possible_agents : list of str
        ``"uav_0"`` ... ``"uav_<N-1>"``.
    layout : ObservationLayout
        The observation layout (docs/rl.md).
    swarm : SwarmStepper
        The flight: ``swarm.state`` the true states, ``swarm.view`` what the UAVs know.
    """

    metadata = {"name": "fieldctl_swarm_v0", "render_modes": [], "is_parallelizable": True}
    render_mode = None

    def __init__(self, scenario, shield: bool = False, seed: int | None = None,
                 k_neighbours: int = DEFAULT_K_NEIGHBOURS, k_obstacles: int = DEFAULT_K_OBSTACLES, reward=None):
        self.core = SwarmCore(scenario, shield, k_neighbours, k_obstacles, reward)
        self.scenario = self.core.scenario
        self.layout = self.core.layout
        self.swarm = self.core.swarm
        n = self.scenario.count
        self.possible_agents = [f"{AGENT_PREFIX}{i}" for i in range(n)]
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        low, high = self.layout.bounds()
        self._obs_space = spaces.Box(low, high, dtype=np.float32)
        lim = self.core.limit
        self._act_space = spaces.Box(-lim, lim, shape=(3,), dtype=np.float32)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        self._seeds = np.random.default_rng(seed)
        self._pending_seed = seed
        self._live = np.zeros(n, bool)

    def observation_space(self, agent):
        return self.observation_spaces[agent]  # one space object, shared (PettingZoo checks identity)

    def action_space(self, agent):
        return self.action_spaces[agent]

    def _episode_seed(self, seed):
        """The episode's seed: the one given, else make_env's for the first reset, else drawn from
        the last seed given (so that reset(seed=s) then reset(), reset() ... is deterministic)."""
        if seed is None and self._pending_seed is not None:
            seed = self._pending_seed
        self._pending_seed = None
        if seed is not None:
            self._seeds = np.random.default_rng(seed)
            return int(seed)
        return int(self._seeds.integers(2**31 - 1))

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; the same ``seed`` gives the same episode (the simulator's seed).

        Returns
        -------
        (dict, dict)
            Observations and infos of every agent.
        """
        ep_seed = self._episode_seed(seed)
        self.episode_seed = ep_seed
        obs = self.core.start(ep_seed)
        self._live = self.swarm.active & ~self.swarm.arrived
        rows = np.flatnonzero(self._live)
        self.agents = [self.possible_agents[i] for i in rows]
        infos = self.core.infos(rows)
        return ({self.possible_agents[i]: obs[i] for i in rows},
                {self.possible_agents[i]: infos[i] for i in rows})

    def step(self, actions: dict):
        """Fly one step of every live agent's action (desired velocity, clipped to the action box).

        A live agent missing from ``actions`` flies the guidance command (straight to its
        destination); an arrived UAV loiters. Returns the five PettingZoo dicts, keyed by the
        agents that were live before the step.
        """
        sw = self.swarm
        live_before = np.flatnonzero(self._live)
        if len(actions) < len(live_before) or sw.arrived.any():
            v_des = self.core.loiter()  # the arrived UAVs, and any live agent without an action
        else:
            v_des = np.zeros((self.scenario.count, 3))  # (only lost UAVs' rows stay 0: they are not flown)
        if actions:
            idx = np.fromiter((self._index[a] for a in actions), np.intp, len(actions))
            try:
                acts = np.asarray(list(actions.values()), float).reshape(len(actions), 3)
            except ValueError:
                raise ValueError("actions: each must be a desired velocity of 3 numbers [m/s]") from None
            ok = self._live[idx]
            v_des[idx[ok]] = np.clip(acts[ok], -self.core.limit, self.core.limit)
        obs, reward, terms, _ = self.core.advance(v_des)
        gone = ~sw.active | sw.arrived
        truncated = sw.truncated
        self._live = self._live & ~gone
        if truncated or sw.done:
            ended_by_time = self._live.copy()
            self._live[:] = False
        else:
            ended_by_time = np.zeros_like(self._live)
        infos = self.core.infos(live_before, terms)
        names = self.possible_agents
        observations = {names[i]: obs[i] for i in live_before}
        rewards = {names[i]: float(reward[i]) for i in live_before}
        terminations = {names[i]: bool(gone[i]) for i in live_before}
        truncations = {names[i]: bool(ended_by_time[i] and not gone[i]) for i in live_before}
        self.agents = [names[i] for i in np.flatnonzero(self._live)]
        return observations, rewards, terminations, truncations, {names[i]: infos[i] for i in live_before}

    def state(self) -> np.ndarray:
        """The global true state (N * 6,) float32, for centralized training (PettingZoo ``state``)."""
        return self.swarm.state.astype(np.float32).ravel()

    def render(self):
        return None

    def close(self):
        pass


def make_env(scenario, shield: bool = False, seed: int | None = None, k_neighbours: int = DEFAULT_K_NEIGHBOURS,
             k_obstacles: int = DEFAULT_K_OBSTACLES, reward=None) -> FieldctlParallelEnv:
    """The swarm of ``scenario`` as a PettingZoo ``ParallelEnv``, one agent per UAV.

    Parameters
    ----------
    scenario : str or Scenario
        A built-in name with optional ``+VARIANT`` suffixes (``"circle-16+drop30"``), a TOML path
        or a :class:`~fieldctl.scenario.Scenario` (e.g. with ``with_overrides``).
    shield : bool
        Fly every action through the CBF-QP safety filter of ``field+cbf`` (options from the
        scenario's ``[methods.cbf]`` table); each step's ``infos[agent]`` then reports
        ``intervened`` and ``change_norm`` (``|u - u_ref|``).
    seed : int, optional
        The seed of the first :meth:`~FieldctlParallelEnv.reset` without one (the simulator's
        seed: initial jitter and faults); later resets without a seed draw theirs from it.
    k_neighbours, k_obstacles : int
        Neighbour and obstacle slots of the observation (:class:`ObservationLayout`).
    reward : RewardConfig or dict, optional
        The reward's weights (default :class:`RewardConfig`).

    Returns
    -------
    FieldctlParallelEnv

    Examples
    --------
    >>> env = make_env("circle-4", seed=0)
    >>> obs, infos = env.reset()
    >>> sorted(obs), obs["uav_0"].shape
    (['uav_0', 'uav_1', 'uav_2', 'uav_3'], (110,))
    >>> obs, rewards, terminated, truncated, infos = env.step({a: np.zeros(3) for a in env.agents})
    >>> len(rewards), infos["uav_0"]["intervened"]
    (4, False)
    """
    return FieldctlParallelEnv(scenario, shield=shield, seed=seed, k_neighbours=k_neighbours,
                               k_obstacles=k_obstacles, reward=reward)


__all__ = ["make_env", "FieldctlParallelEnv", "SwarmCore", "action_limit", "shield_filter",
           "AGENT_PREFIX"]
