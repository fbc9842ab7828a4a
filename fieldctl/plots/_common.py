"""Shared helpers of the figures: Agg figures and axes, the log's UAVs and times, saving.

The figure factory (:func:`_new_figure`, drawn on an Agg canvas, never through pyplot), the
axes-or-new-figure helper and the standalone legend, what the figures read from a log (active
UAVs, the time every UAV had arrived, the cruise altitude, decimated sample indices, one colour
per UAV), the field controller a figure draws, and the atomic PNG writer :func:`save_figure`,
with the size limits above which the figures summarize instead of drawing every UAV or pair.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..field import FieldController
from ..vehicle import H


MANY_UAVS = 30
"""Above this many UAVs the time series show percentile bands instead of one line per UAV."""
MAX_PAIR_LINES = 120
"""Above this many pairs the distance panel shows nearest-neighbour percentiles, not every pair."""
MAX_SERIES_POINTS = 2000
"""Time samples per line at most (longer logs are decimated by a constant stride)."""

DPI = 120


def _new_figure(figsize=(8.0, 4.5), layout=None) -> Figure:
    fig = Figure(figsize=figsize, dpi=DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _axes(ax, figsize=(9.5, 4.5)):
    """The axes to draw on and the figure to return: a new Agg figure unless ``ax`` is given."""
    if ax is None:
        fig = _new_figure(figsize)
        ax = fig.add_subplot()
        return fig, ax
    return ax.figure, ax


def _scenario_of(source):
    return source.scenario if hasattr(source, "states") else source


def _decimate(k: int, max_points: int) -> np.ndarray:
    """Indices of at most about ``max_points`` samples out of ``k``, always keeping the last one."""
    stride = max(1, int(np.ceil(k / max(max_points, 2))))
    idx = np.arange(0, k, stride)
    if idx[-1] != k - 1:
        idx = np.append(idx, k - 1)
    return idx


def _uav_colors(n: int):
    """One colour per UAV: the qualitative tab10 for up to 10, a sequential map beyond."""
    if n <= 10:
        return [colormaps["tab10"](i) for i in range(n)]
    cmap = colormaps["viridis"]
    return [cmap(i / max(n - 1, 1)) for i in range(n)]


def _active(log) -> np.ndarray:
    act = getattr(log, "active", None)
    if act is None or len(act) != log.states.shape[1]:
        return np.ones(log.states.shape[1], dtype=bool)
    return np.asarray(act, bool)


def _all_arrived_time(log) -> float | None:
    arr = np.asarray(getattr(log, "arrival_time", np.array([np.nan])), float)
    act = _active(log)
    if arr.shape != act.shape or not np.all(np.isfinite(arr[act])):
        return None
    return float(np.max(arr[act]))


def _cruise_altitude(source) -> float:
    """The swarm's cruise altitude: the median initial altitude of the UAVs."""
    if hasattr(source, "states"):
        return float(np.median(source.states[0, :, H]))
    return float(np.median([u.position[2] for u in source.uavs]))


def field_controller_for(scenario) -> FieldController:
    """The scenario's field controller, built as the ``field`` method builds it."""
    return FieldController.for_scenario(scenario)


def _temp_name(path: Path) -> Path:
    """A hidden, unique sibling of ``path`` with the same suffix (writers infer the format from it).

    Not :func:`tempfile.mkstemp`: its files are private (mode 0600) and would stay so after the
    rename; a file the writer creates gets the user's usual permissions.
    """
    return path.with_name(f".{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.part{path.suffix}")


def save_figure(fig: Figure, path) -> Path:
    """Write ``fig`` to ``path`` as PNG atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    try:
        fig.savefig(tmp, format="png", dpi=DPI)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _legend(ax, standalone: bool, ncol: int = 1):
    """Standalone figures: the legend in a column right of the axes. Panels: only the entries
    that are not one line per UAV (the colours are those of panel (a)), inside the axes."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    if standalone:
        ax.legend(handles, labels, fontsize=7, ncol=ncol, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  borderaxespad=0.0, framealpha=0.9)
    else:
        keep = [(h, lab) for h, lab in zip(handles, labels) if not lab.startswith("UAV ")]
        if keep:
            ax.legend(*zip(*keep), fontsize=6, loc="best", framealpha=0.8)
