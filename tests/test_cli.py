"""The command line end to end: files written, and user errors give exit 2, one line, no traceback."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from fieldctl.cli import main
from fieldctl.output import TRAJECTORY_COLUMNS, read_trajectory_csv


def cli(*args, cwd=None):
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "fieldctl.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=300)


def test_run_writes_the_contract_files(tmp_path):
    out = tmp_path / "run"
    r = cli("run", "paper-exp1", "--method", "field", "--out", str(out), "--seed", "1")
    assert r.returncode == 0, r.stderr
    assert "arrived 1.00" in r.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("min_separation_m", "los_pairs", "los_time_s", "arrived_fraction", "time_to_destination_s",
                "min_obstacle_clearance_m", "envelope_violations", "path_efficiency", "wall_time_s"):
        assert key in metrics
    assert metrics["los_pairs"] == 0 and metrics["arrived_fraction"] == 1.0
    scen = json.loads((out / "scenario.json").read_text())
    assert scen["protection_radius"] == 3.0 and scen["seed"] == 1 and scen["field"]["preset"] == "liquid"
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == TRAJECTORY_COLUMNS
    col = read_trajectory_csv(out / "trajectory.csv")
    assert set(np.unique(col["uav"]).astype(int)) == set(range(8))
    assert col["t"].max() == pytest.approx(metrics["time_to_destination_s"])


def test_scenarios_and_methods_listings(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert "paper-exp1" in out and "circle-N" in out
    assert main(["methods"]) == 0
    assert "field" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["run", "nowhere-7", "--out", "{out}"], "not a built-in name and no such file"),
    (["run", "paper-exp1", "--method", "magic", "--out", "{out}"], "unknown method 'magic'; allowed: none, field"),
    (["run", "paper-exp1", "--seed", "-3", "--out", "{out}"], "--seed: must be between 0"),
    (["run", "paper-exp1", "--seed", "abc", "--out", "{out}"], "--seed: expected a whole number"),
    (["run", "{bad}", "--out", "{out}"], "envelope.v_min: must be below envelope.v_max"),
    (["compare", "--scenarios", "paper-exp1,,circle-4", "--methods", "none", "--out", "{out}"], "empty items"),
    (["compare", "--scenarios", "paper-exp1", "--methods", "none", "--seeds", "0", "--out", "{out}"], "--seeds"),
    (["scaling", "--methods", "none", "--sizes", "2,1", "--out", "{out}"], "--sizes: must be between 2"),
])
def test_user_errors_exit_2_without_traceback_and_write_nothing(tmp_path, args, message):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "b"\n[envelope]\nv_min = 30.0\nv_max = 20.0\n[destination]\ncenter = [1.0, 0.0, 50.0]\n'
                   '[[uavs]]\nposition = [0.0, 0.0, 50.0]\n')
    out = tmp_path / "out"
    r = cli(*[a.format(out=out, bad=bad) for a in args])
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("fieldctl: error:") and message in lines[0], r.stderr
    assert not out.exists()


def test_argparse_errors_exit_2():
    r = cli("run")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_out_must_be_a_directory(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    r = cli("run", "paper-exp1", "--out", str(f))
    assert r.returncode == 2 and "exists and is not a directory" in r.stderr
