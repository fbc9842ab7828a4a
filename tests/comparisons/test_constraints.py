"""The constraint-satisfaction report from a hand-made results.csv, and through `fieldctl compare`."""

import json
import re

import pytest

from comparisons import constraints
from comparisons.metrics import MARGIN_LIMITS, METRIC_KEYS
from comparisons.store import read_csv, write_csv_atomic
from comparisons.tables import UNDEFINED
from fieldctl.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NAN = float("nan")


def row(method, seed, **values):
    base = {k: NAN for k in METRIC_KEYS}
    base.update(scenario="circle-8", method=method, seed=seed, error=None, steps=100, filter_interventions=0)
    for lim in MARGIN_LIMITS[:6]:
        base.update({f"margin_{lim}_min": 1.0, f"margin_{lim}_min_norm": 0.1, f"margin_{lim}_time_near_s": 0.0})
    base.update(values)
    return base


@pytest.fixture
def sweep_dir(tmp_path):
    rows = [
        # alpha: no filter; separation margins 0.42 and 0.12 mean 0.27, worst 0.12
        row("alpha", 0, margin_separation_min=0.42, margin_separation_min_norm=0.14,
            margin_separation_time_near_s=2.0, margin_v_min_time_near_s=1.0, margin_climb_time_near_s=0.5),
        row("alpha", 1, margin_separation_min=0.12, margin_separation_min_norm=0.04,
            margin_separation_time_near_s=4.0, margin_v_min_time_near_s=3.0),
        # beta: a filter; one seed beyond the separation limit; the obstacle margin on one seed only
        row("beta", 0, margin_separation_min=3.0, margin_separation_min_norm=1.0, margin_obstacle_min=5.0,
            margin_obstacle_min_norm=1.5, filter_solve_us_p50=20.0, filter_interventions=40),
        row("beta", 1, margin_separation_min=-0.5, margin_separation_min_norm=-0.1667,
            filter_solve_us_p50=25.0, filter_interventions=20),
    ]
    write_csv_atomic(tmp_path / "results.csv", ["scenario", "method", "seed", *METRIC_KEYS], rows)
    (tmp_path / "sweep.json").write_text(json.dumps({
        "scenarios": [{"name": "circle-8", "uav_count": 8, "protection_radius": 3.0}],
        "methods": ["alpha", "beta"], "seeds": 2, "time_limit_s": 100.0,
        "versions": {"fieldctl_version": "0.1.0"}, "machine": {"cpu": "Test CPU", "logical_cpus": "2", "os": "T"},
        "finished_at": "2030-01-02T03:04:05+00:00"}))
    return tmp_path


def md_rows(md: str, section: str) -> dict[str, dict[str, str]]:
    """{method: {header: cell}} of one section's table of constraints.md."""
    part = md.split(f"## {section}")[1].split("\n## ")[0]
    lines = [ln for ln in part.splitlines() if ln.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    out = {}
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        out[cells[1]] = dict(zip(head, cells))
    return out


def test_cells_are_mean_and_worst_seed(sweep_dir):
    paths = constraints.write_constraints(sweep_dir)
    assert [p.name for p in paths] == ["constraints.md", "constraints.tex", "constraints.png"]
    md = (sweep_dir / "constraints.md").read_text()
    sep = md_rows(md, "Separation")
    assert sep["alpha"]["separation [m]"] == "0.270 (0.120)"
    assert sep["beta"]["separation [m]"] == "1.25 (-0.500)"
    assert sep["alpha"]["sep. near [pair-s]"] == "3.00"        # (2 + 4) / 2
    assert sep["beta"]["obstacle [m]"] == "5.00 [1/2]"          # one seed defines it
    assert sep["alpha"]["obstacle [m]"] == UNDEFINED
    # the intervention share over steps x N = 100 x 8, for the filtered method only
    assert sep["beta"]["filter interv. share"] == "0.0375"       # (40/800 + 20/800) / 2
    assert sep["alpha"]["filter interv. share"] == UNDEFINED
    env = md_rows(md, "Flight envelope")
    assert env["alpha"]["v_min [m/s]"] == "1.00"                # every seed agrees: the value alone
    assert env["alpha"]["env. near [UAV-s]"] == "2.25"          # ((1 + 0.5) + 3) / 2
    # limits no run defines have no column (roll rate, manned), nor has a group without any
    assert "manned [m]" not in md and "roll rate [" not in md and "Control limits" not in md


def test_filter_share_columns_are_picked_up(sweep_dir):
    header, rows = read_csv(sweep_dir / "results.csv")
    for r, a in zip(rows, (0.2, 0.4, 0.6, 0.8)):
        r["filter_active_share_separation"] = a
    write_csv_atomic(sweep_dir / "results.csv", [*header, "filter_active_share_separation"], rows)
    constraints.write_constraints(sweep_dir)
    sep = md_rows((sweep_dir / "constraints.md").read_text(), "Separation")
    assert sep["beta"]["active separation"] == "0.700" and sep["alpha"]["active separation"] == UNDEFINED
    assert "filter interv. share" not in sep["beta"]


def test_tex_structure(sweep_dir):
    constraints.write_constraints(sweep_dir, label="mysweep")
    tex = (sweep_dir / "constraints.tex").read_text()
    tables = tex.split(r"\begin{table}")[1:]
    assert len(tables) == 2
    assert r"\label{tab:mysweep-constraints}" in tables[0]
    assert r"\label{tab:mysweep-constraints-separation}" in tables[1]
    for t in tables:
        for rule in (r"\toprule", r"\midrule", r"\bottomrule", r"\caption{", r"{\footnotesize"):
            assert rule in t
        spec = re.search(r"\\begin\{tabular\}\{([^}]*)\}", t).group(1)
        assert len(spec) - 1 <= constraints.MAX_NUMERIC
        body = t.split(r"\toprule")[1].split(r"\bottomrule")[0]
        head = body.splitlines()[1]
        assert head.count("&") + 1 == len(spec)
        for ln in body.splitlines()[2:]:
            if ln.startswith(("\\midrule", "\\multicolumn")):
                continue
            assert ln.endswith(r" \\") and ln.count(" & ") + 1 == len(spec)
    # the worst seed (and how many runs define the value) stacked below the mean
    assert r"\begin{tabular}[t]{@{}r@{}}$0.270$\\($0.120$)\end{tabular}" in tables[1]
    assert r"$1.25$\\($-0.500$)" in tables[1]
    assert r"$5.00$\\{[}1/2]" in tables[1] and " -- " in tables[1]
    assert " & [m] & [m] & [pair-s] & [UAV-s] & " in tables[1]  # the units row
    assert r"\multicolumn{" in tables[0] and r"\emph{circle-8}" in tables[0]


def test_png_is_written(sweep_dir):
    constraints.write_constraints(sweep_dir, results=sweep_dir / "results.csv")
    png = (sweep_dir / "constraints.png").read_bytes()
    assert png.startswith(PNG_MAGIC) and len(png) > 5000


def test_missing_results(tmp_path):
    with pytest.raises(FileNotFoundError):
        constraints.write_constraints(tmp_path)


def test_compare_writes_the_constraint_report(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["compare", "--scenarios", "circle-4", "--methods", "field,field+cbf", "--seeds", "1",
                 "--workers", "1", "--no-progress", "--set", "simulation.t_max=8", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    for name in ("constraints.md", "constraints.tex", "constraints.png"):
        assert (out / name).is_file() and name in printed
    md = (out / "constraints.md").read_text()
    sep = md_rows(md, "Separation")
    # the filter's activity per barrier family, for the filtered method only
    active = [h for h in sep["field+cbf"] if h.startswith("active ")]
    assert active, sep["field+cbf"]
    assert all(sep["field"][h] == UNDEFINED for h in active)
    assert any(sep["field+cbf"][h] != UNDEFINED for h in active)
    # `fieldctl table` re-renders them too
    (out / "constraints.md").unlink()
    assert main(["table", str(out)]) == 0
    assert (out / "constraints.md").read_text() == md and "constraints.png" in capsys.readouterr().out
