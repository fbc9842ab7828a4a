"""Margins to every limit of :data:`comparisons.metrics.MARGIN_LIMITS` (the section comment below
defines them)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from fieldctl.obstacles import is_manned
from fieldctl.separation import SeparationMonitor, SeparationSummary
from fieldctl.vehicle import GAMMA, H, MARGIN_NEAR_FRACTION, N_LOAD, PHI, SATURATION_LIMITS, THRUST, V

from ._common import Chunk, _scan, flying, log_chunk, streamed
from .paths import ClearanceTally, _clearance_tally, _clearances
from .keys import MARGIN_LIMITS, MARGIN_SERIES_REACH, NAN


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
    return _ranges(log.scenario)


def _ranges(sc) -> dict[str, float]:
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
    chunk = log_chunk(log)
    return {lim: _flown(log.scenario, lim, chunk) for lim in MARGIN_LIMITS[:10]}


def flown_margin(log, lim: str, mask: np.ndarray | None = None) -> np.ndarray | None:
    """One limit's array of :func:`flown_margins` (one (K, N) array at a time: :func:`margins`
    holds a single limit's temporaries, not all ten); ``mask`` is :func:`flying` if known."""
    return _flown(log.scenario, lim, log_chunk(log, mask))


def _flown(sc, lim: str, chunk: Chunk) -> np.ndarray | None:
    """:func:`flown_margin` of the rows of ``chunk`` (k, N); the roll rate of its first row
    from the chunk's ``prev`` (wings level at the log's row 0)."""
    env = sc.envelope
    s = np.asarray(chunk.states, float)
    mask = chunk.fly
    v: np.ndarray | None = None
    if lim == "alt_floor":
        v = s[:, :, H] - env.h_min
    elif lim == "alt_ceiling":
        v = env.h_max - s[:, :, H]
    elif sc.vehicle == "particle":
        v = sc.particle.speed_max - s[:, :, V] if lim == "v_max" else None
    elif lim == "v_min":
        v = s[:, :, V] - env.v_min
    elif lim == "v_max":
        v = env.v_max - s[:, :, V]
    elif lim in ("climb", "descent"):
        vs = s[:, :, V] * np.sin(s[:, :, GAMMA])
        v = env.climb_rate_max - vs if lim == "climb" else env.descent_rate_max + vs
    else:
        c = np.asarray(chunk.controls, float)
        if lim == "bank":
            v = env.bank_max - np.abs(c[:, :, PHI])
        elif lim == "load_factor":
            v = np.minimum(c[:, :, N_LOAD] - env.n_min, env.n_max - c[:, :, N_LOAD])
        elif lim == "thrust":
            v = np.minimum(c[:, :, THRUST], env.thrust_max - c[:, :, THRUST])
        elif lim == "roll_rate" and env.roll_rate_max is not None:
            c = np.asarray(chunk.extended("controls"), float)  # the previous row in front
            mask_x = chunk.extended("fly")
            bank = np.where(np.isfinite(c[:, :, PHI]), c[:, :, PHI], 0.0)
            if chunk.prev is None or chunk.prev.start == 0:
                bank[:1] = 0.0  # wings level at the start (row 0 has no control)
            rate = np.full(bank.shape, np.nan)
            dt = np.diff(np.asarray(chunk.extended("t"), float))
            with np.errstate(divide="ignore", invalid="ignore"):
                rate[1:] = np.abs(np.diff(bank, axis=0)) / dt[:, None]
            rate[1:][~(mask_x[1:] & mask_x[:-1])] = np.nan
            rate[1:][~np.isfinite(c[1:, :, PHI])] = np.nan
            v = env.roll_rate_max - (rate if chunk.prev is None else rate[1:])
    return None if v is None else np.where(mask, v, np.nan)


def obstacle_clearances(log, obstacles=None, chunk_points: int = 200_000) -> np.ndarray | None:
    """(K, N) signed clearance [m] of each flying UAV to the nearest of ``obstacles`` (default:
    all of the scenario's) at each logged sample (NaN where a UAV does not fly), by
    :func:`fieldctl.obstacles.obstacle_distances` as :func:`min_obstacle_clearance`; None
    without obstacles."""
    obstacles = log.scenario.obstacles if obstacles is None else tuple(obstacles)
    if not obstacles:
        return None
    return _clearances(obstacles, log_chunk(log), chunk_points)


class MarginTally:
    """The running figures of the flown margins of :func:`margins`, fed chunk by chunk
    (:class:`Chunk`): per limit of ``MARGIN_LIMITS[:10]`` the tightest finite margin and the
    UAV-seconds near the limit (the section comment above), and the pair-seconds of the logged
    track within ``(1 + MARGIN_NEAR_FRACTION) r_pr`` horizontally while vertically within h_pr,
    judged in continuous time between the logged samples (a
    :class:`fieldctl.separation.SeparationMonitor` fed the consecutive rows, as
    :func:`fieldctl.separation.track_separation` does).

    Parameters
    ----------
    scenario : Scenario
    n : int
        UAVs.
    near_separation : bool
        Judge the separation's time near (False: not needed, e.g. when the run's closest
        approach is known to stay beyond the near band).
    """

    key = "margins"

    def __init__(self, scenario, n: int, near_separation: bool = True):
        self.scenario = scenario
        self.ranges = _ranges(scenario)
        self.lo = dict.fromkeys(MARGIN_LIMITS[:10], NAN)
        self.near = dict.fromkeys(MARGIN_LIMITS[:10], 0.0)
        self.applies = dict.fromkeys(MARGIN_LIMITS[:10], True)
        self.monitor = None
        if near_separation and n >= 2:
            self.monitor = SeparationMonitor(n, (1.0 + MARGIN_NEAR_FRACTION) * float(scenario.protection_radius),
                                             float(scenario.protection_height))
        self.rows = 0
        self._first = None  # (positions, mask) of row 0, for a log of a single row

    def add(self, chunk: Chunk) -> MarginTally:
        """Take the rows of ``chunk``."""
        if not len(chunk):
            return self
        w = chunk.weights()
        for lim in MARGIN_LIMITS[:10]:
            rng = self.ranges[lim]
            if not math.isfinite(rng):
                continue
            values = _flown(self.scenario, lim, chunk)
            if values is None:
                self.applies[lim] = False
                continue
            finite = values[np.isfinite(values)]
            if len(finite):
                lo = float(finite.min())
                self.lo[lim] = lo if not self.lo[lim] <= lo else self.lo[lim]  # (NaN: none yet)
            with np.errstate(invalid="ignore"):
                near = values < MARGIN_NEAR_FRACTION * rng
            self.near[lim] += float(np.sum(near * w[:, None]))
            del values, near
        if self.monitor is not None:
            if self.rows == 0:
                self._first = (np.array(chunk.states[0, :, :3]), np.array(chunk.fly[0]))
            t0, t1 = chunk.steps("t")
            p0, p1 = chunk.steps("states")
            fly0, _ = chunk.steps("fly")
            for k in range(len(t0)):
                self.monitor.update(p0[k, :, :3], p1[k, :, :3], float(t1[k] - t0[k]), fly0[k])
        self.rows += len(chunk)
        return self

    def figures(self, lim: str) -> tuple[float, float, float]:
        """(min, min / range, time near) of a flown limit (all NaN where it does not apply)."""
        rng = self.ranges[lim]
        if not self.applies[lim] or not math.isfinite(rng):
            return NAN, NAN, NAN
        lo = self.lo[lim]
        return lo, lo / rng, self.near[lim]

    def separation_near_s(self) -> float:
        """Pair-seconds of the logged track within the separation's near band."""
        mon = self.monitor
        if mon is None:
            return NAN
        if self.rows == 1 and self._first is not None:  # a single row: judged where it stands
            p, fly = self._first
            mon.update(p, p, 0.0, fly)
            self._first = None
        return float(mon.summary().los_time_s)


def margins(log, scan: SeparationSummary | None = None) -> dict[str, float]:
    """Margins to every limit of :data:`MARGIN_LIMITS`: ``<limit>_min`` [the limit's units,
    :data:`MARGIN_UNITS`], ``<limit>_min_norm`` (over :func:`margin_ranges`) and
    ``<limit>_time_near_s`` (UAV-seconds, pair-seconds for separation), as the section comment
    above defines them; NaN where a limit does not apply (or, for the clamped limits, was not
    measured). The flown figures are those of a :class:`MarginTally` fed the whole log (or a
    streamed run's chunks), the clearances those of a :class:`ClearanceTally`."""
    sc = log.scenario
    ranges = margin_ranges(log)
    res: dict[str, float] = {}
    r_pr = float(sc.protection_radius)
    n = np.asarray(log.states).shape[1]
    d = _scan(log, scan).min_separation_m if n >= 2 else NAN
    near_band = d < (1.0 + MARGIN_NEAR_FRACTION) * r_pr
    tally = streamed(log, MarginTally.key)
    if tally is None:
        tally = MarginTally(sc, n, near_separation=near_band).add(log_chunk(log))

    def put(lim, figs):
        res[f"{lim}_min"], res[f"{lim}_min_norm"], res[f"{lim}_time_near_s"] = figs

    for lim in MARGIN_LIMITS[:6]:
        put(lim, tally.figures(lim))
    sat = log.extra.get("saturation") if isinstance(log.extra, dict) else None
    for lim, key in zip(MARGIN_LIMITS[6:10], SATURATION_LIMITS):
        rng = ranges[lim]
        if sat is None or not math.isfinite(rng) or not tally.applies[lim]:
            put(lim, (NAN, NAN, NAN))
            continue
        lo, _, near = tally.figures(lim)
        worst = sat.get("demand_worst", {}).get(key)
        if worst is not None and math.isfinite(worst):
            lo = -float(worst)  # the tightest demand of every step, beyond the limit or not
        elif int(sat["count"][key]) > 0:
            lo = -float(sat["demand_excess"][key])  # the worst demand, beyond the limit
        put(lim, (lo, lo / rng, near))
    # separation, in continuous time
    if n < 2:
        put("separation", (NAN, NAN, NAN))
    else:
        near = tally.separation_near_s() if near_band else 0.0
        put("separation", (d - r_pr, d / r_pr - 1.0, float(near)))
    clear = _clearance_tally(log)
    for lim in ClearanceTally.GROUPS:
        if clear.obstacles[lim]:
            lo = clear.lo[lim]
            put(lim, (lo, lo / r_pr, clear.near[lim]))
        else:
            put(lim, (NAN, NAN, NAN))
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
