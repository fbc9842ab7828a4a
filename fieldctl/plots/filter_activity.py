"""The safety filter's activity against time: :func:`plot_filter_activity` and the log's record.

The share of flying UAVs with each barrier family active, the slack and fallback events, and
the filter's change of the virtual controls, from plain arrays; :func:`_filter_record` reads
those arrays from a log's safety-filter record (None without one).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ._common import MAX_SERIES_POINTS, _active, _decimate, _new_figure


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
