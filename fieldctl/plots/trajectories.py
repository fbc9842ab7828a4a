"""The flown paths (the paper's Figs. 15, 16, 20, 21, 25, 26): in the horizontal plane and in 3-D.

:func:`plot_trajectories_2d` (panel (a)) draws the paths over the obstacles' footprints and the
destination; :func:`plot_trajectories_3d` draws them with the obstacles as solids of their
heights (cylinders, prisms, spheres) and moving obstacles as their tracks.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

from ..obstacles import Cylinder, Prism
from ..vehicle import H, X, Y
from ._common import MANY_UAVS, _all_arrived_time, _axes, _cruise_altitude, _decimate, _legend, _new_figure, _uav_colors
from ._map import (UNBOUNDED_HEIGHT, _draw_destination_2d, _draw_obstacles_2d, _footprint, _height_label, _is_moving,
                   _map_extent, _map_figsize, _obstacle_bottom, _obstacle_name, _obstacle_top, _track_times,
                   _trajectory_lines)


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
