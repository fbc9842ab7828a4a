"""comparisons: the methods, the referee's metrics, sweeps, tables and the scaling and encounter
studies, on :mod:`fieldctl`'s simulator and :mod:`safety_filter`'s filter.

The Python API's entry points are importable from here (:data:`__all__`): one run
(:func:`run_one`: the :class:`~fieldctl.simulator.RunLog` and its metrics), a sweep
(:func:`run_sweep`, which writes ``results.csv``) and its tables (:func:`write_tables`,
:func:`read_sweep_results`, :func:`summarize`), the method registry (:func:`build_method`,
:func:`get_method`, :func:`method_names`, :func:`register`), the metrics
(:func:`compute_metrics`) and the studies (:func:`run_scaling`, :func:`run_encounters`).

Each name is imported on first use (a module ``__getattr__``): ``import comparisons`` loads
nothing, and ``import comparisons.tables`` does not load the runner. Inside the project, import
from the submodules (``from comparisons.runner import run_one``), not from here: the run
fingerprints follow the import statements of the project's modules
(:func:`comparisons.runner.source_modules`), and the names here are strings to them.
"""

from __future__ import annotations

from fieldctl.lazy import lazy_exports

_EXPORTS = {
    "run_one": "runner", "run_sweep": "runner", "RunTimeout": "runner",
    "build_method": "methods", "get_method": "methods", "method_names": "methods", "register": "methods",
    "MethodSpec": "methods", "UnknownMethodError": "methods",
    "compute_metrics": "metrics", "METRIC_KEYS": "metrics",
    "write_tables": "tables", "read_sweep_results": "tables", "summarize": "tables",
    "failed_criteria": "tables", "is_success": "tables",
    "run_scaling": "scaling",
    "run_encounters": "encounters", "EncounterModel": "encounters",
}
"""Exported name -> the submodule of :mod:`comparisons` that defines it."""

__all__ = list(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
