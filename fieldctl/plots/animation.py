"""The animation of a flight: :func:`animate_flight` writes a GIF of the flight in 2-D.

The whole area with the paths and, with ``follow``, a panel following the swarm with each UAV's
protection circle (red in a loss of separation, :func:`_los_mask` by k-d tree), laid out once
and written frame by frame through matplotlib's Pillow writer to a temporary file, then moved
into place.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib import rc_context
from matplotlib.animation import PillowWriter
from matplotlib.collections import EllipseCollection, LineCollection
from scipy.spatial import cKDTree

from ..vehicle import X, Y
from ._common import MANY_UAVS, _active, _cruise_altitude, _decimate, _new_figure, _temp_name, _uav_colors
from ._map import _draw_destination_2d, _draw_obstacles_2d, _map_extent, _trajectory_lines


def _los_mask(pos: np.ndarray, r_pr: float, h_pr: float) -> np.ndarray:
    """UAVs in loss of separation (horizontal < r_pr and vertical < h_pr) with anyone, by k-d tree."""
    pairs = cKDTree(pos[:, :2]).query_pairs(r_pr, output_type="ndarray")
    out = np.zeros(len(pos), dtype=bool)
    if len(pairs):
        close = np.abs(pos[pairs[:, 0], 2] - pos[pairs[:, 1], 2]) < h_pr
        out[pairs[close, 0]] = True
        out[pairs[close, 1]] = True
    return out


def animate_flight(log, path, max_frames: int = 120, fps: int = 12, dpi: int = 80, trail_s: float | None = None,
                   follow: bool = True) -> Path:
    """A GIF of the flight in 2-D (matplotlib's :class:`PillowWriter`), written atomically.

    The log is decimated to at most ``max_frames`` frames. The top panel shows the whole area;
    with ``follow`` a second panel follows the swarm's centroid and draws each UAV's protection
    circle of radius r_pr (UAVs in loss of separation turn red). ``trail_s`` is the length of the
    trails in seconds (default a tenth of the run).

    Every frame is a full redraw by :class:`PillowWriter` (about 0.1 s each on one core) and
    the writer keeps the frames in memory until the end (about 1.2 MB each at the default size).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        ``max_frames`` outside [2, 500], ``fps`` outside [1, 50] or ``dpi`` outside [20, 300].
    """
    if not 2 <= int(max_frames) <= 500:
        raise ValueError(f"animate_flight: max_frames must be between 2 and 500, got {max_frames!r}")
    if not 1 <= fps <= 50:
        raise ValueError(f"animate_flight: fps must be between 1 and 50, got {fps!r}")
    if not 20 <= dpi <= 300:
        raise ValueError(f"animate_flight: dpi must be between 20 and 300, got {dpi!r}")
    sc = log.scenario
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = _decimate(len(log.t), max_frames)
    act = _active(log)
    states = log.states[:, act]
    n = states.shape[1]
    colors = np.array(_uav_colors(n))
    alt = _cruise_altitude(log)
    r_pr, h_pr = sc.protection_radius, sc.protection_height
    trail = (0.1 * float(log.t[-1]) if trail_s is None else float(trail_s))

    x0, x1, y0, y1 = _map_extent(sc, log)
    over_h = 7.4 * (y1 - y0) / (x1 - x0)
    fig = _new_figure((8.0, float(np.clip(over_h + (5.2 if follow else 0.0) + 0.9, 3.0, 12.0))), "constrained")
    gs = fig.add_gridspec(2 if follow else 1, 1, height_ratios=[max(over_h, 1.2), 5.0] if follow else None)
    ax = fig.add_subplot(gs[0])
    _draw_obstacles_2d(ax, sc, alt, labels=n <= MANY_UAVS)
    _draw_destination_2d(ax, sc)
    _trajectory_lines(ax, log, color="0.8", lw=0.5)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    ax.tick_params(labelsize=7)
    dots = ax.scatter(states[0, :, X], states[0, :, Y], s=10 if n <= MANY_UAVS else 2, c=colors, zorder=6)
    tails = LineCollection([], colors=colors, linewidths=0.9, zorder=5)
    ax.add_collection(tails)
    title = ax.set_title(f"{sc.name}, {log.method}: t = {0.0:6.1f} s", fontsize=9)

    if follow:
        axf = fig.add_subplot(gs[1])
        cen = np.nanmean(states[frames][:, :, :2], axis=1)
        spread = np.nanmax(np.linalg.norm(states[frames][:, :, :2] - cen[:, None, :], axis=2), axis=1)
        # the formation's typical size, not its largest: UAVs loitering at the destination spread out
        w = max(float(np.median(spread)) * 1.3 + 2.0 * r_pr, 8.0 * r_pr)
        _draw_obstacles_2d(axf, sc, alt, labels=False)
        _draw_destination_2d(axf, sc, label=False)
        zones = None
        if n <= 200:
            zones = EllipseCollection(np.full(n, 2 * r_pr), np.full(n, 2 * r_pr), np.zeros(n), units="xy",
                                      offsets=states[0, :, :2], offset_transform=axf.transData,
                                      facecolors="none", edgecolors=colors, linewidths=0.6, zorder=5)
            axf.add_collection(zones)
        fdots = axf.scatter(states[0, :, X], states[0, :, Y], s=14 if n <= MANY_UAVS else 3, c=colors, zorder=7)
        ftails = LineCollection([], colors=colors, linewidths=1.0, zorder=6)
        axf.add_collection(ftails)
        axf.set_xlim(cen[0, 0] - w, cen[0, 0] + w)
        axf.set_ylim(cen[0, 1] - w, cen[0, 1] + w)
        axf.set_aspect("equal")
        axf.set_xlabel("x [m]", fontsize=8)
        axf.set_ylabel("y [m]", fontsize=8)
        axf.tick_params(labelsize=7)
        axf.set_title(f"following the swarm; circles: protection radius r_pr = {r_pr:g} m "
                      "(red: loss of separation)", fontsize=8)

    # Lay the figure out once: a layout engine would redo it (and measure every tick label) per frame.
    # ("none" would leave a placeholder engine that still costs savefig a second draw per frame.)
    fig.canvas.draw()
    with rc_context({"figure.autolayout": False, "figure.constrained_layout.use": False}):
        fig.set_layout_engine(None)
    tmp = _temp_name(path)
    writer = PillowWriter(fps=fps)
    try:
        with writer.saving(fig, tmp, dpi):
            for f, k in enumerate(frames):
                s = states[k]
                t_k = float(log.t[k])
                lo = int(np.searchsorted(log.t, t_k - trail))
                seg_idx = _decimate(k - lo + 1, 40) + lo
                segs = list(np.transpose(states[seg_idx][:, :, :2], (1, 0, 2)))
                dots.set_offsets(s[:, :2])
                tails.set_segments(segs)
                title.set_text(f"{sc.name}, {log.method}: t = {t_k:6.1f} s")
                if follow:
                    los = _los_mask(s[:, :3], r_pr, h_pr)
                    face = colors.copy()
                    face[los] = (0.86, 0.08, 0.24, 1.0)
                    fdots.set_offsets(s[:, :2])
                    fdots.set_facecolors(face)
                    ftails.set_segments(segs)
                    if zones is not None:
                        zones.set_offsets(s[:, :2])
                        zones.set_edgecolors(face)
                    c = cen[f]
                    axf.set_xlim(c[0] - w, c[0] + w)
                    axf.set_ylim(c[1] - w, c[1] + w)
                writer.grab_frame()
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
