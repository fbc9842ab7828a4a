"""Validation of the scenario file's tables: the checks behind every :class:`ScenarioError`.

Number, vector and table checks, the bounds of each table's numbers, and the parsers of the
``[field]``, ``[faults]``, ``[[intruders]]`` and ``[[obstacles]]`` tables. The whole document is
checked by :func:`fieldctl.scenario.scenario_from_dict` (:mod:`fieldctl.scenario.model`).
"""

from __future__ import annotations

import math
from dataclasses import fields

from ..field import PRESETS, SIDE_RULES, FieldParams
from ..obstacles import Cylinder, Prism, Sphere
from .parts import Faults, ScenarioError, UAVLoss


def _fail(where: str, message: str):
    raise ScenarioError(f"{where}: {message}")


def _number(value, where: str, lo=None, hi=None, lo_open=False, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(where, f"must be a number, got {type(value).__name__} {value!r}")
    if integer and not float(value).is_integer():
        _fail(where, f"must be a whole number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        _fail(where, f"must be a finite number, got {value!r}")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        rng = f"> {lo}" if lo_open else f">= {lo}"
        _fail(where, f"must be {rng}" + (f" and <= {hi}" if hi is not None else "") + f", got {value!r}")
    if hi is not None and x > hi:
        _fail(where, f"must be <= {hi}" + (f" and >= {lo}" if lo is not None else "") + f", got {value!r}")
    return int(x) if integer else x


def _vector(value, where: str, length: tuple[int, ...]):
    if not isinstance(value, (list, tuple)) or len(value) not in length:
        want = " or ".join(str(n) for n in length)
        _fail(where, f"must be a list of {want} numbers, got {value!r}")
    return tuple(_number(v, f"{where}[{k}]") for k, v in enumerate(value))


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
        values[k] = _number(v, f"{where}.{k}", lo, hi, lo_open)
    return cls(**values)


ENVELOPE_BOUNDS = {
    "v_min": (0.0, None, True), "v_max": (0.0, None, True), "h_min": (0.0, None, False),
    "h_max": (0.0, None, True), "n_min": (0.0, None, False), "n_max": (0.0, None, True),
    "thrust_max": (0.0, None, True), "bank_max_deg": (0.0, 80.0, True),
    "climb_rate_max": (0.0, None, True), "descent_rate_max": (0.0, None, True),
    "roll_rate_max_deg": (0.0, None, True),
}
AIRFRAME_BOUNDS = {k: (0.0, None, True) for k in ("mass", "wing_area", "air_density")} | {
    "cd0": (0.0, None, False), "induced_drag_k": (0.0, None, False)}
PARTICLE_BOUNDS = {"speed_max": (0.0, None, True), "accel_max": (0.0, None, True)}
SEPARATION_BOUNDS = {"protection_radius": (0.0, None, True), "protection_height": (0.0, None, True)}
SIM_BOUNDS = {"dt": (0.0, 1.0, True), "t_max": (0.0, 1.0e6, True)}
JITTER_BOUNDS = {"position_std": (0.0, None, False), "heading_std_deg": (0.0, 180.0, False)}
FIELD_NUMBER_BOUNDS = {
    "alpha": (1.0, 8.0, False), "beta": (1.0, 10.0, False), "a": (0.0, None, False), "b": (0.0, None, False),
    "equilibrium_distance": (0.0, None, True), "gravity_constant": (0.0, None, True),
    "destination_pull": (0.0, None, True), "obstacle_gain": (0.0, None, False),
    "obstacle_range": (0.0, None, True), "vortex_angle_deg": (0.0, 90.0, False),
    "sensing_range": (0.0, None, True), "cruise_speed": (0.0, None, True),
    "pair_force_cap": (0.0, None, True),
}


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
        elif k == "max_neighbours":
            values[k] = _number(v, f"{where}.{k}", 1, None, integer=True)
        else:
            lo, hi, lo_open = FIELD_NUMBER_BOUNDS[k]
            values[k] = _number(v, f"{where}.{k}", lo, hi, lo_open)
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
    r = _number(table.get("protection_radius", 30.0), f"{where}.protection_radius", 0.0, None, True)
    hh = _number(table.get("protection_height", 15.0), f"{where}.protection_height", 0.0, None, True)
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
        losses.append(UAVLoss(uav=_number(item.get("uav"), f"faults.losses[{k}].uav", 0, None, integer=True),
                              time=_number(item.get("time"), f"faults.losses[{k}].time", 0.0)))
    comm = table.get("comm_range")
    return Faults(
        losses=tuple(losses),
        drop_probability=_number(table.get("drop_probability", 0.0), "faults.drop_probability", 0.0, 1.0),
        stale_after_s=_number(table.get("stale_after_s", 1.0), "faults.stale_after_s", 0.0, 60.0),
        latency_s=_number(table.get("latency_s", 0.0), "faults.latency_s", 0.0, 60.0),
        comm_range=None if comm is None else _number(comm, "faults.comm_range", 0.0, None, True),
        position_noise_std=_number(table.get("position_noise_std", 0.0), "faults.position_noise_std", 0.0, 1000.0),
        speed_noise_std=_number(table.get("speed_noise_std", 0.0), "faults.speed_noise_std", 0.0, 100.0),
        heading_noise_std_deg=_number(table.get("heading_noise_std_deg", 0.0), "faults.heading_noise_std_deg",
                                      0.0, 180.0))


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
                        radius=_number(table.get("radius"), f"{where}.radius", 0.0, None, True),
                        height=_number(table.get("height", 1.0e4), f"{where}.height", 0.0, None, True),
                        base=_number(table.get("base", 0.0), f"{where}.base", 0.0),
                        velocity=_vector(table.get("velocity", [0.0, 0.0]), f"{where}.velocity", (2,)))
    if kind == "sphere":
        _check_keys(table, OBSTACLE_KEYS["sphere"], where)
        return Sphere(label=_label(table, where),center=_vector(table.get("center"), f"{where}.center", (3,)),
                      radius=_number(table.get("radius"), f"{where}.radius", 0.0, None, True),
                      velocity=_vector(table.get("velocity", [0.0, 0.0, 0.0]), f"{where}.velocity", (3,)))
    if kind == "prism":
        _check_keys(table, OBSTACLE_KEYS["prism"], where)
        verts = table.get("vertices")
        if not isinstance(verts, list) or len(verts) < 3:
            _fail(f"{where}.vertices", f"must be a list of at least 3 [x, y] points, got {verts!r}")
        vs = tuple(_vector(v, f"{where}.vertices[{k}]", (2,)) for k, v in enumerate(verts))
        return Prism(label=_label(table, where), vertices=vs,
                     height=_number(table.get("height", 1.0e4), f"{where}.height", 0.0, None, True),
                     base=_number(table.get("base", 0.0), f"{where}.base", 0.0),
                     velocity=_vector(table.get("velocity", [0.0, 0.0]), f"{where}.velocity", (2,)))
    _fail(f"{where}.type", f"must be one of cylinder, sphere, prism, got {kind!r}")
