"""The README's "Adding a method" example: the file and the command it gives, exactly, run."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_section(title: str) -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return text.split(f"### {title}\n", 1)[1].split("\n## ", 1)[0]


@pytest.mark.slow
def test_the_readme_method_flies_through_compare_in_a_process_pool(tmp_path):
    section = readme_section("Adding a method")
    (code,) = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(code.splitlines()) <= 32, "the README promises a short example"
    (tmp_path / "mymethods.py").write_text(code, encoding="utf-8")
    command = re.search(r"`PYTHONPATH=\. (fieldctl compare [^`]+)`", section.replace("\n", " ")).group(1)
    args = shlex.split(command)
    assert "--workers" in args and "mymethods:social" in args[args.index("--methods") + 1]
    env = dict(os.environ, PYTHONPATH=str(tmp_path), MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, "-m", "fieldctl.cli", *args[1:], "--no-progress"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    table = (tmp_path / "runs" / "mine" / "table.md").read_text(encoding="utf-8")
    row = next(line for line in table.splitlines() if line.startswith("| mymethods:social |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2] == "0" and cells[3] == "1.00", row  # 0 LoS pairs, every UAV arrived
