"""Time series of a run (the paper's Figs. 17, 18, 22, 23, 27, 28, panel (d)) and the summary page.

Ground speed, heading, bank angle and climb rate against time with the envelope's limits (one
line per UAV, or percentile bands for many UAVs); the horizontal distance between UAVs
(:func:`pair_distances`, or by k-d tree :func:`nearest_neighbour_distances` for many pairs)
with the protection radius; and :func:`plot_summary`, the paper's panels (a)-(d) on one page.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from scipy.spatial import cKDTree

from ..vehicle import CHI, GAMMA, H, PHI, V, X, Y
from ._common import (MANY_UAVS, MAX_PAIR_LINES, MAX_SERIES_POINTS, _active, _all_arrived_time, _axes, _decimate,
                      _legend, _new_figure, _uav_colors)
from ._map import _map_extent
from .trajectories import plot_trajectories_2d


_LIMIT_STYLE = dict(color="crimson", ls="--", lw=1.2)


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
