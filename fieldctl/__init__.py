"""fieldctl: decentralized fixed-wing UAV swarm flight control by potential/vortex fields.

The vehicle (:mod:`fieldctl.vehicle`), the autopilot, the field controller, scenarios, the
simulator and the plots. Methods and filters are handed to the simulator; this package never
imports them (see docs/design.md, "Layout and layering").

The Python API's entry points are importable from here (:data:`__all__`): scenarios
(:func:`load_scenario`, :meth:`Scenario.with_overrides`), the simulator (:func:`simulate`, its
:class:`RunLog` and :meth:`RunLog.to_dataframe`, the :class:`Controller` and
:class:`SafetyFilter` protocols), the vehicle and the field controller, a written run read back
(:func:`load_run`) and the exceptions. Methods, sweeps and tables are in :mod:`comparisons`
(``comparisons.run_one``, ``comparisons.run_sweep``, ``comparisons.write_tables``), the filter in
:mod:`safety_filter`.

Each name is imported on first use (a module ``__getattr__``), so that ``import fieldctl`` stays
cheap and loads neither numba nor scipy; the names are kept as strings rather than imports, so
that the run fingerprints, which follow the import statements of the project's modules
(:func:`comparisons.runner.source_modules`), do not take in every module named here.
"""

from __future__ import annotations

from .lazy import lazy_exports

__version__ = "0.1.0"

_EXPORTS = {
    "load_scenario": "scenario", "Scenario": "scenario", "ScenarioError": "scenario",
    "builtin_names": "scenario", "override_tables": "scenario",
    "simulate": "simulator", "Simulator": "simulator", "RunLog": "simulator", "SwarmView": "simulator",
    "FilterStepReport": "simulator", "Controller": "simulator", "SafetyFilter": "simulator",
    "SimulationError": "simulator",
    "FixedWing": "vehicle", "Particle": "vehicle",
    "FieldController": "field",
    "load_run": "runs", "Run": "runs",
    "FieldctlError": "errors", "UserError": "errors", "RunFailure": "errors",
}
"""Exported name -> the submodule of :mod:`fieldctl` that defines it."""

__all__ = list(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
