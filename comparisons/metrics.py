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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from fieldctl.obstacles import is_manned, obstacle_distances
from fieldctl.separation import SeparationSummary, track_separation
from fieldctl.simulator import BARRIER_FAMILIES
from fieldctl.vehicle import (ENVELOPE_TOLERANCE, GAMMA, H, MARGIN_NEAR_FRACTION, N_LOAD, PHI, SATURATION_LIMITS,
                              THRUST, V, velocity_vectors)

CONFLICT_LOOKAHEAD_S = 10.0
"""Look-ahead of the conflict metric [s]: the linear projection is checked this far ahead.

At the 14-16 m/s cruise of the built-in scenarios that is 140-160 m, some 50 protection radii;
BlueSky's 300 s for airliners with 5 NM zones is the same order of zone radii per look-ahead.
"""

CONFLICT_INTERVAL_S = 1.0
"""Conflict detection runs every this much simulated time (BlueSky's ``dtasas`` default, 1 s)."""

MAX_SWARM_SAMPLES = 200
"""At most this many evenly spaced samples of the steady phase feed the swarm metrics."""

ENVELOPE_LIMITS = ("V", "climb_rate", "descent_rate", "h")
"""The flown envelope limits checked on the logged states, in the order of the
``envelope_<limit>_<count|time_s|excess>`` keys."""

# SATURATION_LIMITS (bank, load factor, thrust, roll rate: the order of the
# ``envelope_<limit>_saturated_count`` / ``_saturated_time_s`` / ``_demand_excess`` keys) and
# ENVELOPE_TOLERANCE (relative, of ``max(1, |limit|)``: rounding is neither a violation nor a
# saturation) come from fieldctl.vehicle, where the simulator's saturation count uses them.

MARGIN_LIMITS = ("v_min", "v_max", "climb", "descent", "alt_floor", "alt_ceiling",
                 "bank", "load_factor", "thrust", "roll_rate", "separation", "obstacle", "manned")
"""The limits whose margins :func:`margins` reports, in the order of the ``margin_<limit>_*`` keys."""

MARGIN_PARTS = ("min", "min_norm", "time_near_s")
"""The figures of each margin: ``margin_<limit>_min`` (tightest margin, in the limit's units),
``_min_norm`` (the same over the limit's range) and ``_time_near_s`` (UAV- or pair-seconds within
:data:`MARGIN_NEAR_FRACTION` of the range of the limit, or beyond it)."""

MARGIN_SERIES_REACH = 3.0
"""How far [r_pr] :func:`margin_series` looks for a UAV's nearest co-altitude neighbour."""

MARGIN_UNITS = {"v_min": "m/s", "v_max": "m/s", "climb": "m/s", "descent": "m/s", "alt_floor": "m",
                "alt_ceiling": "m", "bank": "rad", "load_factor": "g", "thrust": "N", "roll_rate": "rad/s",
                "separation": "m", "obstacle": "m", "manned": "m"}
"""Units of ``margin_<limit>_min`` (``_min_norm`` is dimensionless, ``_time_near_s`` in seconds)."""

PLANNER_SUMMARY_DEFAULTS: dict = {
    "planner_failures": 0, "planner_fallbacks": 0, "planner_gap_max": float("nan"),
    "planner_slack_max": float("nan"), "planner_plan_min_separation_m": float("nan"),
    "planner_plans_with_los": 0, "planner_error_last": None,
}
"""Figures a centralized planner reports through its controller's ``summary()`` (copied into
``log.extra["planner_summary"]`` by the runner), with the values a method without a planner
gets: no failure, no fallback, no gap, slack or plan check, no error. ``planner_plan_min_separation_m``
and ``planner_plans_with_los`` come from the planner's separation check of its plans between
the discretization points, independent of the solver."""

STRING_KEYS = ("error", "planner_error_last")
"""Metric keys whose values are text (or None), not numbers."""

METRIC_KEYS: tuple[str, ...] = (
    "steps", "sim_time_s", "error",
    "min_separation_m", "min_scaled_separation", "los_pairs", "los_time_s", "separation_interp_bound_m",
    "conflicts", "conflict_episodes", "ipr", "dep", "dep_episodes",
    "intrusion_severity_max", "intrusion_severity_mean",
    "arrived_fraction", "time_to_destination_s", "min_obstacle_clearance_m", "min_manned_clearance_m",
    "path_efficiency", "extra_distance_pct", "work_J", "control_effort", "filter_change_effort",
    "envelope_violations",
    *[f"envelope_{lim}_{part}" for lim in ENVELOPE_LIMITS for part in ("count", "time_s", "excess")],
    "envelope_saturations",
    *[f"envelope_{lim}_{part}" for lim in SATURATION_LIMITS
      for part in ("saturated_count", "saturated_time_s", "demand_excess")],
    "envelope_autopilot_saturations",
    *[f"margin_{lim}_{part}" for lim in MARGIN_LIMITS for part in MARGIN_PARTS],
    "filter_interventions", "filter_infeasible", "filter_inaccurate", "filter_fallbacks",
    "filter_barrier_relaxed", "filter_rows_dropped", "filter_one_way_rows", "filter_slack_max",
    "filter_outside_safe_set", "filter_certified_relaxed",
    "filter_solve_us_p50", "filter_solve_us_p99",
    *[f"filter_{part}_share_{fam}" for fam in BARRIER_FAMILIES for part in ("active", "relaxed")],
    "filter_change_mean", "filter_change_p99",
    "swarm_order", "swarm_union", "formation_shape_error",
    "compute_us_per_uav_step_p50", "compute_us_per_uav_step_p99", "wall_time_s",
    "planner_solve_s", "planner_solve_max_s", "planner_solves",
    *PLANNER_SUMMARY_DEFAULTS,
)
"""Every key :func:`compute_metrics` returns, in column order."""

TIMING_KEYS: tuple[str, ...] = (
    "wall_time_s", "compute_us_per_uav_step_p50", "compute_us_per_uav_step_p99",
    "filter_solve_us_p50", "filter_solve_us_p99", "planner_solve_s", "planner_solve_max_s",
)
"""Keys measured with the wall clock: they differ between repeated runs; every other key is
a deterministic function of the scenario, the method and the seed."""

NAN = float("nan")


# --------------------------------------------------------------------------------------------
# helpers
def time_weights(t: np.ndarray) -> np.ndarray:
    """Backward rectangle weights ``w[k] = t[k] - t[k-1]``, ``w[0] = 0`` (see module docstring)."""
    t = np.asarray(t, float)
    if len(t) == 0:
        return np.zeros(0)
    return np.diff(t, prepend=t[0])


def flying_at(log, times) -> np.ndarray:
    """(len(times), N) mask of the UAVs taking part at each of ``times`` (see the module docstring)."""
    times = np.asarray(times, float)
    active = np.asarray(log.active, bool)
    removal = getattr(log, "removal_time", None)
    if removal is None:
        return np.broadcast_to(active, (len(times), len(active)))
    rt = np.asarray(removal, float)
    lost = np.isfinite(rt)
    gone = lost[None, :] & (times[:, None] >= np.where(lost, rt, np.inf)[None, :] - 1e-9)
    return (active | lost)[None, :] & ~gone


def flying(log) -> np.ndarray:
    """(K, N) mask of the UAVs taking part at each logged sample."""
    return flying_at(log, log.t)


def _members(mask_k: np.ndarray):
    """Indices of the UAVs taking part at one sample, or None when all do (no copy needed)."""
    return None if mask_k.all() else np.flatnonzero(mask_k)


def _take(rows: np.ndarray, idx):
    return rows if idx is None else rows[idx]


def _glob(idx, local):
    return local if idx is None else idx[local]


def _scaled(points: np.ndarray, r_pr: float, h_pr: float) -> np.ndarray:
    """Coordinates in which the protection zone is a sphere: h scaled by r_pr / h_pr (the
    spheroidal distance of docs/design.md, "The field")."""
    out = np.array(points[:, :3], float)
    out[:, 2] *= r_pr / h_pr
    return out


def _pairs_within(points: np.ndarray, radius: float) -> np.ndarray:
    """Unordered pairs (M, 2), i < j, whose Euclidean distance is at most ``radius``."""
    if len(points) < 2 or not radius > 0:
        return np.zeros((0, 2), dtype=np.intp)
    return cKDTree(points).query_pairs(radius, output_type="ndarray")


def scan_pairs(log) -> SeparationSummary:
    """The run's separation judged in continuous time (:mod:`fieldctl.separation`).

    A log from the simulator carries it (``log.separation``, judged at every simulation step,
    independent of ``log_every``); for any other log (built by hand, a plan, a track read back)
    the logged track is judged between its samples, the positions linear in between, with the
    same :func:`fieldctl.separation.track_separation`.
    """
    summary = getattr(log, "separation", None)
    if summary is not None:
        return summary
    sc = log.scenario
    states = np.asarray(log.states)
    if states.shape[0] == 0:
        return track_separation(np.zeros(0), np.zeros((0, states.shape[1] if states.ndim > 1 else 0, 3)),
                                sc.protection_radius, sc.protection_height)
    return track_separation(log.t, states[:, :, :3], sc.protection_radius, sc.protection_height, flying(log))


PairScan = SeparationSummary
"""The separation facts several metrics share (the name of earlier versions)."""


def _scan(log, scan):
    return scan if scan is not None else scan_pairs(log)


# --------------------------------------------------------------------------------------------
# separation
def min_separation(log, scan: PairScan | None = None) -> float:
    """Smallest horizontal distance [m] between two UAVs while their ``|dh| < h_pr``, in continuous time.

    NaN if no two UAVs are ever within h_pr of each other vertically (or fewer than two UAVs).
    """
    return _scan(log, scan).min_separation_m


def min_scaled_separation(log, scan: PairScan | None = None) -> float:
    """Smallest spheroidal distance ``sqrt(dx^2 + dy^2 + (dh r_pr / h_pr)^2)`` divided by r_pr.

    Dimensionless: below 1 the spheroidal protection zone of Fig. 9 was entered. NaN with fewer
    than two UAVs.
    """
    return _scan(log, scan).min_scaled_separation


def los_pairs(log, scan: PairScan | None = None) -> int:
    """Unique pairs ever in loss of separation (horizontal < r_pr and vertical < h_pr), in continuous time."""
    return _scan(log, scan).los_pairs


def los_time(log, scan: PairScan | None = None) -> float:
    """Total LoS time [s]: the sum over pairs of the time each spent in LoS (pair-seconds), in continuous time."""
    return _scan(log, scan).los_time_s


def intrusion_severities(log, scan: PairScan | None = None) -> np.ndarray:
    """Per LoS pair, ``(r_pr - d_min) / r_pr`` with d_min its smallest horizontal distance in LoS."""
    return _scan(log, scan).intrusion_severities(log.scenario.protection_radius)


def intrusion_severity_max(log, scan: PairScan | None = None) -> float:
    """Worst intrusion severity over the LoS pairs; 0 when no pair lost separation."""
    sev = intrusion_severities(log, scan)
    return float(sev.max()) if len(sev) else 0.0


def intrusion_severity_mean(log, scan: PairScan | None = None) -> float:
    """Mean intrusion severity over the LoS pairs; 0 when no pair lost separation."""
    sev = intrusion_severities(log, scan)
    return float(sev.mean()) if len(sev) else 0.0


# --------------------------------------------------------------------------------------------
# conflicts
@dataclass
class ConflictScan:
    """Conflict pairs of a run: ``keys`` of the unique pairs (``i * N + j``, i < j) and the
    number of conflict ``episodes``."""

    keys: np.ndarray
    episodes: int


def scan_conflicts(log, lookahead_s: float = CONFLICT_LOOKAHEAD_S, interval_s: float = CONFLICT_INTERVAL_S,
                   scan: PairScan | None = None) -> ConflictScan:
    """The pairs in conflict over a run, and its conflict episodes.

    State-based detection (docs/references.md, "BlueSky": ``statebased.py``) through
    :func:`comparisons.conflicts.detect_conflicts`: at the first logged sample and then every
    ``interval_s`` of simulated time, every pair's straight-line projection is checked for
    entering the protection zone (horizontal r_pr and vertical h_pr) within ``lookahead_s``.
    Candidates come from a k-d tree over the horizontal positions within
    ``r_pr + lookahead_s * 2 max|v_h|``, the farthest two UAVs can close in the look-ahead.
    A pair in LoS at any logged sample is in conflict by definition (its projection starts
    inside the zone), so LoS pairs are added even if the detection samples missed them; this
    keeps ``los_pairs <= conflicts`` and IPR in [0, 1].

    An episode begins at each detection sample where a pair is in conflict and was not at the
    previous one (BlueSky logs a conflict when it begins); a pair counted only through LoS is one
    episode. Episodes >= unique pairs; a resolution that lets a pair fall back into conflict
    (the secondary conflicts of the domino effect) adds episodes but not pairs, and in scenarios
    where every pair starts in conflict (circle-N) only the episodes can grow.
    """
    from comparisons.conflicts import detect_conflicts

    sc = log.scenario
    r_pr, h_pr = sc.protection_radius, sc.protection_height
    states = np.asarray(log.states)
    k_steps, n = states.shape[:2]
    mask = flying(log)
    los_keys = np.unique(_scan(log, scan).los_keys)
    detected = []
    episodes = 0
    previous = np.zeros(0, np.int64)
    t = np.asarray(log.t, float)
    next_t = -np.inf
    for k in range(k_steps):
        if t[k] < next_t - 1e-9:
            continue
        next_t = t[k] + interval_s
        idx = _members(mask[k])
        s = _take(states[k], idx)
        current = np.zeros(0, np.int64)
        if len(s) >= 2:
            vel = velocity_vectors(s)
            vmax = float(np.max(np.hypot(vel[:, 0], vel[:, 1])))
            pairs = _pairs_within(s[:, :2], r_pr + lookahead_s * 2.0 * vmax)
            if len(pairs):
                cs = detect_conflicts(s[:, :3], vel, pairs[:, 0], pairs[:, 1], r_pr, h_pr, lookahead_s)
                hit = np.asarray(cs.conflict, bool)
                i, j = _glob(idx, pairs[hit, 0]), _glob(idx, pairs[hit, 1])
                current = np.unique(np.minimum(i, j).astype(np.int64) * n + np.maximum(i, j))
        episodes += int(len(np.setdiff1d(current, previous, assume_unique=True)))
        detected.append(current)
        previous = current
    seen = np.unique(np.concatenate(detected)) if detected else np.zeros(0, np.int64)
    only_los = np.setdiff1d(los_keys, seen, assume_unique=True)
    return ConflictScan(np.union1d(seen, los_keys), episodes + int(len(only_los)))


def conflict_pair_keys(log, lookahead_s: float = CONFLICT_LOOKAHEAD_S,
                       interval_s: float = CONFLICT_INTERVAL_S, scan: PairScan | None = None) -> np.ndarray:
    """Keys ``i * N + j`` of the unique pairs ever in conflict (:func:`scan_conflicts`)."""
    return scan_conflicts(log, lookahead_s, interval_s, scan).keys


def conflicts(log, lookahead_s: float = CONFLICT_LOOKAHEAD_S, interval_s: float = CONFLICT_INTERVAL_S,
              scan: PairScan | None = None) -> int:
    """Unique pairs ever in conflict (docs/design.md, "Metrics": a pair whose linear projection
    enters the protected zone within the look-ahead; :func:`scan_conflicts`)."""
    return int(len(conflict_pair_keys(log, lookahead_s, interval_s, scan)))


def conflict_episodes(log, lookahead_s: float = CONFLICT_LOOKAHEAD_S, interval_s: float = CONFLICT_INTERVAL_S,
                      scan: PairScan | None = None) -> int:
    """Conflict episodes: how often a pair entered conflict (:func:`scan_conflicts`)."""
    return scan_conflicts(log, lookahead_s, interval_s, scan).episodes


def ipr(n_conflicts: int, n_los: int) -> float:
    """Intrusion prevention rate ``(conflicts - LoS) / conflicts``; NaN without conflicts."""
    return (n_conflicts - n_los) / n_conflicts if n_conflicts > 0 else NAN


def dep(n_conflicts: int, n_conflicts_reference) -> float:
    """Domino effect parameter ``conflicts / conflicts(none) - 1``
    (docs/references.md, "Research metrics").

    NaN without a reference, or when the reference had no conflict (0/0 or x/0 is undefined).
    """
    if n_conflicts_reference is None:
        return NAN
    ref = float(n_conflicts_reference)
    if not math.isfinite(ref) or ref <= 0:
        return NAN
    return n_conflicts / ref - 1.0


# --------------------------------------------------------------------------------------------
# arrival and paths
def arrived_fraction(log) -> float:
    """Fraction of the active UAVs that reached their destination zone (latched by the simulator)."""
    arr = np.asarray(log.arrival_time, float)[np.asarray(log.active, bool)]
    return float(np.mean(np.isfinite(arr))) if len(arr) else NAN


def time_to_destination(log) -> float:
    """Time [s] at which the last active UAV arrived; NaN if not all arrived."""
    arr = np.asarray(log.arrival_time, float)[np.asarray(log.active, bool)]
    if len(arr) == 0 or not np.all(np.isfinite(arr)):
        return NAN
    return float(arr.max())


def min_obstacle_clearance(log, chunk_points: int = 200_000, obstacles=None) -> float:
    """Smallest signed distance [m] of any UAV to any obstacle boundary over the run.

    Uses :func:`fieldctl.obstacles.obstacle_distances`, the function the field and the filter
    use, at each logged sample's time (moving obstacles move). Negative: a UAV was inside.
    NaN for a scenario without obstacles. ``obstacles`` restricts it to some of them.
    """
    obstacles = log.scenario.obstacles if obstacles is None else tuple(obstacles)
    if not obstacles:
        return NAN
    states = np.asarray(log.states)
    mask = flying(log)
    if not mask.any():
        return NAN
    moving = any(np.any(np.asarray(ob.velocity, float) != 0.0) for ob in obstacles)
    best = np.inf
    if moving:
        for k in range(len(states)):
            if mask[k].any():
                d, _ = obstacle_distances(obstacles, states[k, mask[k], :3], float(log.t[k]))
                best = min(best, float(d.min()))
    else:
        pts = states[:, :, :3][mask]
        for lo in range(0, len(pts), chunk_points):
            d, _ = obstacle_distances(obstacles, pts[lo:lo + chunk_points])
            best = min(best, float(d.min()))
    return best


def min_manned_clearance(log) -> float:
    """Smallest distance [m] of any UAV to a manned aircraft's own protection zone (the moving
    zones labelled ``manned-K``); negative: a loss of separation with the manned aircraft. NaN
    when the scenario has none."""
    return min_obstacle_clearance(log, obstacles=[ob for ob in log.scenario.obstacles if is_manned(ob)])


def path_lengths(log) -> tuple[np.ndarray, np.ndarray]:
    """Flown and straight-line distances [m] of the active UAVs that arrived.

    Flown: the polyline through the logged positions from the start to the first logged sample
    at or after the arrival time. Straight: from the start to the destination zone's edge
    (``|destination - start| - zone radius``), the shortest path that counts as arriving.
    UAVs that start inside their zone are left out.
    """
    active = np.asarray(log.active, bool)
    states = np.asarray(log.states)[:, active]
    arr = np.asarray(log.arrival_time, float)[active]
    dest, rad = log.scenario.destinations()
    dest, rad = dest[active], rad[active]
    t = np.asarray(log.t, float)
    if len(t) == 0:
        return np.zeros(0), np.zeros(0)
    seg = np.linalg.norm(np.diff(states[:, :, :3], axis=0), axis=2)  # (K-1, n)
    flown, straight = [], []
    for u in np.flatnonzero(np.isfinite(arr)):
        s = float(np.linalg.norm(dest[u] - states[0, u, :3]) - rad[u])
        if s <= 1e-9:
            continue
        last = int(np.searchsorted(t, arr[u] - 1e-9))  # first sample with t >= arrival
        last = min(last, len(t) - 1)
        flown.append(float(seg[:last, u].sum()))
        straight.append(s)
    return np.array(flown), np.array(straight)


def path_efficiency(log) -> float:
    """Flown distance / straight-line distance over the arrived UAVs (ratio of the sums).

    1 is a straight flight to the zone edge; a ratio of sums weights each UAV by its trip.
    NaN if no UAV arrived.
    """
    flown, straight = path_lengths(log)
    return float(flown.sum() / straight.sum()) if len(flown) else NAN


def extra_distance_pct(log) -> float:
    """Extra distance flown, in % of the straight-line distance: ``100 (path_efficiency - 1)``."""
    eff = path_efficiency(log)
    return 100.0 * (eff - 1.0) if math.isfinite(eff) else NAN


# --------------------------------------------------------------------------------------------
# work and control effort
def work(log) -> float:
    """Propulsive work ``sum over UAVs of integral T V dt`` [J]
    (docs/references.md, "Research metrics").

    Thrust of row k is held over ``(t[k-1], t[k]]``; V over that interval is the mean of the
    end samples (trapezoid). NaN for the particle vehicle, which has no thrust.
    """
    if log.scenario.vehicle == "particle":
        return NAN
    c = np.asarray(log.controls)
    s = np.asarray(log.states)
    if len(c) < 2:
        return 0.0
    mask = flying(log)
    w = time_weights(log.t)[1:]
    thrust = c[1:, :, THRUST]
    speed = 0.5 * (s[1:, :, V] + s[:-1, :, V])
    ok = np.isfinite(thrust) & mask[1:] & mask[:-1]
    return float(np.sum(np.where(ok, thrust * speed, 0.0) * w[:, None]))


def filter_change_effort(log) -> float:
    """``sum over UAVs of integral |u - u_ref|^2 dt`` on the virtual controls (V', chi', gamma'):
    the safety filter's change to the nominal command (named ``control_effort`` in results stored before 2026-12-17).

    u_ref is the autopilot's command before the safety filter, u what was flown; zero without
    a filter. Units are mixed as in the filter's QP objective ((m/s^2)^2 + (rad/s)^2 + (rad/s)^2)
    times s. Rows without a control (row 0) carry no weight. Sampled at the logged steps.
    """
    u = np.asarray(log.rates)
    ur = np.asarray(log.rates_ref)
    if len(u) < 2:
        return 0.0
    w = time_weights(log.t)
    sq = np.sum((u - ur) ** 2, axis=2)
    ok = np.isfinite(sq) & flying(log)
    return float(np.sum(np.where(ok, sq, 0.0) * w[:, None]))


def control_effort(log) -> float:
    """``sum over UAVs of integral |u|^2 dt`` of the flown virtual controls, every method.

    u is what was flown (after a safety filter, if any): (V', chi', gamma') for the fixed-wing,
    units (m/s^2)^2 + (rad/s)^2 + (rad/s)^2 times s as :func:`filter_change_effort`; the
    acceleration vector for the particle, (m/s^2)^2 s. Same weights as
    :func:`filter_change_effort` (sampled at the logged steps; row 0 carries no weight).
    """
    u = np.asarray(log.rates)
    if len(u) < 2:
        return 0.0
    w = time_weights(log.t)
    sq = np.sum(u ** 2, axis=2)
    ok = np.isfinite(sq) & flying(log)
    return float(np.sum(np.where(ok, sq, 0.0) * w[:, None]))


# --------------------------------------------------------------------------------------------
# flight envelope
def envelope_excess(log) -> dict[str, np.ndarray | None]:
    """Per flown limit (:data:`ENVELOPE_LIMITS`), the excess beyond it (K, n) in the limit's units
    (<= 0 inside), or None.

    Limits (fixed-wing): V in [v_min, v_max] [m/s]; climb rate ``V sin(gamma)`` <=
    climb_rate_max and descent rate ``-V sin(gamma)`` <= descent_rate_max [m/s];
    h in [h_min, h_max] [m]. The particle has no vertical-rate limits (None: not applicable);
    its speed is checked against ``[0, speed_max]`` and its altitude against the envelope's floor
    and ceiling. The samples where a UAV does not take part are -inf (never a violation). Bank,
    load factor and thrust are not here: they are clipped before they act (see
    :func:`envelope_saturations` for the commands that had to be).
    """
    sc = log.scenario
    env = sc.envelope
    s = np.asarray(log.states)
    out: dict[str, np.ndarray | None] = {}
    speed, h = s[:, :, V], s[:, :, H]
    out["h"] = np.maximum(env.h_min - h, h - env.h_max)
    if sc.vehicle == "particle":
        out["V"] = speed - sc.particle.speed_max
        out["climb_rate"] = out["descent_rate"] = None
        return _mask_excess(log, out)
    out["V"] = np.maximum(env.v_min - speed, speed - env.v_max)
    vs = speed * np.sin(s[:, :, GAMMA])
    out["climb_rate"] = vs - env.climb_rate_max
    out["descent_rate"] = -vs - env.descent_rate_max
    return _mask_excess(log, out)


def _mask_excess(log, out: dict) -> dict:
    mask = flying(log)
    return {k: (None if out[k] is None else np.where(mask, out[k], -np.inf)) for k in ENVELOPE_LIMITS}


def _limit_scale(log, lim: str) -> float:
    env = log.scenario.envelope
    scale = {"V": env.v_max, "climb_rate": env.climb_rate_max, "descent_rate": env.descent_rate_max,
             "h": env.h_max}[lim]
    return max(1.0, abs(scale))


def envelope_violations(log) -> dict[str, float]:
    """The flown limits: per limit of :data:`ENVELOPE_LIMITS`, ``count`` of (logged sample, UAV)
    in violation, total ``time_s`` in violation (UAV-seconds, backward weights) and worst
    ``excess`` (0 if none; NaN if not applicable); plus ``total``, the count over all limits
    (the ``envelope_violations`` key, which the tables' success requires to be 0).

    A value beyond its limit by more than ``ENVELOPE_TOLERANCE * max(1, |limit|)`` violates it.
    Bank, load factor, thrust and roll rate cannot be flown beyond their limits (the vehicle
    clips them); the commands that had to be clipped are reported beside this total, not in
    it, by :func:`envelope_saturations`.
    """
    w = time_weights(log.t)
    res: dict[str, float] = {}
    total = 0
    for lim, ex in envelope_excess(log).items():
        if ex is None:
            res[f"{lim}_count"], res[f"{lim}_time_s"], res[f"{lim}_excess"] = 0, 0.0, NAN
            continue
        bad = ex > ENVELOPE_TOLERANCE * _limit_scale(log, lim)
        cnt = int(bad.sum())
        res[f"{lim}_count"] = cnt
        res[f"{lim}_time_s"] = float(np.sum(bad * w[:, None]))
        finite = ex[np.isfinite(ex)]
        res[f"{lim}_excess"] = float(max(0.0, finite.max())) if cnt and len(finite) else 0.0
        total += cnt
    res["total"] = total
    return res


def envelope_saturations(log) -> dict[str, float]:
    """The commands that had to be saturated, as the simulator counted them at every step.

    Per limit of :data:`SATURATION_LIMITS` (phi, n, T, roll_rate): ``<lim>_saturated_count``
    (UAV-steps whose demand lay beyond the limit), ``<lim>_saturated_time_s`` (UAV-seconds:
    the count times dt) and ``<lim>_demand_excess`` (the worst demanded excess, rad, g, N,
    rad/s; 0 if none; NaN for the roll rate when ``roll_rate_max_deg`` is unset); ``total``
    (UAV-steps with any limit saturated) and ``autopilot_total`` (UAV-steps where the
    autopilot's LQR law was clipped). Read from ``log.extra["saturation"]``
    (:meth:`fieldctl.vehicle.SaturationTally.totals`, independent of ``log_every``); see the
    module docstring. The particle: counts 0, excesses NaN; a fixed-wing log without the
    tally (not from the simulator): all NaN.
    """
    tally = log.extra.get("saturation") if isinstance(log.extra, dict) else None
    res: dict[str, float] = {}
    if tally is None:
        fill = (0, 0.0, NAN, 0, 0) if log.scenario.vehicle == "particle" else (NAN,) * 5
        for lim in SATURATION_LIMITS:
            res[f"{lim}_saturated_count"], res[f"{lim}_saturated_time_s"], res[f"{lim}_demand_excess"] = fill[:3]
        res["total"], res["autopilot_total"] = fill[3:]
        return res
    for lim in SATURATION_LIMITS:
        res[f"{lim}_saturated_count"] = int(tally["count"][lim])
        res[f"{lim}_saturated_time_s"] = float(tally["time_s"][lim])
        res[f"{lim}_demand_excess"] = float(tally["demand_excess"][lim])
    res["total"] = int(tally["any_count"])
    res["autopilot_total"] = int(tally["autopilot"]["any_count"])
    return res


# --------------------------------------------------------------------------------------------
# margins to every limit
#
# How far each run stayed from each limit, per limit of MARGIN_LIMITS (keys
# ``margin_<limit>_<min|min_norm|time_near_s>``; docs/design.md, "Margins"):
#
#   min          the tightest margin of the run, in the limit's units (MARGIN_UNITS): the
#                distance from the limited quantity to its limit, positive inside, negative
#                beyond (no tolerance: a rounding-size negative value, within ENVELOPE_TOLERANCE
#                of the limit, is not counted by the envelope_* keys);
#   min_norm     ``min`` divided by the limit's range (margin_ranges);
#   time_near_s  the time spent with the margin below MARGIN_NEAR_FRACTION (10 %) of the range,
#                beyond the limit included: UAV-seconds summed over the UAVs (backward weights of
#                the logged samples), pair-seconds for the separation.
#
# Ranges (the width of the admissible interval of the limited quantity):
#   v_min, v_max            V in [v_min, v_max]: v_max - v_min (the particle: v_max only, margin
#                           to its speed_max, range speed_max; it has no v_min: NaN);
#   climb, descent          vertical speed V sin(gamma) in [-descent_rate_max, climb_rate_max]:
#                           climb_rate_max + descent_rate_max (the particle: NaN);
#   alt_floor, alt_ceiling  h in [h_min, h_max]: h_max - h_min;
#   bank                    phi in [-bank_max, bank_max]: 2 bank_max;
#   load_factor             n in [n_min, n_max]: n_max - n_min (one margin, to the nearer bound);
#   thrust                  T in [0, thrust_max]: thrust_max (one margin, to the nearer bound);
#   roll_rate               phi' in [-roll_rate_max, roll_rate_max]: 2 roll_rate_max (NaN without
#                           ``roll_rate_max_deg``);
#   separation, obstacle,   the protection radius r_pr (the distance the UAV must keep).
#   manned
#
# Flown limits (v_min, v_max, climb, descent, alt_floor, alt_ceiling) are judged on the logged
# states of the UAVs flying (flying(log)): V - v_min, v_max - V, climb_rate_max - V sin(gamma),
# descent_rate_max + V sin(gamma), h - h_min, h_max - h. They are the quantities of
# envelope_excess (margin = -excess), so a violation counted there is a negative margin here.
#
# Clamped limits (bank, load_factor, thrust, roll_rate): the vehicle clips them, so their flown
# value can never pass the limit and its margin could never be negative. They are judged on what
# was *demanded*: the simulator's SaturationTally keeps the worst signed demand excess of every
# simulation step (log.extra["saturation"]["demand_worst"], whatever log_every keeps), and ``min``
# is minus it: phi_max - |phi_d|, min(n_d - n_min, n_max - n_d), min(T_d, T_max - T_d) and
# roll_rate_max - |phi_cmd - phi_prev| / dt at the tightest step, exact on both sides of the
# limit. A tally without ``demand_worst`` (a log stored before it existed) falls back to:
#   * negative side: when the tally counted a saturation of the limit, ``min`` is
#     ``-envelope_<phi|n|T|roll_rate>_demand_excess`` (the worst demanded excess over every step,
#     independent of log_every): the demand margins phi_max - |phi_d|, min(n_d - n_min, n_max -
#     n_d), min(T_d, T_max - T_d) and roll_rate_max - |phi_cmd - phi_prev| / dt;
#   * positive side: otherwise (no saturation: what was flown is what was demanded) ``min`` is the
#     same margin of the *flown* value at the logged samples (log.controls; the roll rate from the
#     flown bank of consecutive rows over their time step, wings level at t = 0): exact with
#     ``log_every = 1``, otherwise taken at the logged samples only (an upper bound). While the
#     roll-rate limiter lags the bank, the flown bank lies between the previous and the demanded
#     one, so the bank's positive margin is an upper bound too.
#   * ``time_near_s`` is always from the flown values at the logged samples (a step flown at the
#     clip, saturated, is near: its flown margin is 0).
# A log without the tally (not from the simulator) has no demand: NaN (not measured), like the
# saturation keys. The particle has none of these limits: NaN.
#
# Separation: ``min`` = min_separation_m - r_pr, the smallest horizontal distance of two UAVs
# while vertically within h_pr, in continuous time (the run's SeparationSummary, scan_pairs),
# less r_pr; ``min_norm`` = min_separation_m / r_pr - 1. ``time_near_s``: pair-seconds with the
# horizontal distance below 1.1 r_pr while vertically within h_pr, judged in continuous time
# between the logged samples (fieldctl.separation.track_separation with radius 1.1 r_pr; the
# simulator's monitor does not keep it, so with log_every > 1 it is judged on the thinned track);
# 0 without computing anything when min_separation_m >= 1.1 r_pr. NaN with fewer than two UAVs;
# ``min`` NaN (and time 0) when no pair was ever vertically within h_pr.
#
# Obstacle and manned zone: the signed clearance to the nearest obstacle boundary (the
# obstacles not labelled ``manned-*``) and to a manned aircraft's zone (those labelled so), by
# fieldctl.obstacles.obstacle_distances at each logged sample as min_obstacle_clearance does
# (``min`` equals min_obstacle_clearance(log, obstacles=...)); normalised by r_pr; near: the
# clearance below 0.1 r_pr. NaN when the scenario has no such obstacle. (min_obstacle_clearance_m
# takes every obstacle, manned zones included; margin_obstacle_min leaves the manned zones to
# margin_manned_min.)
#
# A limit that does not apply gives NaN for all three figures (never a sentinel); a limit that
# applies but had no UAV flying gives NaN ``min`` and 0 time. empty_metrics fills every key
# with NaN, so the results.csv columns are the same for every run.
def margin_ranges(log) -> dict[str, float]:
    """The range of each limit of :data:`MARGIN_LIMITS` (the width of its admissible interval,
    r_pr for separation and clearances; see the section comment above); NaN if it does not apply."""
    sc = log.scenario
    env = sc.envelope
    r_pr = float(sc.protection_radius)
    out = dict.fromkeys(MARGIN_LIMITS, NAN)
    out["alt_floor"] = out["alt_ceiling"] = float(env.h_max - env.h_min)
    out["separation"] = out["obstacle"] = out["manned"] = r_pr
    if sc.vehicle == "particle":
        out["v_max"] = float(sc.particle.speed_max)
        return out
    out["v_min"] = out["v_max"] = float(env.v_max - env.v_min)
    out["climb"] = out["descent"] = float(env.climb_rate_max + env.descent_rate_max)
    out["bank"] = 2.0 * env.bank_max
    out["load_factor"] = float(env.n_max - env.n_min)
    out["thrust"] = float(env.thrust_max)
    if env.roll_rate_max is not None:
        out["roll_rate"] = 2.0 * env.roll_rate_max
    return out


def flown_margins(log) -> dict[str, np.ndarray | None]:
    """(K, N) margins of the flown values at the logged samples, NaN where a UAV does not fly;
    None for a limit that does not apply. The state limits (v_min ... alt_ceiling) and, for the
    fixed-wing, the flown controls (bank, load_factor, thrust; roll_rate with roll_rate_max_deg)."""
    sc = log.scenario
    env = sc.envelope
    s = np.asarray(log.states, float)
    mask = flying(log)
    out: dict[str, np.ndarray | None] = dict.fromkeys(MARGIN_LIMITS[:10])
    speed, h = s[:, :, V], s[:, :, H]
    out["alt_floor"], out["alt_ceiling"] = h - env.h_min, env.h_max - h
    if sc.vehicle == "particle":
        out["v_max"] = sc.particle.speed_max - speed
    else:
        out["v_min"], out["v_max"] = speed - env.v_min, env.v_max - speed
        vs = speed * np.sin(s[:, :, GAMMA])
        out["climb"], out["descent"] = env.climb_rate_max - vs, env.descent_rate_max + vs
        c = np.asarray(log.controls, float)
        out["bank"] = env.bank_max - np.abs(c[:, :, PHI])
        out["load_factor"] = np.minimum(c[:, :, N_LOAD] - env.n_min, env.n_max - c[:, :, N_LOAD])
        out["thrust"] = np.minimum(c[:, :, THRUST], env.thrust_max - c[:, :, THRUST])
        rr = env.roll_rate_max
        if rr is not None:
            bank = np.where(np.isfinite(c[:, :, PHI]), c[:, :, PHI], 0.0)
            bank[:1] = 0.0  # wings level at the start (row 0 has no control)
            rate = np.full(bank.shape, np.nan)
            dt = np.diff(np.asarray(log.t, float))
            with np.errstate(divide="ignore", invalid="ignore"):
                rate[1:] = np.abs(np.diff(bank, axis=0)) / dt[:, None]
            rate[1:][~(mask[1:] & mask[:-1])] = np.nan
            rate[1:][~np.isfinite(c[1:, :, PHI])] = np.nan
            out["roll_rate"] = rr - rate
    return {k: (None if v is None else np.where(mask, v, np.nan)) for k, v in out.items()}


def obstacle_clearances(log, obstacles=None, chunk_points: int = 200_000) -> np.ndarray | None:
    """(K, N) signed clearance [m] of each flying UAV to the nearest of ``obstacles`` (default:
    all of the scenario's) at each logged sample (NaN where a UAV does not fly), by
    :func:`fieldctl.obstacles.obstacle_distances` as :func:`min_obstacle_clearance`; None
    without obstacles."""
    obstacles = log.scenario.obstacles if obstacles is None else tuple(obstacles)
    if not obstacles:
        return None
    states = np.asarray(log.states, float)
    mask = flying(log)
    out = np.full(mask.shape, np.nan)
    if not mask.any():
        return out
    if any(np.any(np.asarray(ob.velocity, float) != 0.0) for ob in obstacles):
        for k in range(len(states)):
            if mask[k].any():
                d, _ = obstacle_distances(obstacles, states[k, mask[k], :3], float(log.t[k]))
                out[k, mask[k]] = d.min(axis=1)
        return out
    pts = states[:, :, :3][mask]
    vals = np.empty(len(pts))
    for lo in range(0, len(pts), chunk_points):
        d, _ = obstacle_distances(obstacles, pts[lo:lo + chunk_points])
        vals[lo:lo + chunk_points] = d.min(axis=1)
    out[mask] = vals
    return out


def _margin_figures(values: np.ndarray | None, w: np.ndarray, rng: float) -> tuple[float, float, float]:
    """(min, min / range, time near) of a (K, N) margin array (NaN: not flying); all NaN for None."""
    if values is None or not math.isfinite(rng):
        return NAN, NAN, NAN
    finite = values[np.isfinite(values)]
    lo = float(finite.min()) if len(finite) else NAN
    with np.errstate(invalid="ignore"):
        near = values < MARGIN_NEAR_FRACTION * rng
    return lo, lo / rng, float(np.sum(near * w[:, None]))


def margins(log, scan: SeparationSummary | None = None) -> dict[str, float]:
    """Margins to every limit of :data:`MARGIN_LIMITS`: ``<limit>_min`` [the limit's units,
    :data:`MARGIN_UNITS`], ``<limit>_min_norm`` (over :func:`margin_ranges`) and
    ``<limit>_time_near_s`` (UAV-seconds, pair-seconds for separation), as the section comment
    above defines them; NaN where a limit does not apply (or, for the clamped limits, was not
    measured)."""
    sc = log.scenario
    ranges = margin_ranges(log)
    w = time_weights(log.t)
    flown = flown_margins(log)
    res: dict[str, float] = {}

    def put(lim, figs):
        res[f"{lim}_min"], res[f"{lim}_min_norm"], res[f"{lim}_time_near_s"] = figs

    for lim in MARGIN_LIMITS[:6]:
        put(lim, _margin_figures(flown[lim], w, ranges[lim]))
    tally = log.extra.get("saturation") if isinstance(log.extra, dict) else None
    for lim, key in zip(MARGIN_LIMITS[6:10], SATURATION_LIMITS):
        rng = ranges[lim]
        if tally is None or flown[lim] is None or not math.isfinite(rng):
            put(lim, (NAN, NAN, NAN))
            continue
        lo, _, near = _margin_figures(flown[lim], w, rng)
        worst = tally.get("demand_worst", {}).get(key)
        if worst is not None and math.isfinite(worst):
            lo = -float(worst)  # the tightest demand of every step, beyond the limit or not
        elif int(tally["count"][key]) > 0:
            lo = -float(tally["demand_excess"][key])  # the worst demand, beyond the limit
        put(lim, (lo, lo / rng, near))
    # separation, in continuous time
    r_pr, h_pr = float(sc.protection_radius), float(sc.protection_height)
    if np.asarray(log.states).shape[1] < 2:
        put("separation", (NAN, NAN, NAN))
    else:
        d = _scan(log, scan).min_separation_m
        near = 0.0
        if d < (1.0 + MARGIN_NEAR_FRACTION) * r_pr:
            near = track_separation(log.t, np.asarray(log.states)[:, :, :3], (1.0 + MARGIN_NEAR_FRACTION) * r_pr,
                                    h_pr, flying(log)).los_time_s
        put("separation", (d - r_pr, d / r_pr - 1.0, float(near)))
    manned = [ob for ob in sc.obstacles if is_manned(ob)]
    others = [ob for ob in sc.obstacles if not is_manned(ob)]
    for lim, obs in (("obstacle", others), ("manned", manned)):
        put(lim, _margin_figures(obstacle_clearances(log, obs) if obs else None, w, r_pr))
    return res



def margin_series(log) -> dict[str, np.ndarray | None]:
    """Each limit's margin over its range (:func:`margin_ranges`) at every logged sample, (K, N)
    per limit of :data:`MARGIN_LIMITS` (NaN where a UAV does not fly; None where the limit does
    not apply): what ``margins.png`` draws (:func:`fieldctl.plots.plot_margins`).

    The flown limits and controls are :func:`flown_margins`; obstacles and manned zones
    :func:`obstacle_clearances` over r_pr. Separation is the horizontal distance to the nearest
    flying UAV within h_pr vertically (the pairs the metric judges), over r_pr, minus 1, at the
    samples; a UAV with no such neighbour within :data:`MARGIN_SERIES_REACH` r_pr gets
    ``MARGIN_SERIES_REACH - 1`` (off the top of the figure). Sampled, so the curve's minimum is
    at least ``margin_separation_min_norm`` (judged in continuous time, between samples too).
    """
    sc = log.scenario
    ranges = margin_ranges(log)
    out = {lim: None if v is None else v / ranges[lim] for lim, v in flown_margins(log).items()}
    r_pr, h_pr = float(sc.protection_radius), float(sc.protection_height)
    s = np.asarray(log.states, float)
    fly = flying(log)
    sep = None
    if s.shape[1] >= 2:
        reach = MARGIN_SERIES_REACH * r_pr
        sep = np.where(fly, MARGIN_SERIES_REACH - 1.0, np.nan)
        for k in range(len(s)):
            idx = np.flatnonzero(fly[k])
            if len(idx) < 2:
                continue
            pairs = cKDTree(s[k, idx, :2]).query_pairs(reach, output_type="ndarray")
            if not len(pairs):
                continue
            a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
            close = np.abs(s[k, a, H] - s[k, b, H]) < h_pr
            d = np.hypot(*(s[k, a, :2] - s[k, b, :2]).T)[close] / r_pr - 1.0
            row = sep[k]
            np.minimum.at(row, a[close], d)
            np.minimum.at(row, b[close], d)
    out["separation"] = sep
    for lim, manned in (("obstacle", False), ("manned", True)):
        obs = [ob for ob in sc.obstacles if is_manned(ob) == manned]
        clear = obstacle_clearances(log, obs) if obs else None
        out[lim] = None if clear is None else clear / r_pr
    return out

# --------------------------------------------------------------------------------------------
# safety filter
#
# The filter_* keys, each summed over the UAV-steps taking part (0 without a filter), from the
# per-step FilterStepReport (safety_filter.filter's docstring defines the flags):
#   filter_interventions    UAV-steps whose command the filter changed;
#   filter_infeasible       real infeasibility: no command met every row within the slack
#                           tolerance (the exact re-solve needed slack too, or a row was capped at
#                           what the rate box can reach, or could not be acted on), or no QP answer
#                           could be flown (fallback); solver inaccuracy is not counted here;
#   filter_inaccurate       UAV-steps whose command missed a row by more than the tolerance only
#                           through the solver's inaccuracy (e.g. OSQP "solved inaccurate"): an
#                           exact re-solve of the same QP met every row;
#   filter_fallbacks        UAV-steps that flew the fallback manoeuvre;
#   filter_barrier_relaxed  possible barrier violations: UAV-steps where a separation, obstacle
#                           or geofence row was relaxed beyond tolerance (whatever the cause), or
#                           the fallback was flown;
#   filter_outside_safe_set UAV-steps that started outside the certified safe set: no backup
#                           manoeuvre certified every static solid in range (safety_filter/filter.py,
#                           "Obstacles"); what follows such a step is not covered by the certificate;
#   filter_certified_relaxed UAV-steps where a certified row (a static solid's) was missed by more
#                           than the slack tolerance: 0 whenever every step starts inside the safe set
#                           and nothing else competes for the slack at obstacle_priority;
#   filter_rows_dropped     sensed neighbours left out by the filter's row cap
#                           (max_neighbour_rows), summed over UAV-steps;
#   filter_one_way_rows     separation rows to a cooperative neighbour that had no row back that
#                           step (one-way link or its row dropped): the UAV took responsibility 1;
#   filter_slack_max        the largest slack (deficit) used, m/s^2;
#   filter_solve_us_p50/p99 the per-UAV QP solve time percentiles, NaN without a filter;
#   filter_active_share_<family>   share of the flying UAV-steps (every simulation step) with a
#                           row of the barrier family active at the command flown (tight within
#                           the filter's ACTIVE_TOL, or missed by more than SLACK_TOL);
#                           families: fieldctl.simulator.BARRIER_FAMILIES (separation,
#                           obstacle, geofence, each envelope row); NaN without a filter or from
#                           a filter that does not report its families;
#   filter_relaxed_share_<family>  share of the flying UAV-steps with a row of the family relaxed
#                           (missed by more than SLACK_TOL, capped or uncontrollable); NaN alike;
#   filter_change_mean/p99  mean and 99th percentile over the flying UAV-steps of the filter's
#                           change |u - u_ref| of the virtual controls (Euclidean norm of
#                           (V', chi', gamma'), mixed m/s^2 and rad/s); NaN without a filter.
def _step_mask(log, steps: int) -> np.ndarray:
    """(steps, N) mask of the UAVs taking part at each simulation step (step s at s dt)."""
    return flying_at(log, np.arange(steps) * float(log.scenario.simulation.dt))


def _filter_array(log, key: str) -> np.ndarray:
    """One filter report over (step, UAV), the entries of UAVs not taking part removed (flat)."""
    n = len(log.active)
    arr = np.asarray(log.filter_reports.get(key, np.zeros((0, n))))
    if arr.ndim == 2 and arr.shape[1] == n:
        return arr[_step_mask(log, len(arr))]
    return arr.ravel()


def filter_count(log, key: str) -> int:
    """Sum over (step, UAV) of a boolean filter report (``intervened``, ``infeasible``,
    ``fallback``); 0 without a filter."""
    return int(np.count_nonzero(_filter_array(log, key)))


def filter_sum(log, key: str) -> int:
    """Sum over (step, UAV) of an integer filter report (``rows_dropped``, ``one_way_rows``); 0
    without a filter or from a filter that does not report it."""
    s = _filter_array(log, key)
    if s.dtype == object:      # a report that carried no array
        return 0
    return int(np.sum(s, dtype=np.int64))


def filter_slack_max(log) -> float:
    """Largest slack the filter used at any step; 0 without a filter."""
    s = _filter_array(log, "slack").astype(float)
    s = s[np.isfinite(s)]
    return float(s.max()) if s.size else 0.0


def filter_solve_us(log, q: float) -> float:
    """Percentile ``q`` of the filter's per-UAV QP solve time [us]; NaN without a filter.

    Entries of 0 are UAVs that solved no QP that step (non-cooperative ones, lost ones) and are
    left out, so the percentiles describe real solves.
    """
    s = _filter_array(log, "solve_time_s").astype(float)
    s = s[np.isfinite(s) & (s > 0.0)]
    return float(np.percentile(s, q) * 1e6) if s.size else NAN


def filter_change(log) -> np.ndarray | None:
    """The filter's change ``|u - u_ref|`` over the flying UAV-steps (flat; every simulation step),
    or None without a filter (no ``change`` record)."""
    if "change" not in log.filter_reports:
        return None
    return _filter_array(log, "change").astype(float)


def filter_activity(log) -> dict[str, float]:
    """``filter_active_share_<family>``, ``filter_relaxed_share_<family>`` (families of
    :data:`fieldctl.simulator.BARRIER_FAMILIES`) and ``filter_change_mean`` / ``_p99`` (see
    the section comment); NaN where the log has no such record."""
    out = {f"filter_{part}_share_{fam}": NAN for fam in BARRIER_FAMILIES for part in ("active", "relaxed")}
    ch = filter_change(log)
    ch = None if ch is None else ch[np.isfinite(ch)]
    out["filter_change_mean"] = float(ch.mean()) if ch is not None and ch.size else NAN
    out["filter_change_p99"] = float(np.percentile(ch, 99)) if ch is not None and ch.size else NAN
    names = tuple(log.extra.get("filter_families", ())) if isinstance(log.extra, dict) else ()
    n = len(log.active)
    for part, key in (("active", "active"), ("relaxed", "relaxed_family")):
        arr = log.filter_reports.get(key)
        if arr is None or not names:
            continue
        arr = np.asarray(arr, bool)
        if arr.ndim != 3 or arr.shape[1] != n or arr.shape[2] != len(names):
            continue
        flat = arr[_step_mask(log, len(arr))]      # (flying UAV-steps, F)
        if not len(flat):
            continue
        share = flat.mean(axis=0)
        for f, fam in enumerate(names):
            if fam in BARRIER_FAMILIES:
                out[f"filter_{part}_share_{fam}"] = float(share[f])
    return out


# --------------------------------------------------------------------------------------------
# swarm
def steady_samples(log, max_samples: int = MAX_SWARM_SAMPLES) -> np.ndarray:
    """Indices of the steady phase's logged samples.

    The steady phase is the second half of the transit: ``t_first / 2 <= t <= t_first``, with
    t_first the first arrival (the end of the run if no UAV arrived). This leaves out the
    aggregation transient of the start and the loiter round the destination, where no
    formation is held. If that window holds no sample, every sample. At most ``max_samples``
    evenly spaced samples are kept.
    """
    t = np.asarray(log.t, float)
    arr = np.asarray(log.arrival_time, float)[np.asarray(log.active, bool)]
    t_first = float(np.nanmin(arr)) if np.any(np.isfinite(arr)) else (float(t[-1]) if len(t) else 0.0)
    idx = np.flatnonzero((t >= 0.5 * t_first - 1e-9) & (t <= t_first + 1e-9))
    if len(idx) == 0:
        idx = np.arange(len(t))
    if len(idx) > max_samples:
        idx = idx[np.round(np.linspace(0, len(idx) - 1, max_samples)).astype(int)]
    return idx


def _sensing_edges(points: np.ndarray, sensing_range: float) -> np.ndarray:
    return _pairs_within(points, sensing_range)


def swarm_order(log, samples: np.ndarray | None = None) -> float:
    """Order: mean over UAVs of the mean cosine between its velocity and its neighbours'.

    Neighbours are the UAVs within the scenario's sensing range (3-D distance, no neighbour
    cap); UAVs without a neighbour or at zero speed are left out of a sample's mean.
    Time-averaged over the steady phase (:func:`steady_samples`). NaN if no sample has a pair.
    (docs/references.md, "Swarm metrics".)
    """
    states = np.asarray(log.states)
    mask = flying(log)
    rng = log.scenario.field_params.sensing_range
    vals = []
    for k in (steady_samples(log) if samples is None else samples):
        s = _take(states[k], _members(mask[k]))
        vel = velocity_vectors(s)
        speed = np.linalg.norm(vel, axis=1)
        pairs = _sensing_edges(s[:, :3], rng)
        pairs = pairs[(speed[pairs[:, 0]] > 1e-9) & (speed[pairs[:, 1]] > 1e-9)] if len(pairs) else pairs
        if len(pairs) == 0:
            continue
        unit = vel / np.where(speed > 1e-9, speed, 1.0)[:, None]
        cos = np.einsum("ij,ij->i", unit[pairs[:, 0]], unit[pairs[:, 1]])
        src = np.concatenate((pairs[:, 0], pairs[:, 1]))
        cc = np.concatenate((cos, cos))
        deg = np.bincount(src, minlength=len(s))
        tot = np.bincount(src, weights=cc, minlength=len(s))
        has = deg > 0
        vals.append(float(np.mean(tot[has] / deg[has])))
    return float(np.mean(vals)) if vals else NAN


def swarm_union(log, samples: np.ndarray | None = None) -> float:
    """Union: ``(N - components) / (N - 1)`` of the sensing graph, time-averaged over the steady
    phase; 1 is one connected swarm, 0 every UAV alone. NaN with fewer than two UAVs."""
    states = np.asarray(log.states)
    mask = flying(log)
    rng = log.scenario.field_params.sensing_range
    vals = []
    for k in (steady_samples(log) if samples is None else samples):
        n = int(mask[k].sum())
        if n < 2:
            continue
        pairs = _sensing_edges(_take(states[k], _members(mask[k]))[:, :3], rng)
        g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else \
            coo_matrix((n, n))
        comps, _ = connected_components(g, directed=False)
        vals.append((n - comps) / (n - 1))
    return float(np.mean(vals)) if vals else NAN


def equilibrium_distance(scenario) -> float:
    """Distance where the pair force of eqs. 5-6 vanishes: ``r_cr (b / a)^(1 / (beta - alpha))``.

    Equal to r_cr when a == b (eq. 4). NaN when a or b is zero (the ``gas`` preset has no
    attraction, hence no lattice).
    """
    p = scenario.field_params.resolved()
    if not (p.a and p.b) or p.a <= 0 or p.b <= 0:
        return NAN
    return float(p.equilibrium_distance * (p.b / p.a) ** (1.0 / (p.beta - p.alpha)))


def formation_shape_error(log, samples: np.ndarray | None = None) -> float:
    """Mean relative deviation of each UAV's nearest-neighbour distance from the equilibrium.

    Against the equilibrium lattice of the field (every UAV's nearest neighbour at the
    equilibrium distance r_eq of :func:`equilibrium_distance`): per steady-phase sample, the
    mean over UAVs of ``|d_nn - r_eq| / r_eq`` with d_nn the spheroidal nearest-neighbour
    distance the field itself uses; then the mean over the samples. 0 is a perfect lattice.
    NaN without a lattice (gas preset) or with fewer than two UAVs.
    """
    r_eq = equilibrium_distance(log.scenario)
    if not math.isfinite(r_eq):
        return NAN
    states = np.asarray(log.states)
    mask = flying(log)
    r_pr, h_pr = log.scenario.protection_radius, log.scenario.protection_height
    vals = []
    for k in (steady_samples(log) if samples is None else samples):
        if mask[k].sum() < 2:
            continue
        pts = _scaled(_take(states[k], _members(mask[k])), r_pr, h_pr)
        d, _ = cKDTree(pts).query(pts, k=2)
        vals.append(float(np.mean(np.abs(d[:, 1] - r_eq) / r_eq)))
    return float(np.mean(vals)) if vals else NAN


# --------------------------------------------------------------------------------------------
# compute time
def compute_us_per_uav_step(log, q: float) -> float:
    """Percentile ``q`` over steps of (controller + filter wall time) / UAVs flying [us]."""
    ctrl = np.asarray(log.controller_time_s, float)
    filt = np.asarray(log.filter_time_s, float)
    if len(ctrl) == 0:
        return NAN
    per_step = ctrl + (filt if len(filt) == len(ctrl) else 0.0)
    n = np.maximum(_step_mask(log, len(ctrl)).sum(axis=1), 1)
    return float(np.percentile(per_step / n, q) * 1e6)


def planner_solve_times(log) -> np.ndarray | None:
    """The planner's solve times [s], which the runner copies into ``log.extra``; None if none."""
    st = log.extra.get("planner_solve_times_s") if isinstance(log.extra, dict) else None
    return None if st is None else np.asarray(st, float).ravel()


# --------------------------------------------------------------------------------------------
def compute_metrics(log, reference=None, lookahead_s: float = CONFLICT_LOOKAHEAD_S) -> dict:
    """All metrics of one run, flat keys in the order of :data:`METRIC_KEYS`.

    Parameters
    ----------
    log : RunLog
    reference : RunLog or mapping, optional
        The ``none`` run on the same scenario and seed (or its metrics, a mapping with
        ``conflicts`` and ``conflict_episodes`` entries), for DEP (on unique pairs) and
        ``dep_episodes`` (on episodes). Without it both are NaN.
    lookahead_s : float
        Look-ahead of the conflict metric.

    Returns
    -------
    dict
        Integers for counts, floats (NaN when undefined, see the module docstring) otherwise,
        and ``error`` (the simulator's error text or None). Filter figures without a filter:
        interventions, infeasible, fallbacks and slack 0, solve times NaN. Planner figures
        without a planner: solve times NaN and 0 solves.
    """
    scan = scan_pairs(log)
    n_los = los_pairs(log, scan)
    cscan = scan_conflicts(log, lookahead_s, scan=scan)
    n_conf, n_ep = int(len(cscan.keys)), cscan.episodes
    if reference is None:
        ref_conf = ref_ep = None
    elif isinstance(reference, dict):
        ref_conf, ref_ep = reference.get("conflicts"), reference.get("conflict_episodes")
    else:
        ref_scan = scan_conflicts(reference, lookahead_s)
        ref_conf, ref_ep = int(len(ref_scan.keys)), ref_scan.episodes
    env = envelope_violations(log)
    samples = steady_samples(log)
    st = planner_solve_times(log)
    m = {
        "steps": int(log.steps),
        "sim_time_s": float(log.t[-1]) if len(log.t) else 0.0,
        "error": log.error,
        "min_separation_m": min_separation(log, scan),
        "min_scaled_separation": min_scaled_separation(log, scan),
        "los_pairs": n_los,
        "los_time_s": los_time(log, scan),
        "separation_interp_bound_m": float(getattr(log, "separation_interp_bound_m", NAN)),
        "conflicts": n_conf,
        "conflict_episodes": n_ep,
        "ipr": ipr(n_conf, n_los),
        "dep": dep(n_conf, ref_conf),
        "dep_episodes": dep(n_ep, ref_ep),
        "intrusion_severity_max": intrusion_severity_max(log, scan),
        "intrusion_severity_mean": intrusion_severity_mean(log, scan),
        "arrived_fraction": arrived_fraction(log),
        "time_to_destination_s": time_to_destination(log),
        "min_obstacle_clearance_m": min_obstacle_clearance(log),
        "min_manned_clearance_m": min_manned_clearance(log),
        "path_efficiency": path_efficiency(log),
        "extra_distance_pct": extra_distance_pct(log),
        "work_J": work(log),
        "control_effort": control_effort(log),
        "filter_change_effort": filter_change_effort(log),
        "envelope_violations": env["total"],
    }
    for lim in ENVELOPE_LIMITS:
        for part in ("count", "time_s", "excess"):
            m[f"envelope_{lim}_{part}"] = env[f"{lim}_{part}"]
    sat = envelope_saturations(log)
    m["envelope_saturations"] = sat["total"]
    for lim in SATURATION_LIMITS:
        for part in ("saturated_count", "saturated_time_s", "demand_excess"):
            m[f"envelope_{lim}_{part}"] = sat[f"{lim}_{part}"]
    m["envelope_autopilot_saturations"] = sat["autopilot_total"]
    mar = margins(log, scan)
    for lim in MARGIN_LIMITS:
        for part in MARGIN_PARTS:
            m[f"margin_{lim}_{part}"] = mar[f"{lim}_{part}"]
    m.update({
        "filter_interventions": filter_count(log, "intervened"),
        "filter_infeasible": filter_count(log, "infeasible"),
        "filter_inaccurate": filter_count(log, "inaccurate"),
        "filter_fallbacks": filter_count(log, "fallback"),
        "filter_barrier_relaxed": filter_count(log, "barrier_relaxed"),
        "filter_outside_safe_set": filter_count(log, "outside_safe_set"),
        "filter_certified_relaxed": filter_count(log, "certified_relaxed"),
        "filter_rows_dropped": filter_sum(log, "rows_dropped"),
        "filter_one_way_rows": filter_sum(log, "one_way_rows"),
        "filter_slack_max": filter_slack_max(log),
        "filter_solve_us_p50": filter_solve_us(log, 50),
        "filter_solve_us_p99": filter_solve_us(log, 99),
        **filter_activity(log),
        "swarm_order": swarm_order(log, samples),
        "swarm_union": swarm_union(log, samples),
        "formation_shape_error": formation_shape_error(log, samples),
        "compute_us_per_uav_step_p50": compute_us_per_uav_step(log, 50),
        "compute_us_per_uav_step_p99": compute_us_per_uav_step(log, 99),
        "wall_time_s": float(log.wall_time_s),
        "planner_solve_s": float(st.sum()) if st is not None and st.size else NAN,
        "planner_solve_max_s": float(st.max()) if st is not None and st.size else NAN,
        "planner_solves": int(st.size) if st is not None else 0,
    })
    summary = log.extra.get("planner_summary") if isinstance(log.extra, dict) else None
    for k, default in PLANNER_SUMMARY_DEFAULTS.items():
        v = summary.get(k, default) if isinstance(summary, dict) else default
        m[k] = v if k in STRING_KEYS else (default if v is None else v)
    return {k: m[k] for k in METRIC_KEYS}


def empty_metrics(error: str, **known) -> dict:
    """The metrics row of a run that produced no log (an exception, a timeout).

    Every key is NaN, counts included (nothing was measured, so not even a zero is claimed);
    ``error`` is set and any ``known`` values (e.g. the wall time spent) are filled in.
    """
    m = {k: (None if k in STRING_KEYS else NAN) for k in METRIC_KEYS}
    m["error"] = error
    m.update(known)
    return m


def to_jsonable(metrics: dict) -> dict:
    """A copy for JSON: NaN and infinities become None (``null``), numpy scalars Python ones."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, (np.integer,)):
            v = int(v)
        elif isinstance(v, (np.floating, float)):
            v = float(v) if math.isfinite(v) else None
        elif isinstance(v, np.bool_):
            v = bool(v)
        out[k] = v
    return out


def from_jsonable(doc: dict) -> dict:
    """Inverse of :func:`to_jsonable` for the metric keys: ``null`` numbers become NaN."""
    out = dict(doc)
    for k, v in doc.items():
        if v is None and k not in STRING_KEYS:
            out[k] = NAN
    return out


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
    "flown_margins", "obstacle_clearances", "margin_series",
]
