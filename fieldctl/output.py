"""Run output files, written atomically: ``trajectory.csv``, ``metrics.json``, ``scenario.json``,
and ``filter.csv`` (the safety filter's per-step record) for a filtered method.

Every file is written to a temporary name in the same folder and renamed into place
(:func:`os.replace` is atomic on POSIX), so a reader never sees half a file and an interrupted
run leaves either the old file or the new one, never a torn one.
"""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from .vehicle import CHI, GAMMA, H, N_LOAD, PHI, THRUST, V, X, Y

TRAJECTORY_COLUMNS = ("t", "uav", "x", "y", "h", "V", "gamma", "chi", "phi", "n", "T", "arrived")
"""The columns of a trajectory: the state in the order of :attr:`RunLog.states
<fieldctl.simulator.RunLog.states>` (x, y, h, V, gamma, chi), then the flown controls."""
TRAJECTORY_CSV_FMT = ["%.4f", "%d"] + ["%.10g"] * 9 + ["%d"]
"""``trajectory.csv``'s number formats: mm at 1,000 km, enough to re-judge separation from the file."""

TRAJECTORY_DTYPES = {"t": "float64", "uav": "int64", **{c: "float64" for c in TRAJECTORY_COLUMNS[2:-1]},
                     "arrived": "bool"}
"""The dtype of each ``trajectory.csv`` column (the file writes ``uav`` as an integer and
``arrived`` as 0/1): the columns of :func:`trajectory_columns`, :meth:`RunLog.to_dataframe
<fieldctl.simulator.RunLog.to_dataframe>` and :func:`fieldctl.runs.load_run`."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename (ordinary permissions).

    A temporary file of an earlier writer of the same path that was killed mid-write (the only
    way one survives) is removed first, so an interrupted run leaves nothing behind for long.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in path.parent.glob(f".{path.name}.*.tmp"):
        stale.unlink(missing_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; results are for sharing
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: Path, text: str) -> Path:
    """:func:`atomic_write_bytes` for UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def json_safe(value):
    """NaN and infinities become ``null`` (JSON has no such numbers); numpy scalars become Python ones."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, obj) -> Path:
    text = json.dumps(json_safe(obj), indent=2, sort_keys=False, allow_nan=False)
    return atomic_write_bytes(path, (text + "\n").encode())


def trajectory_columns(log) -> dict[str, np.ndarray]:
    """The columns of ``trajectory.csv``, one row per UAV per logged step (UAV fastest), by name
    in :data:`TRAJECTORY_COLUMNS` order, each of its :data:`TRAJECTORY_DTYPES` dtype.

    The one definition of the trajectory table: :func:`write_trajectory_csv` writes it and
    :meth:`RunLog.to_dataframe <fieldctl.simulator.RunLog.to_dataframe>` holds it. The controls
    are the flown ones, NaN at t = 0 (none has acted yet); ``arrived`` is True from the UAV's
    arrival time on.
    """
    arrived = (np.isfinite(log.arrival_time)[None, :] & (log.arrival_time[None, :] <= log.t[:, None] + 1e-9))
    return trajectory_rows(log.t, log.states, log.controls, arrived)


def trajectory_rows(t: np.ndarray, states: np.ndarray, controls: np.ndarray,
                    arrived: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`trajectory_columns` of some logged steps: times (K,), states (K, N, 6), flown
    controls (K, N, 3) and arrival flags (K, N); the rows of a streamed chunk
    (:class:`fieldctl.stream.RunFiles`) and of the whole log alike."""
    t = np.asarray(t, float)
    states, controls = np.asarray(states), np.asarray(controls)
    k, n = states.shape[:2]
    tt = np.repeat(t, n)
    uav = np.tile(np.arange(n), k)
    s = states.reshape(k * n, -1)
    c = controls.reshape(k * n, -1)
    values = (tt, uav, s[:, X], s[:, Y], s[:, H], s[:, V], s[:, GAMMA], s[:, CHI],
              c[:, PHI], c[:, N_LOAD], c[:, THRUST], np.asarray(arrived).reshape(-1))
    return {name: np.asarray(v, dtype=TRAJECTORY_DTYPES[name]) for name, v in zip(TRAJECTORY_COLUMNS, values)}


def trajectory_table(log) -> np.ndarray:
    """:func:`trajectory_columns` as one float array (``uav`` and ``arrived`` as numbers), one row
    per UAV per logged step, in :data:`TRAJECTORY_COLUMNS` order."""
    return np.column_stack(tuple(trajectory_columns(log).values()))


def trajectory_frame(log):
    """:func:`trajectory_columns` as a :class:`pandas.DataFrame` (a copy: changing it leaves the
    log alone); what :meth:`RunLog.to_dataframe <fieldctl.simulator.RunLog.to_dataframe>` returns."""
    import pandas as pd   # here, not at the top: importing fieldctl stays cheap

    return pd.DataFrame(trajectory_columns(log), columns=list(TRAJECTORY_COLUMNS), copy=True)


def write_trajectory_csv(log, path: Path) -> Path:
    """``trajectory.csv``: SI units and radians; controls are empty at t = 0 (none has acted yet)."""
    buf = io.StringIO()
    table = trajectory_table(log)
    np.savetxt(buf, table, delimiter=",", fmt=TRAJECTORY_CSV_FMT, header=",".join(TRAJECTORY_COLUMNS), comments="")
    text = buf.getvalue().replace(",nan", ",")
    return atomic_write_bytes(path, text.encode())


FILTER_COLUMNS = ("t", "uav", "intervened", "infeasible", "fallback", "slack", "change")
FILTER_CSV_FMT = ["%.4f", "%d", "%d", "%d", "%d", "%.6g", "%.6g"]
"""``filter.csv``'s number formats of :data:`FILTER_COLUMNS` (the family columns are 0/1)."""
"""The first columns of ``filter.csv``; ``active_<family>`` then ``relaxed_<family>`` follow, one
per barrier family of the filter (``log.extra["filter_families"]``)."""


def filter_table(log) -> tuple[tuple[str, ...], np.ndarray] | None:
    """The safety filter's record, one row per UAV per simulation step the filter ran (step s at
    ``s * dt``, whatever ``log_every`` kept), as ``(columns, table)``; None without a filter record
    (a method without a filter). A filter that named no barrier families has no family columns."""
    rep = log.filter_reports
    if "change" not in rep:
        return None
    change = np.asarray(rep["change"], float)
    k, n = change.shape
    cols = [np.asarray(rep[c], float) for c in FILTER_COLUMNS[2:]]
    names = list(FILTER_COLUMNS)
    families = tuple(log.extra.get("filter_families", ())) if isinstance(log.extra, dict) else ()
    if families and "active" in rep and "relaxed_family" in rep:
        for key, prefix in (("active", "active_"), ("relaxed_family", "relaxed_")):
            arr = np.asarray(rep[key], float).reshape(k, n, len(families))
            cols += [arr[:, :, f] for f in range(len(families))]
            names += [prefix + f for f in families]
    cols = filter_rows(np.arange(k) * float(log.scenario.simulation.dt), n, cols)
    return tuple(names), np.column_stack(cols)


def filter_rows(times: np.ndarray, n: int, cols) -> list[np.ndarray]:
    """The columns of :func:`filter_table` for some filter steps: their times (K,) and the
    report columns after ``t, uav`` as (K, N) arrays, flattened UAV fastest."""
    k = len(times)
    t = np.repeat(np.asarray(times, float), n)
    uav = np.tile(np.arange(n), k)
    return [t, uav] + [np.asarray(c, float).reshape(-1) for c in cols]


def write_filter_csv(log, path: Path) -> Path | None:
    """``filter.csv`` (the documented equivalent of ``filter.parquet``: no extra dependency):
    :func:`filter_table`'s rows; flags 0/1, ``slack`` in m/s^2 (the largest constraint deficit),
    ``change`` = ``|u - u_ref|`` of the virtual controls (V', chi', gamma'), mixed m/s^2 and rad/s.
    Returns None, writing nothing, without a filter record."""
    made = filter_table(log)
    if made is None:
        return None
    names, table = made
    buf = io.StringIO()
    fmt = FILTER_CSV_FMT + ["%d"] * (len(names) - len(FILTER_COLUMNS))
    np.savetxt(buf, table, delimiter=",", fmt=fmt, header=",".join(names), comments="")
    return atomic_write_bytes(path, buf.getvalue().replace(",nan", ",").encode())


def read_trajectory_csv(path: Path) -> dict[str, np.ndarray]:
    """Columns of a ``trajectory.csv`` by name (empty cells read as NaN)."""
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=float)
    return {name: np.asarray(data[name]) for name in data.dtype.names}
