"""Every script in examples/ runs headless and writes what it promises, so the examples cannot rot.

Each script is started as a user would start it (a subprocess, ``MPLBACKEND=Agg``, an output
folder on the command line) with a time limit. Scripts added later are picked up automatically;
they must accept an output folder as their first argument and write at least one PNG there.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))

# Shorter flights keep the suite fast; the code path is the one the default run takes.
EXTRA_ARGS = {"paper_experiments.py": ["--only", "paper-exp3", "--t-max", "25"]}
EXPECTED = {
    "paper_experiments.py": ["paper-exp3/field.png", "paper-exp3/trajectories_2d.png",
                             "paper-exp3/trajectories_3d.png", "paper-exp3/speed.png", "paper-exp3/heading.png",
                             "paper-exp3/separation.png", "paper-exp3/bank.png", "paper-exp3/climb_rate.png",
                             "paper-exp3/summary.png"],
    "field_map.py": ["field_paper-exp1.png", "field_paper-exp2.png", "field_paper-exp3.png"],
    "custom_scenario.py": ["trajectories_2d.png", "trajectories_3d.png", "summary.png"],
    "policies.py": ["policy_tracks.png"],
    "policy_shield.py": ["min_separation.png"],
}
TIMEOUT_S = 120


def test_there_are_examples():
    assert len(EXAMPLES) >= 2


@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.name)
def test_example_runs_headless(script, tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, MPLBACKEND="Agg")
    env.pop("DISPLAY", None)
    proc = subprocess.run([sys.executable, str(script), str(out), *EXTRA_ARGS.get(script.name, [])],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, f"{script.name} failed:\n{proc.stdout}\n{proc.stderr}"
    assert "Traceback" not in proc.stderr
    assert proc.stdout.strip(), f"{script.name} printed nothing"
    pngs = sorted(out.rglob("*.png"))
    assert pngs, f"{script.name} wrote no figure into {out}"
    for rel in EXPECTED.get(script.name, []):
        assert (out / rel).is_file(), f"{script.name} did not write {rel}"
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = imread(png)[..., :3]
        assert img.std() > 0.03 and np.mean(np.any(img < 0.9, axis=2)) > 0.01, f"{png} is blank"
    leftovers = [p.name for p in out.rglob(".*")]
    assert not leftovers, f"temporary files left behind: {leftovers}"
