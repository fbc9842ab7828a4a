"""``mvp`` against BlueSky (``CSTATEBASED`` + ``MVP``): the super conflict, side by side.

BlueSky side (:func:`bluesky_super_conflict`): BlueSky 1.1.1 headless (:class:`BlueSkySession`,
also used by ``benchmarks/bench_vs_bluesky.py``), N A320 evenly on a 20 NM circle at FL100,
250 kt CAS, each with one waypoint (``ADDWPT``) at its antipode; zone 5 NM / 1000 ft
(``ZONER``, ``ZONEDH``), ``CDMETHOD CSTATEBASED``, ``RESO MVP``, ``RFACH 1.05``, ``DTLOOK 300``,
detection every 1 s (asas_dt), ``DT 0.05``; BlueSky's default bank limit (25 deg) and
performance model. The circle is centred at 52 N 4 E (:data:`BS_CENTRE`) and laid out by
BlueSky's own great-circle ``geo.qdrpos`` (heading: ``geo.qdrdist`` to the antipode): with this
layout BlueSky reproduces the reference run (below: 25.4 deg, 4.999 NM, +3.4..+4.4 %). Positions in metres come from the
orthographic map around the centre on the 6,371 km sphere of BlueSky's ``kwikdist`` (distances
within 40 NM kept to a few parts in 1e5; ``qdrpos`` is WGS84, so the circle's radius reads 20.015
NM there).

Our side (:func:`ours_super_conflict`): our ``mvp`` on our fixed-wing, the encounter *scaled*
rather than our vehicle flown at airliner scale: our point-mass model, its thrust and load-factor
limits are a small UAV's, and what shapes the MVP closed loop is dimensionless. The numbers kept
(BlueSky's value -> ours, cruise V = 16 m/s, the bank limit 30 deg):

* zone radius / turn radius at the bank limit: 9,260 m / (149 m/s)^2 / (g tan 25 deg) = 1.92 ->
  r_pr = 1.92 x V^2 / (g tan 30 deg) = 86.8 m (h_pr = 30 m: all level, it does not matter);
* circle radius / zone radius = 4 -> R = 347 m; time to the centre T_c = R / V = 21.7 s;
* look-ahead / T_c = 300 s / 249.5 s = 1.2 -> 26.0 s (``[methods.mvp] lookahead``);
* speed band -3 / +7 % of cruise (BlueSky's A320 at FL100) -> ``[envelope] v_min, v_max``
  = 15.52, 17.12 m/s;
* detection interval / T_c = 1 s / 249.5 s = 0.004 -> 0.1 s (two 0.05 s steps; ``detection_interval``);
* RFACH 1.05 (``resolution_margin``), horizontal resolution (``resolution = "horizontal"``).

Sensing covers the whole circle (``[field] sensing_range`` 3 R), as BlueSky sees all traffic.

Figures (:func:`crosscheck`, one row per side; time in units of T_c, distance of r_pr):
max heading deviation (track off the initial course to the antipode, while flying towards it);
arrival delay (time of arrival against the straight-line time 2 R / V, in %; arrival is the
first sample within ``ARRIVAL_RADIUS`` x r_pr of the antipode); closest approach / r_pr, LoS
pairs and LoS pair-seconds / T_c, judged by :func:`fieldctl.separation.track_separation` in
continuous time on both tracks; every aircraft arrived; and, per aircraft, the track
difference: the largest distance between its BlueSky and our position at the same t / T_c,
over r_pr (the row of ours carries it).

Found (2026-12-17; ``python -m comparisons.crosscheck.mvp --sizes 8,32``)
-----------------------------------------------------------------------
======== == ============= ============ ======== ===== ============ ======= ====================
side     N  max hdg dev   arrival      closest  LoS   LoS pair-s   all     track diff / r_pr
                          delay        / r_pr   pairs / T_c        arrived (mirrored; max, med)
======== == ============= ============ ======== ===== ============ ======= ====================
BlueSky  8  24.4 deg      +3.2..+3.9 % 0.9997   2     0.0208       yes
ours     8  20.5 deg      +4.3 %       1.0005   0     0            yes     0.29, 0.13
BlueSky  32 164.3 deg     (none)       0.674    32    20.9         no
ours     32 136.7 deg     (none)       0.592    32    33.0         no      3.62, 2.31
======== == ============= ============ ======== ===== ============ ======= ====================

* N = 8, BlueSky against the reference run (25.4 deg, 4.999 NM, 3 pairs for 7.4 pair-s,
  515.8-520.5 s = +3.4..+4.4 % of 499 s, 281.8-307.3 kt): 24.4 deg, 4.9986 NM, ground speeds
  283.6-307.4 kt, arrivals 515.1-518.4 s (0.01 r_pr = 93 m before the antipode) against 498.8 s;
  BlueSky's own LoS count (``lospairs_all``, at its detection instants) is 3, our continuous-time
  judge finds 2 pairs below 5 NM, for 5.2 pair-s. On the exactly symmetric flat layout at the
  equator BlueSky gives 19.9 deg, +2.6 %, 8 grazing pairs instead: the reference is not perfectly
  symmetric (the great-circle layout at 52 N breaks the 8-fold symmetry by the meridians'
  convergence), and BlueSky's figures depend on it.
* N = 8, ours on the same (scaled) encounter already meets the tolerances (docs/design.md): heading
  deviation 3.9 deg below BlueSky's (tolerance 10), arrival delay within 0.4-1.1 points (3),
  every UAV arrives, no LoS (at most twice BlueSky's). The tracks are BlueSky's mirror image:
  exactly antipodal pairs have no miss distance, and the head-on guards choose opposite sides
  (ours: both turn right, ICAO; BlueSky's: both left; see comparisons/methods/mvp.py), so the
  per-aircraft track difference is measured against BlueSky's track reflected across the
  aircraft's course (0.29 r_pr at most; unreflected 2.68 r_pr, ``extra["track_diff_direct"]``).
* N = 32: BlueSky itself diverges (headings up to 164 deg, closest pair 0.67 r_pr, not every
  aircraft at its antipode after 1.6 x the straight-line time: none within 0.01 r_pr), as ours
  does; there is no smooth
  BlueSky behaviour to track there, so the N = 32 rows compare two failures.

Diagnosis: where the divergence of the perturbed super conflict comes from
--------------------------------------------------------------------------
Experiments (N = 8; ``perturbation(8, pos_std, hdg_std)``, the same seeded numbers to both sides;
offsets in zone radii):

* Unperturbed, our loop is smooth and insensitive to the detection interval: 0 / 0.1 / 1.0 s
  (0 / 0.0046 / 0.046 T_c) give 20.6 / 20.5 / 20.4 deg and +4.4 / +4.3 / +4.4 %. Only at 2 s
  (0.09 T_c) does it degrade (53 deg, +16 %). So "the resolution added to the current velocity
  every detection" and the detection rate are not the cause.
* Perturbed by 0.0058 r_pr and 2 deg (the scenario's default jitter, 0.5 m and 2 deg, at this
  zone), seed 0: BlueSky stays smooth (25.9 deg, +3.3..+6.9 %, all arrive, no LoS), ours does not
  (90 deg, not all arrive); but see the seeds below. That is the divergence the issue saw: our
  side flown with the default jitter, BlueSky's without. At 0.0115 r_pr and 1 deg both diverge
  (BlueSky 151.5 deg, ours 91.3 deg; neither has every aircraft arrive).
* Mechanism on our side (perturbed 0.0058 / 2 deg): a mutual hold. UAVs 1 and 7 both resolve at
  t = 0, then fly their held commands nearly parallel (relative speed 4.2 m/s, 0.26 V), still
  converging, so the pair is "before CPA" (resumenav) from t ~ 4 s to the end of the run (> 3 T_c):
  neither is ever released to its goal. BlueSky's aircraft, same perturbation, are all released by
  1.23 T_c (each in resolution for 29-36 % of the run).
* Ruled out by experiment: re-commanding every aircraft at every cycle with a conflict anywhere,
  as BlueSky's ``resolve`` does (one in resolution but in no conflict of its own then holds its
  current velocity instead of its last command): 155-165 deg at 0-0.1 s, worse; the detection
  interval under perturbation (0 / 0.1 / 1.0 s: 94 / 90 / 119 deg); a wide speed band (10-25 m/s,
  -38/+56 %) under the same perturbation: 162-167 deg.
* The autopilot's lag, ruled out: the same controller on the particle vehicle (velocity
  tracked by a double integrator, ``speed_max`` = v_max, ``accel_max`` 3 / 5 / 50 m/s^2, the last
  all but instantaneous) still diverges under the 0.0058 / 2 deg perturbation (83 / 76 / 74 deg,
  not all arrive), while it is smooth unperturbed (22 deg, all arrive; +12 %, as it may slow down).
* Why BlueSky's perturbed run above is smooth and ours is not (2026-12-17, logging BlueSky's
  ``cd.confpairs``, ``cr.active``, ``cr.resopairs`` and ``cr.trk`` at every detection, and our
  controller's pairs and held commands): not a rule of the loop. In BlueSky's run every aircraft
  ends up turning left by 17-23 deg within 0.05 T_c (a roundabout), all its 56 conflicts are gone
  by 0.06 T_c and the pairs are released as they pass their CPAs; in ours 6 UAVs turn right and 2
  left, and the two groups stay in conflict until 0.27 T_c. The side each aircraft takes is set at
  the first detections by the sign of miss distances of 12-220 m against a 9.7 km R'. Our
  formula applied to BlueSky's own state at its first detection gives other signs than BlueSky's
  for 6 of 8 aircraft: BlueSky's t_cpa and distances come from its flat-earth ``qdrdist`` at
  52 N, and the time to CPA differs from the one of the orthographic positions by up to 0.9 s,
  130-270 m of relative travel: the sides are decided by BlueSky's geodesy, below the
  perturbation.
* So the fair comparison under perturbation is statistical, and there BlueSky diverges as ours
  does: over 8 seeds of the same perturbation (0.0058 r_pr, 2 deg; ``ensemble(8)``) every
  aircraft arrives in 2 of 8 BlueSky runs (max heading deviation 25.9-180 deg, median 101.5) and
  in 1 of 8 of ours (22.8-167.1 deg, median 94.7); with the position offsets alone BlueSky
  diverges on both layouts (146.7 deg at the equator, 143.9 deg at 52 N). The super conflict with
  exactly symmetric starts is a knife-edge for MVP, BlueSky's included; the reference run is
  smooth because its layout is exact and BlueSky's geodesy breaks the tie the same way for every
  aircraft.
* The random pairwise encounters (:func:`pairwise`, ``random_pairs(200)``, 2026-12-17), where
  there is no knife-edge: flown with BlueSky's speed freedom (:func:`wide_envelope`) ours agrees
  encounter by encounter, heading deviation within 4.5 deg of BlueSky's in all 200 (median 0.56),
  LoS in 2 encounters on each side (grazing: closest 0.9995 / 0.9996 zone), every aircraft
  arrives, closest approach within 0.03 zone (median), delay 2.2 points longer (median). With the
  scaled band (-3/+7 %): heading within 10 deg in 95 % (max 20.1 deg, all at conflict angles of
  45-72 deg, where the MVP change is mostly along the track), LoS in 5 (closest 0.9997), closest
  0.05 zone nearer and delay 2.4 points shorter (medians). On the first 6 encounters: two
  figures differ systematically, both from the speed band: BlueSky's
  A320 slows by 5-9 % in the resolution (ground speed 0.91-1.08 of cruise), our scaled envelope
  keeps -3/+7 % (the band of the reference run), so our MVP flies less of the along-track change:
  our arrival delay is 2-3 points smaller, and our closest approach 0.01-0.08 r_pr closer to
  R' (1.03-1.09 r_pr against BlueSky's 1.06-1.14). With BlueSky's band (-22/+10 %) ours comes
  within 0.05 r_pr of BlueSky's closest approach, but its delay overshoots, as our vehicle
  slows faster than BlueSky's performance model lets an A320.

comparisons/methods/mvp.py is unchanged: no difference of rule was found, and the divergence of
the perturbed super conflict is BlueSky's too.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import shutil
import sys
import tempfile
from dataclasses import dataclass, field

import numpy as np

from fieldctl.separation import track_separation

EARTH_RADIUS = 6371000.0
"""Earth radius [m] of the flat-earth conversion (BlueSky's ``kwikdist`` uses the same)."""
NM = 1852.0
FT = 0.3048
KTS = NM / 3600.0
G0 = 9.80665

# BlueSky's reference encounter (the super conflict of the module docstring)
BS_TYPE = "A320"
BS_CIRCLE_NM = 20.0
BS_ALT_FT = 10000.0
BS_CAS_KTS = 250.0
BS_ZONE_NM = 5.0
BS_ZONE_FT = 1000.0
BS_DTLOOK = 300.0
BS_RFACH = 1.05
BS_ASAS_DT = 1.0
BS_SIMDT = 0.05
BS_CENTRE = (52.0, 4.0)
"""Centre of the circle (lat, lon) [deg]: with it BlueSky's figures reproduce the reference run."""
BS_BANK_DEG = 25.0
"""BlueSky's default bank limit (``autopilot.bankdef``), used only for the scaling."""
BS_SPEED_BAND = (-0.03, 0.07)
"""A320 at FL100: the speed band around 250 kt CAS, as a fraction of cruise (the ground speeds of the reference run)."""

# our scaled encounter
OUR_SPEED = 16.0
OUR_BANK_DEG = 30.0
OUR_DT = 0.05
OUR_ALT = 100.0
OUR_ZONE_H = 30.0
ARRIVAL_RADIUS = 0.01
"""Arrival: within this many zone radii of the antipode (BlueSky: 93 m, ours: 0.87 m)."""
DURATION = 1.6
"""Run length in units of the straight-line flight time 2 R / V."""


# --------------------------------------------------------------------------------------------
class BlueSkySession:
    """BlueSky headless in this process: one ``bs.init``, then ``RESET`` and a fresh set-up per run.

    In 1.1.1 the first run after ``bs.init`` comes out different from all later (mutually
    identical) runs with the same settings (some state set by the first run is not restored by
    ``RESET``), so :meth:`warm_up` flies an untimed two-aircraft run first; every setting is
    read back after it is stacked (:meth:`check`) and one that did not take raises.
    """

    def __init__(self, workdir: str):
        import bluesky as bs

        self.bs = bs
        self.log = io.StringIO()
        with contextlib.redirect_stdout(self.log):
            bs.init(mode="sim", detached=True, workdir=workdir)
            from bluesky.tools import geo  # announces its implementation on stdout
        from bluesky.core import simtime
        from bluesky.tools import aero
        from bluesky.traffic.asas import ConflictDetection, ConflictResolution

        self.geo, self.simtime, self.aero = geo, simtime, aero
        self.cd_cls, self.cr_cls = ConflictDetection, ConflictResolution

    def fail(self, what: str):
        tail = "\n".join(self.log.getvalue().splitlines()[-15:])
        raise RuntimeError(f"BlueSky setting did not take: {what}\n--- BlueSky output (last lines) ---\n{tail}")

    def setup(self, aircraft, settings, asas_dt: float, dt: float, bank_deg=None) -> None:
        """RESET, stack ``settings``, create ``aircraft`` and their waypoints, set the detection timer.

        ``aircraft``: dicts with ``type, lat, lon, hdg`` (deg, clockwise from north), ``alt_ft``,
        ``cas_kts`` and ``wpt`` (lat, lon) or None. ``DT ASAS <dt>`` does not reach the timer in
        1.1.1 (the stack upper-cases the name and the timer is called ``asas``), so it is set
        through ``bluesky.core.simtime.setdt``.
        """
        bs = self.bs
        stack = bs.stack.stack
        with contextlib.redirect_stdout(self.log):
            stack("RESET")
            bs.sim.step()
            for cmd in ("CDMETHOD CSTATEBASED", "RESO MVP", *settings, f"DT {dt!r}"):
                stack(cmd)
            for i, a in enumerate(aircraft):
                stack(f"CRE U{i} {a['type']} {a['lat']:.10f} {a['lon']:.10f} {a['hdg']:.8f} "
                      f"{a['alt_ft']!r} {a['cas_kts']!r}")
            for i, a in enumerate(aircraft):
                if a.get("wpt") is not None:
                    stack(f"ADDWPT U{i} {a['wpt'][0]:.10f} {a['wpt'][1]:.10f}")
                if bank_deg is not None:
                    stack(f"BANK U{i} {bank_deg!r}")
            # with no traffic before it, this step only processes the stack (the clock stays at 0)
            bs.sim.step()
            self.simtime.setdt(asas_dt, "asas")
        traf = bs.traf
        checks = [
            (traf.ntraf == len(aircraft), f"{traf.ntraf} aircraft created, wanted {len(aircraft)}"),
            (bs.sim.simt == 0.0, f"the clock moved during setup (simt {bs.sim.simt})"),
            (self.cd_cls.selected().__name__ == "CStateBased",
             f"CDMETHOD: selected {self.cd_cls.selected().__name__}"),
            (self.cr_cls.selected().__name__ == "MVP", f"RESO: selected {self.cr_cls.selected().__name__}"),
            (abs(bs.sim.simdt - dt) < 1e-12, f"DT: simdt {bs.sim.simdt}"),
            (abs(float(traf.asastimer.dt_act) - asas_interval(asas_dt, dt)) < 1e-9,
             f"asas timer dt {traf.asastimer.dt_act}, wanted {asas_interval(asas_dt, dt)}"),
        ]
        if traf.ntraf and any(a.get("wpt") is not None for a in aircraft):
            checks.append((bool(np.all(traf.swlnav)), "ADDWPT: LNAV not engaged on every aircraft"))
        if traf.ntraf and bank_deg is not None:
            checks.append((np.allclose(traf.ap.bankdef, math.radians(bank_deg)), f"BANK: {traf.ap.bankdef[:3]}"))
        for ok, what in checks:
            if not ok:
                self.fail(what)

    def step(self) -> None:
        with contextlib.redirect_stdout(self.log):
            self.bs.sim.step()

    def fly(self, steps: int, centre) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step the simulation ``steps`` times: times (K,), positions (K, N, 3) (:meth:`xyz`), tracks
        (K, N) [rad, ccw from east] and ground speeds (K, N) [m/s], the set-up state first."""
        traf = self.bs.traf
        n = traf.ntraf
        xyz, trk, gs = np.empty((steps + 1, n, 3)), np.empty((steps + 1, n)), np.empty((steps + 1, n))
        for k in range(steps + 1):
            if k:
                self.step()
            xyz[k] = self.xyz(centre)
            trk[k] = np.radians(90.0 - traf.trk)
            gs[k] = traf.gs
        return BS_SIMDT * np.arange(steps + 1), xyz, trk, gs

    def xyz(self, centre=(0.0, 0.0)) -> np.ndarray:
        """(N, 3) positions [m]: the orthographic map around ``centre`` (lat, lon) [deg] (x east, y north),
        and altitude. Distances within 40 NM of the centre are kept to a few parts in 1e5."""
        traf = self.bs.traf
        lat, dlon = np.radians(traf.lat), np.radians(traf.lon - centre[1])
        lat0 = math.radians(centre[0])
        x = EARTH_RADIUS * np.cos(lat) * np.sin(dlon)
        y = EARTH_RADIUS * (math.cos(lat0) * np.sin(lat) - math.sin(lat0) * np.cos(lat) * np.cos(dlon))
        return np.column_stack((x, y, traf.alt))


def asas_interval(asas_dt: float, dt: float) -> float:
    """BlueSky's actual detection interval: a whole number (at least 1) of steps, rounded down."""
    from decimal import Decimal

    return float(max(1, int(Decimal(repr(asas_dt)) // Decimal(repr(dt)))) * Decimal(repr(dt)))


_SESSION = None
_WORKDIR = None


def bluesky_session(warm_up: bool = True) -> BlueSkySession:
    """The process's BlueSky (``bs.init`` can run once per process), warmed up."""
    global _SESSION, _WORKDIR
    if _SESSION is None:
        _WORKDIR = tempfile.mkdtemp(prefix="crosscheck-bluesky-")
        s = BlueSkySession(_WORKDIR)
        warm = [dict(type=BS_TYPE, lat=0.0, lon=0.1, hdg=270.0, alt_ft=BS_ALT_FT, cas_kts=BS_CAS_KTS, wpt=None),
                dict(type=BS_TYPE, lat=0.0, lon=-0.1, hdg=90.0, alt_ft=BS_ALT_FT, cas_kts=BS_CAS_KTS, wpt=None)]
        if warm_up:
            s.setup(warm, (), 1.0, 0.05)
            for _ in range(5):
                s.step()
        _SESSION = s
        import atexit

        atexit.register(shutil.rmtree, _WORKDIR, True)
    return _SESSION


# --------------------------------------------------------------------------------------------
@dataclass
class Tracks:
    """One side's flight: times (K,), positions (K, N, 3), tracks (K, N) [rad, ccw from east]."""

    side: str
    t: np.ndarray
    xyz: np.ndarray
    course: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    radius: float
    speed: float
    zone_r: float
    zone_h: float
    course0: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @property
    def t_centre(self) -> float:
        return self.radius / self.speed


def circle(n: int, radius: float):
    ang = 2.0 * math.pi * np.arange(n) / n
    start = radius * np.column_stack((np.cos(ang), np.sin(ang)))
    return start, -start


def perturbation(n: int, pos_std: float, hdg_std_deg: float, seed: int = 0):
    """A seeded perturbation of the start: offsets (N, 2) in zone radii, heading offsets (N,) [deg]."""
    rng = np.random.default_rng([seed, n])
    return rng.normal(0.0, pos_std, (n, 2)), rng.normal(0.0, hdg_std_deg, n)


def bluesky_super_conflict(n: int = 8, duration: float = DURATION, centre=BS_CENTRE, perturb=None) -> Tracks:
    """BlueSky's super conflict with N A320 (the module docstring); its tracks.

    The aircraft are placed by BlueSky's own great-circle functions (``geo.qdrpos`` from
    ``centre``, the heading ``geo.qdrdist`` to the antipode). ``perturb``: :func:`perturbation`
    (offsets in zone radii east/north, heading offsets in degrees; the same numbers as given to
    :func:`ours_super_conflict`).
    """
    s = bluesky_session()
    geo = s.geo
    radius = BS_CIRCLE_NM * NM
    start, goal = circle(n, radius)
    dpos, dhdg = perturb if perturb is not None else (np.zeros((n, 2)), np.zeros(n))
    aircraft = []
    for i in range(n):
        brg = (90.0 - 360.0 * i / n) % 360.0
        la, lo = (float(v) for v in geo.qdrpos(centre[0], centre[1], brg, BS_CIRCLE_NM))
        ga, go = (float(v) for v in geo.qdrpos(centre[0], centre[1], (brg + 180.0) % 360.0, BS_CIRCLE_NM))
        off = float(np.hypot(*dpos[i])) * BS_ZONE_NM
        if off > 0.0:
            la, lo = (float(v) for v in geo.qdrpos(la, lo, math.degrees(math.atan2(dpos[i, 0], dpos[i, 1])), off))
        hdg = float(geo.qdrdist(la, lo, ga, go)[0])
        aircraft.append(dict(type=BS_TYPE, lat=la, lon=lo, hdg=(hdg - float(dhdg[i])) % 360.0, alt_ft=BS_ALT_FT,
                             cas_kts=BS_CAS_KTS, wpt=(ga, go)))
    settings = (f"ZONER {BS_ZONE_NM!r}", f"ZONEDH {BS_ZONE_FT!r}", f"DTLOOK {BS_DTLOOK!r}", f"RFACH {BS_RFACH!r}")
    s.setup(aircraft, settings, BS_ASAS_DT, BS_SIMDT)
    traf = s.bs.traf
    for ok, what in ((np.allclose(traf.cd.rpz, BS_ZONE_NM * NM), f"ZONER: {traf.cd.rpz[:3]}"),
                     (np.allclose(traf.cd.hpz, BS_ZONE_FT * FT), f"ZONEDH: {traf.cd.hpz[:3]}"),
                     (np.allclose(traf.cd.dtlookahead, BS_DTLOOK), f"DTLOOK: {traf.cd.dtlookahead[:3]}"),
                     (abs(traf.cr.resofach - BS_RFACH) < 1e-12, f"RFACH: {traf.cr.resofach}")):
        if not ok:
            s.fail(what)
    speed = float(np.mean(traf.tas))
    steps = int(math.ceil(duration * 2.0 * radius / speed / BS_SIMDT))
    t, xyz, trk, gs = s.fly(steps, centre)
    tr = Tracks("BlueSky", t, xyz, trk, start, goal, radius, speed, BS_ZONE_NM * NM, BS_ZONE_FT * FT,
                course0=trk[0] - np.radians(dhdg))
    tr.extra["gs_kts"] = (float(gs.min() / KTS), float(gs.max() / KTS))
    tr.extra["own_los"] = len(traf.cd.lospairs_all)
    return tr


# --------------------------------------------------------------------------------------------
def scaled_numbers() -> dict:
    """Our encounter's numbers, from BlueSky's dimensionless ones (module docstring)."""
    from bluesky.tools import aero

    v_bs = float(aero.vcas2tas(BS_CAS_KTS * KTS, BS_ALT_FT * FT))
    zone_bs = BS_ZONE_NM * NM
    turn_bs = v_bs**2 / (G0 * math.tan(math.radians(BS_BANK_DEG)))
    turn = OUR_SPEED**2 / (G0 * math.tan(math.radians(OUR_BANK_DEG)))
    r_pr = zone_bs / turn_bs * turn
    radius = BS_CIRCLE_NM / BS_ZONE_NM * r_pr
    t_c_bs = BS_CIRCLE_NM * NM / v_bs
    t_c = radius / OUR_SPEED
    return dict(v_bs=v_bs, zone_over_turn=zone_bs / turn_bs, r_pr=r_pr, radius=radius, t_c=t_c,
                lookahead=BS_DTLOOK / t_c_bs * t_c,
                detection_interval=max(OUR_DT, round(BS_ASAS_DT / t_c_bs * t_c / OUR_DT) * OUR_DT),
                v_min=OUR_SPEED * (1.0 + BS_SPEED_BAND[0]), v_max=OUR_SPEED * (1.0 + BS_SPEED_BAND[1]))


def our_scenario(n: int = 8, duration: float = DURATION, options: dict | None = None, envelope: dict | None = None,
                 perturb=None):
    """The scaled super conflict as a scenario (``scenario_from_dict``); ``options`` override ``[methods.mvp]``."""
    sn = scaled_numbers()
    start, goal = circle(n, sn["radius"])
    dpos, dhdg = perturb if perturb is not None else (np.zeros((n, 2)), np.zeros(n))
    start = start + dpos * sn["r_pr"]
    sc = _scenario(start, goal, dhdg, duration * 2.0 * sn["radius"] / OUR_SPEED, f"bluesky-super-conflict-{n}", sn,
                   options, envelope)
    return sc, sn


def _scenario(start, goal, dhdg, t_max: float, name: str, sn: dict, options: dict | None = None,
              envelope: dict | None = None):
    """Our scaled encounter: level UAVs at ``start`` (N, 2) [m] bound for ``goal``, headings off the
    course by ``dhdg`` [deg], BlueSky's settings scaled (:func:`scaled_numbers`), no jitter."""
    from fieldctl.scenario import scenario_from_dict

    uavs = [dict(position=[float(p[0]), float(p[1]), OUR_ALT], speed=OUR_SPEED,
                 heading_deg=math.degrees(math.atan2(g[1] - p[1], g[0] - p[0])) + float(dh),
                 destination=[float(g[0]), float(g[1]), OUR_ALT]) for p, g, dh in zip(start, goal, dhdg)]
    mvp = dict(lookahead=sn["lookahead"], detection_interval=sn["detection_interval"],
               resolution_margin=BS_RFACH, resolution="horizontal")
    mvp.update(options or {})
    env = dict(v_min=sn["v_min"], v_max=sn["v_max"], bank_max_deg=OUR_BANK_DEG)
    env.update(envelope or {})
    doc = dict(name=name, uavs=uavs, cruise_speed=OUR_SPEED,
               destination_radius=ARRIVAL_RADIUS * sn["r_pr"], envelope=env,
               separation=dict(protection_radius=sn["r_pr"], protection_height=OUR_ZONE_H),
               field=dict(sensing_range=3.0 * sn["radius"]),
               simulation=dict(dt=OUR_DT, t_max=t_max),
               jitter=dict(position_std=0.0, heading_std_deg=0.0), methods={"mvp": mvp})
    return scenario_from_dict(doc, doc["name"])


def ours_super_conflict(n: int = 8, duration: float = DURATION, options: dict | None = None,
                        envelope: dict | None = None, perturb=None) -> Tracks:
    """Our ``mvp`` on our vehicle, the scaled super conflict; its tracks."""
    from comparisons.methods import build_method
    from fieldctl.simulator import simulate
    from fieldctl.vehicle import CHI

    sc, sn = our_scenario(n, duration, options, envelope, perturb)
    controller, filt = build_method("mvp", sc, 0)
    log = simulate(sc, controller, filt, seed=0, method="mvp")
    start, goal = circle(n, sn["radius"])
    tr = Tracks("ours", log.t, log.states[:, :, :3], log.states[:, :, CHI], start, goal, sn["radius"], OUR_SPEED,
                sn["r_pr"], OUR_ZONE_H)
    gs = np.hypot(*np.diff(log.states[:, :, :2], axis=0).transpose(2, 0, 1)) / np.diff(log.t)[:, None]
    tr.extra["gs"] = (float(gs.min()), float(gs.max()))
    tr.extra["arrival_time"] = log.arrival_time
    tr.extra["error"] = log.error
    tr.extra["stats"] = dict(controller.stats)
    return tr


# --------------------------------------------------------------------------------------------
@dataclass
class Row:
    side: str
    n: int
    heading_dev_max_deg: float
    arrival_delay_pct: tuple
    closest_over_r: float
    los_pairs: int
    los_pair_time_over_tc: float
    all_arrived: bool
    track_diff_over_r: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def arrival_times(tr: Tracks) -> np.ndarray:
    """First time each aircraft is within ``ARRIVAL_RADIUS`` zone radii of its antipode (inf: never)."""
    d = np.hypot(*(tr.xyz[:, :, :2] - tr.goal[None]).transpose(2, 0, 1))
    hit = d <= ARRIVAL_RADIUS * tr.zone_r
    first = np.where(hit.any(axis=0), hit.argmax(axis=0), -1)
    out = np.full(tr.xyz.shape[1], np.inf)
    out[first >= 0] = tr.t[first[first >= 0]]
    return out


def figures(tr: Tracks) -> Row:
    n = tr.xyz.shape[1]
    arr = arrival_times(tr)
    straight = 2.0 * tr.radius / tr.speed
    course0 = tr.course0 if tr.course0 is not None else np.arctan2(*(tr.goal - tr.start)[:, ::-1].T)
    before = tr.t[:, None] < np.where(np.isfinite(arr), arr, np.inf)[None, :]
    dev = np.abs((tr.course - course0[None, :] + math.pi) % (2.0 * math.pi) - math.pi)
    # judge only while flying: ours stop logging a UAV's motion once it arrives
    sep = track_separation(tr.t, tr.xyz, tr.zone_r, tr.zone_h, flying=before if tr.side == "ours" else None)
    delay = (arr - straight) / straight * 100.0
    return Row(tr.side, n, float(np.degrees(np.max(np.where(before, dev, 0.0)))),
               (float(np.min(delay)), float(np.max(delay))),
               float(sep.min_separation_m / tr.zone_r), sep.los_pairs,
               float(np.sum(sep.los_pair_time_s) / tr.t_centre), bool(np.all(np.isfinite(arr))),
               extra=dict(tr.extra))


def track_difference(a: Tracks, b: Tracks, mirror: bool = False) -> np.ndarray:
    """Per aircraft, max distance between the two tracks at the same t / T_c, over each side's r_pr.

    Compared up to the earlier of the aircraft's two arrivals (after it BlueSky's flies straight on
    past its last waypoint, ours loiters), or to the end of the shorter run. With ``mirror``, ``a``'s
    track is first reflected across the aircraft's nominal course (the line from its start through
    the centre): the head-on guards turn the two sides opposite ways (module docstring).
    """
    if mirror:
        u = (a.goal - a.start) / np.hypot(*(a.goal - a.start).T)[:, None]
        p = a.xyz[:, :, :2]
        along = np.einsum("kni,ni->kn", p, u)
        xyz = a.xyz.copy()
        xyz[:, :, :2] = 2.0 * along[:, :, None] * u[None] - p
        a = Tracks(a.side, a.t, xyz, a.course, a.start, a.goal, a.radius, a.speed, a.zone_r, a.zone_h)
    sa = a.t / a.t_centre
    sb = b.t / b.t_centre
    arr = np.minimum(arrival_times(a) / a.t_centre, arrival_times(b) / b.t_centre)
    n = a.xyz.shape[1]
    out = np.empty(n)
    for i in range(n):
        grid = np.linspace(0.0, min(sa[-1], sb[-1], arr[i]), 2001)
        pa = np.column_stack([np.interp(grid, sa, a.xyz[:, i, c]) for c in range(2)]) / a.zone_r
        pb = np.column_stack([np.interp(grid, sb, b.xyz[:, i, c]) for c in range(2)]) / b.zone_r
        out[i] = float(np.max(np.hypot(*(pa - pb).T)))
    return out


def crosscheck(n: int = 8, options: dict | None = None, envelope: dict | None = None, perturb=None) -> list[Row]:
    """One row per side (BlueSky, ours) of the super conflict with ``n`` aircraft."""
    bsk = bluesky_super_conflict(n, perturb=perturb)
    ours = ours_super_conflict(n, options=options, envelope=envelope, perturb=perturb)
    rows = [figures(bsk), figures(ours)]
    rows[1].track_diff_over_r = track_difference(bsk, ours, mirror=True)
    rows[1].extra["track_diff_direct"] = track_difference(bsk, ours)
    return rows


# --------------------------------------------------------------------------------------------
# random pairwise encounters
@dataclass(frozen=True)
class PairGeometry:
    """A two-aircraft encounter in dimensionless numbers, flown by both sides at their own scale.

    Attributes
    ----------
    angle_deg : float
        Conflict angle: the intruder's course minus the ownship's [deg], in [45, 180].
    miss_over_r : float
        Predicted horizontal miss distance at the CPA over the zone radius, signed (+: the
        intruder passes on the ownship's left), in (-0.9, 0.9): a conflict.
    t_cpa_over_tc : float
        Time to the CPA over the time scale T_c (the super conflict's R / V).
    rotation_deg : float
        Course of the ownship [deg, ccw from east]: the whole encounter is turned by it.
    """

    angle_deg: float
    miss_over_r: float
    t_cpa_over_tc: float
    rotation_deg: float

    def layout(self, zone_r: float, speed: float, t_c: float):
        """Starts, destinations (2, 2) [m] and the time of the destinations [s] at this scale.

        Both aircraft fly at ``speed``; the ownship passes the origin at the CPA time, the
        intruder passes the miss point then. Each destination is the aircraft's straight-line
        position :data:`PAIR_AFTER_CPA` x T_c after the CPA.
        """
        rot = math.radians(self.rotation_deg)
        ang = rot + math.radians(self.angle_deg)
        v = speed * np.array([[math.cos(rot), math.sin(rot)], [math.cos(ang), math.sin(ang)]])
        rel = v[1] - v[0]
        normal = np.array([-rel[1], rel[0]]) / np.hypot(*rel)
        at_cpa = np.array([[0.0, 0.0], self.miss_over_r * zone_r * normal])
        t0 = self.t_cpa_over_tc * t_c
        return at_cpa - v * t0, at_cpa + v * PAIR_AFTER_CPA * t_c, t0 + PAIR_AFTER_CPA * t_c


PAIR_AFTER_CPA = 0.6
"""A pairwise encounter's destinations lie this many T_c past the CPA."""
PAIR_RUN = 1.25
"""A pairwise encounter is flown this many times its straight-line time to the destination."""


def random_pairs(count: int, seed: int = 0) -> list[PairGeometry]:
    """``count`` seeded random conflicts: angle U[45, 180] deg, miss U(-0.9, 0.9) zone radii, and
    a time to the CPA U[lo, 0.8] T_c with ``lo`` such that the pair starts at least 1.5 zone radii
    apart (and no earlier than 0.25 T_c); both aircraft see the conflict at once (look-ahead 1.2
    T_c)."""
    rng = np.random.default_rng([seed, 12])
    out = []
    for _ in range(count):
        angle = float(rng.uniform(45.0, 180.0))
        # zone / (V T_c) = 1/4 on both sides: the start distance is 2 V sin(angle/2) t_cpa
        lo = max(1.5 * 0.25 / (2.0 * math.sin(math.radians(angle) / 2.0)), 0.25)
        out.append(PairGeometry(angle, float(rng.uniform(-0.9, 0.9)), float(rng.uniform(lo, 0.8)),
                                float(rng.uniform(0.0, 360.0))))
    return out


def bluesky_pair(geom: PairGeometry, centre=BS_CENTRE) -> Tracks:
    """BlueSky's flight of one pairwise encounter (the super conflict's settings, two A320)."""
    from bluesky.tools import aero

    s = bluesky_session()
    geo = s.geo
    speed = float(aero.vcas2tas(BS_CAS_KTS * KTS, BS_ALT_FT * FT))
    t_c = BS_CIRCLE_NM * NM / speed
    start, goal, t_goal = geom.layout(BS_ZONE_NM * NM, speed, t_c)

    def latlon(p):
        return tuple(float(v) for v in geo.qdrpos(centre[0], centre[1], math.degrees(math.atan2(p[0], p[1])),
                                                 float(np.hypot(*p)) / NM))

    aircraft = []
    for a, b in zip(start, goal):
        la, lo = latlon(a)
        ga, go = latlon(b)
        aircraft.append(dict(type=BS_TYPE, lat=la, lon=lo, hdg=float(geo.qdrdist(la, lo, ga, go)[0]) % 360.0,
                             alt_ft=BS_ALT_FT, cas_kts=BS_CAS_KTS, wpt=(ga, go)))
    settings = (f"ZONER {BS_ZONE_NM!r}", f"ZONEDH {BS_ZONE_FT!r}", f"DTLOOK {BS_DTLOOK!r}", f"RFACH {BS_RFACH!r}")
    s.setup(aircraft, settings, BS_ASAS_DT, BS_SIMDT)
    steps = int(math.ceil(PAIR_RUN * t_goal / BS_SIMDT))
    t, xyz, trk, gs = s.fly(steps, centre)
    return Tracks("BlueSky", t, xyz, trk, start, goal, BS_CIRCLE_NM * NM, speed, BS_ZONE_NM * NM,
                  BS_ZONE_FT * FT, extra=dict(t_goal=t_goal, speed_range=(float(gs.min() / speed),
                                                                          float(gs.max() / speed))))


def ours_pair(geom: PairGeometry, envelope: dict | None = None) -> Tracks:
    """Our ``mvp`` on our vehicle, the same encounter at the scaled numbers (:func:`scaled_numbers`;
    ``envelope`` overrides its ``[envelope]`` table)."""
    from comparisons.methods import build_method
    from fieldctl.simulator import simulate
    from fieldctl.vehicle import CHI

    sn = scaled_numbers()
    start, goal, t_goal = geom.layout(sn["r_pr"], OUR_SPEED, sn["t_c"])
    sc = _scenario(start, goal, np.zeros(2), PAIR_RUN * t_goal, f"bluesky-pair-{geom.angle_deg:.0f}", sn,
                   envelope=envelope)
    controller, filt = build_method("mvp", sc, 0)
    log = simulate(sc, controller, filt, seed=0, method="mvp")
    return Tracks("ours", log.t, log.states[:, :, :3], log.states[:, :, CHI], start, goal, sn["radius"], OUR_SPEED,
                  sn["r_pr"], OUR_ZONE_H, extra=dict(t_goal=t_goal, error=log.error))


@dataclass
class PairRow:
    """One side's figures of one pairwise encounter (each aircraft's worst, distances over r_pr)."""

    side: str
    closest_over_r: float
    heading_dev_max_deg: float
    arrival_delay_pct: float
    los: bool
    arrived: bool


def pair_figures(tr: Tracks) -> PairRow:
    """Closest approach (continuous time), the larger heading deviation off the nominal course
    before arrival, the later arrival against the straight-line time, and whether both arrived."""
    arr = arrival_times(tr)
    before = tr.t[:, None] < arr[None, :]
    course0 = np.arctan2(*(tr.goal - tr.start)[:, ::-1].T)
    dev = np.abs((tr.course - course0[None, :] + math.pi) % (2.0 * math.pi) - math.pi)
    sep = track_separation(tr.t, tr.xyz, tr.zone_r, tr.zone_h, flying=before if tr.side == "ours" else None)
    straight = tr.extra["t_goal"]
    heading = float(np.degrees(np.max(np.where(before, dev, 0.0))))
    return PairRow(tr.side, float(sep.min_separation_m / tr.zone_r), heading,
                   float((np.max(arr) - straight) / straight * 100.0), sep.los_pairs > 0,
                   bool(np.all(np.isfinite(arr))))


PAIR_TOLERANCE = {"closest_over_r": 0.05, "heading_dev_max_deg": 10.0, "arrival_delay_pct": 3.0}
"""Per encounter, |ours - BlueSky's| that counts as agreeing (the super conflict's tolerances;
the closest approach within 5 % of the zone radius)."""


BS_FLOWN_BAND = (-0.22, 0.10)
"""The speed freedom of BlueSky's A320 in these encounters, as a fraction of cruise: the ground
speeds it flew in the perturbed super conflicts (226-317 kt around 289 kt), whose top is its
performance model's ``vmax`` (1.097 of cruise at FL100). Ours flown with it (:func:`wide_envelope`)
isolates the speed band from the rest of the loop."""


def wide_envelope() -> dict:
    """Our ``[envelope]`` speed band set to :data:`BS_FLOWN_BAND` around our cruise speed."""
    return dict(v_min=OUR_SPEED * (1.0 + BS_FLOWN_BAND[0]), v_max=OUR_SPEED * (1.0 + BS_FLOWN_BAND[1]))


def pairwise(count: int = 200, seed: int = 0, progress=None,
             bands: tuple[str, ...] = ("scaled", "bluesky")) -> list[tuple[PairGeometry, PairRow, dict]]:
    """The random pairwise encounters (:func:`random_pairs`) flown by BlueSky and by ours.

    Returns, per encounter, its geometry, BlueSky's row and ours per speed band: ``"scaled"``
    (the super conflict's -3/+7 %, :func:`scaled_numbers`) and ``"bluesky"`` (BlueSky's speed
    freedom, :func:`wide_envelope`)."""
    envelopes = {"scaled": None, "bluesky": wide_envelope()}
    out = []
    for i, g in enumerate(random_pairs(count, seed)):
        out.append((g, pair_figures(bluesky_pair(g)), {b: pair_figures(ours_pair(g, envelopes[b])) for b in bands}))
        if progress is not None:
            progress(i + 1, count)
    return out


def pairwise_summary(results, band: str = "scaled") -> dict:
    """Agreement figures of :func:`pairwise` for ours at ``band``: per figure the median and max
    |ours - BlueSky's| and the share within :data:`PAIR_TOLERANCE`; LoS and arrival counts of
    each side."""
    pairs = [(g, b, o[band]) for g, b, o in results]
    out: dict = {"count": len(pairs), "band": band}
    for key, tol in PAIR_TOLERANCE.items():
        d = np.array([abs(getattr(o, key) - getattr(b, key)) for _, b, o in pairs])
        out[key] = dict(median=float(np.median(d)), max=float(np.max(d)), within=float(np.mean(d <= tol)), tol=tol)
    for side, k in (("BlueSky", 1), ("ours", 2)):
        rows = [r[k] for r in pairs]
        out[side] = dict(los=sum(r.los for r in rows), arrived=sum(r.arrived for r in rows),
                         closest_min=float(min(r.closest_over_r for r in rows)),
                         heading_dev_median=float(np.median([r.heading_dev_max_deg for r in rows])),
                         delay_median=float(np.median([r.arrival_delay_pct for r in rows])))
    return out


def ensemble(seeds: int = 8, n: int = 8, pos_std: float = 0.0058, hdg_std_deg: float = 2.0) -> dict:
    """The super conflict under ``seeds`` seeded start perturbations (:func:`perturbation`, the same
    numbers to both sides): per side the runs where every aircraft arrives and the median of the
    max heading deviations."""
    rows = {"BlueSky": [], "ours": []}
    for seed in range(seeds):
        pert = perturbation(n, pos_std, hdg_std_deg, seed=seed)
        rows["BlueSky"].append(figures(bluesky_super_conflict(n, perturb=pert)))
        rows["ours"].append(figures(ours_super_conflict(n, perturb=pert)))
    return {side: dict(runs=seeds, all_arrived=sum(r.all_arrived for r in rs),
                       heading_dev_median=float(np.median([r.heading_dev_max_deg for r in rs])),
                       los_runs=sum(r.los_pairs > 0 for r in rs))
            for side, rs in rows.items()}


def table(rows) -> str:
    lines = ["| side | N | max heading dev [deg] | arrival delay [%] | closest / r_pr | LoS pairs "
             "| LoS pair-s / T_c | all arrived | track diff / r_pr (max, median) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        td = "" if r.track_diff_over_r is None else \
            f"{np.max(r.track_diff_over_r):.2f}, {np.median(r.track_diff_over_r):.2f}"
        lines.append(f"| {r.side} | {r.n} | {r.heading_dev_max_deg:.1f} | {r.arrival_delay_pct[0]:+.1f} .. "
                     f"{r.arrival_delay_pct[1]:+.1f} | {r.closest_over_r:.4f} | {r.los_pairs} "
                     f"| {r.los_pair_time_over_tc:.4f} | {'yes' if r.all_arrived else 'no'} | {td} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="8,32")
    args = ap.parse_args(argv)
    rows = []
    for n in (int(s) for s in args.sizes.split(",")):
        rows += crosscheck(n)
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
