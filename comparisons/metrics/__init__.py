"""Metrics of one logged run, as docs/design.md ("Metrics") defines them; one function per metric.

Every function takes a :class:`fieldctl.simulator.RunLog` and returns a number;
:func:`compute_metrics` gathers them under the flat keys of :data:`METRIC_KEYS` (the columns of
``results.csv`` and the keys of ``metrics.json``). The research metrics follow the air-traffic
literature that BlueSky's conflict-resolution studies use
(docs/references.md, "Research metrics"): IPR, DEP, intrusion severity, route efficiency and work;
the swarm metrics follow SwarmLab / Vasarhelyi et al. (docs/references.md, "Swarm metrics").

Conventions (the choices of this module; docs/design.md, "Metrics", summarises them)
------------------------------------------------------------------------------------
Undefined values
    A metric that has no value for a run (no pair ever co-altitude, nothing arrived, no
    obstacle, no filter solve, no reference run) is ``float('nan')`` in the dict, ``null`` in
    JSON (:func:`to_jsonable`) and an empty cell in ``results.csv``. Never a sentinel number.
Time weights
    Logged sample ``k >= 1`` stands for the interval ``(t[k-1], t[k]]`` that ends at it (the
    controls of row ``k`` are the ones held over that interval); sample 0 stands for no time.
    Durations ("time in LoS", "time in violation") and integrals (work, control effort) use
    these backward rectangle weights ``w[k] = t[k] - t[k-1]``, ``w[0] = 0``.
Pairs
    A pair is unordered and counted once. Pair searches use a k-d tree (scipy ``cKDTree``)
    within the relevant radius per step, so no N x N array is built.
Separation in continuous time
    ``min_separation_m``, ``min_scaled_separation``, ``los_pairs``, ``los_time_s`` and the
    intrusion severities are judged inside every simulation step, not at the logged samples
    (:mod:`fieldctl.separation`: the closest approach of each pair's relative motion over the
    step, with the vertical overlap of the cylinder zone), so ``log_every`` changes none of them.
    ``separation_interp_bound_m`` is the largest error of the linear motion assumed inside a
    step (``A dt^2 / 4`` for the vehicle's acceleration bound A). A log built without the
    simulator is judged the same way between its samples.
Taking part
    At each logged sample only the UAVs flying then take part (:func:`flying`): those flagged
    ``active`` and, in a log with UAV losses (``removal_time``), those not yet removed; a lost
    UAV's rows after its removal (which repeat its last state) are ignored, its flight before
    the loss counts. The per-UAV outcome metrics (arrival, time to destination, path
    efficiency) are taken over the UAVs still ``active`` at the end: a UAV lost by an injected
    fault is not a failure to arrive.
Envelope: flown violations and saturated commands
    Two kinds of keys. *Flown* limits, judged on the logged states (:func:`envelope_violations`):
    ``envelope_<V|climb_rate|descent_rate|h>_<count|time_s|excess>`` (logged samples in
    violation, UAV-seconds, worst excess in m/s or m) and their total ``envelope_violations``,
    the count the tables' success criterion requires to be 0. Bank, load factor and thrust are
    clipped before they act, so their flown values cannot exceed the limits and have no flown
    keys. Instead the simulator counts, at every simulation step (independent of ``log_every``)
    and per UAV-step, the *commands that had to be saturated*
    (:class:`fieldctl.vehicle.SaturationTally`, handed over as ``log.extra["saturation"]``):
    ``envelope_<phi|n|T|roll_rate>_saturated_count`` (UAV-steps whose demanded value, the
    unclipped inverse of the virtual controls the method or filter asked for, lay beyond the
    limit), ``..._saturated_time_s`` (that count times dt, UAV-seconds) and
    ``envelope_<lim>_demand_excess`` (the worst demanded excess: rad, g, N, rad/s; 0 if none).
    The roll rate is saturated when the commanded bank lies further from the bank flown over the
    previous step than ``roll_rate_max * dt`` (only with ``roll_rate_max_deg``; otherwise its
    count is 0 and its excess NaN). ``envelope_saturations`` counts the UAV-steps with any of
    them saturated. ``envelope_autopilot_saturations`` counts, apart, the UAV-steps where the
    autopilot's LQR law demanded bank, load factor or thrust beyond the limits before it clipped
    them (how hard the commanded velocities drive the tracking loop; per limit in
    ``log.extra["saturation"]["autopilot"]``); a filter's virtual controls do not pass that
    stage. Saturations are reported beside ``envelope_violations``, not in it. The particle has
    none of these limits (counts 0, excesses NaN); a fixed-wing log built without the simulator
    has no tally (all NaN: not measured).
Margins to every limit
    ``margin_<limit>_<min|min_norm|time_near_s>`` for each of :data:`MARGIN_LIMITS`: the
    tightest margin (negative beyond the limit), the same over the limit's range, and the
    UAV-seconds (pair-seconds for separation) within 10 % of the range. Clamped limits (bank,
    load factor, thrust, roll rate) are judged on the demand (the tally's tightest demand over
    every simulation step). The comment of the "margins" section below defines them.
Streamed runs
    The metrics that need the logged rows are made of tallies fed chunk by chunk
    (:class:`~comparisons.metrics.track.TrackMetrics` and the ``*Tally`` classes of each module):
    a function given a log feeds them the whole log as one chunk; a run flown with a
    ``TrackMetrics`` as the simulator's ``track`` (``fieldctl run``) fed them as it went and keeps
    no full-resolution log (``RunLog.track_summary``), and the functions read its tallies. The
    counts, minima and maxima are the same either way; the sums over rows may differ in the last
    digits (summation order).
"""

# The package's modules, each importing only those before it: keys (the metric keys and
# constants), _common (time weights, taking part, pair searches, scan_pairs), separation (LoS,
# intrusion, conflicts), paths (arrival, paths, clearance, work, effort), envelope, margins (with
# the section comment that defines the margin keys), filters (the safety filter's figures),
# swarm, record (compute_metrics, the empty row, JSON) and track (TrackMetrics, the tallies of a
# streamed run); this module re-exports their public names.
from fieldctl.simulator import BARRIER_FAMILIES
from fieldctl.vehicle import MARGIN_NEAR_FRACTION, SATURATION_LIMITS

from ._common import PairScan, flying, flying_at, scan_pairs, time_weights
from .envelope import envelope_excess, envelope_saturations, envelope_violations
from .filters import filter_activity, filter_change, filter_count, filter_slack_max, filter_solve_us, filter_sum
from .keys import (CONFLICT_INTERVAL_S, CONFLICT_LOOKAHEAD_S, ENVELOPE_LIMITS, MARGIN_LIMITS, MARGIN_PARTS,
                   MARGIN_UNITS, METRIC_KEYS, PLANNER_SUMMARY_DEFAULTS, STRING_KEYS, TIMING_KEYS)
from .keys import MARGIN_SERIES_REACH as MARGIN_SERIES_REACH
from .keys import MAX_SWARM_SAMPLES as MAX_SWARM_SAMPLES
from .keys import NAN as NAN
from .margins import flown_margins, margin_ranges, margin_series, margins, obstacle_clearances
from .paths import (arrived_fraction, control_effort, extra_distance_pct, filter_change_effort, min_obstacle_clearance,
                    path_efficiency, path_lengths, time_to_destination, work)
from .paths import min_manned_clearance as min_manned_clearance
from .record import (compute_metrics, compute_us_per_uav_step, empty_metrics, from_jsonable, planner_solve_times,
                     to_jsonable)
from .separation import (ConflictScan, conflict_episodes, conflict_pair_keys, conflicts, dep, intrusion_severities,
                         intrusion_severity_max, intrusion_severity_mean, ipr, los_pairs, los_time,
                         min_scaled_separation, min_separation, scan_conflicts)
from .swarm import equilibrium_distance, formation_shape_error, steady_samples, swarm_order, swarm_union
from .track import (ClearanceTally, ConflictTally, EffortTally, EnvelopeTally, MarginTally, PathTally, SwarmTally,
                    TrackMetrics)


__all__ = [
    "METRIC_KEYS", "TIMING_KEYS", "ENVELOPE_LIMITS", "SATURATION_LIMITS", "CONFLICT_LOOKAHEAD_S", "CONFLICT_INTERVAL_S",
    "compute_metrics", "empty_metrics", "to_jsonable", "from_jsonable", "scan_pairs", "PairScan",
    "time_weights", "min_separation", "min_scaled_separation", "los_pairs", "los_time",
    "intrusion_severities", "intrusion_severity_max", "intrusion_severity_mean", "conflicts",
    "conflict_pair_keys", "conflict_episodes", "scan_conflicts", "ConflictScan", "PLANNER_SUMMARY_DEFAULTS",
    "STRING_KEYS", "ipr", "dep", "arrived_fraction", "time_to_destination",
    "min_obstacle_clearance", "path_lengths", "path_efficiency", "extra_distance_pct", "work",
    "control_effort", "filter_change_effort", "envelope_excess", "envelope_violations", "envelope_saturations",
    "filter_count", "filter_sum", "filter_slack_max", "filter_change", "filter_activity", "BARRIER_FAMILIES",
    "filter_solve_us", "steady_samples", "swarm_order", "swarm_union", "equilibrium_distance",
    "formation_shape_error", "compute_us_per_uav_step", "planner_solve_times", "flying", "flying_at",
    "MARGIN_LIMITS", "MARGIN_PARTS", "MARGIN_UNITS", "MARGIN_NEAR_FRACTION", "margins", "margin_ranges",
    "flown_margins", "obstacle_clearances", "margin_series", "TrackMetrics", "EnvelopeTally", "MarginTally",
    "ClearanceTally", "PathTally", "EffortTally", "ConflictTally", "SwarmTally",
]
