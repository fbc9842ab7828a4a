"""Figures of a run, as in the paper's Figs. 14-28, and an animation of the flight.

Every function takes a :class:`fieldctl.simulator.RunLog` (the field map also accepts a bare
:class:`fieldctl.scenario.Scenario`) and returns a :class:`matplotlib.figure.Figure` drawn on an
Agg canvas. The module never imports :mod:`matplotlib.pyplot`, never selects a backend and never
calls ``show()``: importing it on a headless machine, or inside a user's interactive session,
leaves the user's global matplotlib state alone.

Figures (the paper's numbering; "(a)-(d)" are the panels its experiment section names):

======================  ========================  =============================================
file                    function                  content
======================  ========================  =============================================
``field.png``           :func:`plot_field`        attraction (destination) and repulsion
                                                  (obstacle, with the vortex of eq. 18) vectors
                                                  on a grid at cruise altitude: Figs. 14, 19, 24
``trajectories_2d.png`` :func:`plot_trajectories_2d`  (a): Figs. 16, 21, 26
``trajectories_3d.png`` :func:`plot_trajectories_3d`  Figs. 15, 20, 25
``speed.png``           :func:`plot_speed`        (b) ground speed V: Figs. 17, 22, 27
``heading.png``         :func:`plot_heading`      (c) heading chi, unwrapped [deg]: Figs. 18, 23, 28
``separation.png``      :func:`plot_separation`   (d) horizontal distance between UAVs, r_pr dotted
``bank.png``            :func:`plot_bank`         bank angle phi with +-phi_max dashed
                                                  (fixed-wing only: the particle has no bank)
``climb_rate.png``      :func:`plot_climb_rate`   climb rate V sin(gamma), envelope limits dashed
``margins.png``         :func:`plot_margins`      each limit's margin over its range against time,
                                                  every UAV grey, the tightest one highlighted
``summary.png``         :func:`plot_summary`      panels (a)-(d) on one page
``flight.gif``          :func:`animate_flight`    the flight in 2-D (only with ``animate=True``)
======================  ========================  =============================================

:func:`save_run_figures` writes them all (the names are :data:`FIGURE_FILES`). Every file is
first written under a hidden temporary name in the target directory and then moved into place
with :func:`os.replace`, so a reader never sees a half-written figure.

Large swarms: above :data:`MANY_UAVS` UAVs the time series show the median, the 5-95 %
band and the extremes instead of one line per UAV; above :data:`MAX_PAIR_LINES` pairs the
distance panel shows percentiles of each UAV's nearest-neighbour distance (k-d tree, never all
pairs); long runs are decimated to at most a few thousand samples per line.
"""

from __future__ import annotations

import os
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps, rc_context
from matplotlib.animation import PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.colors import ListedColormap, LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection
from scipy.spatial import cKDTree

from .field import FieldController
from .obstacles import Cylinder, Prism, Sphere, obstacle_distances
from .vehicle import CHI, GAMMA, H, MARGIN_NEAR_FRACTION, PHI, V, X, Y

FIGURE_FILES: dict[str, str] = {
    "field": "field.png",
    "trajectories_2d": "trajectories_2d.png",
    "trajectories_3d": "trajectories_3d.png",
    "speed": "speed.png",
    "heading": "heading.png",
    "separation": "separation.png",
    "bank": "bank.png",
    "climb_rate": "climb_rate.png",
    "margins": "margins.png",
    "summary": "summary.png",
    "filter_activity": "filter_activity.png",
    "animation": "flight.gif",
}
"""Stable file names written by :func:`save_run_figures` (``field`` only for a method that flies
the field, ``bank`` only for the fixed-wing vehicle, ``margins`` only when the margins are
given, ``filter_activity`` only for a run with a safety filter's record, ``animation`` only with
``animate=True``)."""

MANY_UAVS = 30
"""Above this many UAVs the time series show percentile bands instead of one line per UAV."""
MAX_PAIR_LINES = 120
"""Above this many pairs the distance panel shows nearest-neighbour percentiles, not every pair."""
MAX_SERIES_POINTS = 2000
"""Time samples per line at most (longer logs are decimated by a constant stride)."""
UNBOUNDED_HEIGHT = 1.0e4
"""Obstacles this tall (the scenario default) are drawn as unbounded columns."""

DPI = 120
_REDS = ListedColormap(colormaps["Reds"](np.linspace(0.35, 1.0, 256)), name="reds_visible")
_LIMIT_STYLE = dict(color="crimson", ls="--", lw=1.2)


# ---------------------------------------------------------------------------------------------
# helpers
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


# ---------------------------------------------------------------------------------------------
# the field (Figs. 14, 19, 24)
@dataclass(frozen=True)
class FieldGrid:
    """The field sampled on a horizontal grid at one altitude.

    Attributes
    ----------
    x, y : ndarray
        Grid coordinates (nx,), (ny,) [m].
    altitude : float
        Altitude of the grid [m].
    obstacle : ndarray
        (ny, nx, 3) obstacle repulsion with the vortex rotation of eq. 18 [N]
        (:meth:`FieldController.obstacle_forces`).
    destination : ndarray
        (ny, nx, 3) destination attraction P (eqs. 10-14) [N]
        (:meth:`FieldController.destination_forces`); zero when every UAV has its own destination.
    inside : ndarray
        (ny, nx) bool, True where the grid point lies inside an obstacle.
    """

    x: np.ndarray
    y: np.ndarray
    altitude: float
    obstacle: np.ndarray
    destination: np.ndarray
    inside: np.ndarray

    @property
    def total(self) -> np.ndarray:
        """Obstacle repulsion plus destination attraction (the UAV-independent part of eq. 17)."""
        return self.obstacle + self.destination


def field_vectors(scenario, altitude: float, x, y, controller: FieldController | None = None,
                  t: float = 0.0) -> FieldGrid:
    """Sample the destination attraction and the obstacle repulsion on the grid ``x`` by ``y``.

    A UAV placed at each grid point, at ``altitude``, not yet arrived: the vectors are exactly the
    forces :class:`fieldctl.field.FieldController` adds to the neighbour forces (eq. 17), so a plot
    of them is the paper's "attraction and repulsion forces vectors projection for obstacles and
    destination area". The neighbour forces depend on where the other UAVs are and are left out.

    Parameters
    ----------
    scenario : Scenario
    altitude : float
        Altitude of the grid [m].
    x, y : array_like
        Grid coordinates [m].
    controller : FieldController, optional
        Default: :func:`field_controller_for` the scenario.
    t : float
        Time at which moving obstacles are taken [s].
    """
    ctrl = controller if controller is not None else field_controller_for(scenario)
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    gx, gy = np.meshgrid(x, y)
    pts = np.column_stack((gx.ravel(), gy.ravel(), np.full(gx.size, float(altitude))))
    obst = ctrl.obstacle_forces(pts, scenario.obstacles, t)
    if scenario.destination is not None:
        dest_pts = np.tile(np.asarray(scenario.destination.center, float), (len(pts), 1))
        dest = ctrl.destination_forces(pts, dest_pts, np.zeros(len(pts), dtype=bool))
    else:
        dest = np.zeros_like(pts)
    if scenario.obstacles:
        dist, _ = obstacle_distances(scenario.obstacles, pts, t)
        inside = np.min(dist, axis=1) <= 0.0
    else:
        inside = np.zeros(len(pts), dtype=bool)
    shape = gx.shape
    return FieldGrid(x=x, y=y, altitude=float(altitude), obstacle=obst.reshape(shape + (3,)),
                     destination=dest.reshape(shape + (3,)), inside=inside.reshape(shape))


def _unit_quiver(ax, grid: FieldGrid, vec: np.ndarray, cmap, norm, spacing: float, label: str | None = None):
    """Arrows of the horizontal part of ``vec``, 0.8 grid spacings long, coloured by its magnitude.

    Unit length because the repulsion grows without bound at an obstacle's boundary (eq. 18 as
    the field implements it): arrows scaled by magnitude would hide everything but the nearest.
    """
    gx, gy = np.meshgrid(grid.x, grid.y)
    h = vec[..., :2]
    mag = np.hypot(h[..., 0], h[..., 1])
    keep = (~grid.inside) & (mag > 1e-9)
    u = np.where(keep, h[..., 0] / np.where(keep, mag, 1.0), 0.0)
    v = np.where(keep, h[..., 1] / np.where(keep, mag, 1.0), 0.0)
    q = ax.quiver(gx[keep], gy[keep], u[keep], v[keep], mag[keep], cmap=cmap, norm=norm, angles="xy",
                  scale_units="xy", scale=1.25 / spacing, units="xy", width=0.07 * spacing, headwidth=3.2,
                  headlength=3.6, headaxislength=3.2, pivot="middle", zorder=4, label=label)
    return q


def plot_field(source, controller: FieldController | None = None, altitude: float | None = None,
               overview_points: int = 44, zoom_points: int = 23, max_zooms: int = 4) -> Figure:
    """The paper's Figs. 14, 19 and 24: attraction and repulsion vectors round obstacles and destination.

    Top panel: the whole area, unit arrows along the resultant of the destination attraction and
    the obstacle repulsion (:func:`field_vectors`), coloured by its magnitude in units of the pull
    P. Bottom panels, one per obstacle (up to ``max_zooms``): close-up of the obstacle repulsion
    with its vortex rotation (eq. 18) as arrows, and streamlines of the resultant, so the side on
    which the flow passes (left-side rule: clockwise; right-side rule: counter-clockwise) is
    visible. The grid lies at the swarm's cruise altitude (median initial altitude) unless
    ``altitude`` is given; obstacles lower than it are drawn hatched (the swarm can overfly them,
    and their repulsion then also points up). A :class:`RunLog` overlays the flown paths.

    Parameters
    ----------
    source : RunLog or Scenario
    controller : FieldController, optional
        Default: :func:`field_controller_for` the scenario.
    altitude : float, optional
        Altitude of the grid [m].
    overview_points, zoom_points : int
        Grid points along the long side of the overview and along each close-up (4 to 200); an
        odd ``zoom_points`` puts a grid row and column through each obstacle's centre.
    max_zooms : int
        At most this many obstacle close-ups.

    Raises
    ------
    ValueError
        A grid size outside [4, 200].
    """
    if not 4 <= overview_points <= 200 or not 4 <= zoom_points <= 200:
        raise ValueError(f"plot_field: overview_points and zoom_points must be between 4 and 200, got "
                         f"{overview_points!r} and {zoom_points!r}")
    scenario = _scenario_of(source)
    log = source if hasattr(source, "states") else None
    ctrl = controller if controller is not None else field_controller_for(scenario)
    alt = _cruise_altitude(source) if altitude is None else float(altitude)
    p = ctrl.params
    pull = p.destination_pull
    zooms = list(scenario.obstacles[:max_zooms])

    x0, x1, y0, y1 = _extent(scenario, log)
    y0, y1 = _stretch(y0, y1, 0.25 * (x1 - x0))
    x0, x1 = _stretch(x0, x1, 0.25 * (y1 - y0))
    # Fixed margins in inches instead of a layout engine: constrained layout would measure every
    # streamline arrow and cost more than the drawing itself.
    fig_w, left_in, right_in, wgap_in = 10.0, 0.8, 0.75, 1.0
    usable = fig_w - left_in - right_in
    over_h = float(np.clip((usable - 0.3) * (y1 - y0) / (x1 - x0), 1.4, 7.0))
    ncol = max(len(zooms), 1)
    col_w = (usable - (ncol - 1) * wgap_in) / ncol
    zoom_h = min(0.84 * col_w, 3.6) if zooms else 0.0
    top_in, gap_in, bottom_in = 0.7, (1.05 if zooms else 0.0), 0.5
    fig_h = top_in + over_h + gap_in + zoom_h + bottom_in
    fig = _new_figure((fig_w, fig_h))
    gs = fig.add_gridspec(2 if zooms else 1, ncol, height_ratios=[over_h, zoom_h] if zooms else None,
                          left=left_in / fig_w, right=1.0 - right_in / fig_w, top=1.0 - top_in / fig_h,
                          bottom=bottom_in / fig_h, hspace=gap_in / (0.5 * (over_h + zoom_h)) if zooms else 0.0,
                          wspace=wgap_in / col_w)
    ax = fig.add_subplot(gs[0, :])

    span = max(x1 - x0, y1 - y0)
    step = span / overview_points
    gxs = np.arange(x0 + 0.5 * step, x1, step)
    gys = np.arange(y0 + 0.5 * step, y1, step)
    grid = field_vectors(scenario, alt, gxs, gys, ctrl)
    total = grid.total
    mag = np.hypot(total[..., 0], total[..., 1])[~grid.inside] / pull
    norm = LogNorm(vmin=max(float(np.min(mag[mag > 0])) if np.any(mag > 0) else 0.1, 0.05),
                   vmax=max(float(np.max(mag)) if mag.size else 1.0, 1.0) * 1.0001)
    if mag.size and np.any(mag > 1e-9):
        q = _unit_quiver(ax, grid, total / pull, "viridis", norm, step)
        # colorbars in inset axes stick to the equal-aspect axes instead of taking space from the grid
        cb = fig.colorbar(q, cax=ax.inset_axes([1.01, 0.0, 0.015, 1.0]))
        cb.set_label("|F| / P (log)", fontsize=8)
        cb.ax.tick_params(labelsize=7)
    else:
        ax.text(0.5, 0.5, "no shared destination and no obstacles:\nthe field is only the UAVs' mutual forces",
                transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.3")
    if log is not None:
        _trajectory_lines(ax, log, color="0.35", lw=0.6, alpha=0.6)
    _draw_obstacles_2d(ax, scenario, alt)
    _draw_destination_2d(ax, scenario)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    rule = {"none": "no side rule", "left": "left-side rule (repulsion turned clockwise)",
            "right": "right-side rule (repulsion turned counter-clockwise)"}[p.side_rule]
    dest_txt = "destination attraction + obstacle repulsion" if scenario.destination is not None \
        else "obstacle repulsion (each UAV has its own destination)"
    ax.set_title(f"{scenario.name}: field at h = {alt:.0f} m, {dest_txt}\n{rule}"
                 + (f", delta = {p.vortex_angle_deg:g} deg" if p.side_rule != "none" else "")
                 + "; arrows: direction, colour: magnitude", fontsize=9)

    for k, ob in enumerate(zooms):
        axz = fig.add_subplot(gs[1, k])
        c = np.asarray(ob.center_at(0.0), float)[:2]
        reach = min(p.obstacle_range, p.sensing_range)
        w = ob.radius + 1.1 * reach
        zs = np.linspace(-w, w, zoom_points)
        zg = field_vectors(scenario, alt, c[0] + zs, c[1] + zs, ctrl)
        obs_mag = np.hypot(zg.obstacle[..., 0], zg.obstacle[..., 1]) / pull
        pos = obs_mag[(~zg.inside) & (obs_mag > 1e-9)]
        if pos.size:
            zn = LogNorm(vmin=max(float(pos.min()), 1e-2), vmax=max(float(pos.max()), 1.0) * 1.0001)
            qz = _unit_quiver(axz, zg, zg.obstacle / pull, _REDS, zn, zs[1] - zs[0])
            cbz = fig.colorbar(qz, cax=axz.inset_axes([1.03, 0.0, 0.05, 1.0]))
            cbz.set_label("|F_O| / P (log)", fontsize=7)
            cbz.ax.tick_params(labelsize=6)
        tot = zg.total
        tmag = np.hypot(tot[..., 0], tot[..., 1])
        # Not masked inside the obstacle (masked arrays make streamplot several times slower): there
        # the repulsion points outwards and the obstacle's patch covers those streamlines.
        su = tot[..., 0] / np.maximum(tmag, 1e-12)
        sv = tot[..., 1] / np.maximum(tmag, 1e-12)
        axz.streamplot(zg.x, zg.y, su, sv, color="steelblue", linewidth=0.7, density=0.75, arrowsize=0.7,
                       zorder=2)
        if log is not None:
            _trajectory_lines(axz, log, color="black", lw=0.8, alpha=0.8)
        ring = Circle(tuple(c), ob.radius + reach, fill=False, ec="0.4", ls=":", lw=0.8, zorder=3)
        axz.add_patch(ring)
        _draw_obstacles_2d(axz, scenario, alt, labels=False)
        axz.set_xlim(c[0] - w, c[0] + w)
        axz.set_ylim(c[1] - w, c[1] + w)
        axz.set_aspect("equal")
        axz.set_title(f"{_obstacle_name(ob, k)} ({_height_label(ob)}): repulsion (arrows), resultant\n"
                      "flow (blue), influence range (dotted)" + (", paths (black)" if log is not None else ""),
                      fontsize=7)
        axz.set_xlabel("x [m]", fontsize=8)
        if k == 0:
            axz.set_ylabel("y [m]", fontsize=8)
        axz.tick_params(labelsize=7)
    return fig


# ---------------------------------------------------------------------------------------------
# trajectories (Figs. 15, 16, 20, 21, 25, 26)
def _trajectory_lines(ax, log, color=None, lw=1.0, alpha=1.0, max_points: int = 600):
    idx = _decimate(len(log.t), max_points)
    xy = log.states[idx][:, :, :2]
    segs = np.transpose(xy, (1, 0, 2))
    colors = color if color is not None else _uav_colors(segs.shape[0])
    lc = LineCollection(list(segs), colors=colors, linewidths=lw, alpha=alpha, zorder=2)
    ax.add_collection(lc)
    return lc


def plot_trajectories_2d(log, ax=None) -> Figure:
    """Panel (a) / Figs. 16, 21, 26: the flown paths in the horizontal plane.

    Obstacles are drawn with their true footprints and labelled with their heights (hatched and
    dashed when the swarm's cruise altitude clears them); the destination zone is dashed green.
    Circles mark the start, dots the last logged position. Equal aspect.
    """
    sc = log.scenario
    x0, x1, y0, y1 = _map_extent(sc, log)
    standalone = ax is None
    fig, ax = _axes(ax, _map_figsize(x0, x1, y0, y1))
    n = log.count
    _trajectory_lines(ax, log, lw=1.0 if n <= MANY_UAVS else 0.4)
    colors = _uav_colors(n)
    ms = 4 if n <= MANY_UAVS else 1.5
    ax.scatter(log.states[0, :, X], log.states[0, :, Y], s=ms**2 * 2, facecolors="none", edgecolors=colors,
               zorder=5, label="start")
    ax.scatter(log.states[-1, :, X], log.states[-1, :, Y], s=ms**2, c=colors, zorder=5, label="end")
    _draw_obstacles_2d(ax, sc, _cruise_altitude(log), t_end=float(log.t[-1]), box=(x0, x1, y0, y1))
    _draw_destination_2d(ax, sc)
    if n <= 10:
        for i, c in enumerate(colors):
            ax.plot([], [], color=c, label=f"UAV {i}")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_title(f"{sc.name}, {log.method}: trajectories (2-D)", fontsize=10)
    ax.grid(alpha=0.3)
    if standalone:
        _legend(ax, True)
        fig.set_layout_engine("tight")
    else:
        ax.legend(fontsize=6, ncol=5, loc="best", framealpha=0.8)
    return fig


def _cylinder_surface(ax, center, radius, bottom, top, color):
    a = np.linspace(0.0, 2.0 * np.pi, 25)
    z = np.array([bottom, top])
    aa, zz = np.meshgrid(a, z)
    ax.plot_surface(center[0] + radius * np.cos(aa), center[1] + radius * np.sin(aa), zz, color=color,
                    alpha=0.45, linewidth=0, shade=True)
    cap = np.column_stack((center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), np.full_like(a, top)))
    ax.add_collection3d(Poly3DCollection([cap], facecolor=color, edgecolor="0.2", alpha=0.6, linewidths=0.5))


def _prism_surface(ax, verts, bottom, top, color):
    v = np.asarray(verts, float)
    faces = []
    for a, b in zip(v, np.roll(v, -1, axis=0)):
        faces.append([(a[0], a[1], bottom), (b[0], b[1], bottom), (b[0], b[1], top), (a[0], a[1], top)])
    faces.append([(p[0], p[1], top) for p in v])
    ax.add_collection3d(Poly3DCollection(faces, facecolor=color, edgecolor="0.2", alpha=0.45, linewidths=0.5))


def _sphere_surface(ax, center, radius, color):
    u, w = np.meshgrid(np.linspace(0, 2 * np.pi, 20), np.linspace(0, np.pi, 12))
    ax.plot_surface(center[0] + radius * np.cos(u) * np.sin(w), center[1] + radius * np.sin(u) * np.sin(w),
                    center[2] + radius * np.cos(w), color=color, alpha=0.45, linewidth=0)


def plot_trajectories_3d(log, elev: float = 24.0, azim: float = -62.0) -> Figure:
    """Figs. 15, 20, 25: the flown paths in 3-D with the obstacles as solids of their heights.

    Cylinders and prisms stand on their base up to their height; unbounded ones (the scenario's
    default height) are drawn to the top of the box and labelled "unbounded". The box aspect
    stretches the cross-range and vertical axes so that manoeuvres are visible: the axes are
    labelled in metres but are not to the same scale.
    """
    sc = log.scenario
    fig = _new_figure((11.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    n = log.count
    idx = _decimate(len(log.t), 500)
    pts = np.transpose(log.states[idx][:, :, :3], (1, 0, 2))
    colors = _uav_colors(n)
    ax.add_collection3d(Line3DCollection(list(pts), colors=colors, linewidths=1.0 if n <= MANY_UAVS else 0.4))
    ax.scatter(log.states[0, :, X], log.states[0, :, Y], log.states[0, :, H], s=12, facecolors="none",
               edgecolors=colors, depthshade=False)
    ax.scatter(log.states[-1, :, X], log.states[-1, :, Y], log.states[-1, :, H], s=8, c=colors, depthshade=False)
    x0, x1, y0, y1 = _map_extent(sc, log, 0.1)
    h_fly = float(np.nanmax(log.states[:, :, H]))
    tops = [_obstacle_top(o) for o in sc.obstacles if _obstacle_top(o) < UNBOUNDED_HEIGHT]
    z_top = 1.15 * max([h_fly] + [t for t in tops if t <= 3.0 * h_fly])
    t_end = float(log.t[-1])
    for k, ob in enumerate(sc.obstacles):
        top = min(_obstacle_top(ob), z_top)
        bottom = max(_obstacle_bottom(ob), 0.0)
        name = _obstacle_name(ob, k)
        if _is_moving(ob):
            # a manned intruder: its track at mid-height and its zone at a few times, within the map
            times = _track_times(ob, t_end, (x0, x1, y0, y1)) if t_end > 0.0 else np.zeros(1)
            if times is None:
                continue
            z = 0.5 * (bottom + top)
            c = np.array([np.asarray(ob.center_at(t), float)[:2] for t in times])
            ax.plot(c[:, 0], c[:, 1], np.full(len(c), z), color="darkorange", ls="--", marker="o", ms=3,
                    label=f"{name}: track")
            for t in times:
                fp = _footprint(ob, t)
                ax.plot(fp[:, 0], fp[:, 1], np.full(len(fp), z), color="darkorange", lw=0.7, alpha=0.6)
            ax.text(c[0, 0], c[0, 1], z + 0.04 * z_top, f"{name}: t = {times[0]:.0f}-{times[-1]:.0f} s",
                    fontsize=8, ha="center")
            continue
        if isinstance(ob, Cylinder):
            _cylinder_surface(ax, np.asarray(ob.center, float), ob.radius, bottom, top, "0.5")
            tx, ty = ob.center
        elif isinstance(ob, Prism):
            _prism_surface(ax, ob.vertices, bottom, top, "0.5")
            tx, ty = ob.center
        else:
            _sphere_surface(ax, np.asarray(ob.center, float), ob.radius, "0.5")
            tx, ty = ob.center[:2]
        ax.text(tx, ty, top + 0.04 * z_top, f"{name}: {_height_label(ob)}", fontsize=8, ha="center")
    if sc.destination is not None:
        c = np.asarray(sc.destination.center, float)
        a = np.linspace(0.0, 2.0 * np.pi, 49)
        r = sc.destination.radius
        ax.plot(c[0] + r * np.cos(a), c[1] + r * np.sin(a), np.full_like(a, c[2]), color="forestgreen", ls="--",
                label="destination zone")
        ax.scatter([c[0]], [c[1]], [c[2]], marker="*", s=80, color="forestgreen", depthshade=False)
    else:
        d, _ = sc.destinations()
        ax.scatter(d[:, 0], d[:, 1], d[:, 2], marker="x", s=10, color="forestgreen", label="destinations",
                   depthshade=False)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_zlim(0.0, z_top)
    xr, yr = x1 - x0, y1 - y0
    ax.set_box_aspect((1.0, float(np.clip(yr / xr, 0.35, 1.0)), float(np.clip(z_top / xr, 0.3, 0.8))), zoom=1.3)
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_zlabel("h [m]")
    t_arr = _all_arrived_time(log)
    when = f"all arrived at t = {t_arr:.1f} s" if t_arr is not None else f"t = {log.t[-1]:.1f} s"
    fig.suptitle(f"{sc.name}, {log.method}: trajectories (3-D, axes not to scale), {when}", fontsize=10, y=0.97)
    if n <= 10:
        for i, c in enumerate(colors):
            ax.plot([], [], color=c, label=f"UAV {i}")
    ax.legend(fontsize=7, ncol=1, loc="upper left", bbox_to_anchor=(0.0, 0.95))
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.98)
    return fig


# ---------------------------------------------------------------------------------------------
# time series (Figs. 17, 18, 22, 23, 27, 28, panel (d), bank, climb rate)
def _series(ax, t, values, title, ylabel, arrived_at=None):
    """One line per UAV, or for many UAVs the median, the 5-95 % band and the extremes."""
    idx = _decimate(len(t), MAX_SERIES_POINTS)
    t, values = t[idx], values[idx]
    n = values.shape[1]
    finite_rows = np.any(np.isfinite(values), axis=1)
    t, values = t[finite_rows], values[finite_rows]
    if n <= MANY_UAVS:
        for i, c in enumerate(_uav_colors(n)):
            ax.plot(t, values[:, i], color=c, lw=1.0, label=f"UAV {i}" if n <= 10 else None)
    elif len(t):
        lo, p5, med, p95, hi = np.nanpercentile(values, [0, 5, 50, 95, 100], axis=1)
        ax.fill_between(t, lo, hi, color="C0", alpha=0.15, lw=0, label="min-max")
        ax.fill_between(t, p5, p95, color="C0", alpha=0.35, lw=0, label="5-95 %")
        ax.plot(t, med, color="C0", lw=1.2, label=f"median of {n} UAVs")
    if arrived_at is not None:
        ax.axvline(arrived_at, color="0.4", ls=":", lw=1.0, label=f"all arrived ({arrived_at:.1f} s)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if len(t):
        ax.set_xlim(0.0 if t[0] <= 0.1 * t[-1] else t[0], t[-1])


def _finish_series(fig, ax, standalone: bool):
    _legend(ax, standalone)
    if standalone:
        fig.set_layout_engine("tight")
    return fig


def plot_speed(log, ax=None) -> Figure:
    """Panel (b) / Figs. 17, 22, 27: ground speed V [m/s] of every UAV, speed limits dashed."""
    standalone = ax is None
    fig, ax = _axes(ax)
    sc = log.scenario
    _series(ax, log.t, log.states[:, :, V], f"{sc.name}, {log.method}: ground speed", "V [m/s]",
            _all_arrived_time(log))
    if sc.vehicle == "particle":
        ax.axhline(sc.particle.speed_max, label="V_max", **_LIMIT_STYLE)
    else:
        ax.axhline(sc.envelope.v_min, label=f"V_min, V_max ({sc.envelope.v_min:g}, {sc.envelope.v_max:g} m/s)",
                   **_LIMIT_STYLE)
        ax.axhline(sc.envelope.v_max, **_LIMIT_STYLE)
    return _finish_series(fig, ax, standalone)


def plot_heading(log, ax=None) -> Figure:
    """Panel (c) / Figs. 18, 23, 28: heading chi [deg] from +x counter-clockwise, unwrapped in time."""
    standalone = ax is None
    fig, ax = _axes(ax)
    chi = np.degrees(np.unwrap(log.states[:, :, CHI], axis=0))
    _series(ax, log.t, chi, f"{log.scenario.name}, {log.method}: heading (unwrapped)", "chi [deg]",
            _all_arrived_time(log))
    return _finish_series(fig, ax, standalone)


def plot_bank(log, ax=None) -> Figure:
    """Bank angle phi [deg] of every UAV with the envelope limit +-phi_max dashed (fixed-wing only).

    Raises
    ------
    ValueError
        For the particle vehicle, whose controls are accelerations, not (phi, n, T).
    """
    sc = log.scenario
    if sc.vehicle == "particle":
        raise ValueError("plot_bank: the particle vehicle has no bank angle (its controls are accelerations)")
    standalone = ax is None
    fig, ax = _axes(ax)
    _series(ax, log.t, np.degrees(log.controls[:, :, PHI]), f"{sc.name}, {log.method}: bank angle", "phi [deg]",
            _all_arrived_time(log))
    b = sc.envelope.bank_max_deg
    ax.axhline(b, label=f"+-phi_max ({b:g} deg)", **_LIMIT_STYLE)
    ax.axhline(-b, **_LIMIT_STYLE)
    return _finish_series(fig, ax, standalone)


def plot_climb_rate(log, ax=None) -> Figure:
    """Climb rate h' = V sin(gamma) [m/s] (eq. 1) with the climb and descent limits dashed."""
    standalone = ax is None
    fig, ax = _axes(ax)
    sc = log.scenario
    climb = log.states[:, :, V] * np.sin(log.states[:, :, GAMMA])
    _series(ax, log.t, climb, f"{sc.name}, {log.method}: climb rate", "h' = V sin(gamma) [m/s]",
            _all_arrived_time(log))
    if sc.vehicle != "particle":
        e = sc.envelope
        ax.axhline(e.climb_rate_max, label=f"climb / descent limits (+{e.climb_rate_max:g} / "
                                           f"-{e.descent_rate_max:g} m/s)", **_LIMIT_STYLE)
        ax.axhline(-e.descent_rate_max, **_LIMIT_STYLE)
    return _finish_series(fig, ax, standalone)


def pair_distances(log, max_points: int = MAX_SERIES_POINTS):
    """Horizontal distance of every pair of active UAVs over time.

    Returns
    -------
    t : ndarray (K',)
        Decimated log times [s].
    pairs : ndarray (P, 2)
        UAV indices of each pair (i < j).
    horizontal : ndarray (K', P)
        Horizontal distance [m].
    vertical : ndarray (K', P)
        Absolute altitude difference [m].
    """
    idx = _decimate(len(log.t), max_points)
    act = np.flatnonzero(_active(log))
    i, j = np.triu_indices(len(act), 1)
    i, j = act[i], act[j]
    s = log.states[idx]
    dx = s[:, i, X] - s[:, j, X]
    dy = s[:, i, Y] - s[:, j, Y]
    return log.t[idx], np.column_stack((i, j)), np.hypot(dx, dy), np.abs(s[:, i, H] - s[:, j, H])


def _closest_level_pair(tree: cKDTree, pos: np.ndarray, h_pr: float, k: int = 8) -> float:
    """Smallest horizontal distance between two UAVs less than ``h_pr`` apart vertically (exact).

    A candidate from each UAV's ``k`` horizontally nearest (doubling ``k`` while no candidate is
    found), then confirmed by the pairs closer than the candidate (``query_pairs``), so no pair
    is missed and no N^2 array is built. ``inf`` when no two UAVs are ever within ``h_pr``.
    """
    n = len(pos)
    best = np.inf
    kk = min(k + 1, n)
    while True:
        d, nb = tree.query(pos[:, :2], k=kk)
        level = np.abs(pos[nb[:, 1:], 2] - pos[:, None, 2]) < h_pr
        cand = np.where(level, d[:, 1:], np.inf)
        best = float(cand.min())
        if np.isfinite(best) or kk >= n:
            break
        kk = min(2 * kk, n)
    if not np.isfinite(best):
        return np.inf
    pairs = tree.query_pairs(best, output_type="ndarray")
    if len(pairs):
        ok = np.abs(pos[pairs[:, 0], 2] - pos[pairs[:, 1], 2]) < h_pr
        if np.any(ok):
            p = pairs[ok]
            best = min(best, float(np.min(np.hypot(*(pos[p[:, 0], :2] - pos[p[:, 1], :2]).T))))
    return best


def nearest_neighbour_distances(log, max_points: int = 300):
    """Each UAV's horizontal nearest-neighbour distance over time, by k-d tree (no N^2 array).

    Returns
    -------
    t : ndarray (K',)
        Decimated log times [s].
    nearest : ndarray (K', N)
        Horizontal distance from each active UAV to the horizontally nearest other one [m].
    closest_level : ndarray (K',)
        Smallest horizontal distance between two UAVs less than h_pr apart vertically, the
        separation that counts for LoS (NaN when no pair is) [m].
    """
    idx = _decimate(len(log.t), max_points)
    act = np.flatnonzero(_active(log))
    h_pr = log.scenario.protection_height
    near = np.full((len(idx), len(act)), np.nan)
    level = np.full(len(idx), np.nan)
    for r, s in enumerate(log.states[idx][:, act]):
        tree = cKDTree(s[:, :2])
        d, _ = tree.query(s[:, :2], k=2)
        near[r] = d[:, 1]
        m = _closest_level_pair(tree, s[:, :3], h_pr)
        level[r] = m if np.isfinite(m) else np.nan
    return log.t[idx], near, level


def plot_separation(log, ax=None) -> Figure:
    """Panel (d): horizontal distance between UAVs over time, protection radius r_pr dotted.

    Up to :data:`MAX_PAIR_LINES` pairs every pair is a line: blue while the pair is within h_pr
    vertically (a distance below r_pr is then a loss of separation), light grey while it is
    vertically separated. The bold black line is the closest pair within h_pr vertically, whose
    minimum is ``min_separation_m`` (docs/design.md, "Metrics"). Beyond that, percentiles of each
    UAV's
    nearest-neighbour distance (:func:`nearest_neighbour_distances`). The field's equilibrium
    distance ``r_cr (b/a)^(1/(beta-alpha))`` is dash-dotted when the preset attracts (a > 0).
    The vertical range covers the flight up to the last arrival (UAVs loitering in the
    destination zone afterwards drift far apart; their lines leave the top).
    """
    standalone = ax is None
    fig, ax = _axes(ax)
    sc = log.scenario
    n_act = int(np.count_nonzero(_active(log)))
    if n_act < 2:
        raise ValueError("plot_separation: needs at least two active UAVs")
    n_pairs = n_act * (n_act - 1) // 2
    arr = _all_arrived_time(log)
    if n_pairs <= MAX_PAIR_LINES:
        t, pairs, dh, dv = pair_distances(log)
        same_level = dv < sc.protection_height
        ax.plot(t, dh, color="0.8", lw=0.6)
        ax.plot(t, np.where(same_level, dh, np.nan), color="C0", lw=0.7, alpha=0.6)
        ax.plot([], [], color="C0", lw=0.7, label=f"each pair ({n_pairs}), |dh| < h_pr")
        ax.plot([], [], color="0.8", lw=0.7, label="each pair, vertically separated")
        lvl = np.where(same_level, dh, np.inf).min(axis=1)
        spread = dh
    else:
        t, near, lvl = nearest_neighbour_distances(log)
        p5, med, p95 = np.nanpercentile(near, [5, 50, 95], axis=1)
        ax.fill_between(t, p5, p95, color="C0", alpha=0.3, lw=0, label="nearest neighbour (horizontal), 5-95 %")
        ax.plot(t, med, color="C0", lw=1.0, label=f"nearest neighbour, median ({n_act} UAVs)")
        ax.plot(t, near.min(axis=1), color="C0", lw=0.6, ls="--", label="nearest neighbour, minimum")
        spread = p95[:, None]
    lvl = np.where(np.isfinite(lvl), lvl, np.nan)
    low = f"min {np.nanmin(lvl):.2f} m" if np.any(np.isfinite(lvl)) else "never within h_pr"
    ax.plot(t, lvl, color="black", lw=1.5, label=f"closest pair with |dh| < h_pr ({low})")
    ax.axhline(sc.protection_radius, color="crimson", ls=":", lw=1.8,
               label=f"protection radius r_pr = {sc.protection_radius:g} m")
    fp = sc.field_params.resolved()
    r_eq = None
    if fp.a and fp.a > 0 and fp.beta > fp.alpha:
        r_eq = fp.equilibrium_distance * (fp.b / fp.a) ** (1.0 / (fp.beta - fp.alpha))
        ax.axhline(r_eq, color="0.3", ls="-.", lw=1.0, label=f"field equilibrium distance {r_eq:.3g} m")
    if arr is not None:
        ax.axvline(arr, color="0.4", ls=":", lw=1.0, label=f"all arrived ({arr:.1f} s)")
    flying = t <= arr if arr is not None else np.ones(len(t), dtype=bool)
    vals = spread[flying] if np.any(flying) else spread
    top = float(np.nanpercentile(vals, 99)) if np.any(np.isfinite(vals)) else 1.0
    top = max(top, 3.0 * sc.protection_radius, 1.5 * (r_eq or 0.0))
    ax.set_xlim(0.0 if t[0] <= 0.1 * t[-1] else t[0], t[-1])
    ax.set_ylim(0.0, 1.05 * top)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("horizontal distance [m]")
    ax.set_title(f"{sc.name}, {log.method}: distance between UAVs", fontsize=10)
    ax.grid(alpha=0.3)
    return _finish_series(fig, ax, standalone)


def plot_summary(log) -> Figure:
    """The paper's four panels on one page: (a) 2-D paths, (b) speed, (c) heading, (d) distance."""
    x0, x1, y0, y1 = _map_extent(log.scenario, log)
    top_h = float(np.clip(13.6 * (y1 - y0) / (x1 - x0), 2.5, 7.0))
    # fixed margins in inches (a layout engine would double the drawing time)
    fig_h = 0.7 + top_h + 0.85 + 3.8 + 0.55
    fig = _new_figure((15.0, fig_h))
    gs = fig.add_gridspec(2, 3, height_ratios=[top_h, 3.8], left=0.05, right=0.985, top=1.0 - 0.7 / fig_h,
                          bottom=0.55 / fig_h, hspace=0.85 / (0.5 * (top_h + 3.8)), wspace=0.2)
    panels = [fig.add_subplot(gs[0, :])] + [fig.add_subplot(gs[1, k]) for k in range(3)]
    plot_trajectories_2d(log, ax=panels[0])
    plot_speed(log, ax=panels[1])
    plot_heading(log, ax=panels[2])
    if np.count_nonzero(_active(log)) >= 2:
        plot_separation(log, ax=panels[3])
    else:
        panels[3].set_axis_off()
    for a, tag in zip(panels, "abcd"):
        if a.axison:
            a.set_title(f"({tag}) " + a.get_title().split(": ", 1)[-1], fontsize=10)
    arr = _all_arrived_time(log)
    fig.suptitle(f"{log.scenario.name}, method {log.method}, seed {log.seed}"
                 + (f": all UAVs in the destination zone at t = {arr:.1f} s" if arr is not None else
                    f": not all UAVs arrived by t = {log.t[-1]:.1f} s"), fontsize=11, y=1.0 - 0.15 / fig_h)
    return fig


# ---------------------------------------------------------------------------------------------
# margins to the limits
MAX_MARGIN_LINES = 200
"""Above this many UAVs a margin panel shows the 5-95 % band and the extremes, not one line per UAV."""


@dataclass(frozen=True)
class MarginSeries:
    """Margins to the limits over a run, as plain arrays (this module computes none of them).

    Attributes
    ----------
    t : ndarray (K,)
        Log times [s].
    margins : dict
        Limit name -> (K, N) margin over the limit's range (0: at the limit, below 0: beyond it;
        NaN where a UAV does not fly). Columns are the UAVs as numbered in ``trajectory.csv``.
    ranges : dict, optional
        Limit name -> its range, in ``units`` (to print the tightest margin in the limit's units).
    units : dict, optional
        Limit name -> unit of its range.
    """

    t: np.ndarray
    margins: dict
    ranges: dict | None = None
    units: dict | None = None


def tightest_uavs(margins: dict) -> dict[str, tuple[int, float]]:
    """For each limit of ``margins`` (None values skipped): the UAV (column, 0-based as the
    CSV's ``uav``) with the smallest minimum margin over the run, and that minimum; ``(-1, nan)``
    when no UAV has a finite margin."""
    out = {}
    for lim, m in margins.items():
        if m is None:
            continue
        m = np.asarray(m, float)
        per = np.where(np.isfinite(m), m, np.inf).min(axis=0) if m.size else np.array([])
        if not per.size or not np.isfinite(per).any():
            out[lim] = (-1, float("nan"))
            continue
        i = int(np.argmin(per))
        out[lim] = (i, float(per[i]))
    return out


def plot_margins(t, margins: dict, ranges: dict | None = None, units: dict | None = None,
                 title: str | None = None, near: float = MARGIN_NEAR_FRACTION) -> Figure:
    """Each limit's margin over its range against time: one panel per limit that applies.

    ``margins`` maps a limit to a (K, N) array of margins over the limit's range (None: the limit
    does not apply, no panel), as :class:`MarginSeries`. Every UAV is a thin grey line (above
    :data:`MAX_MARGIN_LINES` UAVs, the 5-95 % band and the extremes); the UAV with the smallest
    minimum (:func:`tightest_uavs`) is highlighted and labelled "UAV <uav>" as in the CSV, its
    minimum marked. The 0 line is the limit; the region below it (violated) is shaded red, the
    near band ``[0, near)`` orange. The vertical range is cut at about one range above the
    tightest margin, so wide margins leave the top.

    Raises
    ------
    ValueError
        When no limit applies, or ``t`` does not match the margins' rows.
    """
    t = np.asarray(t, float)
    items = [(lim, np.asarray(m, float)) for lim, m in margins.items() if m is not None]
    if not items:
        raise ValueError("plot_margins: no limit applies (every margin is None)")
    for lim, m in items:
        if m.ndim != 2 or m.shape[0] != len(t):
            raise ValueError(f"plot_margins: margins[{lim!r}] has shape {m.shape}, expected ({len(t)}, N)")
    ranges, units = ranges or {}, units or {}
    tight = tightest_uavs(dict(items))
    ncol = min(3, len(items))
    nrow = -(-len(items) // ncol)
    fig = _new_figure((4.3 * ncol, 2.5 * nrow + 0.7), "constrained")
    axes = fig.subplots(nrow, ncol, sharex=True, squeeze=False).ravel()
    for ax in axes[len(items):]:
        ax.set_axis_off()
    base = _decimate(len(t), MAX_SERIES_POINTS)
    for ax, (lim, m) in zip(axes, items):
        i, lo = tight[lim]
        idx = base
        if i >= 0:
            idx = np.union1d(base, [int(np.nanargmin(np.where(np.isfinite(m[:, i]), m[:, i], np.inf)))])
        td, md = t[idx], m[idx]
        n = m.shape[1]
        finite = md[np.isfinite(md)]
        if n <= MAX_MARGIN_LINES:
            ax.plot(td, md, color="0.65", lw=0.5, zorder=2)
            ax.plot([], [], color="0.65", lw=0.5, label=f"each UAV ({n})")
        elif finite.size:
            with np.errstate(all="ignore"):
                q0, q5, q95, q100 = np.nanpercentile(md, [0, 5, 95, 100], axis=1)
            ax.fill_between(td, q0, q100, color="0.85", lw=0, zorder=1, label=f"min-max of {n} UAVs")
            ax.fill_between(td, q5, q95, color="0.65", lw=0, zorder=1, label="5-95 %")
        rng, unit = ranges.get(lim), units.get(lim, "")
        if i >= 0:
            k = int(np.argmin(np.where(np.isfinite(m[:, i]), m[:, i], np.inf)))
            in_units = (f" = {lo * rng:.3g} {unit}".rstrip() if rng is not None and np.isfinite(rng) else "")
            ax.plot(td, md[:, i], color="C0", lw=1.6, zorder=4, label=f"UAV {i}: tightest, min {lo:.3g}{in_units}")
            ax.plot([t[k]], [lo], "o", color="C0", ms=4, zorder=5)
        else:
            ax.text(0.5, 0.5, "no UAV flying", transform=ax.transAxes, ha="center", va="center", color="0.4")
        top_data = float(finite.max()) if finite.size else 1.0
        y_lo = min(-0.15, 1.15 * lo) if np.isfinite(lo) else -0.15
        y_hi = max(min(top_data, (lo if np.isfinite(lo) else 0.0) + 1.0), near * 2.5) * 1.05
        ax.axhspan(y_lo, 0.0, color="crimson", alpha=0.12, lw=0, zorder=0, label="violated (< 0)")
        ax.axhspan(0.0, near, color="orange", alpha=0.2, lw=0, zorder=0, label=f"near (< {near:.0%} of range)")
        ax.axhline(0.0, color="crimson", lw=1.0, zorder=3)
        ax.set_ylim(y_lo, y_hi)
        if len(t):
            ax.set_xlim(t[0], t[-1])
        head = lim.replace("_", " ")
        if rng is not None and np.isfinite(rng):
            head += f" (range {rng:.3g} {unit})".replace(" )", ")")
        ax.set_title(head, fontsize=9)
        ax.set_ylabel("margin / range", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="best", framealpha=0.85)
    for ax in axes[max(0, len(items) - ncol):len(items)]:
        ax.set_xlabel("t [s]", fontsize=8)
    fig.suptitle(title or "margins to the limits (0: at the limit)", fontsize=10)
    return fig


# ---------------------------------------------------------------------------------------------
# animation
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


# ---------------------------------------------------------------------------------------------
def plot_filter_activity(t, active, families, change, slack=None, fallback=None, flying=None,
                         slack_tol: float = 1e-2, title: str | None = None) -> Figure:
    """The safety filter's activity against time: plain arrays over the filter's steps.

    Top panel: the share of the flying UAVs with each barrier family active (``active`` (K, N, F)
    bool, names ``families``; one line per family that was ever active), with the steps where a
    UAV's ``slack`` (K, N) exceeded ``slack_tol`` (m/s^2) and those where a UAV flew the
    ``fallback`` (K, N) bool marked at the share of UAVs concerned. Bottom panel: the mean and the
    maximum over the flying UAVs of the filter's change ``change`` (K, N) = ``|u - u_ref|`` of the
    virtual controls (mixed m/s^2 and rad/s). ``flying`` (K, N) bool masks the UAVs taking part
    (default: all). Lines are decimated to :data:`MAX_SERIES_POINTS` samples; the events are all drawn.
    """
    t = np.asarray(t, float)
    change = np.asarray(change, float)
    k = len(t)
    n = change.shape[1] if change.ndim == 2 else 0
    active = np.zeros((k, n, 0), bool) if active is None else np.asarray(active, bool)
    fly = np.ones((k, n), bool) if flying is None else np.asarray(flying, bool)
    count = np.maximum(fly.sum(axis=1), 1)
    fig = _new_figure((9.5, 6.0), layout="constrained")
    ax_a, ax_c = fig.subplots(2, 1, sharex=True)
    idx = _decimate(k, MAX_SERIES_POINTS) if k else np.zeros(0, np.intp)
    share = (active & fly[:, :, None]).sum(axis=1) / count[:, None]       # (K, F)
    drawn = 0
    for f, name in enumerate(families):
        if f < share.shape[1] and share[:, f].any():
            ax_a.plot(t[idx], share[idx, f], lw=1.2, label=str(name))
            drawn += 1
    for arr, marker, color, label in ((None if slack is None else np.asarray(slack, float) > slack_tol,
                                       "x", "darkorange", f"slack > {slack_tol:g} m/s^2"),
                                      (fallback, "v", "crimson", "fallback")):
        if arr is None:
            continue
        ev = np.asarray(arr, bool) & fly
        steps = np.flatnonzero(ev.any(axis=1))
        if len(steps):
            ax_a.scatter(t[steps], ev[steps].sum(axis=1) / count[steps], marker=marker, s=18, color=color,
                         label=f"{label} ({int(ev.sum())} UAV-steps)", zorder=3)
            drawn += 1
    if not drawn:
        ax_a.text(0.5, 0.5, "no barrier family active, no slack, no fallback", transform=ax_a.transAxes,
                  ha="center", va="center", fontsize=9, color="0.4")
    else:
        ax_a.legend(fontsize=7, loc="upper right", ncols=2)
    ax_a.set_ylim(-0.03, 1.05)
    ax_a.set_ylabel("share of UAVs", fontsize=9)
    ax_a.set_title(title or "safety filter: active barrier families", fontsize=10)
    ok = fly & np.isfinite(change)
    cnt = ok.sum(axis=1)
    mean = np.where(cnt > 0, np.where(ok, change, 0.0).sum(axis=1) / np.maximum(cnt, 1), np.nan)
    top = np.where(cnt > 0, np.where(ok, change, -np.inf).max(axis=1, initial=-np.inf), np.nan)
    ax_c.plot(t[idx], top[idx], lw=1.0, color="0.45", label="max over UAVs")
    ax_c.plot(t[idx], mean[idx], lw=1.4, color="tab:blue", label="mean over UAVs")
    ax_c.set_ylabel("|u - u_ref|\n[m/s^2, rad/s]", fontsize=9)
    ax_c.set_xlabel("t [s]", fontsize=9)
    ax_c.legend(fontsize=7, loc="upper right")
    for ax in (ax_a, ax_c):
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    return fig


def _filter_record(log):
    """The arguments of :func:`plot_filter_activity` from a log's filter record, or None without one."""
    rep = getattr(log, "filter_reports", None) or {}
    if "change" not in rep or not len(rep["change"]):
        return None
    change = np.asarray(rep["change"], float)
    k, n = change.shape
    t = np.arange(k) * float(log.scenario.simulation.dt)
    act = _active(log)
    rt = getattr(log, "removal_time", None)
    if rt is None or len(rt) != n:
        fly = np.broadcast_to(act, (k, n))
    else:
        rt = np.asarray(rt, float)
        lost = np.isfinite(rt)
        fly = (act | lost)[None, :] & ~(lost[None, :] & (t[:, None] >= np.where(lost, rt, np.inf)[None, :] - 1e-9))
    families = tuple(log.extra.get("filter_families", ())) if isinstance(getattr(log, "extra", None), dict) else ()
    active = rep.get("active") if families else None
    return dict(t=t, active=active, families=families, change=change, slack=rep.get("slack"),
                fallback=rep.get("fallback"), flying=fly)


def uses_field(method: str) -> bool:
    """Whether the method ``method`` flies the field, by its name: ``field`` or ``field+...``
    (the registry's ``field`` and ``field+cbf``). The command line knows better: it passes
    ``field=`` whether the method's built controller is a :class:`FieldController`."""
    return method == "field" or str(method).startswith("field+")


def save_run_figures(log, out_dir, animate: bool = False, controller: FieldController | None = None,
                     max_frames: int = 120, field: bool | None = None,
                     margins: MarginSeries | None = None) -> list[Path]:
    """Write every figure of a run into ``out_dir`` under the names of :data:`FIGURE_FILES`.

    ``field.png`` (:func:`plot_field`, with ``controller`` or the scenario's own field
    controller) is written only for a method that flies the field: ``field``, or by default
    :func:`uses_field` of ``log.method``; ``bank.png`` only for the fixed-wing vehicle;
    ``margins.png`` (:func:`plot_margins`) only with ``margins`` (this module computes no margin:
    the command line passes those of :mod:`comparisons.metrics`); ``flight.gif`` only with
    ``animate`` (it takes a few seconds more); ``filter_activity.png``
    (:func:`plot_filter_activity`) only when the log has a safety filter's record.
    Each file appears whole or not at all (:func:`save_figure`).

    Returns
    -------
    list of Path
        The files written, in the order of :data:`FIGURE_FILES`.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    makers = [
        ("field", lambda: plot_field(log, controller)),
        ("trajectories_2d", lambda: plot_trajectories_2d(log)),
        ("trajectories_3d", lambda: plot_trajectories_3d(log)),
        ("speed", lambda: plot_speed(log)),
        ("heading", lambda: plot_heading(log)),
        ("separation", lambda: plot_separation(log)),
        ("bank", lambda: plot_bank(log)),
        ("climb_rate", lambda: plot_climb_rate(log)),
        ("margins", lambda: plot_margins(margins.t, margins.margins, margins.ranges, margins.units,
                                         title=f"{log.scenario.name}, {log.method}: margins to the limits "
                                               "(0: at the limit)")),
        ("summary", lambda: plot_summary(log)),
        ("filter_activity", lambda: plot_filter_activity(
            **record, title=f"{log.scenario.name}, {log.method}: safety filter activity")),
    ]
    record = _filter_record(log)
    if field is None:
        field = uses_field(str(log.method))
    written = []
    for key, make in makers:
        if key == "field" and not field:
            continue
        if key == "margins" and (margins is None or all(m is None for m in margins.margins.values())):
            continue
        if key == "bank" and log.scenario.vehicle == "particle":
            continue
        if key == "separation" and np.count_nonzero(_active(log)) < 2:
            continue
        if key == "filter_activity" and record is None:
            continue
        written.append(save_figure(make(), out / FIGURE_FILES[key]))
    if animate:
        written.append(animate_flight(log, out / FIGURE_FILES["animation"], max_frames=max_frames))
    return written


__all__ = [
    "FIGURE_FILES", "FieldGrid", "field_vectors", "field_controller_for", "plot_field", "plot_trajectories_2d",
    "plot_trajectories_3d", "plot_speed", "plot_heading", "plot_separation", "plot_bank", "plot_climb_rate",
    "plot_summary", "animate_flight", "save_run_figures", "save_figure", "pair_distances",
    "nearest_neighbour_distances", "MANY_UAVS", "MAX_PAIR_LINES", "MarginSeries", "plot_margins",
    "tightest_uavs", "uses_field", "MARGIN_NEAR_FRACTION", "plot_filter_activity",
]
