"""``mvp``: state-based conflict detection and Modified Voltage Potential resolution (BlueSky).

The geometric baseline (docs/design.md, "Baselines"), after the open BlueSky air-traffic simulator
(TUDelft-CNS-ATM/bluesky: ``bluesky/traffic/asas/statebased.py`` for the detection,
``bluesky/traffic/asas/mvp.py`` for the resolution, ``bluesky/traffic/asas/resolution.py`` for
the return to the route; docs/references.md, "BlueSky"), re-implemented on edge arrays and scaled to
small fixed-wing UAVs.

Each detection cycle, for every sensed pair in conflict (:func:`comparisons.conflicts.detect_conflicts`
on the simulator's sensing edges, with the ownship's own state estimate, its row of
``view.state``, and the intruder's state as heard on the edge, ``view.neighbours.heard``, used as
received, without dead reckoning by the message's age, as BlueSky uses its surveillance picture;
nothing else):

* miss vector at the closest point of approach ``m = d + dv t_cpa`` (intruder relative to the
  ownship), horizontal length ``m_h``; the ownship moves against it;
* head-on guard: when ``m_h`` is (almost) zero, ``m`` is replaced by a short vector perpendicular
  to the line of sight, on the side that makes **both** UAVs turn right (ICAO rules of the air
  for a head-on approach). BlueSky's guard (``dabsH <= 10 m``) puts it on the other side, so both
  turn left; either is consistent, ours matches the safety filter's convention
  (docs/design.md, "The safety filter");
* horizontal change (full, for each UAV of the pair, as BlueSky does it):
  ``(R'/c - m_h) m / (|t_cpa| m_h)`` with the tangent correction
  ``c = cos(asin(R'/|d|) - asin(m_h/|d|))`` while the intruder is outside the resolution zone
  ``R' = margin R``, and ``(R' - m_h) m / (|t_cpa| m_h)`` inside it;
* vertical change: the missing height ``H' - |dh_cpa|`` (``dh_cpa`` the vertical separation
  predicted at the CPA) spread over the time to the conflict's entry ``t_in``, **halved**
  because both UAVs act, away from the intruder (a deterministic tie-break when level: the UAV
  with the lower index climbs). This replaces BlueSky's vertical branch, which for two level
  aircraft (zero relative vertical speed) sends both in the same direction and so separates
  nobody; the rest of the vertical logic (time to solve = time to the loss of separation, the
  halving) is BlueSky's;
* the changes are summed over the intruders, added to the UAV's *current* velocity, and the
  result is capped to the envelope: horizontal speed into ``[v_min, v_max]``, vertical speed into
  ``[-descent_rate_max, climb_rate_max]``.

A UAV keeps its last resolution command while any of its resolution pairs is still before its
CPA, in horizontal loss of separation, or "bouncing" (tracks within 30 degrees and closer than
R'), and returns to the goal command (:func:`fieldctl.guidance.goal_velocity`) once every pair is
past CPA and clear (BlueSky's ``resumenav``; "past CPA" is ``d . dv >= 0``, where BlueSky has
``> 0``, so that a pair without relative motion outside the zone is released instead of held for
ever). A pair whose intruder is no longer sensed is
dropped, as BlueSky drops a deleted aircraft.

Scaling to the UAV scale
------------------------
BlueSky's defaults (R = 5 NM, H = 1000 ft, look-ahead 300 s, detection every 1 s) are for
airliners. Here the zone is the scenario's protection zone (r_pr = h_pr = 3 m by default) and
the speeds are 10-25 m/s. The defaults of :class:`MVPOptions`:

* ``lookahead = 10 s``: several times the 2-3 s a UAV needs to displace its track by R' in a
  full-bank turn plus the autopilot's lag, and inside the 10-20 s band that keeps false alarms
  of a 300 s look-ahead (which would see 100 R ahead) out; the sensing range further limits what
  is seen (at 80 m and a 30 m/s closure a head-on pair is first seen 2.7 s before CPA);
* ``detection_interval = 0`` (every simulation step, 0.05 s): BlueSky's 1 s cycle is 0.03 R of
  airliner travel, which at 15 m/s and R = 3 m corresponds to a few milliseconds, so the
  simulator's step is the nearest faithful rate;
* ``resolution_margin = vertical_margin = 1.05`` (BlueSky's factors; docs/references.md, "BlueSky");
* ``min_solve_time``: BlueSky divides by ``|t_cpa|`` unguarded; we floor it at the step ``dt``;
* ``resolution = "horizontal"``: BlueSky's default (``RMETHH``, heading and speed); ``"combined"``
  adds the vertical change (3-D MVP) and ``"vertical"`` keeps the current track and speed and
  resolves by vertical speed only (``RMETHV``).

Each is overridable from the scenario's ``[methods.mvp]`` table.

Obstacles (our extension)
-------------------------
BlueSky's MVP resolves aircraft-aircraft conflicts only; area avoidance is a separate module
there. So that the baseline does not fly through buildings, each *sensed* obstacle is treated
as one more intruder that holds its velocity (0 for a static obstacle, the track velocity of a
manned aircraft, :func:`fieldctl.obstacles.is_manned`), with the zone radius ``r_ob + r_pr`` and
full responsibility (the obstacle does not move out of the way, so nothing is halved):

* the obstacle is reduced to a vertical disc at the UAV's altitude (:func:`sensed_obstacle_discs`):
  a cylinder by its centre and radius, a prism by its vertex centroid and circumscribed radius
  (conservative), a sphere by its widest cross-section within ``h +/- h_pr``; an obstacle whose
  top is below ``h - h_pr`` or whose base is above ``h + h_pr`` is ignored;
* it is sensed within the scenario's ``sensing_range`` of its boundary (a moving one from
  ``sensing_range + |v| * 10 s``, as the field controller senses it);
* the horizontal conflict test and the MVP push-out are those of a UAV intruder
  (:func:`mvp_velocity_changes`, with ``R' = resolution_margin * (r_ob + r_pr)``), so the
  predicted miss vector is moved out of the enlarged zone; the change is horizontal only (a
  building is not climbed over), also in the ``"vertical"`` mode, where an area cannot be left
  by vertical speed alone;
* a UAV stays in resolution for an obstacle until past its CPA and outside R' (``resumenav``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from fieldctl.guidance import goal_velocity
from fieldctl.obstacles import is_manned, obstacle_distances
from fieldctl.scenario.options import check_options, number, one_of, options_from_table
from fieldctl.vehicle import CHI, wrap_angle, velocity_vectors

from ..conflicts import ZERO_SPEED, ConflictSet, detect_conflicts, pair_keys
from . import register

RESOLUTION_MODES = ("horizontal", "combined", "vertical")
BOUNCE_TRACK_DIFF = math.radians(30.0)
"""BlueSky's bouncing-conflict test: tracks within 30 degrees of each other."""


@dataclass(frozen=True)
class MVPOptions:
    """Options of the ``mvp`` baseline (scenario table ``[methods.mvp]``); see the module docstring.

    Attributes
    ----------
    lookahead : float
        Look-ahead time of the conflict detection [s], in (0, 600].
    resolution_margin : float
        Horizontal resolution factor (BlueSky ``RFACH``): resolve to ``R' = margin * r_pr``, in [1, 3].
    vertical_margin : float
        Vertical resolution factor (BlueSky ``RFACV``): ``H' = margin * h_pr``, in [1, 3].
    resolution : {"horizontal", "combined", "vertical"}
        Which components of the MVP vector are flown.
    detection_interval : float
        Seconds between detection cycles, in [0, 10]; 0 means every simulation step. Between
        cycles the last commands are held.
    min_solve_time : float or None
        Floor on ``|t_cpa|`` and on the vertical time to solve [s], in (0, 10]; ``None`` uses the
        simulation step.
    headon_guard : float
        Miss distance, as a fraction of R', below which the head-on guard sets the turn side,
        in (0, 0.5]; BlueSky's 10 m against 5 NM is about 1e-3.
    """

    lookahead: float = 10.0
    resolution_margin: float = 1.05
    vertical_margin: float = 1.05
    resolution: str = "horizontal"
    detection_interval: float = 0.0
    min_solve_time: float | None = None
    headon_guard: float = 1e-3

    OPTION_RULES: ClassVar[dict] = {
        "lookahead": number(0.0, 600.0, lo_open=True, unit="s"), "resolution_margin": number(1.0, 3.0),
        "vertical_margin": number(1.0, 3.0), "resolution": one_of(*RESOLUTION_MODES),
        "detection_interval": number(0.0, 10.0, unit="s"),
        "min_solve_time": number(0.0, 10.0, lo_open=True, optional=True, unit="s"),
        "headon_guard": number(0.0, 0.5, lo_open=True)}

    def __post_init__(self):
        check_options(self, "methods.mvp")

    @classmethod
    def from_scenario(cls, scenario) -> "MVPOptions":
        """The options of ``scenario.methods["mvp"]``; a bad key or value raises :class:`ScenarioError`."""
        return options_from_table(cls, scenario.methods.get("mvp"), "methods.mvp")


def envelope_limits(scenario):
    """(v_min, v_max, climb_rate_max, descent_rate_max) a baseline caps its commands to.

    For the particle the band is ``[0, speed_max]`` and the vertical rates are ``speed_max``.
    """
    if scenario.vehicle == "particle":
        s = scenario.particle.speed_max
        return 0.0, s, s, s
    e = scenario.envelope
    return e.v_min, e.v_max, e.climb_rate_max, e.descent_rate_max


def mvp_velocity_changes(conf: ConflictSet, resolution_margin: float = 1.05, vertical_margin: float = 1.05,
                         min_solve_time: float = 0.05, headon_guard: float = 1e-3) -> np.ndarray:
    """The ownship's velocity change (E, 3) for each conflict pair of ``conf`` (BlueSky ``MVP``).

    Parameters
    ----------
    conf : ConflictSet
        The pairs to resolve (normally ``cs.select(cs.conflict)``); ``src`` is the ownship. Its
        ``radius`` may be an (E,) array, one zone per pair (the obstacle discs).
    resolution_margin, vertical_margin : float
        R' = margin R and H' = margin H.
    min_solve_time : float
        Floor on ``|t_cpa|`` and the vertical time to solve [s].
    headon_guard : float
        Fraction of R' below which the miss distance is replaced by the head-on guard vector.

    Returns
    -------
    ndarray, (E, 3)
        Horizontal part: minus the MVP vector ``(R'/c - m_h) m / (|t_cpa| m_h)`` (or
        ``(R' - m_h) ...`` inside R'), in full. Vertical part: half the missing height over the
        time to the loss of separation, away from the intruder. See the module docstring.
    """
    e = conf.count
    out = np.zeros((e, 3))
    if e == 0:
        return out
    r_res = resolution_margin * conf.radius
    h_res = vertical_margin * conf.height
    d = conf.rel_pos
    dist = conf.dist
    m = conf.miss_vector
    m_h = np.hypot(m[:, 0], m[:, 1])

    # Head-on guard: the ownship turns right of the line of sight, so m points to its left.
    # A pair stacked exactly on top of each other has no line of sight: take +/- x by index.
    eps = headon_guard * r_res
    los_dir = np.where(dist[:, None] > 1e-9, d / np.maximum(dist, 1e-9)[:, None],
                       np.where((conf.src < conf.dst)[:, None], [[1.0, 0.0]], [[-1.0, 0.0]]))
    left = np.stack((-los_dir[:, 1], los_dir[:, 0]), axis=1)
    guard = m_h <= eps
    m = np.where(guard[:, None], (eps[:, None] if np.ndim(eps) else eps) * left, m)
    m_h = np.where(guard, eps, m_h)

    t_abs = np.maximum(np.abs(conf.t_cpa), min_solve_time)
    outside = (r_res < dist) & (m_h < dist)
    safe_dist = np.maximum(dist, 1e-9)
    corr = np.cos(np.arcsin(np.clip(r_res / safe_dist, 0.0, 1.0)) - np.arcsin(np.clip(m_h / safe_dist, 0.0, 1.0)))
    gain = np.where(outside, r_res / np.maximum(corr, 1e-9) - m_h, r_res - m_h)
    out[:, :2] = -(gain / (t_abs * m_h))[:, None] * m

    dz = conf.dh + conf.dvs * np.maximum(conf.t_cpa, 0.0)  # intruder above (+) or below (-) at CPA
    missing = np.maximum(h_res - np.abs(dz), 0.0)
    tie = np.abs(dz) < 1e-9
    away = np.where(tie, np.where(conf.src < conf.dst, 1.0, -1.0), -np.sign(dz))
    t_in = np.where(np.isfinite(conf.t_in), conf.t_in, 0.0)
    t_solve = np.maximum(t_in, min_solve_time)
    out[:, 2] = 0.5 * away * missing / t_solve
    return out


MOVING_OBSTACLE_LOOKAHEAD_S = 10.0
"""A moving obstacle is sensed from ``sensing_range + |v| *`` this [s] (as the field controller does)."""


@dataclass(frozen=True)
class ObstacleDiscs:
    """The sensed obstacles as horizontal discs, one entry per (UAV, obstacle) pair.

    Attributes
    ----------
    src, obstacle : ndarray of int, (E,)
        UAV index and obstacle index (into the obstacle tuple) of each pair.
    rel_pos : ndarray, (E, 2)
        Disc centre minus the UAV's horizontal position [m].
    velocity : ndarray, (E, 2)
        Horizontal velocity of the obstacle [m/s] (0 for a static one).
    radius : ndarray, (E,)
        Radius of the disc at the UAV's altitude band [m] (without the protection radius).
    manned : ndarray of bool, (E,)
        The obstacle is a non-cooperative manned aircraft.
    """

    src: np.ndarray
    obstacle: np.ndarray
    rel_pos: np.ndarray
    velocity: np.ndarray
    radius: np.ndarray
    manned: np.ndarray

    @property
    def count(self) -> int:
        return len(self.src)


def sensed_obstacle_discs(obstacles, positions, t: float, sensing_range: float, height: float,
                          lookahead: float = MOVING_OBSTACLE_LOOKAHEAD_S) -> ObstacleDiscs:
    """The obstacles each UAV senses, reduced to discs at its altitude (shared by ``mvp`` and ``orca``).

    Parameters
    ----------
    obstacles : sequence of Cylinder, Sphere or Prism
    positions : ndarray, (N, 3)
        UAV positions (x, y, h) [m].
    t : float
        Time [s]; moving obstacles are taken where they are at ``t``.
    sensing_range : float
        A static obstacle is sensed when its boundary (:func:`fieldctl.obstacles.obstacle_distances`)
        is within this [m]; a moving one within ``sensing_range + |v| * lookahead``.
    height : float
        The protection height h_pr [m]: the UAV's altitude band is ``h +/- h_pr``.

    Returns
    -------
    ObstacleDiscs
        A cylinder is its centre and radius; a prism its vertex centroid and circumscribed radius
        (a conservative disc instead of RVO2's polygon edges); a sphere its widest cross-section
        within the altitude band, ``sqrt(R^2 - g^2)`` with ``g = max(|h - z_c| - h_pr, 0)``. Obstacles
        wholly above or below the band are left out.
    """
    pos = np.asarray(positions, float)
    n, k = len(pos), len(obstacles)
    empty = ObstacleDiscs(np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros((0, 2)), np.zeros((0, 2)),
                          np.zeros(0), np.zeros(0, bool))
    if n == 0 or k == 0:
        return empty
    dist, _ = obstacle_distances(obstacles, pos, t)
    h = pos[:, 2]
    parts = []
    for j, ob in enumerate(obstacles):
        vel = np.zeros(2)
        vel[:] = np.asarray(ob.velocity, float)[:2]
        speed = float(np.linalg.norm(np.asarray(ob.velocity, float)))
        reach = sensing_range + speed * lookahead if speed > 0.0 else sensing_range
        centre = ob.center_at(t)
        if ob.kind == "sphere":
            gap = np.maximum(np.abs(h - centre[2]) - height, 0.0)
            in_band = gap < ob.radius
            radius = np.sqrt(np.maximum(ob.radius**2 - gap**2, 0.0))
        else:
            in_band = (ob.height >= h - height) & (ob.base <= h + height)
            radius = np.full(n, float(ob.radius))
        rows = np.flatnonzero(in_band & (dist[:, j] <= reach))
        if rows.size:
            parts.append((rows, np.full(rows.size, j, np.intp), centre[None, :2] - pos[rows, :2],
                          np.repeat(vel[None, :], rows.size, axis=0), radius[rows],
                          np.full(rows.size, is_manned(ob))))
    if not parts:
        return empty
    return ObstacleDiscs(*(np.concatenate(c) for c in zip(*parts)))


def obstacle_conflicts(discs: ObstacleDiscs, velocities, protection_radius: float, height: float,
                       lookahead: float) -> ConflictSet:
    """Horizontal state-based detection of the UAVs against their sensed obstacle discs.

    As :func:`comparisons.conflicts.detect_conflicts` with the obstacle as an intruder that holds
    its velocity, the zone radius ``r_ob + r_pr`` per pair (``ConflictSet.radius`` is then an
    (E,) array) and no vertical window (the altitude band was applied when sensing): a conflict
    when the projected horizontal track enters the zone before ``lookahead`` and leaves it after
    now. ``dst`` holds the obstacle index.
    """
    vel = np.asarray(velocities, float)
    d = discs.rel_pos
    dv = discs.velocity - vel[discs.src, :2]
    zone = discs.radius + protection_radius
    dv2 = np.einsum("ij,ij->i", dv, dv)
    dist2 = np.einsum("ij,ij->i", d, d)
    moving = dv2 > ZERO_SPEED**2
    dv2_safe = np.where(moving, dv2, 1.0)
    t_cpa = np.where(moving, -np.einsum("ij,ij->i", d, dv) / dv2_safe, 0.0)
    d_cpa2 = np.where(moving, np.maximum(dist2 - t_cpa**2 * dv2, 0.0), dist2)
    hor = d_cpa2 < zone**2
    half = np.sqrt(np.maximum(zone**2 - d_cpa2, 0.0)) / np.sqrt(dv2_safe)
    t_in = np.where(hor, np.where(moving, t_cpa - half, -np.inf), np.inf)
    t_out = np.where(hor, np.where(moving, t_cpa + half, np.inf), -np.inf)
    dist = np.sqrt(dist2)
    conflict = hor & (t_out > 0.0) & (t_in < lookahead)
    e = discs.count
    return ConflictSet(src=discs.src, dst=discs.obstacle, conflict=conflict, los=dist < zone, t_cpa=t_cpa,
                       d_cpa=np.sqrt(d_cpa2), t_in=t_in, t_out=t_out, dist=dist, rel_pos=d, rel_vel=dv,
                       dh=np.zeros(e), dvs=np.zeros(e), radius=zone, height=float(height),
                       lookahead=float(lookahead))


def cap_velocity(vel: np.ndarray, v_min: float, v_max: float, climb: float, descent: float) -> np.ndarray:
    """Cap horizontal speed into ``[v_min, v_max]`` (keeping the track) and vertical speed into the rates."""
    out = vel.copy()
    gs = np.hypot(vel[:, 0], vel[:, 1])
    gs_c = np.clip(gs, v_min, v_max)
    scale = np.where(gs > 1e-9, gs_c / np.maximum(gs, 1e-9), 1.0)
    out[:, 0] *= scale
    out[:, 1] *= scale
    out[:, 2] = np.clip(vel[:, 2], -descent, climb)
    return out


class MVPController:
    """The ``mvp`` controller: BlueSky's detection, MVP resolution and return to the goal command.

    State kept between steps (arrays over UAVs, and the resolution pairs as int64 keys): the
    held resolution command, whether each UAV follows it, and the pairs that are resolved but
    not yet past their CPA. Counters in :attr:`stats` (conflict pair-steps, UAV-steps in
    resolution) let a report say how busy the method was.

    Parameters
    ----------
    options : MVPOptions
    speed : float or ndarray (N,)
        Cruise speed of the goal command [m/s], per UAV (:meth:`Scenario.cruise_speeds`).
    radius, height : float
        The protection zone (r_pr, h_pr) [m].
    limits : tuple
        ``(v_min, v_max, climb_rate_max, descent_rate_max)`` (:func:`envelope_limits`).
    """

    name = "mvp"

    def __init__(self, options: MVPOptions, speed: float, radius: float, height: float, limits):
        self.options = options
        self.speed = speed
        self.radius = radius
        self.height = height
        self.limits = limits
        self.reset(None, None)

    def reset(self, scenario, rng) -> None:
        """Forget every resolution (the controller is deterministic; ``rng`` is unused)."""
        self._n = None
        self._held = None
        self._resolving = None
        self._reso_keys = np.zeros(0, np.int64)
        self._obst_keys = np.zeros(0, np.int64)
        self._next_detection = -np.inf
        self.stats = {"conflict_pair_steps": 0, "resolving_uav_steps": 0, "detections": 0,
                      "obstacle_conflict_pair_steps": 0}

    def _init_arrays(self, n: int):
        self._n = n
        self._held = np.zeros((n, 3))
        self._resolving = np.zeros(n, dtype=bool)

    def command(self, view):
        state = view.state
        n = len(state)
        if self._n != n:
            self._init_arrays(n)
        opt = self.options
        pos = state[:, :3]
        vel = velocity_vectors(state)
        goal = goal_velocity(pos, view.destinations, view.arrived, self.speed)
        if view.t >= self._next_detection - 1e-9:
            self._detect(view, pos, vel)
            self._next_detection = view.t + opt.detection_interval
        cmd = goal.copy()
        res = self._resolving & view.active
        if opt.resolution == "horizontal":
            cmd[res, :2] = self._held[res, :2]
        elif opt.resolution == "vertical":
            cmd[res, :2] = self._held[res, :2]
            cmd[res, 2] = self._held[res, 2]
        else:
            cmd[res] = self._held[res]
        self.stats["resolving_uav_steps"] += int(res.sum())
        return cmd

    def _detect(self, view, pos, vel):
        opt = self.options
        n = len(pos)
        g = view.neighbours
        heard = g.heard  # (E, 6): what src heard of dst, as received
        cs = detect_conflicts(pos, vel, g.src, g.dst, self.radius, self.height, opt.lookahead,
                              heard_positions=heard[:, :3], heard_velocities=velocity_vectors(heard))
        conf = cs.select(cs.conflict)
        self.stats["detections"] += 1
        self.stats["conflict_pair_steps"] += conf.count
        min_t = opt.min_solve_time if opt.min_solve_time is not None else view.dt
        dv = mvp_velocity_changes(conf, opt.resolution_margin, opt.vertical_margin, min_t, opt.headon_guard)
        in_conf = np.bincount(conf.src, minlength=n) > 0

        # sensed obstacles: intruders that hold their velocity, zone r_ob + r_pr, full push-out
        discs = sensed_obstacle_discs(view.obstacles, pos, view.t, view.scenario.field_params.sensing_range,
                                      self.height)
        ocs = obstacle_conflicts(discs, vel, self.radius, self.height, opt.lookahead)
        omask = ocs.conflict
        oconf = dataclasses.replace(ocs.select(omask), radius=ocs.radius[omask])
        self.stats["obstacle_conflict_pair_steps"] += oconf.count
        odv = mvp_velocity_changes(oconf, opt.resolution_margin, opt.vertical_margin, min_t, opt.headon_guard)
        odv[:, 2] = 0.0  # horizontal only: a building is gone round, not climbed over
        in_obst = np.bincount(oconf.src, minlength=n) > 0

        if np.any(in_conf | in_obst):
            total = np.stack([np.bincount(conf.src, weights=dv[:, c], minlength=n) for c in range(3)], axis=1)
            new = vel + total
            if opt.resolution == "vertical":
                new[:, :2] = vel[:, :2]  # BlueSky RMETHV: keep the current track and ground speed
            if oconf.count:
                new[:, :2] += np.stack([np.bincount(oconf.src, weights=odv[:, c], minlength=n)
                                        for c in range(2)], axis=1)
            new = cap_velocity(new, *self.limits)
            both = in_conf | in_obst
            self._held[both] = new[both]

        # obstacle pairs stay in resolution until past CPA and outside R' (as resumenav does)
        k = max(len(view.obstacles), 1)
        okeys = pair_keys(ocs.src, ocs.dst, k)
        oreso = np.union1d(self._obst_keys, pair_keys(oconf.src, oconf.dst, k))
        o_order = np.argsort(okeys, kind="stable")
        o_sorted = okeys[o_order]
        o_where = np.minimum(np.searchsorted(o_sorted, oreso), max(len(o_order) - 1, 0))
        o_sensed = (o_sorted[o_where] == oreso) if len(o_order) else np.zeros(len(oreso), dtype=bool)
        oreso = oreso[o_sensed]
        oidx = o_order[o_where[o_sensed]]
        o_past = np.einsum("ij,ij->i", ocs.rel_pos[oidx], ocs.rel_vel[oidx]) >= 0.0
        o_inside = ocs.dist[oidx] < opt.resolution_margin * ocs.radius[oidx]
        o_keep = ~o_past | o_inside
        self._obst_keys = oreso[o_keep]
        obst_held = (np.bincount(ocs.src[oidx[o_keep]], minlength=n) > 0) | in_obst

        # resumenav: pairs stay in resolution until past CPA and clear (BlueSky resolution.py)
        edge_keys = pair_keys(cs.src, cs.dst, n)
        reso = np.union1d(self._reso_keys, pair_keys(conf.src, conf.dst, n))
        order = np.argsort(edge_keys, kind="stable")
        sorted_keys = edge_keys[order]
        where = np.minimum(np.searchsorted(sorted_keys, reso), max(len(order) - 1, 0))
        sensed = (sorted_keys[where] == reso) if len(order) else np.zeros(len(reso), dtype=bool)
        reso = reso[sensed]
        idx = order[where[sensed]]
        # BlueSky tests d . dv > 0; >= also releases a pair with no relative motion outside the zone
        past_cpa = np.einsum("ij,ij->i", cs.rel_pos[idx], cs.rel_vel[idx]) >= 0.0
        hor_los = cs.dist[idx] < self.radius
        track_diff = np.abs(wrap_angle(view.state[cs.src[idx], CHI] - heard[idx, CHI]))
        bouncing = (track_diff < BOUNCE_TRACK_DIFF) & (cs.dist[idx] < self.radius * opt.resolution_margin)
        keep = ~past_cpa | hor_los | bouncing
        self._reso_keys = reso[keep]
        self._resolving = (np.bincount(cs.src[idx[keep]], minlength=n) > 0) | in_conf | obst_held


@register("mvp", "state-based conflict detection and Modified Voltage Potential resolution (BlueSky)",
          options=MVPOptions)
def build(scenario, seed: int = 0):
    options = MVPOptions.from_scenario(scenario)
    ctrl = MVPController(options, scenario.cruise_speeds(), scenario.protection_radius, scenario.protection_height,
                         envelope_limits(scenario))
    return ctrl, None
