"""The store of record of a sweep: one SQLite row per run, plus atomic exports.

DESIGN.md ("Data contracts"): an embedded SQLite database (Python's own :mod:`sqlite3`) in the
sweep's directory, one row per run committed in its own transaction, ``results.csv`` exported
from it. A run is identified by (scenario name, scenario digest, method, seed): a changed
scenario file gets a new digest and is run again, a repeated call skips what is stored, and the
primary key makes a duplicate row impossible even with two sweeps writing into one directory.

Each row carries its provenance (issue 5): the scenario digest (:meth:`Scenario.digest`), the
method, the seed, the fieldctl version, the numpy, scipy, casadi (which bundles IPOPT, HiGHS and
CBC) and osqp versions, a JSON record of the other numerical packages' versions, the Python
version of the process that ran it, the host and the UTC time it finished. The store keeps each
run's own numbers; DEP, which needs the ``none`` row, is derived at export.

Only the process that owns the store writes to it; process-pool and Dask workers return rows.
The database runs in WAL mode so that a reader (a progress monitor, a test) never blocks the
writer, and a process killed at any moment leaves every committed row intact and no partial one.
"""

from __future__ import annotations

import csv
import datetime as _dt
import functools
import importlib.metadata
import io
import json
import math
import os
import platform
import socket
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

from fieldctl.output import atomic_write_text

from .metrics import STRING_KEYS, from_jsonable, to_jsonable

STORE_NAME = "results.sqlite"
SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    scenario         TEXT    NOT NULL,
    scenario_digest  TEXT    NOT NULL,
    method           TEXT    NOT NULL,
    seed             INTEGER NOT NULL,
    error            TEXT,
    metrics          TEXT    NOT NULL,
    fieldctl_version TEXT,
    numpy_version    TEXT,
    scipy_version    TEXT,
    casadi_version   TEXT,
    osqp_version     TEXT,
    python_version   TEXT,
    host             TEXT,
    finished_at      TEXT    NOT NULL,
    versions         TEXT,
    PRIMARY KEY (scenario, scenario_digest, method, seed)
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""

PROVENANCE_FIELDS = ("fieldctl_version", "numpy_version", "scipy_version", "casadi_version",
                     "osqp_version", "python_version", "host", "finished_at", "versions")
"""Provenance columns; ``versions`` is a JSON object of every numerical package's version
(also qpsolvers, daqp, control, distributed), so solver versions are on record even for
packages without a column of their own."""

OTHER_PACKAGES = ("qpsolvers", "daqp", "control", "distributed")


@functools.lru_cache(maxsize=None)
def _version(package: str) -> str:
    """Installed version of a distribution, read from its metadata (nothing is imported)."""
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def software_versions() -> dict[str, str]:
    """Versions of fieldctl and the numerical packages in this process."""
    return {
        "fieldctl_version": _version("fieldctl"),
        "numpy_version": _version("numpy"),
        "scipy_version": _version("scipy"),
        "casadi_version": _version("casadi"),
        "osqp_version": _version("osqp"),
        "python_version": platform.python_version(),
    }


def provenance() -> dict[str, str]:
    """Provenance of a run finished now in this process (versions, host, UTC time)."""
    versions = software_versions()
    every = {k.removesuffix("_version"): v for k, v in versions.items()} | {p: _version(p) for p in OTHER_PACKAGES}
    return versions | {
        "host": socket.gethostname(),
        "finished_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "versions": json.dumps(every, sort_keys=True),
    }


def machine_info() -> dict[str, str]:
    """The machine a table was made on: CPU model, logical CPU count, OS, Python."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu or platform.machine(), "logical_cpus": str(os.cpu_count()),
            "os": platform.platform(), "python": platform.python_version()}


@dataclass
class RunRecord:
    """One run's row: its identity, its metrics (flat dict, NaN allowed) and its provenance."""

    scenario: str
    scenario_digest: str
    method: str
    seed: int
    metrics: dict
    provenance: dict = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.scenario, self.scenario_digest, self.method, int(self.seed))


class ResultStore:
    """The SQLite store of one sweep directory.

    Parameters
    ----------
    path : Path
        The database file (created with its schema if missing).
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._conn = sqlite3.connect(self.path, timeout=60.0)
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA synchronous=NORMAL")
        with self._conn:
            self._conn.executescript(_SCHEMA)
            self._conn.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        found = self._conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0]
        if found != str(SCHEMA_VERSION):
            self._conn.close()
            raise ValueError(f"{self.path}: a result store of schema version {found}; this fieldctl writes "
                             f"version {SCHEMA_VERSION}: use a new output directory")

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> "ResultStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def done_keys(self) -> set[tuple[str, str, str, int]]:
        """Identities of every stored run."""
        cur = self._conn.execute("SELECT scenario, scenario_digest, method, seed FROM runs")
        return {(s, d, m, int(k)) for s, d, m, k in cur}

    def insert(self, record: RunRecord) -> bool:
        """Store one run in its own transaction; False if that run was stored already.

        The metrics go in as JSON with NaN as ``null`` (:func:`comparisons.metrics.to_jsonable`);
        Python's float repr round-trips exactly, so an export reproduces the computed numbers.
        """
        prov = {k: record.provenance.get(k) for k in PROVENANCE_FIELDS}
        if not prov["finished_at"]:
            prov["finished_at"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        metrics_json = json.dumps(to_jsonable(record.metrics), allow_nan=False)
        with self._conn:
            cur = self._conn.execute(
                "INSERT OR IGNORE INTO runs VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (record.scenario, record.scenario_digest, record.method, int(record.seed),
                 record.metrics.get("error"), metrics_json, *(prov[k] for k in PROVENANCE_FIELDS)))
        return cur.rowcount == 1

    def records(self) -> list[RunRecord]:
        """Every stored run, in the order of its identity."""
        cur = self._conn.execute(
            f"SELECT scenario, scenario_digest, method, seed, metrics, {', '.join(PROVENANCE_FIELDS)} "
            "FROM runs ORDER BY scenario, scenario_digest, method, seed")
        out = []
        for row in cur:
            s, d, m, k, mj, *prov = row
            out.append(RunRecord(s, d, m, int(k), from_jsonable(json.loads(mj)), dict(zip(PROVENANCE_FIELDS, prov))))
        return out

    def count(self) -> int:
        return int(self._conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0])


def count_rows(path: Path) -> int:
    """Rows in the store at ``path`` (0 if it or its table does not exist yet), for monitors."""
    path = Path(path)
    if not path.exists():
        return 0
    conn = sqlite3.connect(path, timeout=10.0)
    try:
        return int(conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0])
    except sqlite3.OperationalError:
        return 0
    finally:
        conn.close()


def format_cell(value) -> str:
    """A CSV cell: empty for None and NaN (undefined), ``repr`` for floats (exact round trip)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, float):  # numpy floats too: repr of the Python float, not np.float64(...)
        return "" if math.isnan(value) else repr(float(value))
    return str(value)


def write_csv_atomic(path: Path, columns: list[str], rows: list[dict]) -> Path:
    """Write ``rows`` (dicts) under ``columns`` as CSV, atomically (:func:`atomic_write_text`)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([format_cell(row.get(c)) for c in columns])
    return atomic_write_text(path, buf.getvalue())


TEXT_COLUMNS = ("scenario", "method", "status", *STRING_KEYS)
"""Columns read back as text (empty: None) by :func:`read_csv`; every other cell is a number."""


def read_csv(path: Path) -> tuple[list[str], list[dict]]:
    """Columns and rows of a CSV written by :func:`write_csv_atomic`; numbers parsed, empty
    cells NaN (the :data:`TEXT_COLUMNS` stay text, empty meaning None)."""
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        columns = next(reader)
        rows = []
        for raw in reader:
            row = {}
            for c, v in zip(columns, raw):
                if c in TEXT_COLUMNS:
                    row[c] = v if v != "" else None
                elif v == "":
                    row[c] = float("nan")
                else:
                    try:
                        row[c] = int(v)
                    except ValueError:
                        try:
                            row[c] = float(v)
                        except ValueError:
                            row[c] = v
            rows.append(row)
    return columns, rows


__all__ = ["ResultStore", "RunRecord", "STORE_NAME", "provenance", "software_versions", "machine_info",
           "count_rows", "atomic_write_text", "write_csv_atomic", "read_csv", "format_cell"]
