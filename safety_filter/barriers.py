"""Control barrier functions of the safety filter, one small function each.

Every barrier ``h(x)`` comes with its Lie derivatives along the fixed-wing model of the paper's
eq. 1 (:class:`fieldctl.vehicle.FixedWing`) written in the virtual controls
u = (V', chi', gamma'):

    dh/dt = drift + gain . u          (the UAV's own u; every other body holds its velocity)

and is returned as :class:`BarrierRows` ``(value, drift, gain)``. The safe set is ``h >= 0``;
the filter imposes ``gain . u >= -w (k h + drift)`` (a first-order CBF condition with class-K
gain ``k``, and responsibility share ``w`` for a pairwise barrier, Wang, Ames and Egerstedt 2017).

The kinematics differentiated here are eq. 1's first three rows: the inertial velocity
``v = V e_v`` with ``e_v = (cos g cos chi, cos g sin chi, sin g)``, so its rate is the
acceleration ``a = V' e_v + V cos(g) chi' e_chi + V gamma' e_gamma`` with
``e_chi = (-sin chi, cos chi, 0)`` and ``e_gamma = (-sin g cos chi, -sin g sin chi, cos g)``:
u maps to the along-track, lateral and normal accelerations (V', V cos(g) chi', V gamma').
These three unit vectors and the speed are :class:`Frame`.

A fixed-wing UAV cannot stop, so no barrier here asks for it. Every barrier is of relative
degree one in u and is built from a manoeuvre the rate box of
:meth:`fieldctl.vehicle.FixedWing.rate_bounds` can fly:

* collision cones (:func:`collision_cone`, Thontepu et al., "Control barrier functions in UGVs
  for kinematic obstacle avoidance: a collision cone approach", C3BF) for the neighbours, spheres
  and moving cylinders: the safe set asks that the relative velocity point outside the cone the
  keep-out ball subtends, which straight flight preserves, so turning alone keeps it;
* for a static vertical solid, the certificates of two backup manoeuvres: the evasive turning
  circle (:func:`evasive_circle`, Squires, Pierpaoli and Egerstedt 2018: the circle flown at the
  guaranteed turn clears the footprint) and straight flight (:func:`straight_clearance`: the ray
  ahead clears it); each backup holds its own barrier constant or raises it;
* a turning-distance wall (:func:`turning_wall`), the analogue for a turn-rate-limited vehicle
  of the braking-distance barrier of Wang, Ames and Egerstedt (2017) and an evasive-manoeuvre
  (backup) barrier in the sense of Squires, Pierpaoli and Egerstedt (2018): the UAV must be able
  to turn parallel to the wall at its guaranteed turn acceleration before reaching it;
* vertical braking distances (:func:`altitude_floor`, :func:`altitude_ceiling`): the UAV must be
  able to level off before the floor or ceiling at its guaranteed pull-up or push-over;
* a loiter-circle keep-in (:func:`loiter_keep_in`, Squires et al.) for a geofence: some loiter
  circle at the guaranteed turn must fit inside it.

The speed band and the vertical-rate limits are plain first-order barriers on V and V sin g.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fieldctl.vehicle import CHI, GAMMA, V

from . import kernels as kern


class BarrierRows(NamedTuple):
    """Barrier values and Lie-derivative rows: ``dh/dt = drift + gain . (V', chi', gamma')``.

    ``value`` (M,), ``drift`` (M,), ``gain`` (M, 3).
    """

    value: np.ndarray
    drift: np.ndarray
    gain: np.ndarray


class Frame(NamedTuple):
    """Speed and the velocity-frame unit vectors of each UAV (see the module docstring)."""

    speed: np.ndarray
    cos_gamma: np.ndarray
    sin_gamma: np.ndarray
    e_v: np.ndarray
    e_chi: np.ndarray
    e_gamma: np.ndarray

    @property
    def velocity(self) -> np.ndarray:
        return self.speed[:, None] * self.e_v

    def take(self, idx) -> "Frame":
        """The frame rows of UAVs ``idx`` (one row per barrier)."""
        return Frame(*(a[idx] for a in self))


def frame(state: np.ndarray) -> Frame:
    """The velocity frame of eq. 1's kinematics for every row of ``state`` (N, 6)."""
    v = state[:, V]
    cg, sg = np.cos(state[:, GAMMA]), np.sin(state[:, GAMMA])
    cc, sc = np.cos(state[:, CHI]), np.sin(state[:, CHI])
    zero = np.zeros_like(v)
    e_v = np.stack((cg * cc, cg * sc, sg), axis=1)
    e_chi = np.stack((-sc, cc, zero), axis=1)
    e_gam = np.stack((-sg * cc, -sg * sc, cg), axis=1)
    return Frame(v, cg, sg, e_v, e_chi, e_gam)


def acceleration_gain(c: np.ndarray, fr: Frame) -> np.ndarray:
    """Rows ``c . a`` expressed in u: ``(c.e_v, V cos(g) c.e_chi, V c.e_gamma)``, (M, 3).

    ``c`` (M, 3) is the sensitivity of ``dh/dt`` to the UAV's own inertial acceleration.
    """
    return np.stack((np.einsum("mk,mk->m", c, fr.e_v),
                     fr.speed * fr.cos_gamma * np.einsum("mk,mk->m", c, fr.e_chi),
                     fr.speed * np.einsum("mk,mk->m", c, fr.e_gamma)), axis=1)


# ------------------------------------------------------------------------------------------
# envelope barriers (relative degree one in V' and gamma')
def _column(a, m: int) -> np.ndarray:
    """``a`` (a number or (m,)) as a contiguous float64 (m,) array, what the compiled kernels take."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(a, np.float64), (m,)))


def _envelope(kind: int, fr: Frame, bound, altitude=None, accel: float = 1.0) -> BarrierRows:
    """Rows of envelope barrier ``kind`` (:func:`safety_filter.kernels.envelope_row`, which evaluates them)."""
    m = len(fr.speed)
    value, drift, gain = kern.envelope_rows(kind, _column(fr.speed, m), _column(fr.cos_gamma, m),
                                            _column(fr.sin_gamma, m), _column(0.0 if altitude is None else altitude, m),
                                            _column(bound, m), float(accel))
    return BarrierRows(value, drift, gain)


def speed_min(fr: Frame, v_min: float) -> BarrierRows:
    """Stall margin. Safe set ``V >= v_min``; ``h = V - v_min``, ``dh/dt = V'``."""
    return _envelope(kern.ENV_SPEED_MIN, fr, v_min)


def speed_max(fr: Frame, v_max: float) -> BarrierRows:
    """Overspeed. Safe set ``V <= v_max``; ``h = v_max - V``, ``dh/dt = -V'``."""
    return _envelope(kern.ENV_SPEED_MAX, fr, v_max)


def climb_rate(fr: Frame, climb_max: float) -> BarrierRows:
    """Climb-rate limit. Safe set ``V sin(g) <= climb_max``; ``h = climb_max - V sin g``, whose rate
    is ``-(V' sin g + V cos g gamma')``."""
    return _envelope(kern.ENV_CLIMB, fr, climb_max)


def descent_rate(fr: Frame, descent_max: float) -> BarrierRows:
    """Descent-rate limit. Safe set ``-V sin(g) <= descent_max``; ``h = descent_max + V sin g``."""
    return _envelope(kern.ENV_DESCENT, fr, descent_max)


def altitude_floor(altitude: np.ndarray, fr: Frame, floor, pull_up: float) -> BarrierRows:
    """Altitude floor with the vertical braking distance of a pull-up.

    Safe set ``h - floor >= w+^2 / (2 a_up)`` with the descent rate ``w = -V sin g`` and
    ``w+ = max(w, 0)``: the UAV can level off above ``floor`` at the guaranteed vertical
    acceleration ``a_up = pull_up`` (Wang, Ames and Egerstedt 2017, in one axis). Its rate is
    ``V sin g + (w+ / a_up) (V' sin g + V cos g gamma')``, so pulling up is always admissible.
    """
    return _envelope(kern.ENV_FLOOR, fr, floor, altitude, pull_up)


def altitude_ceiling(altitude: np.ndarray, fr: Frame, ceiling, push_over: float) -> BarrierRows:
    """Altitude ceiling with the vertical braking distance of a push-over.

    Safe set ``ceiling - h >= c+^2 / (2 a_down)`` with the climb rate ``c = V sin g``; mirror
    image of :func:`altitude_floor` with ``a_down = push_over``.
    """
    return _envelope(kern.ENV_CEILING, fr, ceiling, altitude, push_over)


# ------------------------------------------------------------------------------------------
# collision cone (C3BF)
def collision_cone(d: np.ndarray, dd: np.ndarray, radius, offset, accel_map: np.ndarray,
                   soft: float | np.ndarray = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The collision-cone barrier (C3BF, Thontepu et al.) with a consistent right-hand rule.

    Parameters
    ----------
    d : (M, 3)
        Position of the keep-out centre relative to the UAV, in the barrier's coordinates
        (the vertically scaled ones for a neighbour, horizontal only for a cylinder).
    dd : (M, 3)
        Its rate: the centre's velocity minus the UAV's, in the same coordinates.
    radius : float or (M,)
        Radius of the keep-out ball in those coordinates.
    offset : float or (M,)
        The right-hand rule: the ball is replaced by one of radius ``radius + offset`` whose
        centre lies ``offset`` to the left of the line of sight,
        ``p = d + offset * l(d)``. It contains the true ball, so its safe set is a subset of the
        true one, and its cone reaches further to the left: a UAV on a symmetric collision
        course turns right, and so does its neighbour, whose view is the mirror image
        (``p_ji = -p_ij``), instead of both waiting on the degenerate axis.
    accel_map : (M, 3, 3) or (3, 3)
        ``d(dd)/da`` of the UAV's own acceleration ``a`` (``-S`` for scaling ``S``).

    Returns
    -------
    value, drift, accel_gain, length
        ``h = p . v + |v| L`` with ``v = dd`` and ``L = sqrt(|p|^2 - R^2)`` (the tangent length;
        regularised as ``sqrt(max(|p|^2 - R^2, 0) + eps^2) - eps <= L`` with
        ``eps = soft * R``, so ``h`` is conservative and its gradient bounded, and defined
        inside the ball where it asks for divergence), its drift ``dh/dp . p'`` with both
        bodies holding their velocity, the sensitivity of ``dh/dt`` to the UAV's acceleration
        (M, 3), and ``L``.

    Notes
    -----
    Safe set: ``h >= 0`` iff the relative velocity of the centre points outside the cone of
    half-angle ``asin(R / |p|)`` round ``-p`` (or away). On the safe set the drift is
    ``|v|^2 (1 + |p| cos(theta) / L) >= 0`` for a static ``p``, so zero acceleration keeps
    ``dh/dt >= 0``: the barrier is keepable by a vehicle that can only turn (and in fact by one
    that does nothing), which a plain distance barrier is not.
    """
    m = len(d)
    value, drift, dh_dv, length = kern.cone_rows(np.ascontiguousarray(d, np.float64),
                                                 np.ascontiguousarray(dd, np.float64), _column(radius, m),
                                                 _column(offset, m), _column(soft, m))
    if accel_map.ndim == 2:
        accel_gain = dh_dv @ accel_map
    else:
        accel_gain = np.einsum("mk,mkj->mj", dh_dv, accel_map)
    return value, drift, accel_gain, length


def separation(d: np.ndarray, dv: np.ndarray, fr_i: Frame, vertical_scale: float, radius: float,
               offset: float) -> BarrierRows:
    """Separation from a sensed neighbour: a collision cone on the enlarged protection zone.

    Parameters
    ----------
    d, dv : (E, 3)
        Neighbour position and velocity relative to the UAV (``x_j - x_i``, ``v_j - v_i``).
    fr_i : Frame
        The UAV's frame, one row per edge.
    vertical_scale : float
        ``s = R_h / R_v``: in coordinates ``(x, y, s h)`` the keep-out ellipsoid with semi-axes
        ``R_h`` (horizontal) and ``R_v`` (vertical) is the ball of radius ``R_h``.
    radius, offset : float
        ``R_h`` and the right-hand-rule offset of :func:`collision_cone`.

    Notes
    -----
    Safe set: the neighbour's relative velocity points outside the collision cone of the
    ellipsoid, which contains the protection cylinder (horizontal ``< r_pr``, vertical
    ``< h_pr``; docs/design.md, "The referee"); see :func:`collision_cone`. ``h(-p, -v) = h(p, v)``,
    so both UAVs of a pair compute the same barrier and the responsibility split adds up
    (exactly with fresh
    messages; with aged ones each side sees the other dead-reckoned, within the widened radius
    of :mod:`safety_filter.filter`, which is why the split needs a two-way link). The drift assumes
    the neighbour holds its velocity; the gain is the UAV's own share,
    ``-(S dh/dv)^T a_i``.
    """
    s = np.array([1.0, 1.0, vertical_scale])
    value, drift, cgain, _ = collision_cone(d * s, dv * s, radius, offset, -np.diag(s))
    return BarrierRows(value, drift, acceleration_gain(cgain, fr_i))


def cone_obstacle(d: np.ndarray, dv: np.ndarray, fr_i: Frame, radius, offset, horizontal: bool) -> BarrierRows:
    """Keep-out of a ball (sphere) or a disc (a cylinder's side) by collision cone.

    ``d`` is the centre relative to the UAV and ``dv`` its velocity relative to the UAV.
    With ``horizontal`` the vertical components are dropped: the cone of the cylinder's
    cross-section, exact for its side (an infinitely tall cylinder). Safe set as
    :func:`collision_cone`.
    """
    if horizontal:
        mask = np.array([1.0, 1.0, 0.0])
        d, dv = d * mask, dv * mask
        amap = -np.diag(mask)
    else:
        amap = -np.eye(3)
    value, drift, cgain, _ = collision_cone(d, dv, radius, offset, amap)
    return BarrierRows(value, drift, acceleration_gain(cgain, fr_i))


def side_tangent(d: np.ndarray, dv: np.ndarray, fr_i: Frame, radius, sigma: float,
                 soft: float = 0.05) -> tuple[BarrierRows, np.ndarray, np.ndarray]:
    """Pass a disc (a tall cylinder's cross-section) on a prescribed side: the tangent half-plane.

    Parameters
    ----------
    d, dv : (M, 3)
        Centre relative to the UAV and its velocity relative to the UAV (only x, y are used).
    fr_i : Frame
    radius : float or (M,)
        ``R``, the keep-out radius (margins included).
    sigma : float
        ``+1``: the UAV passes with the disc on its right (it goes round the disc's left side, the
        left rule); ``-1``: the mirror image (the right rule).
    soft : float
        The tangent length's regularisation, as :func:`collision_cone`.

    Returns
    -------
    rows, deficit, length
        ``rows``; the heading change ``Delta = alpha - theta`` [rad] the UAV still needs to reach
        the prescribed tangent (``<= 0`` when compliant; ``theta`` the ``sigma``-oriented angle from
        the line of sight to the velocity relative to the disc, ``alpha = asin(R / |p|)``); and the
        tangent length ``L``.

    Notes
    -----
    With ``p`` the centre, ``w = -dv`` the UAV's velocity relative to it, ``J`` the rotation by
    +90 deg and ``L = sqrt(|p|^2 - R^2)``::

        h = (sigma L (J p) . w - R p . w) / |p|^2 = |w| sin(theta - alpha)

    ``h >= 0`` iff ``w`` points on the prescribed side of the prescribed tangent line: the half
    plane of relative velocities bounded by that tangent. It is a subset of the collision cone's
    safe set (the cone and the whole other side are excluded). With both bodies holding their
    velocity the line of relative motion is fixed; on ``h = 0`` it stays tangent, so the drift is
    zero there (and ``>= 0`` on the safe side): straight flight keeps the set, as for the cone.
    ``dh/dw = (sigma L J p - R p) / |p|^2`` acts on the UAV's own horizontal acceleration, whose
    lateral part is ``V cos(g) chi'``: relative degree one. ``L`` is regularised downwards
    (``sqrt(max(|p|^2 - R^2, 0) + eps^2) - eps``, ``eps = soft R``), which lowers ``h`` where the
    velocity is on the prescribed side of the line of sight: conservative. Inside the disc
    ``L = 0`` and ``h = -R p . w / |p|^2``: the row asks for divergence, as the cone's does.
    """
    m = len(d)
    px, py = d[:, 0], d[:, 1]
    wx, wy = -dv[:, 0], -dv[:, 1]
    r = np.broadcast_to(np.asarray(radius, float), (m,))
    rho2 = np.maximum(px * px + py * py, 1e-12)
    eps = soft * r
    root = np.sqrt(np.maximum(rho2 - r * r, 0.0) + eps * eps)
    length = root - eps
    dl_dp = np.where(rho2 > r * r, 1.0 / root, 0.0)[:, None] * np.stack((px, py), axis=1)  # dL/dp
    cross = px * wy - py * wx            # (J p) . w
    dot = px * wx + py * wy              # p . w
    num = sigma * length * cross - r * dot
    value = num / rho2
    # gradients of num: d/dp and d/dw; h = num / rho2
    jt_w = np.stack((wy, -wx), axis=1)   # d cross / dp = J^T w
    w2 = np.stack((wx, wy), axis=1)
    p2 = np.stack((px, py), axis=1)
    dnum_dp = sigma * (cross[:, None] * dl_dp + length[:, None] * jt_w) - r[:, None] * w2
    dh_dp = dnum_dp / rho2[:, None] - (2.0 * num / (rho2 * rho2))[:, None] * p2
    dh_dw = (sigma * length[:, None] * np.stack((-py, px), axis=1) - r[:, None] * p2) / rho2[:, None]
    drift = np.einsum("mk,mk->m", dh_dp, -w2)    # p' = dv = -w with both holding their velocity
    cgain = np.zeros((m, 3))
    cgain[:, :2] = dh_dw                          # w' = the UAV's own horizontal acceleration
    alpha = np.arcsin(np.clip(r / np.sqrt(rho2), 0.0, 1.0))
    theta = np.arctan2(sigma * cross, dot)
    return BarrierRows(value, drift, acceleration_gain(cgain, fr_i)), alpha - theta, length


# ------------------------------------------------------------------------------------------
# backup manoeuvres for a vertical solid moving at a constant velocity (zero for a static one)
RAY_GRID, RAY_REFINE = 33, 24
"""Samples of the coarse search and golden-section steps of :func:`ray_minimum`."""


def ray_minimum(origin: np.ndarray, direction: np.ndarray, reach: np.ndarray, distance, disc_centre=None):
    """``min_{s in [0, reach]} d(origin + s direction)`` per row, its minimiser and gradient there.

    ``origin``, ``direction`` (M, 2) (``direction`` a unit vector, or zero for the point itself);
    ``reach`` (M,); ``distance(points (K, 2)) -> (d (K,), normal (K, 2 or 3))`` a signed distance
    and its unit gradient. The minimum is found on ``RAY_GRID`` samples of ``[0, reach]``,
    refined by ``RAY_REFINE`` golden-section steps between the neighbours of the best sample
    (exact for a convex footprint, whose distance is convex along a line), and compared with the
    ray's start. For a disc footprint (``disc_centre`` (2,) given) the minimiser is exact in
    closed form: the foot of the centre on the ray, ``s* = clip((o - origin) . direction, 0,
    reach)``. Returns ``d* (M,), g (M, 2), s* (M,)``.
    """
    m = len(origin)
    if not direction.any():     # a point (the evasive circle of a static solid): no search
        d, g = distance(origin)
        return d, g[:, :2], np.zeros(m)
    if disc_centre is not None:
        s_star = np.clip(np.einsum("mk,mk->m", np.asarray(disc_centre)[None, :2] - origin, direction), 0.0, reach)
        d, g = distance(origin + s_star[:, None] * direction)
        return d, g[:, :2], s_star

    def along(t):   # d and gradient at origin + t direction, t (M, K)
        pts = origin[:, None, :] + t[..., None] * direction[:, None, :]
        d, g = distance(pts.reshape(-1, 2))
        return d.reshape(t.shape), g[:, :2].reshape(t.shape + (2,))

    grid = np.linspace(0.0, 1.0, RAY_GRID)[None, :] * reach[:, None]
    d_grid, _ = along(grid)
    best = grid[np.arange(m), np.argmin(d_grid, axis=1)]
    step = reach / (RAY_GRID - 1)
    lo, hi = np.maximum(best - step, 0.0), best + step
    ratio = 0.5 * (math.sqrt(5.0) - 1.0)
    for _ in range(RAY_REFINE):
        a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        d_ab, _ = along(np.stack((a, b), axis=1))
        left = d_ab[:, 0] <= d_ab[:, 1]
        hi, lo = np.where(left, b, hi), np.where(left, lo, a)
    s_star = 0.5 * (lo + hi)
    both, g = along(np.stack((np.zeros(m), s_star), axis=1))
    start = both[:, 0] <= both[:, 1]    # a minimum at the start: the distance grows along the ray
    pick = np.where(start, 0, 1)
    ar = np.arange(m)
    return both[ar, pick], g[ar, pick], np.where(start, 0.0, s_star)


def _unit(v: np.ndarray):
    norm = np.hypot(v[:, 0], v[:, 1])
    return np.where(norm[:, None] > 1e-9, v / np.maximum(norm, 1e-9)[:, None], 0.0), norm


def evasive_circle_centres(position: np.ndarray, fr_i: Frame, turn_accel: float, side: np.ndarray):
    """Centres (M, 2) and radii (M,) of the evasive turning circles of :func:`evasive_circle`.

    ``side`` (M,): ``+1`` the left turn, ``-1`` the right turn. The radius is
    ``rho = (V cos g)^2 / turn_accel``; the centre ``p + side rho e_chi`` (``e_chi`` is the
    horizontal left normal of the flight direction).
    """
    v_h = fr_i.speed * fr_i.cos_gamma
    rho = v_h * v_h / turn_accel
    return position[:, :2] + (side * rho)[:, None] * fr_i.e_chi[:, :2], rho


def evasive_circle(position: np.ndarray, fr_i: Frame, distance, solid_velocity: np.ndarray, reach: np.ndarray,
                   turn_accel: float, side: np.ndarray, margin, disc_centre=None) -> BarrierRows:
    """Keep-out of a vertical solid by the evasive turning circle (a certified backup).

    Parameters
    ----------
    position : (M, 3)
    fr_i : Frame
    distance : callable
        ``distance(points (K, 2)) -> (d (K,), normal (K, 2 or 3))``: the horizontal signed
        distance to the solid's footprint now, and its unit gradient.
    solid_velocity : (M, 2)
        ``w``, the solid's constant horizontal velocity (zero for a static solid).
    reach : (M,)
        How far along its track the solid is followed [m] (beyond, its distance only grows).
    turn_accel : float
        ``a``: the lateral acceleration the rate box guarantees at every speed of the envelope
        (the filter's ``turn_accel``).
    side : (M,)
        ``s``: ``+1`` the left turn, ``-1`` the right one.
    margin : float or (M,)
        Keep-out margin [m] beyond the footprint (protection radius and sampled-data margin).
    disc_centre : (2,), optional
        The footprint's centre when it is a disc (a cylinder): the minimum along the solid's
        track in closed form (:func:`ray_minimum`).

    Returns
    -------
    BarrierRows

    Notes
    -----
    The backup manoeuvre (Squires, Pierpaoli and Egerstedt 2018, constructive barrier
    certificates for fixed-wing vehicles): turn towards ``s`` at the lateral acceleration ``a``
    at constant speed. Its path is the circle of radius ``rho = v_h^2 / a`` (``v_h = V cos g``)
    about ``c = p + s rho e_chi``, which stays fixed while the manoeuvre is flown. The solid's
    footprint ``F`` moves on ``F + w tau``; the circle keeps it (grown by ``margin``) clear for
    ever iff the distance from ``c`` to every future footprint is at least ``rho``, i.e. in the
    solid's frame the ray ``c - w tau`` (``tau >= 0``) stays ``rho`` away from ``F``::

        h = min_{tau >= 0} d(c - w tau) - rho - margin        (static: h = d(c) - rho - margin).

    Lie derivative along eq. 1 (``e_h = (cos chi, sin chi)``, ``e_chi`` the left normal,
    ``de_chi/dt = -chi' e_h``, ``g`` the unit gradient of ``d`` at the minimiser; the envelope
    theorem): ``c' = v_h e_h - s rho chi' e_h + s rho' e_chi`` relative to the solid's
    ``w``, with ``rho' = 2 v_h (V' cos g - V sin g gamma') / a``, so::

        dh/dt = g . (v_h e_h - w) - s rho (g . e_h) chi' + (s g . e_chi - 1) rho'.

    The backup flies ``chi' = s a / v_h`` (the lateral acceleration ``V cos(g) chi' = a``) at
    ``V' = gamma' = 0`` and gives ``dh/dt = -g . w``: zero at an interior minimum along the ray
    ``-w``, ``>= 0`` at its start (the distance grows along it). On the boundary the CBF
    condition is met by a command inside the rate box, so ``h >= 0`` is control-invariant under
    the envelope. Slowing down (``rho' < 0``) only helps, as ``s g . e_chi - 1 <= 0``.
    """
    centres, rho = evasive_circle_centres(position, fr_i, turn_accel, side)
    back, _ = _unit(-solid_velocity)
    dist, g, _ = ray_minimum(centres, back, reach, distance, disc_centre)
    v_h = fr_i.speed * fr_i.cos_gamma
    e_h = np.stack((fr_i.e_chi[:, 1], -fr_i.e_chi[:, 0]), axis=1)
    g_e = np.einsum("mk,mk->m", g, e_h)
    radial = side * np.einsum("mk,mk->m", g, fr_i.e_chi[:, :2]) - 1.0
    d_rho = 2.0 * v_h / turn_accel      # d rho / d v_h
    gain = np.stack((radial * d_rho * fr_i.cos_gamma, -side * rho * g_e,
                     -radial * d_rho * fr_i.speed * fr_i.sin_gamma), axis=1)
    return BarrierRows(dist - rho - margin, v_h * g_e - np.einsum("mk,mk->m", g, solid_velocity), gain)


def straight_clearance(position: np.ndarray, fr_i: Frame, distance, solid_velocity: np.ndarray,
                       reach: np.ndarray, margin, disc_centre=None) -> BarrierRows:
    """Keep-out of a vertical solid by straight flight (the other certified backup).

    Parameters
    ----------
    position : (M, 3)
    fr_i : Frame
    distance : callable
        As :func:`evasive_circle`.
    solid_velocity : (M, 2)
        ``w``, the solid's constant horizontal velocity (zero for a static solid).
    reach : (M,)
        Length [m] of the relative path searched, beyond which the distance only grows.
    margin : float or (M,)
        Keep-out margin [m] beyond the footprint.
    disc_centre : (2,), optional
        As :func:`evasive_circle`.

    Returns
    -------
    BarrierRows

    Notes
    -----
    The backup holds course and speed. In the solid's frame the UAV then moves on the ray
    ``q(s) = p + s u_hat``, ``s >= 0``, along its relative horizontal velocity
    ``u = v_h e_h - w`` (``u_hat = u / |u|``; for a static solid ``u_hat = e_h``), and keeps the
    solid clear iff ``h >= 0`` with::

        h = min_{s >= 0} d(p + s u_hat) - margin

    (for a disc this is the collision cone's safe set, measured in metres). With ``s*`` the
    minimiser and ``g`` the unit gradient of ``d`` at ``q(s*)``, the envelope theorem gives
    ``dh/dp = g`` and ``dh/du_hat = s* g``; ``u_hat' = P u' / |u|`` (``P = I - u_hat u_hat'``)
    and ``u' = v_h' e_h + v_h chi' e_chi``, ``v_h' = V' cos g - V sin g gamma'``::

        dh/dt = g . u + (s* / |u|) (g . P e_h) v_h' + (s* v_h / |u|) (g . P e_chi) chi'.

    Straight flight (``u' = 0``) gives ``g . u``: zero at an interior minimum, ``>= 0`` at
    ``s* = 0`` (the distance grows along the ray), so ``h >= 0`` is invariant under the
    backup, which the rate box always contains.
    """
    v_h = fr_i.speed * fr_i.cos_gamma
    e_h = np.stack((fr_i.e_chi[:, 1], -fr_i.e_chi[:, 0]), axis=1)
    rel = v_h[:, None] * e_h - solid_velocity
    u_hat, speed = _unit(rel)
    dist, g, s_star = ray_minimum(position[:, :2], u_hat, reach, distance, disc_centre)
    g_u = np.einsum("mk,mk->m", g, u_hat)

    def projected(x):   # g . P x
        return np.einsum("mk,mk->m", g, x) - g_u * np.einsum("mk,mk->m", u_hat, x)

    k = s_star / np.maximum(speed, 1e-9)
    along = k * projected(e_h)
    gain = np.stack((along * fr_i.cos_gamma, k * v_h * projected(fr_i.e_chi[:, :2]),
                     -along * fr_i.speed * fr_i.sin_gamma), axis=1)
    return BarrierRows(dist - margin, np.einsum("mk,mk->m", g, rel), gain)


# ------------------------------------------------------------------------------------------
# turning-distance wall (a backup manoeuvre for a vehicle that cannot stop)
WALL_ALLOWANCE = 0.04
"""``q0`` of :func:`turning_wall`: the approach sine below which a flight is not yet counted as departing."""


def turning_wall(dist: np.ndarray, normal: np.ndarray, wall_velocity: np.ndarray, fr_i: Frame,
                 turn_accel: np.ndarray, horizontal: bool = True, allowance: float = WALL_ALLOWANCE,
                 hold: float = 0.0) -> BarrierRows:
    """Keep-out of a planar wall for a vehicle that can only turn.

    Parameters
    ----------
    dist : (M,)
        Distance to the wall beyond the required margin (the margin already subtracted).
    normal : (M, 3)
        Unit normal of the wall pointing to the allowed side (horizontal for a vertical wall).
    wall_velocity : (M, 3)
        Velocity of the wall (zero for a static one).
    fr_i : Frame
    turn_accel : (M,)
        ``a_n``, the acceleration the UAV is guaranteed to have for rotating its velocity away
        from the wall (the bank-limited turn for a vertical wall); at most ``0.92`` of what the
        rate box allows, see the notes.
    horizontal : bool
        A vertical wall (prism sides, geofence): the approach angle and the evasive turn are
        those of the horizontal velocity ``V cos(g)`` and the heading. Otherwise the wall is any
        plane and the velocity rotates in the plane of the velocity and the normal.
    allowance : float
        ``q0``, see the notes.
    hold : float
        Sampled data: with the controls held for ``hold`` seconds, the approach rate ``n . v``
        is taken at the middle of the hold, which adds ``hold / 2 * n . a`` to the gain (the
        rows then see that a turn towards the wall during the hold brings it closer).

    Notes
    -----
    With ``q = sin(beta) = -e . n`` the approach sine (``e`` the direction of flight) and
    ``R_t = V^2 / a_n`` the radius of the evasive turn, the UAV flying a turn of radius ``R_t``
    until parallel to the wall comes ``R_t (1 - cos beta)`` closer. The barrier counts a flight
    as approaching until it departs at ``q < -q0``, with the approach sine stretched to
    ``s = (q + q0) / (1 + q0) >= q``::

        h = dist - R_t (1 - sqrt(1 - s^2))  for q > -q0,     h = dist  otherwise,

    a subset of the manoeuvre-defined safe set ``dist >= R_t (1 - cos beta)`` (Squires,
    Pierpaoli and Egerstedt 2018, backup "turn away at the guaranteed rate"; the turning
    analogue of the braking distance of Wang, Ames and Egerstedt 2017). The allowance keeps a
    turn gain when flying parallel to the wall, so that a UAV inside the margin is turned away
    instead of creeping along it. The rate is ``(v - v_wall) . n - R_t' b - R_t (s / c_s)
    s'`` with ``b = 1 - c_s``, ``c_s = sqrt(1 - s^2)``, ``R_t' = 2 V V' / a_n`` (a_n held) and
    ``s' = q' / (1 + q0)``, ``q' = -cos(beta) (e' . m)``, ``m`` the unit direction of ``n``
    orthogonal to the flight direction; for a vertical wall ``e' . m = sigma chi'`` with
    ``sigma = sign(e_chi . n)``, and on an exact head-on approach (``|e_chi . n| < 1e-3``)
    ``sigma = -1``: the consistent right turn. The backup turn at ``a_avail`` gives
    ``dh/dt >= V (a_avail / a_n) s cos(beta) / ((1 + q0) c_s) - V q >= 0`` whenever
    ``a_n / a_avail <= 1 / (1 + q0)^2`` (0.92 for q0 = 0.04): the constraint is then feasible
    wherever the rate box contains the turn. For a convex obstacle the wall is its tangent plane
    at the closest point, which contains the obstacle; ignoring the curvature of the boundary is
    then conservative.
    """
    spd, cg, sg = fr_i.speed, fr_i.cos_gamma, fr_i.sin_gamma
    if horizontal:
        head = np.stack((fr_i.e_chi[:, 1], -fr_i.e_chi[:, 0], np.zeros(len(spd))), axis=1)
        q = -np.einsum("mk,mk->m", head, normal)
        side = np.einsum("mk,mk->m", fr_i.e_chi, normal)
        sigma = np.where(np.abs(side) < 1e-3, -1.0, np.sign(side))
        v_t = spd * cg
        rel_v = v_t[:, None] * head + (spd * sg)[:, None] * np.array([0.0, 0.0, 1.0]) - wall_velocity
        # d(e . m)/dt per unit of (V', chi', gamma')
        turn_gain = np.stack((np.zeros_like(spd), sigma, np.zeros_like(spd)), axis=1)
        speed_gain = np.stack((cg, np.zeros_like(spd), -spd * sg), axis=1)  # dV_t/dt
    else:
        ev = fr_i.e_v
        q = -np.einsum("mk,mk->m", ev, normal)
        n_perp = normal + q[:, None] * ev
        cb = np.sqrt(np.einsum("mk,mk->m", n_perp, n_perp))
        m_dir = np.where((cb > 1e-3)[:, None], n_perp / np.maximum(cb, 1e-12)[:, None], -fr_i.e_chi)
        v_t = spd
        rel_v = spd[:, None] * ev - wall_velocity
        turn_gain = np.stack((np.zeros_like(spd), cg * np.einsum("mk,mk->m", fr_i.e_chi, m_dir),
                              np.einsum("mk,mk->m", fr_i.e_gamma, m_dir)), axis=1)
        speed_gain = np.stack((np.ones_like(spd), np.zeros_like(spd), np.zeros_like(spd)), axis=1)
    q = np.clip(q, -1.0, 1.0)
    cos_beta = np.sqrt(np.maximum(1.0 - q * q, 0.0))
    approaching = q > -allowance
    s = np.where(approaching, (q + allowance) / (1.0 + allowance), 0.0)
    c_s = np.sqrt(np.maximum(1.0 - s * s, 0.0))
    bend = 1.0 - c_s
    r_t = v_t * v_t / turn_accel
    # s / c_s * cos(beta): finite as q -> 1 (the ratio cos(beta) / c_s tends to sqrt(1 + q0))
    ratio = np.where(c_s > 1e-12, cos_beta / np.maximum(c_s, 1e-12), np.sqrt(1.0 + allowance))
    turn = r_t * s * ratio / (1.0 + allowance)
    gain = turn[:, None] * turn_gain - (2.0 * v_t * bend / turn_accel)[:, None] * speed_gain
    if hold:
        gain = gain + 0.5 * hold * acceleration_gain(normal, fr_i)
    value = dist - r_t * bend
    drift = np.einsum("mk,mk->m", rel_v, normal)
    return BarrierRows(value, drift, gain)


def loiter_keep_in(position: np.ndarray, fr_i: Frame, normals: np.ndarray, offsets: np.ndarray,
                   turn_accel: float, margin: float, hold: float = 0.0) -> tuple[BarrierRows, np.ndarray]:
    """Keep-in of a convex polygon (a geofence) by the loiter-circle backup.

    Parameters
    ----------
    position : (N, 3)
    fr_i : Frame
    normals : (W, 3)
        Inward unit normals of the W walls (horizontal).
    offsets : (W,)
        ``n . x`` on each wall, so that the distance inside is ``n . x - offset``.
    turn_accel : float
        ``a_n``: the loiter radius is ``R_t = (V cos g)^2 / a_n``.
    margin : float
        Clearance kept from every wall [m].
    hold : float
        Sampled data, as in :func:`turning_wall`: the wall-normal speed is taken at the middle
        of the hold (adds ``hold / 2 * n . a`` to each row's gain).

    Returns
    -------
    rows : BarrierRows
        Arrays (N, W) and gains (N, W, 3), one row per wall, for the loiter side chosen.
    side : (N,)
        +1 for the left loiter, -1 for the right one.

    Notes
    -----
    The backup (Squires, Pierpaoli and Egerstedt 2018; Squires et al. 2019) is a loiter circle
    at the guaranteed turn, centred ``c = x + s R_t e_chi`` (``s = +1`` left, ``-1`` right).
    Safe set: for some side ``s`` the whole circle lies inside the polygon shrunk by the margin,
    ``h = max_s min_w (n_w . c_s - offset_w - R_t - margin) >= 0``. On the loiter the centre is
    fixed, so ``dh/dt = 0`` along the backup: the set is keepable wherever the rate box holds
    the turn, including at the polygon's corners, where per-wall turning distances conflict. The
    maximum over the sides is imposed on the side of larger value (nonsmooth max-composition,
    Glotfelter, Cortés and Egerstedt 2017), the minimum over walls as one row per wall. Rate:
    ``n . v + s R_t' (n . e_chi) - s R_t chi' (n . e_h) - R_t'`` with ``e_h`` the horizontal
    heading and ``R_t' = 2 V_t (V' cos g - V sin g gamma') / a_n``.
    """
    spd, cg, sg = fr_i.speed, fr_i.cos_gamma, fr_i.sin_gamma
    v_t = spd * cg
    r_t = v_t * v_t / turn_accel
    left = fr_i.e_chi
    head = np.stack((left[:, 1], -left[:, 0], np.zeros(len(spd))), axis=1)
    base = position @ normals.T - offsets[None, :]                      # (N, W)
    n_left = left @ normals.T                                           # (N, W)
    n_head = head @ normals.T
    val_l = base + r_t[:, None] * n_left - r_t[:, None] - margin
    val_r = base - r_t[:, None] * n_left - r_t[:, None] - margin
    side = np.where(val_l.min(axis=1) >= val_r.min(axis=1), 1.0, -1.0)
    value = np.where(side[:, None] > 0, val_l, val_r)
    vel = v_t[:, None] * head
    drift = vel @ normals.T
    dr = 2.0 * v_t / turn_accel                                          # dR_t / dV_t
    k = side[:, None] * n_left - 1.0                                     # (N, W): factor of R_t'
    gain = np.zeros(value.shape + (3,))
    gain[:, :, 0] = k * (dr * cg)[:, None]
    gain[:, :, 1] = -side[:, None] * r_t[:, None] * n_head
    gain[:, :, 2] = k * (-dr * spd * sg)[:, None]
    if hold:
        for w in range(len(normals)):
            gain[:, w] += 0.5 * hold * acceleration_gain(np.broadcast_to(normals[w], (len(spd), 3)), fr_i)
    return BarrierRows(value, drift, gain), side


__all__ = ["BarrierRows", "Frame", "frame", "acceleration_gain", "speed_min", "speed_max", "climb_rate",
           "descent_rate", "altitude_floor", "altitude_ceiling", "collision_cone", "separation",
           "cone_obstacle", "evasive_circle_centres", "evasive_circle", "straight_clearance", "side_tangent",
           "turning_wall",
           "WALL_ALLOWANCE", "loiter_keep_in"]
