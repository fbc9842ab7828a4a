"""Drawing the scenario on a horizontal map: obstacles, moving obstacles' tracks, destinations.

The obstacles with their true footprints and height labels (hatched when the cruise altitude
clears them), a moving obstacle's track over the run clipped to the map, the destination zone
or the per-UAV destinations, the flown paths as one line collection, and the map's extent and
figure size, as the field map, the 2-D and 3-D trajectories and the animation draw them.
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.patches import Circle, Polygon

from ..obstacles import Prism, Sphere
from ._common import _decimate, _uav_colors


UNBOUNDED_HEIGHT = 1.0e4
"""Obstacles this tall (the scenario default) are drawn as unbounded columns."""


def _height_label(ob) -> str:
    if isinstance(ob, Sphere):
        return f"sphere, centre h = {ob.center[2]:g} m"
    top = "unbounded" if ob.height >= UNBOUNDED_HEIGHT else f"{ob.height:g} m"
    if ob.base > 0.0:
        return f"h = {ob.base:g} to {top}"
    return f"height {top}"


def _obstacle_top(ob) -> float:
    if isinstance(ob, Sphere):
        return float(ob.center[2] + ob.radius)
    return float(ob.height)


def _obstacle_bottom(ob) -> float:
    if isinstance(ob, Sphere):
        return float(ob.center[2] - ob.radius)
    return float(ob.base)


def _obstacle_name(ob, k: int) -> str:
    """The obstacle's ``label`` when it has one, else ``O<k>`` with its 0-based index in the
    scenario's ``obstacles`` (as the safety filter's ``obstacle:<k>`` barrier names)."""
    label = str(getattr(ob, "label", "") or "").strip()
    return label if label else f"O{k}"


def _is_moving(ob) -> bool:
    return bool(np.any(np.asarray(ob.velocity, float) != 0.0))


def _clip_segment(p0, p1, box):
    """The part of the segment ``p0``-``p1`` inside ``box`` = (x0, x1, y0, y1) as the parameters
    (s0, s1) in [0, 1] (Liang-Barsky), or None when the segment misses the box."""
    p0, p1 = np.asarray(p0, float)[:2], np.asarray(p1, float)[:2]
    d = p1 - p0
    s0, s1 = 0.0, 1.0
    for dk, lo, hi, pk in ((d[0], box[0], box[1], p0[0]), (d[1], box[2], box[3], p0[1])):
        if dk == 0.0:
            if pk < lo or pk > hi:
                return None
            continue
        a, b = (lo - pk) / dk, (hi - pk) / dk
        s0, s1 = max(s0, min(a, b)), min(s1, max(a, b))
        if s0 > s1:
            return None
    return s0, s1


def _track_times(ob, t_end: float, box, n: int = 5) -> np.ndarray | None:
    """``n`` times spread over the part of a moving obstacle's run whose centre lies in ``box``
    (the whole run without a box); None when its track never enters the box."""
    if box is None:
        return np.linspace(0.0, t_end, n)
    span = _clip_segment(ob.center_at(0.0), ob.center_at(t_end), box)
    if span is None:
        return None
    return t_end * np.linspace(span[0], span[1], n)


def _footprint(ob, t: float = 0.0) -> np.ndarray:
    """Horizontal outline of an obstacle at time ``t`` as a closed (M, 2) polygon."""
    if isinstance(ob, Prism):
        v = np.asarray(ob.vertices, float) + np.asarray(ob.velocity, float)[:2] * t
        return np.vstack((v, v[:1]))
    c = np.asarray(ob.center_at(t), float)[:2]
    a = np.linspace(0.0, 2.0 * np.pi, 49)
    return np.column_stack((c[0] + ob.radius * np.cos(a), c[1] + ob.radius * np.sin(a)))


def _draw_track_2d(ax, ob, name: str, t_end: float, box, labels: bool):
    """A moving obstacle (a manned intruder's zone) as its track from t = 0 to ``t_end``: the
    centre line with an arrow, and its footprint at a few times, all within ``box``."""
    times = _track_times(ob, t_end, box)
    if times is None:
        return
    c = np.array([np.asarray(ob.center_at(t), float)[:2] for t in times])
    ax.plot(c[:, 0], c[:, 1], color="darkorange", lw=1.2, ls="--", marker="o", ms=3, zorder=4,
            label=f"{name}: track (zone at {len(times)} times)")
    ax.annotate("", xy=c[-1], xytext=c[-2], arrowprops=dict(arrowstyle="-|>", color="darkorange", lw=1.2),
                zorder=4)
    for j, t in enumerate(times):
        fp = _footprint(ob, t)
        ax.add_patch(Polygon(fp[:-1], closed=True, facecolor="darkorange", edgecolor="darkorange",
                             alpha=0.08 + 0.12 * j / max(len(times) - 1, 1), lw=0.8, zorder=3))
    if labels:
        ax.annotate(f"{name}: t = {times[0]:.0f}-{times[-1]:.0f} s", xy=c[0], xytext=(0, 5),
                    textcoords="offset points", ha="center", va="bottom", fontsize=8, zorder=6,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.55))


def _draw_obstacles_2d(ax, scenario, altitude: float, t_end: float | None = None, labels: bool = True,
                       box=None):
    """Obstacles with their true shapes; hatched and dashed when the cruise altitude clears them.

    With ``t_end``, a moving obstacle is drawn as its track over the run (:func:`_draw_track_2d`),
    restricted to ``box`` = (x0, x1, y0, y1), the area of the map; without, at t = 0."""
    for k, ob in enumerate(scenario.obstacles):
        name = _obstacle_name(ob, k)
        if _is_moving(ob) and t_end is not None and t_end > 0.0:
            _draw_track_2d(ax, ob, name, t_end, box, labels)
            continue
        below = _obstacle_top(ob) < altitude or _obstacle_bottom(ob) > altitude
        style = dict(facecolor="0.85" if below else "0.55", edgecolor="0.2", lw=1.0,
                     ls="--" if below else "-", hatch="///" if below else None, zorder=3)
        if isinstance(ob, Prism):
            patch = Polygon(_footprint(ob)[:-1], closed=True, **style)
        else:
            patch = Circle(tuple(np.asarray(ob.center_at(0.0), float)[:2]), ob.radius, **style)
        ax.add_patch(patch)
        if labels:
            fp = _footprint(ob)
            ax.annotate(f"{name}: {_height_label(ob)}", xy=(fp[:, 0].mean(), fp[:, 1].max()),
                        xytext=(0, 4), textcoords="offset points", ha="center", va="bottom", fontsize=8,
                        zorder=6, bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.55))


def _draw_destination_2d(ax, scenario, label: bool = True):
    if scenario.destination is not None:
        c = np.asarray(scenario.destination.center, float)
        ax.add_patch(Circle((c[0], c[1]), scenario.destination.radius, fill=False, ec="forestgreen",
                            ls="--", lw=1.5, zorder=3, label="destination zone" if label else None))
        ax.plot(c[0], c[1], marker="*", color="forestgreen", ms=10, ls="none", zorder=4)
    else:
        pts, rad = scenario.destinations()
        ax.plot(pts[:, 0], pts[:, 1], "x", color="forestgreen", ms=4, zorder=4,
                label="destinations" if label else None)
        if len(pts) <= 50:
            for p, r in zip(pts, rad):
                ax.add_patch(Circle((p[0], p[1]), r, fill=False, ec="forestgreen", ls="--", lw=0.6, zorder=3))


def _extent(scenario, log=None, pad_frac: float = 0.06, min_pad: float = 10.0):
    """Bounding box (x0, x1, y0, y1) of UAV paths, destinations and static obstacles, padded.

    Moving obstacles (manned intruders) are left out: their tracks start and end far from the
    flight and would stretch the map; they are drawn clipped to it."""
    pts = [np.array([u.position[:2] for u in scenario.uavs], float), scenario.destinations()[0][:, :2]]
    if scenario.destination is not None:
        c, r = np.asarray(scenario.destination.center[:2], float), scenario.destination.radius
        pts.append(np.array([c - r, c + r]))
    for ob in scenario.obstacles:
        if not _is_moving(ob):
            pts.append(_footprint(ob))
    if log is not None:
        pts.append(log.states[:, :, :2].reshape(-1, 2))
    allp = np.vstack(pts)
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = np.maximum((hi - lo) * pad_frac, min_pad)
    return lo[0] - pad[0], hi[0] + pad[0], lo[1] - pad[1], hi[1] + pad[1]


def _stretch(lo, hi, min_span):
    span = hi - lo
    if span >= min_span:
        return lo, hi
    mid = 0.5 * (lo + hi)
    return mid - 0.5 * min_span, mid + 0.5 * min_span


def _map_extent(scenario, log=None, min_aspect: float = 0.2):
    """:func:`_extent`, widened so that neither side is shorter than ``min_aspect`` of the other."""
    x0, x1, y0, y1 = _extent(scenario, log)
    y0, y1 = _stretch(y0, y1, min_aspect * (x1 - x0))
    x0, x1 = _stretch(x0, x1, min_aspect * (y1 - y0))
    return x0, x1, y0, y1


def _map_figsize(x0, x1, y0, y1, width=11.0, side=2.6, extra=1.1, lo=3.2, hi=9.0):
    """Figure size for an equal-aspect map ``width - side`` inches wide (``side``: legend column)."""
    return (width, float(np.clip((width - side) * (y1 - y0) / max(x1 - x0, 1e-9) + extra, lo, hi)))


def _trajectory_lines(ax, log, color=None, lw=1.0, alpha=1.0, max_points: int = 600):
    idx = _decimate(len(log.t), max_points)
    xy = log.states[idx][:, :, :2]
    segs = np.transpose(xy, (1, 0, 2))
    colors = color if color is not None else _uav_colors(segs.shape[0])
    lc = LineCollection(list(segs), colors=colors, linewidths=lw, alpha=alpha, zorder=2)
    ax.add_collection(lc)
    return lc
