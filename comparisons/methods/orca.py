"""``orca``: optimal reciprocal collision avoidance, adapted to the fixed-wing envelope.

The velocity-obstacle baseline (docs/design.md, "Baselines"), after van den Berg, Guy, Lin
and Manocha, "Reciprocal n-body collision avoidance" (ISRR 2009), in the form of the RVO2 library
(snape/RVO2, ``src/Agent.cpp``: ``computeNewVelocity``, ``linearProgram1``-``3``;
docs/references.md, "ORCA"). Written from the algorithm, batched over UAVs.

Per UAV i and each sensed neighbour j (the simulator's sensing edges, nearest first, at most
``max_neighbours``; j's state as i heard it, ``view.neighbours.heard``, used as received without
dead reckoning by its age), in the horizontal plane, with
``p = p_j - p_i``, ``v = v_i - v_j`` and the combined radius ``R = radius_margin * r_pr``:

* the velocity obstacle truncated at the time horizon tau is the cone from the origin tangent
  to the disc ``(p, R)``, cut by the disc ``(p / tau, R / tau)``; ``u`` is the smallest change of
  ``v`` that brings it to the obstacle's boundary (onto the cut-off circle, or onto the left or
  right leg, whichever is nearest); inside the zone the cut-off is at the time step instead;
* in an exact head-on (``p`` parallel to ``w``, up to a relative 1e-9) both agents project on
  the right leg, so both turn right (the consistent side rule, docs/design.md, "The safety filter";
  RVO2 does the same for an exactly zero determinant, but floating-point noise then picks a
  side at random);
* the ORCA half-plane of i is bounded by the line through ``v_i + responsibility * u`` (1/2 for
  reciprocal agents) perpendicular to ``u``, on the side away from the obstacle;
* a 2-D linear program (RVO2's incremental ``linearProgram2``) finds the velocity closest to the
  preferred one (the goal command, :func:`fieldctl.guidance.goal_velocity`) in all half-planes
  and the speed disc; when they have no common point, RVO2's ``linearProgram3`` instead
  minimizes the largest violation of the neighbour half-planes, keeping the hard lines.

Only neighbours whose vertical projection overlaps the protection height within tau take part
(:func:`comparisons.conflicts.vertical_window`); the vertical command holds the goal altitude
(the goal command's vertical part).

Adaptation to a vehicle that cannot stop
----------------------------------------
ORCA lets an agent pick any velocity in a disc. A fixed-wing UAV can only reach, within
``reach_horizon`` T, headings within ``chi +/- chi'_max T`` and speeds within
``[V + V'_min T, V + V'_max T]`` cut to ``[v_min, v_max]`` (the rate bounds of
:meth:`fieldctl.vehicle.FixedWing.rate_bounds`). That annular sector is not convex; it is
replaced by a convex subset, put in front of the neighbour lines as RVO2's hard (obstacle) lines:

* the outer circle is RVO2's speed disc, radius ``V_hi``;
* the inner circle is linearized by the tangent half-plane ``v . e >= V_lo`` along the current
  heading e: every velocity it admits has speed ``>= V_lo >= v_min``, so no post-LP projection to
  the band is needed (the price: at the cone's edges speeds between ``V_lo`` and
  ``V_lo / cos(theta)`` are cut off);
* the cone of reachable headings, half-angle ``theta = chi'_max T``, is two half-planes through
  the origin (dropped when theta reaches 85 degrees, where the tangent line alone bounds the
  heading change).

These lines always have a common point (``V e`` for any V in the band), so the LP never fails on
them. When the neighbour half-planes cannot all be met inside this set (the fixed-wing reaches
fewer velocities than ORCA assumes), ``linearProgram3`` minimizes the worst violation; such
steps are counted in :attr:`ORCAController.stats` (``lp_fallbacks``), never hidden. For the
particle vehicle only the speed disc is used (plain ORCA).

Obstacles
---------
RVO2 gives static obstacles their own velocity-obstacle constraints, built with the obstacle
time horizon ``timeHorizonObst`` and full responsibility (the obstacle does not move). We do the
same with the simpler, documented form: each sensed obstacle
(:func:`comparisons.methods.mvp.sensed_obstacle_discs`: a cylinder by its centre and radius, a
prism by its circumscribed disc instead of RVO2's polygon edges, a sphere by its widest
cross-section within ``h +/- h_pr``; obstacles wholly above or below that band are ignored;
sensed within ``sensing_range`` of the boundary, a moving one from ``sensing_range + |v| * 10 s``)
is a non-cooperative agent of radius ``r_ob + radius_margin * r_pr`` with its own velocity (0 for
a static obstacle, the track velocity of a manned aircraft), horizon ``time_horizon_obst`` and
responsibility 1 (no 1/2 split). Its half-plane is :func:`orca_lines` for that agent. The
obstacle lines come right after the envelope's hard lines and before the neighbours' (RVO2 also
puts obstacle lines first), but they are soft: RVO2 can keep them hard because its agents can
always stop, a fixed-wing cannot, so when the lines have no common point ``linearProgram3``
minimizes the worst violation over obstacles and neighbours alike.

Defaults (all overridable in ``[methods.orca]``): ``time_horizon = 5 s`` (about the time to turn
90 degrees at full bank, so that an avoidance that needs a large turn starts in time; RVO2's
circle example uses 10 s with agents that can stop), ``radius_margin = 1.05`` (BlueSky's
resolution margin, so that the three baselines resolve to the same zone), ``responsibility =
0.5``, ``max_neighbours = 10`` (RVO2's example), ``reach_horizon = 1 s`` (about 1.5 time constants
of the autopilot's heading loop, 0.67 s at 16 m/s), ``time_horizon_obst = 5 s`` (as the agent
horizon: the time to turn away from a wall, which a vehicle that cannot stop needs in full).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from fieldctl.guidance import goal_velocity
from fieldctl.scenario.options import check_options, flag, number, options_from_table, whole
from fieldctl.simulator import make_vehicle
from fieldctl.vehicle import CHI, V, FixedWing, velocity_vectors

from ..conflicts import vertical_window
from . import register
from .mvp import sensed_obstacle_discs

LP_EPSILON = 1e-5
"""RVO2's tolerance for parallel lines (``RVO_EPSILON``)."""
MAX_CONE_HALF_ANGLE = math.radians(85.0)
HARD_LINES = 3


def _det(a, b):
    """2-D cross product ``a_x b_y - a_y b_x`` over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def orca_lines(rel_pos, rel_vel, own_vel, radius: float, time_horizon: float, time_step: float,
               responsibility: float = 0.5):
    """ORCA half-planes, one per row (RVO2 ``computeNewVelocity``, agent part), vectorized.

    Parameters
    ----------
    rel_pos : ndarray, (E, 2)
        Neighbour position minus own position ``p_j - p_i``.
    rel_vel : ndarray, (E, 2)
        Own velocity minus neighbour velocity ``v_i - v_j``.
    own_vel : ndarray, (E, 2)
        Own current velocity ``v_i``.
    radius : float or ndarray, (E,)
        Combined radius R [m] (one per row for the obstacle discs).
    time_horizon, time_step : float
        tau [s], and the cut-off time used when the pair is already inside R [s].
    responsibility : float
        Share of ``u`` the ownship takes (1/2 reciprocal, 1 against a non-cooperative one).

    Returns
    -------
    point, direction : ndarray, (E, 2)
        Each half-plane is ``{x : det(direction, x - point) >= 0}``, the left of the directed line.
    """
    p = np.asarray(rel_pos, float)
    v = np.asarray(rel_vel, float)
    dist2 = _dot(p, p)
    r2 = radius * radius
    inv_tau = 1.0 / time_horizon
    collide = dist2 <= r2

    w = v - inv_tau * p
    w2 = _dot(w, w)
    dot1 = _dot(w, p)
    on_cutoff = (dot1 < 0.0) & (dot1**2 > r2 * w2)
    w_len = np.sqrt(np.maximum(w2, 1e-24))
    unit_w = w / w_len[:, None]
    dir_cut = np.stack((unit_w[:, 1], -unit_w[:, 0]), axis=1)
    u_cut = ((radius * inv_tau - w_len))[:, None] * unit_w

    leg = np.sqrt(np.maximum(dist2 - r2, 0.0))
    d2 = np.maximum(dist2, 1e-24)[:, None]
    left_leg = np.stack((p[:, 0] * leg - p[:, 1] * radius, p[:, 0] * radius + p[:, 1] * leg), axis=1) / d2
    right_leg = -np.stack((p[:, 0] * leg + p[:, 1] * radius, -p[:, 0] * radius + p[:, 1] * leg), axis=1) / d2
    # RVO2 takes the left leg when det(p, w) > 0; a relative tolerance makes a (numerically) exact
    # head-on pick the right leg for both agents, so that both turn right
    w_norm = np.sqrt(w2)
    left = _det(p, w) > 1e-9 * np.sqrt(dist2) * w_norm
    dir_leg = np.where(left[:, None], left_leg, right_leg)
    u_leg = _dot(v, dir_leg)[:, None] * dir_leg - v

    # already inside the zone: cut-off circle of the time step (RVO2)
    inv_dt = 1.0 / time_step
    wc = v - inv_dt * p
    wc_len = np.maximum(np.sqrt(_dot(wc, wc)), 1e-12)
    unit_wc = wc / wc_len[:, None]
    dir_col = np.stack((unit_wc[:, 1], -unit_wc[:, 0]), axis=1)
    u_col = ((radius * inv_dt - wc_len))[:, None] * unit_wc

    direction = np.where(collide[:, None], dir_col, np.where(on_cutoff[:, None], dir_cut, dir_leg))
    u = np.where(collide[:, None], u_col, np.where(on_cutoff[:, None], u_cut, u_leg))
    point = np.asarray(own_vel, float) + responsibility * u
    return point, direction


def _lp1(P, D, valid, k, radius, opt, direction_opt):
    """RVO2 ``linearProgram1`` on line k of each row, against the rows' lines 0..k-1 (batched).

    Returns ``(ok, result)``: whether line k has a feasible segment inside the disc and the
    previous lines, and the optimum on it.
    """
    p, d = P[:, k], D[:, k]
    dot = _dot(p, d)
    disc = dot**2 + radius**2 - _dot(p, p)
    ok = disc >= 0.0
    sq = np.sqrt(np.maximum(disc, 0.0))
    t_left = -dot - sq
    t_right = -dot + sq
    if k > 0:
        pj, dj, vj = P[:, :k], D[:, :k], valid[:, :k]
        denom = _det(d[:, None, :], dj)
        numer = _det(dj, p[:, None, :] - pj)
        parallel = np.abs(denom) <= LP_EPSILON
        ok &= ~np.any(vj & parallel & (numer < 0.0), axis=1)
        t = numer / np.where(parallel, 1.0, denom)
        bounds_right = vj & ~parallel & (denom >= 0.0)
        bounds_left = vj & ~parallel & (denom < 0.0)
        t_right = np.minimum(t_right, np.min(np.where(bounds_right, t, np.inf), axis=1))
        t_left = np.maximum(t_left, np.max(np.where(bounds_left, t, -np.inf), axis=1))
        ok &= t_left <= t_right
    if direction_opt:
        t = np.where(_dot(opt, d) > 0.0, t_right, t_left)
    else:
        t = np.clip(_dot(d, opt - p), t_left, t_right)
    return ok, p + t[:, None] * d


def linear_program2(P, D, valid, radius, opt, direction_opt=False):
    """RVO2 ``linearProgram2``, batched over rows: the point of the disc and half-planes closest to ``opt``.

    Parameters
    ----------
    P, D : ndarray, (M, L, 2)
        Points and directions of the lines (half-plane = left of each directed line).
    valid : ndarray of bool, (M, L)
        Which lines exist (rows have different numbers of lines).
    radius : ndarray, (M,)
        Speed-disc radius per row.
    opt : ndarray, (M, 2)
        Preferred velocity, or (``direction_opt``) a unit direction to go as far as possible along.

    Returns
    -------
    fail : ndarray of int, (M,)
        Index of the first line that could not be met, ``L`` when all were.
    result : ndarray, (M, 2)
        The optimum; for failed rows the optimum over the lines before ``fail``.
    """
    m, n_lines = valid.shape
    radius = np.asarray(radius, float)
    if direction_opt:
        result = opt * radius[:, None]
    else:
        norm = np.hypot(opt[:, 0], opt[:, 1])
        result = np.where((norm > radius)[:, None], opt / np.maximum(norm, 1e-12)[:, None] * radius[:, None], opt)
    fail = np.full(m, n_lines, dtype=np.intp)
    for k in range(n_lines):
        violated = valid[:, k] & (fail == n_lines) & (_det(D[:, k], P[:, k] - result) > 0.0)
        rows = np.flatnonzero(violated)
        if rows.size == 0:
            continue
        ok, new = _lp1(P[rows], D[rows], valid[rows], k, radius[rows], opt[rows], direction_opt)
        result[rows[ok]] = new[ok]
        fail[rows[~ok]] = k
    return fail, result


def linear_program3(P, D, valid, n_hard, begin, radius, result):
    """RVO2 ``linearProgram3``, batched: minimize the largest violation of the soft lines.

    Lines ``0..n_hard-1`` are hard (kept exactly, RVO2's obstacle lines; here the envelope), the
    rest soft. ``begin`` is each row's first failed line from :func:`linear_program2`.
    Returns the new results (M, 2).
    """
    m, n_lines = valid.shape
    result = result.copy()
    distance = np.zeros(m)
    begin = np.maximum(begin, n_hard)
    for i in range(n_hard, n_lines):
        rows = np.flatnonzero(valid[:, i] & (i >= begin) & (_det(D[:, i], P[:, i] - result) > distance))
        if rows.size == 0:
            continue
        pi, di = P[rows, i], D[rows, i]
        proj_p = [P[rows, :n_hard]]
        proj_d = [D[rows, :n_hard]]
        proj_v = [valid[rows, :n_hard]]
        if i > n_hard:
            pj, dj, vj = P[rows, n_hard:i], D[rows, n_hard:i], valid[rows, n_hard:i]
            det_ij = _det(di[:, None, :], dj)
            parallel = np.abs(det_ij) <= LP_EPSILON
            same_way = parallel & (_dot(di[:, None, :], dj) > 0.0)
            cross = pi[:, None, :] + (_det(dj, pi[:, None, :] - pj) / np.where(parallel, 1.0, det_ij))[..., None] \
                * di[:, None, :]
            point = np.where(parallel[..., None], 0.5 * (pi[:, None, :] + pj), cross)
            dirn = dj - di[:, None, :]
            dirn = dirn / np.maximum(np.linalg.norm(dirn, axis=2), 1e-12)[..., None]
            proj_p.append(point)
            proj_d.append(dirn)
            proj_v.append(vj & ~same_way)
        pp, dd, vv = np.concatenate(proj_p, axis=1), np.concatenate(proj_d, axis=1), np.concatenate(proj_v, axis=1)
        opt = np.stack((-di[:, 1], di[:, 0]), axis=1)
        fail, new = linear_program2(pp, dd, vv, radius[rows], opt, direction_opt=True)
        # a failure here is floating-point trouble only (RVO2): keep the previous result
        good = fail >= pp.shape[1]
        result[rows[good]] = new[good]
        distance[rows] = _det(di, pi - result[rows])
    return result


def envelope_lines(heading, speed_lo, cone_half_angle):
    """The hard lines of the fixed-wing's reachable-velocity set (module docstring), batched.

    Parameters
    ----------
    heading : ndarray, (N,)
        Current heading chi [rad].
    speed_lo : ndarray, (N,)
        Lower speed of the reachable band [m/s] (the tangent line's distance from the origin).
    cone_half_angle : ndarray, (N,)
        Half-angle of the cone of reachable headings [rad]; the cone lines are invalid from
        85 degrees on.

    Returns
    -------
    P, D : ndarray, (N, 3, 2)
        Tangent line, left cone edge, right cone edge.
    valid : ndarray of bool, (N, 3)
    """
    n = len(heading)
    e = np.stack((np.cos(heading), np.sin(heading)), axis=1)
    a_left = np.stack((np.cos(heading + cone_half_angle), np.sin(heading + cone_half_angle)), axis=1)
    a_right = np.stack((np.cos(heading - cone_half_angle), np.sin(heading - cone_half_angle)), axis=1)
    P = np.zeros((n, HARD_LINES, 2))
    D = np.zeros((n, HARD_LINES, 2))
    P[:, 0] = speed_lo[:, None] * e
    D[:, 0] = np.stack((e[:, 1], -e[:, 0]), axis=1)  # left of it: v . e >= speed_lo
    D[:, 1] = -a_left  # left of it: heading at most chi + theta
    D[:, 2] = a_right  # left of it: heading at least chi - theta
    valid = np.ones((n, HARD_LINES), dtype=bool)
    valid[:, 1:] = (cone_half_angle < MAX_CONE_HALF_ANGLE)[:, None]
    return P, D, valid


@dataclass(frozen=True)
class ORCAOptions:
    """Options of the ``orca`` baseline (scenario table ``[methods.orca]``); see the module docstring.

    Attributes
    ----------
    time_horizon : float
        tau of the truncated velocity obstacle [s], in (0, 60].
    radius_margin : float
        Combined radius ``R = margin * r_pr``, in [1, 3].
    responsibility : float
        Share of the avoidance each UAV takes, in (0, 1]; 1/2 is reciprocal.
    max_neighbours : int
        At most this many nearest sensed neighbours per UAV, in [1, 1000].
    reach_horizon : float
        Horizon of the reachable-velocity set (heading cone and speed band) [s], in (0, 30].
    envelope_cut : bool
        Cut the permitted set by the fixed-wing envelope (``False``: plain ORCA, speed disc of
        ``v_max`` only, the autopilot then clips what it cannot fly).
    time_horizon_obst : float
        RVO2's ``timeHorizonObst``: tau of the obstacles' velocity obstacles [s], in (0, 60].
    """

    time_horizon: float = 5.0
    radius_margin: float = 1.05
    responsibility: float = 0.5
    max_neighbours: int = 10
    reach_horizon: float = 1.0
    envelope_cut: bool = True
    time_horizon_obst: float = 5.0

    OPTION_RULES: ClassVar[dict] = {
        "time_horizon": number(0.0, 60.0, lo_open=True, unit="s"), "radius_margin": number(1.0, 3.0),
        "responsibility": number(0.0, 1.0, lo_open=True), "max_neighbours": whole(1, 1000),
        "reach_horizon": number(0.0, 30.0, lo_open=True, unit="s"), "envelope_cut": flag(),
        "time_horizon_obst": number(0.0, 60.0, lo_open=True, unit="s")}

    def __post_init__(self):
        check_options(self, "methods.orca")

    @classmethod
    def from_scenario(cls, scenario) -> "ORCAOptions":
        """The options of ``scenario.methods["orca"]``; a bad key or value raises :class:`ScenarioError`."""
        return options_from_table(cls, scenario.methods.get("orca"), "methods.orca")


class ORCAController:
    """The ``orca`` controller: per UAV one LP over its neighbours' ORCA half-planes (batched).

    :attr:`stats` counts LP UAV-steps, the steps where ``linearProgram3`` had to be used
    (``lp_fallbacks``) and the neighbour half-planes built.

    Parameters
    ----------
    options : ORCAOptions
    scenario : Scenario
        Supplies the protection zone, the speed band and the vehicle whose rate bounds cut the
        permitted set.
    """

    name = "orca"

    def __init__(self, options: ORCAOptions, scenario):
        self.options = options
        self.speed = scenario.cruise_speeds()  # (N,) per UAV
        self.radius = options.radius_margin * scenario.protection_radius
        self.height = scenario.protection_height
        self.vehicle = make_vehicle(scenario)
        self.fixed_wing = isinstance(self.vehicle, FixedWing)
        if self.fixed_wing:
            self.v_min, self.v_max = scenario.envelope.v_min, scenario.envelope.v_max
        else:
            self.v_min, self.v_max = 0.0, scenario.particle.speed_max
        self.reset(scenario, None)

    def reset(self, scenario, rng) -> None:
        """Zero the counters (the controller is stateless and deterministic)."""
        self.stats = {"lp_uav_steps": 0, "lp_fallbacks": 0, "half_planes": 0, "obstacle_half_planes": 0}

    def obstacle_lines(self, view, vel):
        """The half-planes of the sensed obstacles: ``(src, slot, point, direction)``.

        Each obstacle disc is a non-cooperative agent (module docstring): radius
        ``r_ob + radius_margin * r_pr``, its own velocity, ``time_horizon_obst``, responsibility 1.
        Slots count per UAV from 0, in obstacle order.
        """
        state = view.state
        discs = sensed_obstacle_discs(view.obstacles, state[:, :3], view.t,
                                      view.scenario.field_params.sensing_range, self.height)
        src = discs.src
        order = np.argsort(src, kind="stable")
        src = src[order]
        first = np.searchsorted(src, src, side="left")
        slot = np.arange(len(src)) - first
        rel_pos = discs.rel_pos[order]
        point, direction = orca_lines(rel_pos, vel[src, :2] - discs.velocity[order], vel[src, :2],
                                      discs.radius[order] + self.radius, self.options.time_horizon_obst,
                                      view.dt, 1.0)
        return src, slot, point, direction

    def neighbour_lines(self, view, vel):
        """The ORCA half-planes of the sensed neighbours that count: ``(src, slot, point, direction)``.

        Own states come from the UAV's own row of ``view.state`` (and ``vel``, its velocities),
        the neighbours' from the edges' messages, ``view.neighbours.heard``, as received (no dead
        reckoning by their age, as RVO2 takes its neighbours' positions and velocities as observed).
        """
        opt = self.options
        state = view.state
        g = view.neighbours
        src = g.src
        heard = g.heard  # (E, 6): what src heard of dst
        heard_vel = velocity_vectors(heard)
        t_lo, t_hi = vertical_window(heard[:, 2] - state[src, 2], heard_vel[:, 2] - vel[src, 2], self.height)
        keep = (t_hi > 0.0) & (t_lo < opt.time_horizon)
        src, heard, heard_vel = src[keep], heard[keep], heard_vel[keep]
        rel_pos = heard[:, :2] - state[src, :2]
        dist2 = _dot(rel_pos, rel_pos)
        order = np.lexsort((dist2, src))  # nearest first, as RVO2 orders its neighbours
        src, rel_pos, heard_vel = src[order], rel_pos[order], heard_vel[order]
        first = np.searchsorted(src, src, side="left")
        slot = np.arange(len(src)) - first
        near = slot < opt.max_neighbours
        src, rel_pos, slot, heard_vel = src[near], rel_pos[near], slot[near], heard_vel[near]
        point, direction = orca_lines(rel_pos, vel[src, :2] - heard_vel[:, :2], vel[src, :2], self.radius,
                                      opt.time_horizon, view.dt, opt.responsibility)
        return src, slot, point, direction

    def command(self, view):
        goal = goal_velocity(view.state[:, :3], view.destinations, view.arrived, self.speed)
        cmd = goal.copy()
        act = view.active
        cmd[act, :2] = self.new_velocities(view, goal[:, :2])[act]
        return cmd

    def new_velocities(self, view, pref):
        """The new horizontal velocities (N, 2): the LP's optimum nearest ``pref`` (N, 2) per UAV.

        The velocity computation of :meth:`command` (RVO2's ``computeNewVelocity``) with the
        preferred velocities given; :mod:`comparisons.crosscheck.orca` feeds it RVO2's.
        """
        opt = self.options
        state = view.state
        n = len(state)
        vel = velocity_vectors(state)
        src, slot, point, direction = self.neighbour_lines(view, vel)
        o_src, o_slot, o_point, o_dir = self.obstacle_lines(view, vel)
        n_obst = int(o_slot.max()) + 1 if len(o_slot) else 0
        n_soft = int(slot.max()) + 1 if len(slot) else 0
        n_lines = HARD_LINES + n_obst + n_soft
        P = np.zeros((n, n_lines, 2))
        D = np.zeros((n, n_lines, 2))
        valid = np.zeros((n, n_lines), dtype=bool)
        if self.fixed_wing and opt.envelope_cut:
            lo, hi = self.vehicle.rate_bounds(state)
            speed = state[:, V]
            t = opt.reach_horizon
            speed_lo = np.clip(speed + lo[:, 0] * t, self.v_min, self.v_max)
            speed_hi = np.clip(speed + hi[:, 0] * t, self.v_min, self.v_max)
            radius = np.maximum(speed_hi, speed_lo)
            P[:, :HARD_LINES], D[:, :HARD_LINES], valid[:, :HARD_LINES] = envelope_lines(
                state[:, CHI], speed_lo, hi[:, 1] * t)
        else:
            radius = np.full(n, self.v_max)
        P[o_src, HARD_LINES + o_slot] = o_point
        D[o_src, HARD_LINES + o_slot] = o_dir
        valid[o_src, HARD_LINES + o_slot] = True
        P[src, HARD_LINES + n_obst + slot] = point
        D[src, HARD_LINES + n_obst + slot] = direction
        valid[src, HARD_LINES + n_obst + slot] = True
        valid &= view.active[:, None]

        fail, result = linear_program2(P, D, valid, radius, pref)
        bad = np.flatnonzero(fail < n_lines)
        if bad.size:
            result[bad] = linear_program3(P[bad], D[bad], valid[bad], HARD_LINES, fail[bad], radius[bad],
                                          result[bad])
        self.stats["lp_uav_steps"] += int(view.active.sum())
        self.stats["lp_fallbacks"] += int(bad.size)
        self.stats["half_planes"] += int(len(src))
        self.stats["obstacle_half_planes"] += int(len(o_src))
        return result


@register("orca", "optimal reciprocal collision avoidance, cut by the fixed-wing speed band and turn rate",
          options=ORCAOptions)
def build(scenario, seed: int = 0):
    return ORCAController(ORCAOptions.from_scenario(scenario), scenario), None
