"""The flight envelope: flown violations and saturated commands (module docstring of
:mod:`comparisons.metrics`, "Envelope")."""

from __future__ import annotations

import numpy as np

from fieldctl.vehicle import ENVELOPE_TOLERANCE, GAMMA, H, SATURATION_LIMITS, V

from ._common import flying, time_weights
from .keys import ENVELOPE_LIMITS, NAN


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
    mask = flying(log)
    return {lim: limit_excess(log, lim, mask) for lim in ENVELOPE_LIMITS}


def limit_excess(log, lim: str, mask: np.ndarray | None = None) -> np.ndarray | None:
    """One limit's array of :func:`envelope_excess` (one (K, N) array at a time:
    :func:`envelope_violations` holds a single limit's temporaries); ``mask`` is :func:`flying`
    if known."""
    sc = log.scenario
    env = sc.envelope
    s = np.asarray(log.states)
    ex: np.ndarray | None
    if lim == "h":
        h = s[:, :, H]
        ex = np.maximum(env.h_min - h, h - env.h_max)
    elif sc.vehicle == "particle":
        ex = s[:, :, V] - sc.particle.speed_max if lim == "V" else None
    elif lim == "V":
        speed = s[:, :, V]
        ex = np.maximum(env.v_min - speed, speed - env.v_max)
    else:
        vs = s[:, :, V] * np.sin(s[:, :, GAMMA])
        ex = vs - env.climb_rate_max if lim == "climb_rate" else -vs - env.descent_rate_max
    if ex is None:
        return None
    return np.where(flying(log) if mask is None else mask, ex, -np.inf)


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
    mask = flying(log)
    for lim in ENVELOPE_LIMITS:
        ex = limit_excess(log, lim, mask)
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
