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

The TOML schema is documented in docs/scenarios.md. Built-in names:
``paper-exp1``, ``paper-exp2``, ``paper-exp3`` (files in ``fieldctl/scenarios/``) and the
generator ``circle-N`` (N UAVs evenly on a circle, each flying to the antipodal point).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import sys
from dataclasses import asdict, dataclass, fields, is_dataclass, replace
from dataclasses import field as dc_field
from importlib import resources
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser from PyPI (a dependency there, see pyproject.toml)
    import tomli as tomllib

import numpy as np
from scipy.spatial import cKDTree

from .errors import UserError
from .field import PRESETS, SIDE_RULES, FieldParams
from .guidance import band_cruise_speed
from .obstacles import Cylinder, Prism, Sphere, obstacle_distances
from .vehicle import Airframe, Envelope, ParticleLimits

VEHICLES = ("fixed-wing", "particle")
BUILTIN_FILES = ("paper-exp1", "paper-exp2", "paper-exp3")
CIRCLE_RE = re.compile(r"^circle-(\d+)$")


class ScenarioError(UserError):
    """A scenario that cannot be flown; the message names the field and the allowed values."""


@dataclass(frozen=True)
class SimulationSettings:
    """Integration and logging: fixed step ``dt`` [s], time limit ``t_max`` [s], log every k-th step."""

    dt: float = 0.05
    t_max: float = 300.0
    log_every: int = 1


@dataclass(frozen=True)
class Separation:
    """The protection zone (Fig. 9): horizontal radius r_pr and vertical half-height h_pr [m]."""

    protection_radius: float = 3.0
    protection_height: float = 3.0


@dataclass(frozen=True)
class Destination:
    """The shared destination zone of a swarm: a sphere-like zone of ``radius`` round ``center``."""

    center: tuple[float, float, float]
    radius: float = 30.0


@dataclass(frozen=True)
class UAVSpec:
    """Initial state of one UAV, its own destination when the scenario gives one per UAV, and its
    own cruise speed [m/s] (``None``: the scenario-wide default, :meth:`Scenario.cruise_speeds`)."""

    position: tuple[float, float, float]
    speed: float
    heading_deg: float = 0.0
    destination: tuple[float, float, float] | None = None
    swarm: int = 0
    cruise_speed: float | None = None


@dataclass(frozen=True)
class UAVLoss:
    """UAV ``uav`` is lost (removed from the flight) at time ``time`` [s]."""

    uav: int
    time: float


@dataclass(frozen=True)
class Faults:
    """Injected faults (the paper's future work): UAV losses, communication faults, sensor noise.

    Attributes
    ----------
    losses : tuple of UAVLoss
        UAVs removed at given times; the rest must re-form and go on.
    drop_probability : float
        Probability that one neighbour message is lost in one step (each directed link, each step,
        independently): the receiver gets no new message from that neighbour in that step and
        keeps its last one (see ``stale_after_s``).
    stale_after_s : float
        Staleness bound [s] of a carried message: when a link's message is dropped, the receiver
        keeps the neighbour's last heard state, its age growing by ``dt`` per step, while that age
        is at most ``stale_after_s``; after that the neighbour is gone until a message gets
        through again. A link never heard is absent. Default 1 s.
    latency_s : float
        Age of every neighbour message: UAV i hears UAV j's state of ``latency_s`` ago (rounded to
        whole steps). Own states are current.
    comm_range : float or None
        Range of the neighbour links [m], below the sensing range (``None``: the sensing range).
    position_noise_std, speed_noise_std, heading_noise_std_deg : float
        Zero-mean Gaussian noise on each UAV's estimate of its own state; neighbours hear the
        noisy estimate. The autopilot's inner loop flies on the true state.
    """

    losses: tuple = ()
    drop_probability: float = 0.0
    stale_after_s: float = 1.0
    latency_s: float = 0.0
    comm_range: float | None = None
    position_noise_std: float = 0.0
    speed_noise_std: float = 0.0
    heading_noise_std_deg: float = 0.0

    @property
    def any(self) -> bool:
        return bool(self.losses or self.drop_probability or self.latency_s or self.comm_range is not None
                    or self.position_noise_std or self.speed_noise_std or self.heading_noise_std_deg)


@dataclass(frozen=True)
class Jitter:
    """Seeded perturbation of the initial states: position std [m], heading std [deg]."""

    position_std: float = 0.5
    heading_std_deg: float = 2.0


@dataclass(frozen=True)
class Scenario:
    """A validated flight: the vehicles, their envelope, the field, obstacles and destination."""

    name: str
    uavs: tuple[UAVSpec, ...]
    vehicle: str = "fixed-wing"
    description: str = ""
    destination: Destination | None = None
    destination_radius: float = 10.0
    obstacles: tuple = ()
    airframe: Airframe = dc_field(default_factory=Airframe)
    envelope: Envelope = dc_field(default_factory=Envelope)
    particle: ParticleLimits = dc_field(default_factory=ParticleLimits)
    separation: Separation = dc_field(default_factory=Separation)
    field_params: FieldParams = dc_field(default_factory=FieldParams)
    simulation: SimulationSettings = dc_field(default_factory=SimulationSettings)
    jitter: Jitter = dc_field(default_factory=Jitter)
    faults: Faults = dc_field(default_factory=Faults)
    methods: dict = dc_field(default_factory=dict)
    cruise_speed: float | None = None

    @property
    def count(self) -> int:
        return len(self.uavs)

    def speed_band(self) -> tuple[float, float]:
        """The vehicle's speed band [m/s]: (v_min, v_max) of the fixed-wing, (0, speed_max) of the particle."""
        if self.vehicle == "particle":
            return 0.0, self.particle.speed_max
        return self.envelope.v_min, self.envelope.v_max

    def default_cruise_speed(self) -> float:
        """The scenario-wide default cruise speed [m/s]: the top-level ``cruise_speed``.

        When it is not given: ``field_params.cruise_speed`` (a scenario built in code with only
        that), else 40 % of the way up the speed band (:func:`fieldctl.guidance.band_cruise_speed`).
        """
        if self.cruise_speed is not None:
            return float(self.cruise_speed)
        if self.field_params.cruise_speed is not None:
            return float(self.field_params.cruise_speed)
        return band_cruise_speed(*self.speed_band())

    def cruise_speeds(self) -> np.ndarray:
        """Effective cruise speed of each UAV (N,) [m/s]: its own, else the scenario-wide default.

        The one source every method flies (go-to-goal speed, the field's speed at ``|F| = P``,
        the planners' planned speed).
        """
        default = self.default_cruise_speed()
        return np.array([default if u.cruise_speed is None else u.cruise_speed for u in self.uavs], float)

    @property
    def protection_radius(self) -> float:
        return self.separation.protection_radius

    @property
    def protection_height(self) -> float:
        return self.separation.protection_height

    def destinations(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-UAV destination points (N, 3) and zone radii (N,)."""
        n = self.count
        if self.destination is not None:
            pts = np.tile(np.asarray(self.destination.center, float), (n, 1))
            rad = np.full(n, self.destination.radius)
        else:
            pts = np.array([u.destination for u in self.uavs], float)
            rad = np.full(n, self.destination_radius)
        return pts, rad

    def initial_conditions(self, seed: int = 0):
        """Initial positions (N, 3), speeds (N,) and headings (N, rad), perturbed by the seed's jitter."""
        rng = np.random.default_rng(seed)
        pos = np.array([u.position for u in self.uavs], float)
        speed = np.array([u.speed for u in self.uavs], float)
        heading = np.radians([u.heading_deg for u in self.uavs])
        pos = pos + rng.normal(0.0, self.jitter.position_std, pos.shape) * np.array([1.0, 1.0, 0.2])
        heading = heading + np.radians(rng.normal(0.0, self.jitter.heading_std_deg, len(heading)))
        return pos, speed, heading

    def to_dict(self, seed: int | None = None) -> dict:
        """The scenario as flown, every default filled in (``scenario.json``).

        ``cruise_speed`` is the scenario-wide default and each ``uavs[k].cruise_speed`` that UAV's
        effective value (:meth:`cruise_speeds`); ``field.cruise_speed`` repeats the default.
        """
        default = self.default_cruise_speed()
        cruise = self.cruise_speeds().tolist()
        d = {
            "name": self.name,
            "description": self.description,
            "vehicle": self.vehicle,
            "uav_count": self.count,
            "cruise_speed": default,
            "uavs": [asdict(u) | {"cruise_speed": c} for u, c in zip(self.uavs, cruise)],
            "destination": None if self.destination is None else asdict(self.destination),
            "destination_radius": self.destination_radius,
            "obstacles": [o.to_dict() for o in self.obstacles],
            "airframe": asdict(self.airframe),
            "envelope": asdict(self.envelope),
            "particle": asdict(self.particle),
            "separation": asdict(self.separation),
            "protection_radius": self.protection_radius,
            "protection_height": self.protection_height,
            "v_min": self.envelope.v_min,
            "v_max": self.envelope.v_max,
            "bank_max_deg": self.envelope.bank_max_deg,
            "field": asdict(self.field_params.resolved()) | {"cruise_speed": default},
            "simulation": asdict(self.simulation),
            "jitter": asdict(self.jitter),
            "faults": asdict(self.faults),
            "methods": self.methods,
        }
        if seed is not None:
            pos, speed, heading = self.initial_conditions(seed)
            d["seed"] = seed
            d["initial_state"] = {"position": pos.tolist(), "speed": speed.tolist(),
                                  "heading_deg": np.degrees(heading).tolist()}
        return d

    def digest(self) -> str:
        """A short content hash of the scenario (provenance of results)."""
        blob = json.dumps(self.to_dict(), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def swarm_ids(self) -> np.ndarray:
        """Swarm index of each UAV (two swarms crossing have ids 0 and 1)."""
        return np.array([u.swarm for u in self.uavs], dtype=int)

    def to_document(self) -> dict:
        """The scenario as a scenario-file document (the TOML schema), every value as flown.

        :func:`scenario_from_dict` of it gives back this scenario, with one difference: a heading
        outside the schema's [-360, 360] deg (``circle-N`` builds some up to 540) is brought into
        it by whole turns. Obstacles and manned intruders are all ``[[obstacles]]`` (an intruder as
        the moving cylinder it is, its label kept); the scenario-wide default cruise speed is the
        top-level ``cruise_speed``. The nested tables are fresh copies (``methods`` too).
        """

        def present(obj) -> dict:
            return {k: v for k, v in asdict(obj).items() if v is not None}

        def uav(u: UAVSpec) -> dict:
            heading = float(u.heading_deg)
            while heading > 360.0:
                heading -= 360.0
            while heading < -360.0:
                heading += 360.0
            d = {"position": list(u.position), "speed": u.speed, "heading_deg": heading, "swarm": u.swarm}
            if u.destination is not None:
                d["destination"] = list(u.destination)
            if u.cruise_speed is not None:
                d["cruise_speed"] = u.cruise_speed
            return d

        def obstacle(o) -> dict:
            return {k: v for k, v in o.to_dict().items() if k in OBSTACLE_KEYS[o.kind]}

        faults = present(self.faults)
        faults["losses"] = [asdict(loss) for loss in self.faults.losses]
        doc = {
            "name": self.name, "description": self.description, "vehicle": self.vehicle,
            "uavs": [uav(u) for u in self.uavs], "destination_radius": self.destination_radius,
            "obstacles": [obstacle(o) for o in self.obstacles],
            "airframe": present(self.airframe), "envelope": present(self.envelope),
            "particle": present(self.particle), "separation": present(self.separation),
            "field": {k: v for k, v in present(self.field_params).items() if k != "cruise_speed"},
            "simulation": present(self.simulation), "jitter": present(self.jitter), "faults": faults,
            "methods": copy.deepcopy(self.methods),
        }
        if self.destination is not None:
            doc["destination"] = {"center": list(self.destination.center), "radius": self.destination.radius}
        default = self.cruise_speed if self.cruise_speed is not None else self.field_params.cruise_speed
        if default is not None:
            doc["cruise_speed"] = default
        return doc

    def with_overrides(self, **tables) -> "Scenario":
        """This scenario with some of its tables or keys changed, validated like a scenario file.

        Parameters
        ----------
        **tables
            Top-level keys of the scenario-file schema (:data:`TOP_KEYS`: ``simulation``,
            ``envelope``, ``field``, ``faults``, ``methods``, ``cruise_speed``, ...). A dict is
            merged into that table of :meth:`to_document` as a TOML table (a nested dict merges key
            by key, any other value replaces the key, ``None`` removes it so that its default
            applies): ``with_overrides(simulation={"t_max": 30.0}, methods={"cbf": {"eps_abs":
            1e-6}})`` keeps ``dt`` and the other ``[methods.*]`` keys. A plain value (a number, a
            string, a list of tables) replaces the key: ``cruise_speed=14.0``. A dataclass
            instance, or a tuple (of :class:`UAVSpec` or obstacles), under the attribute's name
            is taken as it is: ``simulation=dataclasses.replace(sc.simulation, t_max=30.0)``,
            ``field_params=FieldParams(...)``.

        Returns
        -------
        Scenario
            The scenario after :func:`scenario_from_dict` of the whole merged document (every
            check of a scenario file, those across tables too: UAV speeds within a new envelope,
            ``faults.comm_range`` within ``field.sensing_range``); the overridden keys hold the
            parser's values (dataclass instances given as they are), the others this scenario's
            own objects. The name is kept unless ``name`` is given.

        Raises
        ------
        ScenarioError
            ``"<scenario name>: <key>: <what is allowed>"``: the message of a scenario file with
            the same values (whose file name stands where the scenario's name is here). A key
            outside the schema names the allowed keys.
        """
        if not tables:
            return self
        attributes = {f.name for f in fields(Scenario)}
        as_is, values = {}, {}
        for key, value in tables.items():
            if isinstance(value, tuple) or (is_dataclass(value) and not isinstance(value, type)):
                attr = "field_params" if key == "field" else key
                if attr not in attributes:
                    raise ScenarioError(f"{self.name}: {key}: unknown key; allowed keys here: "
                                        f"{', '.join(sorted(attributes))}")
                as_is[attr] = value
            else:
                values["field" if key == "field_params" else key] = value
        base = replace(self, **as_is)
        parsed = scenario_from_dict(_merge_tables(base.to_document(), values), self.name)
        taken = {attr: getattr(parsed, attr) for key in values
                 for attr in _DOCUMENT_ATTRIBUTES.get(key, (key,))}
        return replace(base, **taken)


_DOCUMENT_ATTRIBUTES = {"field": ("field_params",), "intruders": ("obstacles",),
                        "cruise_speed": ("cruise_speed", "field_params")}
"""The :class:`Scenario` attributes a top-level document key sets, where they are not the key itself."""


def _merge_tables(doc: dict, changes: dict) -> dict:
    """``doc`` with ``changes`` merged in as TOML tables: a dict into a dict key by key, any
    other value in place of the old, ``None`` removing the key. ``doc`` is changed and returned."""
    for key, value in changes.items():
        if value is None:
            doc.pop(key, None)
        elif isinstance(value, dict) and isinstance(doc.get(key), dict):
            _merge_tables(doc[key], value)
        else:
            doc[key] = copy.deepcopy(value)
    return doc


def override_tables(assignments) -> dict:
    """Nested TOML tables of ``KEY=VALUE`` assignments (the command line's ``--set``).

    ``KEY`` is a TOML dotted key into the scenario-file schema (``simulation.t_max``,
    ``methods."field+cbf".eps_abs``); ``VALUE`` is read as a TOML value (``true``, ``0.5``,
    ``[1, 2]``, ``"text"``), and a bare word that is not one is taken as a string
    (``methods.cbf.solver=osqp``). Later assignments win. The result goes to
    :meth:`Scenario.with_overrides` (``sc.with_overrides(**override_tables(...))``), which
    validates it.

    Raises
    ------
    ScenarioError
        An assignment without ``=`` or whose key is not a TOML dotted key.
    """
    tables: dict = {}
    for text in assignments:
        key, sep, raw = str(text).partition("=")
        key, raw = key.strip(), raw.strip()
        example = "e.g. simulation.t_max=60 or methods.\"field+cbf\".eps_abs=1e-6"
        if not sep or not key:
            raise ScenarioError(f"{text!r}: expected KEY=VALUE with a dotted KEY into the scenario schema ({example})")
        try:
            nested = tomllib.loads(f"{key} = 0")
        except tomllib.TOMLDecodeError:
            nested = None
        path = []
        while isinstance(nested, dict) and len(nested) == 1:
            (name, nested), = nested.items()
            path.append(name)
        if not path or nested != 0:
            raise ScenarioError(f"{key}: not a dotted key (parts are letters, digits, _ and -; quote a part with "
                                f"other characters, {example})")
        try:
            parsed = tomllib.loads(f"value = {raw}")
            value = parsed["value"] if list(parsed) == ["value"] else raw
        except tomllib.TOMLDecodeError:
            value = raw
        for name in reversed(path):
            value = {name: value}
        _merge_tables(tables, value)
    return tables


# --------------------------------------------------------------------------------------------
# validation helpers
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


TOP_KEYS = ("name", "description", "vehicle", "uavs", "destination", "destination_radius", "obstacles",
            "intruders", "airframe", "envelope", "particle", "separation", "field", "simulation", "jitter",
            "faults", "methods", "cruise_speed")


def scenario_from_dict(doc: dict, source: str = "scenario") -> Scenario:
    """Validate a parsed scenario document and build the :class:`Scenario`."""
    try:
        return _scenario_from_dict(doc)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def _scenario_from_dict(doc: dict) -> Scenario:
    doc = _table(doc, "document")
    _check_keys(doc, TOP_KEYS, "")
    name = doc.get("name", "unnamed")
    if not isinstance(name, str) or not name:
        _fail("name", f"must be a non-empty string, got {name!r}")
    description = doc.get("description", "")
    if not isinstance(description, str):
        _fail("description", f"must be a string, got {description!r}")
    vehicle = doc.get("vehicle", "fixed-wing")
    if vehicle not in VEHICLES:
        _fail("vehicle", f"must be one of {', '.join(VEHICLES)}, got {vehicle!r}")
    envelope = _dataclass_table(Envelope, doc.get("envelope", {}), "envelope", ENVELOPE_BOUNDS)
    if envelope.v_min >= envelope.v_max:
        _fail("envelope.v_min", f"must be below envelope.v_max ({envelope.v_max}), got {envelope.v_min}")
    if envelope.h_min >= envelope.h_max:
        _fail("envelope.h_min", f"must be below envelope.h_max ({envelope.h_max}), got {envelope.h_min}")
    if envelope.n_min >= 1.0 or envelope.n_max <= 1.0 / math.cos(envelope.bank_max):
        _fail("envelope.n_max", f"must exceed 1/cos(bank_max) = {1 / math.cos(envelope.bank_max):.3f} "
              f"(with n_min < 1) so that a level turn at full bank is possible, got n_min={envelope.n_min}, "
              f"n_max={envelope.n_max}")
    airframe = _dataclass_table(Airframe, doc.get("airframe", {}), "airframe", AIRFRAME_BOUNDS)
    particle = _dataclass_table(ParticleLimits, doc.get("particle", {}), "particle", PARTICLE_BOUNDS)
    separation = _dataclass_table(Separation, doc.get("separation", {}), "separation", SEPARATION_BOUNDS)
    sim_table = _table(doc.get("simulation", {}), "simulation")
    _check_keys(sim_table, ["dt", "t_max", "log_every"], "simulation")
    simulation = SimulationSettings(
        dt=_number(sim_table.get("dt", 0.05), "simulation.dt", *SIM_BOUNDS["dt"]),
        t_max=_number(sim_table.get("t_max", 300.0), "simulation.t_max", *SIM_BOUNDS["t_max"]),
        log_every=_number(sim_table.get("log_every", 1), "simulation.log_every", 1, 100000, integer=True))
    jitter = _dataclass_table(Jitter, doc.get("jitter", {}), "jitter", JITTER_BOUNDS)
    fparams = _parse_field(doc.get("field", {}))
    methods = _table(doc.get("methods", {}), "methods")
    for k, v in methods.items():
        _table(v, f"methods.{k}")

    destination = None
    if "destination" in doc:
        dt_ = _table(doc["destination"], "destination")
        _check_keys(dt_, ["center", "radius"], "destination")
        destination = Destination(center=_vector(dt_.get("center"), "destination.center", (3,)),
                                  radius=_number(dt_.get("radius", 30.0), "destination.radius", 0.0, None, True))
    dest_radius = _number(doc.get("destination_radius", 10.0), "destination_radius", 0.0, None, True)

    uav_list = doc.get("uavs")
    if not isinstance(uav_list, list) or not uav_list:
        _fail("uavs", f"must be a non-empty list of tables ([[uavs]]), got {uav_list!r}")
    if len(uav_list) > 100000:
        _fail("uavs", f"at most 100000 UAVs, got {len(uav_list)}")
    v_lo, v_hi = ((envelope.v_min, envelope.v_max) if vehicle == "fixed-wing" else (0.0, particle.speed_max))
    band = "envelope.v_min, envelope.v_max" if vehicle == "fixed-wing" else "0, particle.speed_max"

    def cruise(value, where):
        x = _number(value, where)
        if not v_lo <= x <= v_hi:
            _fail(where, f"must lie in the speed band [{band}] = [{v_lo}, {v_hi}] m/s, got {value!r}")
        return x

    # The scenario-wide default cruise speed: the top-level key; [field] cruise_speed is the
    # older place, still read (alone) so that older files stay valid.
    top, legacy = doc.get("cruise_speed"), fparams.cruise_speed
    if top is not None and legacy is not None:
        _fail("cruise_speed", f"given twice, here ({top!r}) and as field.cruise_speed ({legacy!r}); "
              "give the scenario-wide default once, at the top level")
    default_cruise = (cruise(top, "cruise_speed") if top is not None
                      else cruise(legacy, "field.cruise_speed") if legacy is not None else None)
    fparams = replace(fparams, cruise_speed=default_cruise)  # the field's copy, kept in step
    uavs = []
    for k, u in enumerate(uav_list):
        where = f"uavs[{k}]"
        u = _table(u, where)
        _check_keys(u, ["position", "speed", "heading_deg", "destination", "swarm", "cruise_speed"], where)
        pos = _vector(u.get("position"), f"{where}.position", (3,))
        if not envelope.h_min <= pos[2] <= envelope.h_max:
            _fail(f"{where}.position[2]",
                  f"altitude must lie in the envelope [{envelope.h_min}, {envelope.h_max}] m, got {pos[2]}")
        default_speed = v_lo if vehicle == "particle" else 0.5 * (v_lo + v_hi)
        speed = _number(u.get("speed", default_speed), f"{where}.speed", v_lo, v_hi)
        heading = _number(u.get("heading_deg", 0.0), f"{where}.heading_deg", -360.0, 360.0)
        dest = u.get("destination")
        if dest is not None:
            dest = _vector(dest, f"{where}.destination", (3,))
        elif destination is None:
            _fail(f"{where}.destination", "each UAV needs a destination when the scenario has no shared [destination]")
        swarm = _number(u.get("swarm", 0), f"{where}.swarm", 0, 1000, integer=True)
        own_cruise = u.get("cruise_speed")
        own_cruise = None if own_cruise is None else cruise(own_cruise, f"{where}.cruise_speed")
        uavs.append(UAVSpec(position=pos, speed=speed, heading_deg=heading, destination=dest, swarm=swarm,
                            cruise_speed=own_cruise))

    obstacles_raw = doc.get("obstacles", [])
    if not isinstance(obstacles_raw, list):
        _fail("obstacles", f"must be a list of tables ([[obstacles]]), got {obstacles_raw!r}")
    obstacles = tuple(_parse_obstacle(o, f"obstacles[{k}]") for k, o in enumerate(obstacles_raw))
    intruders_raw = doc.get("intruders", [])
    if not isinstance(intruders_raw, list):
        _fail("intruders", f"must be a list of tables ([[intruders]]), got {intruders_raw!r}")
    obstacles += tuple(_parse_intruder(o, f"intruders[{k}]", k) for k, o in enumerate(intruders_raw))
    faults = _parse_faults(doc.get("faults", {}))
    for k, loss in enumerate(faults.losses):
        if loss.uav >= len(uavs):
            _fail(f"faults.losses[{k}].uav", f"must index a UAV (0 .. {len(uavs) - 1}), got {loss.uav}")
    if faults.comm_range is not None and faults.comm_range > fparams.sensing_range:
        _fail("faults.comm_range", f"must not exceed field.sensing_range ({fparams.sensing_range}), "
              f"got {faults.comm_range}")
    scen = Scenario(faults=faults, name=name, description=description, vehicle=vehicle, uavs=tuple(uavs),
                    destination=destination, destination_radius=dest_radius, obstacles=obstacles,
                    airframe=airframe, envelope=envelope, particle=particle, separation=separation,
                    field_params=fparams, simulation=simulation, jitter=jitter, methods=methods,
                    cruise_speed=default_cruise)
    if obstacles:
        pos = np.array([u.position for u in uavs], float)
        dist, _ = obstacle_distances(obstacles, pos)
        bad = np.argwhere(dist <= 0.0)
        if len(bad):
            i, j = bad[0]
            _fail(f"uavs[{i}].position", f"starts inside obstacles[{j}] (signed distance {dist[i, j]:.2f} m); "
                  "initial positions must lie outside every obstacle")
    return scen


def circle_scenario(count: int) -> Scenario:
    """``circle-N``: N UAVs evenly on a circle at one altitude, each flying to its antipode.

    The radius is ``max(150, 6 N)`` m so that neighbours start about 37 m or more apart along the
    circle; they start at 15 m/s and cruise at the default 16 m/s (40 % up the band [10, 25] m/s),
    so every pair meets near the centre: the super-conflict.
    Destinations are per UAV (traffic, not a formation), so the field uses the ``gas`` preset.
    The destination zones (25 m) are larger than the tightest turn at V_min (17.7 m at 10 m/s and
    30 deg of bank), so a UAV that slows on its final approach cannot orbit outside its zone.
    """
    if not 2 <= count <= 100000:
        raise ScenarioError(f"circle-{count}: the number of UAVs must be between 2 and 100000, got {count}")
    radius = max(150.0, 6.0 * count)
    ang = 2.0 * np.pi * np.arange(count) / count
    alt = 100.0
    uavs = tuple(
        UAVSpec(position=(float(radius * np.cos(a)), float(radius * np.sin(a)), alt), speed=15.0,
                heading_deg=float(np.degrees(a + np.pi)),
                destination=(float(-radius * np.cos(a)), float(-radius * np.sin(a)), alt))
        for a in ang)
    t_max = 2.0 * radius / 10.0 + 120.0
    return Scenario(name=f"circle-{count}", uavs=uavs,
                    description=f"{count} UAVs on a circle of radius {radius:.0f} m flying to antipodal points",
                    destination_radius=25.0,
                    field_params=FieldParams(preset="gas", equilibrium_distance=20.0, sensing_range=80.0),
                    simulation=SimulationSettings(dt=0.05, t_max=t_max))


SWARMS_RE = re.compile(r"^swarms-(headon|90)$")
TRAFFIC_RE = re.compile(r"^traffic-(\d+)$")


def traffic_scenario(count: int) -> Scenario:
    """``traffic-N``: random traffic, N UAVs in a square airspace at constant density.

    The square's side is ``100 sqrt(N)`` m (one UAV per hectare), altitudes 80-120 m; each UAV
    flies to a random point of the square at least 40 % of the side away. Positions are drawn
    from a fixed generator (the scenario is the same every time; the run seed jitters it) and
    kept at least 20 m apart. Per-UAV destinations: the ``gas`` preset, as in ``circle-N``.
    """
    if not 2 <= count <= 100000:
        raise ScenarioError(f"traffic-{count}: the number of UAVs must be between 2 and 100000, got {count}")
    rng = np.random.default_rng(20261214 + count)
    side = 100.0 * np.sqrt(count)
    pos = rng.uniform(0.0, side, (count, 2))
    for _ in range(50):  # push apart the few that start closer than 20 m
        pairs = cKDTree(pos).query_pairs(20.0, output_type="ndarray")
        if len(pairs) == 0:
            break
        pos[pairs[:, 1]] = rng.uniform(0.0, side, (len(pairs), 2))
    dest = rng.uniform(0.0, side, (count, 2))
    far = np.linalg.norm(dest - pos, axis=1) < 0.4 * side
    while far.any():
        dest[far] = rng.uniform(0.0, side, (int(far.sum()), 2))
        far = np.linalg.norm(dest - pos, axis=1) < 0.4 * side
    alt = rng.uniform(80.0, 120.0, count)
    heading = np.degrees(np.arctan2(dest[:, 1] - pos[:, 1], dest[:, 0] - pos[:, 0]))
    uavs = tuple(UAVSpec(position=(float(p[0]), float(p[1]), float(h)), speed=15.0, heading_deg=float(hd),
                         destination=(float(d[0]), float(d[1]), float(h)))
                 for p, d, h, hd in zip(pos, dest, alt, heading))
    longest = float(np.max(np.linalg.norm(dest - pos, axis=1)))
    return Scenario(name=f"traffic-{count}", uavs=uavs, destination_radius=25.0,
                    description=f"{count} UAVs of random traffic in a {side:.0f} m square airspace",
                    field_params=FieldParams(preset="gas", equilibrium_distance=20.0, sensing_range=80.0),
                    simulation=SimulationSettings(dt=0.1, t_max=longest / 10.0 + 120.0))


def two_swarms(kind: str) -> Scenario:
    """``swarms-headon`` / ``swarms-90``: two swarms of 8 crossing head-on or at 90 degrees.

    Each swarm starts as a 4 x 2 block at the equilibrium spacing (14 m), 300 m from the common
    crossing point, and flies to a zone 300 m beyond it. The field is ``solid`` within a swarm;
    between swarms the UAVs repel without attraction (:meth:`fieldctl.field.FieldController.reset`).
    """
    spacing = 14.0
    block = np.array([(dx, dy) for dx in (-1.5, -0.5, 0.5, 1.5) for dy in (-0.5, 0.5)]) * spacing
    angles = (0.0, np.pi) if kind == "headon" else (0.0, np.pi / 2)
    uavs = []
    for swarm, ang in enumerate(angles):
        fwd = np.array([np.cos(ang), np.sin(ang)])
        left = np.array([-fwd[1], fwd[0]])
        centre = -300.0 * fwd
        dest = 300.0 * fwd
        for bx, by in block:
            p = centre + bx * fwd + by * left
            uavs.append(UAVSpec(position=(float(p[0]), float(p[1]), 80.0), speed=12.0,
                                heading_deg=float(np.degrees(ang)), destination=(float(dest[0]), float(dest[1]), 80.0),
                                swarm=swarm))
    label = "head-on" if kind == "headon" else "at 90 degrees"
    return Scenario(name=f"swarms-{kind}", uavs=tuple(uavs), destination_radius=30.0,
                    description=f"two swarms of 8 crossing {label}, each to its own destination zone",
                    field_params=FieldParams(preset="solid", equilibrium_distance=spacing, cruise_speed=12.0),
                    simulation=SimulationSettings(dt=0.1, t_max=150.0), cruise_speed=12.0)


VARIANTS = {
    "loseK": "K UAVs lost at 25, 30, 35 ... % of the nominal flight time (e.g. lose3)",
    "dropP": "P % of neighbour messages dropped (e.g. drop30)", "latencyS": "messages S s old (e.g. latency0.5)",
    "noiseS": "position noise of S m std (e.g. noise0.5)", "manned": "a manned aircraft crossing the swarm's path",
    "weather": "a bad-weather cell drifting across the path", "restricted": "a restricted area (prism) on the path",
}
_VARIANT_RE = re.compile(r"^(lose(?P<lose>\d+)|drop(?P<drop>\d+(\.\d+)?)|latency(?P<lat>\d+(\.\d+)?)|"
                         r"noise(?P<noise>\d+(\.\d+)?)|(?P<word>manned|weather|restricted))$")


def _path_geometry(sc: Scenario):
    """Start centroid, destination centroid, unit direction, and the time the swarm takes between them."""
    start = np.mean([u.position for u in sc.uavs], axis=0)
    dest = sc.destinations()[0].mean(axis=0)
    if np.linalg.norm((dest - start)[:2]) < 1.0:  # circle-N: everyone crosses the centre
        radius = np.mean([np.linalg.norm(np.subtract(u.position, start)) for u in sc.uavs])
        dest = start + np.array([1.0, 0.0, 0.0]) * radius
        start = start - (dest - start)
    direction = (dest - start)[:2] / np.linalg.norm((dest - start)[:2])
    speed = float(np.mean(sc.cruise_speeds()))  # the swarm's mean cruise speed
    return start, dest, direction, speed


def apply_variant(sc: Scenario, token: str) -> Scenario:
    """A fault or hazard variant of a scenario (the ``+VARIANT`` suffixes of a scenario name).

    Variants (the faults and hazards the paper leaves as future work): ``loseK`` removes UAVs
    0 .. K-1 at 25 %, 30 %, 35 % ... of the
    nominal flight time (path length over cruise speed: for ``circle-N`` before the swarm meets
    in the centre, for the paper scenarios after the aggregation phase);
    ``dropP`` drops P % of neighbour messages; ``latencyS`` makes every message S s old;
    ``noiseS`` adds position noise of S m (std) to each UAV's own estimate; ``manned`` puts a
    non-cooperative manned aircraft (40 m/s, protection zone 50 m x +/-15 m) on a level track
    that crosses the swarm's path at right angles halfway along it, timed to arrive with the
    swarm; ``weather`` a bad-weather cell (radius 40 m) drifting across the path at 3 m/s;
    ``restricted`` a square restricted area (60 m) beside the straight path, offset so that the
    straight line clips it.
    """
    m = _VARIANT_RE.match(token)
    if not m:
        raise ScenarioError(f"scenario variant {token!r}: unknown; allowed: {', '.join(VARIANTS)}")
    f = sc.faults
    if m.group("lose") is not None:
        k = int(m.group("lose"))
        if not 1 <= k < sc.count:
            raise ScenarioError(f"scenario variant {token!r}: can lose 1 .. {sc.count - 1} UAVs, got {k}")
        start, dest, _, speed = _path_geometry(sc)
        t_nominal = float(np.linalg.norm((dest - start)[:2]) / speed)
        times = [round(t_nominal * (0.25 + 0.05 * i), 1) for i in range(k)]
        f = replace(f, losses=f.losses + tuple(UAVLoss(uav=i, time=t) for i, t in enumerate(times)))
        return replace(sc, faults=f)
    if m.group("drop") is not None:
        p = float(m.group("drop")) / 100.0
        if p > 1.0:
            raise ScenarioError(f"scenario variant {token!r}: drop percentage must be 0 .. 100")
        return replace(sc, faults=replace(f, drop_probability=p))
    if m.group("lat") is not None:
        return replace(sc, faults=replace(f, latency_s=float(m.group("lat"))))
    if m.group("noise") is not None:
        return replace(sc, faults=replace(f, position_noise_std=float(m.group("noise"))))
    start, dest, direction, speed = _path_geometry(sc)
    mid = 0.5 * (start + dest)
    normal = np.array([-direction[1], direction[0]])
    word = m.group("word")
    if word == "manned":
        t_cross = np.linalg.norm((mid - start)[:2]) / speed
        vel = 40.0 * normal
        p0 = mid[:2] - vel * t_cross
        ob = Cylinder(center=tuple(p0.tolist()), radius=50.0, base=max(mid[2] - 15.0, 0.0), height=mid[2] + 15.0,
                      velocity=tuple(vel.tolist()), label="manned-0")
    elif word == "weather":
        t_cross = np.linalg.norm((mid - start)[:2]) / speed
        vel = 3.0 * normal
        ob = Cylinder(center=tuple((mid[:2] - vel * t_cross).tolist()), radius=40.0, height=1.0e4,
                      velocity=tuple(vel.tolist()), label="weather")
    else:
        c = mid[:2] + 25.0 * normal
        corners = [c + 30.0 * (a * direction + b * normal) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        ob = Prism(vertices=tuple(tuple(float(x) for x in q) for q in corners), height=1.0e4, label="restricted")
    return replace(sc, obstacles=sc.obstacles + (ob,))


def builtin_names() -> list[str]:
    return list(BUILTIN_FILES) + ["swarms-headon", "swarms-90", "circle-N (N = 2 ... 100000, e.g. circle-16)",
                                  "traffic-N (N = 2 ... 100000, e.g. traffic-2000)"]


def _builtin_text(name: str) -> str:
    return resources.files("fieldctl").joinpath("scenarios").joinpath(f"{name}.toml").read_text(encoding="utf-8")


def load_scenario(spec: str) -> Scenario:
    """A scenario from a built-in name or a TOML file path, with optional ``+VARIANT`` suffixes.

    ``paper-exp1+drop30+latency0.5`` is ``paper-exp1`` with 30 % of messages dropped and 0.5 s of
    latency (see :func:`apply_variant`; the schema: docs/scenarios.md).

    Parameters
    ----------
    spec : str
        A built-in name (:func:`builtin_names`, or a generator such as ``circle-16``) or the path
        of a TOML file, each optionally followed by ``+VARIANT`` suffixes.

    Returns
    -------
    Scenario
        Validated, every default filled in.

    Raises
    ------
    ScenarioError
        An unknown name or suffix, or a file that breaks the schema (the message names the key).

    Examples
    --------
    >>> sc = load_scenario("paper-exp1+drop30")
    >>> sc.count, sc.faults.drop_probability
    (8, 0.3)
    """
    if "+" in spec and not Path(spec).exists():
        base, *tokens = spec.split("+")
        sc = load_scenario(base)
        for token in tokens:
            sc = apply_variant(sc, token)
        return replace(sc, name=spec)
    m = SWARMS_RE.match(spec)
    if m:
        return two_swarms(m.group(1))
    m = TRAFFIC_RE.match(spec)
    if m:
        return traffic_scenario(int(m.group(1)))
    m = CIRCLE_RE.match(spec)
    if m:
        return circle_scenario(int(m.group(1)))
    if spec in BUILTIN_FILES:
        return scenario_from_dict(tomllib.loads(_builtin_text(spec)), spec)
    path = Path(spec)
    if not path.exists():
        raise ScenarioError(f"scenario {spec!r}: not a built-in name and no such file; built-in names: "
                            f"{', '.join(builtin_names())}")
    if path.is_dir():
        raise ScenarioError(f"scenario {spec!r}: is a directory, expected a .toml file")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{spec}: not valid TOML: {exc}") from None
    except (UnicodeDecodeError, OSError) as exc:
        raise ScenarioError(f"{spec}: cannot be read as UTF-8 text: {exc}") from None
    return scenario_from_dict(doc, spec)
