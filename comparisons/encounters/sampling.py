"""The encounter model and its sampler: :class:`EncounterModel`, :class:`Encounter`, the draws.

The model's settings and their checks, the scenario template every encounter is flown in, the
vertical rates the vehicle can hold, the sampled encounter itself, the per-pair geometry of
straight tracks, the start checks that reject a draw (:func:`start_rejection`), the seeded
sampler with its redraws (:func:`sample_encounter`) and the content digests that key the store,
with :class:`EncounterError` and the name of the geometry rows (:data:`GEOMETRY`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

from fieldctl.autopilot import AutopilotGains
from fieldctl.errors import UserError
from fieldctl.field import FieldParams
from fieldctl.guidance import cruise_speed
from fieldctl.scenario import Jitter, Scenario, SimulationSettings, UAVSpec
from fieldctl.vehicle import G0, FixedWing, wrap_angle


GEOMETRY = "geometry"
"""Method column of the per-encounter geometry rows in the store (not a registered method name)."""


class EncounterError(UserError):
    """A bad argument of the encounter study; the message names it and the allowed values."""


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
