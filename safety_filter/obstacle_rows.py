"""The safety filter's obstacle rows (docs/design.md, "Certified keep-out of solids").

:class:`ObstacleRows` writes, for :class:`safety_filter.filter.CBFSafetyFilter`, the rows of the
nearest sensed obstacles of every UAV: the maximum of one barrier per piece of each solid
(Glotfelter, Cortés and Egerstedt 2017, nonsmooth barrier functions), composed as below.

Obstacles (certified solids). A fixed-wing cannot stop, so a cylinder or prism that is static or
moves at a constant velocity slower than ``v_min`` (a drifting weather cell) is kept out by the
certificates of three backup manoeuvres the rate box always contains (``BACKUPS``): straight
flight (:func:`safety_filter.barriers.straight_clearance`: the path ahead, relative to the
solid, clears its footprint) and the evasive turns to the left and to the right at the
guaranteed lateral acceleration ``turn_accel`` (:func:`safety_filter.barriers.evasive_circle`:
the turning circle clears every future footprint; Squires, Pierpaoli and Egerstedt 2018). Each
certificate ``h_b`` is held constant or raised by its own backup, so ``h_b >= 0`` is
control-invariant under the envelope. A UAV with several such solids in range takes one backup
``b`` for all of them (:meth:`ObstacleRows.choose_backups`), whose value ``min_k max(h_{b,k},
over the top, under the base)`` is its safe set's: the backup command then meets every such row
at once, and from inside the safe set the QP holds them all with zero slack (tested on sampled
states). Which clear backup is taken is free for safety: under a side rule the prescribed side's
turn while it is clear, else the first clear one the reference already meets (no intervention),
else the largest. The rows of the backup of largest value are weighted ``obstacle_priority``
times against the keep-out slack they share with the separation and uncertified obstacle rows: a
manned intruder whose cone cannot hold does not push a UAV into a building. A backup taken by
preference while a larger one is clear is weighted as those rows are: it gives way to a
neighbour (and is then replaced by a clear one), which ``filter_outside_safe_set`` would show if
it ever cost the certificate. Assumptions: the solid's velocity is constant and known; the
guaranteed lateral acceleration (``turn_fraction`` of the bank-limited one at ``v_min``) is
available at every speed (it is bank-limited, so it does not grow with speed); the sampled-data
margin ``margin_circle = 2 margin_obs`` bounds what the held command does between steps. Not
covered: a UAV that starts outside the safe set (counted), a manned intruder (faster than
``v_min``: the collision cone, uncertified), and the joint feasibility with the separation rows.

Side rule. With the scenario's ``side_rule`` (``[field]``, "left" or "right"), a static cylinder
whose top is above the UAV gets, where it is usable, the tangent half-plane of
:func:`safety_filter.barriers.side_tangent` on the prescribed side in place of its certified
pieces (it then does not constrain the choice of backup). Why: the field's rule sends the whole
swarm round one side, and neither the certified pieces (which let a UAV pass on whichever side
its turn circles are clear) nor the separation rows' right-hand offset keep that: without the
half-plane, UAVs that sense the obstacle from the wrong side pass it there. ``h = |w| sin(theta
- alpha) >= 0`` (the velocity relative to the disc on the prescribed side of the prescribed
tangent) is a subset of the straight backup's safe set, kept by straight flight (zero drift on
its boundary), on the same keep-out radius. Usable means: compliant (``h >= 0``: the usual row),
or recovering (``h < 0``, the disc ahead, and the backup of :meth:`ObstacleRows.side_backup`,
a turn towards the prescribed side at ``SIDE_BACKUP_SHARE`` of the guaranteed turn while
slowing until compliant, flown forward, clears the keep-out: the row with its demand capped at
``SIDE_TURN_SHARE`` times the guaranteed turn). Otherwise the certified pieces. The recovery is
checked by that simulated backup, not certified by a barrier of its own. Such a cylinder is
sensed ``side_rule_reach`` further out than the other obstacles (``[methods.cbf]``, 30 m by
default): at the field's sensing range (60 m on the paper's scenarios) a UAV that the separation
rows have pushed 20 m to the wrong side, flying at 17 m/s, can no longer turn to the prescribed
side at the guaranteed turn without entering the keep-out (``paper-exp2``, seed 2, measured with
the ``active-set`` solver), and passes on the other side.
"""

from __future__ import annotations

import numpy as np

from . import barriers as bar

SIDE_TURN_SHARE = 1.0
"""Share of the guaranteed turn acceleration a side-rule recovery asks for (see "Side rule")."""
SIDE_BACKUP_SHARE = 0.9
"""Share of the guaranteed turn acceleration the recovery's backup is checked with (below what it asks for)."""
SIDE_BACKUP_DT, SIDE_BACKUP_STEPS = 0.1, 80
"""Step [s] and number of steps of the side-rule recovery's backup (see ``_side_backup``)."""
BACKUPS = (0.0, 1.0, -1.0)
"""The backup manoeuvres certifying a static solid: straight flight, the left and the right evasive turn."""


class ObstacleRows:
    """The obstacle rows of one filter: its geometry, set at the filter's reset (see the module docstring).

    Parameters
    ----------
    obstacles : tuple
        The scenario's obstacles.
    config : FilterConfig
    envelope : Envelope
    vehicle
        The vehicle (its rate box gives the side rule's recovery deceleration).
    side_rule : str
        The scenario's ``[field] side_rule``.
    turn_accel, pull_up, push_over : float
        The guaranteed lateral acceleration, pull-up and push-over [m/s^2].
    obs_margin, obs_vmargin : float
        Clearance kept from obstacle boundaries, horizontally and vertically [m].
    margin_obs, margin_alt, margin_circle : float
        The sampled-data margins of the cones and walls, of the altitude rows and of the
        certified pieces [m].
    dt : float
        The simulation step [s].
    """

    # fourteen arguments: the geometry and margins the filter derived at its reset, each named above
    def __init__(self, obstacles, config, envelope, vehicle, side_rule: str, turn_accel: float, pull_up: float,
                 push_over: float, obs_margin: float, obs_vmargin: float, margin_obs: float, margin_alt: float,
                 margin_circle: float, dt: float):
        self.obstacles = tuple(obstacles)
        self.config, self.envelope, self.dt = config, envelope, dt
        self.turn_accel, self.pull_up, self.push_over = turn_accel, pull_up, push_over
        self.obs_margin, self.obs_vmargin = obs_margin, obs_vmargin
        self.margin_obs, self.margin_alt, self.margin_circle = margin_obs, margin_alt, margin_circle
        self.side_sign = {"left": 1.0, "right": -1.0}.get(side_rule, 0.0)
        if self.side_sign:
            env = envelope
            grid = np.linspace(env.v_min, env.v_max, 16)
            mid = np.full(16, 0.5 * (env.h_min + env.h_max))
            lvl = np.column_stack((np.zeros((16, 2)), mid, grid, np.zeros((16, 2))))
            self._side_decel = (grid, 0.9 * np.maximum(-vehicle.rate_bounds(lvl)[0][:, 0], 0.0))
        self.last_backup = self.last_backup_values = self.last_side_rule = None
        """The last :meth:`write`: each UAV's backup (a ``BACKUPS`` value, NaN without a certified
        solid), the backups' values (N, B) and where the side rule's half-plane was used (N,)."""

    def write(self, pick, masked, st, fr, u_ref, t, first_col, out):
        """Write the obstacle rows of every UAV into the filter's rows ``out``; returns ``outside_safe_set`` (N,).

        ``pick`` (N, slots): the obstacle of each row slot (its ``masked`` distance finite when
        sensed); ``st``, ``fr``: the states and their frames; ``first_col``: the first obstacle
        column; ``out``: the filter's :class:`safety_filter.kernels.RowScratch`. Writes its
        ``value``, ``gain``, ``b``, ``used``, ``ids``, ``priority`` (the rows of the largest
        backup: ``obstacle_priority``) and ``certified`` (the certified pieces' rows).
        """
        value, gain, b, used, ids, priority, certified = (out.value, out.gain, out.b, out.used, out.ids, out.priority,
                                                          out.certified)
        n = len(st)
        # every piece first: a static solid's rows for each backup manoeuvre, whose common
        # choice per UAV (choose_backups) clears all its static solids at once
        groups = []
        worst = np.full((n, len(BACKUPS)), np.inf)
        free = np.ones((n, len(BACKUPS)), bool)
        on_side = np.zeros(n, bool)
        for slot in range(pick.shape[1]):
            kk = pick[:, slot]
            ok = np.isfinite(masked[np.arange(n), kk])
            for k in np.unique(kk[ok]):
                idx = np.flatnonzero(ok & (kk == k))
                ob, fr_k = self.obstacles[k], fr.take(idx)
                if self.static_solid(ob):
                    vertical = self.vertical_pieces(ob, st[idx, :3], fr_k)   # shared by the backups' pieces
                    pieces = tuple(self.piece_rows(ob, idx, st, fr_k, t, code, vertical) for code in BACKUPS)
                    use = np.zeros(len(idx), bool)
                    if self.side_rule_applies(ob):
                        # the side rule's half-plane where it is in use, whatever the backup
                        side_rows, use = self.side_piece(ob, idx, st, fr_k, t)
                        pieces = tuple(bar.BarrierRows(np.where(use, side_rows.value, p.value),
                                                       np.where(use, side_rows.drift, p.drift),
                                                       np.where(use[:, None], side_rows.gain, p.gain))
                                       for p in pieces)
                        on_side[idx] |= use
                    for j, rows in enumerate(pieces):
                        # a side-rule row does not constrain the backup (it is the same for all)
                        worst[idx, j] = np.minimum(worst[idx, j], np.where(use, np.inf, rows.value))
                        free[idx, j] &= (np.einsum("mk,mk->m", rows.gain, u_ref[idx]) + rows.drift
                                         >= -self.config.obstacle_gain * rows.value)
                else:
                    pieces = (self.piece_rows(ob, idx, st, fr_k, t),)
                    use = None
                groups.append((first_col + slot, k, idx, pieces, use))
        choice, safest = self.choose_backups(worst, free)
        for col, k, idx, pieces, half_plane in groups:
            rows = pieces[0]
            if len(pieces) > 1:
                # the certificate the QP must hold is the safest backup's; a preferred one
                # (the side rule's, the reference's) competes with the other rows as they do
                priority[idx, col] = np.where(safest[idx], self.config.obstacle_priority, 1.0)
                certified[idx, col] = ~half_plane     # the side rule's half-plane is not certified
                j = choice[idx]
                ar = np.arange(len(idx))
                rows = bar.BarrierRows(np.stack([p.value for p in pieces], axis=1)[ar, j],
                                       np.stack([p.drift for p in pieces], axis=1)[ar, j],
                                       np.stack([p.gain for p in pieces], axis=1)[ar, j])
            value[idx, col] = rows.value
            gain[idx, col] = rows.gain
            b[idx, col] = -(self.config.obstacle_gain * rows.value + rows.drift)
            used[idx, col] = True
            ids[idx, col] = k
        self.last_backup = np.where(np.isfinite(worst[:, 0]), np.asarray(BACKUPS)[choice], np.nan)
        self.last_backup_values = worst
        self.last_side_rule = on_side
        return np.isfinite(worst[:, 0]) & (worst.max(axis=1) < 0.0)

    def side_rule_applies(self, ob) -> bool:
        """Whether ``ob`` gets the side rule's half-plane (where it is usable): a static cylinder
        under the scenario's side rule (see "Side rule")."""
        return bool(self.side_sign) and ob.kind == "cylinder" and not np.any(ob.velocity)

    def static_solid(self, ob) -> bool:
        """Whether ``ob`` gets the certified pieces: a cylinder or prism, static or slower than v_min."""
        return (getattr(ob, "kind", "") in ("cylinder", "prism")
                and float(np.hypot(*ob.velocity[:2])) < self.envelope.v_min)

    def vertical_pieces(self, ob, pos, fr_i) -> list:
        """The over-the-top and (for a raised base) under-the-base pieces of a vertical solid, scored in metres."""
        vm = self.obs_vmargin + self.margin_alt
        top = bar.altitude_floor(pos[:, 2], fr_i, ob.height + vm, self.pull_up)
        pieces = [(top, top.value)]
        if ob.base > self.envelope.h_min:
            below = bar.altitude_ceiling(pos[:, 2], fr_i, ob.base - vm, self.push_over)
            pieces.append((below, below.value))
        return pieces

    @staticmethod
    def compose(pieces) -> bar.BarrierRows:
        """The max-composition of ``(rows, score)`` pieces: per UAV the rows of the piece of largest score."""
        pick = np.argmax(np.stack([p[1] for p in pieces], axis=1), axis=1)
        ar = np.arange(len(pick))
        return bar.BarrierRows(np.stack([p[0].value for p in pieces], axis=1)[ar, pick],
                               np.stack([p[0].drift for p in pieces], axis=1)[ar, pick],
                               np.stack([p[0].gain for p in pieces], axis=1)[ar, pick])

    def piece_rows(self, ob, idx, state, fr_i, t, backup=None, vertical=None):
        """Rows (value, drift, gain) of obstacle ``ob`` for UAVs ``idx``: the max-composition of its pieces.

        The keep-out of a solid whose safe side is the union of "beside", "above" and "below"
        is the maximum of one barrier per piece (Glotfelter, Cortés and Egerstedt 2017,
        nonsmooth barrier functions); the CBF condition is imposed on the piece of largest value,
        compared in metres (a cone value divided by the relative speed). ``backup`` of a
        static solid (:meth:`static_solid`): ``BACKUPS`` code of the backup manoeuvre whose
        certificate is its "beside" piece (+1 the left evasive circle, -1 the right one, 0
        straight flight); ``vertical``: its :meth:`vertical_pieces`, when already made for the
        other backups.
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
            if backup is not None:
                # a certified solid: the piece of the backup manoeuvre ``backup`` (see "Obstacles")
                mid_height = 0.5 * (ob.base + ob.height)

                def footprint(points):
                    return ob.signed_distance(np.column_stack((points, np.full(len(points), mid_height))), t)

                keep_out = self.obs_margin + self.margin_circle
                w = np.tile(vo2, (m, 1))
                # far enough along the relative path that the distance only grows beyond
                reach = np.hypot(*(pos[:, :2] - ob.center_at(t)).T) + 2.0 * ob.radius + keep_out
                disc = ob.center_at(t) if kind == "cylinder" else None
                if backup == 0.0:
                    side = bar.straight_clearance(pos, fr_i, footprint, w, reach, keep_out, disc)
                else:
                    reach_c = reach + 2.0 * self.envelope.v_max**2 / self.turn_accel   # from the circle's centre
                    side = bar.evasive_circle(pos, fr_i, footprint, w, reach_c, self.turn_accel, np.full(m, backup),
                                              keep_out, disc)
                pieces.append((side, side.value))
            elif kind == "cylinder":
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
            return self.compose(pieces + (vertical if vertical is not None else self.vertical_pieces(ob, pos, fr_i)))
        # any other solid: its tangent plane (convex solids), with the weaker of turn and push-over
        dist, normal = ob.signed_distance(pos, t)
        vo = np.zeros(3)
        if hasattr(ob, "velocity"):
            vv = np.asarray(ob.velocity, float)
            vo[:len(vv)] = vv
        return bar.turning_wall(dist - margin, normal, np.tile(vo, (m, 1)), fr_i,
                                np.full(m, min(self.turn_accel, self.push_over)), horizontal=False, hold=self.dt)

    def choose_backups(self, worst: np.ndarray, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The backup manoeuvre of each UAV (N,), an index into ``BACKUPS``, and whether it is
        the one of largest value (N,) bool (see "Obstacles").

        ``worst`` (N, B): per backup the smallest piece value over the UAV's static solids;
        ``free`` (N, B): the reference command meets every row of that backup. Any backup that is
        clear (``worst >= 0``) keeps all the solids out, so the choice among clear ones is free:
        under a side rule the prescribed side's turn while it is clear (the filter keeps the side
        the field's rule chose, which its separation rows would otherwise push towards the
        right); else the first clear backup the reference meets (no intervention where a
        certificate already holds: straight flight, then the turns); else the backup of largest
        value. From the state and the reference alone.
        """
        clear = worst >= 0.0
        easy = clear & free
        largest = np.argmax(worst, axis=1)
        choice = np.where(easy.any(axis=1), np.argmax(easy, axis=1), largest)
        if self.side_sign:
            rule = BACKUPS.index(self.side_sign)
            choice = np.where(clear[:, rule], rule, choice)
        return choice, choice == largest

    def side_piece(self, ob, idx, state, fr_i, t):
        """The side rule's piece of a static cylinder for UAVs ``idx`` (see "Side rule"): the
        rows of the tangent half-plane of :func:`safety_filter.barriers.side_tangent` (its demand
        capped while recovering) and where they are used (M,) bool: below the top, compliant or
        with a recovery whose backup (``side_backup``) clears the disc.
        """
        pos = state[idx, :3]
        c = np.append(ob.center_at(t), 0.0)
        r = ob.radius + self.obs_margin + self.margin_obs
        d, dv = c - pos, -fr_i.velocity
        rows, deficit, _ = bar.side_tangent(d, dv, fr_i, r, self.side_sign)
        w = np.hypot(dv[:, 0], dv[:, 1])
        ahead = np.einsum("mk,mk->m", d[:, :2], -dv[:, :2]) > 0.0
        tall = pos[:, 2] < ob.height
        compliant = deficit <= 0.0
        reachable = np.zeros(len(w), bool)
        try_idx = np.flatnonzero(tall & ahead & ~compliant & (w > 1e-6))
        if len(try_idx):
            reachable[try_idx] = self.side_backup(d[try_idx], fr_i.take(try_idx), np.full(len(try_idx), r))
        use = tall & (w > 1e-6) & (compliant | reachable)
        recovering = use & ~compliant
        drift = rows.drift
        if recovering.any():
            # ask for the turn towards the prescribed side at SIDE_TURN_SHARE of the guaranteed turn
            v_t = np.maximum(fr_i.speed * fr_i.cos_gamma, 1e-6)
            cap = SIDE_TURN_SHARE * self.turn_accel * np.abs(rows.gain[:, 1]) / v_t
            need = -(self.config.obstacle_gain * rows.value + rows.drift)
            drift = np.where(recovering & (need > cap), -(self.config.obstacle_gain * rows.value + cap), drift)
        return bar.BarrierRows(rows.value, drift, rows.gain), use

    def side_backup(self, d, fr_i, r):
        """Whether the side-rule recovery's backup clears the keep-out disc, per UAV (M,) bool.

        The backup: turn towards the prescribed side at ``SIDE_TURN_SHARE`` of the guaranteed turn
        acceleration while slowing at 0.9 of the level-flight deceleration of the rate box (to
        ``v_min``), flown forward in steps of ``SIDE_BACKUP_DT`` until the velocity lies on the
        prescribed side of the prescribed tangent (then straight flight keeps the half-plane). It
        clears when the path stays outside the disc of radius ``r`` (margins included) until then;
        a path that has not arrived within ``SIDE_BACKUP_STEPS`` does not clear. Relative to a
        static disc (the obstacle's own motion is ignored: the side rule is applied to static
        cylinders only).
        """
        env = self.envelope
        sig = self.side_sign
        p = -d[:, :2].copy()                 # the UAV relative to the centre
        v = fr_i.speed * fr_i.cos_gamma
        head = np.arctan2(-fr_i.e_chi[:, 0], fr_i.e_chi[:, 1])
        ok = np.zeros(len(v), bool)
        alive = np.ones(len(v), bool)
        a_turn = SIDE_BACKUP_SHARE * self.turn_accel
        dt = SIDE_BACKUP_DT
        for _ in range(SIDE_BACKUP_STEPS):
            ch, sh = np.cos(head), np.sin(head)
            rho2 = p[:, 0] ** 2 + p[:, 1] ** 2
            alive &= rho2 > r * r
            # compliant: the velocity on the prescribed side of the prescribed tangent (w = v e_h, centre at -p)
            cross = -p[:, 0] * sh + p[:, 1] * ch       # (J(-p)) . e_h
            dot = -(p[:, 0] * ch + p[:, 1] * sh)       # (-p) . e_h
            length = np.sqrt(np.maximum(rho2 - r * r, 0.0))
            ok |= alive & (sig * length * cross - r * dot >= 0.0)
            if (ok | ~alive).all():
                break
            v = np.maximum(env.v_min, v - dt * np.interp(v, self._side_decel[0], self._side_decel[1]))
            head = head + sig * a_turn / v * dt
            p = p + dt * v[:, None] * np.stack((np.cos(head), np.sin(head)), axis=1)
        return ok


__all__ = ["ObstacleRows", "BACKUPS"]
