"""Validation of the scenario file's tables: the checks behind every :class:`ScenarioError`.

Number, vector and table checks, the bounds of each table's numbers, and the parsers of the
``[field]``, ``[faults]``, ``[[intruders]]`` and ``[[obstacles]]`` tables. The whole document is
checked by :func:`fieldctl.scenario.scenario_from_dict` (:mod:`fieldctl.scenario.model`).
"""

from __future__ import annotations

from dataclasses import fields

from ..field import PRESETS, SIDE_RULES, FieldParams
from ..obstacles import Cylinder, Prism, Sphere
from .options import check_number
from .parts import Faults, ScenarioError, UAVLoss
from .schema import KEYS, REQUIRED, bounds_of


def _fail(where: str, message: str):
    raise ScenarioError(f"{where}: {message}")


def _vector(value, where: str, length: tuple[int, ...]):
    if not isinstance(value, (list, tuple)) or len(value) not in length:
        want = " or ".join(str(n) for n in length)
        _fail(where, f"must be a list of {want} numbers, got {value!r}")
    return tuple(check_number(v, f"{where}[{k}]") for k, v in enumerate(value))


def _table(value, where: str) -> dict:
    if not isinstance(value, dict):
        _fail(where, f"must be a table, got {type(value).__name__} {value!r}")
    return value


def _check_keys(table: dict, allowed, where: str):
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        _fail(f"{where}.{unknown[0]}" if where else unknown[0],
              f"unknown key; allowed keys here: {', '.join(sorted(allowed))}")


def _dataclass_table(cls, table, where: str, bounds: dict):
    table = _table(table, where)
    names = [f.name for f in fields(cls)]
    _check_keys(table, names, where)
    values = {}
    for k, v in table.items():
        lo, hi, lo_open = bounds.get(k, (None, None, False))
        if v is None:
            continue
        values[k] = check_number(v, f"{where}.{k}", lo, hi, lo_open)
    return cls(**values)


# The bounds of each table's numbers, from the schema (:mod:`fieldctl.scenario.schema`).
ENVELOPE_BOUNDS = bounds_of("envelope")
AIRFRAME_BOUNDS = bounds_of("airframe")
PARTICLE_BOUNDS = bounds_of("particle")
SEPARATION_BOUNDS = bounds_of("separation")
SIM_BOUNDS = bounds_of("simulation")
JITTER_BOUNDS = bounds_of("jitter")
FIELD_NUMBER_BOUNDS = bounds_of("field")


def _key(table: dict, path: str, where: str):
    """The number at schema ``path`` (``faults.latency_s``, ``obstacles[].radius``) in ``table``,
    or its default, checked against the schema's bounds; ``where`` names it in errors."""
    key = KEYS[path]
    value = table.get(path.rsplit(".", 1)[-1], key.default)
    return check_number(None if value is REQUIRED else value, where, *key.bounds, integer=key.integer)


def _parse_field(table, where="field") -> FieldParams:
    table = _table(table, where)
    _check_keys(table, [f.name for f in fields(FieldParams)], where)
    values = {}
    for k, v in table.items():
        if k == "preset":
            if v not in PRESETS:
                _fail(f"{where}.preset", f"must be one of {', '.join(PRESETS)}, got {v!r}")
            values[k] = v
        elif k == "side_rule":
            if v not in SIDE_RULES:
                _fail(f"{where}.side_rule", f"must be one of {', '.join(SIDE_RULES)}, got {v!r}")
            values[k] = v
        else:
            values[k] = _key(table, f"field.{k}", f"{where}.{k}")
    params = FieldParams(**values)
    r = params.resolved()
    if r.beta <= r.alpha:
        _fail(f"{where}.beta",
              f"must be greater than alpha ({r.alpha}) so that repulsion wins at short range, got {r.beta}")
    return params


def _label(table, where) -> str:
    label = table.get("label", "")
    if not isinstance(label, str):
        _fail(f"{where}.label", f"must be a string, got {label!r}")
    return label


def _parse_intruder(table, where, k) -> Cylinder:
    """A non-cooperative manned aircraft: a moving cylinder of its own protection zone."""
    table = _table(table, where)
    _check_keys(table, ["position", "velocity", "protection_radius", "protection_height"], where)
    pos = _vector(table.get("position"), f"{where}.position", (3,))
    vel = _vector(table.get("velocity"), f"{where}.velocity", (2, 3))
    if len(vel) == 3 and vel[2] != 0.0:
        _fail(f"{where}.velocity[2]", f"a manned aircraft flies a level track: must be 0, got {vel[2]}")
    r = _key(table, "intruders[].protection_radius", f"{where}.protection_radius")
    hh = _key(table, "intruders[].protection_height", f"{where}.protection_height")
    return Cylinder(center=pos[:2], radius=r, base=max(pos[2] - hh, 0.0), height=pos[2] + hh,
                    velocity=vel[:2], label=f"manned-{k}")


def _parse_faults(table) -> Faults:
    table = _table(table, "faults")
    _check_keys(table, ["losses", "drop_probability", "stale_after_s", "latency_s", "comm_range",
                        "position_noise_std", "speed_noise_std", "heading_noise_std_deg"], "faults")
    losses_raw = table.get("losses", [])
    if not isinstance(losses_raw, list):
        _fail("faults.losses", f"must be a list of {{uav, time}} tables, got {losses_raw!r}")
    losses = []
    for k, item in enumerate(losses_raw):
        item = _table(item, f"faults.losses[{k}]")
        _check_keys(item, ["uav", "time"], f"faults.losses[{k}]")
        losses.append(UAVLoss(uav=_key(item, "faults.losses[].uav", f"faults.losses[{k}].uav"),
                              time=_key(item, "faults.losses[].time", f"faults.losses[{k}].time")))
    comm = table.get("comm_range")
    number = {k: _key(table, f"faults.{k}", f"faults.{k}") for k in
              ("drop_probability", "stale_after_s", "latency_s", "position_noise_std", "speed_noise_std",
               "heading_noise_std_deg")}
    return Faults(losses=tuple(losses), comm_range=None if comm is None else _key(table, "faults.comm_range",
                                                                                  "faults.comm_range"), **number)


OBSTACLE_KEYS = {"cylinder": ("type", "center", "radius", "height", "base", "velocity", "label"),
                 "sphere": ("type", "center", "radius", "velocity", "label"),
                 "prism": ("type", "vertices", "height", "base", "velocity", "label")}
"""The keys of each ``[[obstacles]]`` type."""


def _parse_obstacle(table, where) -> object:
    table = _table(table, where)
    kind = table.get("type", "cylinder")
    if kind == "cylinder":
        _check_keys(table, OBSTACLE_KEYS["cylinder"], where)
        center = _vector(table.get("center"), f"{where}.center", (2, 3))[:2]
        return Cylinder(label=_label(table, where), center=center,
                        radius=_key(table, "obstacles[].radius", f"{where}.radius"),
                        height=_key(table, "obstacles[].height", f"{where}.height"),
                        base=_key(table, "obstacles[].base", f"{where}.base"),
                        velocity=_vector(table.get("velocity", [0.0, 0.0]), f"{where}.velocity", (2,)))
    if kind == "sphere":
        _check_keys(table, OBSTACLE_KEYS["sphere"], where)
        return Sphere(label=_label(table, where),center=_vector(table.get("center"), f"{where}.center", (3,)),
                      radius=_key(table, "obstacles[].radius", f"{where}.radius"),
                      velocity=_vector(table.get("velocity", [0.0, 0.0, 0.0]), f"{where}.velocity", (3,)))
    if kind == "prism":
        _check_keys(table, OBSTACLE_KEYS["prism"], where)
        verts = table.get("vertices")
        if not isinstance(verts, list) or len(verts) < 3:
            _fail(f"{where}.vertices", f"must be a list of at least 3 [x, y] points, got {verts!r}")
        vs = tuple(_vector(v, f"{where}.vertices[{k}]", (2,)) for k, v in enumerate(verts))
        return Prism(label=_label(table, where), vertices=vs,
                     height=_key(table, "obstacles[].height", f"{where}.height"),
                     base=_key(table, "obstacles[].base", f"{where}.base"),
                     velocity=_vector(table.get("velocity", [0.0, 0.0]), f"{where}.velocity", (2,)))
    _fail(f"{where}.type", f"must be one of cylinder, sphere, prism, got {kind!r}")
