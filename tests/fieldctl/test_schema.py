"""The scenario schema as data (fieldctl.scenario.schema): the loader enforces every bound it lists,
takes every default it lists, and docs/schema.md is its output."""

import copy
import math
import re
from pathlib import Path

import pytest

from fieldctl.cli import main
from fieldctl.scenario import ScenarioError, scenario_from_dict
from fieldctl.scenario.schema import KEYS, REQUIRED

ROOT = Path(__file__).resolve().parents[2]
BASE = {"name": "probe", "destination": {"center": [800.0, 0.0, 100.0]},
        "uavs": [{"position": [0.0, 0.0, 100.0]}, {"position": [0.0, 40.0, 100.0]}]}
ENTRIES = {"uavs[]": None, "obstacles[]": {"type": "cylinder", "center": [400.0, 300.0], "radius": 10.0},
           "intruders[]": {"position": [400.0, -300.0, 100.0], "velocity": [5.0, 0.0]},
           "faults.losses[]": {"uav": 0, "time": 1.0}}


def document_with(path: str, value) -> tuple[dict, str]:
    """BASE with ``value`` at schema ``path``, and the name the loader gives that place."""
    doc = copy.deepcopy(BASE)
    table, name = path.rsplit(".", 1) if "." in path else ("", path)
    if table.endswith("[]"):
        head = table[:-2]
        node = doc
        for part in head.split(".")[:-1]:
            node = node.setdefault(part, {})
        leaf = head.split(".")[-1]
        if ENTRIES[table] is not None:
            node[leaf] = [dict(ENTRIES[table])]
        node[leaf][0][name] = value
        return doc, f"{head}[0].{name}"
    node = doc
    for part in table.split(".") if table else []:
        node = node.setdefault(part, {})
    node[name] = value
    return doc, path


NUMBERS = [k for k in KEYS.values() if k.type in ("number", "whole number") and (k.lo is not None or k.hi is not None)]


@pytest.mark.parametrize("key", NUMBERS, ids=lambda k: k.path)
def test_the_loader_refuses_what_the_schema_refuses(key):
    outside = []
    if key.lo is not None:
        outside.append(key.lo if key.lo_open else key.lo - 1)
    if key.hi is not None:
        outside.append(key.hi + 1)
    for value in outside:
        doc, where = document_with(key.path, value)
        with pytest.raises(ScenarioError, match=re.escape(f"probe: {where}: must be")):
            scenario_from_dict(doc, "probe")
    if key.integer and key.lo is not None:
        doc, where = document_with(key.path, key.lo + 0.5)
        with pytest.raises(ScenarioError, match="whole number"):
            scenario_from_dict(doc, "probe")


@pytest.mark.parametrize("key", [k for k in NUMBERS if isinstance(k.default, (int, float))], ids=lambda k: k.path)
def test_the_default_is_accepted_when_given(key):
    doc, _ = document_with(key.path, key.default)
    scenario_from_dict(doc, "probe")


TABLE_ATTRIBUTES = {"envelope": "envelope", "airframe": "airframe", "particle": "particle", "separation": "separation",
                    "simulation": "simulation", "jitter": "jitter", "field": "field_params", "faults": "faults"}


@pytest.mark.parametrize("key", [k for k in KEYS.values() if k.path.split(".")[0] in TABLE_ATTRIBUTES
                                 and k.path.count(".") == 1 and k.default is not REQUIRED], ids=lambda k: k.path)
def test_the_loader_takes_the_schemas_default(key):
    table, name = key.path.split(".")
    held = getattr(getattr(scenario_from_dict(copy.deepcopy(BASE), "probe"), TABLE_ATTRIBUTES[table]), name)
    if name == "cruise_speed":  # the field's copy of the scenario-wide default (unset here)
        assert held is None and key.default is None
    elif isinstance(key.default, float) and key.default is not None:
        assert math.isclose(held, key.default)
    else:
        assert held == key.default


def test_every_top_level_key_is_in_the_schema():
    from fieldctl.scenario import TOP_KEYS

    heads = {k.path.split(".")[0].split("[")[0] for k in KEYS.values()}
    assert set(TOP_KEYS) == heads


def test_docs_schema_is_the_output_of_fieldctl_schema(capsys):
    assert main(["schema"]) == 0
    out = capsys.readouterr().out
    assert "| `bank_max_deg` | number | deg | `30` | (0, 80] |" in out and "### [methods.mvp]" in out
    assert (ROOT / "docs" / "schema.md").read_text(encoding="utf-8") == out, \
        "docs/schema.md is stale: regenerate it with `fieldctl schema > docs/schema.md`"
