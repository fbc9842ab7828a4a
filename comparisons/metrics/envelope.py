"""The flight envelope: flown violations and saturated commands (module docstring of
:mod:`comparisons.metrics`, "Envelope")."""

from __future__ import annotations

import numpy as np

from fieldctl.vehicle import ENVELOPE_TOLERANCE, GAMMA, H, SATURATION_LIMITS, V

from ._common import Chunk, flying, log_chunk, streamed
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
    return _excess(log.scenario, lim, np.asarray(log.states), flying(log) if mask is None else mask)


def _excess(sc, lim: str, s: np.ndarray, mask: np.ndarray) -> np.ndarray | None:
    """:func:`limit_excess` of the states ``s`` (k, N, 6) of some rows and their mask (k, N)."""
    env = sc.envelope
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
    return np.where(mask, ex, -np.inf)


def _limit_scale(sc, lim: str) -> float:
    env = sc.envelope
    scale = {"V": env.v_max, "climb_rate": env.climb_rate_max, "descent_rate": env.descent_rate_max,
             "h": env.h_max}[lim]
    return max(1.0, abs(scale))


class EnvelopeTally:
    """The running figures of :func:`envelope_violations`, fed chunk by chunk (:class:`Chunk`):
    per flown limit the samples in violation, their UAV-seconds and the largest finite excess.

    Parameters
    ----------
    scenario : Scenario
    """

    key = "envelope"

    def __init__(self, scenario):
        self.scenario = scenario
        self.count = dict.fromkeys(ENVELOPE_LIMITS, 0)
        self.time_s = dict.fromkeys(ENVELOPE_LIMITS, 0.0)
        self.worst = dict.fromkeys(ENVELOPE_LIMITS, -np.inf)  # the largest finite excess, in violation or not
        self.applies = dict.fromkeys(ENVELOPE_LIMITS, True)

    def add(self, chunk: Chunk) -> EnvelopeTally:
        """Take the rows of ``chunk``."""
        sc = self.scenario
        w = chunk.weights()
        for lim in ENVELOPE_LIMITS:
            ex = _excess(sc, lim, chunk.states, chunk.fly)
            if ex is None:
                self.applies[lim] = False
                continue
            bad = ex > ENVELOPE_TOLERANCE * _limit_scale(sc, lim)
            self.count[lim] += int(bad.sum())
            self.time_s[lim] += float(np.sum(bad * w[:, None]))
            finite = ex[np.isfinite(ex)]
            if len(finite):
                self.worst[lim] = max(self.worst[lim], float(finite.max()))
        return self

    def result(self) -> dict[str, float]:
        """The dict of :func:`envelope_violations`."""
        res: dict[str, float] = {}
        total = 0
        for lim in ENVELOPE_LIMITS:
            if not self.applies[lim]:
                res[f"{lim}_count"], res[f"{lim}_time_s"], res[f"{lim}_excess"] = 0, 0.0, NAN
                continue
            cnt = self.count[lim]
            res[f"{lim}_count"] = cnt
            res[f"{lim}_time_s"] = self.time_s[lim]
            worst = self.worst[lim]
            res[f"{lim}_excess"] = float(max(0.0, worst)) if cnt and np.isfinite(worst) else 0.0
            total += cnt
        res["total"] = total
        return res


def envelope_violations(log) -> dict[str, float]:
    """The flown limits: per limit of :data:`ENVELOPE_LIMITS`, ``count`` of (logged sample, UAV)
    in violation, total ``time_s`` in violation (UAV-seconds, backward weights) and worst
    ``excess`` (0 if none; NaN if not applicable); plus ``total``, the count over all limits
    (the ``envelope_violations`` key, which the tables' success requires to be 0).

    A value beyond its limit by more than ``ENVELOPE_TOLERANCE * max(1, |limit|)`` violates it.
    Bank, load factor, thrust and roll rate cannot be flown beyond their limits (the vehicle
    clips them); the commands that had to be clipped are reported beside this total, not in
    it, by :func:`envelope_saturations`. The figures are those of an :class:`EnvelopeTally` fed
    the whole log (or, for a streamed run, fed its chunks as it went).
    """
    tally = streamed(log, EnvelopeTally.key)
    if tally is None:
        tally = EnvelopeTally(log.scenario).add(log_chunk(log))
    return tally.result()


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
