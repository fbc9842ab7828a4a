"""Reading a run folder back: :func:`load_run` and the :class:`Run` it returns.

A run folder is what ``fieldctl run SCENARIO --method NAME --out DIR`` writes
(docs/data-contracts.md): ``trajectory.parquet`` (``trajectory.csv`` with ``--format csv``),
``metrics.json``, ``scenario.json`` and, for a filtered method, ``filter.parquet`` (or
``filter.csv``), with the figures of ``--plot``. :func:`load_run` gives the
trajectory the columns and dtypes of :meth:`RunLog.to_dataframe
<fieldctl.simulator.RunLog.to_dataframe>` (:data:`fieldctl.output.TRAJECTORY_DTYPES`), so that
a run flown in Python and one read from disk are analysed by the same code. The Parquet file of a
table (``trajectory.parquet``, ``filter.parquet``) is read instead of the CSV when present.

pandas is imported when a run is loaded, never when :mod:`fieldctl` is.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import UserError
from .output import FILTER_COLUMNS, TRAJECTORY_COLUMNS, TRAJECTORY_DTYPES

TRAJECTORY_FILES = ("trajectory.parquet", "trajectory.csv")
"""The trajectory's file names, in order of preference."""

FILTER_FILES = ("filter.parquet", "filter.csv")
"""The filter record's file names, in order of preference."""

FIGURE_SUFFIXES = (".png", ".gif", ".mp4", ".pdf", ".svg")


class RunFolderError(UserError):
    """A folder that is not a readable run folder; the message names the path and what was expected."""


@dataclass(frozen=True, eq=False)
class Run:
    """One run read back from its folder (:func:`load_run`).

    Attributes
    ----------
    path : Path
        The run folder.
    trajectory : pandas.DataFrame
        ``trajectory.csv`` (or ``trajectory.parquet``): one row per UAV per logged step, columns
        ``t, uav, x, y, h, V, gamma, chi, phi, n, T, arrived`` with the dtypes of
        :meth:`RunLog.to_dataframe <fieldctl.simulator.RunLog.to_dataframe>` (``uav`` int64,
        ``arrived`` bool, the others float64; the controls NaN at t = 0).
    metrics : dict
        ``metrics.json`` as written: flat keys, ``None`` where a metric is undefined (the file's
        ``null``), ``error`` the run's error or None.
    scenario : dict or None
        ``scenario.json``: the scenario as flown, every default filled in, with ``seed`` and
        ``initial_state``; None when the folder has none.
    filter : pandas.DataFrame or None
        ``filter.csv`` (or ``filter.parquet``) of a filtered method: ``t, uav, intervened,
        infeasible, fallback, slack, change``, then ``active_<family>`` and ``relaxed_<family>``;
        ``uav`` int64, the flags bool, ``t``, ``slack`` and ``change`` float64. None for a method
        without a safety filter.
    figures : tuple of Path
        The figures ``--plot`` wrote (``summary.png``, ..., ``flight.gif``), sorted by name.
    metadata : dict of str
        The run's metadata stored in ``trajectory.parquet`` (``scenario``, ``scenario_hash``,
        ``method``, ``seed``, ``versions``: :func:`fieldctl.stream.run_metadata`); {} for a CSV.
    """

    path: Path
    trajectory: Any
    metrics: dict
    scenario: dict | None = None
    filter: Any = None
    figures: tuple[Path, ...] = ()
    metadata: dict = field(default_factory=dict)

    @property
    def error(self) -> str | None:
        """The run's error (``metrics["error"]``), None for a flight that finished."""
        return self.metrics.get("error")

    def __repr__(self) -> str:
        count = int(self.trajectory["uav"].max()) + 1 if len(self.trajectory) else 0
        name = self.scenario.get("name") if isinstance(self.scenario, dict) else None
        parts = [f"{str(self.path)!r}", f"scenario={name!r}", f"uavs={count}",
                 f"trajectory_rows={len(self.trajectory)}", f"metrics={len(self.metrics)}",
                 f"filter={'yes' if self.filter is not None else 'no'}", f"figures={len(self.figures)}"]
        return f"Run({', '.join(parts)})"


def _fail(path: Path, what: str) -> RunFolderError:
    return RunFolderError(f"{path}: {what}")


def _read_table(pd, path: Path, fallback: Path | None):
    """A table from ``path`` (Parquet or CSV by its suffix); a Parquet file without an engine to
    read it falls back to ``fallback`` (the CSV of the same table) when there is one."""
    if path.suffix == ".parquet":
        try:
            return pd.read_parquet(path), path
        except ImportError as exc:
            if fallback is not None and fallback.is_file():
                return _read_table(pd, fallback, None)
            raise ImportError(f"{path}: reading Parquet needs pyarrow (or fastparquet): "
                              "python -m pip install pyarrow") from exc
        except Exception as exc:  # pyarrow's and fastparquet's errors have no common base
            raise _fail(path, f"not a readable Parquet table ({type(exc).__name__}: {exc})") from None
    try:
        return pd.read_csv(path), path
    except (OSError, ValueError, UnicodeDecodeError) as exc:  # pandas' ParserError, EmptyDataError are ValueErrors
        raise _fail(path, f"not a readable CSV table ({type(exc).__name__}: {exc})") from None


def _typed(frame, dtypes: dict[str, str], path: Path, expected: str):
    """``frame`` with ``dtypes`` (its columns in that order), or the error naming ``expected``."""
    if tuple(frame.columns) != tuple(dtypes):
        raise _fail(path, f"expected the columns {expected}, found {', '.join(map(str, frame.columns))}")
    for name, dtype in dtypes.items():
        if dtype in ("int64", "bool") and frame[name].isna().any():
            raise _fail(path, f"column {name!r} has empty cells; expected {'integers' if dtype == 'int64' else '0/1'}")
    try:
        return frame.astype(dtypes)
    except (TypeError, ValueError) as exc:
        raise _fail(path, f"columns not of the expected types ({exc})") from None


def _trajectory(pd, folder: Path):
    found = [folder / name for name in TRAJECTORY_FILES if (folder / name).is_file()]
    if not found:
        why = ("not a run folder: expected trajectory.csv (or trajectory.parquet), "
               "as `fieldctl run ... --out DIR` writes")
        metrics = folder / "metrics.json"
        if metrics.is_file():
            try:
                error = json.loads(metrics.read_text(encoding="utf-8")).get("error")
            except (OSError, ValueError, AttributeError):
                error = None
            if error:
                why += f"; its metrics.json records the failed run's error: {error}"
        elif (folder / "results.csv").is_file():
            why += "; this is a sweep's folder (results.csv): read it with comparisons.read_sweep_results"
        raise _fail(folder, why)
    frame, path = _read_table(pd, found[0], folder / "trajectory.csv")
    metadata = {}
    if path.suffix == ".parquet":
        from .stream import read_metadata

        try:
            metadata = read_metadata(path)
        except Exception:  # a table read by another engine (fastparquet), or a file without our metadata
            metadata = {}
    return _typed(frame, TRAJECTORY_DTYPES, path, ", ".join(TRAJECTORY_COLUMNS)), metadata


def _filter(pd, folder: Path):
    found = [folder / name for name in FILTER_FILES if (folder / name).is_file()]
    if not found:
        return None
    frame, path = _read_table(pd, found[0], folder / "filter.csv")
    names = [str(c) for c in frame.columns]
    families = names[len(FILTER_COLUMNS):]
    expected = ", ".join(FILTER_COLUMNS) + ", then active_<family> and relaxed_<family>"
    if tuple(names[:len(FILTER_COLUMNS)]) != FILTER_COLUMNS or not all(
            c.startswith(("active_", "relaxed_")) for c in families):
        raise _fail(path, f"expected the columns {expected}, found {', '.join(names)}")
    dtypes = {"t": "float64", "uav": "int64", "intervened": "bool", "infeasible": "bool", "fallback": "bool",
              "slack": "float64", "change": "float64", **{c: "bool" for c in families}}
    return _typed(frame, dtypes, path, expected)


def _json(folder: Path, name: str, required: bool) -> dict | None:
    path = folder / name
    if not path.is_file():
        if required:
            raise _fail(folder, f"not a run folder: expected {name} beside the trajectory, "
                                "as `fieldctl run ... --out DIR` writes")
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise _fail(path, f"not readable as JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise _fail(path, f"expected a JSON object of named values, found a {type(doc).__name__}")
    return doc


def load_run(path) -> Run:
    """Read a run folder written by ``fieldctl run ... --out DIR``.

    Parameters
    ----------
    path : str or os.PathLike
        The run folder.

    Returns
    -------
    Run
        ``trajectory`` (a DataFrame with the columns and dtypes of :meth:`RunLog.to_dataframe
        <fieldctl.simulator.RunLog.to_dataframe>`, from ``trajectory.parquet`` when the folder has
        one, else ``trajectory.csv``), ``metrics`` (``metrics.json``), ``scenario``
        (``scenario.json`` or None), ``filter`` (``filter.parquet`` or ``filter.csv`` as a
        DataFrame, None without a filter), ``figures`` and ``metadata`` (the Parquet file's).

    Raises
    ------
    UserError
        (:class:`RunFolderError`) ``"<path>: <what was expected>"``: no such folder, a folder
        without a trajectory file (a failed run's error is quoted when its metrics.json has
        one), a missing or unreadable ``metrics.json``, a table that is not readable or has other
        columns than the data contract's.
    ImportError
        Only a Parquet file is there and no Parquet engine (pyarrow) is installed.

    Examples
    --------
    The folder of ``fieldctl run circle-4 --method field --set simulation.t_max=3 --out c4``
    (here through :func:`fieldctl.cli.main`, the command line's entry point), read back:

    >>> from fieldctl.cli import main
    >>> code = main(["run", "circle-4", "--method", "field", "--set", "simulation.t_max=3", "--out", "c4"])
    circle-4 / field / seed 0: ...
    >>> run = load_run("c4")
    >>> run
    Run('c4', scenario='circle-4', uavs=4, trajectory_rows=244, metrics=..., filter=no, figures=0)
    >>> run.trajectory.columns.tolist()
    ['t', 'uav', 'x', 'y', 'h', 'V', 'gamma', 'chi', 'phi', 'n', 'T', 'arrived']
    >>> run.trajectory.dtypes[["uav", "x", "arrived"]].tolist()
    [dtype('int64'), dtype('float64'), dtype('bool')]
    >>> run.metrics["los_pairs"], run.scenario["seed"], run.filter is None
    (0, 0, True)
    >>> run.metadata["method"], run.metadata["seed"], sorted(run.metadata)
    ('field', '0', ['method', 'scenario', 'scenario_hash', 'seed', 'versions'])
    """
    folder = Path(path)
    if not folder.exists():
        raise _fail(folder, "no such run folder (expected the --out DIR of `fieldctl run`)")
    if not folder.is_dir():
        raise _fail(folder, "not a folder; expected a run folder (the --out DIR of `fieldctl run`) "
                            "holding trajectory.csv and metrics.json")
    import pandas as pd   # here, not at the top: importing fieldctl stays cheap

    trajectory, metadata = _trajectory(pd, folder)
    metrics = _json(folder, "metrics.json", required=True)
    assert metrics is not None
    scenario = _json(folder, "scenario.json", required=False)
    figures = tuple(sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in FIGURE_SUFFIXES))
    return Run(folder, trajectory, metrics, scenario, _filter(pd, folder), figures, metadata)


__all__ = ["Run", "RunFolderError", "load_run", "TRAJECTORY_FILES", "FILTER_FILES"]
