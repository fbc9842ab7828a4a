"""The :class:`Scenario`, its scenario-file document and overrides, and the document's validation.

:class:`Scenario` and :func:`scenario_from_dict` live together: the document form of a scenario
(:meth:`Scenario.to_document`) and its overrides (:meth:`Scenario.with_overrides`) go back
through the parser, which builds a :class:`Scenario`.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields, is_dataclass, replace
from dataclasses import field as dc_field

import numpy as np

from ..field import FieldParams
from ..guidance import band_cruise_speed
from ..obstacles import obstacle_distances
from ..vehicle import Airframe, Envelope, ParticleLimits
from .options import check_number
from .parts import Destination, Faults, Jitter, ScenarioError, Separation, SimulationSettings, UAVSpec
from .schema import KEYS
from .validation import (AIRFRAME_BOUNDS, ENVELOPE_BOUNDS, JITTER_BOUNDS, OBSTACLE_KEYS, PARTICLE_BOUNDS,
                         SEPARATION_BOUNDS, _check_keys, _dataclass_table, _fail, _key, _parse_faults,
                         _parse_field, _parse_intruder, _parse_obstacle, _table, _vector)

VEHICLES = KEYS["vehicle"].choices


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
    simulation = SimulationSettings(**{k: _key(sim_table, f"simulation.{k}", f"simulation.{k}")
                                        for k in ("dt", "t_max", "log_every")})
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
                                  radius=_key(dt_, "destination.radius", "destination.radius"))
    dest_radius = _key(doc, "destination_radius", "destination_radius")

    uav_list = doc.get("uavs")
    if not isinstance(uav_list, list) or not uav_list:
        _fail("uavs", f"must be a non-empty list of tables ([[uavs]]), got {uav_list!r}")
    if len(uav_list) > 100000:
        _fail("uavs", f"at most 100000 UAVs, got {len(uav_list)}")
    v_lo, v_hi = ((envelope.v_min, envelope.v_max) if vehicle == "fixed-wing" else (0.0, particle.speed_max))
    band = "envelope.v_min, envelope.v_max" if vehicle == "fixed-wing" else "0, particle.speed_max"

    def cruise(value, where):
        x = check_number(value, where)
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
        speed = check_number(u.get("speed", default_speed), f"{where}.speed", v_lo, v_hi)
        heading = _key(u, "uavs[].heading_deg", f"{where}.heading_deg")
        dest = u.get("destination")
        if dest is not None:
            dest = _vector(dest, f"{where}.destination", (3,))
        elif destination is None:
            _fail(f"{where}.destination", "each UAV needs a destination when the scenario has no shared [destination]")
        swarm = _key(u, "uavs[].swarm", f"{where}.swarm")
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
