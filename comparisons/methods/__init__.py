"""The method registry: every method the command line accepts, one module each, by name.

A method is a factory ``build(scenario, seed) -> (controller, safety_filter or None)``; the
simulator is handed what it returns. Register with :func:`register`; the modules of this package
register themselves when it is imported. Names are those of the table in
docs/design.md, "Baselines".

A scenario's ``[methods.<name>]`` tables hold the options of one method each, and each method
validates its own table when it is built. The names of the tables are checked here, where the
registry is known (:func:`check_method_tables`), not in :mod:`fieldctl.scenario`, which may not
import this package: :func:`build_method`, :func:`comparisons.runner.run_one` and
:func:`comparisons.runner.run_sweep` refuse a scenario with a table of no registered method
(a misspelled ``[methods.fiedl]``) with :class:`fieldctl.scenario.ScenarioError`, before
anything is flown or written, so the command line exits with code 2.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

from fieldctl.errors import UserError
from fieldctl.scenario import ScenarioError


class UnknownMethodError(UserError):
    """A method name that is not registered; the message lists the registered ones."""


@dataclass(frozen=True)
class MethodSpec:
    """A registered method: its name, a one-line description, its factory, and whether it is centralized."""

    name: str
    description: str
    build: Callable
    centralized: bool = False


REGISTRY: dict[str, MethodSpec] = {}

# One module per method, in the order of the table in docs/design.md, "Baselines".
METHOD_MODULES = ("none", "field", "field_cbf", "cbf", "mvp", "tcas", "orca", "nlp", "milp")


def register(name: str, description: str, centralized: bool = False):
    """Decorator: register ``build(scenario, seed)`` under ``name``."""

    def wrap(build):
        REGISTRY[name] = MethodSpec(name, description, build, centralized)
        return build

    return wrap


def _load_all() -> None:
    for mod in METHOD_MODULES:
        try:
            importlib.import_module(f"{__name__}.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{mod}":
                raise


def method_names() -> list[str]:
    """The registered names, in the order of :data:`METHOD_MODULES` (whichever was imported first),
    then any registered from elsewhere in the order they were."""
    _load_all()
    rank = {f"{__name__}.{mod}": k for k, mod in enumerate(METHOD_MODULES)}
    return sorted(REGISTRY, key=lambda name: rank.get(REGISTRY[name].build.__module__, len(rank)))


def get_method(name: str) -> MethodSpec:
    """The registered method ``name``; :class:`UnknownMethodError` names the allowed ones."""
    _load_all()
    if name not in REGISTRY:
        raise UnknownMethodError(f"unknown method {name!r}; allowed: {', '.join(method_names())}")
    return REGISTRY[name]


def check_method_tables(scenario) -> None:
    """Refuse a ``[methods.<name>]`` table of ``scenario`` whose name is no registered method.

    Raises :class:`fieldctl.scenario.ScenarioError` in the style of the scenario's unknown keys:
    ``scenario '<name>': methods.<table>: unknown method table; registered methods: ...``.
    """
    names = method_names()
    unknown = sorted(set(scenario.methods) - set(names))
    if unknown:
        raise ScenarioError(f"scenario {scenario.name!r}: methods.{unknown[0]}: unknown method table; "
                            f"registered methods: {', '.join(names)}")


def build_method(name: str, scenario, seed: int = 0):
    """(controller, safety_filter or None) of method ``name`` for ``scenario``.

    Raises :class:`UnknownMethodError` for an unregistered ``name`` and
    :class:`fieldctl.scenario.ScenarioError` for a method table of no registered method
    (:func:`check_method_tables`).
    """
    spec = get_method(name)
    check_method_tables(scenario)
    return spec.build(scenario, seed)
