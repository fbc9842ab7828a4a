"""``nlp``: centralized optimal control by direct collocation in CasADi, solved with IPOPT.

The approach of the paper's ref. 8 (Raghunathan, Gopal, Subramanian, Biegler, Samad 2004;
docs/references.md, "NLP"): the joint optimal-control problem of all UAVs is turned into a finite
NLP by
collocation on finite elements, the protected-zone disjunctions are replaced by smooth
squared-distance constraints, and an interior-point method (IPOPT) solves it, warm-started from
the straight-line plan. Planned receding-horizon (the solve time grows quickly with N).

Planning model (the kinematic rows of the paper's eq. 1, with the dynamic rows as virtual
controls of bounded magnitude; :class:`~comparisons.planning.PlanningLimits`):

    x' = V cos(gamma) cos(chi)     V'     = e - g sin(gamma)      e = (T - D)/m in [e_lo, e_hi]
    y' = V cos(gamma) sin(chi)     chi'   = w / (V cos(gamma))    |w| <= g a_lo tan(phi_max)
    h' = V sin(gamma)              gamma' = q / V                 q in [g (a_lo - cos gamma), g (a_hi - cos gamma)]

with ``V`` in the planned speed band, ``V sin(gamma)`` within the climb/descent limits and ``h``
within the altitude band; the control bounds are those of
:meth:`fieldctl.vehicle.FixedWing.rate_bounds` (the turn bound g n sin(phi_max) / V;
docs/design.md, "The vehicle"),
scaled by ``envelope_fraction``. Trapezoidal collocation on a uniform grid of ``step`` seconds:
``s_{k+1} = s_k + step/2 (f_k + f_{k+1})``, controls piecewise linear.

Separation (smooth): for every constrained pair and evaluation point,
``(dx^2 + dy^2) / r_k^2 + dh^2 / h_k^2 >= 1`` with ``r_k = r_pr (1 + separation_margin)`` and
``h_k`` from :meth:`~comparisons.planning.CentralizedPlanner.keep_height_for`: the ellipsoid
contains the protection cylinder grown by half the margin on both axes, so a plan outside it is
outside the LoS zone with margin. Evaluation points are the knots and ``separation_substeps - 1``
points on the chord of each knot interval: with 0.5 s elements a head-on pair closes 16 m per
interval, so knots alone let pairs pass through each other between samples, which
:func:`~comparisons.planning.verify_plan_separation` detects (a test shows it); the chord points
bound the unchecked stretch to 16 / separation_substeps m, well inside the keep-out chord
``2 sqrt(r_k^2 - r_pr^2)``. Chords rather than the Hermite curve: the curve's midpoint departs
from the chord by ``step (v_k - v_k+1) / 8``, a few centimetres here, while the Hermite points
couple every state of both UAVs and made IPOPT's KKT factorisation about three times slower
(measured). Obstacles: the horizontal (cylinders; prisms by their circumscribed cylinder) or
3-D (spheres) distance to the centre at the point's time is at least radius + ``obstacle_margin``
(a constrained cylinder or prism is kept out of at every altitude: the plan does not overfly it).
A pair (or UAV and obstacle) that starts inside its keep-out is required only to leave it within
``keep_recovery`` seconds (the requirement rises linearly from 95 % of its initial value), so
that the problem stays feasible; there are no slack variables.

Objective: minimum deviation from the straight-line plan,
``sum_k w_k |p_k - p_ref,k|^2 / r_k^2`` (trapezoid weights, the altitude error weighted by
``vertical_weight``), times ``deviation_weight``, plus
``control_weight * sum_k w_k ((e/e_hi)^2 + (w/w_max)^2 + (q/q_lo)^2)``.

Warm start: the straight-line plan (:func:`~comparisons.planning.straight_line_plan`), with every
constrained UAV offset to its right by ``r_k`` (ramped in over 2 s). At a symmetric encounter (the
circle scenarios) the straight-line plan puts pairs on top of each other, where the gradient of a
squared distance vanishes and IPOPT stalls; a consistent right-hand offset breaks the symmetry
(the rule the filter follows in head-on cases; docs/design.md, "The safety filter"). Headings
are kept continuous (not wrapped), which the collocation equations need.

IPOPT runs quiet (``print_level 0``, ``print_time False``, ``sb yes``) with a CPU-time limit
``max_cpu_time`` per solve. A solve that stops early (time or iteration limit, restoration
failure) is used only when its last iterate satisfies every constraint within ``feasibility_tol``;
otherwise the plan carries the error and the tracker falls back (see
:class:`~comparisons.planning.PlanTracker`).

What it assumes it knows: a perfect global picture, every UAV's state without delay or loss and
the whole scenario (:class:`~comparisons.planning.PlanTracker` says exactly what).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from fieldctl.obstacles import Sphere
from fieldctl.scenario.options import number, options_from_table, whole
from fieldctl.vehicle import CHI, G0, GAMMA, H, V, X, Y, velocity_vectors

from ..planning import CentralizedPlanner, Plan, PlannerOptions, obstacle_disc, planner_method, ramp_bound, solve_opti
from . import register

ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
EARLY_STOPS = ("Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded", "Maximum_Iterations_Exceeded",
               "Restoration_Failed", "Search_Direction_Becomes_Too_Small", "Error_In_Step_Computation")


@dataclass(frozen=True)
class NLPOptions(PlannerOptions):
    """Options of ``nlp`` (``[methods.nlp]`` in a scenario file); see :class:`PlannerOptions` too.

    Defaults: a 12 s horizon on 0.5 s elements, re-planned every 3 s, keep-out radius 2 r_pr,
    pairs whose straight-line plans stay 10 m outside the keep-out left out (constraint
    generation adds them back when needed); IPOPT stops after ``max_cpu_time`` = 4 s of CPU per
    solve. Chosen so that a run of ``paper-exp1`` or ``circle-8`` takes well under a minute.

    Attributes
    ----------
    max_cpu_time : float
        IPOPT's CPU-time limit per solve [s].
    max_iter : int
        IPOPT's iteration limit per solve.
    tol : float
        IPOPT's convergence tolerance.
    feasibility_tol : float
        Largest constraint violation accepted in the last iterate of a solve that stopped early.
    separation_substeps : int
        Separation and obstacle constraints per knot interval (the knot plus
        ``separation_substeps - 1`` Hermite points inside the interval).
    deviation_weight, control_weight : float
        Weights of the objective (deviation from the straight-line plan, control effort).
    keep_recovery : float
        A pair (or UAV and obstacle) that starts inside its keep-out must be out of it after this
        long [s]; before that the required distance rises linearly from 95 % of the initial one.
    vertical_weight : float
        Weight of the altitude deviation relative to the horizontal deviation (> 1 prefers
        horizontal manoeuvres).
    """

    horizon: float = 12.0
    step: float = 0.5
    replan_period: float = 3.0
    max_cpu_time: float = 4.0
    max_iter: int = 300
    tol: float = 1e-4
    feasibility_tol: float = 1e-3
    separation_substeps: int = 3
    deviation_weight: float = 1.0
    control_weight: float = 1.0
    keep_recovery: float = 3.0
    vertical_weight: float = 2.0

    OPTION_RULES: ClassVar[dict] = PlannerOptions.OPTION_RULES | {
        "max_cpu_time": number(0.0, 3600.0, lo_open=True, unit="s"), "max_iter": whole(1, 100000),
        "tol": number(0.0, 1.0, lo_open=True), "feasibility_tol": number(0.0, 1.0, lo_open=True),
        "separation_substeps": whole(1, 50), "deviation_weight": number(0.0), "control_weight": number(0.0),
        "keep_recovery": number(0.0, 600.0, lo_open=True, unit="s"), "vertical_weight": number(0.0),
    }


def _fvec(a: np.ndarray) -> np.ndarray:
    """Column-major flattening, the order of ``casadi.vec``."""
    return np.asarray(a, float).ravel(order="F")


class NLPPlanner(CentralizedPlanner):
    """Trapezoidal direct collocation of the planning model, separation as smooth constraints."""

    name = "nlp"
    options_class = NLPOptions

    def solve(self, t, state, active, reference: Plan, pairs, obstacle_pairs) -> Plan:
        o: NLPOptions = self.options
        lim = self.limits
        idx = np.flatnonzero(active)
        n, K, h = len(idx), o.knots, o.step
        local = {int(i): k for k, i in enumerate(idx)}
        times = reference.times
        rel_t = times - times[0]
        origin = np.zeros(3)
        origin[:2] = state[idx, :2].mean(axis=0)
        s0 = state[idx].copy()
        s0[:, :3] -= origin
        ref_states = reference.states[:, idx].copy()
        ref_states[:, :, :3] -= origin
        ref_rates = reference.rates[:, idx]

        opti = ca.Opti()
        px, py, pz = opti.variable(n, K), opti.variable(n, K), opti.variable(n, K)
        vv, gam, chi = opti.variable(n, K), opti.variable(n, K), opti.variable(n, K)
        ex, wl, qn = opti.variable(n, K), opti.variable(n, K), opti.variable(n, K)
        cg, sg = ca.cos(gam), ca.sin(gam)
        fx, fy, fz = vv * cg * ca.cos(chi), vv * cg * ca.sin(chi), vv * sg
        derivs = ((px, fx), (py, fy), (pz, fz), (vv, ex - G0 * sg), (chi, wl / (vv * cg)), (gam, qn / vv))
        for s, f in derivs:
            opti.subject_to(ca.vec(s[:, 1:] - s[:, :-1] - 0.5 * h * (f[:, 1:] + f[:, :-1])) == 0)
        for s, col in ((px, X), (py, Y), (pz, H), (vv, V), (gam, GAMMA), (chi, CHI)):
            opti.subject_to(s[:, 0] == s0[:, col])

        # envelope, from knot 1 on (knot 0 is the measured state)
        tk = rel_t[1:]
        v_lo = ramp_bound(s0[:, V], lim.v_lo, 0.5 * abs(lim.excess_lo) + 0.1, tk, upper=False)
        v_hi = ramp_bound(s0[:, V], lim.v_hi, 0.5 * abs(lim.excess_lo) + 0.1, tk, upper=True)
        opti.subject_to(ca.vec(vv[:, 1:]) >= _fvec(v_lo))
        opti.subject_to(ca.vec(vv[:, 1:]) <= _fvec(v_hi))
        hdot0 = s0[:, V] * np.sin(s0[:, GAMMA])
        climb = ramp_bound(hdot0, lim.climb_rate, 1.0, tk, upper=True)
        descent = ramp_bound(-hdot0, lim.descent_rate, 1.0, tk, upper=True)
        opti.subject_to(ca.vec(fz[:, 1:]) <= _fvec(climb))
        opti.subject_to(ca.vec(fz[:, 1:]) >= -_fvec(descent))
        h_lo = ramp_bound(s0[:, H], lim.h_lo, 1.0, tk, upper=False)
        h_hi = ramp_bound(s0[:, H], lim.h_hi, 1.0, tk, upper=True)
        opti.subject_to(ca.vec(pz[:, 1:]) >= _fvec(h_lo))
        opti.subject_to(ca.vec(pz[:, 1:]) <= _fvec(h_hi))
        opti.subject_to(opti.bounded(-0.5, ca.vec(gam), 0.5))
        opti.subject_to(opti.bounded(lim.excess_lo, ca.vec(ex), lim.excess_hi))
        opti.subject_to(opti.bounded(-lim.lateral_accel, ca.vec(wl), lim.lateral_accel))
        opti.subject_to(opti.bounded(lim.normal_lo, ca.vec(qn), lim.normal_hi))

        # evaluation points: knots 1..K-1 and points on the chord of every interval
        S = o.separation_substeps
        ex_pts, ey_pts, ez_pts, et = [px[:, 1:]], [py[:, 1:]], [pz[:, 1:]], [times[1:]]
        for j in range(1, S):
            tau = j / S
            for pts, p in ((ex_pts, px), (ey_pts, py), (ez_pts, pz)):
                pts.append((1.0 - tau) * p[:, :-1] + tau * p[:, 1:])
            et.append(times[:-1] + tau * h)
        qx, qy, qz = ca.horzcat(*ex_pts), ca.horzcat(*ey_pts), ca.horzcat(*ez_pts)
        eval_t = np.concatenate(et)

        constrained = np.zeros(n, bool)
        if pairs:
            ii = [local[i] for i, _ in pairs]
            jj = [local[j] for _, j in pairs]
            constrained[ii] = constrained[jj] = True
            dx = qx[ii, :] - qx[jj, :]
            dy = qy[ii, :] - qy[jj, :]
            dz = qz[ii, :] - qz[jj, :]
            g_sep = (dx * dx + dy * dy) / self.keep_radius**2 + dz * dz / self.keep_height**2
            d0 = s0[ii, :3] - s0[jj, :3]
            g0 = (d0[:, 0] ** 2 + d0[:, 1] ** 2) / self.keep_radius**2 + d0[:, 2] ** 2 / self.keep_height**2
            opti.subject_to(ca.vec(g_sep) >= _fvec(self._required(g0, eval_t - times[0])))
        if obstacle_pairs:
            obstacles = self.scenario.obstacles
            rows, cx, cy, cz, rad, spherical = [], [], [], [], [], []
            for i, j in obstacle_pairs:
                c = np.array([obstacle_disc(obstacles[j], float(tt))[0] for tt in eval_t])
                rows.append(local[i])
                cx.append(c[:, 0] - origin[0])
                cy.append(c[:, 1] - origin[1])
                cz.append(c[:, 2])
                rad.append(obstacle_disc(obstacles[j], float(times[0]))[1] + o.obstacle_margin)
                spherical.append(isinstance(obstacles[j], Sphere))
            constrained[rows] = True
            cx, cy, cz = np.array(cx), np.array(cy), np.array(cz)
            rad = np.array(rad)
            sph = np.array(spherical, float)
            ox = qx[rows, :] - cx
            oy = qy[rows, :] - cy
            oz = (qz[rows, :] - cz) * sph[:, None]
            g_obs = (ox * ox + oy * oy + oz * oz) / (rad[:, None] ** 2)
            c0 = np.array([obstacle_disc(obstacles[j], float(times[0]))[0] for _, j in obstacle_pairs])
            r0 = s0[rows, :3] - (c0 - origin)
            r0[:, 2] *= sph
            g0 = np.sum(r0 * r0, axis=1) / rad**2
            opti.subject_to(ca.vec(g_obs) >= _fvec(self._required(g0, eval_t - times[0])))

        wk = np.full(K, h)
        wk[0] = wk[-1] = 0.5 * h
        wk = np.tile(wk, (n, 1))
        rx, ry, rz = (ref_states[:, :, c].T for c in (X, Y, H))
        dev = ca.sum1(ca.vec(wk * ((px - rx) ** 2 + (py - ry) ** 2 + o.vertical_weight * (pz - rz) ** 2)))
        dev = dev / self.keep_radius**2
        effort = ca.sum1(ca.vec(wk * ((ex / lim.excess_hi) ** 2 + (wl / lim.lateral_accel) ** 2
                                      + (qn / abs(lim.normal_lo)) ** 2)))
        objective = o.deviation_weight * dev + o.control_weight * effort
        opti.minimize(objective)

        # warm start: the straight-line plan, constrained UAVs offset to the right of it
        ws = ref_states.copy()
        ramp = np.minimum(1.0, rel_t / 2.0)[:, None] * constrained[None, :] * self.keep_radius
        ws[:, :, X] += ramp * np.sin(ws[:, :, CHI])
        ws[:, :, Y] -= ramp * np.cos(ws[:, :, CHI])
        for s, col in ((px, X), (py, Y), (pz, H), (vv, V), (gam, GAMMA), (chi, CHI)):
            opti.set_initial(s, ws[:, :, col].T)
        rv, rg = ref_states[:, :, V].T, ref_states[:, :, GAMMA].T
        opti.set_initial(ex, np.clip(ref_rates[:, :, 0].T + G0 * np.sin(rg), lim.excess_lo, lim.excess_hi))
        opti.set_initial(wl, np.clip(rv * np.cos(rg) * ref_rates[:, :, 1].T, -lim.lateral_accel, lim.lateral_accel))
        opti.set_initial(qn, np.clip(rv * ref_rates[:, :, 2].T, lim.normal_lo, lim.normal_hi))

        opti.solver("ipopt", {"print_time": False, "error_on_fail": False, "expand": False},
                    {"print_level": 0, "sb": "yes", "max_cpu_time": o.max_cpu_time, "max_iter": o.max_iter,
                     "tol": o.tol, "acceptable_tol": 10 * o.tol, "acceptable_iter": 5})
        solver_time, status, val, violation = solve_opti(opti)
        if not np.isfinite(violation):
            return self._failed(t, active, status, f"IPOPT {status}: no usable iterate", solver_time)
        if status not in ACCEPTED:
            if status in EARLY_STOPS and violation <= o.feasibility_tol:
                status = f"{status} (feasible iterate, violation {violation:.1e})"
            else:
                return self._failed(t, active, status, f"IPOPT {status}: constraint violation {violation:.3g} "
                                    f"in the last iterate", solver_time)

        N = len(state)
        st = np.full((K, N, 6), np.nan)
        rates = np.full((K, N, 3), np.nan)
        for s, col in ((px, X), (py, Y), (pz, H), (vv, V), (gam, GAMMA), (chi, CHI)):
            st[:, idx, col] = np.asarray(val(s), float).reshape(n, K).T
        st[:, idx, :3] += origin
        e_v, w_v, q_v = (np.asarray(val(a), float).reshape(n, K).T for a in (ex, wl, qn))
        sv, sgv = st[:, idx, V], st[:, idx, GAMMA]
        rates[:, idx, 0] = e_v - G0 * np.sin(sgv)
        rates[:, idx, 1] = w_v / (sv * np.cos(sgv))
        rates[:, idx, 2] = q_v / sv
        positions = st[:, :, :3].copy()
        velocities = np.full((K, N, 3), np.nan)
        velocities[:, idx] = velocity_vectors(st[:, idx].reshape(-1, 6)).reshape(K, n, 3)
        return Plan(times=times.copy(), positions=positions, velocities=velocities, planned=active.copy(),
                    interpolation="hermite", status=status, solver_time_s=solver_time,
                    objective=float(val(objective)), states=st, rates=rates)

    def _required(self, g0: np.ndarray, rel_times: np.ndarray) -> np.ndarray:
        """Required normalised squared distance (P, M) at the evaluation points: 1, or for a pair
        (or UAV-obstacle pair) that starts inside its keep-out (g0 < 1), a level that starts just
        below g0 and rises to 1 within ``keep_recovery`` seconds (no slack variables: a relaxed
        start instead of an infeasible problem)."""
        o: NLPOptions = self.options
        lvl = 0.95 * np.minimum(g0, 1.0)[:, None] + (1.0 - 0.95 * np.minimum(g0, 1.0))[:, None] * np.clip(
            rel_times[None, :] / o.keep_recovery, 0.0, 1.0)
        return np.where(g0[:, None] >= 1.0, 1.0, lvl)


def nlp_options(scenario) -> NLPOptions:
    """The validated ``[methods.nlp]`` options of ``scenario``."""
    return options_from_table(NLPOptions, scenario.methods.get("nlp"), "methods.nlp")


@register("nlp", "centralized optimal control by direct collocation (CasADi, IPOPT), receding horizon",
          centralized=True, options=NLPOptions, solve_limit=lambda s: {"max_cpu_time": float(s), "max_rounds": 1})
def build(scenario, seed: int = 0):
    return planner_method(scenario, "nlp", NLPPlanner(nlp_options(scenario))), None
