"""The kernels package drops its numba caches when any of its sources changes (numba itself checks
only the source of the cached function's own module, and the stages inline the others)."""

import shutil
from pathlib import Path

import safety_filter.kernels as kernels


def test_caches_are_dropped_when_a_source_changes_and_kept_otherwise(tmp_path):
    here = Path(kernels.__file__).parent
    for m in kernels._MODULES:
        shutil.copy(here / f"{m}.py", tmp_path / f"{m}.py")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    (cache / "rows.uav_rows-1.py311.nbi").write_bytes(b"stale")
    kernels._drop_stale_caches(tmp_path)  # no digest yet: the caches cannot be trusted
    assert not list(cache.glob("*.nbi")) and (cache / "kernels.sources").is_file()
    (cache / "rows.uav_rows-1.py311.nbi").write_bytes(b"fresh")
    (cache / "rows.uav_rows-1.py311.1.nbc").write_bytes(b"fresh")
    kernels._drop_stale_caches(tmp_path)  # same sources: kept
    assert len(list(cache.glob("*.nb?"))) == 2
    with open(tmp_path / "barrier.py", "a", encoding="utf-8") as f:
        f.write("\n# an edit of an inlined helper\n")
    kernels._drop_stale_caches(tmp_path)
    assert not list(cache.glob("*.nb?"))
