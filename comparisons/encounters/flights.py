"""Flying the encounters: their scenarios, chunks, calibration, and the per-encounter figures.

Back-projection of the sampled CPA geometry to starts and destinations, the stand-alone scenario
of one encounter and the chunk that holds many in isolated grid cells (:func:`batch_scenario`,
:func:`split_log`, :func:`isolation_margin`), the calibration that makes ``none`` pass through
the sampled CPA positions (:func:`calibrate`), the continuous-time separation figures of one
encounter (:func:`pair_track_approach`, :func:`encounter_metrics`, :data:`METHOD_KEYS`) and
:func:`fly_encounters`, which flies one method on a list of encounters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from fieldctl.guidance import cruise_speed
from fieldctl.scenario import Scenario, UAVSpec
from fieldctl.separation import segment_approach
from fieldctl.simulator import RunLog

from ..methods import get_method
from ..metrics import arrived_fraction, envelope_violations, filter_count, flying
from ..runner import DEFAULT_RUN_TIME_LIMIT_S, REFERENCE_METHOD, fly
from .sampling import Encounter, EncounterModel


BATCH_TIME_LIMIT_PER_ENCOUNTER_S = 5.0
"""Wall-time limit of a chunk's flight per encounter [s] (at least the runner's per-run limit);
a chunk over it is flown again one encounter at a time, each with the runner's limit."""

METHOD_KEYS = ("los", "los_pairs", "los_time_s", "min_separation_m", "min_scaled_separation",
               "intrusion_severity_max", "arrived_fraction", "envelope_violations", "filter_interventions",
               "filter_infeasible", "filter_fallbacks", "steps", "wall_time_s", "error")
"""Per-encounter figures of one method (:func:`encounter_metrics`), the ``<method>.<key>`` columns."""


# --------------------------------------------------------------------------------------------
# scenarios
def back_project(enc: Encounter, template: Scenario, model: EncounterModel, shift: np.ndarray | None = None):
    """Initial positions (n, 3), headings [rad] (n,), speeds (n,) and destinations (n, 3).

    ``start = p_cpa - v t_cpa`` and ``destination = p_cpa + (v / |v|) V_cruise destination_after_s``
    on each straight track, both moved by ``shift`` (n, 3) (the calibration, :func:`calibrate`).
    """
    vel = enc.velocity
    speed = np.linalg.norm(vel, axis=1)
    start = enc.position_cpa - vel * enc.t_cpa
    dest = enc.position_cpa + vel / speed[:, None] * cruise_speed(template) * model.destination_after_s
    if shift is not None:
        start = start + shift
        dest = dest + shift
    return start, np.arctan2(vel[:, 1], vel[:, 0]), speed, dest


def _uav_specs(enc, template, model, shift, offset=(0.0, 0.0)):
    start, heading, speed, dest = back_project(enc, template, model, shift)
    off = np.array([offset[0], offset[1], 0.0])
    start, dest = start + off, dest + off
    return [UAVSpec(position=tuple(map(float, start[u])), speed=float(speed[u]),
                    heading_deg=float(np.degrees(heading[u])), destination=tuple(map(float, dest[u])))
            for u in range(enc.count)]


def encounter_scenario(enc: Encounter, template: Scenario, model: EncounterModel,
                       shift: np.ndarray | None = None) -> Scenario:
    """The stand-alone scenario of one encounter (its own coordinates, its own ``t_max``)."""
    return replace(template, name=enc.name, uavs=tuple(_uav_specs(enc, template, model, shift)),
                   description=f"{enc.kind} encounter {enc.index} ({enc.digest})",
                   simulation=replace(template.simulation, dt=model.dt, t_max=enc.t_max, log_every=1))


def cell_spacing(template: Scenario, model: EncounterModel) -> float:
    """Grid spacing [m] of a chunk: twice the farthest a UAV gets from its cell centre, plus the
    sensing range and 100 m (start at most ``V_cruise t_cpa_max + multi radius`` from the centre,
    then at most ``V_max (t_cpa_max + after_cpa_s)`` of flight)."""
    t_hi = model.t_cpa_range[1] + model.dt
    reach = (cruise_speed(template) * t_hi + model.multi_radius_factor * template.protection_radius
             + template.envelope.v_max * (t_hi + model.after_cpa_s))
    return 2.0 * reach + template.field_params.sensing_range + 100.0


@dataclass
class Batch:
    """Several encounters in one scenario: ``scenario``, each encounter's UAV ``rows`` and cell ``offsets``."""

    scenario: Scenario
    encounters: list
    rows: list
    offsets: np.ndarray
    spacing: float


def batch_scenario(encs: list, shifts: list, template: Scenario, model: EncounterModel,
                   t_max: float | None = None) -> Batch:
    """One scenario holding ``encs``, each in its own grid cell (see :func:`cell_spacing`).

    Its time limit is the longest ``t_max`` of the encounters, or ``t_max`` if given.
    """
    spacing = cell_spacing(template, model)
    side = int(math.ceil(math.sqrt(len(encs))))
    offsets = np.array([((k % side) * spacing, (k // side) * spacing) for k in range(len(encs))], float)
    uavs, rows = [], []
    for k, (enc, sh) in enumerate(zip(encs, shifts)):
        rows.append(np.arange(len(uavs), len(uavs) + enc.count))
        uavs.extend(_uav_specs(enc, template, model, sh, offsets[k]))
    t_max = max(enc.t_max for enc in encs) if t_max is None else t_max
    sc = replace(template, name="encounter-batch", uavs=tuple(uavs), description=f"{len(encs)} encounters",
                 simulation=replace(template.simulation, dt=model.dt, t_max=t_max, log_every=1))
    return Batch(sc, list(encs), rows, offsets, spacing)


def _stop_step(arrival_time: np.ndarray, t_max: float, dt: float, available: int) -> int:
    """The step at which a stand-alone run of these UAVs stops (all arrived, or its time limit)."""
    n_steps = int(np.ceil(t_max / dt - 1e-9))
    if np.all(np.isfinite(arrival_time)):
        last = int(np.max(np.round(arrival_time / dt)))
        if last <= n_steps:
            n_steps = last
    return min(n_steps, available)


def split_log(log: RunLog, batch: Batch, template: Scenario, model: EncounterModel, shifts: list) -> list:
    """Cut a chunk's log into one :class:`RunLog` per encounter, as its stand-alone run would be.

    Each slice has the encounter's UAV columns, positions moved back to the encounter's own
    coordinates, rows up to the step where its own run would stop, arrivals after that step
    removed, and its stand-alone scenario. Compute times are apportioned by UAV count.
    """
    out = []
    n_total = log.states.shape[1]
    dt = model.dt
    for k, enc in enumerate(batch.encounters):
        cols = batch.rows[k]
        arr = log.arrival_time[cols]
        stop = _stop_step(arr, enc.t_max, dt, log.steps)
        arr = np.where(np.round(arr / dt) <= stop, arr, np.nan)
        states = log.states[:stop + 1, cols].copy()
        states[:, :, 0] -= batch.offsets[k, 0]
        states[:, :, 1] -= batch.offsets[k, 1]
        share = len(cols) / n_total
        reports = {key: (v[:stop, cols] if np.ndim(v) >= 2 and v.shape[1] == n_total else v)
                   for key, v in log.filter_reports.items()}
        out.append(RunLog(
            scenario=encounter_scenario(enc, template, model, shifts[k]), seed=log.seed, method=log.method,
            t=log.t[:stop + 1], states=states, controls=log.controls[:stop + 1, cols],
            rates_ref=log.rates_ref[:stop + 1, cols], rates=log.rates[:stop + 1, cols], arrival_time=arr,
            active=log.active[cols], steps=stop, wall_time_s=log.wall_time_s * share,
            controller_time_s=log.controller_time_s[:stop] * share,
            filter_time_s=log.filter_time_s[:stop] * share if len(log.filter_time_s) else log.filter_time_s,
            filter_reports=reports, error=log.error,
            extra={k: log.extra[k] for k in ("filter_families",) if k in log.extra},
            removal_time=None if log.removal_time is None else log.removal_time[cols]))
    return out


def isolation_margin(log: RunLog, batch: Batch) -> float:
    """How far [m] the farthest UAV stayed inside its cell's isolation radius over the whole flight.

    The isolation radius is ``(spacing - sensing range) / 2``: while every UAV stays inside it, no
    UAV can sense another cell's UAVs. Negative: the cells were not isolated.
    """
    limit = 0.5 * (batch.spacing - batch.scenario.field_params.sensing_range)
    worst = -np.inf
    for k, cols in enumerate(batch.rows):
        xy = log.states[:, cols, :2] - batch.offsets[k]
        worst = max(worst, float(np.max(np.hypot(xy[..., 0], xy[..., 1]))))
    return limit - worst


# --------------------------------------------------------------------------------------------
# calibration
def calibrate(encs: list, template: Scenario, model: EncounterModel, seed: int):
    """Per-encounter shifts (n, 3) that make ``none`` pass through the sampled CPA positions.

    Flies ``none`` on the back-projected chunk once and returns, per encounter, minus each UAV's
    offset from its sampled CPA position at ``t_cpa`` (the module docstring explains why one
    translation is exact), and the error text of the flight (None when it flew).
    """
    zero = [np.zeros((e.count, 3)) for e in encs]
    batch = batch_scenario(encs, zero, template, model, t_max=max(e.t_cpa for e in encs) + model.dt)
    log, error, _ = fly(batch.scenario, REFERENCE_METHOD, seed, None)
    if log is None or log.error is not None:
        return zero, error or log.error
    shifts = []
    for k, enc in enumerate(encs):
        step = int(round(enc.t_cpa / model.dt))
        if step > log.steps:
            return zero, f"calibration: the none flight stopped at step {log.steps} before the CPA step {step}"
        flown = log.states[step, batch.rows[k], :3].copy()
        flown[:, :2] -= batch.offsets[k]
        shifts.append(enc.position_cpa - flown)
    return shifts, None


# --------------------------------------------------------------------------------------------
# per-encounter figures
def pair_track_approach(t: np.ndarray, positions: np.ndarray, r_pr: float, h_pr: float,
                        mask: np.ndarray | None = None) -> dict:
    """Continuous-time separation of every pair of a few UAVs over a sampled track.

    The relative position of each pair is taken as linear between consecutive samples and each
    piece is judged by :func:`fieldctl.separation.segment_approach` (the one closest-approach
    function of the project: the run metrics, the escape search and the planners' plan check
    use it too), vectorized over pairs and pieces. With ``log_every = 1`` (the study's setting)
    the pieces are the simulation steps, as the simulator's own monitor judges them.

    Parameters
    ----------
    t : ndarray (K,)
        Sample times [s].
    positions : ndarray (K, N, 3)
        Positions (x, y, h) [m].
    r_pr, h_pr : float
        Protection radius and height [m].
    mask : ndarray of bool (K, N), optional
        UAVs taking part; the piece from sample k to k + 1 uses the mask of sample k (as
        :func:`fieldctl.separation.track_separation`).

    Returns
    -------
    dict
        ``los`` (bool), ``los_pairs``, ``los_time_s`` (pair-seconds), ``min_separation_m`` (NaN
        if no pair is ever within h_pr vertically), ``min_scaled_separation`` (NaN with fewer
        than two UAVs taking part), ``intrusion_severity_max`` (0 without LoS).
    """
    pos = np.asarray(positions, float)[..., :3]
    k_samples, n = pos.shape[:2]
    if mask is None:
        mask = np.ones((k_samples, n), bool)
    i, j = np.triu_indices(n, 1)
    rel = pos[:, j] - pos[:, i]                                        # (K, P, 3)
    if k_samples >= 2:
        d0, d1 = rel[:-1], rel[1:]
        both = mask[:-1, i] & mask[:-1, j]
        dt = np.diff(np.asarray(t, float))
    else:  # a single sample: judged as a step of length 0, as track_separation does
        d0 = d1 = rel
        both = mask[:, i] & mask[:, j]
        dt = np.zeros(k_samples)
    steps, pairs = both.shape
    res = segment_approach(d0.reshape(-1, 3), d1.reshape(-1, 3), r_pr, h_pr)
    min_h = np.where(both, res.min_horizontal.reshape(steps, pairs), np.inf)
    min_s = np.where(both, res.min_scaled.reshape(steps, pairs), np.inf)
    frac = np.where(both, res.los_fraction.reshape(steps, pairs), 0.0)
    los = frac > 0.0
    los_pair = los.any(axis=0)
    d_los = np.where(los, min_h, np.inf).min(axis=0, initial=np.inf)
    best_h = float(min_h.min(initial=np.inf))
    best_s = float(min_s.min(initial=np.inf))
    return {
        "los": bool(los_pair.any()),
        "los_pairs": int(los_pair.sum()),
        "los_time_s": float(np.sum(frac * dt[:, None])),
        "min_separation_m": best_h if math.isfinite(best_h) else math.nan,
        "min_scaled_separation": best_s if math.isfinite(best_s) else math.nan,
        "intrusion_severity_max": float(np.max((r_pr - d_los[los_pair]) / r_pr)) if los_pair.any() else 0.0,
    }


def encounter_metrics(log: RunLog) -> dict:
    """The figures of :data:`METHOD_KEYS` for one encounter's log (docs/design.md, "Metrics").

    Separation in continuous time over every pair of the encounter (:func:`pair_track_approach`:
    :func:`fieldctl.separation.segment_approach` on every step of the log, the UAVs taking part
    given by :func:`comparisons.metrics.flying`), the same function for the reference ``none``
    and for every method, so a closest approach between two steps counts the same for all:
    LoS while horizontal < r_pr and vertical < h_pr; ``min_separation_m`` the smallest horizontal
    distance while vertically within h_pr (NaN if never); ``min_scaled_separation`` the smallest
    ``sqrt(dxy^2 + (dh r_pr / h_pr)^2) / r_pr``; ``los_time_s`` pair-seconds in LoS;
    ``intrusion_severity_max`` ``(r_pr - d_min) / r_pr`` of the worst LoS pair (0 without LoS).
    Arrival, envelope violations and filter counts are :mod:`comparisons.metrics`' own.
    """
    sc = log.scenario
    sep = pair_track_approach(log.t, np.asarray(log.states)[:, :, :3], sc.protection_radius,
                              sc.protection_height, flying(log))
    env = envelope_violations(log)
    return sep | {
        "arrived_fraction": arrived_fraction(log),
        "envelope_violations": int(env["total"]),
        "filter_interventions": filter_count(log, "intervened"),
        "filter_infeasible": filter_count(log, "infeasible"),
        "filter_fallbacks": filter_count(log, "fallback"),
        "steps": int(log.steps),
        "wall_time_s": float(log.wall_time_s),
        "error": log.error,
    }


def _error_metrics(error: str, wall: float = math.nan) -> dict:
    m = {k: math.nan for k in METHOD_KEYS}
    m["error"] = error
    m["wall_time_s"] = wall
    return m


def _fly_alone(enc, shift, method, seed, template, model) -> dict:
    sc = encounter_scenario(enc, template, model, shift)
    log, error, wall = fly(sc, method, seed, DEFAULT_RUN_TIME_LIMIT_S)
    if log is None:
        return _error_metrics(error, wall)
    return encounter_metrics(log)


def fly_encounters(encs: list, shifts: list, method: str, seed: int, template: Scenario,
                   model: EncounterModel) -> tuple[list, str]:
    """Fly ``method`` on ``encs``: their figures (one dict each) and how (``"batch"`` or ``"alone"``).

    Decentralized methods fly the encounters together (:func:`batch_scenario`); the chunk is
    flown again one encounter at a time when its flight fails, stops early, exceeds its time
    limit or the cells were not isolated. Centralized methods always fly one at a time.
    """
    if not get_method(method).centralized and len(encs) > 1:
        batch = batch_scenario(encs, shifts, template, model)
        limit = max(DEFAULT_RUN_TIME_LIMIT_S, BATCH_TIME_LIMIT_PER_ENCOUNTER_S * len(encs))
        log, error, _ = fly(batch.scenario, method, seed, limit)
        if log is not None and log.error is None and isolation_margin(log, batch) > 0.0:
            return [encounter_metrics(sl) for sl in split_log(log, batch, template, model, shifts)], "batch"
    return [_fly_alone(e, s, method, seed, template, model) for e, s in zip(encs, shifts)], "alone"
