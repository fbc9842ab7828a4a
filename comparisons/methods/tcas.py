"""``tcas``: pairwise climb/descend resolution advisories in the manner of TCAS II.

The TCAS-like baseline (docs/design.md, "Baselines"), decentralized: each UAV tests the neighbours
it hears (the simulator's sensing edges, their states as heard, ``view.neighbours.heard``, used
as received
without dead reckoning by their age, as TCAS uses its surveillance replies), and the RA sense and
threat it uses of a neighbour are what that neighbour broadcast at the previous step (TCAS II's
coordination message; this message is modelled without latency or drops). The
detection follows NASA's DAIDALUS implementation of the
TCAS II resolution-advisory logic (nasa/daidalus: ``TCAS2D.horizontal_RA``, ``TCAS2D.tau_mod``,
``TCAS3D.vertical_RA`` and the ``TCASTable`` RA thresholds; docs/references.md, "TCAS II"). For an
ownship and one sensed intruder, with horizontal relative position ``s`` and velocity ``v``
(either sign convention: only ``|s|`` and ``s . v`` enter), vertical separation ``sz`` and rate
``vz`` (ownship minus intruder):

* modified tau ``tau_mod = (DMOD^2 - |s|^2) / (s . v)`` (0 when ``s . v`` is zero);
* horizontal test: ``|s| <= DMOD``, or closing (``s . v < 0``) with ``tau_mod <= TAU``;
* vertical test: ``|sz| <= ZTHR``, or the time to co-altitude ``-sz / vz`` in ``[0, TCOA]``
  (``TCOA = TAU``, as in the RA table);
* horizontal miss-distance filter (on by default, as in DAIDALUS' RA table): the straight-line
  projection passes within HMD and is not yet past it.

A resolution advisory (RA) is issued when all three hold. Each UAV resolves against **one**
threat, its most urgent one (inside DMOD first, then the smallest ``tau_mod``, then the nearest):
this is pairwise by design, so a climb against one intruder may run into another (the domino
effect the paper warns about). The RA only changes the vertical rate, to the RA rate (default the
envelope's climb or descent rate, never more); the horizontal command stays the goal command
(:func:`fieldctl.guidance.goal_velocity`). The RA (and its sense) is held while the RA condition
against its threat holds; once it fails ("clear of conflict") the UAV returns to the goal command.
Holding an RA on the horizontal test alone would, in formation flight inside DMOD, climb the
formation without end; with the full condition the RA ends once the pair is ZTHR apart and not
converging vertically within TCOA.

Sense selection and coordination
--------------------------------
The two UAVs of a pair choose opposite senses, as TCAS II coordinates them over the Mode S link:

1. a held RA is locked: it keeps its sense while its threat stays the same. A new RA against a
   threat that already broadcasts a sense against this UAV (at the previous step its threat was
   this UAV) takes the opposite one. A threat that broadcasts a sense against another UAV is not
   coordinating with this one (TCAS II sends its coordination to the threat it resolves
   against): its RA rate is projected to the CPA and the sense with the larger vertical miss is
   taken, ``|sz + (w_up,own - w_int) t|`` against ``|sz - (w_down,own + w_int) t|`` (the domino
   case of comparisons/crosscheck/tcas.py). A mutual pair that ended up with equal senses (both
   switched threats at the same step) is resolved by index: the lower index keeps its sense, the
   other reverses;
2. otherwise the sense is chosen from the pair's geometry, assuming both follow complementary
   RAs: climbing gives ``|sz + (w_up,own + w_down,int) t|`` of vertical miss at the CPA, descending
   ``|sz - (w_down,own + w_up,int) t|`` (``t = max(t_cpa, 0)``); the larger one wins. Because the
   intruder evaluates the mirrored expressions, the two choices are always opposite. An exact tie
   (co-altitude and equal rates) is broken deterministically: the UAV with the lower index climbs
   (TCAS II breaks simultaneous selections by the Mode S address);
3. a sense that would take the UAV within ``floor_margin`` of the envelope's altitude floor (or
   ceiling) before the CPA is inhibited (TCAS II inhibits descend RAs near the ground); in rule 2
   the inhibition is applied to the pair symmetrically.

A UAV whose threat changes re-selects its sense; a flip of a held sense is counted as a reversal
in :attr:`TCASController.stats`.

Scaling the sensitivity levels to the protection zone
-----------------------------------------------------
TCAS II protects against a near mid-air collision (NMAC: 500 ft horizontally, 100 ft
vertically); here the protection zone (r_pr, h_pr) plays that role. The thresholds of one
DAIDALUS sensitivity level (default SL 5: TAU 25 s, DMOD 0.55 NM, ZTHR 600 ft, HMD 3342 ft) are
scaled by the ratio of the zones:

* ``DMOD = DMOD_SL * r_pr / 500 ft`` and ``HMD = HMD_SL * r_pr / 500 ft``;
* ``ZTHR = ZTHR_SL * h_pr / 100 ft``;
* ``TAU = TCOA = TAU_SL * (h_pr / 100 ft) * (1500 ft/min / w)``, with w the slower of the RA climb
  and descent rates. TAU is a warning time for a vertical manoeuvre, so what is kept is the
  height an RA gains within TAU, measured in ZTHRs: ``TAU w / ZTHR = TAU_SL (1500 ft/min) /
  ZTHR_SL``, the standard TCAS II RA rate of 1500 ft/min standing for w.

With r_pr = h_pr = 3 m and w = 3 m/s, SL 5 gives DMOD = 20.0 m, HMD = 20.0 m, ZTHR = 18.0 m and
TAU = 6.25 s. Every threshold can be overridden in the scenario's ``[methods.tcas]`` table.
Obstacles are not avoided (TCAS resolves traffic only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from fieldctl.guidance import goal_velocity
from fieldctl.scenario.options import check_options, flag, number, one_of, options_from_table
from fieldctl.vehicle import velocity_vectors

from ..conflicts import ZERO_SPEED, detect_conflicts
from . import register
from .mvp import envelope_limits

FT = 0.3048
NM = 1852.0
NMAC_HORIZONTAL = 500.0 * FT
"""Horizontal size of a near mid-air collision [m] (the volume TCAS II protects)."""
NMAC_VERTICAL = 100.0 * FT
"""Vertical size of a near mid-air collision [m]."""
TCAS_RA_RATE = 1500.0 * FT / 60.0
"""The standard TCAS II climb/descend RA rate, 1500 ft/min [m/s]."""

SENSITIVITY_LEVELS = {
    # level: (TAU [s], DMOD [m], ZTHR [m], HMD [m]) of the TCAS II RA table (DAIDALUS TCASTable)
    3: (15.0, 0.20 * NM, 600.0 * FT, 1215.0 * FT),
    4: (20.0, 0.35 * NM, 600.0 * FT, 2126.0 * FT),
    5: (25.0, 0.55 * NM, 600.0 * FT, 3342.0 * FT),
    6: (30.0, 0.80 * NM, 600.0 * FT, 4861.0 * FT),
    7: (35.0, 1.10 * NM, 700.0 * FT, 6683.0 * FT),
}


@dataclass(frozen=True)
class TCASThresholds:
    """The RA thresholds in use, SI units: TAU = TCOA [s], DMOD, ZTHR, HMD [m]."""

    tau: float
    dmod: float
    zthr: float
    hmd: float


def scaled_thresholds(level: int, protection_radius: float, protection_height: float,
                      ra_rate: float) -> TCASThresholds:
    """One sensitivity level's RA thresholds scaled to the protection zone (module docstring).

    Parameters
    ----------
    level : int
        TCAS II sensitivity level, 3 to 7.
    protection_radius, protection_height : float
        r_pr and h_pr [m].
    ra_rate : float
        The vertical rate of an RA [m/s] (the slower of climb and descent).
    """
    if level not in SENSITIVITY_LEVELS:
        raise ValueError(f"level: must be one of {sorted(SENSITIVITY_LEVELS)}, got {level!r}")
    tau, dmod, zthr, hmd = SENSITIVITY_LEVELS[level]
    kh = protection_radius / NMAC_HORIZONTAL
    kv = protection_height / NMAC_VERTICAL
    return TCASThresholds(tau=tau * kv * TCAS_RA_RATE / ra_rate, dmod=dmod * kh, zthr=zthr * kv, hmd=hmd * kh)


def tau_mod(dmod: float, s, v):
    """Modified tau ``(DMOD^2 - |s|^2) / (s . v)`` per row of ``s``, ``v`` (E, 2); 0 where ``s . v = 0``."""
    s = np.asarray(s, float)
    v = np.asarray(v, float)
    sv = np.einsum("ij,ij->i", s, v)
    ss = np.einsum("ij,ij->i", s, s)
    zero = np.abs(sv) <= 1e-12
    return np.where(zero, 0.0, (dmod**2 - ss) / np.where(zero, 1.0, sv))


def horizontal_ra(dmod: float, tau: float, s, v):
    """TCAS II horizontal RA test per row: inside DMOD, or closing with ``tau_mod <= TAU``."""
    s = np.asarray(s, float)
    v = np.asarray(v, float)
    sv = np.einsum("ij,ij->i", s, v)
    r = np.hypot(s[:, 0], s[:, 1])
    return (r <= dmod) | ((sv < 0.0) & (tau_mod(dmod, s, v) <= tau))


def vertical_ra(sz, vz, zthr: float, tcoa: float):
    """TCAS II vertical RA test per row: ``|sz| <= ZTHR`` or time to co-altitude in ``[0, TCOA]``."""
    sz = np.asarray(sz, float)
    vz = np.asarray(vz, float)
    moving = np.abs(vz) > ZERO_SPEED
    tcoa_now = -sz / np.where(moving, vz, 1.0)
    return (np.abs(sz) <= zthr) | (moving & (tcoa_now >= 0.0) & (tcoa_now <= tcoa))


@dataclass(frozen=True)
class TCASOptions:
    """Options of the ``tcas`` baseline (scenario table ``[methods.tcas]``); see the module docstring.

    Attributes
    ----------
    sensitivity_level : int
        DAIDALUS/TCAS II sensitivity level whose thresholds are scaled, 3 to 7.
    tau, dmod, zthr, hmd : float or None
        Override the scaled TAU (= TCOA) [s], DMOD, ZTHR, HMD [m]; each > 0.
    hmd_filter : bool
        Apply the horizontal miss-distance filter.
    ra_rate : float or None
        RA vertical rate [m/s], > 0; capped by the envelope's climb and descent rates. ``None``:
        the envelope's rates.
    floor_margin : float or None
        Clearance above the altitude floor (and below the ceiling) that inhibits a descend
        (climb) RA [m], >= 0; ``None``: the protection height.
    """

    sensitivity_level: int = 5
    tau: float | None = None
    dmod: float | None = None
    zthr: float | None = None
    hmd: float | None = None
    hmd_filter: bool = True
    ra_rate: float | None = None
    floor_margin: float | None = None

    OPTION_RULES: ClassVar[dict] = {
        "sensitivity_level": one_of(*SENSITIVITY_LEVELS),
        "tau": number(0.0, 600.0, lo_open=True, optional=True, unit="s"),
        "dmod": number(0.0, 1.0e4, lo_open=True, optional=True, unit="m"),
        "zthr": number(0.0, 1.0e4, lo_open=True, optional=True, unit="m"),
        "hmd": number(0.0, 1.0e4, lo_open=True, optional=True, unit="m"), "hmd_filter": flag(),
        "ra_rate": number(0.0, 100.0, lo_open=True, optional=True, unit="m/s"),
        "floor_margin": number(0.0, 1.0e4, optional=True, unit="m")}

    def __post_init__(self):
        check_options(self, "methods.tcas")

    @classmethod
    def from_scenario(cls, scenario) -> "TCASOptions":
        """The options of ``scenario.methods["tcas"]``; a bad key or value raises :class:`ScenarioError`."""
        return options_from_table(cls, scenario.methods.get("tcas"), "methods.tcas")


class TCASController:
    """The ``tcas`` controller: one RA per UAV against its most urgent threat, coordinated pairwise.

    Per-UAV state between steps: the current threat (index, -1 for none) and the RA sense
    (+1 climb, -1 descend, 0 none). :attr:`stats` counts RA UAV-steps, new RAs and reversals.

    Parameters
    ----------
    thresholds : TCASThresholds
    speed : float or ndarray (N,)
        Cruise speed of the goal command [m/s], per UAV (:meth:`Scenario.cruise_speeds`).
    climb_rate, descent_rate : float
        RA vertical rates [m/s] (already capped by the envelope).
    hmd_filter : bool
    h_min, h_max, floor_margin : float
        Altitude floor and ceiling [m] and the clearance that inhibits an RA sense.
    """

    name = "tcas"

    def __init__(self, thresholds: TCASThresholds, speed: float, climb_rate: float, descent_rate: float,
                 hmd_filter: bool, h_min: float, h_max: float, floor_margin: float):
        self.thresholds = thresholds
        self.speed = speed
        self.climb_rate = climb_rate
        self.descent_rate = descent_rate
        self.hmd_filter = hmd_filter
        self.h_min = h_min
        self.h_max = h_max
        self.floor_margin = floor_margin
        self.reset(None, None)

    def reset(self, scenario, rng) -> None:
        """Clear every RA (the controller is deterministic; ``rng`` is unused)."""
        self.threat = None
        self.sense = None
        self.stats = {"ra_uav_steps": 0, "new_ras": 0, "reversals": 0}

    def advisories(self, view):
        """RA test per sensing edge: ``(conflict_set, ra, urgency)``.

        ``ra`` is the full RA condition (horizontal, vertical and HMD tests), ``urgency`` the threat
        ranking key (0 inside DMOD, else ``tau_mod`` while closing, ``inf`` otherwise).
        """
        th = self.thresholds
        state = view.state
        g = view.neighbours
        heard = g.heard  # (E, 6): what src heard of dst, as received
        cs = detect_conflicts(state[:, :3], velocity_vectors(state), g.src, g.dst, th.hmd, th.zthr, th.tau,
                              heard_positions=heard[:, :3], heard_velocities=velocity_vectors(heard))
        s, v, r = cs.rel_pos, cs.rel_vel, cs.dist
        sv = np.einsum("ij,ij->i", s, v)
        horiz = horizontal_ra(th.dmod, th.tau, s, v)
        vert = vertical_ra(-cs.dh, -cs.dvs, th.zthr, th.tau)
        if self.hmd_filter:
            v2 = np.einsum("ij,ij->i", v, v)
            moving = v2 > ZERO_SPEED**2
            half = np.sqrt(np.maximum(th.hmd**2 - cs.d_cpa**2, 0.0)) / np.sqrt(np.where(moving, v2, 1.0))
            hmd_ok = np.where(moving, (cs.d_cpa <= th.hmd) & (cs.t_cpa + half >= 0.0), r <= th.hmd)
        else:
            hmd_ok = np.ones(cs.count, dtype=bool)
        urgency = np.where(r <= th.dmod, 0.0, np.where(sv < 0.0, tau_mod(th.dmod, s, v), np.inf))
        return cs, horiz & vert & hmd_ok, urgency

    def _geometric_sense(self, cs, e, h_own, h_int):
        """Pair-symmetric sense for the ownship of edges ``e`` (module docstring, rules 2 and 3)."""
        t = np.maximum(cs.t_cpa[e], 0.0)
        sz = -cs.dh[e]
        w_sum = self.climb_rate + self.descent_rate
        miss_up = np.abs(sz + w_sum * t)
        miss_dn = np.abs(sz - w_sum * t)
        tie_up = cs.src[e] < cs.dst[e]
        sense = np.where(miss_up > miss_dn + 1e-9, 1, np.where(miss_dn > miss_up + 1e-9, -1,
                                                                np.where(tie_up, 1, -1)))
        down_blocked_own = h_own - self.descent_rate * t < self.h_min + self.floor_margin
        up_blocked_own = h_own + self.climb_rate * t > self.h_max - self.floor_margin
        down_blocked_int = h_int - self.descent_rate * t < self.h_min + self.floor_margin
        up_blocked_int = h_int + self.climb_rate * t > self.h_max - self.floor_margin
        force_up = down_blocked_own | up_blocked_int
        force_dn = up_blocked_own | down_blocked_int
        sense = np.where(force_up & ~force_dn, 1, np.where(force_dn & ~force_up, -1, sense))
        return sense.astype(int)

    def command(self, view):
        state = view.state
        n = len(state)
        if self.threat is None or len(self.threat) != n:
            self.threat = np.full(n, -1, dtype=np.intp)
            self.sense = np.zeros(n, dtype=int)
        goal = goal_velocity(state[:, :3], view.destinations, view.arrived, self.speed)
        cs, ra, urgency = self.advisories(view)
        src, dst = cs.src, cs.dst
        cand = np.flatnonzero(ra & view.active[src])

        new_threat = np.full(n, -1, dtype=np.intp)
        new_sense = np.zeros(n, dtype=int)
        if len(cand):
            order = cand[np.lexsort((cs.dist[cand], urgency[cand], src[cand]))]
            first = np.ones(len(order), dtype=bool)
            first[1:] = src[order][1:] != src[order][:-1]
            e = order[first]
            own, intr = src[e], dst[e]
            new_threat[own] = intr
            s_own, s_int = self.sense[own], self.sense[intr]
            mutual = self.threat[intr] == own
            # a held RA is locked against its threat; of a mutual pair that ended up with equal
            # senses, the lower index keeps its sense and the other complements it
            keep = ((s_own != 0) & (self.threat[own] == intr)
                    & ~(mutual & (s_int == s_own) & (own > intr)))
            sense = self._geometric_sense(cs, e, state[own, 2], view.neighbours.heard[e, 2])
            t = np.maximum(cs.t_cpa[e], 0.0)
            # a threat that resolves against us broadcasts its sense to us: take the complement;
            # one that resolves against another UAV is not coordinating with us (TCAS II addresses
            # its coordination to its threat): project its RA rate and take the larger miss
            w_int = np.where(s_int > 0, self.climb_rate, -self.descent_rate)
            miss_up = np.abs(-cs.dh[e] + (self.climb_rate - w_int) * t)
            miss_dn = np.abs(-cs.dh[e] - (self.descent_rate + w_int) * t)
            projected = np.where(miss_up > miss_dn + 1e-9, 1, np.where(miss_dn > miss_up + 1e-9, -1, -s_int))
            sense = np.where(s_int != 0, np.where(mutual, -s_int, projected), sense)
            blocked_dn = state[own, 2] - self.descent_rate * t < self.h_min + self.floor_margin
            blocked_up = state[own, 2] + self.climb_rate * t > self.h_max - self.floor_margin
            sense = np.where((sense < 0) & blocked_dn & ~blocked_up, 1,
                             np.where((sense > 0) & blocked_up & ~blocked_dn, -1, sense))
            sense = np.where(keep, s_own, sense)
            new_sense[own] = sense
            self.stats["new_ras"] += int(np.sum(s_own == 0))
            self.stats["reversals"] += int(np.sum((s_own != 0) & (sense != s_own)))
        self.threat, self.sense = new_threat, new_sense
        self.stats["ra_uav_steps"] += int(np.sum(new_sense != 0))

        cmd = goal
        ra = new_sense != 0
        cmd[ra, 2] = np.where(new_sense[ra] > 0, self.climb_rate, -self.descent_rate)
        return cmd


@register("tcas", "pairwise climb/descend resolution advisories in the manner of TCAS II", options=TCASOptions)
def build(scenario, seed: int = 0):
    opt = TCASOptions.from_scenario(scenario)
    _, _, climb_max, descent_max = envelope_limits(scenario)
    climb = climb_max if opt.ra_rate is None else min(opt.ra_rate, climb_max)
    descent = descent_max if opt.ra_rate is None else min(opt.ra_rate, descent_max)
    base = scaled_thresholds(opt.sensitivity_level, scenario.protection_radius, scenario.protection_height,
                             min(climb, descent))
    th = TCASThresholds(tau=base.tau if opt.tau is None else float(opt.tau),
                        dmod=base.dmod if opt.dmod is None else float(opt.dmod),
                        zthr=base.zthr if opt.zthr is None else float(opt.zthr),
                        hmd=base.hmd if opt.hmd is None else float(opt.hmd))
    if scenario.vehicle == "particle":
        h_min, h_max = -math.inf, math.inf
    else:
        h_min, h_max = scenario.envelope.h_min, scenario.envelope.h_max
    margin = scenario.protection_height if opt.floor_margin is None else float(opt.floor_margin)
    ctrl = TCASController(th, scenario.cruise_speeds(), climb, descent, opt.hmd_filter, h_min, h_max, margin)
    return ctrl, None
