"""Comparison tables and plots from a hand-made results.csv with hand-computed summaries."""

import json
import math

import pytest

from comparisons import tables
from comparisons.metrics import METRIC_KEYS
from comparisons.store import write_csv_atomic

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def row(method, seed, wall, error=None, **values):
    base = {k: float("nan") for k in METRIC_KEYS}
    base.update(scenario="circle-8", method=method, seed=seed, error=error, wall_time_s=wall, los_pairs=0,
                arrived_fraction=1.0, envelope_violations=0, min_separation_m=5.0, time_to_destination_s=30.0,
                compute_us_per_uav_step_p50=10.0)
    base.update(values)
    return base


@pytest.fixture
def sweep_dir(tmp_path):
    rows = [
        row("alpha", 0, 1.0, min_separation_m=4.0, time_to_destination_s=30.0),
        row("alpha", 1, 4.0, min_separation_m=6.0, time_to_destination_s=34.0),
        # beta: seed 0 loses separation, seed 1 failed (counts at the 100 s limit).
        row("beta", 0, 2.0, los_pairs=3, min_separation_m=1.0),
        row("beta", 1, float("nan"), error="simulation: RuntimeError: boom", los_pairs=float("nan"),
            arrived_fraction=float("nan"), envelope_violations=float("nan"), min_separation_m=float("nan"),
            time_to_destination_s=float("nan"), compute_us_per_uav_step_p50=float("nan")),
    ]
    write_csv_atomic(tmp_path / "results.csv", ["scenario", "method", "seed", *METRIC_KEYS], rows)
    (tmp_path / "sweep.json").write_text(json.dumps({
        "scenarios": [{"name": "circle-8", "protection_radius": 3.0}], "methods": ["alpha", "beta"], "seeds": 2,
        "time_limit_s": 100.0, "versions": {"fieldctl_version": "0.1.0", "numpy_version": "9.9"},
        "machine": {"cpu": "Test CPU 3000", "logical_cpus": "2", "os": "TestOS"},
        "finished_at": "2030-01-02T03:04:05+00:00"}))
    return tmp_path


def test_shifted_geometric_mean():
    assert tables.shifted_geometric_mean([1.0, 4.0]) == pytest.approx(math.sqrt(11 * 14) - 10)
    assert tables.shifted_geometric_mean([5.0]) == pytest.approx(5.0)
    assert tables.shifted_geometric_mean([0.0, 0.0], shift=1.0) == pytest.approx(0.0)
    assert math.isnan(tables.shifted_geometric_mean([]))


def test_success_needs_no_error_no_los_all_arrived_no_violation():
    ok = row("a", 0, 1.0)
    assert tables.is_success(ok)
    assert not tables.is_success(dict(ok, los_pairs=1))
    assert not tables.is_success(dict(ok, arrived_fraction=0.875))
    assert not tables.is_success(dict(ok, envelope_violations=2))
    assert not tables.is_success(dict(ok, error="timeout"))


def test_summary_means_success_and_runtime_ratio(sweep_dir):
    from comparisons.store import read_csv

    _, rows = read_csv(sweep_dir / "results.csv")
    s = {x["method"]: x for x in tables.summarize(rows, 100.0)}
    a, b = s["alpha"], s["beta"]
    assert a["min_separation_m"] == (5.0, pytest.approx(math.sqrt(2.0)), 2)
    assert a["time_to_destination_s"][0] == 32.0
    assert a["success"] == 1.0 and b["success"] == 0.0 and b["errors"] == 1
    assert b["min_separation_m"][2] == 1  # the failed run has no value
    shg_a = math.sqrt(11 * 14) - 10
    shg_b = math.sqrt(12 * 110) - 10
    assert a["runtime_shgeom_s"] == pytest.approx(shg_a) and b["runtime_shgeom_s"] == pytest.approx(shg_b)
    assert a["runtime_ratio"] == pytest.approx(1.0) and b["runtime_ratio"] == pytest.approx(shg_b / shg_a)


def test_write_tables_files(sweep_dir):
    paths = tables.write_tables(sweep_dir)
    assert [p.name for p in paths] == ["table.md", "table.tex", "min_separation.png", "time_to_destination.png",
                                       "compute_time.png"]
    md = (sweep_dir / "table.md").read_text()
    # the narrow default: no obstacle or manned clearance (no run has one), the failed criteria last
    assert "| method | min sep [m] | LoS pairs | arrived | time to dest [s] | extra dist [%] | success | " \
           "failed criteria (seeds) |" in md
    assert "| alpha | 5.0 ± 1.4 | 0 | 1.00 | 32 ± 3 | – | 100 % | – |" in md
    assert "| beta | 1.00 (1/2) | 3 (1/2) | 1.00 (1/2) | 30.0 (1/2) | – | 0 % | error 1/2; LoS 1/2 |" in md
    assert "Test CPU 3000" in md and "numpy 9.9" in md and "2030-01-02" in md and "100 s" in md
    tex = (sweep_dir / "table.tex").read_text()
    assert r"$5.0 \pm 1.4$" in tex and r"\begin{tabular}" in tex and "Test CPU 3000" in tex
    # the long set keeps the runs, errors and the runtime (shifted geometric mean, x best)
    tables.write_tables(sweep_dir, "long")
    md = (sweep_dir / "table.md").read_text()
    ratio = (math.sqrt(12 * 110) - 10) / (math.sqrt(11 * 14) - 10)
    assert "| alpha | 2 | 0 | 100 % | 1 (2.41 s) | 5.0 ± 1.4 | 0 | – |" in md
    assert f"| beta | 2 | 1 | 0 % | {ratio:.3g} (26.3 s) | 1.00 (1/2) | 3 (1/2) | – |" in md
    for p in paths[2:]:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000


def test_tex_escape():
    assert tables.tex_escape("field+cbf_2 & 50%") == r"field+cbf\_2 \& 50\%"


def test_write_tables_without_results_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="run the sweep first"):
        tables.write_tables(tmp_path)


def test_success_needs_every_obstacle_kept_out():
    from comparisons.tables import is_success

    ok = {"error": "", "los_pairs": 0, "arrived_fraction": 1.0, "envelope_violations": 0,
          "min_obstacle_clearance_m": 2.5}
    assert is_success(ok)
    assert is_success(ok | {"min_obstacle_clearance_m": ""})  # a scenario without obstacles
    assert not is_success(ok | {"min_obstacle_clearance_m": -0.1})
    assert not is_success(ok | {"los_pairs": 1})


def test_plot_survives_equal_values_whose_mean_rounds_outside_them(tmp_path):
    from comparisons.tables import _plot

    v = 57.7  # three equal floats whose mean is not exactly 57.7
    rows = [{"scenario": "s", "method": "m", "time_to_destination_s": v} for _ in range(3)]
    path = _plot(rows, "time_to_destination_s", "t", tmp_path / "t.png", False, {})
    assert path.stat().st_size > 1000


def test_failed_criteria_names_each_criterion_with_its_value():
    ok = row("a", 0, 1.0, min_obstacle_clearance_m=2.5, min_manned_clearance_m=float("nan"))
    assert tables.failed_criteria(ok) == [] and tables.is_success(ok)
    cases = [
        (dict(los_pairs=6), ["LoS pairs 6"]),
        (dict(arrived_fraction=0.875), ["arrived 0.88"]),
        (dict(arrived_fraction=0.9996), ["arrived 0.9996"]),  # never rounded up to 1.00
        (dict(envelope_violations=2), ["envelope violations 2"]),
        (dict(min_obstacle_clearance_m=-14.6), ["obstacle entered 14.60 m deep"]),
        # a manned zone is an obstacle too: entering it fails both
        (dict(min_obstacle_clearance_m=-1.2, min_manned_clearance_m=-1.2),
         ["obstacle entered 1.20 m deep", "manned zone entered 1.20 m deep"]),
        (dict(filter_barrier_relaxed=5), ["barriers relaxed at 5 UAV-steps"]),
        (dict(error="timeout: over", los_pairs=float("nan"), arrived_fraction=float("nan")), ["run error"]),
        (dict(los_pairs=float("nan")), ["LoS pairs n/a"]),
        (dict(los_pairs=1, arrived_fraction=0.5, filter_barrier_relaxed=3),
         ["LoS pairs 1", "arrived 0.50", "barriers relaxed at 3 UAV-steps"]),
    ]
    for changes, expected in cases:
        assert tables.failed_criteria(dict(ok, **changes)) == expected, changes
        assert not tables.is_success(dict(ok, **changes))
    # the relaxed-barrier count: missing, NaN or empty (a method without a filter) is 0
    for absent in ({}, {"filter_barrier_relaxed": float("nan")}, {"filter_barrier_relaxed": ""}):
        base = {k: v for k, v in ok.items() if k != "filter_barrier_relaxed"}
        assert tables.is_success(base | absent)
    # text cells read back from a CSV count the same
    assert tables.failed_criteria(dict(ok, los_pairs="2", min_obstacle_clearance_m="")) == ["LoS pairs 2"]


def test_table_headers_say_what_success_requires(sweep_dir):
    tables.write_tables(sweep_dir, "long")
    md = (sweep_dir / "table.md").read_text()
    tex = (sweep_dir / "table.tex").read_text()
    assert "Success requires: " + tables.SUCCESS_REQUIRES in md
    assert "Success requires: " + tables.tex_escape(tables.SUCCESS_REQUIRES) in tex
    for text in (md, tex):
        assert "0 LoS pairs (separation judged in continuous time" in text and "0 relaxed barriers" in text
        assert "manned aircraft" in text
    assert " LoS pairs | barriers relaxed |" in md  # the relaxed barriers beside LoS


NAN = float("nan")


@pytest.mark.parametrize("mean, std, kind, expected", [
    (57.7, 0.0707, "value", "57.70 ± 0.07"),  # leading 7: one figure, the mean to the same place
    (104.93, 12.3, "value", "105 ± 12"),  # leading 1: two figures
    (5.0, math.sqrt(2.0), "value", "5.0 ± 1.4"),
    (0.5, 0.96, "value", "0.5 ± 1.0"),  # 0.96 rounds to 1.0: a leading 1, two figures
    (3.14159, 0.0196, "value", "3.14 ± 0.02"),  # 0.0196 rounds to 0.020: a leading 2, one figure
    (3.14159, 0.0194, "value", "3.142 ± 0.019"),
    (1234.5, 340.0, "value", "1200 ± 300"),  # rounded to hundreds
    (-0.001, 0.02, "value", "0.00 ± 0.02"),  # no "-0.00"
    (-11.26, 1.04, "value", "-11.3 ± 1.0"),
    (0.333, 0.577, "count", "0.3 ± 0.6"),  # a mean of counts has decimals when its spread does
    (57.7, NAN, "value", "57.7"),  # a single run: 3 significant figures, no ±
    (104.93, NAN, "value", "105"),
    (0.0012345, NAN, "value", "0.00123"),
    (99.96, NAN, "value", "100"),
    (2.5, NAN, "value", "2.50"),
    (3.0, NAN, "count", "3"),  # a count stays a whole number
    (4.0, 0.0, "count", "4"),  # every run agrees: the value alone
    (0.0, 0.0, "count", "0"),
    (0.9996, NAN, "fraction", "0.9996"),  # never rounded up to 1
    (1.0, 0.0, "fraction", "1.00"),
    (NAN, NAN, "value", "–"),  # undefined: an en dash
])
def test_precision_rule_on_hand_values(mean, std, kind, expected):
    assert tables.format_mean_std(mean, std, kind) == expected


def test_std_decimals_and_the_latex_sign():
    assert [tables.std_decimals(s) for s in (0.0707, 12.3, 0.96, 340.0, 0.0196, 0.0194, 1.0, 9.4)] == \
        [2, 0, 1, -2, 2, 3, 1, 0]
    assert tables.format_mean_std(57.7, 0.0707, pm=r"\pm") == r"57.70 \pm 0.07"


def sweep(path, rows, seeds=3):
    path.mkdir(parents=True, exist_ok=True)
    write_csv_atomic(path / "results.csv", ["scenario", "method", "seed", *METRIC_KEYS], rows)
    (path / "sweep.json").write_text(json.dumps({
        "scenarios": [{"name": "circle-8", "protection_radius": 3.0}], "methods": ["alpha", "beta"], "seeds": seeds,
        "time_limit_s": 100.0, "versions": {"fieldctl_version": "0.1.0"},
        "machine": {"cpu": "Test CPU 3000", "logical_cpus": "2", "os": "TestOS"},
        "finished_at": "2030-01-02T03:04:05+00:00"}))
    return path


def filter_sweep(path):
    """A method with a safety filter (QP infeasible 0, manned clearance defined) and one without,
    whose filter counts are 0 in results.csv as the metrics write them (no solve time)."""
    rows = []
    for seed in range(3):
        rows.append(row("filtered", seed, 2.0, filter_infeasible=0, filter_barrier_relaxed=0, filter_solve_us_p50=30.0,
                        min_manned_clearance_m=40.0 + seed, min_obstacle_clearance_m=5.0 + seed))
        rows.append(row("plain", seed, 1.0, los_pairs=2 if seed < 2 else 0, min_manned_clearance_m=30.0 - seed,
                        min_obstacle_clearance_m=4.0, filter_infeasible=0, filter_barrier_relaxed=0))
    return sweep(path, rows)


def test_a_value_no_run_defines_is_a_dash_never_zero_plus_minus_zero(tmp_path):
    out = filter_sweep(tmp_path / "fs")
    tables.write_tables(out, "filter_infeasible,filter_barrier_relaxed,los_pairs")
    md = (out / "table.md").read_text()
    assert "| filtered | 0 | 0 | 0 |" in md
    assert "| plain | – | – | 1.3 ± 1.2 |" in md
    assert "0 ± 0" not in md
    tex = (out / "table.tex").read_text()
    assert r"plain & -- & -- & $1.3 \pm 1.2$ \\" in tex and r"\pm 0$" not in tex


def test_failure_reasons_name_the_criteria_and_the_seeds():
    ok = row("a", 0, 1.0)
    runs = [dict(ok, los_pairs=1, filter_barrier_relaxed=4), dict(ok, los_pairs=2, filter_barrier_relaxed=1),
            dict(ok, filter_barrier_relaxed=3)]
    assert tables.failure_reasons(runs) == "LoS 2/3; relaxed 3/3"
    assert tables.failure_reasons([ok, ok]) == "–"
    assert tables.failure_reasons([dict(ok, error="boom", los_pairs=NAN), dict(ok, min_obstacle_clearance_m=-1.0,
                                                                                min_manned_clearance_m=-1.0)]) \
        == "error 1/2; obstacle 1/2; manned 1/2"


def test_manned_clearance_is_a_default_column_only_when_defined(tmp_path, sweep_dir):
    tables.write_tables(sweep_dir)  # no obstacle, no manned aircraft: neither clearance
    tex = (sweep_dir / "table.tex").read_text()
    assert "manned" not in (sweep_dir / "table.md").read_text().split("## circle-8")[1].splitlines()[2]
    assert r"mann.\ [m]" not in tex.split(r"\toprule")[1].split(r"\midrule")[0]
    out = filter_sweep(tmp_path / "fs")
    tables.write_tables(out)
    md = (out / "table.md").read_text()
    assert "| obstacle clearance [m] | manned clearance [m] | success | failed criteria (seeds) |" in md
    assert "| filtered | 5.00 | 0 | 1.00 | 30.0 | – | 6.0 ± 1.0 | 41.0 ± 1.0 | 100 % | – |" in md
    assert "| plain | 5.00 | 1.3 ± 1.2 | 1.00 | 30.0 | – | 4.00 | 29.0 ± 1.0 | 33 % | LoS 2/3 |" in md


def tex_tables(tex):
    """(column spec, header cells, body rows' cells) of each tabular of ``tex``."""

    found = []
    for block in tex.split(r"\begin{tabular}")[1:]:
        spec = block[1:block.index("}\n")]
        body = block.split(r"\toprule")[1].split(r"\bottomrule")[0]
        head, rows = body.split(r"\midrule")
        cells = [ln.split(" & ") for ln in rows.strip().splitlines()]
        found.append((spec, head.strip().removesuffix(r"\\").strip().split(" & "), cells))
    return found


def spec_columns(spec):
    import re

    return len(re.findall(r"[lrcp]", re.sub(r"\{[^}]*\}", "", spec)))


def test_tex_has_booktabs_a_label_a_short_caption_and_matching_columns(tmp_path, sweep_dir):
    tables.write_tables(sweep_dir)
    tex = (sweep_dir / "table.tex").read_text()
    for rule in (r"\toprule", r"\midrule", r"\bottomrule"):
        assert tex.count(rule) == 1
    assert r"\scriptsize" not in tex
    assert f"\\label{{tab:{sweep_dir.name.lower().replace('_', '-')}-circle-8}}" in tex
    caption = tex.split(r"\caption{")[1].split("}\n")[0]
    assert len(caption) < 120 and "Test CPU" not in caption and "2030" not in caption
    notes = tex.split(r"\footnotesize")[1]
    assert "Test CPU 3000" in notes and "TestOS" in notes and "fieldctl 0.1.0" in notes and "2030-01-02" in notes
    ((spec, head, rows),) = tex_tables(tex)
    assert spec_columns(spec) == len(head) and all(len(r) == len(head) for r in rows)
    numeric = [k for k in tables.DEFAULT_COLUMNS if tables.COLUMNS[k].kind != "failure"]
    assert len(numeric) <= tables.NARROW_MAX_NUMERIC
    for preset in ("long", "min_separation_m,failure,runs"):
        tables.write_tables(sweep_dir, preset)
        for spec, head, rows in tex_tables((sweep_dir / "table.tex").read_text()):
            assert spec_columns(spec) == len(head) and all(len(r) == len(head) for r in rows)
    # the label is stable: from the option, else from the sweep folder, whatever --out is
    tables.write_tables(tmp_path / "elsewhere", label="Exp 1", results=sweep_dir / "results.csv")
    assert r"\label{tab:exp-1-circle-8}" in (tmp_path / "elsewhere" / "table.tex").read_text()


def wide_sweep(path):
    """The widest default table: 8 methods, every default column defined, long failure reasons."""
    rows = []
    for m in ["none", "field", "field+cbf", "mvp", "orca", "tcas", "cbf", "milp"]:
        for seed in range(3):
            rows.append(dict(row(m, seed, 3.0 + seed, los_pairs=7 * seed, arrived_fraction=1 - 0.125 * seed,
                                 filter_barrier_relaxed=10 * seed, envelope_violations=seed,
                                 min_separation_m=57.7 + 0.05 * seed, time_to_destination_s=104.93 + 12.3 * seed,
                                 extra_distance_pct=13.21 + 0.4 * seed, min_obstacle_clearance_m=-12.345 + seed,
                                 min_manned_clearance_m=123.4 - 7 * seed), scenario="paper-exp1+drop30"))
    return sweep(path, rows)


def test_default_tex_fits_a_one_column_page(tmp_path):
    """The widest default table compiles in a one-column article 6.5 in wide without an overfull line."""
    import re
    import shutil
    import subprocess

    out = wide_sweep(tmp_path / "wide")
    tables.write_tables(out)
    tex = (out / "table.tex").read_text()
    ((spec, head, rows),) = tex_tables(tex)  # the structure, with or without a LaTeX engine
    assert spec_columns(spec) == len(head) == 1 + len(tables.DEFAULT_COLUMNS)
    assert len([c for c in head if c != "failed"]) - 1 <= tables.NARROW_MAX_NUMERIC
    engine = next((e for e in ("pdflatex", "lualatex", "tectonic") if shutil.which(e)), None)
    if engine is None:
        pytest.skip("no LaTeX engine (pdflatex, lualatex, tectonic) installed: the compile check is skipped")
    (tmp_path / "doc.tex").write_text(
        "\\documentclass{article}\n\\usepackage{booktabs,graphicx}\n"  # the default page: 345 pt of text
        "\\begin{document}\n\\input{wide/table.tex}\n\\end{document}\n")
    cmd = ([engine, "--keep-logs", "doc.tex"] if engine == "tectonic"
           else [engine, "-interaction=nonstopmode", "-halt-on-error", "doc.tex"])
    r = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    log = (tmp_path / "doc.log").read_text(errors="replace") if (tmp_path / "doc.log").exists() else r.stdout
    if "booktabs.sty' not found" in log:
        pytest.skip(f"{engine} is installed but booktabs.sty is not: the compile check is skipped")
    assert r.returncode == 0, log[-3000:]
    too_wide = [float(x) for x in re.findall(r"Overfull \\hbox \(([0-9.]+)pt too wide\)", log)]
    assert all(w <= 1.0 for w in too_wide), too_wide


def test_unknown_column_is_a_clear_error(sweep_dir):
    with pytest.raises(tables.UnknownColumnError, match=r"unknown column 'min_sep'.*allowed: runs, .*los_pairs"):
        tables.write_tables(sweep_dir, "los_pairs,min_sep")
    with pytest.raises(tables.UnknownColumnError, match="repeated"):
        tables.resolve_columns(["los_pairs", "los_pairs"])
    assert tables.resolve_columns("default") is None and tables.resolve_columns("long") == tables.LONG_COLUMNS
    assert tables.resolve_columns("los_pairs, failure") == ("los_pairs", "failure")


def fieldctl(*args):
    import os
    import subprocess
    import sys

    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "fieldctl.cli", *args], capture_output=True, text=True, env=env,
                          timeout=300)


def test_cli_table_rerenders_an_existing_sweep(tmp_path, sweep_dir):
    r = fieldctl("table", str(sweep_dir / "results.csv"), "--columns", "los_pairs,min_manned_clearance_m,failure")
    assert r.returncode == 0, r.stderr
    md = (sweep_dir / "table.md").read_text()
    assert "| method | LoS pairs | manned clearance [m] | failed criteria (seeds) |" in md
    assert "| alpha | 0 | – | – |" in md
    for name in ("table.tex", "min_separation.png", "time_to_destination.png", "compute_time.png"):
        assert (sweep_dir / name).exists()
    r = fieldctl("table", str(sweep_dir), "--out", str(tmp_path / "paper"), "--columns", "long")
    assert r.returncode == 0, r.stderr
    assert r"\label{tab:" in (tmp_path / "paper" / "table.tex").read_text()


@pytest.mark.parametrize("args, message", [
    (["table", "{sweep}/results.csv", "--columns", "los_pairs,bogus"],
     "--columns: unknown column 'bogus' in 'los_pairs,bogus'; allowed: runs, errors, success"),
    (["table", "{sweep}/nothere.csv"], "nothere.csv': no such file"),
    (["compare", "--scenarios", "paper-exp1", "--methods", "none", "--out", "{out}", "--columns", "bogus"],
     "--columns: unknown column 'bogus'"),
])
def test_cli_table_usage_errors_exit_2_in_one_line(tmp_path, sweep_dir, args, message):
    out = tmp_path / "out"
    r = fieldctl(*[a.format(sweep=sweep_dir, out=out) for a in args])
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("fieldctl: error:") and message in lines[0], r.stderr
    assert "compute_us_per_uav_step_p50" in lines[0] or "no such file" in lines[0]
    assert not out.exists() and not (sweep_dir / "table.md").exists()


def test_cli_compare_takes_columns(tmp_path, capsys):
    from fieldctl.cli import main

    out = tmp_path / "sweep"
    assert main(["compare", "--scenarios", "circle-4", "--methods", "none", "--seeds", "1", "--workers", "1",
                 "--out", str(out), "--no-progress", "--set", "simulation.t_max=20",
                 "--columns", "runs,los_pairs,failure"]) == 0
    assert "| method | runs | LoS pairs | failed criteria (seeds) |" in (out / "table.md").read_text()
    assert r"\begin{tabular}{lrrp{" in (out / "table.tex").read_text()


def test_plot_draws_every_run_as_a_dot_with_readable_labels(tmp_path, monkeypatch):
    import fieldctl.plots
    from matplotlib.collections import PathCollection

    from comparisons import tables

    figs = []
    real_save = fieldctl.plots.save_figure
    monkeypatch.setattr(fieldctl.plots, "save_figure", lambda fig, path: figs.append(fig) or real_save(fig, path))
    rows = [{"scenario": sc, "method": m, "compute_us_per_uav_step_p50": 10.0 + s + 3 * k}
            for sc in ("a", "b") for k, m in enumerate(("field", "field+cbf", "a-very-long+method-name"))
            for s in range(4)]
    key, label, name, log_scale = tables.PLOTS[2]
    assert "µs" in label and "[us]" not in label
    tables._plot(rows, key, label, tmp_path / name, log_scale, {})
    ax = figs[0].axes[0]
    dots = [c for c in ax.collections if isinstance(c, PathCollection)]
    assert sum(len(c.get_offsets()) for c in dots) == len(rows)  # one dot per run
    values = sorted(float(v) for c in dots for v in c.get_offsets()[:, 1])
    assert values == sorted(r[key] for r in rows)
    assert "runs" in [t.get_text() for t in ax.get_legend().get_texts()] and "dots: runs" in ax.get_title()
    assert "µs" in ax.get_ylabel()
    figs[0].canvas.draw()
    boxes = [t.get_window_extent() for t in ax.get_xticklabels()]
    assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])
