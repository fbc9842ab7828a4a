"""A scenario from its name or file (:func:`load_scenario`), its ``+VARIANT`` suffixes and ``--set``.

The built-in names (:func:`builtin_names`: the files in ``fieldctl/scenarios/`` and the
generators of :mod:`fieldctl.scenario.generators`), the fault and hazard variants
(:func:`apply_variant`) and the command line's ``KEY=VALUE`` overrides (:func:`override_tables`).
"""

from __future__ import annotations

import re
import sys
from dataclasses import replace
from importlib import resources
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser from PyPI (a dependency there, see pyproject.toml)
    import tomli as tomllib

import numpy as np

from ..obstacles import Cylinder, Prism
from .generators import CIRCLE_RE, SWARMS_RE, TRAFFIC_RE, circle_scenario, traffic_scenario, two_swarms
from .model import Scenario, _merge_tables, scenario_from_dict
from .parts import ScenarioError, UAVLoss

BUILTIN_FILES = ("paper-exp1", "paper-exp2", "paper-exp3")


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


def as_scenario(scenario) -> Scenario:
    """``scenario`` itself when it is a :class:`Scenario`, else :func:`load_scenario` of it (a
    built-in name with suffixes, or a TOML path): what every entry point that takes either calls."""
    return scenario if isinstance(scenario, Scenario) else load_scenario(str(scenario))
