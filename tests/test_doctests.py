"""The ``>>>`` examples of the public entry points run, and show what they say."""

import doctest
import importlib

import pytest

MODULES = ("fieldctl.scenario", "fieldctl.simulator", "comparisons.runner", "safety_filter.filter",
           "comparisons.tables", "fieldctl.scenario.options", "fieldctl.runs", "fieldctl.lazy",
           "comparisons.rl.observation", "comparisons.rl.env", "comparisons.rl.reward", "comparisons.rl.single",
           "comparisons.metrics.track", "safety_filter.solvers")


@pytest.mark.parametrize("name", MODULES)
def test_examples_of_the_entry_points(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0
