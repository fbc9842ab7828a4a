"""Crosscheck of the centralized planners (``nlp``, ``milp``) against reference optima.

Two cases, two UAVs at 15 m/s, 100 m altitude, no jitter, the default vehicle and protection
zone (r_pr = h_pr = 3 m), each planner's default options except a 12 s horizon (so that the
encounter, 8 s ahead in the swap, lies well inside it):

* ``swap``: a head-on exchange of positions, A (-120, 0) -> (120, 0), B (120, 0) -> (-120, 0);
  the straight-line plans meet at t = 8 s (closing speed 30 m/s);
* ``crossing``: a 90-degree crossing, A (-120, 0) -> (120, 0), B (0, -120) -> (0, 120); the
  straight-line plans meet at the origin at t = 8 s (relative speed 15 sqrt(2) = 21.2 m/s).

The problem each planner solves is stated in its module (comparisons/methods/nlp.py, milp.py):
minimum deviation from the straight-line plan plus control effort, the keep-out of radius
``r_k = r_pr (1 + separation_margin) = 6 m`` between the two, the planning envelope. The
reference optimum is a high-accuracy solve of that same problem:

``nlp`` (reference: the continuous problem)
    The planner discretises by trapezoidal collocation on ``step`` = 0.5 s elements and imposes
    the keep-out at the knots and ``S - 1`` = 2 chord points per element. The reference is the
    same code on a grid 8 times finer (0.0625 s), 8 points per element and IPOPT at ``tol`` 1e-9:
    its sample spacing is 0.25 m of relative motion, so it is the continuous problem to about
    0.05 % (below). The planner's stated tolerance follows from how the samples relax the
    constraint. With ``c = |v_rel| step / S`` the relative distance travelled between two
    consecutive samples, a relative path that keeps both samples out of the circle of radius
    r_k can cut into it by at most the sagitta, i.e. it stays beyond ``r_eff = sqrt(r_k^2 -
    (c/2)^2)``. The problem is, to first order, homogeneous of degree 2 in the deviation (the
    deviation and effort terms are quadratic, the deviation needed scales with the radius), so
    ``J(r_eff) = (r_eff / r_k)^2 J(r_k)``, and the sampled optimum lies in
    ``[J* (1 - (c / 2 r_k)^2), J*]`` up to the trapezoid quadrature of the objective. Tolerance:
    ``|J - J*| / J* <= (c / 2 r_k)^2 + 0.01`` (1 % for the quadrature, the non-linear envelope and
    IPOPT's tol), with ``|v_rel|`` the largest horizontal relative speed of the plan's knots.
    At 0.5 s / 3 points the plans' relative speeds reach 32.4 m/s (swap) and 23.0 m/s (crossing;
    the UAVs speed up while they pass), so c = 5.4 m and 3.8 m: tolerances 21.2 % and 11.2 %. The
    gap is expected to be negative (the coarse plan cuts the corner), and the same relaxation
    bounds the plan's own separation from below by ``r_eff`` (5.36 m and 5.69 m). The reference's
    spacing is 0.25 m (0.18 m), its own relaxation below 0.05 %.

``milp`` (reference: the same MILP solved to optimality by another solver)
    The MILP is its own discrete problem (Euler on 1 s steps, L1 objective, keep-out squares), so
    the reference is that MILP solved with ``mip_gap`` 0 by CBC (an independent branch and bound;
    the planner uses HiGHS). HiGHS stops at a relative gap ``g = (J - LB) / J <= mip_gap``
    (0.05), and ``LB <= J*``, so ``(J - J*) / J* <= g / (1 - g)``: tolerance 5.26 %, one-sided
    (the planner cannot beat the optimum by more than the solvers' feasibility tolerance, 1e-6).

Every plan is verified in continuous time with
:func:`comparisons.planning.verify_plan_separation` (16 straight pieces per knot interval, exact
closest approach per piece); the row reports its minimum separation, whether any pair enters
the protection zone (r_pr = 3 m), and the separation the planner's constraints guarantee: the
sagitta bound ``r_eff`` above for ``nlp`` (less 5 cm for the Hermite curve between chords), r_k
for ``milp`` (its keep-out squares hold on whole Euler segments).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fieldctl.scenario import Jitter, Scenario, SimulationSettings, UAVSpec

from ..methods.milp import MILPPlanner, milp_options
from ..methods.nlp import NLPPlanner, nlp_options
from ..planning import verify_plan_separation

CASES = ("swap", "crossing")
PLANNERS = ("nlp", "milp")
HORIZON = 12.0
SPEED = 15.0
NLP_QUADRATURE_TOL = 0.01
"""Allowance of the nlp tolerance for the objective's trapezoid quadrature, the envelope and IPOPT."""
NLP_REFERENCE = {"step": 0.0625, "separation_substeps": 8, "tol": 1e-9, "max_cpu_time": 120.0, "max_iter": 3000}
MILP_REFERENCE = {"solver": "cbc", "mip_gap": 0.0, "time_limit": 120.0}
FEASIBILITY = 1e-6
HERMITE_SLACK = 0.05
"""[m] the cubic Hermite curve departs from the chords between samples by a few centimetres."""


def scenario(case: str, method: str, options: dict | None = None) -> Scenario:
    """The ``swap`` or ``crossing`` case (module docstring) with ``[methods.<method>]`` options."""
    a = UAVSpec((-120.0, 0.0, 100.0), SPEED, 0.0, (120.0, 0.0, 100.0))
    if case == "swap":
        b = UAVSpec((120.0, 0.0, 100.0), SPEED, 180.0, (-120.0, 0.0, 100.0))
    elif case == "crossing":
        b = UAVSpec((0.0, -120.0, 100.0), SPEED, 90.0, (0.0, 120.0, 100.0))
    else:
        raise ValueError(f"case: must be one of {', '.join(CASES)}, got {case!r}")
    return Scenario(name=f"crosscheck-{case}", uavs=(a, b), destination_radius=15.0, jitter=Jitter(0.0, 0.0),
                    simulation=SimulationSettings(dt=0.05, t_max=20.0),
                    methods={method: {"horizon": HORIZON} | dict(options or {})})


def first_plan(case: str, method: str, options: dict | None = None):
    """The planner's first plan from the initial state: ``(plan, planner, scenario)``."""
    sc = scenario(case, method, options)
    planner = NLPPlanner(nlp_options(sc)) if method == "nlp" else MILPPlanner(milp_options(sc))
    planner.reset(sc)
    pos, speed, heading = sc.initial_conditions(0)
    state = planner.vehicle.initial_state(pos, speed, heading)
    n = len(state)
    plan = planner.plan(0.0, state, np.ones(n, bool), np.zeros(n, bool))
    if not plan.ok:
        raise RuntimeError(f"{method} on {case}: no plan ({plan.error})")
    return plan, planner, sc


def nlp_sample_spacing(plan, planner) -> float:
    """``c = |v_rel| step / S`` [m]: the largest relative distance between two separation samples."""
    o = planner.options
    vel = plan.velocities[:, plan.planned, :2]
    v_rel = float(np.max(np.linalg.norm(vel[:, 0] - vel[:, 1], axis=1)))
    return v_rel * o.step / o.separation_substeps


def nlp_tolerance(plan, planner) -> float:
    """The nlp tolerance ``(c / 2 r_k)^2 + 0.01`` of the module docstring, from the plan's knots."""
    return (nlp_sample_spacing(plan, planner) / (2.0 * planner.keep_radius)) ** 2 + NLP_QUADRATURE_TOL


def separation_bound(plan, planner, method: str) -> float:
    """Smallest separation the planner's constraints guarantee in continuous time [m]: the sagitta
    bound ``sqrt(r_k^2 - (c/2)^2)`` for ``nlp`` (less the Hermite chord error, HERMITE_SLACK),
    the keep-out half-width r_k for ``milp``, less the slack the plan used (exact for the Euler
    segments; module docstring)."""
    r_k = planner.keep_radius
    if method == "milp":
        return r_k - plan.slack - 1e-6 * r_k  # less any margin given up (soft above a floor), and LP tolerance
    c = nlp_sample_spacing(plan, planner)
    return math.sqrt(max(r_k * r_k - 0.25 * c * c, 0.0)) - HERMITE_SLACK


@dataclass(frozen=True)
class PlannerRow:
    """One row: the planner's cost against the reference optimum, and its continuous-time check.

    ``relative_gap = (cost - reference_cost) / reference_cost``; ``within`` is ``|gap| <= tolerance``
    for ``nlp`` and ``-1e-6 <= gap <= tolerance`` for ``milp`` (module docstring)."""

    case: str
    planner: str
    cost: float
    reference_cost: float
    relative_gap: float
    tolerance: float
    min_separation_m: float
    separation_bound_m: float
    reference_min_separation_m: float
    separation_ok: bool
    status: str
    reference_status: str

    @property
    def within(self) -> bool:
        lo = -self.tolerance if self.planner == "nlp" else -FEASIBILITY
        return lo <= self.relative_gap <= self.tolerance

    @property
    def ok(self) -> bool:
        return self.within and self.separation_ok and self.min_separation_m >= self.separation_bound_m


def planner_row(case: str, method: str) -> PlannerRow:
    """Run the planner (defaults, 12 s horizon) and its reference on one case."""
    plan, planner, sc = first_plan(case, method)
    ref, _, _ = first_plan(case, method, NLP_REFERENCE if method == "nlp" else MILP_REFERENCE)
    r_pr, h_pr = sc.protection_radius, sc.protection_height
    check = verify_plan_separation(plan, r_pr, h_pr, substeps=16)
    ref_check = verify_plan_separation(ref, r_pr, h_pr, substeps=16)
    if method == "nlp":
        tol = nlp_tolerance(plan, planner)
    else:
        g = planner.options.mip_gap
        tol = g / (1.0 - g)
    gap = (plan.objective - ref.objective) / ref.objective
    return PlannerRow(case=case, planner=method, cost=float(plan.objective), reference_cost=float(ref.objective),
                      relative_gap=float(gap), tolerance=float(tol), min_separation_m=check.min_separation_m,
                      separation_bound_m=separation_bound(plan, planner, method),
                      reference_min_separation_m=ref_check.min_separation_m,
                      separation_ok=bool(check.ok and ref_check.ok), status=plan.status,
                      reference_status=ref.status)


def planner_rows(cases=CASES, planners=PLANNERS) -> list[PlannerRow]:
    """Every (case, planner) row."""
    return [planner_row(c, p) for c in cases for p in planners]


def format_rows(rows) -> str:
    """The rows as a Markdown table."""
    out = ["| case | planner | cost | reference | gap | tolerance | min sep [m] | bound [m] | ref min sep [m] | ok |",
           "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in rows:
        out.append(f"| {r.case} | {r.planner} | {r.cost:.5g} | {r.reference_cost:.5g} | {100 * r.relative_gap:+.2f} % "
                   f"| {100 * r.tolerance:.2f} % | {r.min_separation_m:.3f} | {r.separation_bound_m:.3f} "
                   f"| {r.reference_min_separation_m:.3f} "
                   f"| {'yes' if r.ok else 'NO'} |")
    return "\n".join(out)


if __name__ == "__main__":  # pragma: no cover
    print(format_rows(planner_rows()))
