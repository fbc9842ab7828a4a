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

# The package's modules, each importing only those before it: _common (figures, log helpers,
# saving), _map (obstacles, destinations, paths on a map), field_map, trajectories, series
# (time series, distances, the summary page), margins, animation, filter_activity, and
# run_figures (every figure of a run); this module re-exports their public names.
from ..vehicle import MARGIN_NEAR_FRACTION
from ._common import DPI as DPI
from ._common import MANY_UAVS, MAX_PAIR_LINES, field_controller_for, save_figure
from ._common import MAX_SERIES_POINTS as MAX_SERIES_POINTS
from ._common import _decimate as _decimate
from ._map import UNBOUNDED_HEIGHT as UNBOUNDED_HEIGHT
from .animation import animate_flight
from .field_map import FieldGrid, field_vectors, plot_field
from .filter_activity import plot_filter_activity
from .margins import MAX_MARGIN_LINES as MAX_MARGIN_LINES
from .margins import MarginSeries, plot_margins, tightest_uavs
from .run_figures import FIGURE_FILES, save_run_figures, uses_field
from .series import (nearest_neighbour_distances, pair_distances, plot_bank, plot_climb_rate, plot_heading,
                     plot_separation, plot_speed, plot_summary)
from .series import _closest_level_pair as _closest_level_pair
from .trajectories import plot_trajectories_2d, plot_trajectories_3d


__all__ = [
    "FIGURE_FILES", "FieldGrid", "field_vectors", "field_controller_for", "plot_field", "plot_trajectories_2d",
    "plot_trajectories_3d", "plot_speed", "plot_heading", "plot_separation", "plot_bank", "plot_climb_rate",
    "plot_summary", "animate_flight", "save_run_figures", "save_figure", "pair_distances",
    "nearest_neighbour_distances", "MANY_UAVS", "MAX_PAIR_LINES", "MarginSeries", "plot_margins",
    "tightest_uavs", "uses_field", "MARGIN_NEAR_FRACTION", "plot_filter_activity",
]
