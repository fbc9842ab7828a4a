"""The plan: a joint trajectory of the swarm on a time grid, its interpolation, and the record of
its separation check (:class:`SeparationCheck`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

INTERPOLATIONS = ("hermite", "linear")


# ------------------------------------------------------------------------------------------
# the plan
@dataclass
class Plan:
    """A joint trajectory of the swarm on a time grid, and how it was obtained.

    Attributes
    ----------
    times : ndarray (K,)
        Absolute knot times [s], increasing.
    positions, velocities : ndarray (K, N, 3)
        Inertial positions [m] and velocities [m/s] per knot and UAV. Rows of UAVs that are not
        in the plan (``planned`` false) are NaN.
    planned : ndarray (N,) of bool
        Which UAVs the plan covers.
    interpolation : {"hermite", "linear"}
        How the plan is read between knots: ``"hermite"`` is the cubic Hermite curve through the
        knot positions with the knot velocities as tangents (for a trapezoidal-collocation plan
        this is exactly its quadratic state interpolant); ``"linear"`` joins the knot positions
        by straight segments (the Euler plan of the MILP flies v_k over [t_k, t_k+1]).
    status : str
        The solver's status text (``"straight-line"`` for the go-to-goal plan).
    solve_time_s : float
        Wall time spent producing the plan (model build, every solve, checks) [s].
    solver_time_s : float
        Time the solver itself reported, summed over the solves of this plan [s].
    objective, gap : float
        Objective value and relative MIP gap (NaN when not applicable).
    error : str or None
        Why the plan is not usable, or None.
    states, rates : ndarray (K, N, 6) / (K, N, 3), optional
        Full states (x, y, h, V, gamma, chi) and virtual controls (V', chi', gamma') at the knots
        when the planner has them.
    slack : float
        Largest separation / keep-out slack the solver used (0 when none).
    rounds : int
        Solves made by constraint generation for this plan.
    pairs_constrained, obstacle_pairs_constrained : int
        Number of UAV pairs and of (UAV, obstacle) pairs that carried constraints in the last solve.
    check : SeparationCheck or None
        The independent separation check of the plan (filled by the planner).
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    planned: np.ndarray
    interpolation: str = "hermite"
    status: str = ""
    solve_time_s: float = 0.0
    solver_time_s: float = 0.0
    objective: float = math.nan
    gap: float = math.nan
    error: str | None = None
    states: np.ndarray | None = None
    rates: np.ndarray | None = None
    slack: float = 0.0
    rounds: int = 0
    pairs_constrained: int = 0
    obstacle_pairs_constrained: int = 0
    check: "SeparationCheck | None" = None

    def __post_init__(self):
        self.times = np.asarray(self.times, float)
        self.positions = np.asarray(self.positions, float)
        self.velocities = np.asarray(self.velocities, float)
        self.planned = np.asarray(self.planned, bool)
        k = len(self.times)
        if k < 2 or np.any(np.diff(self.times) <= 0.0):
            raise ValueError(f"Plan.times must hold at least 2 increasing knot times, got {self.times!r}")
        n = len(self.planned)
        for name in ("positions", "velocities"):
            arr = getattr(self, name)
            if arr.shape != (k, n, 3):
                raise ValueError(f"Plan.{name} must have shape (K, N, 3) = ({k}, {n}, 3), got {arr.shape}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"Plan.interpolation must be one of {', '.join(INTERPOLATIONS)}, "
                             f"got {self.interpolation!r}")

    @property
    def count(self) -> int:
        return len(self.planned)

    @property
    def t_start(self) -> float:
        return float(self.times[0])

    @property
    def t_end(self) -> float:
        return float(self.times[-1])

    @property
    def ok(self) -> bool:
        """A usable plan: no error and finite rows for every planned UAV."""
        if self.error is not None:
            return False
        rows = self.positions[:, self.planned]
        return bool(np.all(np.isfinite(rows)) and np.all(np.isfinite(self.velocities[:, self.planned])))

    def covers(self, t: float) -> bool:
        return self.t_start - 1e-9 <= t <= self.t_end + 1e-9

    def _locate(self, t: float):
        k = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 2))
        h = self.times[k + 1] - self.times[k]
        tau = float(np.clip((t - self.times[k]) / h, 0.0, 1.0))
        return k, h, tau

    def position_at(self, t: float) -> np.ndarray:
        """Positions (N, 3) at time ``t`` (clamped to the plan's time span)."""
        k, h, tau = self._locate(t)
        p0, p1 = self.positions[k], self.positions[k + 1]
        if self.interpolation == "linear":
            return (1.0 - tau) * p0 + tau * p1
        v0, v1 = self.velocities[k], self.velocities[k + 1]
        h00, h10, h01, h11 = _hermite_basis(tau)
        return h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1

    def velocity_at(self, t: float) -> np.ndarray:
        """Velocities (N, 3) at time ``t``: the Hermite tangent, or the knot velocities blended linearly."""
        k, h, tau = self._locate(t)
        v0, v1 = self.velocities[k], self.velocities[k + 1]
        if self.interpolation == "linear":
            return (1.0 - tau) * v0 + tau * v1
        p0, p1 = self.positions[k], self.positions[k + 1]
        d00, d10, d01, d11 = _hermite_basis_derivative(tau)
        return (d00 * p0 + d01 * p1) / h + d10 * v0 + d11 * v1

    def dense_positions(self, substeps: int) -> tuple[np.ndarray, np.ndarray]:
        """Times (M,) and positions (M, N, 3) of the interpolated plan, ``substeps`` pieces per interval.

        For a linear plan the extra points lie on its segments (the pair check is exact either
        way; the sampled obstacle check needs them).
        """
        if substeps <= 1:
            return self.times.copy(), self.positions.copy()
        tau = np.arange(substeps) / substeps
        hk = np.diff(self.times)
        p0, p1 = self.positions[:-1], self.positions[1:]
        if self.interpolation == "linear":
            pts = (1.0 - tau)[None, :, None, None] * p0[:, None] + tau[None, :, None, None] * p1[:, None]
        else:
            h00, h10, h01, h11 = _hermite_basis(tau)
            v0 = self.velocities[:-1] * hk[:, None, None]
            v1 = self.velocities[1:] * hk[:, None, None]
            pts = (h00[None, :, None, None] * p0[:, None] + h10[None, :, None, None] * v0[:, None]
                   + h01[None, :, None, None] * p1[:, None] + h11[None, :, None, None] * v1[:, None])
        k, n = len(self.times), self.count
        pts = np.concatenate((pts.reshape((k - 1) * substeps, n, 3), self.positions[-1:]), axis=0)
        ts = np.concatenate(((self.times[:-1, None] + hk[:, None] * tau[None, :]).ravel(), self.times[-1:]))
        return ts, pts


def _hermite_basis(tau):
    tau = np.asarray(tau, float)
    t2, t3 = tau * tau, tau * tau * tau
    return 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + tau, -2 * t3 + 3 * t2, t3 - t2


def _hermite_basis_derivative(tau):
    tau = np.asarray(tau, float)
    t2 = tau * tau
    return 6 * t2 - 6 * tau, 3 * t2 - 4 * tau + 1, -6 * t2 + 6 * tau, 3 * t2 - 2 * tau


def failed_plan(t: float, count: int, status: str, error: str, planned=None) -> Plan:
    """A plan that carries only its failure (NaN trajectory, ``error`` set)."""
    nan = np.full((2, count, 3), np.nan)
    planned = np.zeros(count, bool) if planned is None else np.asarray(planned, bool)
    return Plan(times=np.array([t, t + 1.0]), positions=nan, velocities=nan.copy(), planned=planned,
                status=status, error=error)


# ------------------------------------------------------------------------------------------
# the record of the independent separation check (comparisons.planning.verify_plan_separation)
@dataclass
class SeparationCheck:
    """Result of :func:`verify_plan_separation`.

    ``min_separation_m`` follows the metric of docs/design.md ("Metrics"): the smallest horizontal
    distance between two planned UAVs while their vertical distance is below h_pr (inf when
    never); ``min_scaled_m`` is
    the smallest spheroidal distance ``sqrt(dx^2 + dy^2 + (dh r_pr / h_pr)^2)``. ``pairs`` (P, 2)
    lists every planned pair (UAV indices) with its ``pair_min_separation_m`` (P,);
    ``violating_pairs`` (V, 2) are those in LoS somewhere on the plan (horizontal < r_pr while
    vertical < h_pr), and ``violation_times`` (V,) the start of the first piece where each does.
    """

    min_separation_m: float
    min_scaled_m: float
    pairs: np.ndarray
    pair_min_separation_m: np.ndarray
    violating_pairs: np.ndarray
    violation_times: np.ndarray

    @property
    def ok(self) -> bool:
        return len(self.violating_pairs) == 0
