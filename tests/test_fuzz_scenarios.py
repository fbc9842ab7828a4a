"""Fuzz: malformed scenario files always end in one clear message, exit 2, nothing written.

Hypothesis builds at least 1,000 broken scenario files from a valid one (unknown keys, wrong
types, out-of-range, NaN and infinite numbers, missing tables, broken TOML, binary junk) and
runs ``fieldctl run FILE --out DIR`` in-process for each.
"""

import math
import sys

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser from PyPI
    import tomli as tomllib

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from fieldctl.cli import main
from fieldctl.scenario import ScenarioError, scenario_from_dict

VALID = '''name = "fuzz"
[simulation]
dt = 0.1
t_max = 30.0
[separation]
protection_radius = 3.0
protection_height = 3.0
[envelope]
v_min = 10.0
v_max = 25.0
bank_max_deg = 30.0
[field]
preset = "liquid"
side_rule = "left"
[destination]
center = [400.0, 0.0, 50.0]
radius = 30.0
[[obstacles]]
type = "cylinder"
center = [200.0, 0.0]
radius = 6.0
height = 80.0
[[uavs]]
position = [0.0, 0.0, 50.0]
speed = 12.0
heading_deg = 0.0
[[uavs]]
position = [0.0, 20.0, 50.0]
speed = 12.0
'''
BASE = tomllib.loads(VALID)

NUMERIC = [("simulation", "dt"), ("simulation", "t_max"), ("separation", "protection_radius"),
           ("separation", "protection_height"), ("envelope", "v_min"), ("envelope", "v_max"),
           ("envelope", "bank_max_deg"), ("destination", "radius"), ("obstacles", 0, "radius"),
           ("obstacles", 0, "height"), ("uavs", 0, "speed"), ("uavs", 1, "speed"), ("uavs", 0, "heading_deg")]
TABLES = [(), ("simulation",), ("separation",), ("envelope",), ("field",), ("destination",), ("obstacles", 0),
          ("uavs", 0)]
BAD_VALUES = st.one_of(st.text(max_size=5), st.booleans(), st.lists(st.integers(), max_size=3),
                       st.just({"a": 1}), st.sampled_from([math.nan, math.inf, -math.inf, -1.0, -1e9, 1e12, 0.0]))


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def dump(doc) -> str:
    lines = []
    for k, v in doc.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and not (v and isinstance(v[0], dict))):
            lines.append(f"{k} = {toml_value(v)}")
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {toml_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines.append(f"[[{k}]]")
                lines += [f"{kk} = {toml_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def copy(doc):
    return tomllib.loads(dump(doc))


def dig(doc, path):
    for p in path:
        doc = doc[p]
    return doc


@st.composite
def malformed(draw):
    kind = draw(st.sampled_from(["bad-value", "unknown-key", "drop-table", "break-toml", "junk", "swap-band"]))
    doc = copy(BASE)
    if kind == "bad-value":
        path = draw(st.sampled_from(NUMERIC))
        dig(doc, path[:-1])[path[-1]] = draw(BAD_VALUES)
        return dump(doc).encode()
    if kind == "unknown-key":
        path = draw(st.sampled_from(TABLES))
        key = draw(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8))
        dig(doc, path)[f"x_{key}"] = draw(st.integers())
        return dump(doc).encode()
    if kind == "drop-table":
        key = draw(st.sampled_from(["uavs", "destination"]))
        del doc[key]
        return dump(doc).encode()
    if kind == "swap-band":
        doc["envelope"]["v_min"], doc["envelope"]["v_max"] = 25.0, draw(st.floats(0.1, 25.0))
        return dump(doc).encode()
    if kind == "break-toml":
        text = VALID
        cut = draw(st.integers(1, len(text) - 1))
        insert = draw(st.sampled_from(["[", "= =", '"', "[[uavs", "\x00", "key", "]]"]))
        return (text[:cut] + insert + text[cut:]).encode("utf-8", "surrogatepass")
    return draw(st.binary(min_size=1, max_size=200))


def is_invalid(data: bytes) -> bool:
    try:
        scenario_from_dict(tomllib.loads(data.decode("utf-8")))
    except (ScenarioError, tomllib.TOMLDecodeError, UnicodeDecodeError, ValueError):
        return True
    return False


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                     HealthCheck.filter_too_much])
@given(data=malformed())
def test_malformed_scenarios_exit_2_with_one_message(tmp_path_factory, capsys, data):
    assume(is_invalid(data))
    d = tmp_path_factory.mktemp("fz")
    path = d / "scenario.toml"
    path.write_bytes(data)
    out = d / "out"
    code = main(["run", str(path), "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 2
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("fieldctl: error: "), captured.err
    assert "Traceback" not in captured.err
    assert str(path) in lines[0]  # the message says which file
    assert not out.exists()


def test_the_base_document_is_valid():
    sc = scenario_from_dict(BASE)
    assert sc.count == 2 and not is_invalid(VALID.encode())
