"""Scenarios: a validated description of one flight, loaded from TOML or from a built-in name.

A :class:`Scenario` is checked once, at the edge (:func:`load_scenario`); everything after it can
trust its numbers. Every problem a user can cause raises :class:`ScenarioError`, whose message
names the offending field, what was given and what is allowed; the command line turns it into
exit code 2 without a traceback.

Cruise speed: one per UAV, flown by every method (the go-to-goal speed of the baselines, the
field's speed at ``|F| = P``, the planners' planned speed): ``[[uavs]] cruise_speed`` where a UAV
gives its own, else the scenario-wide default, the top-level ``cruise_speed`` key, else 40 % of
the way up the speed band (:meth:`Scenario.cruise_speeds`). Each value must lie in the speed band
([v_min, v_max] for the fixed-wing, [0, speed_max] for the particle). ``[field] cruise_speed``,
where older files set the default, is still read as that default (giving both is an error).
``scenario.json`` records the default and each UAV's effective value.

The TOML schema is data (:mod:`fieldctl.scenario.schema`, every key with its type, unit, default
and range), which the loader enforces and ``fieldctl schema`` prints as docs/schema.md; how to
write a file is in docs/scenarios.md. Built-in names:
``paper-exp1``, ``paper-exp2``, ``paper-exp3`` (files in ``fieldctl/scenarios/``) and the
generator ``circle-N`` (N UAVs evenly on a circle, each flying to the antipodal point).
"""

# The package's modules, each importing only those before it: parts (ScenarioError and the
# dataclasses of a scenario's tables), options (the one number check and the method option tables),
# schema (every key as data), validation (the checks and parsers of those tables), model
# (Scenario, its document and overrides, scenario_from_dict), generators (circle-N, traffic-N, the
# two swarms) and loading (the +VARIANT suffixes, load_scenario, --set); this module re-exports
# their names.
from .generators import CIRCLE_RE as CIRCLE_RE
from .generators import SWARMS_RE as SWARMS_RE
from .generators import TRAFFIC_RE as TRAFFIC_RE
from .generators import circle_scenario as circle_scenario
from .generators import traffic_scenario as traffic_scenario
from .generators import two_swarms as two_swarms
from .loading import BUILTIN_FILES as BUILTIN_FILES
from .loading import VARIANTS as VARIANTS
from .loading import apply_variant as apply_variant
from .loading import as_scenario as as_scenario
from .loading import builtin_names as builtin_names
from .loading import load_scenario as load_scenario
from .loading import override_tables as override_tables
from .loading import tomllib as tomllib  # tomllib, or tomli on Python 3.10
from .model import TOP_KEYS as TOP_KEYS
from .model import VEHICLES as VEHICLES
from .model import Scenario as Scenario
from .model import scenario_from_dict as scenario_from_dict
from .parts import Destination as Destination
from .parts import Faults as Faults
from .parts import Jitter as Jitter
from .parts import ScenarioError as ScenarioError
from .parts import Separation as Separation
from .parts import SimulationSettings as SimulationSettings
from .parts import UAVLoss as UAVLoss
from .parts import UAVSpec as UAVSpec
from .validation import AIRFRAME_BOUNDS as AIRFRAME_BOUNDS
from .validation import ENVELOPE_BOUNDS as ENVELOPE_BOUNDS
from .validation import FIELD_NUMBER_BOUNDS as FIELD_NUMBER_BOUNDS
from .validation import JITTER_BOUNDS as JITTER_BOUNDS
from .validation import OBSTACLE_KEYS as OBSTACLE_KEYS
from .validation import PARTICLE_BOUNDS as PARTICLE_BOUNDS
from .validation import SEPARATION_BOUNDS as SEPARATION_BOUNDS
from .validation import SIM_BOUNDS as SIM_BOUNDS

__test__ = {"load_scenario": load_scenario}
"""The ``>>>`` examples of this package's entry points, run by ``doctest.testmod`` of
:mod:`fieldctl.scenario` (which finds only what a module defines itself, not its re-exports)."""
