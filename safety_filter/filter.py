"""The decentralized CBF-QP safety filter, one QP per UAV (docs/design.md, "The safety filter").

Each step, for every cooperative UAV separately, :class:`CBFSafetyFilter` solves

    minimise |z(u) - z(u_ref)|^2 + exact slack penalty
    subject to the rate box of FixedWing.rate_bounds (bank, load factor, thrust) and one CBF
    condition  gain . u >= -w (k h + drift)  per barrier of :mod:`safety_filter.barriers`

where ``z(u) = (sqrt(w_V) V', sqrt(w_chi) V cos(g) chi', sqrt(w_g) V gamma')`` are the weighted
along-track, lateral and normal accelerations. The bank angle and the load factor (and thrust)
are enforced exactly by the rate box; the barriers are

* envelope: speed band, climb and descent rate, altitude floor and ceiling (with the vertical
  braking distance of a pull-up or push-over);
* separation: a collision cone (C3BF, Thontepu et al.) on the ellipsoid that contains the
  protection cylinder, one row per neighbour of the simulator's sensing graph, with the
  right-hand rule of :func:`safety_filter.barriers.collision_cone` for symmetric encounters.
  Decentralized: a neighbour is read only from its edge's message in ``view.neighbours``
  (``heard``, ``age``; see "Heard neighbours" below), never from ``view.state``, whose row ``i``
  is UAV ``i``'s own state and is read for UAV ``i`` only. Responsibility ``w`` comes from the
  link (see "Responsibility" below). At most ``max_neighbour_rows`` rows: the most
  urgent neighbours (shortest time to reach the keep-out at the current closing speed) are kept;
  the others are counted (``rows_dropped``).
  The cone ignores time, so with a conflict look-ahead ``T`` a pair further than ``T`` seconds
  from its keep-out is phased in between ``T`` and ``2T`` (the rows are relaxed towards the
  bound the rate box implies), as conflict detection does with its look-ahead;
* obstacles (the nearest ``max_obstacle_rows`` within the sensing range): the maximum of one
  barrier per piece of the solid (Glotfelter, Cortés and Egerstedt 2017): for a cylinder or
  prism, static or slower than ``v_min``, the certified pieces of
  :mod:`safety_filter.obstacle_rows`; a collision cone on a sphere or on a faster cylinder's
  cross-section (a manned aircraft), a turning-distance wall on a faster prism's nearest side;
  and braking distances over the top and under the base; any other solid with a
  ``signed_distance`` gets the turning-distance wall of its tangent plane;
* geofence (optional box): the loiter-circle keep-in of
  :func:`safety_filter.barriers.loiter_keep_in`, which also holds in the corners.

Obstacles and the side rule: :mod:`safety_filter.obstacle_rows` (the certified pieces of solids
that are static or slower than ``v_min``, one backup manoeuvre per UAV for all of them, their
``obstacle_priority`` in the keep-out slack, and the side rule's half-plane).

Separation certified by a common turn (``separation_barrier = "turn"``, experimental). The
collision cone is the pair's straight-flight certificate, which a turn-rate bound does not keep.
The alternative row of :func:`safety_filter.kernels.turn_row` rests on one backup for every UAV:
the right turn at the common rate ``omega = turn_accel / v_max`` (flyable at every speed of the
envelope). Under it each UAV flies a circle of radius ``v_h / omega`` about a fixed centre and
the pair's relative position turns rigidly about the centres' difference, so the closest
approach is known in closed form and ``h`` (closest approach minus the keep-out) is constant
under both backups. Because the backup is the same for every pair, the rows of all of a UAV's
neighbours are met at once by its backup: with mutual links each UAV's row asks its own part of
``dh/dt`` to do no worse than its own backup part, minus half of ``k h``, which its backup meets
with equality, so the pairwise certificates are jointly feasible. Assumptions: every sensed
neighbour is co-altitude (conservative: no vertical pass); a one-way link or a non-cooperative
neighbour (flying straight) is not covered. Measured on circle-16/32/100 and paper-exp1..3 (seeds
0-2, no LoS either way) it needs the QP's slack more often than the cone on all but circle-16
and slows the formations (paper-exp1: about twice the time to the destination), so the cone
stays the default.

Sampled data. The simulator holds (phi, n, T) over a step of ``dt``. For an envelope barrier
with ``|h''| <= c`` over a hold, ``k dt <= 1`` gives
``h_{t+1} - m >= (1 - k dt)(h_t - m) - c dt^2 / 2``, so shrinking the safe set by
``m = c dt / (2 k)`` keeps the true one (``c`` is estimated once from eq. 1 over the envelope's
corners). The climb and descent rows need less: the argument uses only ``h'' >= -c``, and
only while the vertical rate ``w = V sin g`` is near its limit. Over a hold ``|w'| <= a_max``
and ``|w''| <= c_all`` (the two-sided bound), so a UAV whose ``w`` is below ``climb_max - r``,
``r = a_max dt + c_all dt^2 / 2``, at any instant of a hold stays below ``climb_max`` for the
rest of it; ``c`` is therefore the largest ``w''`` under a held command of the rate box at the
states with ``w`` in ``[climb_max - r, climb_max]`` (the descent row's is its mirror image). Under
a hold eq. 1 gives ``w'' = V' (cos g gamma' - sin g D_V / m) - V sin g gamma'^2`` (``D_V`` the
drag's speed derivative): climbing, the centripetal term only lowers it, so ``c`` is about
1.4 m/s^3 against ``c_all`` = 9.2 (dt = 0.1 s), and the climb row's bound 2.96 m/s, not 2.77,
lies above the autopilot's own guard (``0.98 climb_max`` = 2.94 m/s): at equal gains
(``envelope_gain`` = ``guard_gain``) a reference that meets the guard meets the row and is not
cut. (A longer hold widens the band and ``c`` with it: from dt = 0.13 s on the row lies below
the guard again, still certified.)
For the cones the relative path bends away from the straight line by at most
``a_rel dt^2 / 2`` per hold and a deficit decays by ``k dt`` per step, so the keep-out radius
is enlarged by ``m = a_rel dt (dt + 1/k) / 2``. The walls and the geofence take their normal
speed at the middle of the hold.

Heard neighbours (dead reckoning and its margin). Edge ``e`` carries the state
``(x, y, h, V, gamma, chi)`` of ``dst[e]`` as last heard by ``src[e]`` and the age ``tau`` of
that message (latency, plus the steps it was carried after drops). The neighbour is
dead-reckoned at constant velocity: ``p_hat = p + v tau`` with ``v = V e_v(gamma, chi)`` of the
message, velocity ``v_hat = v``. Assumed bound: a neighbour flies the same vehicle inside its
envelope, so its acceleration is at most ``a_max`` (``bounds["accel"]`` of
:func:`sampled_data_bounds`, the largest ``|a|`` the rate box allows). Then, since the message
was sent, its position deviates from ``p_hat`` by at most ``a_max tau^2 / 2`` and its velocity
from ``v_hat`` by at most ``a_max tau``. The keep-out is widened exactly as the sampled-data
margin above treats the hold (there the relative path bends by ``a_rel dt^2 / 2`` and the
velocity error ``a_rel dt`` acts over the barrier's decay time ``1 / (2k)``), with the hold
replaced by the age and the relative acceleration by the neighbour's own::

    radius(tau) = sep_radius + max(1, s) a_max tau (tau + 1/k) / 2
                = sep_radius + max(1, s) (a_max tau^2 / 2  +  a_max tau / (2k))
                                           position error    velocity error for the cone

in the ball's coordinates ``(x, y, s h)`` (``max(1, s)`` bounds how a true displacement grows
under the vertical scaling; ``s`` = ``vertical_scale``, ``k`` = ``separation_gain``). At the
defaults (``a_max`` about 13 m/s^2, ``k`` = 1/s) one second of age widens the keep-out by
about 13 m. The bound covers a neighbour that manoeuvres within its envelope; it does not cover
sensor noise in the broadcast state itself (unbounded in the fault model) nor a message
older than the stale bound (the simulator then removes the edge). The urgency used for the row
cap, the rows, the same-position check and the fallback's nearest threat all use the
dead-reckoned neighbour and its widened radius.

Responsibility from the link. A separation row of UAV ``i`` for ``j`` takes the share
``w = 1/2`` only when both UAVs act on the pair this step: ``j`` is cooperative, the reverse
edge exists (``mutual``), and ``j``'s own row for ``i`` survived ``j``'s row cap. Otherwise
``w = 1`` (a one-way link, a dropped reverse message, a reverse row left out by ``j``'s cap,
or a non-cooperative ``j``). The filter builds all UAVs' rows in one kernel call: it first
chooses every UAV's rows, then writes them, so the last condition is read from ``j``'s chosen
rows of the same step. This stands for what each UAV would announce in its broadcast (the
neighbours it keeps rows for); it is idealised as known without delay, while the states
themselves are the delayed messages. Rows with ``w = 1`` to a cooperative neighbour are
counted per UAV (``one_way_rows``).

Infeasibility is never silent: every soft row carries a slack with an exact (linear) plus a
quadratic penalty (the envelope's slack ``envelope_priority`` times dearer than separation's);
a row that no command in the rate box can satisfy is capped at the best the box can do and
reported. The QPs go to the solver ``config.solver`` names (:mod:`safety_filter.solvers`: the
exact compiled ``active-set`` pass by default, ``osqp`` per UAV, any qpsolvers backend); a QP
that OSQP leaves unfinished is solved exactly by the dual active set of
:func:`safety_filter.kernels.solve_batch` (status ``"exact active set (OSQP: ...)"``); a solve
that fails there too, a UAV below 1 m/s or a neighbour at the same position triggers the
fallback manoeuvre (maximum-bank turn away from the nearest threat and a climb or descent,
inside the envelope). Every call returns a :class:`fieldctl.simulator.FilterStepReport`:
``intervened`` (the weighted acceleration changed by more than ``intervention_tol``),
``infeasible`` (real infeasibility, see below), ``inaccurate`` (a deficit that was only the
solver's inaccuracy), ``fallback``, ``barrier_relaxed`` (a possible barrier violation, see
below), ``slack`` (the largest constraint deficit of the returned command, m/s^2),
``solve_time_s`` (the wall time of that UAV's own QP: update and solve), ``rows_dropped`` (the
sensed neighbours left out by the row cap), ``one_way_rows`` (rows taken with responsibility 1
to a cooperative neighbour), ``status`` (the solver's status text, ``", slack ..."`` when
infeasible or inaccurate, ``"fallback: <reason>"``), ``active_barriers`` (rows tight at the
solution, and ``thrust``, ``bank``, ``load_factor`` for a bound of the rate box) and
``violated_barriers`` (enforced rows whose barrier value is negative or whose condition the
command does not meet), and per barrier family (``BARRIER_FAMILIES``: separation, obstacle,
geofence, then each envelope row) ``relaxed_family`` (N, F) bool (a row of the family missed
by more than ``SLACK_TOL``, capped at what the rate box can reach, or uncontrollable while
violated; the fallback's families are judged on the fallback command) and ``active`` (N, F)
bool (a row of the family tight at the command flown, within ``ACTIVE_TOL`` as for
``active_barriers``, or relaxed: ``relaxed_family`` implies ``active``). A non-finite state or reference of a
filtered UAV, or a neighbour graph without heard messages, raises :class:`FilterInputError`; the
filter never returns a non-finite command.

Slack judged. A command that misses a row by more than ``SLACK_TOL`` (0.01 m/s^2) is either a
real infeasibility or the solver's inaccuracy (OSQP stops at a tolerance relative to ``|q|``,
about 1 m/s^2 at the defaults, and may return "solved inaccurate"). Such a UAV's QP is
re-solved exactly by the dual active set of :func:`safety_filter.kernels.solve_batch` (skipped
where the solver's own answer is exact, the ``active-set`` solver's): if the exact optimum needs no
slack above ``SLACK_TOL`` the QP was feasible and the step is ``inaccurate``, not
``infeasible`` (the command flown stays the solver's). The same judge runs on a UAV whose QP
failed (the fallback is flown either way). So ``infeasible`` means: the exact optimum needs
slack, a row was capped at what the rate box can reach or has no control authority while
violated, or no QP answer could be used (a fallback for a reason other than a solver failure
the exact re-solve overturns). ``barrier_relaxed`` marks the UAV-steps where the command flown
misses a separation, obstacle or geofence row by more than ``SLACK_TOL``, has such a row
capped or uncontrollable, or is the fallback, whatever the cause: the steps that may violate a
barrier, counted beside LoS (``filter_barrier_relaxed`` in the metrics).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence

import numpy as np

from fieldctl.errors import UserError
from fieldctl.obstacles import obstacle_distances
from fieldctl.simulator import BARRIER_FAMILIES, FilterStepReport
from fieldctl.vehicle import CHI, GAMMA, H, V

from . import barriers as bar
from . import kernels as kern
from .config import FilterConfig
from .obstacle_rows import ObstacleRows
from .qp import QPLayout
from .solvers import make_bank

ENV_NAMES = ("speed_min", "speed_max", "climb_rate", "descent_rate", "altitude_floor", "altitude_ceiling")
BOX_NAMES = ("thrust", "bank", "load_factor")
GEO_NAMES = ("geofence:x_min", "geofence:x_max", "geofence:y_min", "geofence:y_max")
# The report's families (fieldctl.simulator.BARRIER_FAMILIES): the three keep-out families, then
# each envelope row on its own. The rate box (thrust, bank, load factor) is a bound, not a
# barrier row, and is not a family (its tight bounds are in ``active_barriers``). A family
# without rows in a scenario (no obstacles, no geofence) is never active.
assert BARRIER_FAMILIES == ("separation", "obstacle", "geofence", *ENV_NAMES)
SPEED_FLOOR = 1.0
"""Below this speed [m/s] the model is meaningless for a fixed-wing; the UAV flies the fallback."""
SLACK_TOL = 1e-2
"""Slack [m/s^2] above which a step counts as infeasible (ten times OSQP's default tolerance here)."""
ACTIVE_TOL = 1e-2
"""Relative tolerance [m/s^2] within which a row or a box bound counts as active."""


class LazyTexts(Sequence):
    """A read-only list of N texts made on first access (the report's names and statuses).

    Most steps nobody reads them; building N strings per step would cost more than the QPs.
    """

    def __init__(self, count: int, make):
        self._count, self._make, self._done = count, make, {}

    def __len__(self) -> int:
        return self._count

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(self._count))]
        i = operator.index(i)
        if i < 0:
            i += self._count
        if not 0 <= i < self._count:
            raise IndexError(f"index {i} out of range for {self._count} UAVs")
        if i not in self._done:
            self._done[i] = self._make(i)
        return self._done[i]

    def __eq__(self, other):
        return list(self) == list(other) if isinstance(other, (list, tuple, Sequence)) else NotImplemented

    def __repr__(self) -> str:
        return repr(list(self))


class FilterInputError(UserError):
    """Numbers reaching the filter that it cannot act on (a non-finite state or reference)."""


def sampled_data_bounds(vehicle, samples: int = 5, dt: float | None = None) -> dict:
    """Bounds used for the sampled-data margins, estimated from eq. 1 over the envelope.

    For states across the speed band and the admissible flight-path angles, and every corner of
    the rate box held as constant (phi, n, T) (the simulator's zero-order hold), the second time
    derivative of each envelope barrier is taken by finite differences along eq. 1; the maxima are
    returned with the largest acceleration magnitude ``|a|`` (m/s^2) the box allows.

    With the hold ``dt`` [s] also ``"climb_rate"`` and ``"descent_rate"``: the one-sided bounds
    of the climb and descent rows (module docstring, "Sampled data"), the largest rise of the
    vertical rate's acceleration towards the limit over the states one hold can take to it
    (:func:`_near_limit_bound`); without ``dt`` both are ``"vertical_rate"``.
    """
    env = vehicle.envelope
    speeds = np.linspace(env.v_min, env.v_max, samples)
    rows = []
    for v in speeds:
        g_hi = math.asin(min(env.climb_rate_max / v, 1.0))
        g_lo = -math.asin(min(env.descent_rate_max / v, 1.0))
        for g in np.linspace(g_lo, g_hi, samples):
            rows.append((0.0, 0.0, 0.5 * (env.h_min + env.h_max), v, g, 0.3))
    st = np.array(rows)
    lo, hi = vehicle.rate_bounds(st)
    corners = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], float)
    out = {"speed": 0.0, "vertical_rate": 0.0, "altitude": 0.0, "accel": 0.0}
    delta = 1e-4
    for cnr in corners:
        u = lo + (hi - lo) * cnr
        ctrl = vehicle.controls_for_rates(st, u)

        def hdots(s, ctrl=ctrl):
            r = vehicle.rates(s, ctrl)
            fr = bar.frame(s)
            vr = r[:, 0] * fr.sin_gamma + fr.speed * fr.cos_gamma * r[:, 2]
            return r[:, 0], vr, fr.speed * fr.sin_gamma

        d = vehicle.derivatives(st, ctrl)
        a0, b0, c0 = hdots(st)
        a1, b1, c1 = hdots(st + delta * d)
        out["speed"] = max(out["speed"], float(np.max(np.abs(a1 - a0)) / delta))
        out["vertical_rate"] = max(out["vertical_rate"], float(np.max(np.abs(b1 - b0)) / delta))
        out["altitude"] = max(out["altitude"], float(np.max(np.abs(c1 - c0)) / delta))
        r = vehicle.rates(st, ctrl)
        acc = np.sqrt(r[:, 0] ** 2 + (st[:, V] * np.cos(st[:, GAMMA]) * r[:, 1]) ** 2 + (st[:, V] * r[:, 2]) ** 2)
        out["accel"] = max(out["accel"], float(acc.max()))
    out["climb_rate"] = out["descent_rate"] = out["vertical_rate"]
    if dt is not None:
        reach = out["accel"] * dt + 0.5 * out["vertical_rate"] * dt**2
        out["climb_rate"] = min(out["vertical_rate"], _near_limit_bound(vehicle, 1.0, reach, samples))
        out["descent_rate"] = min(out["vertical_rate"], _near_limit_bound(vehicle, -1.0, reach, samples))
    return out


def _near_limit_bound(vehicle, sense: float, reach: float, samples: int) -> float:
    """The largest ``sense * w''`` (``w = V sin g``, m/s^3) under a held command of the rate box,
    over the states whose ``sense * w`` lies within ``reach`` of the climb (``sense`` 1) or descent
    (-1) limit.

    The box is sampled inside as well as at its corners: ``w''`` is quadratic in gamma' (the
    centripetal ``-V sin g gamma'^2``), so its maximum may lie between them.
    """
    env = vehicle.envelope
    limit = env.climb_rate_max if sense > 0 else env.descent_rate_max
    rows = []
    for v in np.linspace(env.v_min, env.v_max, 2 * samples + 1):
        for w in np.linspace(limit - reach, limit, samples):
            g = sense * math.asin(min(max(w / v, -1.0), 1.0))
            rows.append((0.0, 0.0, 0.5 * (env.h_min + env.h_max), v, g, 0.3))
    levels = np.linspace(0.0, 1.0, samples)
    frac = np.array(np.meshgrid(levels, levels, levels)).reshape(3, -1).T
    st = np.repeat(np.array(rows), len(frac), axis=0)   # every state with every sampled command
    lo, hi = vehicle.rate_bounds(st)
    ctrl = vehicle.controls_for_rates(st, lo + (hi - lo) * np.tile(frac, (len(rows), 1)))
    d = vehicle.derivatives(st, ctrl)

    def w_dot(s):
        r = vehicle.rates(s, ctrl)
        return r[:, 0] * np.sin(s[:, GAMMA]) + s[:, V] * np.cos(s[:, GAMMA]) * r[:, 2]

    delta = 1e-5
    w_dd = (w_dot(st + delta * d) - w_dot(st - delta * d)) / (2.0 * delta)
    return max(0.0, float(np.max(sense * w_dd)))


class CBFSafetyFilter:
    """Decentralized CBF-QP safety filter on the virtual controls u = (V', chi', gamma').

    Follows the simulator's filter protocol: :meth:`reset` once per run, :meth:`filter` each step.
    See the module docstring for the QP, the barriers and the reports.

    Parameters
    ----------
    config : FilterConfig, optional
        Gains, margins, solver and row caps; the defaults when None (a scenario's
        ``[methods.cbf]`` table gives them for the ``cbf`` and ``field+cbf`` methods).

    Examples
    --------
    The paper's field through the filter on four UAVs swapping places on a circle:

    >>> from fieldctl.scenario import load_scenario
    >>> from fieldctl.simulator import simulate
    >>> from comparisons.methods import build_method
    >>> sc = load_scenario("circle-4")
    >>> controller, _ = build_method("field", sc, 0)
    >>> log = simulate(sc, controller, CBFSafetyFilter(), seed=0)
    >>> bool(log.filter_reports["intervened"].any()), log.separation.los_pairs
    (True, 0)
    """

    def __init__(self, config: FilterConfig | None = None):
        self.config = config or FilterConfig()
        self.vehicle = None
        self.last = {}

    # ------------------------------------------------------------------------------------
    def reset(self, scenario, vehicle) -> None:  # long: the margins derived one after another, each named once
        """Derive the barrier geometry and margins for ``scenario`` and set up one QP per UAV."""
        cfg = self.config
        if not hasattr(vehicle, "rate_bounds"):
            raise ValueError(f"the safety filter needs a vehicle with virtual controls (rate_bounds); "
                             f"got {getattr(vehicle, 'name', type(vehicle).__name__)}")
        dt = scenario.simulation.dt
        for key in ("separation_gain", "obstacle_gain", "envelope_gain"):
            if getattr(cfg, key) * dt > 1.0:
                raise ValueError(f"{key}: must satisfy {key} * dt <= 1 (dt = {dt} s), so at most {1.0 / dt:g}; "
                                 f"got {getattr(cfg, key)}")
        n = scenario.count
        if cfg.cooperative is not None and len(cfg.cooperative) != n:
            raise ValueError(f"cooperative: needs one flag per UAV ({n}), got {len(cfg.cooperative)}")
        self.vehicle = vehicle
        self.scenario = scenario
        self.rescued_total = 0
        """QPs OSQP left unfinished and the exact solver answered, since the reset (``_rescue_unfinished``)."""
        self.dt = dt
        self.count = n
        self.cooperative = np.ones(n, bool) if cfg.cooperative is None else np.array(cfg.cooperative, bool)
        env = vehicle.envelope
        self.envelope = env
        bounds = sampled_data_bounds(vehicle, dt=dt)
        self.bounds = bounds
        ke = cfg.envelope_gain
        self.margin_speed = bounds["speed"] * dt / (2.0 * ke)
        # one-sided and near the limit (module docstring, "Sampled data"): 0.04 m/s, not 0.23, at dt = 0.1 s
        self.margin_climb = bounds["climb_rate"] * dt / (2.0 * ke)
        self.margin_descent = bounds["descent_rate"] * dt / (2.0 * ke)
        self.margin_alt = bounds["altitude"] * dt / (2.0 * ke)
        # guaranteed accelerations at level flight (the rate box is widest there for chi' and gamma')
        level = np.array([[0.0, 0.0, 0.5 * (env.h_min + env.h_max), env.v_min, 0.0, 0.0]])
        lo, hi = vehicle.rate_bounds(level)
        self.turn_accel = cfg.turn_fraction * env.v_min * float(hi[0, 1])
        self.pull_up = cfg.turn_fraction * env.v_min * float(hi[0, 2])
        self.push_over = cfg.turn_fraction * env.v_min * float(-lo[0, 2])
        a_max = bounds["accel"]
        ks = cfg.separation_gain
        self.margin_sep = 0.5 * (2.0 * a_max) * dt * (dt + 1.0 / ks)
        kappa = cfg.horizontal_inflation
        self.sep_radius = kappa * (scenario.protection_radius + self.margin_sep)
        self.sep_height = (scenario.protection_height + self.margin_sep) / math.sqrt(1.0 - 1.0 / kappa**2)
        self.vertical_scale = self.sep_radius / self.sep_height
        self.sep_offset = cfg.head_on_offset * self.sep_radius
        self.margin_obs = 0.5 * a_max * dt * (dt + 1.0 / cfg.obstacle_gain)
        # the evasive circle's centre accelerates by at most about twice a_max over a hold
        self.margin_circle = 2.0 * self.margin_obs
        self.obs_margin = scenario.protection_radius if cfg.obstacle_margin is None else cfg.obstacle_margin
        self.obs_vmargin = (scenario.protection_height if cfg.obstacle_vertical_margin is None
                            else cfg.obstacle_vertical_margin)
        self.obstacles = tuple(scenario.obstacles)
        self.obstacle_rows = ObstacleRows(
            self.obstacles, cfg, env, vehicle, getattr(scenario.field_params, "side_rule", "none"), self.turn_accel,
            self.pull_up, self.push_over, self.obs_margin, self.obs_vmargin, self.margin_obs, self.margin_alt,
            self.margin_circle, dt)
        # A moving obstacle (a manned aircraft) is sensed from further away, as on a cooperative
        # surveillance picture (ADS-B): the sensing range plus what it covers in 2 look-aheads.
        speeds = np.array([float(np.hypot(*ob.velocity[:2])) for ob in self.obstacles])
        self._obstacle_reach = speeds * 2.0 * (cfg.look_ahead if cfg.look_ahead is not None else 5.0)
        # a static cylinder under the side rule is sensed further out, so that a UAV meeting it on
        # the wrong side still has room to turn to the prescribed one (obstacle_rows, "Side rule")
        side = np.array([self.obstacle_rows.side_rule_applies(ob) for ob in self.obstacles], bool)
        self._obstacle_reach = self._obstacle_reach + np.where(side, cfg.side_rule_reach, 0.0)
        self.sensing_range = (scenario.field_params.sensing_range if cfg.sensing_range is None else cfg.sensing_range)
        if cfg.geofence is not None:
            x0, x1, y0, y1 = (float(v) for v in cfg.geofence)
            need = 2.0 * (env.v_max**2 / self.turn_accel + self.obs_margin + self.margin_obs)
            if min(x1 - x0, y1 - y0) < need:
                raise ValueError(f"geofence: each side must be at least {need:.1f} m (two evasive turn radii at "
                                 f"v_max plus margins) for a UAV that cannot stop; got {x1 - x0:g} x {y1 - y0:g} m")
            self.geofence = (x0, x1, y0, y1)
        else:
            self.geofence = None
        self.layout = QPLayout(n_env=len(ENV_NAMES), n_sep=cfg.max_neighbour_rows,
                               n_obs=cfg.max_obstacle_rows if self.obstacles else 0,
                               n_geo=4 if self.geofence else 0)
        lay = self.layout
        # the rows of each keep-out family (contiguous), for the report's per-family flags; the
        # envelope rows are families 3.. one to one
        first = (lay.n_env, lay.n_env + lay.n_sep, lay.n_env + lay.n_sep + lay.n_obs, lay.n_barrier)
        self._family_rows = [(f, slice(first[f], first[f + 1])) for f in range(3) if first[f + 1] > first[f]]
        self.barrier_families = BARRIER_FAMILIES
        """The family names of the report's ``active`` / ``relaxed_family`` columns (read by the simulator)."""
        self.bank = make_bank(cfg.solver, self.layout, n, cfg)
        if self.bank.wants_csc:
            eq = self.bank.equilibration
            self._qp_scales = (eq.col, eq.entry_row, eq.entry_col)
        self.weights_sqrt = np.sqrt([cfg.weight_speed, cfg.weight_turn, cfg.weight_climb])
        # the envelope rows' bounds, in ENV_NAMES order, with their sampled-data margins
        env_bounds = (env.v_min + self.margin_speed, env.v_max - self.margin_speed,
                      env.climb_rate_max - self.margin_climb, env.descent_rate_max - self.margin_descent,
                      env.h_min + self.margin_alt, env.h_max - self.margin_alt)
        look_ahead = 0.0 if cfg.look_ahead is None else float(cfg.look_ahead)
        # a neighbour's deviation from its dead-reckoned message, in the ball's coordinates (x, y, s h)
        self.age_accel = max(1.0, self.vertical_scale) * a_max
        # the common turn of the separation certificate: a rate every UAV of the envelope can fly
        # (a lateral acceleration v_h omega <= v_max omega = turn_accel)
        self.turn_rate = self.turn_accel / env.v_max if cfg.separation_barrier == "turn" else 0.0
        self._env_bounds = kern.EnvelopeBounds(*(float(v) for v in env_bounds))
        self._row_params = kern.RowParams(
            pull_up=self.pull_up, push_over=self.push_over, envelope_gain=float(cfg.envelope_gain),
            separation_gain=float(cfg.separation_gain), vertical_scale=self.vertical_scale, sep_radius=self.sep_radius,
            sep_offset=self.sep_offset, look_ahead=look_ahead, speed_floor=SPEED_FLOOR, age_accel=self.age_accel,
            turn_rate=self.turn_rate, conflicts_only=cfg.separation_hold == "conflicts")
        self._none, self._no_command, self._no_codes = np.zeros(0, np.intp), np.zeros((0, 3)), np.zeros(0, np.int64)
        self._params_cache = None   # (config, bank, (QPParams, SettleParams)): see _kernel_params
        nb = self.layout.n_barrier
        # scratch of the compiled kernels, reused every step (nothing here leaves the filter)
        shapes = {"st": (n, 6), "frames": (n, 8), "gain": (n, nb, 3), "b": (n, nb), "relax": (n, nb),
                  "priority": (n, nb),
                  "rows_z": (n, nb, 3), "b_req": (n, nb), "b_qp": (n, nb), "scale": (n, 3), "z_lo": (n, 3),
                  "z_hi": (n, 3), "q": (n, 5), "lower": (n, 5 + nb), "upper": (n, 5 + nb),
                  "csc": (n, self.layout.pattern().nnz), "rows": (n, nb, 3)}
        flags = {"finite": (n,), "filtered": (n,), "ok": (n,), "nonfinite": (n,), "keep_row": (n, nb),
                 "capped": (n, nb), "uncontrollable": (n, nb), "certified": (n, nb)}
        self._work = {**{k: np.empty(v) for k, v in shapes.items()},
                      **{k: np.empty(v, bool) for k, v in flags.items()},
                      **{k: np.empty(n, np.intp) for k in ("fb_code", "fb_arg", "solve")}}
        self.last = {}

    # ------------------------------------------------------------------------------------
    @staticmethod
    def _messages(graph, n_edges: int):
        """The graph's per-edge messages as the kernels take them: ``heard`` (E, 6), ``age`` (E,), ``mutual`` (E,).

        The filter reads a neighbour only as heard: a graph without messages is an error, not a
        licence to read the true states. A graph without ``mutual`` is taken as all one-way.
        """
        heard = getattr(graph, "heard", None)
        if heard is None:
            raise FilterInputError("safety filter: the view's neighbour graph carries no heard messages "
                                   "(heard, age); build it with NeighbourGraph.from_states or with_messages")
        heard = np.ascontiguousarray(heard, np.float64)
        age = getattr(graph, "age", None)
        age = np.zeros(n_edges) if age is None else np.ascontiguousarray(age, np.float64)
        mutual = getattr(graph, "mutual", None)
        mutual = np.zeros(n_edges, bool) if mutual is None else np.ascontiguousarray(mutual, bool)
        if heard.shape != (n_edges, 6) or age.shape != (n_edges,) or mutual.shape != (n_edges,):
            raise FilterInputError(f"safety filter: the neighbour graph's messages must be heard ({n_edges}, 6), age "
                                   f"and mutual ({n_edges},); got {heard.shape}, {age.shape} and {mutual.shape}")
        return heard, age, mutual

    # ------------------------------------------------------------------------------------
    def filter(self, view, u_ref: np.ndarray):
        """Filter the virtual controls ``u_ref`` (N, 3) of one step; returns ``(u, FilterStepReport)``.

        The rows, the QP data and the report's figures come from the compiled kernels of
        :mod:`safety_filter.kernels`; obstacles, the geofence and the fallback are added here.
        """
        if self.vehicle is None:
            raise RuntimeError("CBFSafetyFilter.filter called before reset(scenario, vehicle)")
        lay = self.layout
        state, u_ref = np.asarray(view.state, float), np.asarray(u_ref, float)
        n = len(state)
        if state.shape != (self.count, 6):
            raise FilterInputError(f"state must have shape ({self.count}, 6) (the UAVs of the scenario the filter "
                                   f"was reset for), got {state.shape}")
        if u_ref.shape != (n, 3):
            raise FilterInputError(f"u_ref must have shape ({n}, 3), got {u_ref.shape}")
        active = np.asarray(view.active, bool)
        graph = view.neighbours
        src, dst = np.asarray(graph.src, np.intp), np.asarray(graph.dst, np.intp)
        heard, age, mutual = self._messages(graph, len(src))
        inp = kern.UavInputs(state=state, u_ref=u_ref, active=active, cooperative=self.cooperative)
        uav, rows_out, edges = self._row_scratch(n, len(src))
        bad_state, bad_ref, dropped, m, n_fb = kern.uav_rows(
            inp, kern.Messages(src=src, dst=dst, heard=heard, age=age, mutual=mutual), self._env_bounds,
            self._row_params, lay.n_sep, uav, rows_out, edges)
        if bad_state >= 0:
            raise FilterInputError(f"safety filter: UAV {bad_state} has a non-finite state {state[bad_state].tolist()} "
                                   f"at t = {view.t:.2f} s; the filter cannot act on it")
        if bad_ref >= 0:
            raise FilterInputError(f"safety filter: the reference command of UAV {bad_ref} is non-finite "
                                   f"{u_ref[bad_ref].tolist()} at t = {view.t:.2f} s")
        lo, hi = self.vehicle.rate_bounds(uav.st)
        self._edges = (src, dst, edges.scaled, edges.kept, edges.nb)
        outside = self._keep_out_rows(view.t, uav.st, uav.filtered, u_ref, rows_out)
        qp, x, status, times, rescued = self._solve(inp, uav, rows_out, lo, hi, m)
        report_out, reasons = self._settle(inp, uav, rows_out, qp, kern.Solutions(x=x, status=status, times=times),
                                           m, n_fb, lo, hi)
        # the step's scratch, one object (for diagnosis; the kernels take its groups)
        self._scratch = kern.Scratch(uav=uav, rows=rows_out, edges=edges, qp=qp, report=report_out)
        # the last step's rows, for diagnosis: barrier values, neighbour/obstacle ids, normalised bounds and
        # deficits (m/s^2), the weighted accelerations, the neighbours left out, and per edge the dead-reckoned
        # neighbour (position, velocity), its widened keep-out radius, its scaled distance, whether it was used
        # and whether it got a row
        self.last = {"value": rows_out.value, "used": rows_out.used, "ids": rows_out.ids, "b": qp.b_hat,
                     "deficit": report_out.deficit, "z": report_out.z, "z_ref": qp.z_ref,
                     "dropped_neighbours": int(dropped), "solved": m,
                     "resolved": getattr(self.bank, "last_resolved", self._none),
                     "edges": {"src": src, "dst": dst, "kept": edges.kept, "row": edges.row, "neighbour": edges.nb,
                               "radius": edges.radius, "scaled": edges.scaled}}
        return report_out.u, self._step_report(active, self._scratch, reasons, rescued, outside)

    def _row_scratch(self, n: int, n_edges: int):
        """The scratch of :func:`safety_filter.kernels.uav_rows`: ``(UavScratch, RowScratch, EdgeScratch)``."""
        # what the report and self.last hand out is fresh each step; the rest is reused (self._work)
        ws, nb = self._work, self.layout.n_barrier
        value, used = np.empty((n, nb)), np.empty((n, nb), bool)
        rows_dropped, one_way = np.empty((2, n), np.intp)
        (kept, row), (scaled, radius) = np.empty((2, n_edges), bool), np.empty((2, n_edges))
        uav = kern.UavScratch(st=ws["st"], finite=ws["finite"], filtered=ws["filtered"], fr=ws["frames"],
                              fb_code=ws["fb_code"], fb_arg=ws["fb_arg"], force_fb=np.empty(n, bool),
                              solve=ws["solve"], rows_dropped=rows_dropped, one_way=one_way)
        rows_out = kern.RowScratch(value=value, gain=ws["gain"], b=ws["b"], used=used, ids=np.empty((n, nb), np.intp),
                                   relax=ws["relax"], priority=ws["priority"], certified=ws["certified"])
        edges = kern.EdgeScratch(kept=kept, scaled=scaled, order=np.empty(n_edges, np.intp), nb=np.empty((n_edges, 6)),
                                 radius=radius, row=row)
        return uav, rows_out, edges

    def _keep_out_rows(self, t: float, st, filtered, u_ref, rows_out) -> np.ndarray:
        """The rows of the nearest sensed obstacles and the geofence into ``rows_out``; returns ``outside_safe_set``."""
        cfg, lay, n = self.config, self.layout, len(st)
        fr = bar.frame(st) if (self.obstacles or self.geofence is not None) else None
        base_obs = lay.n_env + lay.n_sep
        rows_out.priority[:] = 1.0
        rows_out.certified[:] = False
        outside = np.zeros(n, bool)
        if lay.n_obs and self.obstacles:
            dist_all, _ = obstacle_distances(self.obstacles, st[:, :3], t)
            sensed = (dist_all < self.sensing_range + self._obstacle_reach[None, :]) & filtered[:, None]
            k_all = dist_all.shape[1]
            masked = np.where(sensed, dist_all, np.inf)
            if k_all > lay.n_obs:
                pick = np.argpartition(masked, lay.n_obs - 1, axis=1)[:, :lay.n_obs]
            else:
                pick = np.tile(np.arange(k_all), (n, 1))
            outside = self.obstacle_rows.write(pick, masked, st, fr, u_ref, t, base_obs, rows_out)
            self._obstacle_distances = dist_all
            self._t = t
        else:
            self._obstacle_distances = None
        # geofence rows: the loiter-circle keep-in
        if self.geofence is not None:
            x0, x1, y0, y1 = self.geofence
            base_geo = base_obs + lay.n_obs
            normals = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
            offsets = np.array([x0, -x1, y0, -y1])
            rows, _ = bar.loiter_keep_in(st[:, :3], fr, normals, offsets, self.turn_accel,
                                         self.obs_margin + self.margin_obs, hold=self.dt)
            cols = slice(base_geo, base_geo + 4)
            rows_out.value[:, cols] = rows.value
            rows_out.gain[:, cols] = rows.gain
            rows_out.b[:, cols] = -(cfg.obstacle_gain * rows.value + rows.drift)
            rows_out.used[:, cols] = filtered[:, None]
        return outside

    def _kernel_params(self):
        """``(QPParams, SettleParams)``: the parameters of :func:`safety_filter.kernels.qp_rows` and ``settle``.

        They depend on the (frozen) configuration, the weights and the bank only: built at the first
        step after a reset or a change of bank (a subclass installs its own after ``reset``), then reused.
        """
        cfg, bank = self.config, self.bank
        cached = self._params_cache
        if cached is not None and cached[0] is cfg and cached[1] is bank:
            return cached[2]
        weights, n_env = self.weights_sqrt, self.layout.n_env
        qp_params = kern.QPParams(weight_speed=float(weights[0]), weight_turn=float(weights[1]),
                                  weight_climb=float(weights[2]), speed_floor=SPEED_FLOOR,
                                  slack_linear=float(cfg.slack_linear), envelope_priority=float(cfg.envelope_priority),
                                  n_env=n_env, osqp_values=bank.wants_csc)
        settle_params = kern.SettleParams(
            intervention_tol=float(cfg.intervention_tol), slack_tol=SLACK_TOL, active_tol=ACTIVE_TOL, n_env=n_env,
            ok_codes=bank.ok_codes, exact_codes=getattr(bank, "exact_codes", self._no_codes))
        self._params_cache = (cfg, bank, (qp_params, settle_params))
        return qp_params, settle_params

    def _solve(self, inp, uav, rows_out, lo, hi, m: int):
        """The QPs of the ``m`` UAVs ``uav.solve[:m]``, solved: ``(QPScratch, x, status, times, rescued)``."""
        lay, ws, n = self.layout, self._work, len(lo)
        z_ref = np.empty((n, 3))
        qp = kern.QPScratch(lo=lo, hi=hi, scale=ws["scale"], rows_z=ws["rows_z"], b_hat=np.empty((n, lay.n_barrier)),
                            b_req=ws["b_req"], b_qp=ws["b_qp"], keep_row=ws["keep_row"], capped=ws["capped"],
                            uncontrollable=ws["uncontrollable"], z_lo=ws["z_lo"], z_hi=ws["z_hi"], z_ref=z_ref,
                            q=ws["q"], lower=ws["lower"], upper=ws["upper"])
        wants_csc, (qp_params, _) = self.bank.wants_csc, self._kernel_params()
        solve_idx = uav.solve[:m]
        data = ws["csc" if wants_csc else "rows"]
        kern.qp_rows(inp, uav, rows_out, qp, solve_idx, data, qp_params)
        q, lower, upper, data = qp.q[:m], qp.lower[:m], qp.upper[:m], data[:m]
        if wants_csc:   # OSQP is handed its QPs equilibrated, as OSQPBank.solver_data makes them
            kern.equilibrate(q, lower, upper, data, *self._qp_scales)
        x, status, times = self.bank.solve(solve_idx, q, lower, upper, data)
        rescued = self._rescue_unfinished(solve_idx, x, status, ws, z_ref) if wants_csc else {}
        return qp, x, status, times, rescued

    def _settle(self, inp, uav, rows_out, qp, solutions, m: int, n_fb: int, lo, hi):
        """The commands and the report's figures with the fallback: ``(ReportScratch, {uav: fallback reason})``."""
        ws, n, nb = self._work, len(lo), self.layout.n_barrier
        st, force_fb, fb_code, fb_arg, solve_idx = uav.st, uav.force_fb, uav.fb_code, uav.fb_arg, uav.solve[:m]
        (tight, violated), (u, z) = np.empty((2, n, nb), bool), np.empty((2, n, 3))
        (infeasible, intervened, relaxed, suspect), (slack, solve_time) = np.empty((4, n), bool), np.empty((2, n))
        report_out = kern.ReportScratch(ok=ws["ok"][:m], solve_time=solve_time, codes=np.empty(n, np.int64), u=u, z=z,
                                        slack=slack, infeasible=infeasible, intervened=intervened, tight=tight,
                                        violated=violated, box_tight=np.empty((n, 3), bool),
                                        deficit=np.empty((n, nb)), nonfinite=ws["nonfinite"], suspect=suspect,
                                        relaxed=relaxed)
        _, settle_params = self._kernel_params()
        reasons, speed = {}, st[:, V]
        for _ in range(2):  # twice only when a QP failed: its UAV then flies the fallback
            fb = np.flatnonzero(force_fb) if n_fb else self._none
            for i in fb.tolist():
                if i in reasons:
                    continue
                if speed[i] < SPEED_FLOOR:
                    reasons[i] = f"speed {speed[i]:.3g} m/s below {SPEED_FLOOR:g} m/s"
                elif fb_code[i] == 1:
                    reasons[i] = f"neighbour {int(fb_arg[i])} reports a non-finite state"
                elif fb_code[i] == 2:
                    reasons[i] = f"neighbour {int(fb_arg[i])} at the same position"
                else:
                    reasons[i] = f"QP failed ({self.bank.status_text(report_out.codes[i])})"
            u_fb = self._fallback(fb, st, lo, hi) if len(fb) else self._no_command
            failed, n_nonfinite = kern.settle(solutions, solve_idx, kern.Fallback(idx=fb, u=u_fb), inp, uav, rows_out,
                                              qp, report_out, settle_params)
            if not failed:
                break
            force_fb[solve_idx[~report_out.ok]] = True
            n_fb = int(np.count_nonzero(force_fb))
        if n_nonfinite:  # defensive: never hand back a non-finite command
            bad = np.flatnonzero(report_out.nonfinite)
            u[bad] = self._fallback(bad, st, lo, hi)
            for i in bad.tolist():
                reasons[i] = "non-finite solution"
            force_fb[bad] = True
            relaxed[bad] = True
        return report_out, reasons

    def _step_report(self, active, sc, reasons: dict, rescued: dict, outside) -> FilterStepReport:
        """The step's :class:`fieldctl.simulator.FilterStepReport` from its scratch ``sc`` (after the slack judge)."""
        rep, qp, uav, ids, n = sc.report, sc.qp, sc.uav, sc.rows.ids, len(active)
        force_fb, slack, infeasible, codes, tight = uav.force_fb, rep.slack, rep.infeasible, rep.codes, rep.tight
        inaccurate = self._judge(rep.suspect, infeasible, qp.z_ref)
        texts = self.bank.status_text
        # the texts are made when read, perhaps steps later: keep this step's masks, not the scratch
        filtered_now, active_now = uav.filtered.copy(), active.copy()

        def status_of(i: int) -> str:
            if not filtered_now[i]:
                return "not filtered (non-cooperative)" if active_now[i] else "inactive"
            if force_fb[i]:
                why = "; the exact re-solve meets every row (solver inaccuracy)" if inaccurate[i] else ""
                return f"fallback: {reasons[i]}{why}"
            text = texts(codes[i])
            if i in rescued:
                text = f"exact active set (OSQP: {texts(rescued[i])})"
            if inaccurate[i]:
                return text + f", slack {slack[i]:.3g} m/s^2 (solver inaccuracy: the exact re-solve meets every row)"
            return text + f", slack {slack[i]:.3g} m/s^2" if infeasible[i] else text

        # per barrier family (BARRIER_FAMILIES): relaxed = a row missed by more than SLACK_TOL,
        # capped at what the rate box reaches, or uncontrollable while violated; active = a row
        # tight at the command flown (as active_barriers) or relaxed (so relaxed implies active)
        row_relaxed = (rep.deficit > SLACK_TOL) | (qp.capped & qp.keep_row) | qp.uncontrollable
        row_relaxed &= filtered_now[:, None]
        fam_active, fam_relaxed = self._per_family(tight | row_relaxed), self._per_family(row_relaxed)
        return FilterStepReport(intervened=rep.intervened, infeasible=infeasible, fallback=force_fb & filtered_now,
                                slack=slack, solve_time_s=rep.solve_time, status=LazyTexts(n, status_of),
                                active_barriers=LazyTexts(n, lambda i: self._names(i, tight, ids, rep.box_tight)),
                                violated_barriers=LazyTexts(n, lambda i: self._names(i, rep.violated, ids)),
                                inaccurate=inaccurate, barrier_relaxed=rep.relaxed, rows_dropped=uav.rows_dropped,
                                one_way_rows=uav.one_way, outside_safe_set=outside & filtered_now,
                                certified_relaxed=(row_relaxed & sc.rows.certified).any(axis=1),
                                active=fam_active, relaxed_family=fam_relaxed, families=BARRIER_FAMILIES)

    def _per_family(self, rows: np.ndarray) -> np.ndarray:
        """(N, F) bool: any row of each family of ``BARRIER_FAMILIES`` set in ``rows`` (N, n_barrier).

        Vectorised over the UAVs (a loop over the three keep-out families only)."""
        by_row = np.ascontiguousarray(rows.T)
        n_env = self.layout.n_env
        out = np.zeros((len(BARRIER_FAMILIES), rows.shape[0]), bool)
        out[3:3 + n_env] = by_row[:n_env]
        for f, cols in self._family_rows:
            np.logical_or.reduce(by_row[cols], axis=0, out=out[f])
        return out.T

    def _rescue_unfinished(self, solve_idx, x, status, ws, z_ref) -> dict:
        """The QPs OSQP left unfinished (a status it does not vouch for, or a non-finite answer),
        solved exactly by :func:`safety_filter.kernels.solve_batch` instead of flying the fallback.

        ``x`` and ``status`` are replaced in place where the exact solve succeeds (status 1).
        Returns ``{uav: OSQP's status}`` of the rescued QPs, for the report's status text.
        """
        bad = np.flatnonzero(~self.bank.ok(status) | ~np.isfinite(x).all(axis=1))
        if not len(bad):
            return {}
        cfg, lay = self.config, self.layout
        idx = solve_idx[bad]
        lower, upper = lay.bounds(ws["z_lo"][idx], ws["z_hi"][idx], ws["b_qp"][idx])
        q = lay.linear_cost(z_ref[idx], cfg.slack_linear, cfg.envelope_priority)
        exact, code = kern.solve_batch(np.ascontiguousarray(ws["rows_z"][idx]), lower, upper, q,
                                       cfg.slack_quadratic, lay.n_env, 200)
        good = (code == 1) & np.isfinite(exact).all(axis=1)
        rescued = {int(i): int(c) for i, c in zip(idx[good], status[bad[good]])}
        x[bad[good]] = exact[good]
        status[bad[good]] = 1
        self.rescued_total += len(rescued)
        return rescued

    def _judge(self, suspect, infeasible, z_ref):
        """Slack judged: real infeasibility apart from solver inaccuracy (see the module docstring).

        ``suspect`` (from :func:`safety_filter.kernels.settle`) marks the UAVs whose infeasible
        verdict rests on the solver alone: a failed solve, or a slack above ``SLACK_TOL`` from a
        solution that is not exact, with no capped or uncontrollable row. Their QPs are re-solved
        exactly (:func:`safety_filter.kernels.solve_batch`); where the exact optimum needs no slack
        above ``SLACK_TOL`` the hard QP was feasible: ``infeasible`` is cleared (in place) and
        ``inaccurate`` set (the command flown stays the solver's, or the fallback). Returns
        ``inaccurate`` (N,) bool.
        """
        inaccurate = np.zeros(len(suspect), bool)
        idx = np.flatnonzero(suspect)
        if len(idx):
            ws, cfg, lay = self._work, self.config, self.layout
            lower, upper = lay.bounds(ws["z_lo"][idx], ws["z_hi"][idx], ws["b_qp"][idx])
            q = lay.linear_cost(z_ref[idx], cfg.slack_linear, cfg.envelope_priority)
            x, status = kern.solve_batch(np.ascontiguousarray(ws["rows_z"][idx]), lower, upper, q,
                                         cfg.slack_quadratic, lay.n_env, 100)
            fine = (status == 1) & np.isfinite(x).all(axis=1) & (np.maximum(x[:, 3], x[:, 4]) <= SLACK_TOL)
            inaccurate[idx[fine]] = True
            infeasible[idx[fine]] = False
        return inaccurate

    def last_qps(self):
        """The QPs the last :meth:`filter` call solved, as :class:`QPLayout` writes them (not equilibrated).

        Returns ``(idx, q, lower, upper, rows)``: the UAVs, ``q`` (M, 5), the bounds (M, 5 + R)
        and the barrier rows (M, R, 3) in the weighted coordinates. Built from the filter's
        scratch, so it describes the last step only until the next call.
        """
        if not self.last:
            raise RuntimeError("CBFSafetyFilter.last_qps called before filter()")
        ws, lay, cfg = self._work, self.layout, self.config
        idx = ws["solve"][:self.last["solved"]].copy()
        q = lay.linear_cost(self.last["z_ref"][idx], cfg.slack_linear, cfg.envelope_priority)
        lower, upper = lay.bounds(ws["z_lo"][idx], ws["z_hi"][idx], ws["b_qp"][idx])
        return idx, q, lower, upper, ws["rows_z"][idx]

    def _names(self, i: int, mask: np.ndarray, ids: np.ndarray, box: np.ndarray | None = None) -> tuple:
        """The barrier names of UAV ``i`` whose entries of ``mask`` (N, rows) are set, then its box bounds."""
        names = [self._row_name(r, int(ids[i, r])) for r in np.flatnonzero(mask[i]).tolist()]
        if box is not None:
            names += [BOX_NAMES[c] for c in np.flatnonzero(box[i]).tolist()]
        return tuple(names)

    def _row_name(self, r: int, ident: int) -> str:
        lay = self.layout
        if r < lay.n_env:
            return ENV_NAMES[r]
        if r < lay.n_env + lay.n_sep:
            return f"separation:{int(ident)}"
        if r < lay.n_env + lay.n_sep + lay.n_obs:
            return f"obstacle:{int(ident)}"
        return GEO_NAMES[r - lay.n_env - lay.n_sep - lay.n_obs]

    # ------------------------------------------------------------------------------------
    def _fallback(self, idx: np.ndarray, st, lo, hi) -> np.ndarray:
        """The fallback manoeuvre for UAVs ``idx``: maximum-bank turn away, climb or descend.

        The nearest threat is the nearest sensed neighbour (spheroidal distance to its heard state,
        dead-reckoned) or obstacle (signed distance). The turn is away from its bearing, and to
        the right when it is dead ahead, behind or coincident (the consistent right-hand rule);
        the vertical sense is away from the threat, and for a tie the lower-numbered UAV climbs (so
        a coincident pair splits), reversed near the altitude floor or ceiling. The flight-path
        angle is driven towards 90 % of the climb or descent limit and the speed towards mid-band,
        everything clipped to the rate box, so the command is flyable and keeps the envelope. Below the speed floor the
        box of eq. 1 is degenerate (the induced drag grows as 1/V^2), so the box at ``v_min`` is
        used: the command is then the recovery a pilot would fly, not a box-limited one.
        """
        env = self.envelope
        out = np.empty((len(idx), 3))
        src, dst, scaled, kept, neighbour = getattr(self, "_edges", (np.zeros(0, int),) * 3 + (np.zeros(0, bool),
                                                                                              np.zeros((0, 6))))
        src, dst, scaled, neighbour = src[kept], dst[kept], scaled[kept], neighbour[kept]
        # below the speed floor eq. 1's box is degenerate (induced drag ~ 1/V^2): use the box at v_min
        slow = st[idx, V] < SPEED_FLOOR
        if slow.any():
            probe = st[idx].copy()
            probe[slow, V] = env.v_min
            lo_s, hi_s = self.vehicle.rate_bounds(probe)
            lo, hi = lo.copy(), hi.copy()
            lo[idx[slow]], hi[idx[slow]] = lo_s[slow], hi_s[slow]
        for r, i in enumerate(idx):
            rel = None
            tie = 1.0
            best = np.inf
            mine = np.flatnonzero(src == i)
            if len(mine):
                e = mine[np.argmin(scaled[mine])]
                best = scaled[e]
                rel = neighbour[e, :3] - st[i, :3]   # the neighbour as heard, dead-reckoned
                tie = 1.0 if i < dst[e] else -1.0
            od = getattr(self, "_obstacle_distances", None)
            if od is not None and od.shape[1]:
                k = int(np.argmin(od[i]))
                if od[i, k] < best:
                    _, nrm = obstacle_distances((self.obstacles[k],), st[i:i + 1, :3], self._t)
                    rel = -nrm[0, 0]
                    tie = 1.0
            chi = st[i, CHI]
            if rel is None:
                side, vert = -1.0, 0.0
            else:
                cross = math.cos(chi) * rel[1] - math.sin(chi) * rel[0]
                scale_ = max(math.hypot(rel[0], rel[1]), 1e-9)
                side = -1.0 if cross / scale_ > 1e-6 or abs(cross / scale_) <= 1e-6 else 1.0
                vert = -1.0 if rel[2] > 1e-3 else (1.0 if rel[2] < -1e-3 else tie)
            h = st[i, H]
            if h > env.h_max - 2.0 * env.descent_rate_max:
                vert = -1.0
            elif h < env.h_min + 2.0 * env.climb_rate_max:
                vert = 1.0
            v = max(st[i, V], SPEED_FLOOR)
            rate = (env.climb_rate_max if vert > 0 else env.descent_rate_max) * 0.9
            gam_target = vert * math.asin(min(rate / v, 1.0))
            chi_rate = hi[i, 1] if side > 0 else lo[i, 1]
            gam_rate = 2.0 * (gam_target - st[i, GAMMA])
            v_rate = 2.0 * (0.5 * (env.v_min + env.v_max) - st[i, V])
            out[r] = np.clip([v_rate, chi_rate, gam_rate], lo[i], hi[i])
        return out


__all__ = ["CBFSafetyFilter", "FilterInputError", "sampled_data_bounds", "ENV_NAMES", "BOX_NAMES",
           "BARRIER_FAMILIES"]
