"""Method tables: ``[methods.<name>]`` must name a registered method (checked where the registry is)."""

import dataclasses

import pytest

from comparisons.methods import build_method, check_method_tables, method_names
from comparisons.runner import run_one, run_sweep
from fieldctl.scenario import ScenarioError, load_scenario

MESSAGE = r"scenario 'circle-4': methods\.fiedl: unknown method table; registered methods: none, field, field\+cbf"


def misspelled():
    return dataclasses.replace(load_scenario("circle-4"), methods={"field": {}, "fiedl": {"gain": 2.0}})


def test_every_registered_method_may_have_a_table():
    check_method_tables(dataclasses.replace(load_scenario("circle-4"), methods={m: {} for m in method_names()}))


def test_a_misspelled_table_is_refused_on_build_run_and_sweep(tmp_path):
    sc = misspelled()
    with pytest.raises(ScenarioError, match=MESSAGE):
        check_method_tables(sc)
    with pytest.raises(ScenarioError, match=MESSAGE):
        build_method("none", sc)
    with pytest.raises(ScenarioError, match=MESSAGE):  # bad input, not a failed run (an error row)
        run_one(sc, "none", 0)
    with pytest.raises(ScenarioError, match=MESSAGE):
        run_sweep([sc], ["none"], 1, tmp_path / "sweep", workers=1, progress=False)
    assert not (tmp_path / "sweep").exists()
