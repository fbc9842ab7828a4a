"""Margins to the limits against time: :class:`MarginSeries` and :func:`plot_margins`.

The margins are plain arrays computed elsewhere (the command line passes those of
:mod:`comparisons.metrics`); here they are held, the tightest UAV of each limit found
(:func:`tightest_uavs`) and drawn, one panel per limit, with the violated and near bands.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure

from ..vehicle import MARGIN_NEAR_FRACTION
from ._common import MAX_SERIES_POINTS, _decimate, _new_figure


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
