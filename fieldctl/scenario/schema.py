"""The scenario schema as data: every key of a scenario file, its type, unit, default and range.

The validators (:mod:`fieldctl.scenario.validation`, :mod:`fieldctl.scenario.model`) take the
bounds and defaults of the number keys from :data:`KEYS`, and the reference ``docs/schema.md`` is
generated from it (``fieldctl schema``), so the document cannot drift from what is enforced; a
test probes every bound listed here against the loader.

A path is dotted; ``[]`` marks an entry of an array of tables (``uavs[].speed`` is the ``speed``
of each ``[[uavs]]``). A default of :data:`REQUIRED` must be given, ``None`` means unset (the
rule of the key's description applies).
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, fields
from typing import Any

from ..field import PRESETS, SIDE_RULES, FieldParams
from ..vehicle import Airframe, Envelope, ParticleLimits
from .options import REQUIRED, default_text, range_text
from .parts import Faults, Jitter, Separation, SimulationSettings


@dataclass(frozen=True)
class Key:
    """One key of the scenario schema.

    Parameters
    ----------
    path : str
        Dotted path; ``[]`` marks the entries of an array of tables.
    type : str
        What the value is, as the reference shows it ("number", "whole number", "string", "[x, y, z]", ...).
    unit : str
        SI unit, or degrees where the key's name ends in ``_deg``; empty for a pure number.
    default : object
        :data:`REQUIRED`, ``None`` (unset) or the value taken when the key is left out.
    lo, hi : float or None
        The bounds of a number (None: unbounded on that side).
    lo_open : bool
        Whether ``lo`` itself is refused.
    choices : tuple of str
        The allowed strings of a "one of" key.
    doc : str
        What it means, and any rule that involves other keys.
    """

    path: str
    type: str
    unit: str = ""
    default: Any = REQUIRED
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] = ()
    doc: str = ""

    @property
    def bounds(self) -> tuple[float | None, float | None, bool]:
        """``(lo, hi, lo_open)``, the arguments of the validators' number check."""
        return self.lo, self.hi, self.lo_open

    @property
    def integer(self) -> bool:
        return self.type == "whole number"

    def range_text(self) -> str:
        """The allowed values in words: ``> 0``, ``[0, 1]``, ``(0, 80]``, ``one of a, b``."""
        return range_text(self.lo, self.hi, self.lo_open, self.choices)


def _table(prefix: str, cls, specs: dict[str, tuple]) -> list[Key]:
    """The keys of a table held by dataclass ``cls``: defaults from its fields, the rest from
    ``specs[name] = (type, unit, lo, hi, lo_open, doc)``; every field must be specified."""
    out = []
    missing = [f.name for f in fields(cls) if f.init and f.name not in specs]
    if missing:  # a new field of the dataclass must join the schema
        raise AssertionError(f"schema of [{prefix}] misses {missing}")
    for f in fields(cls):
        if not f.init:
            continue
        typ, unit, lo, hi, lo_open, doc = specs[f.name]
        default = REQUIRED if f.default is MISSING and f.default_factory is MISSING else f.default
        out.append(Key(f"{prefix}.{f.name}", typ, unit, default, lo, hi, lo_open, doc=doc))
    return out


N, W = "number", "whole number"
_KEYS: list[Key] = [
    Key("name", "string", default="unnamed", doc="The scenario's name, in the tables and file names."),
    Key("description", "string", default="", doc="Free text."),
    Key("vehicle", "string", default="fixed-wing", choices=("fixed-wing", "particle"),
        doc="The vehicle model: the fixed-wing (everything) or the paper's double-integrator particle."),
    Key("cruise_speed", N, "m/s", None,
        doc="The scenario-wide default cruise speed, in the speed band ([v_min, v_max]; [0, speed_max] "
            "for the particle). Unset: 40 % of the way up the band."),
    Key("destination_radius", N, "m", 10.0, 0.0, None, True,
        doc="Arrival radius round a UAV's own destination (`uavs[].destination`)."),
    Key("destination.center", "[x, y, z]", "m", None,
        doc="The shared destination's centre; required unless every UAV has its own destination."),
    Key("destination.radius", N, "m", 30.0, 0.0, None, True, doc="Radius of the shared destination zone."),
    Key("uavs[].position", "[x, y, z]", "m", REQUIRED,
        doc="Initial position; the altitude within [h_min, h_max], outside every obstacle."),
    Key("uavs[].speed", N, "m/s", None,
        doc="Initial speed, in the speed band. Unset: the middle of the band (the fixed-wing), 0 (the particle)."),
    Key("uavs[].heading_deg", N, "deg", 0.0, -360.0, 360.0, doc="Initial course, from the x axis, anticlockwise."),
    Key("uavs[].destination", "[x, y, z]", "m", None,
        doc="The UAV's own destination; required without a shared `[destination]`."),
    Key("uavs[].swarm", W, "", 0, 0, 1000, doc="The swarm the UAV belongs to (formation neighbours)."),
    Key("uavs[].cruise_speed", N, "m/s", None, doc="The UAV's own cruise speed, in the speed band; unset: "
        "the scenario-wide default."),
    *_table("envelope", Envelope, {
        "v_min": (N, "m/s", 0.0, None, True, "Minimum (stall) speed; below `v_max`."),
        "v_max": (N, "m/s", 0.0, None, True, "Maximum speed."),
        "h_min": (N, "m", 0.0, None, False, "Altitude floor; below `h_max`."),
        "h_max": (N, "m", 0.0, None, True, "Altitude ceiling."),
        "n_min": (N, "g", 0.0, None, False, "Minimum load factor; below 1."),
        "n_max": (N, "g", 0.0, None, True, "Maximum load factor; above 1/cos(bank_max_deg), so that a level "
                                           "turn at full bank is possible."),
        "thrust_max": (N, "N", 0.0, None, True, "Maximum thrust."),
        "bank_max_deg": (N, "deg", 0.0, 80.0, True, "Bank limit."),
        "climb_rate_max": (N, "m/s", 0.0, None, True, "Largest climb rate."),
        "descent_rate_max": (N, "m/s", 0.0, None, True, "Largest descent rate."),
        "roll_rate_max_deg": (N, "deg/s", 0.0, None, True, "Roll-rate limit of the flown bank; unset: the bank "
                                                          "changes at once."),
    }),
    *_table("airframe", Airframe, {
        "mass": (N, "kg", 0.0, None, True, "Mass."),
        "wing_area": (N, "m^2", 0.0, None, True, "Wing area S of the drag polar."),
        "cd0": (N, "", 0.0, None, False, "Zero-lift drag coefficient CD0."),
        "induced_drag_k": (N, "", 0.0, None, False, "Induced-drag factor K (CD = CD0 + K CL^2)."),
        "air_density": (N, "kg/m^3", 0.0, None, True, "Air density rho."),
    }),
    *_table("particle", ParticleLimits, {
        "speed_max": (N, "m/s", 0.0, None, True, "The particle's speed limit."),
        "accel_max": (N, "m/s^2", 0.0, None, True, "The particle's acceleration limit."),
    }),
    *_table("separation", Separation, {
        "protection_radius": (N, "m", 0.0, None, True, "Horizontal radius r_pr of the protection zone."),
        "protection_height": (N, "m", 0.0, None, True, "Vertical distance h_pr: a pair closer than r_pr "
                                                       "horizontally and h_pr vertically has lost separation."),
    }),
    *_table("simulation", SimulationSettings, {
        "dt": (N, "s", 0.0, 1.0, True, "Simulation step."),
        "t_max": (N, "s", 0.0, 1.0e6, True, "Simulated time limit."),
        "log_every": (W, "", 1, 100000, False, "Keep every k-th step in the trajectory (the referee judges "
                                              "every step whatever is kept)."),
    }),
    *_table("jitter", Jitter, {
        "position_std": (N, "m", 0.0, None, False, "Standard deviation of the seeded initial position jitter."),
        "heading_std_deg": (N, "deg", 0.0, 180.0, False, "Standard deviation of the initial heading jitter."),
    }),
    *_table("field", FieldParams, {
        "preset": ("string", "", None, None, False, "Aggregate state (paper eq. 17): supplies alpha, beta, a, b "
                                                   "unless given; one of " + ", ".join(PRESETS) + "."),
        "alpha": (N, "", 1.0, 8.0, False, "Attraction exponent (eqs. 5-6); unset: the preset's."),
        "beta": (N, "", 1.0, 10.0, False, "Repulsion exponent; above alpha; unset: the preset's."),
        "a": (N, "", 0.0, None, False, "Attraction coefficient; unset: the preset's."),
        "b": (N, "", 0.0, None, False, "Repulsion coefficient; unset: the preset's."),
        "equilibrium_distance": (N, "m", 0.0, None, True, "r_cr, where attraction and repulsion balance (eq. 4)."),
        "gravity_constant": (N, "", 0.0, None, True, "G of eqs. 5-6; unset: P r_cr^alpha / m^2."),
        "destination_pull": (N, "N", 0.0, None, True, "P, the constant pull to the destination (eqs. 10-14)."),
        "obstacle_gain": (N, "", 0.0, None, False, "Obstacle repulsion at half its range, in units of P."),
        "obstacle_range": (N, "m", 0.0, None, True, "Distance from an obstacle beyond which it does not repel."),
        "side_rule": ("string", "", None, None, False, "Vortex direction (eq. 18): `left` clockwise, `right` "
                                                       "anticlockwise; one of " + ", ".join(SIDE_RULES) + "."),
        "vortex_angle_deg": (N, "deg", 0.0, 90.0, False, "delta of eq. 18; used only with a side rule."),
        "sensing_range": (N, "m", 0.0, None, True, "Range of neighbour and obstacle sensing."),
        "cruise_speed": (N, "m/s", 0.0, None, True, "Older place of the top-level `cruise_speed` (not both)."),
        "max_neighbours": (W, "", 1, None, False, "Sense at most this many nearest neighbours; unset: all."),
        "pair_force_cap": (N, "", 0.0, None, True, "Cap of each pair force, in units of P."),
    }),
    *_table("faults", Faults, {
        "losses": ("list of {uav, time}", "", None, None, False, "UAVs lost at a time (`faults.losses[]`)."),
        "drop_probability": (N, "", 0.0, 1.0, False, "Probability that a message is lost."),
        "stale_after_s": (N, "s", 0.0, 60.0, False, "A heard state older than this is forgotten."),
        "latency_s": (N, "s", 0.0, 60.0, False, "Delivery delay of every message."),
        "comm_range": (N, "m", 0.0, None, True, "Radio range; at most `field.sensing_range`; unset: unlimited."),
        "position_noise_std": (N, "m", 0.0, 1000.0, False, "Noise of the broadcast position."),
        "speed_noise_std": (N, "m/s", 0.0, 100.0, False, "Noise of the broadcast speed."),
        "heading_noise_std_deg": (N, "deg", 0.0, 180.0, False, "Noise of the broadcast heading."),
    }),
    Key("faults.losses[].uav", W, "", REQUIRED, 0, None, doc="Index of the lost UAV (0 .. N-1)."),
    Key("faults.losses[].time", N, "s", REQUIRED, 0.0, None, doc="When it is lost."),
    Key("obstacles[].type", "string", "", "cylinder", choices=("cylinder", "sphere", "prism"),
        doc="The solid; the keys below apply as noted."),
    Key("obstacles[].center", "[x, y] or [x, y, z]", "m", REQUIRED,
        doc="Axis of a cylinder ([x, y]; a z is ignored), centre of a sphere ([x, y, z])."),
    Key("obstacles[].radius", N, "m", REQUIRED, 0.0, None, True, doc="Radius (cylinder, sphere)."),
    Key("obstacles[].vertices", "list of [x, y]", "m", REQUIRED,
        doc="At least 3 corners of the footprint (prism)."),
    Key("obstacles[].height", N, "m", 1.0e4, 0.0, None, True, doc="Altitude of the top (cylinder, prism)."),
    Key("obstacles[].base", N, "m", 0.0, 0.0, None, doc="Altitude of the bottom (cylinder, prism)."),
    Key("obstacles[].velocity", "[vx, vy] or [vx, vy, vz]", "m/s", (0.0, 0.0),
        doc="Constant velocity: [vx, vy] (cylinder, prism), [vx, vy, vz] (sphere)."),
    Key("obstacles[].label", "string", "", "", doc="A name for plots and reports."),
    Key("intruders[].position", "[x, y, z]", "m", REQUIRED, doc="A manned aircraft's initial position."),
    Key("intruders[].velocity", "[vx, vy] or [vx, vy, 0]", "m/s", REQUIRED, doc="Its constant, level velocity."),
    Key("intruders[].protection_radius", N, "m", 30.0, 0.0, None, True, doc="Horizontal radius of its zone."),
    Key("intruders[].protection_height", N, "m", 15.0, 0.0, None, True,
        doc="Half-height of its zone, above and below its altitude."),
    Key("methods.<name>", "table", "", None,
        doc="The options of one registered method (`fieldctl schema` lists them below); a table of no "
            "registered method is refused."),
]

KEYS: dict[str, Key] = {k.path: k for k in _KEYS}
"""Every key of the scenario schema, by path."""


def bounds_of(table: str) -> dict[str, tuple[float | None, float | None, bool]]:
    """``{key: (lo, hi, lo_open)}`` of the number keys of ``[table]`` (the validators' bounds)."""
    prefix = table + "."
    return {k.path[len(prefix):]: k.bounds for k in _KEYS
            if k.path.startswith(prefix) and "." not in k.path[len(prefix):] and k.type in (N, W)}


def markdown(method_options: dict[str, list[tuple[str, str, str, str, str, str]]] | None = None) -> str:
    """The scenario reference as Markdown (``docs/schema.md``).

    Parameters
    ----------
    method_options : dict, optional
        ``{method: [(key, type, unit, default, allowed, meaning), ...]}``: the options of each method's
        ``[methods.<name>]`` table (:func:`fieldctl.scenario.options.option_reference`; the command
        line passes those of the registry, which this package may not import).

    Returns
    -------
    str
        One table per scenario table, then one per method.
    """
    lines = ["# Scenario reference", "",
             "Every key of a scenario file (TOML), generated from the schema the loader enforces "
             "(`fieldctl schema > docs/schema.md`; a test keeps this file equal to that output). The "
             "scenarios and an example file are in [scenarios.md](scenarios.md). A path `uavs[].speed` "
             "is the `speed` of each `[[uavs]]`. Degrees appear only in keys ending in `_deg`; "
             "everything else is SI.", ""]
    header = ["| key | type | unit | default | allowed | meaning |", "| --- | --- | --- | --- | --- | --- |"]
    groups: dict[str, list[Key]] = {}
    for k in _KEYS:
        groups.setdefault(k.path.rsplit(".", 1)[0] if "." in k.path else "", []).append(k)
    for head, keys in groups.items():
        title = "Top level" if not head else f"[[{head[:-2]}]]" if head.endswith("[]") else f"[{head}]"
        lines += [f"## {title.replace('[]', '')}", "", *header]
        for k in keys:
            name = k.path.rsplit(".", 1)[-1]
            lines.append(f"| `{name}` | {k.type} | {k.unit} | {default_text(k.default)} | {k.range_text()} | {k.doc} |")
        lines.append("")
    if method_options:
        lines += ["## Method options", "",
                  "Each registered method reads its `[methods.<name>]` table; `[methods.\"field+cbf\"]` "
                  "applies on top of `[methods.cbf]`. Rules that join several keys are checked too and "
                  "named in their error.", ""]
    seen: dict[tuple, str] = {}
    for method, rows in (method_options or {}).items():
        title = f"[methods.{method}]" if "+" not in method else f'[methods."{method}"]'
        lines += [f"### {title}", ""]
        if tuple(rows) in seen:
            lines += [f"The keys of `{seen[tuple(rows)]}`.", ""]
            continue
        seen[tuple(rows)] = title
        lines += header
        lines += [f"| `{key}` | {typ} | {unit} | {default} | {allowed} | {doc} |"
                  for key, typ, unit, default, allowed, doc in rows]
        lines.append("")
    return "\n".join(lines)
