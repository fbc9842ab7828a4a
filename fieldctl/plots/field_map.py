"""The field map (the paper's Figs. 14, 19, 24): the field sampled on a grid and drawn.

:class:`FieldGrid` and :func:`field_vectors` sample the destination attraction and the obstacle
repulsion (with the vortex of eq. 18) at one altitude; :func:`plot_field` draws them as unit
arrows over the whole area and, per obstacle, as a close-up with the streamlines of the
resultant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import ListedColormap, LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from ..field import FieldController
from ..obstacles import obstacle_distances
from ._common import _cruise_altitude, _new_figure, _scenario_of, field_controller_for
from ._map import (_draw_destination_2d, _draw_obstacles_2d, _extent, _height_label, _obstacle_name, _stretch,
                   _trajectory_lines)


_REDS = ListedColormap(colormaps["Reds"](np.linspace(0.35, 1.0, 256)), name="reds_visible")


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
