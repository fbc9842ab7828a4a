"""Smoke tests of the benchmarks: the side-by-side ones (bench_vs_pyrvo.py, bench_vs_bluesky.py) and
the filter's (bench_filter.py, bench_osqp_equilibration.py).

Each benchmark runs as a subprocess in a tiny configuration and must exit 0 and print its table
with rows whose figures are well formed. The reference simulators (pyrvo, bluesky-simulator) are
in the ``test`` extra, so the side-by-side tests run wherever the suite does and never skip.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT_S = 240


def _run(script: str, *args: str) -> str:
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, f"{script} exited {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    return proc.stdout


def _table(stdout: str) -> tuple[list[str], list[list[str]]]:
    """Header cells and data rows of the first markdown table in ``stdout``."""
    lines = [ln for ln in stdout.splitlines() if ln.startswith("|")]
    assert len(lines) >= 3, f"no table in the output:\n{stdout}"
    cells = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines]
    assert set(lines[1].replace("|", "").strip()) == {"-"}, f"second table line is not a separator: {lines[1]}"
    return cells[0], cells[2:]


def _header_lines_present(stdout: str) -> None:
    for key in ("# date:", "# machine:", "# versions:"):
        assert any(ln.startswith(key) for ln in stdout.splitlines()), f"missing {key!r} line:\n{stdout}"


@pytest.mark.slow
def test_bench_vs_pyrvo_tiny():
    out = _run("bench_vs_pyrvo.py", "--sizes", "8", "--steps", "20", "--repeats", "1", "--frames", "3",
               "--sim-steps", "5")
    _header_lines_present(out)
    measured = [ln for ln in out.splitlines() if ln.startswith("# ours measured: ")]
    assert len(measured) == 1, out
    # the cbf filter when registered, else the orca controller with a NOTE saying so
    assert (measured[0] == "# ours measured: cbf: CBFSafetyFilter.filter(view, u_ref)"
            or ("orca: ORCAController.command(view)" in measured[0]
                and "# NOTE: method 'cbf' is not registered" in out))
    header, rows = _table(out)
    assert header[0] == "N" and "pyrvo us/agent/step" in header and "ratio ours/pyrvo" in header
    assert len(rows) == 1 and len(rows[0]) == len(header)
    row = dict(zip(header, rows[0]))
    assert row["N"] == "8"
    assert row["circle radius [m]"] == "200"
    # capped at --steps: the run does not reach the goals in 20 steps
    assert row["pyrvo steps"] == "20 (cap)"
    assert float(row["pyrvo us/agent/step"]) > 0.0
    assert float(row["ours us/agent/step"]) > 0.0
    # 8 agents 153 m apart on the circle cannot close to 3 m within 20 steps of 0.25 s at 2 m/s
    assert row["pyrvo LoS pairs, whole run (min sep / zone)"] == "0 (-)"


@pytest.mark.slow
def test_bench_vs_bluesky_tiny(tmp_path):
    out = _run("bench_vs_bluesky.py", "--sizes", "8", "--steps", "20", "--repeats", "1",
               "--bluesky-workdir", str(tmp_path))
    _header_lines_present(out)
    header, rows = _table(out)
    assert header[:6] == ["N", "radius [m]", "steps", "BlueSky steps/s", "ours steps/s", "speed ratio ours/BlueSky"]
    assert len(rows) == 1 and len(rows[0]) == len(header)
    row = dict(zip(header, rows[0]))
    assert row["N"] == "8" and row["radius [m]"] == "150" and row["steps"] == "20"
    assert float(row["BlueSky steps/s"]) > 0.0 and float(row["ours steps/s"]) > 0.0
    # the closest pair starts about 115 m apart and closes at most 32 m/s: no LoS within 1 s
    assert row["BlueSky LoS pairs"] == "0" and row["ours LoS pairs"] == "0"
    # all 8 converge on the centre 9.4 s away, inside the 10 s look-ahead: every pair is a conflict
    assert "BlueSky's own counts: 28 conflicts, 0 LoS" in out


def _rows_after(stdout: str, first_cell: str) -> list[list[str]]:
    """The whitespace-separated rows under the header line that starts with ``first_cell``."""
    lines = stdout.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.split() and ln.split()[0] == first_cell)
    return [ln.split() for ln in lines[start + 1:] if ln.strip()]


def test_bench_filter_tiny():
    out = _run("bench_filter.py", "--sizes", "4", "--steps", "5")
    assert out.startswith("# bench_filter: ")
    (row,) = _rows_after(out, "N")
    assert row[0] == "4"
    p50, p99, ratio, ratio_in_step = float(row[1]), float(row[2]), float(row[8]), float(row[10])
    assert 0.0 < p50 <= p99 and ratio > 0.0 and ratio_in_step >= 1.0   # the step contains its own solves


def test_bench_osqp_equilibration_tiny():
    out = _run("bench_osqp_equilibration.py", "--count", "4", "--steps", "5", "--repeats", "1")
    assert "20 QPs" in out.splitlines()[0]
    rows = _rows_after(out, "way")
    assert [" ".join(r[:-10]) for r in rows] == ["osqp scaling", "fixed"]
    for r in rows:
        figures = [float(v) for v in r[-10:]]
        assert all(f >= 0.0 for f in figures) and figures[9] == 0   # no unfinished solve on 20 QPs
        assert figures[8] < 0.5                                      # the command near the exact optimum


def test_bench_env_tiny():
    out = _run("bench_env.py", "--sizes", "4", "--steps", "5", "--repeats", "1", "--shield")
    _header_lines_present(out)
    head, rows = _table(out)
    assert head[0] == "N" and [r[0] for r in rows] == ["4"]
    assert float(rows[0][1]) > 0 and float(rows[0][4]) == pytest.approx(4 * float(rows[0][1]), rel=0.01)


def test_bench_large_runs_tiny():
    out = _run("bench_large_runs.py", "--scenarios", "circle-4")
    _header_lines_present(out)
    header, rows = _table(out)
    assert header[:3] == ["scenario", "wall [min]", "peak memory [GB]"] and len(rows) == 1
    row = dict(zip(header, rows[0]))
    assert row["scenario"] == "circle-4" and row["LoS pairs"] == "0" and row["arrived"] == "1.000"
    assert 0.05 < float(row["peak memory [GB]"]) < 4.0   # the child's own peak, read by wait4
