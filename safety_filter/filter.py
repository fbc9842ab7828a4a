"""The per-UAV CBF-QP safety filter (DESIGN.md, "The safety filter").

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
  protection cylinder, one row per neighbour of the simulator's sensing graph (decentralized:
  only ``view.neighbours`` edges are read), with the right-hand rule of
  :func:`safety_filter.barriers.collision_cone` for symmetric encounters. Responsibility ``w``:
  1/2 for a cooperative neighbour, 1 for a non-cooperative one (``FilterConfig.cooperative``;
  a non-cooperative UAV itself is not filtered). At most ``max_neighbour_rows`` rows: the most
  urgent neighbours (shortest time to reach the keep-out at the current closing speed) are kept.
  The cone ignores time, so with a conflict look-ahead ``T`` a pair further than ``T`` seconds
  from its keep-out is phased in between ``T`` and ``2T`` (the rows are relaxed towards the
  bound the rate box implies), as conflict detection does with its look-ahead;
* obstacles (the nearest ``max_obstacle_rows`` within the sensing range): the maximum of one
  barrier per piece of the solid (Glotfelter, Cortez and Egerstedt 2017): a collision cone on a
  sphere or on a cylinder's cross-section, a turning-distance wall on a prism's nearest side,
  and braking distances over the top and under the base; any other solid with a
  ``signed_distance`` gets the turning-distance wall of its tangent plane;
* geofence (optional box): the loiter-circle keep-in of
  :func:`safety_filter.barriers.loiter_keep_in`, which also holds in the corners.

Sampled data. The simulator holds (phi, n, T) over a step of ``dt``. For an envelope barrier
with ``|h''| <= c`` over a hold, ``k dt <= 1`` gives
``h_{t+1} - m >= (1 - k dt)(h_t - m) - c dt^2 / 2``, so shrinking the safe set by
``m = c dt / (2 k)`` keeps the true one (``c`` is estimated once from eq. 1 over the envelope's
corners). For the cones the relative path bends away from the straight line by at most
``a_rel dt^2 / 2`` per hold and a deficit decays by ``k dt`` per step, so the keep-out radius
is enlarged by ``m = a_rel dt (dt + 1/k) / 2``. The walls and the geofence take their normal
speed at the middle of the hold.

Infeasibility is never silent: every soft row carries a slack with an exact (linear) plus a
quadratic penalty (the envelope's slack ``envelope_priority`` times dearer than separation's);
a row that no command in the rate box can satisfy is capped at the best the box can do and
reported; a solver failure, a UAV below 1 m/s or a neighbour at the same position triggers the
fallback manoeuvre (maximum-bank turn away from the nearest threat and a climb or descent,
inside the envelope). Every call returns a :class:`fieldctl.simulator.FilterStepReport`:
``intervened`` (the weighted acceleration changed by more than ``intervention_tol``),
``infeasible`` (the hard QP had no solution: slack above 0.01 m/s^2, a capped or uncontrollable
violated row, or the fallback), ``fallback``, ``slack`` (the largest constraint deficit of the
returned command, m/s^2), ``solve_time_s`` (the wall time of that UAV's own QP: update and
solve), ``status`` (the solver's status text, ``", slack ..."`` when infeasible,
``"fallback: <reason>"``), ``active_barriers`` (rows tight at the solution, and ``thrust``,
``bank``, ``load_factor`` for a bound of the rate box) and ``violated_barriers`` (enforced rows
whose barrier value is negative or whose condition the command does not meet). A non-finite
state or reference of a filtered UAV raises :class:`FilterInputError`; the filter never
returns a non-finite command.
"""

from __future__ import annotations

import math

import numpy as np

from fieldctl.obstacles import obstacle_distances
from fieldctl.simulator import FilterStepReport
from fieldctl.vehicle import CHI, GAMMA, H, V

from . import barriers as bar
from .config import FilterConfig
from .qp import OSQPBank, QPLayout, QpsolversBank, check_solver

ENV_NAMES = ("speed_min", "speed_max", "climb_rate", "descent_rate", "altitude_floor", "altitude_ceiling")
BOX_NAMES = ("thrust", "bank", "load_factor")
GEO_NAMES = ("geofence:x_min", "geofence:x_max", "geofence:y_min", "geofence:y_max")
SPEED_FLOOR = 1.0
"""Below this speed [m/s] the model is meaningless for a fixed-wing; the UAV flies the fallback."""
SLACK_TOL = 1e-2
"""Slack [m/s^2] above which a step counts as infeasible (ten times OSQP's default tolerance here)."""
ACTIVE_TOL = 1e-2
"""Relative tolerance [m/s^2] within which a row or a box bound counts as active."""


class FilterInputError(ValueError):
    """Numbers reaching the filter that it cannot act on (a non-finite state or reference)."""


def sampled_data_bounds(vehicle, samples: int = 5) -> dict:
    """Bounds used for the sampled-data margins, estimated from eq. 1 over the envelope.

    For states across the speed band and the admissible flight-path angles, and every corner of
    the rate box held as constant (phi, n, T) (the simulator's zero-order hold), the second time
    derivative of each envelope barrier is taken by finite differences along eq. 1; the maxima are
    returned with the largest acceleration magnitude ``|a|`` (m/s^2) the box allows.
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

        def hdots(s):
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
    return out


class CBFSafetyFilter:
    """Decentralized CBF-QP safety filter on the virtual controls u = (V', chi', gamma').

    Follows the simulator's filter protocol: :meth:`reset` once per run, :meth:`filter` each step.
    See the module docstring for the QP, the barriers and the reports.

    Parameters
    ----------
    config : FilterConfig, optional
    """

    def __init__(self, config: FilterConfig | None = None):
        self.config = config or FilterConfig()
        check_solver(self.config.solver)
        self.vehicle = None
        self.last = {}

    # ------------------------------------------------------------------------------------
    def reset(self, scenario, vehicle) -> None:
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
        self.dt = dt
        self.count = n
        self.cooperative = np.ones(n, bool) if cfg.cooperative is None else np.array(cfg.cooperative, bool)
        env = vehicle.envelope
        self.envelope = env
        bounds = sampled_data_bounds(vehicle)
        self.bounds = bounds
        ke = cfg.envelope_gain
        self.margin_speed = bounds["speed"] * dt / (2.0 * ke)
        self.margin_vrate = bounds["vertical_rate"] * dt / (2.0 * ke)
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
        self.obs_margin = scenario.protection_radius if cfg.obstacle_margin is None else cfg.obstacle_margin
        self.obs_vmargin = (scenario.protection_height if cfg.obstacle_vertical_margin is None
                            else cfg.obstacle_vertical_margin)
        self.obstacles = tuple(scenario.obstacles)
        # A moving obstacle (a manned aircraft) is sensed from further away, as on a cooperative
        # surveillance picture (ADS-B): the sensing range plus what it covers in 2 look-aheads.
        speeds = np.array([float(np.hypot(*ob.velocity[:2])) for ob in self.obstacles])
        self._obstacle_reach = speeds * 2.0 * (cfg.look_ahead if cfg.look_ahead is not None else 5.0)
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
        if cfg.solver == "osqp":
            self.bank = OSQPBank(self.layout, n, cfg.slack_quadratic, cfg.eps_abs, cfg.eps_rel, cfg.max_iter)
        else:
            self.bank = QpsolversBank(self.layout, cfg.solver, cfg.slack_quadratic, cfg.eps_abs)
        self.weights_sqrt = np.sqrt([cfg.weight_speed, cfg.weight_turn, cfg.weight_climb])
        self.last = {}

    # ------------------------------------------------------------------------------------
    def _envelope_rows(self, state, fr):
        env = self.envelope
        rows = (bar.speed_min(fr, env.v_min + self.margin_speed),
                bar.speed_max(fr, env.v_max - self.margin_speed),
                bar.climb_rate(fr, env.climb_rate_max - self.margin_vrate),
                bar.descent_rate(fr, env.descent_rate_max - self.margin_vrate),
                bar.altitude_floor(state[:, H], fr, env.h_min + self.margin_alt, self.pull_up),
                bar.altitude_ceiling(state[:, H], fr, env.h_max - self.margin_alt, self.push_over))
        value = np.stack([r.value for r in rows], axis=1)
        drift = np.stack([r.drift for r in rows], axis=1)
        gain = np.stack([r.gain for r in rows], axis=1)
        return value, drift, gain

    def _obstacle_piece_rows(self, ob, idx, state, fr_i, t):
        """Rows (value, drift, gain) of obstacle ``ob`` for UAVs ``idx``: the max-composition of its pieces.

        The keep-out of a solid whose safe side is the union of "beside", "above" and "below"
        is the maximum of one barrier per piece (Glotfelter, Cortez and Egerstedt 2017,
        nonsmooth barrier functions); the CBF condition is imposed on the piece of largest value,
        compared in metres (a cone value divided by the relative speed).
        """
        pos = state[idx, :3]
        m = len(idx)
        kind = getattr(ob, "kind", "")
        vel = fr_i.velocity
        margin = self.obs_margin + self.margin_obs
        offset_frac = self.config.head_on_offset
        pieces = []
        if kind == "sphere":
            c = ob.center_at(t)
            vo = np.asarray(ob.velocity, float)
            r = ob.radius + margin
            rows = bar.cone_obstacle(c - pos, vo - vel, fr_i, r, offset_frac * r, horizontal=False)
            return rows
        if kind in ("cylinder", "prism"):
            vo2 = np.asarray(ob.velocity, float)[:2]
            vo = np.array([vo2[0], vo2[1], 0.0])
            if kind == "cylinder":
                c = np.append(ob.center_at(t), 0.0)
                r = ob.radius + margin
                side = bar.cone_obstacle(c - pos, vo - vel, fr_i, r, offset_frac * r, horizontal=True)
                rel = (vo - vel)[:, :2]
                rel_speed = np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 1e-6)
                pieces.append((side, side.value / rel_speed))
            else:
                mid = np.column_stack((pos[:, :2], np.full(m, 0.5 * (ob.base + ob.height))))
                dist, normal = ob.signed_distance(mid, t)
                normal = normal.copy()
                normal[:, 2] = 0.0
                nn = np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
                side = bar.turning_wall(dist - margin, normal / nn, np.tile(vo, (m, 1)), fr_i,
                                        np.full(m, self.turn_accel), hold=self.dt)
                pieces.append((side, side.value))
            vm = self.obs_vmargin + self.margin_alt
            top = bar.altitude_floor(pos[:, 2], fr_i, ob.height + vm, self.pull_up)
            pieces.append((top, top.value))
            if ob.base > self.envelope.h_min:
                below = bar.altitude_ceiling(pos[:, 2], fr_i, ob.base - vm, self.push_over)
                pieces.append((below, below.value))
            score = np.stack([p[1] for p in pieces], axis=1)
            pick = np.argmax(score, axis=1)
            ar = np.arange(m)
            value = np.stack([p[0].value for p in pieces], axis=1)[ar, pick]
            drift = np.stack([p[0].drift for p in pieces], axis=1)[ar, pick]
            gain = np.stack([p[0].gain for p in pieces], axis=1)[ar, pick]
            return bar.BarrierRows(value, drift, gain)
        # any other solid: its tangent plane (convex solids), with the weaker of turn and push-over
        dist, normal = ob.signed_distance(pos, t)
        vo = np.zeros(3)
        if hasattr(ob, "velocity"):
            vv = np.asarray(ob.velocity, float)
            vo[:len(vv)] = vv
        return bar.turning_wall(dist - margin, normal, np.tile(vo, (m, 1)), fr_i,
                                np.full(m, min(self.turn_accel, self.push_over)), horizontal=False, hold=self.dt)

    # ------------------------------------------------------------------------------------
    def filter(self, view, u_ref: np.ndarray):
        """Filter the virtual controls ``u_ref`` (N, 3) of one step; returns ``(u, FilterStepReport)``."""
        if self.vehicle is None:
            raise RuntimeError("CBFSafetyFilter.filter called before reset(scenario, vehicle)")
        cfg, lay = self.config, self.layout
        state = np.asarray(view.state, float)
        u_ref = np.asarray(u_ref, float)
        n = len(state)
        if u_ref.shape != (n, 3):
            raise FilterInputError(f"u_ref must have shape ({n}, 3), got {u_ref.shape}")
        active = np.asarray(view.active, bool)
        filtered = active & self.cooperative
        finite = np.all(np.isfinite(state), axis=1)
        bad = filtered & ~finite
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise FilterInputError(f"safety filter: UAV {i} has a non-finite state {state[i].tolist()} at "
                                   f"t = {view.t:.2f} s; the filter cannot act on it")
        bad = filtered & ~np.all(np.isfinite(u_ref), axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise FilterInputError(f"safety filter: the reference command of UAV {i} is non-finite "
                                   f"{u_ref[i].tolist()} at t = {view.t:.2f} s")
        st = np.where(finite[:, None], state, 0.0)
        st[~finite, V] = 1.0
        fr = bar.frame(st)
        lo, hi = self.vehicle.rate_bounds(st)
        speed = st[:, V]
        v_eff = np.maximum(speed, SPEED_FLOOR)
        scale = np.stack((np.full(n, self.weights_sqrt[0]),
                          self.weights_sqrt[1] * v_eff * np.maximum(fr.cos_gamma, 0.05),
                          self.weights_sqrt[2] * v_eff), axis=1)
        reason = [""] * n
        force_fb = np.zeros(n, bool)
        slow = filtered & (speed < SPEED_FLOOR)
        for i in np.flatnonzero(slow):
            force_fb[i] = True
            reason[i] = f"speed {speed[i]:.3g} m/s below {SPEED_FLOOR:g} m/s"

        nb = lay.n_barrier
        value = np.full((n, nb), np.inf)
        gain = np.zeros((n, nb, 3))
        b = np.full((n, nb), -np.inf)
        used = np.zeros((n, nb), bool)
        ids = np.full((n, nb), -1, dtype=np.intp)
        relax = np.zeros((n, nb))

        # envelope rows
        ev, ed, eg = self._envelope_rows(st, fr)
        ne = lay.n_env
        value[:, :ne], gain[:, :ne] = ev, eg
        b[:, :ne] = -(cfg.envelope_gain * ev + ed)
        used[:, :ne] = True

        # separation rows: the simulator's sensing edges only
        graph = view.neighbours
        src, dst = np.asarray(graph.src, np.intp), np.asarray(graph.dst, np.intp)
        keep = filtered[src] & active[dst]
        nonfinite_nb = keep & ~finite[dst]
        for e in np.flatnonzero(nonfinite_nb):
            i = int(src[e])
            if not force_fb[i]:
                force_fb[i] = True
                reason[i] = f"neighbour {int(dst[e])} reports a non-finite state"
        keep &= finite[dst]
        src, dst = src[keep], dst[keep]
        vel = fr.velocity
        d = st[dst, :3] - st[src, :3]
        scaled = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + (self.vertical_scale * d[:, 2]) ** 2)
        same = scaled < 1e-6
        for e in np.flatnonzero(same):
            i = int(src[e])
            if not force_fb[i]:
                force_fb[i] = True
                reason[i] = f"neighbour {int(dst[e])} at the same position"
        self._edges = (src, dst, scaled)
        if len(src):
            # priority: time to reach the keep-out at the current closing speed (at least 1 m/s),
            # so a fast head-on intruder outranks a nearer neighbour flying alongside
            dvs = vel[dst] - vel[src]
            closing = -np.einsum("ek,ek->e", d, dvs) / np.maximum(np.linalg.norm(d, axis=1), 1e-9)
            urgency = (scaled - self.sep_radius) / np.maximum(closing, 1.0)
            order = np.lexsort((urgency, src))
            src_s, dst_s, urg_s = src[order], dst[order], urgency[order]
            counts = np.bincount(src_s, minlength=n)
            start = np.concatenate(([0], np.cumsum(counts)[:-1]))
            rank = np.arange(len(src_s)) - start[src_s]
            sel = rank < lay.n_sep
            # the most urgent rows, placed in neighbour-index order so that a row keeps its slot (and its
            # warm-started dual) from one step to the next while the neighbour set is unchanged
            es, ed_, eu = src_s[sel], dst_s[sel], urg_s[sel]
            o2 = np.lexsort((ed_, es))
            es, ed_, eu = es[o2], ed_[o2], eu[o2]
            cnt = np.bincount(es, minlength=n)
            er = np.arange(len(es)) - np.concatenate(([0], np.cumsum(cnt)[:-1]))[es]
            rows = bar.separation(st[ed_, :3] - st[es, :3], vel[ed_] - vel[es], fr.take(es), self.vertical_scale,
                                  self.sep_radius, self.sep_offset)
            share = np.where(self.cooperative[ed_], 0.5, 1.0)
            col = ne + er
            value[es, col] = rows.value
            gain[es, col] = rows.gain
            b[es, col] = -share * (cfg.separation_gain * rows.value + rows.drift)
            used[es, col] = True
            ids[es, col] = ed_
            if cfg.look_ahead is not None:
                relax[es, col] = np.clip((eu - cfg.look_ahead) / cfg.look_ahead, 0.0, 1.0)
            dropped = int(np.count_nonzero(~sel))
        else:
            dropped = 0

        # obstacle rows: the nearest sensed obstacles
        base_obs = ne + lay.n_sep
        if lay.n_obs and self.obstacles:
            dist_all, _ = obstacle_distances(self.obstacles, st[:, :3], view.t)
            sensed = (dist_all < self.sensing_range + self._obstacle_reach[None, :]) & filtered[:, None]
            k_all = dist_all.shape[1]
            masked = np.where(sensed, dist_all, np.inf)
            if k_all > lay.n_obs:
                pick = np.argpartition(masked, lay.n_obs - 1, axis=1)[:, :lay.n_obs]
            else:
                pick = np.tile(np.arange(k_all), (n, 1))
            for slot in range(pick.shape[1]):
                kk = pick[:, slot]
                ok = np.isfinite(masked[np.arange(n), kk])
                for k in np.unique(kk[ok]):
                    idx = np.flatnonzero(ok & (kk == k))
                    rows = self._obstacle_piece_rows(self.obstacles[k], idx, st, fr.take(idx), view.t)
                    col = base_obs + slot
                    value[idx, col] = rows.value
                    gain[idx, col] = rows.gain
                    b[idx, col] = -(cfg.obstacle_gain * rows.value + rows.drift)
                    used[idx, col] = True
                    ids[idx, col] = k
            self._obstacle_distances = dist_all
            self._t = view.t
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
            value[:, cols] = rows.value
            gain[:, cols] = rows.gain
            b[:, cols] = -(cfg.obstacle_gain * rows.value + rows.drift)
            used[:, cols] = filtered[:, None]

        # to the QP's coordinates: z = scale * u, rows normalised to unit norm (slack in m/s^2)
        rows_z = gain / scale[:, None, :]
        norm = np.sqrt(np.einsum("nrk,nrk->nr", rows_z, rows_z))
        controllable = used & (norm > 1e-9)
        inv = np.where(controllable, 1.0 / np.where(controllable, norm, 1.0), 0.0)
        rows_z *= inv[:, :, None]
        b_hat = np.where(controllable, np.where(controllable, b, 0.0) * inv, -np.inf)
        z_lo, z_hi = lo * scale, hi * scale
        pos_part, neg_part = np.maximum(rows_z, 0.0), np.minimum(rows_z, 0.0)
        reach = np.einsum("nrk,nk->nr", pos_part, z_hi) + np.einsum("nrk,nk->nr", neg_part, z_lo)  # max over box
        floor = np.einsum("nrk,nk->nr", neg_part, z_hi) + np.einsum("nrk,nk->nr", pos_part, z_lo)  # min over box
        # look-ahead: a pair further than look_ahead seconds from its keep-out is phased in, its
        # bound moved towards the one the box implies; rows the box implies are left out of the QP
        # (exact, and it keeps the bounds well scaled)
        keep_row = controllable & (b_hat > floor) & (relax < 1.0)
        bq, fl = np.where(keep_row, b_hat, 0.0), np.where(keep_row, floor, 0.0)
        b_req = np.where(keep_row, bq - relax * (bq - fl), -np.inf)   # what is required of the command
        capped = keep_row & (b_req > reach)                            # more than the box can give
        b_qp = np.where(capped, reach, b_req)
        uncontrollable = used & ~controllable & (b > 1e-9)
        z_ref = np.clip(u_ref, lo, hi) * scale

        solve_idx = np.flatnonzero(filtered & ~force_fb)
        lower, upper = lay.bounds(z_lo[solve_idx], z_hi[solve_idx], b_qp[solve_idx])
        q = lay.linear_cost(z_ref[solve_idx], cfg.slack_linear, cfg.envelope_priority)
        if isinstance(self.bank, OSQPBank):
            data = lay.values(rows_z[solve_idx])
        else:
            data = rows_z[solve_idx]
        x, status, times = self.bank.solve(solve_idx, q, lower, upper, data)

        u = u_ref.copy()
        solve_time = np.zeros(n)
        solve_time[solve_idx] = times
        status_txt = ["not filtered (non-cooperative)" if a else "inactive" for a in active.tolist()]
        ok = self.bank.ok(status) & np.all(np.isfinite(x), axis=1)
        z = np.array(z_ref)
        slack_var = np.zeros(n)
        good = solve_idx[ok]
        z[good] = np.clip(x[ok, :3], z_lo[good], z_hi[good])
        # where the reference already meets every row it is the exact optimum: return it, not
        # the solver's approximation of it
        ref_ok = np.all(np.einsum("nrk,nk->nr", rows_z, z_ref) >= b_req - 1e-9, axis=1)
        exact = good[ref_ok[good]]
        z[exact] = z_ref[exact]
        slack_var[good] = np.maximum(x[ok, 3:5].max(axis=1), 0.0)
        u[good] = np.clip(z[good] / scale[good], lo[good], hi[good])
        codes = status.tolist()
        texts = {c: self.bank.status_text(c) for c in set(codes)}
        for i, c in zip(solve_idx.tolist(), codes):
            status_txt[i] = texts[c]
        for r in np.flatnonzero(~ok):
            i = int(solve_idx[r])
            force_fb[i] = True
            reason[i] = f"QP failed ({texts[codes[r]]})"

        fb = np.flatnonzero(force_fb)
        if len(fb):
            u[fb] = self._fallback(fb, st, fr, lo, hi)
            z[fb] = u[fb] * scale[fb]
            for i in fb:
                status_txt[i] = f"fallback: {reason[i]}"

        # what the returned command does to each row
        lhs = np.einsum("nrk,nk->nr", rows_z, z)
        deficit = np.where(keep_row, np.where(keep_row, b_req, 0.0) - lhs, -np.inf)
        worst = np.max(deficit, axis=1) if nb else np.zeros(n)
        slack = np.where(filtered, np.maximum(np.maximum(worst, 0.0), slack_var), 0.0)
        slack[~np.isfinite(slack)] = 0.0
        infeasible = filtered & ((slack > SLACK_TOL) | capped.any(axis=1) | uncontrollable.any(axis=1) | force_fb)
        intervened = filtered & ((np.linalg.norm(z - z_ref, axis=1) > cfg.intervention_tol) | force_fb)
        for i in np.flatnonzero(infeasible & ~force_fb):
            status_txt[i] += f", slack {slack[i]:.3g} m/s^2"
        enforced = np.isfinite(b_qp)
        deficit_qp = np.where(enforced, np.where(enforced, b_qp, 0.0) - lhs, -np.inf)
        tight = enforced & (np.abs(deficit_qp) <= ACTIVE_TOL * np.maximum(1.0, np.abs(np.where(enforced, b_qp, 0.0))))
        tight &= ~force_fb[:, None]
        violated = (used & (value < 0.0) & (relax == 0.0)) | (deficit > SLACK_TOL) | uncontrollable
        violated &= filtered[:, None]
        box_tight = filtered[:, None] & ~force_fb[:, None] & (
            (np.abs(z - z_lo) <= ACTIVE_TOL * np.maximum(1.0, np.abs(z_lo))) |
            (np.abs(z - z_hi) <= ACTIVE_TOL * np.maximum(1.0, np.abs(z_hi))))
        active_names = self._names(tight, ids, box_tight)
        violated_names = self._names(violated, ids)

        if not np.all(np.isfinite(u[filtered])):  # defensive: never hand back a non-finite command
            bad = np.flatnonzero(filtered & ~np.all(np.isfinite(u), axis=1))
            u[bad] = self._fallback(bad, st, fr, lo, hi)
            for i in bad:
                status_txt[i] = "fallback: non-finite solution"
                force_fb[i] = True
        # the last step's rows, for diagnosis: barrier values, neighbour/obstacle ids, normalised
        # bounds and deficits (m/s^2), the weighted accelerations, and the neighbours left out
        self.last = {"value": value, "used": used, "ids": ids, "b": b_hat, "deficit": deficit, "z": z,
                     "z_ref": z_ref, "dropped_neighbours": dropped}
        report = FilterStepReport(intervened=intervened, infeasible=infeasible, fallback=force_fb & filtered,
                                  slack=slack, solve_time_s=solve_time, status=status_txt,
                                  active_barriers=active_names, violated_barriers=violated_names)
        return u, report

    def _names(self, mask: np.ndarray, ids: np.ndarray, box: np.ndarray | None = None) -> list:
        """Per UAV, the tuple of barrier names whose entries of ``mask`` (N, rows) are set."""
        out = [()] * len(mask)
        lists: dict[int, list] = {}
        ii, rr = np.nonzero(mask)
        for i, r, ident in zip(ii.tolist(), rr.tolist(), ids[ii, rr].tolist()):
            lists.setdefault(i, []).append(self._row_name(r, ident))
        if box is not None:
            bi, bc = np.nonzero(box)
            for i, c in zip(bi.tolist(), bc.tolist()):
                lists.setdefault(i, []).append(BOX_NAMES[c])
        for i, names in lists.items():
            out[i] = tuple(names)
        return out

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
    def _fallback(self, idx: np.ndarray, st, fr, lo, hi) -> np.ndarray:
        """The fallback manoeuvre for UAVs ``idx``: maximum-bank turn away, climb or descend.

        The nearest threat is the nearest sensed neighbour (spheroidal distance) or obstacle
        (signed distance). The turn is away from its bearing, and to the right when it is dead
        ahead, behind or coincident (the consistent right-hand rule); the vertical sense is away
        from the threat, and for a tie the lower-numbered UAV climbs (so a coincident pair splits),
        reversed near the altitude floor or ceiling. The flight-path angle is driven towards 90 %
        of the climb or descent limit and the speed towards mid-band, everything clipped to the
        rate box, so the command is flyable and keeps the envelope. Below the speed floor the
        box of eq. 1 is degenerate (the induced drag grows as 1/V^2), so the box at ``v_min`` is
        used: the command is then the recovery a pilot would fly, not a box-limited one.
        """
        env = self.envelope
        out = np.empty((len(idx), 3))
        src, dst, scaled = getattr(self, "_edges", (np.zeros(0, int),) * 3)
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
                rel = st[dst[e], :3] - st[i, :3]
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


__all__ = ["CBFSafetyFilter", "FilterInputError", "sampled_data_bounds", "ENV_NAMES", "BOX_NAMES"]
