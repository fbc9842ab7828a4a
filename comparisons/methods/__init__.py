"""The method registry: every method the command line accepts, one module each, by name.

A method is a factory ``build(scenario, seed) -> (controller, safety_filter or None)``; the
simulator is handed what it returns. Register with :func:`register`; the modules of this package
register themselves when it is imported. Names are those of the table in
docs/design.md, "Baselines".
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable


class UnknownMethodError(ValueError):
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
    _load_all()
    return list(REGISTRY)


def get_method(name: str) -> MethodSpec:
    """The registered method ``name``; :class:`UnknownMethodError` names the allowed ones."""
    _load_all()
    if name not in REGISTRY:
        raise UnknownMethodError(f"unknown method {name!r}; allowed: {', '.join(REGISTRY)}")
    return REGISTRY[name]


def build_method(name: str, scenario, seed: int = 0):
    """(controller, safety_filter or None) of method ``name`` for ``scenario``."""
    return get_method(name).build(scenario, seed)
