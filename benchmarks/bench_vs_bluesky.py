"""Side by side with the BlueSky air-traffic simulator: a super-conflict, steps per second and LoS.

The encounter (one geometry, both simulators): N aircraft evenly on a circle of radius
``R = max(150 m, N * spacing / (2 pi))`` at one altitude (100 m), each flying at the same speed
towards its antipode, so that all of them converge on the centre at once (a super-conflict).
Initial positions (horizontal std ``--jitter-pos``) and headings (std ``--jitter-heading``) carry
one seeded perturbation, the same numbers given to both. The run lasts ``--duration`` x R / V
(default 1.5: the undisturbed aircraft would be R / 2 past the centre) at the same simulated
step dt (default 0.05 s, BlueSky's default ``simdt``), the same number of steps in both.

Scale. Our vehicle is a small fixed-wing UAV, so the encounter is at UAV scale, and BlueSky is
given the same SI numbers in its units: speed V = 16 m/s (our default cruise speed, 40 % up the
10-25 m/s band) as calibrated airspeed in kts (so that the true airspeed at 100 m is V),
protection zone r_pr = h_pr = 3 m (our defaults) as ``ZONER`` in NM and ``ZONEDH`` in ft,
look-ahead 10 s (``DTLOOK``; our ``mvp`` baseline's default, BlueSky's default of 300 s being
for airliners: docs/references.md, "BlueSky"), horizontal resolution factor 1.05 (``RFACH``).
BlueSky flies the DJI Matrice 600
(``M600``, OpenAP rotorcraft, |V| <= 18 m/s, the only OpenAP type that flies at 16 m/s: its
fixed-wing types are airliners) with a 30 degree bank limit (``BANK``, our envelope's), and a
waypoint at its antipode (``ADDWPT``) so that, as ours, it returns to its goal after resolving.
The vehicles differ (a rotorcraft may slow down to any speed, our fixed-wing not below 10 m/s):
the encounter, not the airframe, is what is shared.

BlueSky side: ``CDMETHOD CSTATEBASED`` (the symmetric compiled detector; the default one sees
each conflict from one aircraft only in 1.1.1: docs/references.md, "BlueSky"), ``RESO MVP``,
``DT dt``. Detection and
resolution run every ``--asas-dt`` s (default 1 s, BlueSky's default ``asas_dt``); the stack
command ``DT ASAS <dt>`` does not reach the timer in 1.1.1 (the stack upper-cases the name and
the timer is called ``asas``), so it is set through ``bluesky.core.simtime.setdt``. Every
setting is read back after it is stacked, and a setting that did not take stops the benchmark.
BlueSky runs headless (``bs.init(mode='sim', detached=True, workdir=<temporary folder>)``), once
per process, with ``RESET`` before each run; an untimed two-aircraft run goes first, because in
1.1.1 the first run after ``bs.init`` comes out different from all later (mutually identical)
runs with the same settings (see :class:`BlueSkyRunner`).

Our side: the simulator with ``--method`` (default ``field+cbf``, the field through the safety
filter; the ``mvp`` baseline when it is not registered), which acts every step; ``--solver``
chooses the safety filter's QP solver (default ``active-set``, or ``osqp`` per UAV).

Measured per size, the two alternating within each repeat (BlueSky, ours, BlueSky, ours, ...),
medians over ``--repeats``:

* steps per second: simulated steps per wall second of the stepping loop only (BlueSky: the
  ``bs.sim.step()`` calls; ours: :class:`fieldctl.simulator.Simulator`'s loop, its own logging
  included). Setup (creating the aircraft, building the filter) and our reading of BlueSky's
  positions after each step are not timed;
* losses of separation: unique pairs ever with horizontal distance < r_pr and vertical distance
  < h_pr at any step, computed here by the same function from both trajectories (BlueSky's
  positions converted from latitude/longitude by the local flat-earth approximation around the
  centre, exact to far below a millimetre at these ranges), and the smallest horizontal
  separation of a pair within h_pr vertically, over r_pr; and, so that a method cannot look safe
  by not getting anywhere, the share of aircraft past the centre at the end (nearer their
  antipode than R). BlueSky's own counts
  (``bs.traf.cd.confpairs_all``, ``lospairs_all``, sampled only at its detection instants) are
  printed beside them.

Usage::

    python benchmarks/bench_vs_bluesky.py [--sizes 8,64,512] [--repeats 3] [--spacing 6]
                                          [--method field+cbf] [--solver active-set|osqp] [--asas-dt 1.0]
                                          [--steps K]
"""

from __future__ import annotations

import argparse
import contextlib
import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from _common import machine_lines  # benchmarks/_common.py, beside this script
from comparisons.crosscheck.mvp import BlueSkySession, asas_interval  # noqa: F401 (asas_interval re-exported)
from comparisons.methods import build_method, method_names
from fieldctl.guidance import cruise_speed
from fieldctl.scenario import Separation, scenario_from_dict
from fieldctl.simulator import simulate
from fieldctl.vehicle import Envelope

ALTITUDE = 100.0
EARTH_RADIUS = 6371000.0
"""Earth radius [m] of the flat-earth conversion (BlueSky's ``resumenav`` uses the same)."""
MIN_RADIUS = 150.0
BLUESKY_TYPE = "M600"


@dataclass(frozen=True)
class Encounter:
    """The shared super-conflict, in SI units (m, s, rad); headings from +x counter-clockwise."""

    count: int
    radius: float
    speed: float
    dt: float
    steps: int
    protection_radius: float
    protection_height: float
    lookahead: float
    bank_deg: float
    positions: np.ndarray
    headings: np.ndarray
    destinations: np.ndarray


def make_encounter(count: int, args) -> Encounter:
    env = Envelope()
    speed = env.v_min + 0.4 * (env.v_max - env.v_min)
    radius = max(MIN_RADIUS, count * args.spacing / (2.0 * math.pi))
    ang = 2.0 * math.pi * np.arange(count) / count
    rim = radius * np.column_stack((np.cos(ang), np.sin(ang)))
    rng = np.random.default_rng([args.seed, count])
    pos = rim + rng.normal(0.0, args.jitter_pos, rim.shape)
    heading = ang + math.pi + np.radians(rng.normal(0.0, args.jitter_heading, count))
    steps = args.steps if args.steps is not None else int(math.ceil(args.duration * radius / speed / args.dt))
    zone = Separation()  # our default protection zone
    return Encounter(count=count, radius=radius, speed=speed, dt=args.dt, steps=steps,
                     protection_radius=zone.protection_radius, protection_height=zone.protection_height,
                     lookahead=args.lookahead, bank_deg=env.bank_max_deg, positions=pos, headings=heading,
                     destinations=-rim)


def los_summary(xyz: np.ndarray, r: float, h: float) -> tuple[int, float]:
    """Unique pairs ever in LoS over a trajectory (K, N, 3), and the smallest separation / r.

    LoS: horizontal distance < r and vertical distance < h (docs/design.md, "The referee"). The
    separation is the
    smallest horizontal distance of a pair closer than h vertically (looked for within r; 1 or
    more means none came inside).
    """
    n = xyz.shape[1]
    seen = np.zeros(0, np.int64)
    d_min = math.inf
    for s in xyz:
        pairs = cKDTree(s[:, :2]).query_pairs(r, output_type="ndarray")
        if not len(pairs):
            continue
        i, j = pairs[:, 0], pairs[:, 1]
        d = np.hypot(s[i, 0] - s[j, 0], s[i, 1] - s[j, 1])
        ok = (d < r) & (np.abs(s[i, 2] - s[j, 2]) < h)
        if ok.any():
            seen = np.union1d(seen, i[ok].astype(np.int64) * n + j[ok])
            d_min = min(d_min, float(d[ok].min()))
    return len(seen), (d_min / r if math.isfinite(d_min) else 1.0)


@dataclass
class RunResult:
    steps: int
    wall_s: float
    los_pairs: int
    min_sep: float
    past_centre: float
    extra: str


def past_centre(enc: Encounter, final_xy: np.ndarray) -> float:
    """Share of aircraft that end nearer their antipode than the circle's radius (past the centre)."""
    return float(np.mean(np.hypot(*(final_xy - enc.destinations).T) < enc.radius))


# --------------------------------------------------------------------------------------------
class BlueSkyRunner:
    """BlueSky headless in this process: one ``bs.init``, then RESET and a fresh encounter per run."""

    def __init__(self, workdir: str):
        # bs.init, the stacking and the generic read-back checks: comparisons.crosscheck.mvp
        self.session = BlueSkySession(workdir)
        self.bs, self.log, self.aero = self.session.bs, self.session.log, self.session.aero
        # Measured here (1.1.1): the first run after bs.init differs from every later run in the
        # same process (same settings, same RESET, e.g. 38 vs 34 LoS pairs at N = 64), while all
        # later runs agree exactly. Some state is set by the first run and not restored by RESET,
        # so an untimed two-aircraft run first puts every measured run on the same footing.
        env = Envelope()
        warm = Encounter(count=2, radius=MIN_RADIUS, speed=env.v_min, dt=0.05, steps=5, protection_radius=3.0,
                         protection_height=3.0, lookahead=10.0, bank_deg=env.bank_max_deg,
                         positions=np.array([[MIN_RADIUS, 0.0], [-MIN_RADIUS, 0.0]]),
                         headings=np.array([math.pi, 0.0]),
                         destinations=np.array([[-MIN_RADIUS, 0.0], [MIN_RADIUS, 0.0]]))
        self.run(warm, 1.0)

    def _fail(self, what: str):
        self.session.fail(what)

    def setup(self, enc: Encounter, asas_dt: float) -> None:
        aero = self.aero
        cas_kts = float(aero.tas2cas(enc.speed, ALTITUDE)) / aero.kts
        aircraft = []
        for (x, y), h, (gx, gy) in zip(enc.positions, enc.headings, enc.destinations):
            # BlueSky's heading is clockwise from north; ours counter-clockwise from east
            aircraft.append(dict(type=BLUESKY_TYPE, lat=math.degrees(y / EARTH_RADIUS),
                                 lon=math.degrees(x / EARTH_RADIUS), hdg=(90.0 - math.degrees(h)) % 360.0,
                                 alt_ft=ALTITUDE / aero.ft, cas_kts=cas_kts,
                                 wpt=(math.degrees(gy / EARTH_RADIUS), math.degrees(gx / EARTH_RADIUS))))
        settings = (f"ZONER {enc.protection_radius / aero.nm!r}", f"ZONEDH {enc.protection_height / aero.ft!r}",
                    f"DTLOOK {enc.lookahead!r}", "RFACH 1.05")
        self.session.setup(aircraft, settings, asas_dt, enc.dt, bank_deg=enc.bank_deg)
        traf = self.bs.traf
        checks = []
        if traf.ntraf:
            checks += [
                (np.allclose(traf.cd.rpz, enc.protection_radius), f"ZONER: rpz {traf.cd.rpz[:3]}"),
                (np.allclose(traf.cd.hpz, enc.protection_height), f"ZONEDH: hpz {traf.cd.hpz[:3]}"),
                (np.allclose(traf.cd.dtlookahead, enc.lookahead), f"DTLOOK: {traf.cd.dtlookahead[:3]}"),
                (abs(traf.cr.resofach - 1.05) < 1e-12, f"RFACH: {traf.cr.resofach}"),
                (np.allclose(traf.tas, enc.speed, atol=0.01), f"speed: TAS {traf.tas[:3]}"),
                (np.allclose(traf.alt, ALTITUDE, atol=0.01), f"altitude: {traf.alt[:3]}"),
            ]
        for ok, what in checks:
            if not ok:
                self._fail(what)

    def run(self, enc: Encounter, asas_dt: float) -> RunResult:
        bs = self.bs
        self.setup(enc, asas_dt)
        traf = bs.traf
        xyz = np.empty((enc.steps + 1, enc.count, 3))

        def record(k):
            xyz[k, :, 0] = np.radians(traf.lon) * EARTH_RADIUS
            xyz[k, :, 1] = np.radians(traf.lat) * EARTH_RADIUS
            xyz[k, :, 2] = traf.alt

        record(0)
        clock = time.perf_counter
        total = 0.0
        with contextlib.redirect_stdout(self.log):
            for k in range(1, enc.steps + 1):
                t0 = clock()
                bs.sim.step()
                total += clock() - t0
                record(k)
        if abs(bs.sim.simt - enc.steps * enc.dt) > 1e-6:
            self._fail(f"after {enc.steps} steps the clock reads {bs.sim.simt} s, expected {enc.steps * enc.dt} s")
        los, sep = los_summary(xyz, enc.protection_radius, enc.protection_height)
        extra = f"BlueSky's own counts: {len(traf.cd.confpairs_all)} conflicts, {len(traf.cd.lospairs_all)} LoS"
        return RunResult(enc.steps, total, los, sep, past_centre(enc, xyz[-1, :, :2]), extra)


# --------------------------------------------------------------------------------------------
def our_scenario(enc: Encounter, solver: str = "active-set"):
    """Our side of the encounter; ``solver`` is the safety filter's QP solver (``[methods.cbf] solver``)."""
    uavs = [dict(position=[float(p[0]), float(p[1]), ALTITUDE], speed=enc.speed,
                 heading_deg=float((math.degrees(h) + 180.0) % 360.0 - 180.0),
                 destination=[float(g[0]), float(g[1]), ALTITUDE])
            for p, h, g in zip(enc.positions, enc.headings, enc.destinations)]
    doc = dict(name=f"super-conflict-{enc.count}", uavs=uavs, destination_radius=25.0,
               separation=dict(protection_radius=enc.protection_radius, protection_height=enc.protection_height),
               # as the built-in circle-N: traffic with a goal each, so the gas preset (repulsion only)
               field=dict(preset="gas", equilibrium_distance=20.0, sensing_range=80.0),
               simulation=dict(dt=enc.dt, t_max=enc.steps * enc.dt),
               jitter=dict(position_std=0.0, heading_std_deg=0.0),
               methods={"mvp": {"lookahead": enc.lookahead}, "cbf": {"solver": solver}})
    return scenario_from_dict(doc, doc["name"])


def run_ours(enc: Encounter, method: str, solver: str = "active-set") -> RunResult:
    sc = our_scenario(enc, solver)
    if abs(cruise_speed(sc) - enc.speed) > 1e-9:
        raise RuntimeError(f"encounter speed {enc.speed} m/s is not our cruise speed {cruise_speed(sc)} m/s")
    controller, filt = build_method(method, sc, 0)
    log = simulate(sc, controller, filt, seed=0, method=method)
    los, sep = los_summary(log.states[:, :, :3], enc.protection_radius, enc.protection_height)
    extra = f"stopped early: {log.error}" if log.error else ""
    if log.steps != enc.steps and not log.error:
        extra = f"ended after {log.steps} of {enc.steps} steps (every UAV arrived)"
    return RunResult(log.steps, log.wall_time_s, los, sep, past_centre(enc, log.states[-1, :, :2]), extra)


# --------------------------------------------------------------------------------------------
def parse_sizes(text: str) -> list[int]:
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise SystemExit(f"--sizes: a comma-separated list of aircraft counts, got {text!r}") from None
    if not sizes or min(sizes) < 2:
        raise SystemExit(f"--sizes: each size must be at least 2, got {text!r}")
    return sizes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="8,64,512", help="aircraft counts, comma-separated (default 8,64,512)")
    ap.add_argument("--repeats", type=int, default=3, help="alternating repeats per size (default 3)")
    ap.add_argument("--spacing", type=float, default=6.0,
                    help="initial spacing along the circle [m] when the radius exceeds 150 m (default 6)")
    ap.add_argument("--duration", type=float, default=1.5, help="run length in units of R / V (default 1.5)")
    ap.add_argument("--steps", type=int, default=None, help="run exactly this many steps (overrides --duration)")
    ap.add_argument("--dt", type=float, default=0.05, help="simulated step [s] of both (default 0.05)")
    ap.add_argument("--asas-dt", type=float, default=1.0,
                    help="BlueSky's detection/resolution interval [s] (default 1.0, its own default)")
    ap.add_argument("--lookahead", type=float, default=10.0, help="conflict look-ahead [s] (default 10)")
    ap.add_argument("--jitter-pos", type=float, default=0.5, help="initial position std [m] (default 0.5)")
    ap.add_argument("--jitter-heading", type=float, default=2.0, help="initial heading std [deg] (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--method", default="field+cbf", help="our method (default field+cbf; fallback mvp)")
    ap.add_argument("--solver", choices=("active-set", "osqp"), default="active-set",
                    help="the QP solver of the cbf / field+cbf safety filter (default active-set)")
    ap.add_argument("--bluesky-workdir", default=None,
                    help="BlueSky's working folder (default: a temporary one, removed afterwards)")
    args = ap.parse_args(argv)
    sizes = parse_sizes(args.sizes)
    if args.repeats < 1:
        raise SystemExit(f"--repeats: must be at least 1, got {args.repeats}")
    if args.steps is not None and args.steps < 1:
        raise SystemExit(f"--steps: must be at least 1, got {args.steps}")
    for key in ("spacing", "duration", "dt", "asas_dt", "lookahead"):
        if not getattr(args, key) > 0.0:
            raise SystemExit(f"--{key.replace('_', '-')}: must be > 0, got {getattr(args, key)}")
    if args.dt > 1.0:
        raise SystemExit(f"--dt: must be at most 1 s (our simulator's limit), got {args.dt}")
    try:
        import bluesky  # noqa: F401
    except ImportError:
        print("bluesky is not installed: pip install -e '.[bench]' (or pip install bluesky-simulator)",
              file=sys.stderr)
        return 2
    method = args.method
    note = ""
    if method not in method_names():
        note = f"method {method!r} is not registered; measured our mvp baseline instead"
        method = "mvp"

    workdir = args.bluesky_workdir or tempfile.mkdtemp(prefix="bench-bluesky-")
    try:
        t0 = time.perf_counter()
        runner = BlueSkyRunner(workdir)
        init_s = time.perf_counter() - t0
        for line in machine_lines(("numpy", "scipy", "pyrvo", "bluesky-simulator", "osqp", "fieldctl")):
            print(line)
        enc0 = make_encounter(sizes[0], args)
        print(f"# encounter: N on a circle of radius max({MIN_RADIUS:g} m, N x {args.spacing:g} m / 2 pi) at "
              f"{ALTITUDE:g} m, all at {enc0.speed:g} m/s towards their antipodes; jitter {args.jitter_pos:g} m, "
              f"{args.jitter_heading:g} deg (seed {args.seed}); zone r_pr = {enc0.protection_radius:g} m, "
              f"h_pr = {enc0.protection_height:g} m; look-ahead {args.lookahead:g} s; dt {args.dt:g} s; "
              + (f"{args.steps} steps" if args.steps is not None else f"{args.duration:g} R/V of flight"))
        print(f"# BlueSky: type {BLUESKY_TYPE}, CDMETHOD CSTATEBASED, RESO MVP, RFACH 1.05, BANK {enc0.bank_deg:g}, "
              f"ADDWPT at the antipode, detection every {args.asas_dt:g} s; init {init_s:.1f} s (not timed)")
        print(f"# ours: method {method} ({args.solver} solver of the safety filter where it has one), acting every step"
              + (f"  NOTE: {note}" if note else ""))
        print(f"# repeats {args.repeats} per size, BlueSky and ours alternating")
        rows = []
        for n in sizes:
            enc = make_encounter(n, args)
            bsk, ours = [], []
            for _ in range(args.repeats):
                bsk.append(runner.run(enc, args.asas_dt))
                ours.append(run_ours(enc, method, args.solver))
            rows.append((enc, bsk, ours))
    finally:
        if args.bluesky_workdir is None:
            shutil.rmtree(workdir, ignore_errors=True)

    print()
    print("| N | radius [m] | steps | BlueSky steps/s | ours steps/s | speed ratio ours/BlueSky | BlueSky LoS pairs "
          "| ours LoS pairs | BlueSky min sep / r_pr | ours min sep / r_pr | BlueSky past centre | ours past centre |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for enc, bsk, ours in rows:
        b_rate = float(np.median([r.steps / r.wall_s for r in bsk]))
        o_rate = float(np.median([r.steps / r.wall_s for r in ours]))
        print(f"| {enc.count} | {enc.radius:.0f} | {enc.steps} | {b_rate:.0f} | {o_rate:.0f} | {o_rate / b_rate:.2f} "
              f"| {bsk[0].los_pairs} | {ours[0].los_pairs} | {bsk[0].min_sep:.2f} | {ours[0].min_sep:.2f} "
              f"| {bsk[0].past_centre:.0%} | {ours[0].past_centre:.0%} |")
    print()
    for enc, bsk, ours in rows:
        b_rates = [r.steps / r.wall_s for r in bsk]
        o_rates = [r.steps / r.wall_s for r in ours]
        same = (len({(r.los_pairs, round(r.min_sep, 9)) for r in bsk}) == 1
                and len({(r.los_pairs, round(r.min_sep, 9)) for r in ours}) == 1)
        print(f"# N={enc.count}: BlueSky steps/s min/max {min(b_rates):.0f}/{max(b_rates):.0f}, ours "
              f"{min(o_rates):.0f}/{max(o_rates):.0f}; {bsk[0].extra}"
              + (f"; ours {ours[0].extra}" if ours[0].extra else "")
              + ("" if same else "; NOTE: LoS figures differed between repeats (first repeat shown)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
