"""Crosscheck of the ``tcas`` baseline on hand-worked encounters (published TCAS II thresholds).

Every number below is worked by hand from the formulas of the TCAS II RA logic as DAIDALUS
implements it (docs/references.md, "TCAS II"; comparisons/methods/tcas.py) and from SL 5 of the
RA table scaled to the default protection zone (r_pr = h_pr = 3 m, RA rate w = 3 m/s):

    DMOD = 0.55 NM * 3 m / 500 ft = 1018.6 * 3 / 152.4 = 20.0512 m     (DMOD^2 = 402.05 m^2)
    HMD  = 3342 ft * 3 m / 500 ft = 20.052 m
    ZTHR = 600 ft * 3 m / 100 ft  = 18 m
    TAU  = TCOA = 25 s * (3 m / 100 ft) * (1500 ft/min / 3 m/s) = 6.25 s

    tau_mod = (DMOD^2 - r^2) / (s . v)           horizontal: r <= DMOD, or s . v < 0 and tau_mod <= TAU
    vertical: |sz| <= ZTHR, or 0 <= -sz / vz <= TCOA        HMD filter: d_cpa <= HMD, CPA not yet past
    sense: the larger vertical miss at the horizontal CPA t_cpa, climb |sz + (w_own - w_int) t_cpa|
    against descend |sz - (w_own + w_int) t_cpa|; an intruder that is not manoeuvring against us
    flies its broadcast RA rate, one that is (a coordinated pair) the complement of ours.

Every UAV flies 16 m/s horizontally (in the domino case with its RA's vertical rate on top). A is
UAV 0, B UAV 1, C UAV 2; ``s`` is the horizontal relative position, ``sz`` = own - intruder.

``headon-150``
    A (0, 0, 100) east, B (150, 0, 99) west: r = 150 m, closing at 32 m/s, s . v = -4800.
    tau_mod = (402.05 - 22500) / -4800 = 4.604 s <= 6.25, |sz| = 1 <= 18, d_cpa = 0: RA.
    t_cpa = 150 / 32 = 4.6875 s; for A (sz = +1) climb gives |1 + 6 * 4.6875| = 29.1 m, descend
    |1 - 28.1| = 27.1 m: A climbs, B descends.
``headon-250``
    the same at r = 250 m: tau_mod = (402.05 - 62500) / -8000 = 7.762 s > 6.25: no RA.
``headon-202.5`` / ``headon-201.5`` (when it is issued)
    tau_mod = TAU at r^2 - 32 * 6.25 r - DMOD^2 = 0, r = 100 + sqrt(10000 + 402.05) = 201.99 m:
    1.500 s after the 250 m snapshot. At 202.5 m tau_mod = (402.05 - 41006.25) / -6480 = 6.266 s:
    none; at 201.5 m (402.05 - 40602.25) / -6448 = 6.235 s: RA (A climbs). The plain tau r / 32
    at 201.5 m is 6.297 s > 6.25: only the modified tau (DMOD) issues it there.
``crossing-20.5`` (just outside DMOD and HMD)
    90-degree crossing, A (0, 0, 100) east, B (80 + 28.991, -80, 100) north: s = (108.991, -80),
    v = (-16, 16), d_cpa = |s x v| / |v| = 16 * 28.991 / 22.627 = 20.5 m.
    r^2 = 11879.0 + 6400 = 18279.0, s . v = -16 * 188.991 = -3023.9,
    tau_mod = (402.05 - 18279.0) / -3023.9 = 5.912 s <= 6.25 and co-altitude, but the projected
    miss 20.5 m > HMD = 20.052 m: no RA (the HMD filter).
``crossing-19.5`` (just inside)
    B at (80 + 27.577, -80, 102): d_cpa = 19.5 m, r^2 = 17972.8, s . v = -3001.2,
    tau_mod = (402.05 - 17972.8) / -3001.2 = 5.854 s, |sz| = 2, d_cpa <= HMD: RA.
    t_cpa = 187.577 / 32 = 5.862 s; A (sz = -2): climb |-2 + 35.2| = 33.2, descend 37.2: A
    descends, B climbs.
``vertical-20-level``
    headon-150 with B 20 m above, both level: |sz| = 20 > ZTHR, vz = 0: no RA.
``vertical-20-desc3.0``
    B 20 m above descending 3 m/s: time to co-altitude -(-20) / 3 = 6.667 s > TCOA: no RA.
``vertical-20-desc3.5``
    B descending 3.5 m/s: 20 / 3.5 = 5.714 s <= 6.25: RA. A (sz = -20): climb |-20 + 28.1| = 8.1,
    descend |-20 - 28.1| = 48.1: A descends, B climbs.
``domino`` (three UAVs; resolving A-B by a climb brings A to C)
    Flown by hand, each UAV on its RA from the first step: A (16 t, 0, 100 + 3 t) east,
    B (150 - 16 t, 0, 99 - 3 t) west, C (88, 88 - 16 t, 124) south, level.

    t = 0: A-B is headon-150 (A climbs, B descends). A-C: s = (88, 88), s . v = -2816,
    tau_mod = (402.05 - 15488) / -2816 = 5.357 s <= 6.25 but |sz| = 24 > 18, level: no RA for C.
    C's vertical test then turns on when A's climb brings the time to co-altitude
    (24 - 3 t) / 3 down to TCOA: t = 1.75 s. At t = 1.7 s: (24 - 5.1) / 3 = 6.30 s: C none.
    At t = 1.8 s: (24 - 5.4) / 3 = 6.20 s <= 6.25; s = (59.2, 59.2), s . v = -1894.4,
    tau_mod = (402.05 - 7009.3) / -1894.4 = 3.488 s; d_cpa = 0: C's RA is issued against A, at
    t = 1.75 s. A keeps B as its threat (A-B: r = 92.4 m, tau_mod = (402.05 - 8537.8) / -2956.8 =
    2.752 s < 3.488 s) and its climb.
    C's sense: A is not manoeuvring against C (its threat is B; TCAS II sends its coordination
    message only to the threat it resolves against), so A is taken to hold its climb at 3 m/s;
    sz = 124 - 105.4 = 18.6 m, t_cpa = 1894.4 / 512 = 3.7 s: climb |18.6 + (3 - 3) 3.7| = 18.6 m,
    descend |18.6 - (3 + 3) 3.7| = 3.6 m: C climbs (the two then climb in parallel 18.6 m apart).
    Taking the opposite of A's climb instead (descend) drives C down into the climbing A:
    co-altitude 3.1 s later, at the horizontal CPA (the domino effect).
    t = 2.5 s: A (40, 0, 107.5), B (110, 0, 91.5): A-B r = 70, tau_mod = (402.05 - 4900) / -2240 =
    2.008 s, |sz| = 16 <= 18: A's climb held. A-C: s = (48, 48), tau_mod = (402.05 - 4608) / -1536
    = 2.738 s > 2.008 s: A's threat stays B. (This step is flown by hand with C level, the
    state of the t = 1.8 s step; C's RA, held, keeps its sense.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fieldctl.neighbours import NeighbourGraph
from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import SwarmView

from ..methods import build_method

SPEED = 16.0
RATE = 3.0
DMOD = 0.55 * 1852.0 * 3.0 / 152.4
ZTHR = 18.0
TAU = 6.25
HMD = 3342.0 * 3.0 / 500.0
SENSES = {1: "climb", -1: "descend", 0: "none"}


def scenario(count: int):
    """A scenario carrying the default vehicle, zone and ``tcas`` options, for ``count`` UAVs."""
    uavs = [dict(position=[0.0, 50.0 * k, 100.0], speed=SPEED, heading_deg=0.0,
                 destination=[1000.0, 50.0 * k, 100.0]) for k in range(count)]
    return scenario_from_dict(dict(name="crosscheck-tcas", destination_radius=15.0,
                                   simulation=dict(dt=0.05, t_max=10.0),
                                   field=dict(preset="gas", sensing_range=400.0), uavs=uavs))


def row_state(x, y, h, chi, vz=0.0):
    """State (x, y, h, V, gamma, chi) with horizontal speed 16 m/s and vertical rate ``vz``."""
    return [x, y, h, math.hypot(SPEED, vz), math.atan2(vz, SPEED), chi]


EAST, WEST, NORTH, SOUTH = 0.0, math.pi, math.pi / 2, -math.pi / 2


def headon(gap, dh=-1.0, vz_b=0.0):
    return np.array([row_state(0.0, 0.0, 100.0, EAST), row_state(gap, 0.0, 100.0 + dh, WEST, vz_b)])


def crossing(delta, dh):
    return np.array([row_state(0.0, 0.0, 100.0, EAST), row_state(80.0 + delta, -80.0, 100.0 + dh, NORTH)])


def domino(t):
    return np.array([row_state(16.0 * t, 0.0, 100.0 + 3.0 * t, EAST, 3.0 if t > 0 else 0.0),
                     row_state(150.0 - 16.0 * t, 0.0, 99.0 - 3.0 * t, WEST, -3.0 if t > 0 else 0.0),
                     row_state(88.0, 88.0 - 16.0 * t, 124.0, SOUTH)])


@dataclass(frozen=True)
class Case:
    """One hand-worked step: the states, the expected senses (per UAV) and the hand tau_mod of
    the (own, intruder) edge ``edge``. ``sequence`` groups steps flown by one controller."""

    name: str
    states: np.ndarray
    senses: tuple
    edge: tuple = (0, 1)
    tau_mod: float = math.nan
    threats: tuple | None = None
    sequence: str | None = None
    t: float = 0.0


CASES = (
    Case("headon-150", headon(150.0), (1, -1), tau_mod=4.6037),
    Case("headon-250", headon(250.0), (0, 0), tau_mod=7.7620),
    Case("headon-202.5", headon(202.5), (0, 0), tau_mod=6.2661),
    Case("headon-201.5", headon(201.5), (1, -1), tau_mod=6.2345),
    Case("crossing-20.5", crossing(28.991, 2.0), (0, 0), tau_mod=5.912),
    Case("crossing-19.5", crossing(27.577, 2.0), (-1, 1), tau_mod=5.854),
    Case("vertical-20-level", headon(150.0, 20.0), (0, 0), tau_mod=4.6037),
    Case("vertical-20-desc3.0", headon(150.0, 20.0, -3.0), (0, 0), tau_mod=4.6037),
    Case("vertical-20-desc3.5", headon(150.0, 20.0, -3.5), (-1, 1), tau_mod=4.6037),
    Case("domino t=0", domino(0.0), (1, -1, 0), edge=(0, 2), tau_mod=5.357, threats=(1, 0, -1),
         sequence="domino", t=0.0),
    Case("domino t=1.7", domino(1.7), (1, -1, 0), edge=(2, 0), tau_mod=(DMOD**2 - 2 * 60.8**2) / (-32 * 60.8),
         threats=(1, 0, -1), sequence="domino", t=1.7),
    Case("domino t=1.8", domino(1.8), (1, -1, 1), edge=(2, 0), tau_mod=3.488, threats=(1, 0, 0),
         sequence="domino", t=1.8),
    Case("domino t=2.5", domino(2.5), (1, -1, 1), edge=(0, 2), tau_mod=2.738, threats=(1, 0, 0),
         sequence="domino", t=2.5),
)


@dataclass(frozen=True)
class TCASRow:
    case: str
    expected: str
    ours: str
    expected_threats: str
    our_threats: str
    tau_mod_hand: float
    tau_mod_ours: float

    @property
    def agrees(self) -> bool:
        return (self.expected == self.ours and (self.expected_threats in ("", self.our_threats))
                and (math.isnan(self.tau_mod_hand) or abs(self.tau_mod_hand - self.tau_mod_ours) <= 2e-3))


def _view(sc, state, t):
    n = len(state)
    dest = np.tile([1.0e4, 0.0, 100.0], (n, 1))
    return SwarmView(t=t, dt=sc.simulation.dt, state=state,
                     neighbours=NeighbourGraph.from_states(state, sc.field_params.sensing_range),
                     obstacles=(), destinations=dest, destination_radius=np.full(n, 15.0),
                     arrived=np.zeros(n, bool), active=np.ones(n, bool), scenario=sc)


def _label(senses):
    return ", ".join(f"{'ABC'[k]} {SENSES[int(s)]}" for k, s in enumerate(senses))


def tcas_rows(cases=CASES) -> list[TCASRow]:
    """Run our ``tcas`` controller on every case; steps of one ``sequence`` share a controller."""
    rows, ctrls = [], {}
    for case in cases:
        n = len(case.states)
        key = case.sequence or case.name
        if key not in ctrls:
            sc = scenario(n)
            ctrls[key] = (sc, build_method("tcas", sc)[0])
        sc, ctrl = ctrls[key]
        view = _view(sc, case.states.copy(), case.t)
        _, _, urgency = ctrl.advisories(view)
        g = view.neighbours
        k = np.flatnonzero((g.src == case.edge[0]) & (g.dst == case.edge[1]))
        ours_tau = float(urgency[k[0]]) if len(k) else math.nan
        ctrl.command(view)
        rows.append(TCASRow(case=case.name, expected=_label(case.senses), ours=_label(ctrl.sense),
                            expected_threats="" if case.threats is None else str(tuple(case.threats)),
                            our_threats=str(tuple(int(x) for x in ctrl.threat)) if case.threats else "",
                            tau_mod_hand=case.tau_mod, tau_mod_ours=ours_tau))
    return rows


def format_rows(rows) -> str:
    out = ["| case | expected | ours | tau_mod hand [s] | tau_mod ours [s] | agrees |",
           "| --- | --- | --- | ---: | ---: | --- |"]
    for r in rows:
        out.append(f"| {r.case} | {r.expected} | {r.ours} | {r.tau_mod_hand:.3f} | {r.tau_mod_ours:.3f} "
                   f"| {'yes' if r.agrees else 'NO'} |")
    return "\n".join(out)


if __name__ == "__main__":  # pragma: no cover
    print(format_rows(tcas_rows()))
