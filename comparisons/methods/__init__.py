"""The method registry: every method the command line accepts, one module each, by name.

A method is a factory ``build(scenario, seed) -> (controller, safety_filter or None)``; the
simulator is handed what it returns. Register with :func:`register`; the modules of this package
register themselves when it is imported. Names are those of the table in
docs/design.md, "Baselines".

Methods from outside the package (plugins), wherever a method name is taken (``run``,
``compare`` with its process pool or Dask, ``scaling``, ``encounters``):

* an entry point of the group :data:`ENTRY_POINT_GROUP` (``fieldctl.methods``) in the user's
  installed package, ``social = "mypackage.methods:build"``: registered under its entry-point
  name when the registry is first read;
* a name ``package.module:factory``: the module is imported and the factory registered under
  that name on first use (in every worker too, which imports it the same way; the module must be
  importable there, e.g. on ``PYTHONPATH``).

The factory's docstring's first line is its description; a ``centralized = True`` attribute
marks a method that reads the global state. A plugin that cannot be imported, or that is not
callable, is an :class:`UnknownMethodError` naming it and why.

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
import os
import sys
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Callable

from fieldctl.errors import UserError
from fieldctl.scenario import ScenarioError


class UnknownMethodError(UserError):
    """A method name that is not registered; the message lists the registered ones."""


@dataclass(frozen=True)
class MethodSpec:
    """A registered method.

    Parameters
    ----------
    name, description : str
        Its name and a one-line description.
    build : callable
        The factory ``build(scenario, seed) -> (controller, safety_filter or None)``.
    centralized : bool
        Whether it reads the global state.
    options : type or None
        The options dataclass its ``[methods.<name>]`` table is read into
        (:func:`fieldctl.scenario.options.options_from_table`), which ``fieldctl schema`` documents;
        None for a method without a table.
    solve_limit : callable or None
        ``solve_limit(seconds) -> table``: the options that cap one solve of a planner at
        ``seconds`` and a plan at one solve round, which the scaling study sets so that a slow
        solve shows as over its limit; None for a method without solves to cap.
    sources : callable or None
        ``sources(scenario) -> {module: source file}``: code outside this project that a run of
        the method on ``scenario`` executes (the ``policy`` method's callable), hashed into the
        run's fingerprint (:func:`comparisons.runner.fingerprint_parts`) like the method's own
        module, so that an edited policy is recomputed, not reused.
    """

    name: str
    description: str
    build: Callable
    centralized: bool = False
    options: type | None = None
    solve_limit: Callable[[float], dict] | None = None
    sources: Callable[..., dict] | None = None


REGISTRY: dict[str, MethodSpec] = {}

# One module per method, in the order of the table in docs/design.md, "Baselines".
METHOD_MODULES = ("none", "field", "field_cbf", "cbf", "mvp", "tcas", "orca", "nlp", "milp", "policy")


def register(name: str, description: str, centralized: bool = False, options: type | None = None,
             solve_limit: Callable[[float], dict] | None = None, sources: Callable[..., dict] | None = None):
    """Decorator: register ``build(scenario, seed)`` under ``name`` (the fields of :class:`MethodSpec`)."""

    def wrap(build):
        REGISTRY[name] = MethodSpec(name, description, build, centralized, options, solve_limit, sources)
        return build

    return wrap


ENTRY_POINT_GROUP = "fieldctl.methods"
"""The entry-point group through which an installed package adds methods."""

_PLUGIN_ERRORS: dict[str, str] = {}
_entry_points_loaded = False


def _plugin_spec(name: str, factory) -> MethodSpec:
    if not callable(factory):
        raise UnknownMethodError(f"method {name!r}: {factory!r} is not callable; a method is a factory "
                                 "build(scenario, seed) -> (controller, safety_filter or None)")
    doc = (getattr(factory, "__doc__", None) or "").strip().splitlines()
    return MethodSpec(name, doc[0] if doc else f"plugin {name}", factory, bool(getattr(factory, "centralized", False)))


def _load_entry_points() -> None:
    """Register the methods of the installed packages' ``fieldctl.methods`` entry points, once;
    one that fails to load is remembered with its error (reported when it is asked for)."""
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in REGISTRY:
            continue
        try:
            REGISTRY[ep.name] = _plugin_spec(ep.name, ep.load())
        except Exception as exc:  # a broken plugin must not break the other methods
            _PLUGIN_ERRORS[ep.name] = f"entry point {ep.value!r} of group {ENTRY_POINT_GROUP!r}: {exc}"


class ImportFailure(LookupError):
    """Why :func:`import_object` could not find a ``package.module:name`` (the callers name the
    place it was given and what is allowed)."""


def import_module_of(module: str, from_cwd: bool = False):
    """``module`` imported; with ``from_cwd``, tried once more from the current directory when it
    is not on the import path (the command line's path holds its script's folder, not the
    current one) and the module itself, not one of its imports, is missing."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        cwd = os.getcwd()
        itself = exc.name is not None and (module == exc.name or module.startswith(f"{exc.name}."))
        if not from_cwd or not itself or cwd in sys.path or "" in sys.path:
            raise
    sys.path.insert(0, cwd)
    try:
        return importlib.import_module(module)
    finally:
        sys.path.remove(cwd)


def import_object(spec: str, from_cwd: bool = False):
    """The object named ``package.module:name`` (``name`` may be dotted), imported: the one reader
    of the plugin methods' names and the ``policy`` method's callable.

    Raises :class:`ImportFailure` saying why: ``cannot import module 'm' (Error: text)`` or
    ``module 'm' has no 'name'``.
    """
    module, _, attr = spec.partition(":")
    try:
        obj = import_module_of(module, from_cwd)
    except Exception as exc:
        text = str(exc).strip().splitlines()
        raise ImportFailure(f"cannot import module {module!r} ({type(exc).__name__}: {text[0] if text else ''})") \
            from None
    for part in attr.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise ImportFailure(f"module {module!r} has no {attr!r}")
    return obj


def _load_factory(name: str) -> MethodSpec:
    """Import ``module:factory`` and register the factory under ``name``."""
    module, _, attr = name.partition(":")
    if not module or not attr:
        raise UnknownMethodError(f"method {name!r}: a plugin is named package.module:factory")
    try:
        factory = import_object(name)
    except ImportFailure as exc:
        hint = "; is it on PYTHONPATH or installed?" if str(exc).startswith("cannot import") else ""
        raise UnknownMethodError(f"method {name!r}: {exc}{hint}") from None
    REGISTRY[name] = _plugin_spec(name, factory)
    return REGISTRY[name]


def _load_all() -> None:
    for mod in METHOD_MODULES:
        try:
            importlib.import_module(f"{__name__}.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{mod}":
                raise
    _load_entry_points()


def method_names() -> list[str]:
    """The registered names, in the order of :data:`METHOD_MODULES` (whichever was imported first),
    then any registered from elsewhere in the order they were."""
    _load_all()
    rank = {f"{__name__}.{mod}": k for k, mod in enumerate(METHOD_MODULES)}
    return sorted(REGISTRY, key=lambda name: rank.get(REGISTRY[name].build.__module__, len(rank)))


def get_method(name: str) -> MethodSpec:
    """The registered method ``name`` (or the plugin ``package.module:factory``, imported on first
    use); :class:`UnknownMethodError` names the allowed ones, or why a plugin did not load."""
    _load_all()
    if name in REGISTRY:
        return REGISTRY[name]
    if name in _PLUGIN_ERRORS:
        raise UnknownMethodError(f"method {name!r} could not be loaded: {_PLUGIN_ERRORS[name]}")
    if ":" in name:
        return _load_factory(name)
    raise UnknownMethodError(f"unknown method {name!r}; allowed: {', '.join(method_names())} (or a plugin "
                             "package.module:factory)")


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
