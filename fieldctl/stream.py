"""Streamed run output: the trajectory and the filter record written in chunks as the run goes,
and the safety filter's figures accumulated step by step (:class:`FilterTally`).

A :class:`RunFiles` is a *sink* (the protocol of :class:`fieldctl.simulator.Simulator`'s
``sink``): the simulator hands it every logged step's rows (:meth:`RunFiles.log`) and every
filter step's report (:meth:`RunFiles.filter`); it buffers some 65,536 rows and writes them out,
so a run of any length holds one chunk of its trajectory in memory, not the whole table. The
files are written under a temporary name in the run folder and renamed into place when the run
ends (:meth:`RunFiles.close`, :func:`os.replace`, atomic on POSIX), as every other output
(:mod:`fieldctl.output`): an interrupted or failed run (:meth:`RunFiles.abort`) leaves no
half-written file, only the previous run's file or none.

Formats: ``"parquet"`` (the default of ``fieldctl run``) writes ``trajectory.parquet`` and
``filter.parquet`` with pyarrow's ``ParquetWriter`` (one row group per chunk), the columns and
dtypes of :data:`fieldctl.output.TRAJECTORY_DTYPES` (the values at full precision), and the
run's metadata as the schema's key-value metadata (:func:`run_metadata`: scenario name and hash,
method, seed, package versions, under ``fieldctl.*`` keys); ``"csv"`` writes ``trajectory.csv``
and ``filter.csv``, byte for byte the files of :func:`fieldctl.output.write_trajectory_csv` and
:func:`fieldctl.output.write_filter_csv`. Writing one format removes the other format's file of
the same table, so a folder never holds two trajectories of different runs.
``fieldctl run`` hands its sink to :func:`comparisons.runner.run_one` (``sink=``), which passes
it to the simulator of the method's run (not to the reference run's).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .output import (FILTER_COLUMNS, FILTER_CSV_FMT, TRAJECTORY_COLUMNS, TRAJECTORY_CSV_FMT, TRAJECTORY_DTYPES, _umask,
                     filter_rows, trajectory_rows)

FORMATS = ("parquet", "csv")
"""The formats of :class:`RunFiles` (``fieldctl run --format``); the first is the default."""

CHUNK_ROWS = 1 << 16
"""Rows buffered before a chunk is written (one Parquet row group)."""

METADATA_PREFIX = "fieldctl."

_VERSION_PACKAGES = ("fieldctl", "numpy", "scipy", "pandas", "pyarrow", "casadi", "osqp", "numba")


def _version(name: str) -> str:
    import importlib.metadata

    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def run_metadata(scenario, method: str, seed: int) -> dict[str, str]:
    """The run's metadata as the Parquet files carry it (keys without the ``fieldctl.`` prefix):
    ``scenario`` (name), ``scenario_hash`` (:meth:`Scenario.digest
    <fieldctl.scenario.Scenario.digest>`), ``method``, ``seed``, ``versions`` (a JSON object of
    the installed versions of fieldctl, python and the numerical and table packages)."""
    import platform

    versions = {p: _version(p) for p in _VERSION_PACKAGES} | {"python": platform.python_version()}
    return {"scenario": str(scenario.name), "scenario_hash": scenario.digest(), "method": str(method),
            "seed": str(int(seed)), "versions": json.dumps(versions, sort_keys=True)}


def read_metadata(path) -> dict[str, str]:
    """The ``fieldctl.*`` key-value metadata of a Parquet file written by :class:`RunFiles`,
    without the prefix ({} for a file without it)."""
    import pyarrow.parquet as pq

    meta = pq.read_schema(path).metadata or {}
    out = {}
    for k, v in meta.items():
        key = k.decode("utf-8", "replace")
        if key.startswith(METADATA_PREFIX):
            out[key[len(METADATA_PREFIX):]] = v.decode("utf-8", "replace")
    return out


class _TableFile:
    """One table written in chunks to a temporary file, renamed into place by :meth:`commit`."""

    def __init__(self, path: Path, fmt: str, names, dtypes: dict, csv_fmt, metadata: dict[str, str]):
        self.path, self.format, self.names = Path(path), fmt, tuple(names)
        self.dtypes, self.csv_fmt, self.metadata = dtypes, csv_fmt, metadata
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for stale in self.path.parent.glob(f".{self.path.name}.*.tmp"):
            stale.unlink(missing_ok=True)
        fd, self.tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        self.fh = os.fdopen(fd, "wb")
        self.writer = None
        if fmt == "parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            types = {"float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_()}
            schema = pa.schema([(c, types[dtypes[c]]) for c in self.names])
            schema = schema.with_metadata({METADATA_PREFIX + k: v for k, v in metadata.items()})
            self.schema = schema
            self.writer = pq.ParquetWriter(self.fh, schema)
        else:
            self.fh.write((",".join(self.names) + "\n").encode())

    def write(self, columns: dict[str, np.ndarray]) -> None:
        if not len(columns[self.names[0]]):
            return
        if self.writer is not None:
            import pyarrow as pa

            arrays = [pa.array(np.asarray(columns[c], dtype=self.dtypes[c])) for c in self.names]
            self.writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))
        else:
            import io

            buf = io.StringIO()
            table = np.column_stack([np.asarray(columns[c], float) for c in self.names])
            np.savetxt(buf, table, delimiter=",", fmt=self.csv_fmt)
            self.fh.write(buf.getvalue().replace(",nan", ",").encode())

    def commit(self) -> Path:
        try:
            if self.writer is not None:
                self.writer.close()
            self.fh.flush()
            os.fsync(self.fh.fileno())
            self.fh.close()
            os.chmod(self.tmp, 0o666 & ~_umask())  # mkstemp makes it private; results are for sharing
            os.replace(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise
        return self.path

    def abort(self) -> None:
        try:
            if self.writer is not None:
                with contextlib.suppress(Exception):
                    self.writer.close()
            with contextlib.suppress(Exception):
                self.fh.close()
        finally:
            if os.path.exists(self.tmp):
                os.unlink(self.tmp)


class RunFiles:
    """The sink of ``fieldctl run``: ``trajectory.<format>`` and, for a filtered method,
    ``filter.<format>`` in ``folder``, streamed in chunks (see the module docstring).

    Parameters
    ----------
    folder : path
        The run folder (created when missing).
    format : {"parquet", "csv"}
    metadata : dict of str, optional
        The Parquet files' key-value metadata (:func:`run_metadata`), stored under ``fieldctl.*``.
    keep_filter_reports : bool
        Tell the simulator to keep the filter's per-step arrays in the log as well
        (``RunLog.filter_reports``; the figures need them); False (the default) keeps only their
        running figures (``RunLog.filter_summary``, :class:`FilterTally`).
    keep_log : bool
        Tell :func:`comparisons.runner.run_one` to keep the run's full-resolution log (the
        figures need it); False (the default) has the metrics judged as the run streams
        (``stream_metrics``: :class:`comparisons.metrics.track.TrackMetrics`), the log holding a
        thinned copy of the rows. (:func:`fieldctl.simulator.simulate` itself keeps every row
        unless it is handed a ``track``.)
    chunk_rows : int
        Rows buffered before a chunk is written.

    Attributes
    ----------
    written : list of str
        The names of the files committed by :meth:`close`.
    """

    def __init__(self, folder, format: str = "parquet", metadata: dict[str, str] | None = None, *,
                 keep_filter_reports: bool = False, keep_log: bool = False, chunk_rows: int = CHUNK_ROWS):
        if format not in FORMATS:
            raise ValueError(f"format {format!r}: expected one of {', '.join(FORMATS)}")
        self.folder, self.format = Path(folder), format
        self.metadata = dict(metadata or {})
        self.keep_filter_reports = bool(keep_filter_reports)
        self.keep_log = bool(keep_log)
        self.chunk_rows = max(1, int(chunk_rows))
        self.written: list[str] = []
        self._traj: _TableFile | None = None
        self._filt: _TableFile | None = None
        self._tbuf: list = []
        self._fbuf: list = []
        self._trows = self._frows = 0
        self._families: tuple = ()
        self._dt = 0.0
        self._n = 0
        self._closed = False

    def _other(self, name: str) -> Path:
        other = "csv" if self.format == "parquet" else "parquet"
        return self.folder / f"{name}.{other}"

    # -- the sink protocol -------------------------------------------------------------------
    def start(self, scenario, n: int, families: tuple, filtered: bool) -> None:
        """Open the files (the simulator calls it before the first step)."""
        self._n, self._dt = int(n), float(scenario.simulation.dt)
        self._families = tuple(families)
        fmt = self.format
        self._traj = _TableFile(self.folder / f"trajectory.{fmt}", fmt, TRAJECTORY_COLUMNS, TRAJECTORY_DTYPES,
                                TRAJECTORY_CSV_FMT, self.metadata)
        if filtered:
            names = list(FILTER_COLUMNS) + [p + f for p in ("active_", "relaxed_") for f in self._families]
            dtypes = {"t": "float64", "uav": "int64", "intervened": "bool", "infeasible": "bool",
                      "fallback": "bool", "slack": "float64", "change": "float64",
                      **{c: "bool" for c in names[len(FILTER_COLUMNS):]}}
            csv_fmt = FILTER_CSV_FMT + ["%d"] * (len(names) - len(FILTER_COLUMNS))
            self._filt = _TableFile(self.folder / f"filter.{fmt}", fmt, names, dtypes, csv_fmt, self.metadata)

    def log(self, t: float, state: np.ndarray, controls: np.ndarray, arrival_time: np.ndarray) -> None:
        """One logged step: the time, the (N, 6) states, the flown (N, 3) controls, the arrival
        times so far (NaN: not arrived)."""
        arrived = np.isfinite(arrival_time) & (arrival_time <= t + 1e-9)
        self._tbuf.append((t, np.array(state, float), np.array(controls, float), arrived))
        self._trows += len(state)
        if self._trows >= self.chunk_rows:
            self._flush_trajectory()

    def filter(self, step: int, report, change: np.ndarray) -> None:
        """One filter step (step index ``step``, at ``step * dt``): its report and the change
        ``|u - u_ref|`` (N,)."""
        if self._filt is None:
            return
        n, fams = self._n, self._families
        cols = [np.asarray(getattr(report, c), float) for c in FILTER_COLUMNS[2:5]]
        cols += [np.asarray(report.slack, float), np.asarray(change, float)]
        if fams:
            for key in ("active", "relaxed_family"):
                a = getattr(report, key, None)
                a = None if a is None else np.asarray(a, bool)
                if a is None or a.shape != (n, len(fams)):  # not reported this step: written as False
                    a = np.zeros((n, len(fams)), bool)
                cols += list(a.T.astype(float))
        self._fbuf.append((step, cols))
        self._frows += n
        if self._frows >= self.chunk_rows:
            self._flush_filter()

    def close(self, log=None) -> list[str]:
        """The run ended (also with a recorded error): write what is buffered and rename the
        files into place, removing the other format's files. Returns their names."""
        if self._closed:
            return self.written
        self._closed = True
        try:
            self._flush_trajectory()
            self._flush_filter()
        except BaseException:
            self.abort()
            raise
        for name, table in (("trajectory", self._traj), ("filter", self._filt)):
            if table is not None:
                table.commit()
                self._other(name).unlink(missing_ok=True)
                self.written.append(table.path.name)
        if self._filt is None:  # never a stale record of an earlier run beside this one
            for f in ("parquet", "csv"):
                (self.folder / f"filter.{f}").unlink(missing_ok=True)
        return self.written

    def abort(self) -> None:
        """The run failed: remove the temporary files; the folder keeps what it had."""
        self._closed = True
        self._tbuf, self._fbuf = [], []
        for table in (self._traj, self._filt):
            if table is not None:
                table.abort()

    # -- chunks ------------------------------------------------------------------------------
    def _flush_trajectory(self) -> None:
        if not self._tbuf or self._traj is None:
            return
        t = np.array([b[0] for b in self._tbuf])
        states = np.stack([b[1] for b in self._tbuf])
        controls = np.stack([b[2] for b in self._tbuf])
        arrived = np.stack([b[3] for b in self._tbuf])
        self._tbuf, self._trows = [], 0
        self._traj.write(trajectory_rows(t, states, controls, arrived))

    def _flush_filter(self) -> None:
        if not self._fbuf or self._filt is None:
            return
        steps = np.array([b[0] for b in self._fbuf])
        cols = [np.stack([b[1][j] for b in self._fbuf]) for j in range(len(self._fbuf[0][1]))]
        self._fbuf, self._frows = [], 0
        self._filt.write(dict(zip(self._filt.names, filter_rows(steps * self._dt, self._n, cols))))


# --------------------------------------------------------------------------------------------
# a large sample kept on disk, with its exact percentiles
def _order_keys(values: np.ndarray) -> np.ndarray:
    """uint64 keys of float64 values in the order of the values (-0.0 before 0.0; no NaN)."""
    bits = np.ascontiguousarray(values, float).view(np.uint64)
    return np.where(bits >> np.uint64(63), ~bits, bits | np.uint64(1 << 63))


def _linear_quantile(n: int, q: float, order_pair) -> float:
    """numpy's ``percentile(a, q)`` (method ``"linear"``) of a sample of ``n`` values, from
    ``order_pair(k)``, the k-th and (k+1)-th smallest values (0-based; the k-th twice for the
    last), with numpy's own arithmetic: the virtual
    index ``(n - 1) q / 100`` and its ``lerp``, which interpolates from the upper value when the
    weight is at least 1/2 (so that equal neighbours give that value exactly)."""
    virtual = (n - 1) * float(np.true_divide(q, 100))
    prev = int(min(max(np.floor(virtual), 0), n - 1))
    nxt = min(prev + 1, n - 1)
    t = virtual - prev
    a, b = order_pair(prev)
    if nxt == prev:
        b = a
    diff = b - a
    return b - diff * (1.0 - t) if t >= 0.5 else a + diff * t


def _from_order_key(key) -> float:
    """The float64 value of an order key of :func:`_order_keys`."""
    bits = np.array([key], np.uint64)
    bits = np.where(bits >> np.uint64(63), bits & ~np.uint64(1 << 63), ~bits)
    return float(bits.view(float)[0])


class SpilledSample:
    """A one-dimensional float sample appended as it comes and kept in an anonymous temporary
    file (8 bytes per value on disk; a buffer of some :data:`CHUNK_ROWS` values in memory), with
    its exact percentiles and mean: what :class:`FilterTally` keeps of the filter's solve times and
    changes, one value per UAV-step, so that a long run of a large swarm does not hold them.

    :meth:`percentile` equals :func:`numpy.percentile` (method ``"linear"``) of the finite values
    to the bit: the two order statistics it interpolates are found by a radix selection over the
    file (a few passes, each reading it in blocks). :meth:`mean` is a running sum over the blocks,
    equal to :func:`numpy.mean` up to rounding. :meth:`values` reads the whole sample back.
    """

    BLOCK = 1 << 20

    def __init__(self):
        import tempfile

        self._file = tempfile.TemporaryFile()
        self._buf: list = []
        self._buffered = 0
        self.size = 0  # values appended
        self.finite = 0  # finite values among them

    def append(self, values) -> None:
        """Append the values of the 1-D array ``values``."""
        v = np.asarray(values, float).ravel()
        if not v.size:
            return
        self._buf.append(v.copy())
        self._buffered += v.size
        self.size += v.size
        self.finite += int(np.count_nonzero(np.isfinite(v)))
        if self._buffered >= CHUNK_ROWS:
            self._flush()

    def __len__(self) -> int:
        return self.size

    def _flush(self) -> None:
        if self._buf:
            self._file.seek(0, os.SEEK_END)
            self._file.write(np.concatenate(self._buf).data)
            self._buf, self._buffered = [], 0

    def blocks(self):
        """The sample in order, in blocks of at most :attr:`BLOCK` values."""
        self._flush()
        f = self._file
        f.seek(0)
        while True:
            raw = f.read(self.BLOCK * 8)
            if not raw:
                return
            yield np.frombuffer(raw, float)

    def values(self) -> np.ndarray:
        """The whole sample, in the order appended (in memory)."""
        parts = list(self.blocks())
        return np.concatenate(parts) if parts else np.zeros(0)

    def mean(self) -> float:
        """Mean of the finite values (NaN if none)."""
        if not self.finite:
            return float("nan")
        total = 0.0
        for b in self.blocks():
            total += float(np.sum(b[np.isfinite(b)]))
        return total / self.finite

    def _order_pair(self, k: int) -> tuple[float, float]:
        """The k-th and (k+1)-th smallest finite values (0-based; the k-th twice when it is the
        largest), by 16-bit digits of their order keys: four passes for the k-th, and one more for
        the next only when the k-th value is not repeated beyond it."""
        prefix, shift, rank = np.uint64(0), 64, int(k)  # the digits found so far, the bits left, the rank in them
        while shift > 0:
            shift -= 16
            counts = np.zeros(1 << 16, np.int64)
            for b in self.blocks():
                key = _order_keys(b[np.isfinite(b)])
                if shift < 48:
                    key = key[(key >> np.uint64(shift + 16)) == prefix]
                counts += np.bincount(((key >> np.uint64(shift)) & np.uint64(0xFFFF)).astype(np.intp),
                                      minlength=1 << 16)
            cum = np.cumsum(counts)
            digit = int(np.searchsorted(cum, rank, side="right"))
            rank -= int(cum[digit - 1]) if digit else 0
            prefix = (prefix << np.uint64(16)) | np.uint64(digit)
        value = _from_order_key(prefix)
        if rank + 1 < counts[digit] or k + 1 >= self.finite:   # the next one is the same value (or none)
            return value, value
        above = [key[key > prefix].min() for key in (_order_keys(b[np.isfinite(b)]) for b in self.blocks())
                 if (key > prefix).any()]
        return value, _from_order_key(min(above))

    def percentile(self, q: float) -> float:
        """:func:`numpy.percentile` of the finite values (method ``"linear"``), exactly; NaN if none."""
        if not self.finite:
            return float("nan")
        return _linear_quantile(self.finite, q, self._order_pair)

    def close(self) -> None:
        self._file.close()


# --------------------------------------------------------------------------------------------
# the safety filter's figures, accumulated step by step
_FLAG_KEYS = ("intervened", "infeasible", "inaccurate", "fallback", "barrier_relaxed", "outside_safe_set",
              "certified_relaxed")
_SUM_KEYS = ("rows_dropped", "one_way_rows")


class FilterTally:
    """The running figures of the safety filter's reports over the flying UAV-steps, what
    :mod:`comparisons.metrics` computes from ``RunLog.filter_reports``, without the (steps, N)
    arrays: per report flag a count, per integer report a sum, the largest finite slack, the
    per-family activity counts, and the two distributions whose percentiles the metrics take (the
    positive solve times and the changes ``|u - u_ref|``, one float each per flying UAV-step,
    kept on disk: :class:`SpilledSample`).

    :meth:`summary` gives the dict ``RunLog.filter_summary`` holds:
    ``steps``, ``counts`` (flag -> int), ``sums`` (int report -> int, None for a report that
    carried no array), ``slack_max`` (float or None), ``solve_time_s`` and ``change``
    (:class:`SpilledSample`, in step then UAV order), ``family_rows`` (flying UAV-steps counted
    for the shares, None when the filter did not report its families at every step), ``active``
    and ``relaxed_family`` ((F,) counts) and ``families``.
    """

    def __init__(self, n: int, families: tuple):
        self.n, self.families = n, tuple(families)
        self.steps = 0
        self.counts = dict.fromkeys(_FLAG_KEYS, 0)
        self.sums: dict = dict.fromkeys(_SUM_KEYS, 0)
        self.slack_max = None
        self._solve = SpilledSample()
        self._change = SpilledSample()
        self.family_ok = bool(self.families)
        self.family_rows = 0
        self.fam = {k: np.zeros(len(self.families), np.int64) for k in ("active", "relaxed_family")}

    def add(self, report, change: np.ndarray, members) -> None:
        """One filter step; ``members`` indexes the UAVs flying (None: all)."""
        self.steps += 1

        def take(a):
            a = np.asarray(a)
            return a if members is None else a[members]

        for k in _FLAG_KEYS:
            self.counts[k] += int(np.count_nonzero(take(getattr(report, k))))
        for k in _SUM_KEYS:
            s = take(getattr(report, k))
            if s.dtype == object or self.sums[k] is None:
                self.sums[k] = None
            else:
                self.sums[k] += int(np.sum(s, dtype=np.int64))
        s = take(report.slack).astype(float)
        s = s[np.isfinite(s)]
        if s.size:
            m = s.max()
            self.slack_max = m if self.slack_max is None or m > self.slack_max else self.slack_max
        st = take(report.solve_time_s).astype(float)
        self._solve.append(st[np.isfinite(st) & (st > 0.0)])
        self._change.append(take(change).astype(float))
        if self.family_ok:
            rows = 0
            for k in self.fam:
                a = getattr(report, k, None)
                if a is None:
                    self.family_ok = False
                    return
                a = np.asarray(a, bool)
                if a.shape != (self.n, len(self.families)):
                    self.family_ok = False
                    return
                a = a if members is None else a[members]
                self.fam[k] += a.sum(axis=0, dtype=np.int64)
                rows = len(a)
            self.family_rows += rows

    def summary(self) -> dict:
        return {"steps": self.steps, "counts": dict(self.counts), "sums": dict(self.sums),
                "slack_max": None if self.slack_max is None else float(self.slack_max),
                "solve_time_s": self._solve, "change": self._change,
                "family_rows": self.family_rows if self.family_ok else None,
                "active": self.fam["active"].copy(), "relaxed_family": self.fam["relaxed_family"].copy(),
                "families": self.families}


__all__ = ["FORMATS", "RunFiles", "FilterTally", "SpilledSample", "run_metadata", "read_metadata"]
