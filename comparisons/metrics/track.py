"""The metrics of a run judged as it streams: the tallies of every metric that needs the logged
rows, fed chunk by chunk so that the run's full-resolution log need not be kept.

:class:`TrackMetrics` is the ``track`` of :class:`fieldctl.simulator.Simulator`: the simulator
hands it its logged rows in chunks (:meth:`TrackMetrics.add`) instead of keeping them, and
the log of the run carries :meth:`TrackMetrics.finish`'s tallies as ``RunLog.track_summary``
(with a thinned copy of the rows, for a look at the track). The metric functions read a log's
tallies when it has them; otherwise they feed the same tallies the whole log as one chunk, so
each metric has one implementation:

=============================  ===============================================================
tally                          metrics
=============================  ===============================================================
:class:`EnvelopeTally`         ``envelope_<V|climb_rate|descent_rate|h>_*``, ``envelope_violations``
:class:`MarginTally`           ``margin_<flown limit>_*``, ``margin_separation_time_near_s``
:class:`ClearanceTally`        ``min_obstacle_clearance_m``, ``min_manned_clearance_m``,
                               ``margin_<obstacle|manned>_*``
:class:`PathTally`             ``path_efficiency``, ``extra_distance_pct``
:class:`EffortTally`           ``work_J``, ``control_effort``, ``filter_change_effort``
:class:`ConflictTally`         ``conflicts``, ``conflict_episodes``, ``ipr``, ``dep``
:class:`SwarmTally`            ``swarm_order``, ``swarm_union``, ``formation_shape_error``
=============================  ===============================================================

The other metrics need no rows: separation is judged by the simulator at every step
(``RunLog.separation``), the saturations by its :class:`fieldctl.vehicle.SaturationTally`, the
filter's figures by :class:`fieldctl.stream.FilterTally`, arrival from the arrival times.

Which UAVs take part at a row (:func:`~comparisons.metrics.flying`) depends on the removal times
of the UAVs lost, which the flight sets when a loss comes due, at the time of the last row
logged: the simulator therefore hands a row over only once the next row is logged (or the run
ended), when its mask is final. A chunk's integer, minimum and maximum figures are those of the
whole log; its sums (times, work, efforts, path lengths) are summed chunk by chunk, so they may
differ from the whole log's in the last digits.

Memory: one chunk of rows and its temporaries, the tallies' O(N) arrays, the conflict pairs seen,
the steady samples' rows (at most :data:`~comparisons.metrics.MAX_SWARM_SAMPLES`) and the logged
times; the steady phase's candidate rows wait on disk (:class:`SwarmTally`).
"""

from __future__ import annotations

import numpy as np

from ._common import Chunk, flying_rows
from .envelope import EnvelopeTally
from .keys import CONFLICT_INTERVAL_S, CONFLICT_LOOKAHEAD_S
from .margins import MarginTally
from .paths import ClearanceTally, EffortTally, PathTally
from .separation import ConflictTally
from .swarm import SwarmTally


class TrackMetrics:
    """The tallies of a streamed run (the simulator's ``track``; module docstring).

    Parameters
    ----------
    scenario : Scenario
    lookahead_s, interval_s : float
        The conflict metric's look-ahead and detection interval.
    swarm : bool
        Keep the steady phase's samples for the swarm metrics (False: no temporary file, and
        the swarm metrics of the log are NaN; e.g. for a reference run judged for its conflicts).

    Examples
    --------
    >>> from fieldctl.scenario import load_scenario
    >>> from fieldctl.simulator import simulate
    >>> from comparisons.methods import build_method
    >>> from comparisons.metrics import compute_metrics
    >>> sc = load_scenario("circle-4").with_overrides(simulation={"t_max": 12.0})
    >>> full = simulate(sc, *build_method("field", sc, 0))
    >>> lean = simulate(sc, *build_method("field", sc, 0), track=TrackMetrics(sc))
    >>> lean.track_summary is not None, len(lean.t) < len(full.t)
    (True, True)
    >>> compute_metrics(lean)["conflicts"] == compute_metrics(full)["conflicts"]
    True
    """

    def __init__(self, scenario, lookahead_s: float = CONFLICT_LOOKAHEAD_S, interval_s: float = CONFLICT_INTERVAL_S,
                 swarm: bool = True):
        self.scenario = scenario
        self.lookahead_s, self.interval_s, self.swarm = lookahead_s, interval_s, bool(swarm)
        self.tallies: dict | None = None
        self._prev: Chunk | None = None
        self._rows = 0

    def _start(self, n: int) -> None:
        sc = self.scenario
        tallies = [EnvelopeTally(sc), MarginTally(sc, n), ClearanceTally(sc), PathTally(n), EffortTally(sc),
                   ConflictTally(sc, n, self.lookahead_s, self.interval_s)]
        if self.swarm:
            tallies.append(SwarmTally(n))
        self.tallies = {t.key: t for t in tallies}

    def add(self, t: np.ndarray, states: np.ndarray, controls: np.ndarray, rates_ref: np.ndarray, rates: np.ndarray,
            active: np.ndarray, removal_time: np.ndarray | None, arrival_time: np.ndarray) -> None:
        """Take some consecutive logged rows: their times (k,), states (k, N, 6), flown controls,
        reference and flown virtual controls (k, N, 3), and the flight's ``active`` flags,
        ``removal_time`` and ``arrival_time`` (N,) as they stand (final for these rows: see the
        module docstring). The arrays may be reused by the caller once this returns."""
        if not len(t):
            return
        if self.tallies is None:
            self._start(states.shape[1])
        fly = np.array(flying_rows(active, removal_time, t))
        chunk = Chunk(np.asarray(t, float), states, controls, rates_ref, rates, fly, self._rows, self._prev)
        for tally in self.tallies.values():
            if isinstance(tally, PathTally):
                tally.add(chunk, arrival_time)
            else:
                tally.add(chunk)
        self._prev = chunk.last()
        self._rows += len(chunk)

    def finish(self, active: np.ndarray, arrival_time: np.ndarray) -> dict:
        """The run ended: the tallies (key -> tally), with the final ``active`` flags and
        ``arrival_time``; what ``RunLog.track_summary`` holds."""
        if self.tallies is None:
            self._start(len(active))
        swarm = self.tallies.get(SwarmTally.key)
        if swarm is not None:
            swarm.finish(arrival_time, active)
        self._prev = None
        return dict(self.tallies)


__all__ = ["TrackMetrics", "EnvelopeTally", "MarginTally", "ClearanceTally", "PathTally", "EffortTally",
           "ConflictTally", "SwarmTally"]
