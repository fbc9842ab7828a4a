"""``policy``: a learned (or scripted) policy, evaluated like any other method (docs/rl.md).

The scenario's ``[methods.policy]`` table names the policy and how it is flown::

    [methods.policy]
    callable = "examples.policies:towards_goal"   # package.module:function, required
    shield = false                                # through the CBF-QP filter of field+cbf
    k_neighbours = 8                              # the observation layout the policy was trained on
    k_obstacles = 4

The callable maps a batch of observation rows, float32 (N, obs_dim) in the layout of
:class:`comparisons.rl.observation.ObservationLayout`, to desired inertial velocities (N, 3)
[m/s]. The controller builds the rows from the :class:`~fieldctl.simulator.SwarmView` it is handed
(what the UAVs hear) with :func:`comparisons.rl.observation.build_observations`, the builder of
the environments, so that a policy is evaluated on what it was trained on; like the environments,
it clips each action component to ``[-v_max, v_max]`` and flies a UAV that has arrived round its
loiter circle (:func:`fieldctl.guidance.goal_velocity`). With ``shield = true`` the autopilot's
command goes through the filter of ``field+cbf`` with the scenario's ``[methods.cbf]`` options.

The module is imported by its dotted name; when that fails and the current directory is not on
the import path, the import is tried once more from the current directory, so that
``examples.policies:towards_goal`` is found when the command line runs from the repository root
(spawned workers start in the same directory). ``PYTHONPATH=.`` does the same for any folder.

A run's fingerprint hashes the callable's module too (:func:`policy_sources`), so a sweep
recomputes a row when the policy's code changed; weights loaded from other files are not covered.

A callable that cannot be imported, is not callable, or returns the wrong shape on a batch of
zeros when the method is built, is a :class:`fieldctl.scenario.ScenarioError` naming
``methods.policy.callable`` (the command line: one line, exit code 2). A wrong shape or a
non-finite action during a run is a :class:`PolicyError` (the run's error).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from fieldctl.errors import UserError
from fieldctl.guidance import goal_velocity
from fieldctl.scenario import ScenarioError
from fieldctl.scenario.options import check_options, flag, options_from_table, text, whole
from safety_filter import CBFSafetyFilter

from ..rl.observation import (DEFAULT_K_NEIGHBOURS, DEFAULT_K_OBSTACLES, MAX_SLOTS, ObservationLayout, action_limit,
                              build_observations)
from . import ImportFailure, import_module_of, import_object, register
from .field_cbf import filter_config

WHERE = "methods.policy"
FORM = '"package.module:function", importable from the current directory or PYTHONPATH'


class PolicyError(UserError):
    """A policy that returned something other than (N, 3) finite desired velocities."""


@dataclass(frozen=True)
class PolicyOptions:
    """Options of the ``policy`` method (scenario table ``[methods.policy]``; module docstring).

    Attributes
    ----------
    callable : str
        ``package.module:function``: (N, obs_dim) float32 observations -> (N, 3) desired velocities.
    shield : bool
        Fly the commands through the CBF-QP safety filter of ``field+cbf``.
    k_neighbours, k_obstacles : int
        The observation layout (:class:`~comparisons.rl.observation.ObservationLayout`).
    """

    callable: str = ""
    shield: bool = False
    k_neighbours: int = DEFAULT_K_NEIGHBOURS
    k_obstacles: int = DEFAULT_K_OBSTACLES

    OPTION_RULES: ClassVar[dict] = {"callable": text(), "shield": flag(), "k_neighbours": whole(0, MAX_SLOTS),
                                    "k_obstacles": whole(0, MAX_SLOTS)}

    def __post_init__(self):
        check_options(self, WHERE)
        module, sep, attr = self.callable.partition(":")
        if not sep or not module or not attr:
            raise ScenarioError(f"{WHERE}.callable: must be {FORM}, got {self.callable!r}")

    def layout(self) -> ObservationLayout:
        return ObservationLayout(self.k_neighbours, self.k_obstacles)

    @classmethod
    def from_scenario(cls, scenario) -> "PolicyOptions":
        """The options of ``scenario.methods["policy"]``; a bad key or value raises :class:`ScenarioError`."""
        return options_from_table(cls, scenario.methods.get("policy"), WHERE)


def load_policy(spec: str):
    """The function named by ``spec`` (``package.module:function``), imported.

    Raises
    ------
    ScenarioError
        ``methods.policy.callable: ...`` when the module cannot be imported, has no such name,
        or the name is not callable.
    """
    try:
        fn = import_object(spec, from_cwd=True)
    except ImportFailure as exc:
        raise ScenarioError(f"{WHERE}.callable: {exc}; must be {FORM}") from None
    if not callable(fn):
        raise ScenarioError(f"{WHERE}.callable: {spec!r} is a {type(fn).__name__}, not callable; must be a "
                            "function (N, obs_dim) observations -> (N, 3) desired velocities")
    return fn


def check_actions(actions, n: int, spec: str, active=None) -> np.ndarray:
    """``actions`` as an (n, 3) float array, or :class:`PolicyError` naming the shape or the bad row."""
    try:
        a = np.asarray(actions, float)
    except (TypeError, ValueError) as exc:
        raise PolicyError(f"{WHERE}.callable: {spec!r} returned {type(actions).__name__} that is not an array of "
                          f"numbers ({exc}); must return ({n}, 3) desired velocities") from None
    if a.shape != (n, 3):
        raise PolicyError(f"{WHERE}.callable: {spec!r} returned shape {a.shape} for {n} observations; must return "
                          f"({n}, 3) desired velocities [m/s]")
    bad = ~np.all(np.isfinite(a), axis=1)
    if active is not None:
        bad &= active
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise PolicyError(f"{WHERE}.callable: {spec!r} returned a non-finite action for UAV {first}")
    return a


class PolicyController:
    """The controller of ``policy``: observations from the view, the callable, clipped actions.

    Parameters
    ----------
    policy : callable
        (N, obs_dim) float32 -> (N, 3).
    layout : ObservationLayout
    spec : str
        The callable's name, for the messages.
    """

    name = "policy"

    def __init__(self, policy, layout: ObservationLayout, spec: str = "policy"):
        self.policy, self.layout, self.spec = policy, layout, spec
        self.cruise = None
        self.limit = None

    def reset(self, scenario, rng) -> None:
        self.cruise = scenario.cruise_speeds()
        self.limit = action_limit(scenario)

    def command(self, view) -> np.ndarray:
        obs = build_observations(view, self.layout)
        v = check_actions(self.policy(obs), len(obs), self.spec, np.asarray(view.active, bool))
        v = np.clip(v, -self.limit, self.limit)
        arrived = np.asarray(view.arrived, bool)
        if arrived.any():  # an arrived UAV has left the environment: it loiters there, so here too
            loiter = goal_velocity(view.state[:, :3], view.destinations, arrived, self.cruise)
            v[arrived] = loiter[arrived]
        return v


def policy_sources(scenario) -> dict[str, str]:
    """``{module: source file}`` of the scenario's policy callable, for the run's fingerprint (its
    code; weights the module loads from other files are not covered); ``{}`` when it cannot be
    imported (the build then fails with the reason)."""
    try:
        module = import_module_of(PolicyOptions.from_scenario(scenario).callable.partition(":")[0], from_cwd=True)
        return {module.__name__: inspect.getsourcefile(module) or ""}
    except Exception:
        return {}


@register("policy", "a policy package.module:function on the RL observations, optionally CBF-shielded",
          options=PolicyOptions, sources=policy_sources)
def build(scenario, seed: int = 0):
    options = PolicyOptions.from_scenario(scenario)
    policy = load_policy(options.callable)
    layout = options.layout()
    probe = np.zeros((scenario.count, layout.size), np.float32)
    try:
        check_actions(policy(probe), scenario.count, options.callable)
    except PolicyError as exc:
        raise ScenarioError(f"{exc} (on a batch of zeros when the method was built)") from None
    controller = PolicyController(policy, layout, options.callable)
    return controller, (CBFSafetyFilter(filter_config(scenario)) if options.shield else None)
