"""Every exception the project raises on purpose has one base, split into user errors and run failures."""

import pytest

from comparisons.encounters import EncounterError
from comparisons.methods import UnknownMethodError, get_method
from comparisons.runner import RunTimeout
from comparisons.tables import UnknownColumnError, resolve_columns
from fieldctl.cli import UsageError, main
from fieldctl.errors import FieldctlError, RunFailure, UserError
from fieldctl.scenario import ScenarioError, load_scenario
from fieldctl.simulator import SimulationError
from safety_filter import FilterInputError


@pytest.mark.parametrize("cls", [ScenarioError, UnknownMethodError, UsageError, UnknownColumnError, EncounterError,
                                 FilterInputError])
def test_user_errors_share_the_base_and_stay_value_errors(cls):
    assert issubclass(cls, UserError) and issubclass(cls, FieldctlError) and issubclass(cls, ValueError)


@pytest.mark.parametrize("cls", [SimulationError, RunTimeout])
def test_run_failures_share_the_base_and_stay_runtime_errors(cls):
    assert issubclass(cls, RunFailure) and issubclass(cls, FieldctlError) and issubclass(cls, RuntimeError)
    assert not issubclass(cls, UserError)


def test_one_except_clause_catches_every_user_error():
    for bad in (lambda: load_scenario("no-such-scenario"), lambda: get_method("fiedl"),
                lambda: resolve_columns("min_sep")):
        with pytest.raises(UserError):
            bad()


def test_the_command_line_turns_any_user_error_into_exit_2(capsys, tmp_path):
    assert main(["table", str(tmp_path / "no-such-results.csv")]) == 2
    assert main(["run", "no-such-scenario", "--method", "field", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("fieldctl: error:") == 2 and "Traceback" not in err
    assert not (tmp_path / "x").exists()  # nothing half-written
