"""Every figure of one run under stable names: :data:`FIGURE_FILES` and :func:`save_run_figures`.

Which figures a run gets (the field map only for a method that flies the field,
:func:`uses_field`; the bank angle only for the fixed-wing vehicle; the margins only when
given; the filter's activity only with a safety filter's record; the animation only on
request), each written whole or not at all.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..field import FieldController
from ._common import _active, save_figure
from .animation import animate_flight
from .field_map import plot_field
from .filter_activity import _filter_record, plot_filter_activity
from .margins import MarginSeries, plot_margins
from .series import plot_bank, plot_climb_rate, plot_heading, plot_separation, plot_speed, plot_summary
from .trajectories import plot_trajectories_2d, plot_trajectories_3d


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
