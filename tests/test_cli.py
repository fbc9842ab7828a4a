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
    r = cli("run", "paper-exp1", "--method", "field", "--out", str(out), "--seed", "1", "--format", "csv")
    assert r.returncode == 0, r.stderr
    assert "arrived 1.00" in r.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("min_separation_m", "los_pairs", "los_time_s", "arrived_fraction", "time_to_destination_s",
                "min_obstacle_clearance_m", "envelope_violations", "path_efficiency", "wall_time_s"):
        assert key in metrics
    assert metrics["los_pairs"] == 0 and metrics["arrived_fraction"] == 1.0
    scen = json.loads((out / "scenario.json").read_text())
    assert scen["protection_radius"] == 3.0 and scen["seed"] == 1 and scen["field"]["preset"] == "liquid"
    assert scen["cruise_speed"] == 12.0 and [u["cruise_speed"] for u in scen["uavs"]] == [12.0] * 8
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
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("fieldctl: error:") and message in lines[0], r.stderr
    assert not out.exists()


def test_argparse_errors_exit_2():
    r = cli("run")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_run_format_choices(tmp_path):
    r = cli("run", "circle-4", "--format", "xml", "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--format: invalid choice: 'xml'" in r.stderr
    assert not (tmp_path / "out").exists()


def test_out_must_be_a_directory(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    r = cli("run", "paper-exp1", "--out", str(f))
    assert r.returncode == 2 and "exists and is not a directory" in r.stderr


BUILDING = """
name = "through-a-building"
description = "one UAV flying straight through a tall cylinder"
destination_radius = 15.0

[simulation]
dt = 0.05
t_max = 20.0

[[obstacles]]
type = "cylinder"
center = [100.0, 0.0]
radius = 10.0
height = 100.0

[[uavs]]
position = [0.0, 0.0, 50.0]
heading_deg = 0.0
speed = 15.0
destination = [200.0, 0.0, 50.0]
"""


def test_run_into_a_building_fails_the_verdict_and_still_exits_0(tmp_path, capsys):
    scen = tmp_path / "building.toml"
    scen.write_text(BUILDING)
    # none flies straight through the cylinder: a valid measurement of a failed run
    assert main(["run", str(scen), "--method", "none", "--out", str(tmp_path / "run")]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    depth = -metrics["min_obstacle_clearance_m"]
    assert depth > 5.0
    assert line.startswith(f"through-a-building / none / seed 0: failed (obstacle entered {depth:.2f} m deep); ")
    assert f"obstacle clearance {-depth:.2f} m" in line
    assert "min separation n/a," in line and "n/a m" not in line  # one UAV: no separation, and no unit


def test_summary_line_gives_the_verdict_for_each_criterion():
    from fieldctl.cli import summary_line

    nan = float("nan")
    ok = {"error": None, "arrived_fraction": 1.0, "time_to_destination_s": 49.2, "min_separation_m": 3.4,
          "los_pairs": 0, "envelope_violations": 0, "min_obstacle_clearance_m": 12.0,
          "min_manned_clearance_m": nan, "filter_barrier_relaxed": 0, "wall_time_s": 3.21}
    assert summary_line("s", "m", 0, ok) == (
        "s / m / seed 0: success; arrived 1.00, time to destination 49.2 s, min separation 3.40 m, LoS pairs 0, "
        "envelope violations 0, obstacle clearance 12.00 m, manned clearance n/a, barriers relaxed 0, wall 3.21 s")
    cases = [
        ({"los_pairs": 6}, "failed (LoS pairs 6)"),
        ({"arrived_fraction": 0.875}, "failed (arrived 0.88)"),
        ({"envelope_violations": 3}, "failed (envelope violations 3)"),
        ({"min_obstacle_clearance_m": -14.6}, "failed (obstacle entered 14.60 m deep)"),
        ({"min_obstacle_clearance_m": -2.0, "min_manned_clearance_m": -2.0},
         "failed (obstacle entered 2.00 m deep; manned zone entered 2.00 m deep)"),
        ({"filter_barrier_relaxed": 4}, "failed (barriers relaxed at 4 UAV-steps)"),
        ({"los_pairs": 2, "envelope_violations": 1}, "failed (LoS pairs 2; envelope violations 1)"),
        ({"error": "simulation: boom", "los_pairs": nan, "arrived_fraction": nan}, "failed (run error)"),
    ]
    for changes, expected in cases:
        assert summary_line("s", "m", 0, ok | changes).startswith(f"s / m / seed 0: {expected}; "), changes
    without = {k: v for k, v in ok.items() if k != "filter_barrier_relaxed"}  # a metrics.json before that key
    assert summary_line("s", "m", 0, without) == summary_line("s", "m", 0, ok)
    undefined = summary_line("s", "m", 0, ok | {"min_separation_m": nan, "time_to_destination_s": nan})
    assert "min separation n/a," in undefined and "time to destination n/a," in undefined


def test_run_help_says_a_failed_verdict_still_exits_0():
    r = cli("run", "--help")
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    assert "0 for a run that completed, also when it fails the criteria" in text


TINY_PAIR = """
name = "tiny-pair"
description = "two UAVs head-on"
destination_radius = 15.0

[simulation]
dt = 0.1
t_max = 4.0

[[uavs]]
position = [30.0, 0.0, 100.0]
heading_deg = 180.0
speed = 15.0
destination = [-30.0, 0.0, 100.0]

[[uavs]]
position = [-30.0, 0.0, 100.0]
heading_deg = 0.0
speed = 15.0
destination = [30.0, 0.0, 100.0]
"""


def test_compare_announces_reuse_and_force_recomputes(tmp_path, capsys):
    scen = tmp_path / "pair.toml"
    scen.write_text(TINY_PAIR)
    out = tmp_path / "sweep"
    args = ["compare", "--scenarios", str(scen), "--methods", "none", "--seeds", "1", "--workers", "1",
            "--out", str(out), "--no-progress"]
    assert main(args) == 0
    assert "reusing" not in capsys.readouterr().err
    assert main(args) == 0
    err = capsys.readouterr().err
    assert err.count("reusing 1 of 1 runs stored by the same code") == 1 and "--force" in err
    assert main(args + ["--force"]) == 0
    assert "recomputing 1 stored runs (--force)" in capsys.readouterr().err
    assert main(args + ["--rerun-errors"]) == 0  # nothing ended in error: reused
    assert "reusing 1 of 1 runs" in capsys.readouterr().err


def test_encounters_reuse_notice_rerun_errors_force_and_rejected_draws(tmp_path, capsys, monkeypatch):
    from comparisons import encounters as enc_mod
    from comparisons.store import read_csv

    out = tmp_path / "study"
    args = ["encounters", "--n", "2", "--method", "mvp", "--seed", "5", "--workers", "1", "--out", str(out),
            "--no-progress"]
    real = enc_mod.fly_encounters

    def failing(encs, shifts, method, *rest):  # mvp's solver fails on every encounter
        if method == "mvp":
            return [enc_mod._error_metrics("solver failed (test)") for _ in encs], "alone"
        return real(encs, shifts, method, *rest)

    monkeypatch.setattr(enc_mod, "fly_encounters", failing)
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "reusing" not in captured.err
    summary = json.loads((out / "summary.json").read_text())
    rej = summary["rejected_draws"]
    line = [ln for ln in captured.out.splitlines() if "rejected draws" in ln]
    assert line == [f"  rejected draws {rej['total']} of {rej['draws']} (start_in_zone_margin "
                    f"{rej['by_reason']['start_in_zone_margin']}, start_within_sensing_range "
                    f"{rej['by_reason']['start_within_sensing_range']})"]
    monkeypatch.setattr(enc_mod, "fly_encounters", real)

    assert main(args) == 0  # the error rows are results of the same code: reused
    err = capsys.readouterr().err
    assert ("reusing 6 of 6 rows stored by the same code" in err and "2 of them ended in error (--rerun-errors "
            "recomputes those)" in err and "--force recomputes every row" in err), err
    _, rows = read_csv(out / "encounters.csv")
    assert [r["mvp.error"] for r in rows] == ["solver failed (test)"] * 2

    assert main(args + ["--rerun-errors"]) == 0
    err = capsys.readouterr().err
    assert "reusing 4 of 6 rows" in err and "recomputing 2 stored rows that ended in error (--rerun-errors)" in err
    _, rows = read_csv(out / "encounters.csv")
    assert not any(isinstance(r["mvp.error"], str) for r in rows)  # empty cells: no error
    assert json.loads((out / "summary.json").read_text())["methods"]["mvp"]["errors"] == 0

    assert main(args + ["--force"]) == 0
    err = capsys.readouterr().err
    assert "recomputing 6 stored rows (--force)" in err and "reusing" not in err
    from comparisons.store import ResultStore

    with ResultStore(out / enc_mod.STORE_NAME) as store:
        assert store.count() == 6  # recomputed rows replace those of the same code


def test_encounters_help_documents_force_and_rerun_errors(capsys):
    with pytest.raises(SystemExit):
        main(["encounters", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--force" in text and "--rerun-errors" in text and "code fingerprint" in text


def _with_misspelled_method_table(tmp_path):
    from importlib import resources

    text = resources.files("fieldctl").joinpath("scenarios", "paper-exp1.toml").read_text(encoding="utf-8")
    path = tmp_path / "fiedl.toml"
    path.write_text(text + '\n[methods.fiedl]\ngain = 2.0\n', encoding="utf-8")
    return path


@pytest.mark.parametrize("command", [["run", "{toml}", "--method", "field"],
                                     ["compare", "--scenarios", "{toml}", "--methods", "field"]])
def test_an_unknown_method_table_is_refused_like_an_unknown_key(tmp_path, capsys, command):
    toml, out = _with_misspelled_method_table(tmp_path), tmp_path / "out"
    assert main([a.format(toml=toml) for a in command] + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fieldctl: error: scenario 'paper-exp1': methods.fiedl: "
                                                   "unknown method table; registered methods: none, field, "), err
    assert "field+cbf" in err and not out.exists()


def test_animate_without_plot_is_a_usage_error(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "paper-exp1", "--animate", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == "fieldctl: error: --animate: needs --plot (the animation is written with the figures)\n"
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# --set KEY=VALUE and the --out folder
SET_ERRORS = [
    (["run", "circle-4", "--set", "simulation.tmax=3"],
     "circle-4: simulation.tmax: unknown key; allowed keys here: dt, log_every, t_max"),
    (["run", "circle-4", "--set", "simulation.t_max=-1"], "circle-4: simulation.t_max: must be > 0.0"),
    (["run", "circle-4", "--set", "bogus=1"], "bogus: unknown key; allowed keys here: airframe, cruise_speed"),
    (["run", "circle-4", "--set", "nokey"], "--set 'nokey': expected KEY=VALUE"),
    (["run", "circle-4", "--set", "methods.magic.x=1"],
     "methods.magic: unknown method table; registered methods: none"),
    (["run", "circle-4", "--method", "field+cbf", "--set", "methods.cbf.bogus=1"],
     "circle-4: methods.cbf.bogus: unknown key; allowed keys:"),
    (["compare", "--scenarios", "circle-4,paper-exp1", "--methods", "none", "--set", "envelope.bank_max_deg=95"],
     "circle-4: envelope.bank_max_deg: must be <= 80.0"),
    (["compare", "--scenarios", "circle-4", "--methods", "none", "--set", "methods.tcas.bogus=1"],
     "circle-4: methods.tcas.bogus: unknown key"),
    (["scaling", "--methods", "none", "--sizes", "2,4", "--set", "jitter.position_std=-1"],
     "circle-2: jitter.position_std: must be >= 0.0"),
    (["scaling", "--methods", "none", "--sizes", "2,4", "--set", "faults.losses=[{uav = 3, time = 1.0}]"],
     "circle-2: faults.losses[0].uav: must index a UAV (0 .. 1), got 3"),
    (["encounters", "--n", "2", "--method", "mvp", "--set", "simulation.t_max=5"],
     "simulation.t_max: not a key of the encounter study"),
    (["encounters", "--n", "2", "--method", "mvp", "--set", "faults.drop_probability=2"],
     "encounter: faults.drop_probability: must be <= 1.0 and >= 0.0, got 2"),
    (["encounters", "--n", "2", "--method", "mvp", "--set", "methods.mvp.bogus=1"],
     "encounter: methods.mvp.bogus: unknown key"),
]


@pytest.mark.parametrize("args, message", SET_ERRORS)
def test_set_bad_key_or_value_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("fieldctl: error: ") and message in lines[0], err
    assert not out.exists()


def test_set_bad_value_from_the_shell_has_no_traceback(tmp_path):
    r = cli("run", "circle-4", "--set", "simulation.log_every=0", "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr == "fieldctl: error: circle-4: simulation.log_every: must be >= 1 and <= 100000, got 0\n"
    assert not (tmp_path / "out").exists()


def test_set_reaches_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "circle-4", "--method", "none", "--set", "simulation.t_max=3", "--set",
                 "faults.latency_s=0.5", "--set", "envelope.roll_rate_max_deg=60", "--out", str(out),
                 "--format", "csv"]) == 0
    col = read_trajectory_csv(out / "trajectory.csv")
    assert col["t"].max() == pytest.approx(3.0)  # a run of 3 s
    scen = json.loads((out / "scenario.json").read_text())
    assert scen["simulation"]["t_max"] == 3.0 and scen["simulation"]["dt"] == 0.05
    assert scen["faults"]["latency_s"] == 0.5 and scen["envelope"]["roll_rate_max_deg"] == 60.0
    assert scen["name"] == "circle-4"


def test_set_methods_cbf_solver_selects_the_solver():
    from comparisons.methods import build_method
    from fieldctl.scenario import load_scenario, override_tables

    sc = load_scenario("circle-16").with_overrides(**override_tables(["methods.cbf.solver=osqp"]))
    assert sc.methods == {"cbf": {"solver": "osqp"}}
    _, flt = build_method("field+cbf", sc)
    assert flt.config.solver == "osqp"
    _, flt = build_method("field+cbf", load_scenario("circle-16"))
    assert flt.config.solver == "active-set"


def test_set_reaches_compare_scaling_and_encounters(tmp_path, capsys):
    from comparisons.store import read_csv

    sweep = tmp_path / "sweep"
    assert main(["compare", "--scenarios", "circle-4", "--methods", "none", "--seeds", "1", "--workers", "1",
                 "--no-progress", "--set", "simulation.t_max=2", "--out", str(sweep)]) == 0
    _, rows = read_csv(sweep / "results.csv")
    assert [float(r["sim_time_s"]) for r in rows] == [2.0]

    scaling = tmp_path / "scaling"
    assert main(["scaling", "--methods", "none", "--sizes", "2", "--set", "simulation.t_max=2",
                 "--out", str(scaling)]) == 0
    _, rows = read_csv(scaling / "scaling.csv")
    assert [(r["status"], float(r["sim_time_s"])) for r in rows] == [("ok", 2.0)]

    study = tmp_path / "study"
    assert main(["encounters", "--n", "2", "--method", "none", "--workers", "1", "--no-progress",
                 "--set", "envelope.v_max=22", "--set", "simulation.dt=0.05", "--out", str(study)]) == 0
    summary = json.loads((study / "summary.json").read_text())
    assert summary["scenario"]["v_max"] == 22.0 and summary["model"]["dt"] == 0.05


@pytest.mark.parametrize("command", [
    ["run", "circle-4"],
    ["compare", "--scenarios", "circle-4", "--methods", "none"],
    ["scaling", "--methods", "none", "--sizes", "2"],
    ["encounters", "--n", "2", "--method", "none"],
])
def test_out_that_cannot_be_created_or_written_is_one_line_exit_2(tmp_path, capsys, command):
    file = tmp_path / "file"
    file.write_text("x")
    for out, message in (("/proc/fieldctl-test/out", "cannot create the folder: No such file or directory"),
                         (f"{file}/out", f"cannot create the folder: {str(file)!r} is a file, not a folder"),
                         ("", "must name a folder (--out . for the current one)")):
        assert main([*command, "--out", out]) == 2
        err = capsys.readouterr().err
        assert err == f"fieldctl: error: --out {out!r}: {message}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_out_empty_leaves_the_current_folder_alone(tmp_path):
    (tmp_path / "metrics.json").write_text("mine")
    r = cli("run", "circle-4", "--out", "", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "--out '': must name a folder" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]
    assert (tmp_path / "metrics.json").read_text() == "mine"


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")
def test_out_in_a_read_only_folder(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["run", "circle-4", "--out", str(ro / "out")]) == 2
        assert "cannot create the folder: Permission denied" in capsys.readouterr().err
        assert main(["run", "circle-4", "--out", str(ro)]) == 2
        assert "cannot write in the folder: Permission denied" in capsys.readouterr().err
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


def test_set_is_in_the_help_of_the_four_commands(capsys):
    for command in ("run", "compare", "scaling", "encounters"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert "--set KEY=VALUE" in text and "simulation.t_max=60" in text


def test_crosscheck_prints_the_table_and_the_verdict(tmp_path):
    r = cli("crosscheck", "--checks", "tcas", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "| domino t=1.8 |" in r.stdout and "**PASS**: tcas" in r.stdout
    assert (tmp_path / "crosscheck.md").read_text().startswith("# Crosschecks")


def test_crosscheck_refuses_an_unknown_check():
    r = cli("crosscheck", "--checks", "tcas,rvo")
    assert r.returncode == 2
    assert "unknown check 'rvo'" in r.stderr and "mvp, orca, tcas, planners" in r.stderr
    assert "Traceback" not in r.stderr


RATE_LINE = r"fieldctl: run: (\d+) steps in \d+\.\d\d s( \(\d+\.\d s of it compiling the kernels, first use\))?, " \
            r"\d+ steps/s, \d+ UAV-steps/s"
SHORT_RUN = ["run", "circle-4", "--method", "field", "--set", "simulation.t_max=5"]  # 100 steps of 0.05 s


@pytest.mark.parametrize("flag", [[], ["--no-progress"]])
def test_run_progress_off_has_no_carriage_return_and_ends_with_the_rate_line(tmp_path, capsys, flag):
    import re

    # captured stderr is not a terminal: no bar by default, as with --no-progress
    assert main([*SHORT_RUN, "--out", str(tmp_path / "run"), *flag]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    last = err.splitlines()[-1]
    match = re.fullmatch(RATE_LINE, last)
    assert match and match.group(1) == "100", err


def test_run_progress_forced_on_a_pipe_draws_the_bar(tmp_path, capsys):
    import re

    assert main([*SHORT_RUN, "--out", str(tmp_path / "run"), "--progress"]) == 0
    err = capsys.readouterr().err
    assert "\r" in err and "t 5.0/5.0 s" in err  # at least one update: the final time, drawn on close
    assert re.fullmatch(RATE_LINE, err.split("\r")[-1].strip().splitlines()[-1]), err


def test_rate_line_format():
    from types import SimpleNamespace

    from fieldctl.cli import rate_line

    log = SimpleNamespace(steps=200, wall_time_s=0.5, count=4)
    assert rate_line(log) == "fieldctl: run: 200 steps in 0.50 s, 400 steps/s, 1600 UAV-steps/s"
    assert rate_line(log, 0.234) == ("fieldctl: run: 200 steps in 0.50 s (0.2 s of it compiling the kernels, "
                                     "first use), 400 steps/s, 1600 UAV-steps/s")


def test_compile_notice_only_when_numba_really_compiles():
    from numba import njit

    from fieldctl.cli import _compile_notice

    said = []

    @njit
    def inner(x):
        return x + 1.0

    @njit
    def outer(x):
        return inner(x) * 2.0

    with _compile_notice(said.append, filtered=False) as record:
        assert outer(1.0) == 4.0  # two compilations, nested: one notice
    assert len(said) == 1 and said[0].startswith("fieldctl: compiling the simulator kernels (first use")
    assert record.seconds_within(0.0, float("inf")) > 0.0
    said.clear()
    with _compile_notice(said.append, filtered=True):
        outer(2.0)  # already compiled: no notice
    assert said == []


def test_run_help_documents_progress(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--progress, --no-progress" in text and "on when stderr is a terminal" in text
    assert "no carriage returns" in text
