"""``milp``: centralized MILP planning in CasADi (Richards and How 2002), HiGHS or CBC.

The MILP approach of the paper's section 2 (Richards and How 2002; Pallottino, Feron, Bicchi
2002; docs/references.md, "MILP"): linear dynamics discretised by Euler, the speed and turn
limits as
polygons, and the protected-zone disjunctions as Big-M constraints on binary variables, solved by
a branch-and-bound MILP solver with a time limit, the best incumbent kept and the gap reported.

Planning model (horizontal plane; each UAV's altitude profile is that of its straight-line plan,
so pairs whose straight-line plans are vertically clear are not constrained), per UAV and knot
k = 0 ... K-1 on a grid of ``step`` seconds:

    p_{k+1} = p_k + step v_k,     v_{k+1} = v_k + step a_k          (forward Euler)

* speed: ``c_m . v_k <= v_hi cos(pi / M)`` for M unit vectors c_m (a polygon inside the circle
  |v| <= v_hi), and ``e_k . v_k >= v_lo`` with e_k a unit reference heading at knot k: a linear
  sufficient condition for |v_k| >= v_lo (a fixed-wing cannot slow below V_min; the minimum speed
  is the non-convex part of the envelope, here linearised about e_k: the previous plan's heading,
  or the straight-line plan's for the first plan; the measured heading at knot 0); the same
  headings carry the fixed-wing's weak drag braking,
  ``e_{k+1} . v_{k+1} - e_k . v_k >= e_lo step`` (e_lo < 0 the excess-thrust bound: the speed
  cannot fall faster than drag allows; turning away from e_k counts against it, so the bound is
  conservative where the plan turns off its reference heading);
* acceleration / turn: ``c_m . a_k <= a_max cos(pi / M)`` with a_max the lateral acceleration
  bound ``g a_lo tan(phi_max)`` of :meth:`fieldctl.vehicle.FixedWing.rate_bounds`, scaled by
  ``envelope_fraction``: the turn rate is then at most ``a_max / V``, eq. 1's
  ``g n sin(phi) / V`` bound. Beyond the braking bound above, the longitudinal limits of the
  fixed-wing are not in this double-integrator model (docs/references.md, "MILP": flyability
  is the known drawback of MILP plans); the tracker absorbs the rest.
* separation, per constrained pair and per segment [k, k+1] (Richards and How's four binaries,
  shared by both ends of the segment):

      dx_q >= d_q - M_q b1,  -dx_q >= d_q - M_q b2,  dy_q >= d_q - M_q b3,  -dy_q >= d_q - M_q b4,
      for q = k and q = k+1,   b1 + b2 + b3 + b4 <= 3,

  with d = r_pr (1 + separation_margin). Both ends of a segment lie in the same half-plane, and
  half-planes are convex, so the whole straight segment (the Euler plan between knots) stays
  outside the square, hence outside the circle of radius d: no pair can pass through another
  between samples (the known weakness of sampled constraints), whatever the step. The Big-M
``M_q = d + ``:meth:`MILPPlanner._reach` bounds the relative position from the initial state and
the speed and acceleration bounds (the smallest valid value, for a tight relaxation). The first
segment is fixed by the measured state (p_1 = p_0 + step v_0); where it does not clear the
square, the required half-width starts just below what it achieves and rises to d within
``keep_recovery`` seconds. The margin above a floor ``r_pr + (d - r_pr) / 4`` is soft: a slack
per pair and segment with an exact L1 penalty (``margin_weight``) lowers d towards the floor when
the full margin cannot be kept (a conflict caught late, after tracking error), so the solver
returns the plan that gives up the least margin instead of no plan; the floor is hard and the
margin given up is reported in the plan's status and ``slack``.
* obstacles, per constrained (UAV, obstacle) pair and segment: the same four binaries against
  the square circumscribing the obstacle's disc (cylinders; prisms by their circumscribed
  cylinder; spheres by their largest cross-section) grown by ``obstacle_margin`` (hard floor:
  a quarter of that margin).

Objective (L1, linear through auxiliary variables):
``sum_k step (deviation_weight |p_k - p_ref,k|_1 / d + control_weight |a_k|_1 / a_max)``
plus the braking and margin penalties: the straight-line plan stands in for Richards and How's
fixed terminal state, which a receding horizon cannot have.

Solving: HiGHS (default) or CBC through ``casadi.Opti('conic')`` with
``set_domain(b, 'integer')``; HiGHS takes a linear objective when there are integers
(docs/references.md, "MILP"). At the time limit ``solve()`` raises and the incumbent is read
through
``opti.debug``; it is used only if it is integral and satisfies every constraint (checked here,
not taken from the solver's word), and the relative MIP gap is reported (HiGHS; CBC through
CasADi does not report its bound, so its gap is NaN). CasADi's interface takes no MIP start, so
the disjunctions of a guide trajectory (the previous plan, or a right-hand-offset straight-line
plan) are also solved with the binaries fixed, an LP; the better of the two is kept
(:meth:`MILPPlanner.solve`). Neither feasible: the error is recorded and the tracker falls back
(:class:`~comparisons.planning.PlanTracker`). A time-limited solve depends on the machine's
speed; ``node_limit`` gives a deterministic limit instead.

What it assumes it knows: a perfect global picture, every UAV's state without delay or loss and
the whole scenario (:class:`~comparisons.planning.PlanTracker` says exactly what).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from fieldctl.scenario.options import number, one_of, options_from_table, whole
from fieldctl.vehicle import polar_from_velocity

from ..planning import CentralizedPlanner, Plan, PlannerOptions, obstacle_disc, planner_method, ramp_bound, solve_opti
from . import register

SOLVERS = ("highs", "cbc")


@dataclass(frozen=True)
class MILPOptions(PlannerOptions):
    """Options of ``milp`` (``[methods.milp]`` in a scenario file); see :class:`PlannerOptions` too.

    Defaults: a 10 s horizon on 1 s Euler steps, re-planned every 3 s, keep-out half-width 2 r_pr,
    pairs whose straight-line plans stay 10 m outside it left out (constraint generation adds them
    back when needed); HiGHS with a 5 s time limit and a 5 % relative gap per solve, one thread.
    Chosen so that a run of ``paper-exp1`` or ``circle-8`` takes about a minute or less.

    Attributes
    ----------
    solver : {"highs", "cbc"}
    time_limit : float
        The MILP solver's time limit per solve [s]; the best incumbent is kept.
    node_limit : int
        Branch-and-bound node limit per solve (0: none). Unlike the time limit it does not
        depend on the machine, so runs that hit it are reproducible.
    mip_gap : float
        Relative MIP gap at which the solver stops.
    threads : int
        Solver threads (HiGHS).
    polygon_sides : int
        Sides M of the speed and acceleration polygons.
    deviation_weight, control_weight : float
        Weights of the L1 objective.
    keep_recovery : float
        A pair (or UAV and obstacle) starting inside its keep-out square must be out of it after
        this long [s].
    braking_weight : float
        L1 penalty per m/s of planned braking beyond the fixed-wing's drag braking.
    margin_weight : float
        L1 penalty per metre and second of separation margin given up (see the module notes).
    """

    horizon: float = 10.0
    step: float = 1.0
    replan_period: float = 3.0
    pair_buffer: float = 10.0
    solver: str = "highs"
    time_limit: float = 5.0
    node_limit: int = 0
    mip_gap: float = 0.05
    threads: int = 1
    polygon_sides: int = 8
    deviation_weight: float = 1.0
    control_weight: float = 0.5
    keep_recovery: float = 3.0
    braking_weight: float = 10.0
    margin_weight: float = 100.0

    OPTION_RULES: ClassVar[dict] = PlannerOptions.OPTION_RULES | {
        "solver": one_of(*SOLVERS), "time_limit": number(0.0, 3600.0, lo_open=True, unit="s"),
        "node_limit": whole(0, 10**9), "mip_gap": number(0.0, 1.0), "threads": whole(1, 64),
        "polygon_sides": whole(4, 64), "deviation_weight": number(0.0), "control_weight": number(0.0),
        "keep_recovery": number(0.0, 600.0, lo_open=True, unit="s"), "braking_weight": number(0.0),
        "margin_weight": number(0.0),
    }


def _fvec(a) -> np.ndarray:
    """Column-major flattening, the order of ``casadi.vec``."""
    return np.asarray(a, float).ravel(order="F")


def _big_m_disjunction(opti, dx, dy, required, big_m, count, floor, pattern=None):
    """Four segment-shared binaries per row and segment: one of dx >= d, -dx >= d, dy >= d, -dy >= d.

    ``dx``, ``dy`` are (R, K) expressions; ``required`` and ``big_m`` numeric (R, K). The margin
    above ``floor`` (R,) is soft: a slack s in [0, required - floor] per row and segment lowers the
    required half-width (its L1 penalty is the caller's), so a conflict that cannot be resolved
    with the full margin yields the plan that keeps as much of it as possible instead of no plan;
    ``floor`` itself is hard. With ``pattern`` (R, K-1) of face numbers 0-3 (-1: free), the
    binaries are fixed to select those faces. Returns the binaries (4 matrices (R, K-1)) and the
    slack (R, K-1).
    """
    rows, segs = count, dx.shape[1] - 1
    bins = [opti.variable(rows, segs) for _ in range(4)]
    for b in bins:
        opti.set_domain(b, "integer")
        opti.subject_to(ca.vec(b) >= 0)
        opti.subject_to(ca.vec(b) <= 1)
    room = np.maximum(0.0, np.minimum(required[:, :-1], required[:, 1:]) - np.asarray(floor, float)[:, None])
    slack = opti.variable(rows, segs)
    opti.subject_to(ca.vec(slack) >= 0)
    opti.subject_to(ca.vec(slack) <= _fvec(room))
    for end in (slice(0, segs), slice(1, segs + 1)):
        req = required[:, end]
        m = ca.DM(big_m[:, end])
        for b, expr in zip(bins, (dx[:, end], -dx[:, end], dy[:, end], -dy[:, end])):
            opti.subject_to(ca.vec(expr + m * b + slack) >= _fvec(req))
    opti.subject_to(ca.vec(bins[0] + bins[1] + bins[2] + bins[3]) <= 3)
    if pattern is not None:
        sel = np.flatnonzero(_fvec(pattern >= 0))
        if len(sel):
            for f, b in enumerate(bins):
                opti.subject_to(ca.vec(b)[sel.tolist()] == _fvec(pattern != f)[sel])
    return bins, slack


def _faces(rel: np.ndarray) -> np.ndarray:
    """Per row and segment of relative positions (R, K, 2), the face (0: +x, 1: -x, 2: +y, 3: -y)
    beyond which both ends of the segment lie farthest (the disjunct a plan uses there)."""
    a, b = rel[:, :-1], rel[:, 1:]
    faces = np.stack((np.minimum(a[..., 0], b[..., 0]), np.minimum(-a[..., 0], -b[..., 0]),
                      np.minimum(a[..., 1], b[..., 1]), np.minimum(-a[..., 1], -b[..., 1])), axis=-1)
    return np.argmax(faces, axis=-1)


class MILPPlanner(CentralizedPlanner):
    """Euler double-integrator MILP with Big-M separation (Richards and How 2002)."""

    name = "milp"
    options_class = MILPOptions

    def reset(self, scenario) -> None:
        super().reset(scenario)
        sides = self.options.polygon_sides
        ang = 2.0 * np.pi * np.arange(sides) / sides
        self.directions = np.round(np.stack((np.cos(ang), np.sin(ang)), axis=1), 12)
        self.inscribed = math.cos(math.pi / sides)

    def _reach(self, rel0: np.ndarray, vrel0: np.ndarray, bodies: float, rel_times: np.ndarray) -> np.ndarray:
        """Bound (R, K) on the largest |component| of a relative position, for the Big-M.

        Each UAV's acceleration components are bounded by a_max (inscribed polygon), so under
        Euler a component departs from the constant-velocity prediction by at most
        ``a_max step^2 q (q - 1) / 2`` after q steps; its speed bounds it by ``v_hi t`` too.
        ``bodies`` is 2 for a pair, 1 for a UAV against an obstacle.
        """
        h, lim = self.options.step, self.limits
        q = np.round(rel_times / h)
        pred = np.max(np.abs(rel0[:, None, :] + rel_times[None, :, None] * vrel0[:, None, :]), axis=2)
        by_accel = pred + bodies * lim.lateral_accel * h * h * q * (q - 1) / 2.0
        by_speed = np.max(np.abs(rel0), axis=1)[:, None] + bodies * lim.v_hi * rel_times[None, :]
        return np.minimum(by_accel, by_speed)

    def _required(self, dx0, dy0, dx1, dy1, half, rel_times: np.ndarray) -> np.ndarray:
        """Required half-width (R, K) of the keep-out squares.

        The first segment of an Euler plan is fixed by the measured state (p_1 = p_0 + step v_0),
        so it is feasible only if both its ends lie beyond one face of the square. Where they do
        not (a pair that starts close, or tracking error), the requirement starts just below the
        best face distance the first segment achieves and rises linearly to ``half`` within
        ``keep_recovery`` seconds; otherwise it is ``half`` throughout.
        """
        faces = np.stack((np.minimum(dx0, dx1), np.minimum(-dx0, -dx1), np.minimum(dy0, dy1),
                          np.minimum(-dy0, -dy1)), axis=1)
        first = np.max(faces, axis=1)
        half = np.broadcast_to(np.asarray(half, float), first.shape)
        # 95 % of the first segment's best face distance (less than it, even when it is negative:
        # a fixed first segment that already cuts the square must not make the problem infeasible)
        start = np.minimum(first, half) - 0.05 * np.abs(first) - 1e-3
        lvl = start[:, None] + (half - start)[:, None] * np.clip(
            (rel_times[None, :] - rel_times[1]) / self.options.keep_recovery, 0.0, 1.0)
        return np.where(first[:, None] >= half[:, None], half[:, None], np.minimum(lvl, half[:, None]))

    def solve(self, t, state, active, reference: Plan, pairs, obstacle_pairs) -> Plan:
        """Solve the MILP, and a fixed-disjunction LP as the incumbent a MIP start would give.

        CasADi's HiGHS interface takes no MIP start. So a guide trajectory's choice of face per
        pair and segment (:func:`_faces`) is also solved with those binaries fixed, which is an
        LP and takes a fraction of a second. The guide is the previous plan (read at the new knot
        times, extrapolated straight past its end), or for the first plan the straight-line plan
        with every constrained UAV offset to its right by the keep-out half-width (a consistent
        right-hand rule, as for the NLP's warm start). Of the MILP's incumbent and the LP's
        solution, the feasible one with the lower objective is kept and the status says which.
        """
        if not (pairs or obstacle_pairs):
            return self._solve_milp(t, state, active, reference, pairs, obstacle_pairs, None)
        guide = self._guide_positions(reference, pairs, obstacle_pairs)
        pattern = self._pattern(guide, reference, pairs, obstacle_pairs)
        fixed = self._solve_milp(t, state, active, reference, pairs, obstacle_pairs, pattern)
        full = self._solve_milp(t, state, active, reference, pairs, obstacle_pairs, None)
        total = fixed.solver_time_s + full.solver_time_s
        fixed.solver_time_s = full.solver_time_s = total
        if fixed.ok and (not full.ok or fixed.objective < full.objective - 1e-9):
            fixed.status = (f"{full.status}; the guide's disjunctions gave the better plan (objective "
                            f"{fixed.objective:.4g} vs {full.objective:.4g})" if full.ok else
                            f"{full.status}; no MILP incumbent, the guide's disjunctions kept")
            fixed.gap = full.gap
            return fixed
        return full

    def _linearisation_headings(self, reference: Plan) -> np.ndarray:
        """Unit horizontal directions (K, N, 2) about which the minimum speed is linearised.

        The previous plan's velocity directions at the new knots (its last one past its end), so
        that continuing a resolution manoeuvre stays feasible; the straight-line plan's for the
        first plan. Knot 0 always takes the measured heading, which the straight-line plan starts
        with.
        """
        vel = reference.velocities[:, :, :2].copy()
        prev = self.previous
        if prev is not None and prev.ok and prev.covers(reference.t_start):
            for k, tt in enumerate(reference.times[1:], start=1):
                pv = prev.velocity_at(min(tt, prev.t_end))[:, :2]
                vel[k] = np.where(np.all(np.isfinite(pv), axis=1)[:, None], pv, vel[k])
        return vel / np.maximum(np.linalg.norm(vel, axis=2, keepdims=True), 1e-9)

    def _guide_positions(self, reference: Plan, pairs, obstacle_pairs) -> np.ndarray:
        """Horizontal positions (K, N, 2) of the guide trajectory at the new knot times."""
        times = reference.times
        prev = self.previous
        if prev is not None and prev.ok and prev.covers(reference.t_start):
            pos = np.empty((len(times), reference.count, 2))
            for k, tt in enumerate(times):
                if tt <= prev.t_end:
                    pos[k] = prev.position_at(tt)[:, :2]
                else:
                    pos[k] = prev.positions[-1, :, :2] + (tt - prev.t_end) * prev.velocities[-1, :, :2]
            return pos
        pos = reference.positions[:, :, :2].copy()
        involved = np.zeros(reference.count, bool)
        for i, j in pairs:
            involved[i] = involved[j] = True
        for i, _ in obstacle_pairs:
            involved[i] = True
        chi = reference.states[:, :, 5]
        ramp = np.minimum(1.0, (times - times[0]) / 2.0)[:, None] * involved[None, :] * self.keep_radius
        pos[:, :, 0] += ramp * np.sin(chi)
        pos[:, :, 1] -= ramp * np.cos(chi)
        return pos

    def _pattern(self, pos: np.ndarray, reference: Plan, pairs, obstacle_pairs):
        """Faces (pairs (P, K-1), obstacle pairs (Q, K-1)) that the guide positions use.

        The first two segments are left free (-1): their shared knot p_1 is fixed by the measured
        state, which the guide's faces need not suit."""
        times = reference.times
        out = []
        if pairs:
            ii = [i for i, _ in pairs]
            jj = [j for _, j in pairs]
            out.append(_faces(np.transpose(pos[:, ii] - pos[:, jj], (1, 0, 2))))
            out[-1][:, :2] = -1
        else:
            out.append(None)
        if obstacle_pairs:
            obstacles = self.scenario.obstacles
            rel = np.empty((len(obstacle_pairs), len(times), 2))
            for r, (i, j) in enumerate(obstacle_pairs):
                for k, tt in enumerate(times):
                    rel[r, k] = pos[k, i] - obstacle_disc(obstacles[j], float(tt))[0][:2]
            out.append(_faces(rel))
            out[-1][:, :2] = -1
        else:
            out.append(None)
        return out

    def _solve_milp(self, t, state, active, reference: Plan, pairs, obstacle_pairs, pattern) -> Plan:
        o: MILPOptions = self.options
        lim = self.limits
        idx = np.flatnonzero(active)
        n, K, h = len(idx), o.knots, o.step
        local = {int(i): k for k, i in enumerate(idx)}
        times = reference.times
        rel_t = times - times[0]
        origin = state[idx, :2].mean(axis=0)
        p0 = state[idx, :2] - origin
        v0 = reference.velocities[0, idx, :2]
        ref_p = reference.positions[:, idx, :2] - origin
        heading = self._linearisation_headings(reference)[:, idx]
        d = self.keep_radius
        a_max = lim.lateral_accel
        v_cap = lim.v_hi * self.inscribed

        opti = ca.Opti("conic")
        px, py, vx, vy = (opti.variable(n, K) for _ in range(4))
        ax, ay = opti.variable(n, K - 1), opti.variable(n, K - 1)
        opti.subject_to(ca.vec(px[:, 1:] - px[:, :-1] - h * vx[:, :-1]) == 0)
        opti.subject_to(ca.vec(py[:, 1:] - py[:, :-1] - h * vy[:, :-1]) == 0)
        opti.subject_to(ca.vec(vx[:, 1:] - vx[:, :-1] - h * ax) == 0)
        opti.subject_to(ca.vec(vy[:, 1:] - vy[:, :-1] - h * ay) == 0)
        opti.subject_to(px[:, 0] == p0[:, 0])
        opti.subject_to(py[:, 0] == p0[:, 1])
        opti.subject_to(vx[:, 0] == v0[:, 0])
        opti.subject_to(vy[:, 0] == v0[:, 1])
        for c in self.directions:
            opti.subject_to(ca.vec(c[0] * vx[:, 1:] + c[1] * vy[:, 1:]) <= v_cap)
            opti.subject_to(ca.vec(c[0] * ax + c[1] * ay) <= a_max * self.inscribed)
        along0 = np.einsum("nk,nk->n", heading[0], v0)
        v_lo = ramp_bound(along0, lim.v_lo, 0.5 * a_max, rel_t[1:], upper=False)
        along = ca.DM(heading[:, :, 0].T) * vx + ca.DM(heading[:, :, 1].T) * vy
        opti.subject_to(ca.vec(along[:, 1:]) >= _fvec(v_lo))
        # weak drag braking: the speed along the reference heading falls by at most |e_lo| per
        # second; soft (exact L1 penalty), as it is a flyability model, not a safety limit
        brake = opti.variable(n, K - 1)
        opti.subject_to(ca.vec(brake) >= 0)
        opti.subject_to(ca.vec(along[:, 1:] - along[:, :-1] + brake) >= lim.excess_lo * h)

        # L1 terms through auxiliaries
        ux, uy = opti.variable(n, K - 1), opti.variable(n, K - 1)
        ex, ey = opti.variable(n, K), opti.variable(n, K)
        for aux, expr in ((ux, ax), (uy, ay), (ex, px - ref_p[:, :, 0].T), (ey, py - ref_p[:, :, 1].T)):
            opti.subject_to(ca.vec(aux - expr) >= 0)
            opti.subject_to(ca.vec(aux + expr) >= 0)
        objective = (o.deviation_weight * h / d * (ca.sum1(ca.vec(ex)) + ca.sum1(ca.vec(ey)))
                     + o.control_weight * h / a_max * (ca.sum1(ca.vec(ux)) + ca.sum1(ca.vec(uy)))
                     + o.braking_weight * ca.sum1(ca.vec(brake)))

        binaries, slacks = [], []
        if pairs:
            ii = [local[i] for i, _ in pairs]
            jj = [local[j] for _, j in pairs]
            rel0 = p0[ii] - p0[jj]
            vrel = v0[ii] - v0[jj]
            rel1 = rel0 + h * vrel
            big_m = d + self._reach(rel0, vrel, 2.0, rel_t) + 1.0
            required = self._required(rel0[:, 0], rel0[:, 1], rel1[:, 0], rel1[:, 1], d, rel_t)
            floor = np.full(len(pairs), self.r_pr + 0.25 * (d - self.r_pr))
            bins, sl = _big_m_disjunction(opti, px[ii, :] - px[jj, :], py[ii, :] - py[jj, :], required, big_m,
                                          len(pairs), floor, None if pattern is None else pattern[0])
            binaries += bins
            slacks.append(sl)
        if obstacle_pairs:
            obstacles = self.scenario.obstacles
            rows = [local[i] for i, _ in obstacle_pairs]
            cx = np.empty((len(obstacle_pairs), K))
            cy = np.empty_like(cx)
            half = np.empty(len(obstacle_pairs))
            for r, (_, j) in enumerate(obstacle_pairs):
                ob = obstacles[j]
                for k, tt in enumerate(times):
                    c, rad, _, _ = obstacle_disc(ob, float(tt))
                    cx[r, k], cy[r, k] = c[0] - origin[0], c[1] - origin[1]
                half[r] = rad + o.obstacle_margin
            reach = np.maximum(self._reach(p0[rows] - np.stack((cx[:, 0], cy[:, 0]), axis=1), v0[rows], 1.0, rel_t),
                               0.0)
            drift = np.max(np.abs(np.stack((cx - cx[:, :1], cy - cy[:, :1]), axis=2)), axis=2)
            big_m = half[:, None] + reach + drift + 1.0
            p1 = p0[rows] + h * v0[rows]
            required = self._required(p0[rows, 0] - cx[:, 0], p0[rows, 1] - cy[:, 0], p1[:, 0] - cx[:, 1],
                                      p1[:, 1] - cy[:, 1], half, rel_t)
            floor = half - 0.75 * o.obstacle_margin
            bins, sl = _big_m_disjunction(opti, px[rows, :] - cx, py[rows, :] - cy, required, big_m,
                                          len(obstacle_pairs), floor, None if pattern is None else pattern[1])
            binaries += bins
            slacks.append(sl)
        for sl in slacks:
            objective = objective + o.margin_weight * h * ca.sum1(ca.vec(sl))
        opti.minimize(objective)

        if o.solver == "highs":
            highs = {"time_limit": o.time_limit, "mip_rel_gap": o.mip_gap, "threads": o.threads,
                     "output_flag": False, "log_to_console": False}
            if o.node_limit:
                highs["mip_max_nodes"] = o.node_limit
            plugin = {"highs": highs}
        else:
            cbc = {"MaximumSeconds": o.time_limit, "AllowableFractionGap": o.mip_gap, "logLevel": 0, "log": 0}
            if o.node_limit:
                cbc["MaxNumNode"] = o.node_limit
            plugin = {"cbc": cbc}
        opti.solver(o.solver, plugin | {"error_on_fail": False})
        solver_time, status, val, violation = solve_opti(opti)
        name = "HiGHS" if o.solver == "highs" else "CBC"
        try:
            sol_x = np.atleast_1d(np.asarray(val(opti.x), float)).ravel()
        except RuntimeError as exc:
            return self._failed(t, active, status, f"{name} {status}: no incumbent ({exc})", solver_time)
        integral = all(np.all(np.abs(np.asarray(val(b)) - np.round(np.asarray(val(b)))) < 1e-6) for b in binaries)
        if not (np.all(np.isfinite(sol_x)) and np.isfinite(violation) and violation <= 1e-5 * (1.0 + d) and integral):
            return self._failed(t, active, status, f"{name} {status}: no incumbent (violation {violation:.3g}, "
                                f"integral {integral})", solver_time)
        slack = max((float(np.max(np.asarray(val(sl), float))) for sl in slacks), default=0.0)
        gap = float(opti.debug.stats().get("mip_gap", math.nan)) if o.solver == "highs" else math.nan
        if gap > 1e30:
            gap = math.nan
        if status not in ("Optimal",):
            gap_txt = "" if math.isnan(gap) else f", gap {gap:.3g}"
            status = f"{status} (incumbent kept{gap_txt})"
        if slack > 1e-6:
            status += f"; {slack:.2f} m of separation margin given up"

        N = len(state)
        positions = np.full((K, N, 3), np.nan)
        velocities = np.full((K, N, 3), np.nan)
        positions[:, idx, 0] = np.asarray(val(px), float).reshape(n, K).T + origin[0]
        positions[:, idx, 1] = np.asarray(val(py), float).reshape(n, K).T + origin[1]
        positions[:, idx, 2] = reference.positions[:, idx, 2]
        velocities[:, idx, 0] = np.asarray(val(vx), float).reshape(n, K).T
        velocities[:, idx, 1] = np.asarray(val(vy), float).reshape(n, K).T
        velocities[:, idx, 2] = reference.velocities[:, idx, 2]
        st = np.full((K, N, 6), np.nan)
        st[:, idx, :3] = positions[:, idx]
        speed, gam, chi = polar_from_velocity(velocities[:, idx].reshape(-1, 3))
        st[:, idx, 3] = speed.reshape(K, n)
        st[:, idx, 4] = gam.reshape(K, n)
        st[:, idx, 5] = np.unwrap(chi.reshape(K, n), axis=0)
        return Plan(times=times.copy(), positions=positions, velocities=velocities, planned=active.copy(),
                    interpolation="linear", status=status, solver_time_s=solver_time,
                    objective=float(val(objective)), gap=gap, states=st, slack=max(slack, 0.0))


def milp_options(scenario) -> MILPOptions:
    """The validated ``[methods.milp]`` options of ``scenario``."""
    return options_from_table(MILPOptions, scenario.methods.get("milp"), "methods.milp")


@register("milp", "centralized MILP (Euler, Big-M separation; CasADi with HiGHS or CBC), receding horizon",
          centralized=True, options=MILPOptions, solve_limit=lambda s: {"time_limit": float(s), "max_rounds": 1})
def build(scenario, seed: int = 0):
    return planner_method(scenario, "milp", MILPPlanner(milp_options(scenario))), None
