"""The encounter study: P(LoS) and the risk ratio of each method on random encounters.

``fieldctl encounters --n N --method M[,M2] --seed S --out DIR`` calls :func:`run_encounters`,
which samples ``N`` random encounters (pairs, and groups of 3-5 UAVs converging on one region),
flies every method and the unresolved reference ``none`` on the *same* encounters, and writes

* ``DIR/encounters.sqlite``: the store of record (:class:`comparisons.store.ResultStore`), one
  row per encounter per method plus one ``geometry`` row per encounter (its calibration and its
  resolvability), each under the fingerprint of the code that computed it
  (:func:`study_fingerprint`); a killed study resumes and reuses every row stored by the same
  code, recomputes those of other code and says so on stderr (``--force`` recomputes every row,
  ``--rerun-errors`` those that ended in error);
* ``DIR/encounters.csv``: one row per encounter: id, kind, sampled geometry, resolvability, and
  per method (columns ``<method>.<key>``) LoS, LoS pairs and time, closest approach, intrusion
  severity, arrival, envelope violations, filter figures and the error text;
* ``DIR/summary.json`` and ``DIR/summary.md``: per method P(LoS) with a 95 % Wilson interval, the
  risk ratio ``P(LoS | method) / P(LoS | none)`` with a 95 % Katz interval, P(LoS) over the
  resolvable encounters, closest-approach percentiles, errors; the unresolvable encounters are
  counted apart;
* ``DIR/closest_approach.png``: histograms of the closest approach per method.

Encounter model
---------------
The geometry is defined at the closest point of approach (CPA), as in the MIT Lincoln Laboratory
and Eurocontrol encounter models used for ACAS safety studies (Kochenderfer et al., "Airspace
encounter models for estimating collision risk", J. Guid. Control Dyn. 33(2), 2010; the risk
ratio is the ACAS II safety figure of the ICAO/Eurocontrol studies). Per pair
(:func:`sample_encounter`): crossing angle ``U[0, 180] deg`` (random side), horizontal miss
distance at the horizontal CPA ``U[0, 2 r_pr]`` (so that about half would lose separation
unresolved), vertical miss ``U[-h_pr, h_pr]`` in 80 % of the encounters and
``h_pr < |vmd| <= 3 h_pr`` in the rest, time to CPA ``U[15, 40] s`` rounded to the simulation
step (so that :func:`calibrate` reads the flown CPA position at a logged step; the separation
itself is judged in continuous time, so where the CPA falls relative to the steps favours neither
``none`` nor a method), each UAV level in half of the cases and otherwise with a vertical rate uniform within what the
vehicle can hold (:func:`holdable_vertical_rates`). A share of 20 % are multi-UAV encounters:
3-5 UAVs on random tracks (headings uniform in [0, 360) deg) whose positions at the common
reference time lie uniformly in a disc of radius ``2 r_pr`` round one point, with altitude offsets
uniform in ``+-h_pr / 2`` (80 % of the encounters) or ``h_pr / 2 < |dz| <= 1.5 h_pr``, so that
the pairwise vertical misses span the ranges of the pairs.

Rejected draws (:func:`start_rejection`). A draw is redrawn when, on its straight tracks, some
pair of its UAVs (any pair of a multi-UAV group too) starts inside the protection zone or within
a margin of it (horizontal distance below ``2 r_pr`` while vertical below ``2 h_pr`` with the
default ``start_margin_factor = 1``: 6 m and 6 m), or when its time to CPA is shorter than the
time from first sensing to CPA (first sensing: the 3-D distance at most the sensing range, as in
the simulator's neighbour graph; on straight tracks that is a pair within the sensing range
already at t = 0). Without the check, near-parallel crossings and groups with two UAVs on nearly
one heading start in LoS, or with less warning than the design gives. The redraw keeps the kind
(pair or multi, so the multi share holds) and comes from a generator of its own
(``default_rng([seed, i, 7, a])`` for the a-th redraw), so the same seed gives the same
encounters; a first draw that passes is the encounter the unchecked sampler drew. The summary
reports the rejected draws per reason (``rejected_draws``). The accepted set is the model
conditioned on these checks: it has fewer near-parallel pairs and fewer short times to CPA.

Speeds. Every registered go-to-goal method commands one cruise speed
(:func:`fieldctl.guidance.cruise_speed`, 16 m/s in the default band [10, 25] m/s; the field's
``cruise_speed`` defaults to the same value), and the sampled scenarios give no per-UAV cruise
speed, so a UAV started at another speed converges to it within ~5 s and every encounter would be
flown at that speed by the CPA anyway. The encounters are therefore sampled at the cruise speed:
the closure rate varies with the crossing angle (0 to 2 V) but not with a speed draw. Sampling
the speed band is now possible (``UAVSpec.cruise_speed``, :meth:`Scenario.cruise_speeds`, which
every method flies) but not done here.

Back-projection and calibration. Each UAV's start is its CPA position minus its velocity times
the time to CPA, its destination lies ``20 s`` of cruise beyond the CPA along the same line (so
the go-to-goal command flies that line and arrives some 21 s after the CPA), ``t_max`` is the
time to CPA plus 30 s and there is no jitter (:func:`back_project`). A level track at cruise
speed is then flown exactly straight by ``none``. A climbing track is not quite: the vehicle
starts level (the scenario has no initial flight-path angle), and the autopilot's capture of the
climb shifts the track by up to about a metre. ``none`` ignores every neighbour and its
command depends on ``destination - position`` only, so its flight is translation invariant:
:func:`calibrate` flies ``none`` once, measures each UAV's offset from its sampled CPA position at
the time to CPA, and moves the UAV's start and destination back by it. After that ``none``
passes through the sampled CPA positions at the sampled time exactly (to rounding); the shift
stays in the vertical plane of the track, so the heading is untouched.

Resolvability (method-independent)
----------------------------------
An encounter is *resolvable* when some manoeuvre of a tested family is an admissible escape: a
manoeuvre per UAV, flown on the vehicle model of eq. 1 (:class:`fieldctl.vehicle.FixedWing`,
virtual controls kept inside :meth:`~fieldctl.vehicle.FixedWing.rate_bounds`, so the bank,
load-factor and thrust limits hold; speed band, climb and descent rates and the altitude band
checked at every step), that keeps every pair out of LoS over the whole of ``[0, t_max]``,
judged in continuous time inside every step by :func:`fieldctl.separation.segment_approach`
(the function that judges the methods), so a manoeuvre that grazes the zone between two steps is
no escape. Each UAV flies its sampled track until it
first senses another UAV of the encounter (3-D distance below the scenario's sensing range, the
only information any decentralized method of this project has), then turns at the full rate to a
heading change of 0, +-45 or +-90 deg and/or climbs or descends at the full rate to a multiple of
``2 h_pr`` off its track (:func:`escape_search`). The families tried: a vertical fan (UAVs spread by the
order of their CPA altitudes), coordinated turns, one UAV turning, combinations, then the full
product of the 15 per-UAV options for pairs and 280 seeded random assignments for groups. Any
member that succeeds is a certificate (to the interpolation bound of the judge, a few
centimetres), so ``resolvable`` is not claimed wrongly; an encounter for which no member succeeds
is counted as ``unresolvable``, which means *not resolvable by any manoeuvre of the tested family,
checked in continuous time*: an upper bound on the truly unresolvable ones, not a proof that no
escape exists (a cleverer manoeuvre might). The same test with every UAV free to
manoeuvre from t = 0 (full information) gives ``unresolvable_from_start``; an encounter
resolvable with sensing is resolvable from the start (fly the sensing strategy), so that test
runs only on the sensing-unresolvable ones.

Running
-------
Flying one 2-UAV encounter through :func:`comparisons.runner.run_one` costs ~0.5 s (the
simulator's per-step overhead and the metrics' per-step k-d trees dominate), so 10,000 encounters
x 4 methods would take hours on 2 cores. Every method that is not registered as centralized is
decentralized (docs/design.md, "What a method knows"): each UAV acts only on what it senses within
the sensing range. The
study therefore flies a chunk of ~200 encounters as one scenario, each encounter in its own cell
of a square grid whose spacing exceeds twice the farthest a UAV can fly plus the sensing range,
so no UAV ever senses another encounter's UAVs (checked after every flight: a breach re-flies the
chunk one encounter at a time). The runner's :func:`~comparisons.runner.fly` flies the chunk; the
log is cut into one :class:`~fieldctl.simulator.RunLog` per encounter, moved back to the
encounter's own coordinates and cut where its own run would have stopped (all its UAVs arrived,
or its ``t_max``); a test checks that this reproduces stand-alone runs. Centralized methods (a
planner would couple the cells) and chunks whose flight fails are flown one encounter at a time,
so an error is that encounter's own. Compute-time shares are the chunk's times apportioned by UAV
count.

Per-encounter figures (:func:`encounter_metrics`) follow docs/design.md ("Metrics"), in continuous
time: LoS while the horizontal distance is below r_pr and the vertical below h_pr, closest
approach (``min_separation_m``: the smallest horizontal distance while vertically within h_pr;
``min_scaled_separation``: the smallest spheroidal distance over r_pr), LoS time, intrusion
severity, each judged inside every simulation step by :func:`fieldctl.separation.segment_approach`
on the encounter's pairs (:func:`pair_track_approach`, all pairs and steps in one vectorized
call; the study logs every step). The reference ``none`` and every method go through the same
function, so a closest approach between two steps counts the same for all of them. The envelope,
arrival and filter figures come from :mod:`comparisons.metrics` itself. A chunk's log holds many
encounters, so its own ``log.separation`` (the simulator's monitor over the whole chunk) is not
the encounter's; a test checks that the figures agree with :func:`comparisons.metrics.compute_metrics`
of a stand-alone run, whose separation is the simulator's monitor.

Statistics (:func:`summarize`)
------------------------------
P(LoS) = LoS encounters / encounters without error, with the Wilson score interval
(:func:`wilson_interval`). Risk ratio on the encounters both the method and ``none`` flew
without error, with the Katz log interval (:func:`katz_interval`; Katz et al., Biometrics 34,
1978), which treats the two samples as independent and is therefore conservative for these
paired samples. Closest-approach percentiles are empirical quantiles (inverse CDF) over the
encounters without error, an encounter never within h_pr vertically counting as +inf.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import json
import math
import multiprocessing
import statistics
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fieldctl.autopilot import AutopilotGains
from fieldctl.errors import UserError
from fieldctl.field import FieldParams
from fieldctl.guidance import cruise_speed
from fieldctl.scenario import Jitter, Scenario, SimulationSettings, UAVSpec
from fieldctl.separation import segment_approach
from fieldctl.simulator import RunLog
from fieldctl.vehicle import CHI, GAMMA, G0, H, V, FixedWing, wrap_angle

from .methods import get_method
from .metrics import arrived_fraction, envelope_violations, filter_count, flying
from . import runner as _runner
from .runner import DEFAULT_RUN_TIME_LIMIT_S, REFERENCE_METHOD, fly
from fieldctl.output import json_safe

from .store import (NO_FINGERPRINT, ResultStore, RunRecord, atomic_write_text, machine_info, provenance,
                    software_versions, write_csv_atomic)

STORE_NAME = "encounters.sqlite"
CSV_NAME = "encounters.csv"
SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
HISTOGRAM_NAME = "closest_approach.png"
GEOMETRY = "geometry"
"""Method column of the per-encounter geometry rows in the store (not a registered method name)."""

BATCH_TIME_LIMIT_PER_ENCOUNTER_S = 5.0
"""Wall-time limit of a chunk's flight per encounter [s] (at least the runner's per-run limit);
a chunk over it is flown again one encounter at a time, each with the runner's limit."""

METHOD_KEYS = ("los", "los_pairs", "los_time_s", "min_separation_m", "min_scaled_separation",
               "intrusion_severity_max", "arrived_fraction", "envelope_violations", "filter_interventions",
               "filter_infeasible", "filter_fallbacks", "steps", "wall_time_s", "error")
"""Per-encounter figures of one method (:func:`encounter_metrics`), the ``<method>.<key>`` columns."""

GEOMETRY_COLUMNS = ("encounter", "kind", "uav_count", "t_cpa_s", "t_max_s", "crossing_angle_deg",
                    "horizontal_miss_m", "vertical_miss_m", "vertical_rate_max_abs", "calibration_shift_m",
                    "resolvable", "escape", "resolvable_from_start", "escape_from_start", "geometry_error",
                    "rejected_draws", "digest")
"""Leading columns of ``encounters.csv``."""

PER_UAV_OPTIONS = tuple((dchi, dh) for dchi in (0.0, 45.0, -45.0, 90.0, -90.0) for dh in (0, 1, -1))
"""The escape options of one UAV: heading change [deg] (positive turns left, counter-clockwise) and
altitude offset in units of the escape height (0, up, down)."""


class EncounterError(UserError):
    """A bad argument of the encounter study; the message names it and the allowed values."""


# --------------------------------------------------------------------------------------------
# model
@dataclass(frozen=True)
class EncounterModel:
    """The encounter model and the study's numerical settings (defaults: the design of
    docs/design.md, "The encounter study").

    Attributes
    ----------
    multi_share : float
        Share of multi-UAV encounters, in [0, 1].
    multi_sizes : tuple of int
        Smallest and largest number of UAVs of a multi-UAV encounter (3 ... 5), inclusive.
    t_cpa_range : tuple of float
        Time to CPA [s], uniform in this range (then rounded to ``dt``); long enough for a
        fixed-wing to manoeuvre.
    horizontal_miss_factor : float
        Horizontal miss distance at CPA uniform in ``[0, factor r_pr]``.
    vertical_within_share : float
        Share of encounters whose vertical miss is uniform in ``[-h_pr, h_pr]``.
    vertical_miss_factor : float
        The others: ``h_pr < |vmd| <= factor h_pr``.
    level_share : float
        Probability that a UAV flies level; otherwise its vertical rate is uniform within
        :func:`holdable_vertical_rates`.
    vertical_rate_fraction : float
        Fraction of the holdable vertical rates used by the sampler, in (0, 1].
    multi_radius_factor : float
        Multi-UAV encounters: positions at the reference time uniform in a disc of ``factor r_pr``.
    after_cpa_s : float
        ``t_max = t_cpa + after_cpa_s``.
    destination_after_s : float
        Destinations this many seconds of cruise beyond the CPA on each track (below
        ``after_cpa_s`` so that a straight flight arrives before ``t_max``).
    dt : float
        Simulation step [s].
    chunk_size : int
        Encounters flown together in one simulation (see the module docstring).
    escape_height_factor : float
        Escape altitude offset in units of h_pr.
    escape_random_combos : tuple of int
        Seeded random escape assignments tried for multi-UAV encounters, in the first and the
        second stage of :func:`escape_search`.
    start_margin_factor : float
        Rejection of a draw (:func:`start_rejection`): a draw is redrawn when some pair of its
        UAVs starts inside the protection zone inflated by ``factor r_pr`` horizontally and
        ``factor h_pr`` vertically (>= 0; 1: within 2 r_pr and 2 h_pr).
    max_draws : int
        Draws tried per encounter before the sampler gives up (an :class:`EncounterError`: the
        model admits almost no acceptable encounter).
    """

    multi_share: float = 0.2
    multi_sizes: tuple[int, int] = (3, 5)
    t_cpa_range: tuple[float, float] = (15.0, 40.0)
    horizontal_miss_factor: float = 2.0
    vertical_within_share: float = 0.8
    vertical_miss_factor: float = 3.0
    level_share: float = 0.5
    vertical_rate_fraction: float = 0.8
    multi_radius_factor: float = 2.0
    after_cpa_s: float = 30.0
    destination_after_s: float = 20.0
    dt: float = 0.1
    chunk_size: int = 200
    escape_height_factor: float = 2.0
    escape_random_combos: tuple[int, int] = (24, 256)
    start_margin_factor: float = 1.0
    max_draws: int = 1000

    def __post_init__(self):
        def unit(name):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise EncounterError(f"EncounterModel.{name}: must be in [0, 1], got {v!r}")

        def positive(name, value=None):
            v = getattr(self, name) if value is None else value
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise EncounterError(f"EncounterModel.{name}: must be a finite number > 0, got {v!r}")

        for name in ("multi_share", "vertical_within_share", "level_share"):
            unit(name)
        for name in ("horizontal_miss_factor", "vertical_miss_factor", "multi_radius_factor", "after_cpa_s",
                     "destination_after_s", "dt", "escape_height_factor"):
            positive(name)
        if not 0.0 < self.vertical_rate_fraction <= 1.0:
            raise EncounterError(f"EncounterModel.vertical_rate_fraction: must be in (0, 1], got "
                                 f"{self.vertical_rate_fraction!r}")
        if self.vertical_miss_factor <= 1.0:
            raise EncounterError(f"EncounterModel.vertical_miss_factor: must be > 1, got {self.vertical_miss_factor!r}")
        lo, hi = self.multi_sizes
        if not (isinstance(lo, int) and isinstance(hi, int) and 3 <= lo <= hi <= 20):
            raise EncounterError(f"EncounterModel.multi_sizes: must be whole numbers 3 <= lo <= hi <= 20, "
                                 f"got {self.multi_sizes!r}")
        t0, t1 = self.t_cpa_range
        if not (0.0 < t0 <= t1 <= 3600.0):
            raise EncounterError(f"EncounterModel.t_cpa_range: must satisfy 0 < lo <= hi <= 3600 s, "
                                 f"got {self.t_cpa_range!r}")
        if t0 < 2.0 * self.dt:
            raise EncounterError(f"EncounterModel.t_cpa_range: the shortest time to CPA must be at least two "
                                 f"steps ({2 * self.dt} s), got {t0!r}")
        if self.destination_after_s >= self.after_cpa_s:
            raise EncounterError(f"EncounterModel.destination_after_s: must be below after_cpa_s "
                                 f"({self.after_cpa_s}) so a straight flight arrives, got {self.destination_after_s!r}")
        if not (isinstance(self.chunk_size, int) and 1 <= self.chunk_size <= 5000):
            raise EncounterError(f"EncounterModel.chunk_size: must be a whole number in [1, 5000], got "
                                 f"{self.chunk_size!r}")
        a, b = self.escape_random_combos
        if not (isinstance(a, int) and isinstance(b, int) and a >= 0 and b >= 0):
            raise EncounterError(f"EncounterModel.escape_random_combos: must be two whole numbers >= 0, got "
                                 f"{self.escape_random_combos!r}")
        if not (isinstance(self.start_margin_factor, (int, float)) and math.isfinite(self.start_margin_factor)
                and self.start_margin_factor >= 0.0):
            raise EncounterError(f"EncounterModel.start_margin_factor: must be a finite number >= 0, got "
                                 f"{self.start_margin_factor!r}")
        if not (isinstance(self.max_draws, int) and not isinstance(self.max_draws, bool) and self.max_draws >= 1):
            raise EncounterError(f"EncounterModel.max_draws: must be a whole number >= 1, got {self.max_draws!r}")


def encounter_template(dt: float = 0.1) -> Scenario:
    """The scenario every encounter is flown in, without its UAVs (one placeholder UAV).

    The default fixed-wing envelope (V in [10, 25] m/s, bank <= 30 deg) and protection zone
    (r_pr = h_pr = 3 m); per-UAV destinations with 10 m zones; no jitter; the traffic setting of
    the built-in ``circle-N`` scenarios for the field (``gas`` preset, no mutual attraction,
    equilibrium distance 20 m) and the sensing range (80 m), since encounter UAVs are traffic,
    not a formation.
    """
    return Scenario(name="encounter", uavs=(UAVSpec(position=(0.0, 0.0, 200.0), speed=16.0,
                                                    destination=(1000.0, 0.0, 200.0)),),
                    description="random encounter (comparisons.encounters)", destination_radius=10.0,
                    field_params=FieldParams(preset="gas", equilibrium_distance=20.0, sensing_range=80.0),
                    simulation=SimulationSettings(dt=dt, t_max=60.0), jitter=Jitter(0.0, 0.0))


def holdable_vertical_rates(template: Scenario, model: EncounterModel) -> tuple[float, float]:
    """Largest climb and descent rates [m/s] the sampler draws, at cruise speed.

    The go-to-goal autopilot limits the commanded vertical rate to ``rate_margin`` (0.9) of the
    envelope's climb and descent rates (:class:`fieldctl.autopilot.AutopilotGains`); a steady
    climb needs ``T = D + m g sin(gamma) <= T_max`` and a steady descent at cruise speed needs
    ``T = D - m g sin(gamma) >= 0`` (with idle thrust the UAV would speed up: that is the glide
    limit ``V D / (m g)``, about 2.2 m/s for the default airframe). The smaller of the limits,
    times ``vertical_rate_fraction``.
    """
    env, air = template.envelope, template.airframe
    v = cruise_speed(template)
    drag = float(FixedWing(air, env).drag(np.array([v]), np.array([1.0]))[0])
    weight = air.mass * G0
    margin = AutopilotGains().rate_margin
    climb = min(margin * env.climb_rate_max, v * max(env.thrust_max - drag, 0.0) / weight)
    descent = min(margin * env.descent_rate_max, v * drag / weight)
    return model.vertical_rate_fraction * climb, model.vertical_rate_fraction * descent


@dataclass(eq=False)
class Encounter:
    """One sampled encounter, in its own coordinates (CPA region round (0, 0, h_c)).

    Attributes
    ----------
    index : int
        Encounter id within the study (0 ... n - 1); with the seed it fixes the geometry.
    kind : str
        ``"pair"`` or ``"multi"``.
    t_cpa : float
        Time to the (reference) CPA [s], a multiple of the step.
    t_max : float
        Time limit of the run [s], a multiple of the step.
    position_cpa : ndarray (n, 3)
        Each UAV's position at ``t_cpa`` on its straight track.
    velocity : ndarray (n, 3)
        Each UAV's inertial velocity on its track (magnitude: the cruise speed).
    crossing_angle_deg, horizontal_miss, vertical_miss : float
        Pairs: the sampled crossing angle, horizontal and vertical miss at CPA. Multi-UAV: those
        of the pair with the smallest horizontal miss on the straight tracks within [0, t_max].
    digest : str
        Content hash of the sampled geometry, the model and the scenario template (the store key).
    rejected : dict
        Draws rejected before this one, per reason of :func:`start_rejection`
        (:data:`REJECTION_REASONS`; empty for a hand-made encounter).
    """

    index: int
    kind: str
    t_cpa: float
    t_max: float
    position_cpa: np.ndarray
    velocity: np.ndarray
    crossing_angle_deg: float
    horizontal_miss: float
    vertical_miss: float
    digest: str = ""
    rejected: dict = dataclasses.field(default_factory=dict)

    @property
    def count(self) -> int:
        return len(self.position_cpa)

    @property
    def name(self) -> str:
        return f"encounter-{self.index:06d}"


def _vertical_rates(rng, k, model, climb, descent):
    level = rng.random(k) < model.level_share
    rate = rng.uniform(-descent, climb, k)
    return np.where(level, 0.0, rate)


def _vertical_miss(rng, model, h_pr, size=None):
    """Within ``[-h_pr, h_pr]`` with probability ``vertical_within_share``, else beyond (to factor h_pr)."""
    if rng.random() < model.vertical_within_share:
        return rng.uniform(-h_pr, h_pr, size)
    mag = rng.uniform(h_pr, model.vertical_miss_factor * h_pr, size)
    return mag * rng.choice((-1.0, 1.0), size)


def nominal_pair_geometry(position_cpa: np.ndarray, velocity: np.ndarray, t_cpa: float, t_max: float):
    """Horizontal and vertical miss and crossing angle of every pair on the straight tracks.

    For each pair i < j the horizontal CPA time ``t* = t_cpa - (p . dv) / |dv|^2`` (p, dv the
    horizontal relative position at ``t_cpa`` and relative velocity), clamped to [0, t_max];
    returns ``(i, j, hmd, vmd, crossing_deg)`` arrays. A pair without relative horizontal motion
    has its CPA at ``t_cpa``.
    """
    i, j = np.triu_indices(len(position_cpa), 1)
    p = position_cpa[j] - position_cpa[i]
    dv = velocity[j] - velocity[i]
    dv2 = np.einsum("ij,ij->i", dv[:, :2], dv[:, :2])
    tau = np.where(dv2 > 1e-12, -np.einsum("ij,ij->i", p[:, :2], dv[:, :2]) / np.maximum(dv2, 1e-12), 0.0)
    tau = np.clip(tau, -t_cpa, t_max - t_cpa)
    at = p + dv * tau[:, None]
    hmd = np.hypot(at[:, 0], at[:, 1])
    chi = np.arctan2(velocity[:, 1], velocity[:, 0])
    crossing = np.degrees(np.abs(wrap_angle(chi[j] - chi[i])))
    return i, j, hmd, at[:, 2], crossing


REJECTION_REASONS = ("start_in_zone_margin", "start_within_sensing_range")
"""Why :func:`start_rejection` rejects a draw, in the order tested (a draw counts under the first)."""

_REDRAW_TAG = 7
"""Redraw ``a >= 1`` of encounter i uses ``default_rng([seed, i, _REDRAW_TAG, a])`` (a stream of its own)."""


def start_rejection(position_cpa: np.ndarray, velocity: np.ndarray, t_cpa: float, template: Scenario,
                    model: EncounterModel) -> str | None:
    """Why a draw is not a valid encounter (a name of :data:`REJECTION_REASONS`), or None.

    On the straight tracks (start ``p_cpa - v t_cpa``, as :func:`back_project` before the
    calibration), for every pair of the draw:

    * ``start_in_zone_margin``: the pair starts inside the protection zone or within the margin
      of it, horizontal distance below ``r_pr (1 + start_margin_factor)`` while the vertical
      distance is below ``h_pr (1 + start_margin_factor)``; such a draw is a LoS (or almost one)
      from t = 0 that no method could be blamed for (near-parallel tracks, two UAVs of a group
      on nearly one heading);
    * ``start_within_sensing_range``: the time to CPA is shorter than the time from first sensing
      to CPA. First sensing is the study's and the simulator's: the 3-D distance at most the
      sensing range R (:class:`fieldctl.neighbours.NeighbourGraph`; :func:`_witness` starts its
      escapes there). On straight tracks the pair first senses the other at the earlier root
      ``t_s`` of ``|d(t)| = R`` (about ``sqrt(R^2 - miss^2)`` over the closing speed before its
      CPA), so "shorter" means ``t_s < 0``: the pair is within R already at t = 0 and the
      encounter would not give the methods the warning every other encounter gives them.

    The calibration (:func:`calibrate`) later moves a start by at most a couple of metres in the
    vertical plane of its track, far inside these margins' scale (R = 80 m by default).
    """
    r_pr, h_pr = template.protection_radius, template.protection_height
    reach = template.field_params.sensing_range
    start = np.asarray(position_cpa, float) - np.asarray(velocity, float) * t_cpa
    i, j = np.triu_indices(len(start), 1)
    d = start[j] - start[i]
    f = 1.0 + model.start_margin_factor
    if np.any((np.hypot(d[:, 0], d[:, 1]) < f * r_pr) & (np.abs(d[:, 2]) < f * h_pr)):
        return REJECTION_REASONS[0]
    if np.any(np.einsum("ij,ij->i", d, d) <= reach * reach):
        return REJECTION_REASONS[1]
    return None


def _draw(rng, model: EncounterModel, template: Scenario, multi: bool | None):
    """One draw of the encounter model: ``(kind, t_cpa, t_max, pos, vel, crossing, hmd, vmd)``.

    ``multi`` forces the kind (a redraw keeps the kind of the first draw); the kind's random
    number is drawn either way, so the stream of a draw does not depend on it.
    """
    r_pr, h_pr = template.protection_radius, template.protection_height
    speed = cruise_speed(template)
    climb, descent = holdable_vertical_rates(template, model)
    env = template.envelope
    h_c = 0.5 * (env.h_min + env.h_max)
    dt = model.dt
    k_cpa = round(rng.uniform(*model.t_cpa_range) / dt)
    t_cpa = round(k_cpa * dt, 9)
    t_max = round(round(t_cpa / dt + model.after_cpa_s / dt) * dt, 9)
    drawn_multi = rng.random() < model.multi_share
    multi = drawn_multi if multi is None else multi
    if not multi:
        chi0 = rng.uniform(-np.pi, np.pi)
        theta = rng.uniform(0.0, np.pi)
        chi = np.array([chi0, chi0 + rng.choice((-1.0, 1.0)) * theta])
        hdot = _vertical_rates(rng, 2, model, climb, descent)
        vh = np.sqrt(speed**2 - hdot**2)
        vel = np.stack((vh * np.cos(chi), vh * np.sin(chi), hdot), axis=1)
        dv = vel[1, :2] - vel[0, :2]
        ref = dv if np.hypot(*dv) > 1e-9 else vel[0, :2]
        perp = np.array([-ref[1], ref[0]]) / np.hypot(*ref)  # the miss vector is normal to dv at CPA
        hmd = rng.uniform(0.0, model.horizontal_miss_factor * r_pr)
        miss = rng.choice((-1.0, 1.0)) * hmd * perp
        vmd = float(_vertical_miss(rng, model, h_pr))
        pos = np.array([[-0.5 * miss[0], -0.5 * miss[1], h_c - 0.5 * vmd],
                        [0.5 * miss[0], 0.5 * miss[1], h_c + 0.5 * vmd]])
        crossing = float(np.degrees(theta))
        kind = "pair"
    else:
        k = int(rng.integers(model.multi_sizes[0], model.multi_sizes[1] + 1))
        chi = rng.uniform(-np.pi, np.pi, k)
        hdot = _vertical_rates(rng, k, model, climb, descent)
        vh = np.sqrt(speed**2 - hdot**2)
        vel = np.stack((vh * np.cos(chi), vh * np.sin(chi), hdot), axis=1)
        rad = model.multi_radius_factor * r_pr * np.sqrt(rng.random(k))
        ang = rng.uniform(-np.pi, np.pi, k)
        dz = _vertical_miss(rng, model, 0.5 * h_pr, k)  # pairwise differences then span about +-h_pr
        pos = np.stack((rad * np.cos(ang), rad * np.sin(ang), h_c + dz), axis=1)
        kind = "multi"
    _, _, hmds, vmds, crossings = nominal_pair_geometry(pos, vel, t_cpa, t_max)
    if kind == "multi":
        w = int(np.argmin(hmds))
        hmd, vmd, crossing = float(hmds[w]), float(vmds[w]), float(crossings[w])
    return kind, t_cpa, t_max, pos, vel, crossing, float(hmd), float(vmd)


def sample_encounter(model: EncounterModel, template: Scenario, seed: int, index: int,
                     context: str | None = None) -> Encounter:
    """Encounter ``index`` of the study with ``seed`` (its own generators: ids are prefix-stable).

    See the module docstring for the distributions. The CPA region is centred at (0, 0, h_c)
    with h_c the middle of the envelope's altitude band. The first draw uses
    ``default_rng([seed, index])``; a draw that :func:`start_rejection` rejects is redrawn, with
    the kind (pair or multi) of the first draw kept so the model's multi share holds, from
    ``default_rng([seed, index, 7, a])`` for a = 1, 2, ... (same seed and index: the same
    encounter and the same rejections). :attr:`Encounter.rejected` counts the rejected draws per
    reason. ``context`` is :func:`context_digest` of ``model`` and ``template``, computed here if
    not given (pass it when sampling many encounters: it costs more than the sampling).

    Raises
    ------
    EncounterError
        No acceptable draw in ``model.max_draws``.
    """
    rejected = {}
    multi = None
    for attempt in range(model.max_draws):
        rng = np.random.default_rng([int(seed), int(index)] if attempt == 0
                                    else [int(seed), int(index), _REDRAW_TAG, attempt])
        kind, t_cpa, t_max, pos, vel, crossing, hmd, vmd = _draw(rng, model, template, multi)
        multi = kind == "multi"
        why = start_rejection(pos, vel, t_cpa, template, model)
        if why is None:
            break
        rejected[why] = rejected.get(why, 0) + 1
    else:
        raise EncounterError(f"encounter {index} (seed {seed}): no draw of {model.max_draws} passes the start "
                             f"checks ({rejected}); the model admits almost no valid encounter")
    enc = Encounter(index=int(index), kind=kind, t_cpa=float(t_cpa), t_max=float(t_max), position_cpa=pos,
                    velocity=vel, crossing_angle_deg=crossing, horizontal_miss=hmd, vertical_miss=vmd,
                    rejected=rejected)
    enc.digest = _digest(enc, context or context_digest(model, template), seed)
    return enc


def context_digest(model: EncounterModel, template: Scenario) -> str:
    """Hash of the model and the scenario template, part of every encounter's digest.

    ``chunk_size`` is left out: it only groups the flights (results agree to rounding); so is
    ``max_draws``, which only decides when the sampler gives up.
    """
    settings = {k: v for k, v in dataclasses.asdict(model).items() if k not in ("chunk_size", "max_draws")}
    blob = json.dumps({"model": settings, "template": template.digest()}, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()


def _digest(enc: Encounter, context: str, seed: int) -> str:
    blob = json.dumps({"context": context, "seed": int(seed),
                       "index": enc.index, "kind": enc.kind, "t_cpa": enc.t_cpa, "t_max": enc.t_max,
                       "pos": np.round(enc.position_cpa, 9).tolist(), "vel": np.round(enc.velocity, 9).tolist()},
                      sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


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
# resolvability
def _fan(enc: Encounter) -> np.ndarray:
    """Altitude offsets of the vertical fan (units of the escape height): spread by CPA altitude order."""
    rank = np.argsort(np.argsort(enc.position_cpa[:, 2], kind="stable"), kind="stable")
    return rank - 0.5 * (enc.count - 1) if enc.count > 2 else np.where(rank == 0, -1.0, 1.0)


ESCAPE_STAGES = (0, 1, 2)
"""Stages of :func:`escape_combos`, tried in order on the encounters still without an escape."""


def escape_combos(enc: Encounter, seed: int, model: EncounterModel, stage: int) -> list:
    """The escape manoeuvres tried for ``enc`` in ``stage`` 0, 1 or 2: ``(label, (n, 2) array)``.

    Rows are per UAV: heading change [deg] (positive turns left) and altitude offset in units of
    the escape height. Stage 0: the vertical fan (UAVs spread by the order of their CPA
    altitudes; the cheap test that settles most encounters). Stage 1: the fan with a coordinated
    45 deg turn, coordinated turns (45 and 90 deg, both directions), for pairs opposite turns and
    one UAV turning, for groups ``escape_random_combos[0]`` seeded random assignments. Stage 2: the
    full product of :data:`PER_UAV_OPTIONS` (pairs) or ``escape_random_combos[1]`` random ones.
    """
    n = enc.count
    opts = np.array(PER_UAV_OPTIONS, float)
    fan = _fan(enc)
    combos = []
    if stage == 0:
        combos.append(("vertical fan", np.stack((np.zeros(n), fan), axis=1)))
    elif stage == 1:
        for turn in (-45.0, 45.0):
            side = "right" if turn < 0 else "left"
            combos.append((f"fan + all turn {side} 45", np.stack((np.full(n, turn), fan), 1)))
        for turn in (-90.0, -45.0, 90.0, 45.0):
            combos.append((f"all turn {'right' if turn < 0 else 'left'} {abs(turn):.0f}",
                           np.stack((np.full(n, turn), np.zeros(n)), 1)))
        if n == 2:
            for a, b in ((-90.0, 90.0), (90.0, -90.0)):
                combos.append((f"opposite turns {a:+.0f}/{b:+.0f}", np.array([[a, 0.0], [b, 0.0]])))
            for who in (0, 1):
                for turn in (-90.0, -45.0, 45.0, 90.0):
                    off = np.zeros((2, 2))
                    off[who, 0] = turn
                    combos.append((f"uav {who} turns {turn:+.0f}", off))
        else:
            rng = np.random.default_rng([int(seed), enc.index, 1])
            for c in range(model.escape_random_combos[0]):
                combos.append((f"random {c}", opts[rng.integers(0, len(opts), n)]))
    elif stage == 2:
        if n == 2:
            for a in range(len(opts)):
                for b in range(len(opts)):
                    combos.append((f"product {a}/{b}", np.stack((opts[a], opts[b]))))
        else:
            rng = np.random.default_rng([int(seed), enc.index, 2])
            for c in range(model.escape_random_combos[1]):
                combos.append((f"random-2 {c}", opts[rng.integers(0, len(opts), n)]))
    else:
        raise ValueError(f"stage: must be one of {ESCAPE_STAGES}, got {stage!r}")
    return combos


def _witness(encs, shifts, combos, template, model, from_start: bool) -> list:
    """Fly every combo of every encounter on eq. 1; the label of the first one free of LoS per encounter.

    Control law per UAV (virtual controls clipped into :meth:`FixedWing.rate_bounds`, hence
    admissible): heading ``chi' = 2 (chi_t - chi)``, vertical rate command
    ``hdot_c = hdot_track + (h_t - h)`` within 0.95 of the climb and descent limits and
    ``gamma' = 3 (asin(hdot_c / V) - gamma)``, speed ``V' = V_cruise - V``; the targets are the
    sampled track (heading, climb line) plus the combo's offsets once the UAV has started
    (sensed another UAV of its encounter, or from t = 0 with ``from_start``). A combo fails on a
    LoS anywhere in [0, t_max], judged in continuous time inside every step
    (:func:`fieldctl.separation.segment_approach` on each pair's relative motion from one step's
    state to the next, as the simulator's referee judges the methods), or on leaving the speed
    band, the altitude band or the vertical-rate limits (checked at every step).
    """
    env = template.envelope
    veh = FixedWing(template.airframe, env)
    r_pr, h_pr = template.protection_radius, template.protection_height
    sensing2 = template.field_params.sensing_range ** 2
    dh_unit = model.escape_height_factor * h_pr
    v_nom = cruise_speed(template)
    dt = model.dt
    starts, chis, hdots, h_line, dchi, dh, row_group = [], [], [], [], [], [], []
    pi_, pj_, pair_group, group_enc, group_label, group_steps = [], [], [], [], [], []
    n_rows = 0
    for e, enc in enumerate(encs):
        start, heading, _, _ = back_project(enc, template, model, shifts[e])
        hdot = enc.velocity[:, 2]
        line0 = enc.position_cpa[:, 2] - hdot * enc.t_cpa
        i, j = np.triu_indices(enc.count, 1)
        for label, off in combos[e]:
            g = len(group_enc)
            group_enc.append(e)
            group_label.append(label)
            group_steps.append(int(round(enc.t_max / dt)))
            starts.append(start)
            chis.append(heading)
            hdots.append(hdot)
            h_line.append(line0)
            dchi.append(np.radians(off[:, 0]))
            dh.append(off[:, 1] * dh_unit)
            row_group.append(np.full(enc.count, g))
            pi_.append(i + n_rows)
            pj_.append(j + n_rows)
            pair_group.append(np.full(len(i), g))
            n_rows += enc.count
    if not group_enc:
        return [""] * len(encs)
    cat = np.concatenate
    start, chi_nom, hdot_nom, h_line = cat(starts), cat(chis), cat(hdots), cat(h_line)
    dchi, dh, row_group = cat(dchi), cat(dh), cat(row_group)
    pi_, pj_, pair_group = cat(pi_), cat(pj_), cat(pair_group)
    group_steps = np.array(group_steps)
    pair_steps, row_steps = group_steps[pair_group], group_steps[row_group]
    state = veh.initial_state(start, np.full(n_rows, v_nom), chi_nom)
    started = np.full(n_rows, bool(from_start))
    bad = np.zeros(len(group_enc), dtype=bool)
    climb_lim, descent_lim = env.climb_rate_max, env.descent_rate_max
    tol = 1e-6
    for k in range(int(group_steps.max()) + 1):
        if not from_start:
            live = pair_steps >= k
            d = state[pi_, :3] - state[pj_, :3]
            near = live & (np.einsum("ij,ij->i", d, d) <= sensing2)  # within range, as NeighbourGraph.build
            started[pi_[near]] = True
            started[pj_[near]] = True
        speed, gam, h = state[:, V], state[:, GAMMA], state[:, H]
        hdot = speed * np.sin(gam)
        broken = ((speed < env.v_min - tol) | (speed > env.v_max + tol) | (h < env.h_min) | (h > env.h_max)
                  | (hdot > climb_lim * (1 + tol)) | (-hdot > descent_lim * (1 + tol))) & (row_steps >= k)
        bad[row_group[broken]] = True
        if k == group_steps.max():
            break
        t = k * dt
        lo, hi = veh.rate_bounds(state)
        chi_t = chi_nom + np.where(started, dchi, 0.0)
        h_t = h_line + hdot_nom * t + np.where(started, dh, 0.0)
        hdot_c = np.clip(hdot_nom + (h_t - h), -0.95 * descent_lim, 0.95 * climb_lim)
        u = np.empty((n_rows, 3))
        u[:, 0] = v_nom - speed
        u[:, 1] = 2.0 * wrap_angle(chi_t - state[:, CHI])
        u[:, 2] = 3.0 * (np.arcsin(np.clip(hdot_c / np.maximum(speed, 1e-3), -1.0, 1.0)) - gam)
        u = np.minimum(np.maximum(u, lo), hi)
        new_state = veh.step(state, veh.controls_for_rates(state, u), dt)
        # LoS in continuous time over the step k -> k + 1 (inside t_max), for the combos not yet failed
        judge = np.flatnonzero((pair_steps > k) & ~bad[pair_group])
        if len(judge):
            a, b = pi_[judge], pj_[judge]
            res = segment_approach(state[b, :3] - state[a, :3], new_state[b, :3] - new_state[a, :3], r_pr, h_pr)
            bad[pair_group[judge[res.los_fraction > 0.0]]] = True
        state = new_state
    found = [""] * len(encs)
    for g in range(len(group_enc)):
        e = group_enc[g]
        if not bad[g] and not found[e]:
            found[e] = group_label[g]
    return found


def escape_search(encs: list, shifts: list, template: Scenario, model: EncounterModel, seed: int,
                  from_start: bool = False) -> list:
    """The label of an escape found for each encounter, or ``""`` (none of the tested family escapes).

    The stages of :func:`escape_combos` in turn, each on the encounters still without an escape
    (see :func:`_witness`, and the module docstring for the definition).
    """
    found = [""] * len(encs)
    todo = list(range(len(encs)))
    for stage in ESCAPE_STAGES:
        if not todo:
            break
        sub = [encs[k] for k in todo]
        labels = _witness(sub, [shifts[k] for k in todo], [escape_combos(e, seed, model, stage) for e in sub],
                          template, model, from_start)
        for k, lab in zip(todo, labels):
            found[k] = lab
        todo = [k for k in todo if not found[k]]
    return found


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


# --------------------------------------------------------------------------------------------
# fingerprints
STUDY_MODULES = ("comparisons.encounters",)
"""The study's own code (sampling, calibration, resolvability, chunking, cutting and judging the
logs), part of every row's fingerprint with every module of this project it imports
(:func:`comparisons.runner.source_modules`)."""


def study_fingerprint(template: Scenario, kind: str) -> tuple[str, dict]:
    """``(fingerprint, parts)`` of the code that computes a study row of ``kind`` in this process.

    Parameters
    ----------
    template : Scenario
        The study's scenario template (its ``[methods.*]`` options are part of the fingerprint).
    kind : str
        :data:`GEOMETRY` or a registered method name.

    Returns
    -------
    tuple of (str, dict)
        A 16-hex-digit SHA-256 and the JSON-ready parts it hashes.

    Notes
    -----
    A geometry row is the fingerprint of ``none`` (:func:`comparisons.runner.fingerprint`:
    :func:`calibrate` flies it) with the sources of :data:`STUDY_MODULES`. A method row is the
    method's runner fingerprint with the sources of the geometry row and the geometry row's
    fingerprint (``geometry``): a method is flown from the calibrated starts, so a change of the
    geometry's code recomputes the method rows too. ``runner_fingerprint`` keeps the runner's
    own digest, so every change the runner sees changes the study's fingerprint.
    """
    base = REFERENCE_METHOD if kind == GEOMETRY else kind
    fp, parts = _runner.fingerprint(template, base)
    parts = dict(parts)
    sources = dict(parts.get("sources") or {})
    if kind == GEOMETRY:
        sources.update({name: _runner.module_hash(name, path)
                        for name, path in sorted(_runner.source_modules(STUDY_MODULES).items())})
        parts.update(sources=dict(sorted(sources.items())), kind=GEOMETRY, runner_fingerprint=fp)
    else:
        geo_fp, geo_parts = study_fingerprint(template, GEOMETRY)
        sources.update(geo_parts.get("sources") or {})
        parts.update(sources=dict(sorted(sources.items())), kind="method", runner_fingerprint=fp, geometry=geo_fp)
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16], parts


def _own_fingerprint(template: Scenario, kind: str) -> tuple[str, dict | None]:
    """This process's :func:`study_fingerprint`, or :data:`NO_FINGERPRINT` when it cannot tell
    (the row is then never reused)."""
    try:
        return study_fingerprint(template, kind)
    except Exception:
        return NO_FINGERPRINT, None


# --------------------------------------------------------------------------------------------
# worker tasks (top level: the spawn pool pickles them by name)
@dataclass
class _Task:
    """One chunk of one kind; ``fingerprint`` is the one the study's process expects (the worker
    stores the rows under its own, :func:`study_fingerprint`)."""

    kind: str              # GEOMETRY or a method name
    encounters: list
    shifts: list
    seed: int
    model: EncounterModel
    template: Scenario
    fingerprint: str = NO_FINGERPRINT


def _geometry_rows(task: _Task) -> list:
    """Calibration and resolvability of a chunk: ``(encounter, metrics)`` rows."""
    encs = task.encounters
    start = time.perf_counter()
    shifts, error = calibrate(encs, task.template, task.model, task.seed)
    rows = []
    if error is not None:
        for enc in encs:
            rows.append((enc, _geometry_metrics(enc, None, "", "", f"calibration: {error}")))
        return rows
    found = escape_search(encs, shifts, task.template, task.model, task.seed)
    hard = [k for k, lab in enumerate(found) if not lab]
    from_start = [""] * len(encs)
    if hard:
        labels = escape_search([encs[k] for k in hard], [shifts[k] for k in hard], task.template, task.model,
                               task.seed, from_start=True)
        for k, lab in zip(hard, labels):
            from_start[k] = lab
    share = (time.perf_counter() - start) / len(encs)
    for k, enc in enumerate(encs):
        rows.append((enc, _geometry_metrics(enc, shifts[k], found[k], found[k] or from_start[k], None) |
                     {"wall_time_s": share}))
    return rows


def _geometry_metrics(enc, shift, escape, escape_start, error) -> dict:
    return {
        "kind": enc.kind, "uav_count": enc.count, "t_cpa_s": enc.t_cpa, "t_max_s": enc.t_max,
        "crossing_angle_deg": enc.crossing_angle_deg, "horizontal_miss_m": enc.horizontal_miss,
        "vertical_miss_m": enc.vertical_miss,
        "vertical_rate_max_abs": float(np.max(np.abs(enc.velocity[:, 2]))),
        "calibration_shift_m": math.nan if shift is None else float(np.max(np.linalg.norm(shift, axis=1))),
        "shift": None if shift is None else np.asarray(shift, float).tolist(),
        "resolvable": bool(escape), "escape": escape,
        "resolvable_from_start": bool(escape_start), "escape_from_start": escape_start,
        "error": error,
    }


def _method_rows(task: _Task) -> list:
    """One method on a chunk: ``(encounter, metrics)`` rows."""
    figures, _ = fly_encounters(task.encounters, task.shifts, task.kind, task.seed, task.template, task.model)
    return list(zip(task.encounters, figures))


def _execute(task: _Task) -> tuple[str, list, str, dict | None]:
    """Run one task: ``(its kind, [(encounter, metrics), ...], fingerprint, its parts)``, under
    the fingerprint of the code this process runs."""
    fp, parts = _own_fingerprint(task.template, task.kind)
    return task.kind, (_geometry_rows(task) if task.kind == GEOMETRY else _method_rows(task)), fp, parts


def _crash_rows(task: _Task, why: str) -> tuple[str, list, str, dict | None]:
    if task.kind == GEOMETRY:
        rows = [(e, _geometry_metrics(e, None, "", "", why)) for e in task.encounters]
    else:
        rows = [(e, _error_metrics(why)) for e in task.encounters]
    return task.kind, rows, task.fingerprint, None


def _failure(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"worker crashed: {type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def _run_tasks(tasks: list, workers: int, sink) -> None:
    """Run ``tasks`` in a spawn pool of ``workers`` (in this process with 1), each result to ``sink``.

    A task whose worker dies is retried alone in a fresh process; if that dies too, its rows are
    error rows ("worker crashed"), never a crash of the study.
    """
    if workers <= 1 or len(tasks) <= 1:
        for t in tasks:
            sink(_execute(t))
        return
    ctx = multiprocessing.get_context("spawn")
    suspects = []
    with cf.ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx) as pool:
        futures = {pool.submit(_execute, t): t for t in tasks}
        try:
            for fut in cf.as_completed(futures):
                try:
                    rows = fut.result()
                except cf.process.BrokenProcessPool:
                    suspects.append(futures[fut])
                    continue
                except Exception as exc:  # the task could not be shipped or returned
                    rows = _crash_rows(futures[fut], _failure(exc))
                sink(rows)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    for t in suspects:
        with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
            try:
                rows = pool.submit(_execute, t).result()
            except cf.process.BrokenProcessPool as exc:
                rows = _crash_rows(t, f"worker crashed: the process running it died ({exc})")
        sink(rows)


def _chunks(encs: list, size: int) -> list:
    """Encounters in chunks of ``size``, ordered by ``t_max`` so a chunk's flights end together."""
    order = sorted(encs, key=lambda e: (e.t_max, e.index))
    return [order[k:k + size] for k in range(0, len(order), size)]


# --------------------------------------------------------------------------------------------
# statistics
def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: must be in (0, 1), got {confidence!r}")
    return statistics.NormalDist().inv_cdf(0.5 + 0.5 * confidence)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (Wilson, JASA 22, 1927).

    ``(p + z^2/2n +- z sqrt(p (1 - p)/n + z^2/4n^2)) / (1 + z^2/n)`` with ``p = successes / n``;
    (NaN, NaN) for ``n == 0``.
    """
    if n <= 0:
        return math.nan, math.nan
    if not 0 <= successes <= n:
        raise ValueError(f"successes: must be in [0, n = {n}], got {successes!r}")
    z = _z(confidence)
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # the bounds at 0 and n are exactly 0 and 1; the formula leaves a rounding residue there
    return (0.0 if successes == 0 else max(0.0, centre - half)), (1.0 if successes == n else min(1.0, centre + half))


def katz_interval(x1: int, n1: int, x0: int, n0: int, confidence: float = 0.95) -> tuple[float, float, float]:
    """Risk ratio ``(x1/n1) / (x0/n0)`` and its Katz log interval (Katz et al., Biometrics 34, 1978).

    ``exp(ln RR +- z sqrt(1/x1 - 1/n1 + 1/x0 - 1/n0))``. With a zero count the interval uses the
    Haldane-Anscombe correction (0.5 added to each count and 1 to each n); the point estimate is
    not corrected (0 when ``x1 == 0``). NaN when the reference has no event (``x0 == 0``) or a
    sample is empty.
    """
    if n1 <= 0 or n0 <= 0 or x0 == 0:
        return math.nan, math.nan, math.nan
    rr = (x1 / n1) / (x0 / n0)
    a, b, c, d = (x1, n1, x0, n0) if x1 > 0 else (x1 + 0.5, n1 + 1.0, x0 + 0.5, n0 + 1.0)
    se = math.sqrt(1.0 / a - 1.0 / b + 1.0 / c - 1.0 / d)
    z = _z(confidence)
    centre = math.log((a / b) / (c / d))
    return rr, math.exp(centre - z * se), math.exp(centre + z * se)


def _quantiles(values: np.ndarray, qs=(1, 5, 50)) -> dict:
    if len(values) == 0:
        return {f"p{q}": math.nan for q in qs}
    return {f"p{q}": float(np.percentile(values, q, method="inverted_cdf")) for q in qs}


def summarize(table: list, methods: list, confidence: float = 0.95) -> dict:
    """Per-method statistics of a per-encounter ``table`` (rows as :func:`encounter_table` builds).

    Each row needs ``kind``, ``resolvable`` and per method ``<m>.los``, ``<m>.error``,
    ``<m>.min_separation_m``, ``<m>.min_scaled_separation``, ``<m>.arrived_fraction``,
    ``<m>.envelope_violations``, ``<m>.wall_time_s``. ``methods`` must include ``none`` for the
    risk ratio. Returns ``{"methods": {m: {...}}, "unresolvable": ..., ...}`` (see the module
    docstring for the statistics).
    """
    res = np.array([bool(r["resolvable"]) for r in table], bool)
    kind = np.array([r["kind"] for r in table])
    valid = {m: np.array([r[f"{m}.error"] is None and r[f"{m}.los"] in (True, False) for r in table], bool)
             for m in methods}
    los = {m: np.array([bool(r[f"{m}.los"]) if v else False for r, v in zip(table, valid[m])], bool)
           for m in methods}
    out = {}
    ref = REFERENCE_METHOD
    for m in methods:
        ok = valid[m]
        n = int(ok.sum())
        x = int(los[m][ok].sum())
        lo, hi = wilson_interval(x, n, confidence)
        row = {"n": n, "errors": int((~ok).sum()), "los": x, "p_los": x / n if n else math.nan,
               "p_los_ci95": [lo, hi]}
        if ref in valid:
            both = ok & valid[ref]
            x1, x0, nb = int(los[m][both].sum()), int(los[ref][both].sum()), int(both.sum())
            if m == ref:
                rr, rlo, rhi = (1.0, 1.0, 1.0) if x0 > 0 else (math.nan,) * 3
            else:
                rr, rlo, rhi = katz_interval(x1, nb, x0, nb, confidence)
            row.update({"risk_ratio": rr, "risk_ratio_ci95": [rlo, rhi], "risk_ratio_n": nb,
                        "risk_ratio_los": x1, "risk_ratio_los_none": x0})
        okr = ok & res
        nr, xr = int(okr.sum()), int(los[m][okr].sum())
        rlo, rhi = wilson_interval(xr, nr, confidence)
        row.update({"n_resolvable": nr, "unresolvable": n - nr, "los_resolvable": xr,
                    "p_los_resolvable": xr / nr if nr else math.nan, "p_los_resolvable_ci95": [rlo, rhi],
                    "los_unresolvable": int(los[m][ok & ~res].sum())})
        for k in ("pair", "multi"):
            sel = ok & (kind == k)
            row[f"p_los_{k}"] = float(los[m][sel].mean()) if sel.any() else math.nan
            row[f"n_{k}"] = int(sel.sum())
        sep = np.array([r[f"{m}.min_separation_m"] for r, v in zip(table, ok) if v], float)
        scaled = np.array([r[f"{m}.min_scaled_separation"] for r, v in zip(table, ok) if v], float)
        row["closest_approach_m"] = _quantiles(np.where(np.isfinite(sep), sep, np.inf))
        row["closest_approach_m"]["n_co_altitude"] = int(np.isfinite(sep).sum())
        row["closest_approach_scaled"] = _quantiles(np.where(np.isfinite(scaled), scaled, np.inf))
        arr = np.array([r[f"{m}.arrived_fraction"] for r, v in zip(table, ok) if v], float)
        row["arrived_mean"] = float(np.nanmean(arr)) if np.isfinite(arr).any() else math.nan
        row["envelope_violation_encounters"] = int(sum(1 for r, v in zip(table, ok)
                                                       if v and (r[f"{m}.envelope_violations"] or 0) > 0))
        wall = np.array([r[f"{m}.wall_time_s"] for r in table], float)
        row["compute_s"] = float(np.nansum(wall))
        out[m] = row
    return {"methods": out, "n": len(table), "pairs": int((kind == "pair").sum()),
            "multi": int((kind == "multi").sum()), "unresolvable": int((~res).sum()),
            "unresolvable_from_start": int(sum(1 for r in table if not r["resolvable_from_start"])),
            "geometry_errors": int(sum(1 for r in table if r.get("geometry_error")))}


def rejection_summary(encs: list, model: EncounterModel, template: Scenario) -> dict:
    """The draws the sampler rejected for ``encs`` (``summary.json``'s ``rejected_draws``).

    ``total`` rejected draws, ``by_reason`` (each draw under the first reason of
    :data:`REJECTION_REASONS` it fails), ``encounters_redrawn`` (encounters whose first draw was
    rejected), ``draws`` (all draws made), the margins ``zone_margin_m`` (horizontal, vertical)
    and ``sensing_range_m`` the rule used (:func:`start_rejection`).
    """
    by = {r: int(sum(e.rejected.get(r, 0) for e in encs)) for r in REJECTION_REASONS}
    total = sum(by.values())
    f = model.start_margin_factor
    return {"total": total, "by_reason": by, "encounters_redrawn": int(sum(1 for e in encs if e.rejected)),
            "draws": len(encs) + total,
            "zone_margin_m": [f * template.protection_radius, f * template.protection_height],
            "sensing_range_m": template.field_params.sensing_range}


# --------------------------------------------------------------------------------------------
# outputs
def encounter_table(encs: list, records: dict, methods: list, seed: int) -> list:
    """Rows of ``encounters.csv`` from the stored ``records`` (keyed like the store)."""
    rows = []
    for enc in encs:
        g = records[(enc.name, enc.digest, GEOMETRY, seed)].metrics
        row = {"encounter": enc.index, "kind": enc.kind, "uav_count": enc.count, "t_cpa_s": enc.t_cpa,
               "t_max_s": enc.t_max, "crossing_angle_deg": enc.crossing_angle_deg,
               "horizontal_miss_m": enc.horizontal_miss, "vertical_miss_m": enc.vertical_miss,
               "vertical_rate_max_abs": g["vertical_rate_max_abs"], "calibration_shift_m": g["calibration_shift_m"],
               "resolvable": bool(g["resolvable"]), "escape": g["escape"],
               "resolvable_from_start": bool(g["resolvable_from_start"]), "escape_from_start": g["escape_from_start"],
               "geometry_error": g.get("error"), "rejected_draws": sum(enc.rejected.values()),
               "digest": enc.digest}
        for m in methods:
            rec = records.get((enc.name, enc.digest, m, seed))
            mm = rec.metrics if rec is not None else _error_metrics("not run")
            for k in METHOD_KEYS:
                row[f"{m}.{k}"] = mm.get(k, math.nan)
        rows.append(row)
    return rows


def _fmt(x, digits=4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "inf" if isinstance(x, float) and x == math.inf else "n/a"
    return f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def summary_markdown(summary: dict) -> str:
    """``summary.md``: the study's table and its definitions."""
    lines = [f"# Encounter study: {summary['n']} encounters, seed {summary['seed']}", "",
             f"{summary['pairs']} pairwise and {summary['multi']} multi-UAV encounters. "
             f"Not resolvable by any manoeuvre of the tested family, checked in continuous time "
             f"(escapes starting at first sensing): **{summary['unresolvable']}**; "
             f"with the family flown from t = 0: {summary['unresolvable_from_start']}. "
             f"Geometry errors: {summary['geometry_errors']}.", ""]
    rej = summary.get("rejected_draws")
    if rej:
        by = rej["by_reason"]
        zh, zv = rej["zone_margin_m"]
        lines += [f"Rejected draws (redrawn, same seed -> same encounters): {rej['total']} of {rej['draws']} "
                  f"({rej['encounters_redrawn']} encounters redrawn): {by.get('start_in_zone_margin', 0)} started "
                  f"with a pair inside the protection zone or within {zh:g} m horizontally and {zv:g} m vertically "
                  f"of it; {by.get('start_within_sensing_range', 0)} had a time to CPA shorter than the time from "
                  f"first sensing (a pair within the {rej['sensing_range_m']:g} m sensing range at t = 0). "
                  "Each draw counts under the first reason it fails; a redraw keeps the kind (pair or multi).", ""]
    lines += [
             "| method | n | errors | LoS | P(LoS) [95 % Wilson] | risk ratio vs none [95 % Katz] | "
             "P(LoS) resolvable | LoS unresolvable | closest approach p1 / p5 / p50 [m] | scaled p1 / p5 / p50 | "
             "arrived | compute [s] |",
             "| --- | ---: | ---: | ---: | --- | --- | --- | ---: | --- | --- | ---: | ---: |"]
    for m, r in summary["methods"].items():
        ca, cs = r["closest_approach_m"], r["closest_approach_scaled"]
        rr_lo, rr_hi = r.get("risk_ratio_ci95", (math.nan, math.nan))
        lines.append(
            f"| {m} | {r['n']} | {r['errors']} | {r['los']} | {_fmt(r['p_los'])} "
            f"[{_fmt(r['p_los_ci95'][0])}, {_fmt(r['p_los_ci95'][1])}] | {_fmt(r.get('risk_ratio', math.nan), 3)} "
            f"[{_fmt(rr_lo, 3)}, {_fmt(rr_hi, 3)}] | "
            f"{_fmt(r['p_los_resolvable'])} ({r['los_resolvable']}/{r['n_resolvable']}) | {r['los_unresolvable']} | "
            f"{_fmt(ca['p1'], 2)} / {_fmt(ca['p5'], 2)} / {_fmt(ca['p50'], 2)} | "
            f"{_fmt(cs['p1'], 2)} / {_fmt(cs['p5'], 2)} / {_fmt(cs['p50'], 2)} | {_fmt(r['arrived_mean'], 3)} | "
            f"{_fmt(r['compute_s'], 1)} |")
    zone = summary["scenario"]
    lines += ["", "Definitions: LoS = horizontal distance < r_pr and vertical < h_pr at any time, judged in "
              "continuous time inside every simulation step, the same function for none and every method "
              f"(r_pr = {zone['protection_radius']} m, h_pr = {zone['protection_height']} m). "
              "Risk ratio = P(LoS | method) / P(LoS | none) on the encounters both flew without error. "
              "Closest approach: smallest horizontal distance while vertically within h_pr (inf: never), "
              "scaled: smallest spheroidal distance / r_pr, both in continuous time. Resolvable: some manoeuvre "
              "of the tested family (turns of 0, +-45, +-90 deg and/or climbs or descents of 2 h_pr from first "
              "sensing, on the vehicle model) keeps every pair out of LoS, checked in continuous time "
              "(comparisons/encounters.py); the others are not resolvable by any manoeuvre of that family, "
              "which does not prove that no escape exists. "
              f"Wall time of this call: {summary['wall_time_s']:.1f} s.", ""]
    return "\n".join(lines)


def histogram_figure(table: list, methods: list, r_pr: float):
    """Histograms of the closest approach per method (Agg figure; no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    top = 8.0
    for m in methods:
        sep = np.array([r[f"{m}.min_separation_m"] for r in table if r[f"{m}.error"] is None], float)
        sc = np.array([r[f"{m}.min_scaled_separation"] for r in table if r[f"{m}.error"] is None], float)
        sep, sc = sep[np.isfinite(sep)], sc[np.isfinite(sc)]
        axes[0].hist(np.minimum(sep, top * r_pr), bins=np.linspace(0.0, top * r_pr, 49), histtype="step",
                     label=f"{m} ({len(sep)})")
        axes[1].hist(np.minimum(sc, top), bins=np.linspace(0.0, top, 49), histtype="step", label=m)
    axes[0].axvline(r_pr, color="k", ls="--", lw=0.8)
    axes[1].axvline(1.0, color="k", ls="--", lw=0.8)
    axes[0].set_xlabel(f"closest approach, horizontal while |dh| < h_pr [m] (last bin: >= {top * r_pr:g})")
    axes[1].set_xlabel(f"closest approach, spheroidal / r_pr (last bin: >= {top:g})")
    for ax in axes:
        ax.set_ylabel("encounters")
        ax.legend(fontsize=8)
    axes[0].set_title(f"{len(table)} encounters (co-altitude ones counted in the legend)")
    return fig


# --------------------------------------------------------------------------------------------
def run_encounters(n: int, methods: list[str], seed: int, out: Path, workers: int = 2,
                   progress: bool = True, force: bool = False, rerun_errors: bool = False) -> dict:
    """Run the encounter study and write its files (``fieldctl encounters``).

    Parameters
    ----------
    n : int
        Number of encounters (ids 0 ... n - 1; encounter i is the same for every n).
    methods : list of str
        Registered method names (one or several; any registered name, decentralized ones fly in
        chunks, centralized ones one encounter at a time). ``none`` is always added first as the
        reference of the risk ratio.
    seed : int
        Seeds the sampling (encounter i uses ``default_rng([seed, i])``) and every run.
    out : Path
        The study directory: ``encounters.sqlite`` (store of record; a second call resumes and
        reuses every row stored by the same code, see Notes), ``encounters.csv``,
        ``summary.json``, ``summary.md``, ``closest_approach.png`` (written atomically).
    workers : int
        Processes (spawn pool); 1 runs in this process.
    progress : bool
        tqdm progress bars on stderr.
    force : bool
        Recompute every row, even those stored under the current fingerprint (``--force``).
    rerun_errors : bool
        Recompute the stored rows of the current fingerprint that ended in error
        (``--rerun-errors``); a method row skipped for a geometry error is one of them.

    Returns
    -------
    dict
        The summary (``summary.json``): ``methods`` maps each method to its ``n``, ``errors``,
        ``los``, ``p_los``, ``p_los_ci95``, ``risk_ratio``, ``risk_ratio_ci95``, ``n_resolvable``,
        ``p_los_resolvable`` (and its interval), ``los_unresolvable``, ``p_los_pair``,
        ``p_los_multi``, ``closest_approach_m`` and ``closest_approach_scaled`` (p1, p5, p50),
        ``arrived_mean``, ``envelope_violation_encounters``, ``compute_s``; top level ``n``,
        ``pairs``, ``multi``, ``unresolvable`` (not resolvable by any manoeuvre of the tested family,
        checked in continuous time), ``unresolvable_from_start``, ``geometry_errors``,
        ``rejected_draws`` (:func:`rejection_summary`: the sampler's rejected draws per reason),
        ``fingerprints`` (kind -> :func:`study_fingerprint` of this call's rows), the model, the
        scenario's envelope, versions, machine and wall time.

    Raises
    ------
    EncounterError
        A bad ``n``, ``seed`` or ``workers``; :class:`comparisons.methods.UnknownMethodError` for
        an unknown method (both before anything is written).

    Notes
    -----
    A row (an encounter's geometry, or one method on one encounter) is identified by the
    encounter's name and digest, its kind and the seed, and the code that computed it by its
    :func:`study_fingerprint`. A second call reuses a stored row only when both match, and says
    on stderr how many it reuses; a row of another fingerprint (the method, the simulator, the
    metrics, the study's own code or a package changed since), or of none (a store of a study
    that did not fingerprint its rows, or a migrated schema-1 store), is recomputed, and stderr
    says how many and what changed. A row that ended in error is reused like the others unless
    ``rerun_errors``. Rows of other fingerprints are kept in the store; the outputs hold this
    call's.
    """
    return run_study(n, methods, seed, out, workers=workers, progress=progress, force=force,
                     rerun_errors=rerun_errors)


def run_study(n: int, methods: list[str], seed: int, out: Path, workers: int = 2, progress: bool = True,
              model: EncounterModel | None = None, template: Scenario | None = None, force: bool = False,
              rerun_errors: bool = False) -> dict:
    """:func:`run_encounters` with a chosen :class:`EncounterModel` and scenario template."""
    start_wall = time.perf_counter()
    for name, value, lo in (("n", n, 1), ("seed", seed, 0), ("workers", workers, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise EncounterError(f"{name}: must be a whole number >= {lo}, got {value!r}")
    if not methods:
        raise EncounterError("methods: must name at least one method")
    methods = list(dict.fromkeys([REFERENCE_METHOD, *methods]))
    for m in methods:
        get_method(m)
    model = model or EncounterModel()
    template = template or encounter_template(model.dt)
    template = replace(template, simulation=replace(template.simulation, dt=model.dt, log_every=1))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    context = context_digest(model, template)
    encs = [sample_encounter(model, template, seed, i, context) for i in range(n)]
    rejections = rejection_summary(encs, model, template)
    prints = {k: study_fingerprint(template, k) for k in (GEOMETRY, *methods)}

    store_path = out / STORE_NAME
    with ResultStore(store_path) as store:
        if store.migrated_rows:
            _runner.notice(f"{store_path}: migrated from store schema 1; its {store.migrated_rows} stored rows "
                            "have no fingerprint and are never reused")
        keys = [(e.name, e.digest, k, seed) for k in (GEOMETRY, *methods) for e in encs]
        pending, chosen = _runner.plan_reuse(keys, lambda key: prints[key[2]], store.stored_fingerprints(), force,
                                             rerun_errors, store_path, noun="rows", match="encounter, kind, seed")
        mismatched = []

        def insert(record: RunRecord) -> None:
            store.insert(record, replace=force or rerun_errors)
            chosen[record.key] = record.store_key
            if record.fingerprint != prints[record.method][0]:
                mismatched.append(record.key)

        def chosen_records() -> dict:
            by_row = {r.store_key: r for r in store.records() if r.seed == seed}
            return {k: by_row[sk] for k, sk in chosen.items() if sk in by_row}

        def run_phase(tasks, desc):
            if not tasks:
                return
            bar = None
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=sum(len(t.encounters) for t in tasks), file=sys.stderr, desc=desc,
                           unit="enc", dynamic_ncols=True)

            def sink(result):
                kind, rows, fp, parts = result
                for enc, metrics in rows:
                    insert(RunRecord(enc.name, enc.digest, kind, seed, metrics,
                                     provenance() | {"fingerprint_parts": parts}, fp))
                if bar is not None:
                    bar.update(len(rows))
                    bar.set_postfix_str(kind, refresh=False)

            try:
                _run_tasks(tasks, workers, sink)
            finally:
                if bar is not None:
                    bar.close()

        geo_pending = [e for e in encs if (e.name, e.digest, GEOMETRY, seed) in pending]
        t_phase = time.perf_counter()
        run_phase([_Task(GEOMETRY, c, [None] * len(c), seed, model, template, prints[GEOMETRY][0])
                   for c in _chunks(geo_pending, model.chunk_size)], "geometry")
        records = chosen_records()
        geo = {e.index: records[(e.name, e.digest, GEOMETRY, seed)].metrics for e in encs}
        geometry_wall = time.perf_counter() - t_phase

        tasks = []
        per_method = {}
        for m in methods:
            todo = [e for e in encs if (e.name, e.digest, m, seed) in pending]
            flyable = [e for e in todo if geo[e.index].get("error") is None]
            per_method[m] = [e for e in todo if geo[e.index].get("error") is not None]
            for c in _chunks(flyable, model.chunk_size):
                tasks.append(_Task(m, c, [np.array(geo[e.index]["shift"], float) for e in c], seed, model, template,
                                   prints[m][0]))
        # methods interleaved chunk by chunk, so a killed study has every method on the early chunks
        tasks.sort(key=lambda t: (min(e.t_max for e in t.encounters), methods.index(t.kind)))
        for m, skipped in per_method.items():
            for e in skipped:
                insert(RunRecord(e.name, e.digest, m, seed, _error_metrics(f"geometry: {geo[e.index]['error']}"),
                                 provenance() | {"fingerprint_parts": prints[m][1]}, prints[m][0]))
        t_phase = time.perf_counter()
        run_phase(tasks, "runs")
        runs_wall = time.perf_counter() - t_phase
        records = chosen_records()
        if mismatched:
            _runner.notice(f"{store_path}: {len(mismatched)} rows were computed by code whose fingerprint differs "
                            "from this process's (a source file changed during the study, or a worker runs other "
                            "code); they are stored under the worker's fingerprint and used, and the next call "
                            "recomputes them")

    table = encounter_table(encs, records, methods, seed)
    columns = list(GEOMETRY_COLUMNS) + [f"{m}.{k}" for m in methods for k in METHOD_KEYS]
    write_csv_atomic(out / CSV_NAME, columns, table)
    summary = summarize(table, methods)
    summary.update({
        "seed": seed, "method_names": methods, "model": dataclasses.asdict(model), "rejected_draws": rejections,
        "scenario": {"protection_radius": template.protection_radius,
                     "protection_height": template.protection_height,
                     "v_min": template.envelope.v_min, "v_max": template.envelope.v_max,
                     "bank_max_deg": template.envelope.bank_max_deg, "cruise_speed": cruise_speed(template),
                     "sensing_range": template.field_params.sensing_range,
                     "vertical_rate_limits_sampled": list(holdable_vertical_rates(template, model))},
        "wall_time_s": time.perf_counter() - start_wall, "workers": workers,
        "timing": {"geometry_wall_s": geometry_wall, "geometry_pending": len(geo_pending), "runs_wall_s": runs_wall,
                   "runs_pending": sum(len(t.encounters) for t in tasks),
                   "geometry_compute_s": float(np.nansum([geo[e.index].get("wall_time_s", math.nan) for e in encs]))},
        "fingerprints": {k: fp for k, (fp, _) in prints.items()},
        "versions": software_versions(), "machine": machine_info(),
        "finished_at": provenance()["finished_at"],
    })
    atomic_write_text(out / SUMMARY_JSON, json.dumps(json_safe(summary), indent=2, allow_nan=False) + "\n")
    atomic_write_text(out / SUMMARY_MD, summary_markdown(summary))
    from fieldctl.plots import save_figure
    save_figure(histogram_figure(table, methods, template.protection_radius), out / HISTOGRAM_NAME)
    return summary


__all__ = ["run_encounters", "run_study", "EncounterModel", "Encounter", "EncounterError", "encounter_template",
           "sample_encounter", "context_digest", "back_project", "encounter_scenario", "batch_scenario", "split_log",
           "calibrate",
           "escape_combos", "escape_search", "encounter_metrics", "fly_encounters", "wilson_interval",
           "katz_interval", "summarize", "encounter_table", "holdable_vertical_rates", "nominal_pair_geometry",
           "cell_spacing", "isolation_margin", "METHOD_KEYS", "GEOMETRY_COLUMNS", "start_rejection",
           "rejection_summary", "pair_track_approach", "REJECTION_REASONS", "study_fingerprint", "STUDY_MODULES"]
