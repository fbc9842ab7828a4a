"""The planning envelope (:class:`PlanningLimits`, derived from the vehicle) and the straight-line
plan, with the per-UAV ramped bounds and the envelope report of a plan."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fieldctl.autopilot import AutopilotGains
from fieldctl.guidance import goal_velocity
from fieldctl.vehicle import CHI, GAMMA, G0, V, FixedWing, polar_from_velocity, velocity_vectors, wrap_angle

from .plan import Plan


# ------------------------------------------------------------------------------------------
# the planning envelope and the straight-line plan
@dataclass(frozen=True)
class PlanningLimits:
    """The envelope a planner plans in, derived from the vehicle (see :func:`planning_limits`).

    Attributes
    ----------
    v_lo, v_hi : float
        Planned speed band [m/s].
    lateral_accel : float
        Bound on the horizontal lateral acceleration ``V cos(gamma) chi'`` [m/s^2]; the turn-rate
        bound at speed V is ``lateral_accel / (V cos gamma)`` (eq. 1, chi' = g n sin(phi) / (V cos gamma)).
    excess_lo, excess_hi : float
        Bounds on the specific excess thrust ``(T - D) / m = V' + g sin(gamma)`` [m/s^2].
    normal_lo, normal_hi : float
        Bounds on ``V gamma'`` [m/s^2] (the vertical load-factor range).
    climb_rate, descent_rate : float
        Vertical-rate limits [m/s].
    h_lo, h_hi : float
        Planned altitude band [m].
    """

    v_lo: float
    v_hi: float
    lateral_accel: float
    excess_lo: float
    excess_hi: float
    normal_lo: float
    normal_hi: float
    climb_rate: float
    descent_rate: float
    h_lo: float
    h_hi: float

    def turn_rate(self, speed, gamma=0.0):
        """Planned turn-rate bound [rad/s] at ``speed`` and flight-path angle ``gamma``."""
        return self.lateral_accel / (np.maximum(speed, 1e-3) * np.cos(gamma))


def planning_limits(vehicle: FixedWing, envelope_fraction: float = 0.75, speed_margin: float = 1.0) -> PlanningLimits:
    """The planning envelope: :meth:`FixedWing.rate_bounds` over the speed band, made conservative.

    ``rate_bounds`` gives, per state, a box of virtual controls that the vehicle can always fly.
    It is evaluated on a grid of speeds over the planned band and flight-path angles over the
    climb/descent range, and the tightest value of each bound over the grid is kept, as the
    invariant quantities ``V cos(gamma) chi'`` (lateral acceleration), ``V gamma'`` and
    ``V' + g sin(gamma)`` (specific excess thrust), so that the box holds wherever the plan flies.
    Every bound is then scaled by ``envelope_fraction`` (the tracker flies the plan plus a
    feedback term, which needs headroom). The speed band is narrowed by ``speed_margin`` at both
    ends and the altitude band by the autopilot's ``altitude_margin``.
    """
    if not isinstance(vehicle, FixedWing):
        raise ValueError("the centralized planners plan for the fixed-wing vehicle, "
                         f"got {getattr(vehicle, 'name', vehicle)!r}")
    env = vehicle.envelope
    v_lo, v_hi = env.v_min + speed_margin, env.v_max - speed_margin
    if v_lo >= v_hi:
        raise ValueError(f"speed_margin {speed_margin} leaves no speed band inside [{env.v_min}, {env.v_max}]")
    f = envelope_fraction
    speeds = np.linspace(v_lo, v_hi, 7)
    gam_max = math.asin(min(1.0, max(env.climb_rate_max, env.descent_rate_max) / v_lo))
    gammas = np.linspace(-gam_max, gam_max, 5)
    vv, gg = np.meshgrid(speeds, gammas)
    state = np.zeros((vv.size, 6))
    state[:, V], state[:, GAMMA] = vv.ravel(), gg.ravel()
    lower, upper = vehicle.rate_bounds(state)
    v, cg, sg = state[:, V], np.cos(state[:, GAMMA]), np.sin(state[:, GAMMA])
    lateral = float(np.min(upper[:, 1] * v * cg))
    excess_hi = float(np.min(upper[:, 0] + G0 * sg))
    excess_lo = float(np.max(lower[:, 0] + G0 * sg))
    normal_hi = float(np.min(upper[:, 2] * v))
    normal_lo = float(np.max(lower[:, 2] * v))
    margin = AutopilotGains().altitude_margin
    return PlanningLimits(v_lo=v_lo, v_hi=v_hi, lateral_accel=f * lateral, excess_lo=f * excess_lo,
                          excess_hi=f * excess_hi, normal_lo=f * normal_lo, normal_hi=f * normal_hi,
                          climb_rate=f * env.climb_rate_max, descent_rate=f * env.descent_rate_max,
                          h_lo=env.h_min + margin, h_hi=env.h_max - margin)


def straight_line_plan(t0: float, state: np.ndarray, destinations: np.ndarray, destination_radius: np.ndarray,
                       arrived: np.ndarray, speed, limits: PlanningLimits, step: float, knots: int,
                       planned: np.ndarray | None = None, substeps: int = 4) -> Plan:
    """The go-to-goal plan from the current state: the straight-line warm start and reference.

    Each UAV flies the command of :func:`fieldctl.guidance.goal_velocity` (straight at its
    destination at ``speed``, a scalar or one per UAV (N,); round the loiter circle once it has
    arrived, the arrival latched as the rollout enters the zone), turned into heading, speed and
    climb rate and flown under the planning envelope: heading rate
    ``clip(wrap(chi_goal - chi) / 1 s, +-turn bound)``, speed ``V' + g sin(gamma)`` within the
    excess-thrust bounds with a 2 s time constant, climb rate within the vertical-rate limits
    (gamma' within ``V gamma'`` bounds). Integrated by explicit Euler with ``substeps`` per knot
    interval. Far from conflicts it is what ``none`` flies, so deviating from it is the cost of
    resolution (Raghunathan et al. 2004 warm-start from such a straight-line plan;
    docs/references.md, "NLP").
    """
    n = len(state)
    planned = np.ones(n, bool) if planned is None else np.asarray(planned, bool)
    s = state.copy()
    arr = np.asarray(arrived, bool).copy()
    dt = step / substeps
    times = t0 + step * np.arange(knots)
    states = np.empty((knots, n, 6))
    rates = np.empty((knots, n, 3))

    def rates_of(st, arr_):
        vd = goal_velocity(st[:, :3], destinations, arr_, speed)
        _, _, chi_goal = polar_from_velocity(vd, st[:, CHI])
        vs = np.maximum(st[:, V], 1e-3)
        sg = np.sin(st[:, GAMMA])
        turn = limits.turn_rate(vs, st[:, GAMMA])
        chi_dot = np.clip(wrap_angle(chi_goal - st[:, CHI]) / 1.0, -turn, turn)
        excess = np.clip((speed - vs) / 2.0 + G0 * sg, limits.excess_lo, limits.excess_hi)
        v_dot = excess - G0 * sg
        hdot = np.clip(vd[:, 2], -limits.descent_rate, limits.climb_rate)
        gam_goal = np.arcsin(np.clip(hdot / vs, -1.0, 1.0))
        gam_dot = np.clip((gam_goal - st[:, GAMMA]) / 1.0, limits.normal_lo / vs, limits.normal_hi / vs)
        return np.stack((v_dot, chi_dot, gam_dot), axis=1)

    for k in range(knots):
        states[k] = s
        rates[k] = rates_of(s, arr)
        if k == knots - 1:
            break
        for _ in range(substeps):
            u = rates_of(s, arr)
            vel = velocity_vectors(s)
            s = s.copy()
            s[:, :3] += dt * vel
            s[:, V] = np.clip(s[:, V] + dt * u[:, 0], 1e-3, None)
            s[:, CHI] = s[:, CHI] + dt * u[:, 1]  # continuous, not wrapped: collocation needs it
            s[:, GAMMA] = s[:, GAMMA] + dt * u[:, 2]
            arr = arr | (np.linalg.norm(s[:, :3] - destinations, axis=1) <= destination_radius)
    positions = states[:, :, :3].copy()
    velocities = velocity_vectors(states.reshape(-1, 6)).reshape(knots, n, 3)
    positions[:, ~planned] = np.nan
    velocities[:, ~planned] = np.nan
    return Plan(times=times, positions=positions, velocities=velocities, planned=planned, interpolation="hermite",
                status="straight-line", states=states, rates=rates)


def ramp_bound(initial: np.ndarray, limit: float, rate: float, times: np.ndarray, upper: bool) -> np.ndarray:
    """Per-UAV bound over knots (n, K): ``limit``, relaxed for a UAV that starts beyond it.

    A measured state slightly outside the planned band (which is narrower than the vehicle's)
    would make the first knots infeasible; for such a UAV the bound starts just beyond the
    measured value and moves to ``limit`` at ``rate`` per second.
    """
    initial = np.asarray(initial, float)
    excess = (initial - limit) if upper else (limit - initial)
    relax = np.maximum(0.0, excess[:, None] + 1e-3 - rate * np.asarray(times)[None, :])
    relax[excess <= 0.0] = 0.0
    return limit + relax if upper else limit - relax


def plan_envelope_report(plan: Plan, vehicle: FixedWing) -> dict:
    """Envelope figures of a plan at its knots, from its velocities alone (solver-independent).

    Speed ``|v_k|``; heading rate and flight-path rate by central differences of the knot
    velocities' heading and flight-path angle; compared with the vehicle's own
    :meth:`~FixedWing.rate_bounds` at the knot state. Returns the smallest and largest speed, the
    largest ratio ``|chi'| / chi'_max(V, gamma)`` (<= 1 inside the turn bound), the largest
    vertical rate and the largest ``|gamma'|``.
    """
    vel = plan.velocities[:, plan.planned]
    k, n = vel.shape[:2]
    speed, gam, chi = polar_from_velocity(vel.reshape(-1, 3))
    speed, gam, chi = speed.reshape(k, n), gam.reshape(k, n), np.unwrap(chi.reshape(k, n), axis=0)
    chi_rate = np.gradient(chi, plan.times, axis=0)
    gam_rate = np.gradient(gam, plan.times, axis=0)
    st = np.zeros((k * n, 6))
    st[:, V], st[:, GAMMA] = speed.ravel(), gam.ravel()
    _, upper = vehicle.rate_bounds(st)
    ratio = np.abs(chi_rate).ravel() / upper[:, 1]
    return {"speed_min": float(speed.min()), "speed_max": float(speed.max()),
            "turn_ratio_max": float(ratio.max()), "climb_rate_max": float(vel[..., 2].max()),
            "descent_rate_max": float(-vel[..., 2].min()), "gamma_rate_max": float(np.abs(gam_rate).max())}
