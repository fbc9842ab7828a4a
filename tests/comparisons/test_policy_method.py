"""The ``policy`` method: its table, its errors, and a sweep through ``fieldctl compare``."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from comparisons.methods import build_method, method_names
from comparisons.methods.policy import PolicyController, PolicyError, PolicyOptions, check_actions, load_policy
from comparisons.rl.observation import ObservationLayout
from fieldctl.cli import main
from fieldctl.scenario import ScenarioError, load_scenario
from fieldctl.simulator import simulate

ROOT = Path(__file__).resolve().parents[2]
GOOD = "examples.policies:towards_goal"


# the ``fieldctl`` console script: the current directory is not on its import path
SCRIPT = "import sys; sys.path.remove(''); from fieldctl.cli import main; sys.exit(main())"


@pytest.fixture
def at_root(monkeypatch):
    """Run from the repository root, where ``examples.policies`` is."""
    monkeypatch.chdir(ROOT)


def wrong_shape(obs):
    return np.zeros((len(obs), 2))


def fine_then_nan(obs):
    return np.full((len(obs), 3), np.nan if obs[:, 11].any() else 0.0)


def policy_scenario(**table):
    return load_scenario("circle-4").with_overrides(methods={"policy": table})


def test_policy_is_registered():
    assert "policy" in method_names()


def test_fieldctl_methods_lists_policy(capsys):
    assert main(["methods"]) == 0
    assert any(line.startswith("policy ") for line in capsys.readouterr().out.splitlines())


@pytest.mark.slow  # (a subprocess and a pool of two spawned workers: some 10-20 s on two shared cores)
def test_compare_writes_a_table_with_a_policy_row(tmp_path):
    out = tmp_path / "sweep"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, "compare", "--scenarios", "circle-4", "--methods",
                           "field+cbf,policy", "--set", f"methods.policy.callable={GOOD}", "--set",
                           "simulation.t_max=30", "--seeds", "1", "--out", str(out), "--workers", "2", "--no-progress"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert {r["method"] for r in rows} == {"field+cbf", "policy"}
    policy = next(r for r in rows if r["method"] == "policy")
    assert policy["error"] == "" and float(policy["arrived_fraction"]) == 1.0
    assert "| policy |" in (out / "table.md").read_text()


def test_the_callable_is_found_from_the_current_directory(monkeypatch, tmp_path):
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", ".", str(ROOT))])
    monkeypatch.delitem(sys.modules, "examples.policies", raising=False)
    monkeypatch.delitem(sys.modules, "examples", raising=False)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError, match="cannot import module 'examples.policies'"):
        load_policy(GOOD)
    monkeypatch.chdir(ROOT)
    assert load_policy(GOOD).__name__ == "towards_goal"
    assert str(ROOT) not in sys.path  # only for the import


@pytest.mark.parametrize("value, says", [
    ("nosuch_module_xyz:f", "cannot import module 'nosuch_module_xyz'"),
    ("examples.policies:nothing", "has no 'nothing'"),
    ("examples.policies:CRUISE_SPEED", "is a float, not callable"),
    ("test_policy_method:wrong_shape", "returned shape (4, 2) for 4 observations; must return (4, 3)"),
    ("no_colon", 'must be "package.module:function"'),
])
def test_a_bad_callable_exits_2_with_one_line(at_root, tmp_path, capsys, value, says):
    code = main(["compare", "--scenarios", "circle-4", "--methods", "policy",
                 "--set", f"methods.policy.callable={value}", "--seeds", "1", "--out", str(tmp_path / "out"),
                 "--workers", "1", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("fieldctl: error: circle-4: methods.policy.callable: ") and says in err[0]
    assert not (tmp_path / "out" / "results.csv").exists()


def test_the_table_is_validated():
    with pytest.raises(ScenarioError, match=r"methods\.policy\.callable: required"):
        PolicyOptions.from_scenario(policy_scenario())
    with pytest.raises(ScenarioError, match=r"methods\.policy\.shild: unknown key; allowed keys: callable, sh"):
        PolicyOptions.from_scenario(policy_scenario(callable=GOOD, shild=True))
    with pytest.raises(ScenarioError, match=r"methods\.policy\.shield: must be true or false"):
        PolicyOptions.from_scenario(policy_scenario(callable=GOOD, shield="yes"))
    with pytest.raises(ScenarioError, match=r"methods\.policy\.k_neighbours: must be a whole number"):
        PolicyOptions.from_scenario(policy_scenario(callable=GOOD, k_neighbours=2.5))


def test_shield_option_builds_the_cbf_filter(at_root):
    _, flt = build_method("policy", policy_scenario(callable=GOOD, shield=True))
    assert type(flt).__name__.endswith("CBFSafetyFilter")
    assert build_method("policy", policy_scenario(callable=GOOD))[1] is None


def test_wrong_actions_during_a_run_are_a_policy_error():
    with pytest.raises(PolicyError, match=r"returned shape \(3,\) for 4 observations"):
        check_actions(np.zeros(3), 4, "x:y")
    sc = load_scenario("circle-4")
    controller = PolicyController(fine_then_nan, ObservationLayout(), "test_policy_method:fine_then_nan")
    with pytest.raises(PolicyError, match="returned a non-finite action for UAV 0"):
        simulate(sc, controller, seed=0)


def test_the_policys_own_code_is_part_of_the_runs_fingerprint(tmp_path, monkeypatch):
    from comparisons.runner import fingerprint, module_hash

    mod = tmp_path / "fp_policy.py"
    mod.write_text("import numpy as np\n\n\ndef act(obs):\n    return np.zeros((len(obs), 3))\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    sc = policy_scenario(callable="fp_policy:act")
    before, parts = fingerprint(sc, "policy")
    assert parts["sources"]["fp_policy"] == module_hash("fp_policy", str(mod))
    mod.write_text("import numpy as np\n\n\ndef act(obs):\n    return np.ones((len(obs), 3))  # retrained\n")
    module_hash.cache_clear()  # (a process reads a source once; the next sweep is a new process)
    after, _ = fingerprint(sc, "policy")
    assert after != before and fingerprint(policy_scenario(callable=GOOD), "policy")[0] != after
