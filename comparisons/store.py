"""The store of record of a sweep: one SQLite row per run, plus atomic exports.

docs/design.md ("Data contracts", "Sweeps"): an embedded SQLite database (Python's own
:mod:`sqlite3`) in the
sweep's directory, one row per run committed in its own transaction, ``results.csv`` exported
from it. A row is identified by (scenario name, scenario digest, method, seed, fingerprint): a
changed scenario file gets a new digest and is run again; the fingerprint
(:func:`comparisons.runner.fingerprint`) names the code that computed the row (fieldctl's and the
numerical packages' versions, a hash of the method's sources and of the simulator's, and the
method's options), so a row computed by other code is never taken for this code's. A repeated
call skips what is stored under the same fingerprint, and the primary key makes a duplicate row
impossible even with two sweeps writing into one directory. Rows of other fingerprints stay in
the store (the history of the directory); the export picks the rows of the current call.

Schema 2 added the fingerprint. A schema-1 store is migrated in place when opened: its rows get
the empty fingerprint, which no code has, so a sweep treats them as stale and recomputes them
(:attr:`ResultStore.migrated_rows` says how many were migrated by this open).

Each row carries its provenance: the scenario digest (:meth:`Scenario.digest`), the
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
SCHEMA_VERSION = 2

NO_FINGERPRINT = ""
"""The fingerprint of a row stored without one (migrated from schema 1, or written by a caller
that does not fingerprint its rows): no code has it, so a sweep never reuses such a row."""

_RUNS_TABLE = """
CREATE TABLE runs (
    scenario         TEXT    NOT NULL,
    scenario_digest  TEXT    NOT NULL,
    method           TEXT    NOT NULL,
    seed             INTEGER NOT NULL,
    fingerprint      TEXT    NOT NULL DEFAULT '',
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
    fingerprint_parts TEXT,
    PRIMARY KEY (scenario, scenario_digest, method, seed, fingerprint)
)
"""

_V1_COLUMNS = ("scenario", "scenario_digest", "method", "seed", "error", "metrics", "fieldctl_version",
               "numpy_version", "scipy_version", "casadi_version", "osqp_version", "python_version", "host",
               "finished_at", "versions")
"""The columns of a schema-1 ``runs`` table (copied by the migration)."""

PROVENANCE_FIELDS = ("fieldctl_version", "numpy_version", "scipy_version", "casadi_version",
                     "osqp_version", "python_version", "host", "finished_at", "versions", "fingerprint_parts")
"""Provenance columns; ``versions`` is a JSON object of every numerical package's version
(also qpsolvers, daqp, control, distributed), so solver versions are on record even for
packages without a column of their own; ``fingerprint_parts`` the JSON object the row's
fingerprint is the hash of (None for a row without fingerprint)."""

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
    """One run's row: its identity, its metrics (flat dict, NaN allowed), its provenance and the
    fingerprint of the code that computed it (:data:`NO_FINGERPRINT` for none)."""

    scenario: str
    scenario_digest: str
    method: str
    seed: int
    metrics: dict
    provenance: dict = field(default_factory=dict)
    fingerprint: str = NO_FINGERPRINT

    @property
    def key(self) -> tuple[str, str, str, int]:
        """The run: (scenario, digest, method, seed), whatever code computed it."""
        return (self.scenario, self.scenario_digest, self.method, int(self.seed))

    @property
    def store_key(self) -> tuple[str, str, str, int, str]:
        """The row: :attr:`key` and the fingerprint (the store's primary key)."""
        return (*self.key, self.fingerprint)


class ResultStore:
    """The SQLite store of one sweep directory.

    Parameters
    ----------
    path : Path
        The database file (created with its schema if missing; a schema-1 store is migrated).

    Attributes
    ----------
    migrated_rows : int
        Rows this open migrated from schema 1 (0 if there was nothing to migrate); they have
        :data:`NO_FINGERPRINT`.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.migrated_rows = 0
        self._conn = sqlite3.connect(self.path, timeout=60.0)
        try:
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._conn.execute("PRAGMA synchronous=NORMAL")
            self._open_schema()
        except BaseException:
            self._conn.close()
            raise

    def _open_schema(self) -> None:
        """Create the schema, or check it, migrating schema 1, in one write transaction (two
        processes opening one new or old store do it once)."""
        conn = self._conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if "meta" not in tables:
                conn.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
                conn.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            if "runs" not in tables:
                conn.execute(_RUNS_TABLE)
            found = conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0]
            if found == "1" and "runs" in tables:
                cols = ", ".join(_V1_COLUMNS)
                conn.execute("ALTER TABLE runs RENAME TO runs_v1")
                conn.execute(_RUNS_TABLE)
                conn.execute(f"INSERT INTO runs ({cols}, fingerprint) SELECT {cols}, ? FROM runs_v1", (NO_FINGERPRINT,))
                self.migrated_rows = int(conn.execute("SELECT COUNT(*) FROM runs_v1").fetchone()[0])
                conn.execute("DROP TABLE runs_v1")
                conn.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION),))
                found = str(SCHEMA_VERSION)
            if found != str(SCHEMA_VERSION):
                raise ValueError(f"{self.path}: a result store of schema version {found}; this fieldctl writes "
                                 f"version {SCHEMA_VERSION}: use a new output directory")
            conn.commit()
        except BaseException:
            conn.rollback()
            raise

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> "ResultStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def done_keys(self) -> set[tuple[str, str, str, int]]:
        """Identities (:attr:`RunRecord.key`) of every stored run, whatever its fingerprint."""
        cur = self._conn.execute("SELECT scenario, scenario_digest, method, seed FROM runs")
        return {(s, d, m, int(k)) for s, d, m, k in cur}

    def stored_fingerprints(self) -> dict[tuple[str, str, str, int], dict[str, tuple[str | None, dict | None]]]:
        """Per stored run (:attr:`RunRecord.key`), its rows: fingerprint -> (error text or None,
        the fingerprint's parts or None)."""
        out: dict = {}
        cur = self._conn.execute("SELECT scenario, scenario_digest, method, seed, fingerprint, error, "
                                 "fingerprint_parts FROM runs")
        for s, d, m, k, fp, err, parts in cur:
            out.setdefault((s, d, m, int(k)), {})[fp] = (err, json.loads(parts) if parts else None)
        return out

    def insert(self, record: RunRecord, replace: bool = False) -> bool:
        """Store one row in its own transaction; False if that row (:attr:`RunRecord.store_key`)
        was stored already, unless ``replace``, which overwrites it.

        The metrics go in as JSON with NaN as ``null`` (:func:`comparisons.metrics.to_jsonable`);
        Python's float repr round-trips exactly, so an export reproduces the computed numbers.
        """
        prov = {k: record.provenance.get(k) for k in PROVENANCE_FIELDS}
        if not prov["finished_at"]:
            prov["finished_at"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        if isinstance(prov["fingerprint_parts"], dict):
            prov["fingerprint_parts"] = json.dumps(prov["fingerprint_parts"], sort_keys=True)
        metrics_json = json.dumps(to_jsonable(record.metrics), allow_nan=False)
        columns = ("scenario", "scenario_digest", "method", "seed", "fingerprint", "error", "metrics",
                   *PROVENANCE_FIELDS)
        with self._conn:
            cur = self._conn.execute(
                f"INSERT OR {'REPLACE' if replace else 'IGNORE'} INTO runs ({', '.join(columns)}) "
                f"VALUES ({', '.join('?' * len(columns))})",
                (record.scenario, record.scenario_digest, record.method, int(record.seed), record.fingerprint,
                 record.metrics.get("error"), metrics_json, *(prov[k] for k in PROVENANCE_FIELDS)))
        return cur.rowcount == 1

    def records(self) -> list[RunRecord]:
        """Every stored row, in the order of its identity and fingerprint."""
        cur = self._conn.execute(
            f"SELECT scenario, scenario_digest, method, seed, fingerprint, metrics, {', '.join(PROVENANCE_FIELDS)} "
            "FROM runs ORDER BY scenario, scenario_digest, method, seed, fingerprint")
        out = []
        for row in cur:
            s, d, m, k, fp, mj, *prov = row
            out.append(RunRecord(s, d, m, int(k), from_jsonable(json.loads(mj)), dict(zip(PROVENANCE_FIELDS, prov)),
                                 fp))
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


__all__ = ["ResultStore", "RunRecord", "STORE_NAME", "NO_FINGERPRINT", "SCHEMA_VERSION", "provenance",
           "software_versions", "machine_info",
           "count_rows", "atomic_write_text", "write_csv_atomic", "read_csv", "format_cell"]
