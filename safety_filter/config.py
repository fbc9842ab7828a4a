"""Configuration of the CBF-QP safety filter, validated at the edge.

The options come from a scenario's ``[methods.cbf]`` table (and, for ``field+cbf``, a
``[methods."field+cbf"]`` table on top of it). :meth:`FilterConfig.from_options` checks every
key against its rule (``FilterConfig.OPTION_RULES``, :mod:`fieldctl.scenario.options`) and raises
:class:`fieldctl.scenario.ScenarioError` (a ``ValueError``) naming the key, what was given and the
allowed range.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from fieldctl.scenario import ScenarioError
from fieldctl.scenario.options import (check_number, check_options, given, number, one_of, options_from_table,
                                       text, whole)

SEPARATION_BARRIERS = ("cone", "turn")
"""The values of ``separation_barrier``."""
BUILT_IN_SOLVERS = ("active-set", "osqp")
"""The ``solver`` names of :mod:`safety_filter.solvers` that need no import to check (the first the default)."""



@dataclass(frozen=True)
class FilterConfig:
    """Options of :class:`safety_filter.filter.CBFSafetyFilter`.

    Attributes
    ----------
    solver : str
        The QP solver, by name (:mod:`safety_filter.solvers`): ``"active-set"`` (default), every
        UAV's QP solved exactly in one compiled dual active-set pass; ``"osqp"``, one persistent
        OSQP solver per UAV, warm-started and updated in place (the reference); any installed
        :mod:`qpsolvers` backend (``"daqp"``, ``"proxqp"``, ``"quadprog"``, ...,
        ``"qpsolvers:osqp"``), solved fresh each step through its dense interface; or a name
        registered with :func:`safety_filter.solvers.register_solver`. The QPs are the same.
    max_neighbour_rows : int
        Separation rows per UAV (the QP's sparsity is fixed; unused rows are relaxed). A UAV
        that senses more neighbours keeps the most urgent ones (shortest time to the keep-out);
        the others are counted in the report's ``rows_dropped``, and a neighbour whose row for
        this UAV was dropped leaves this UAV with full responsibility for the pair.
    max_obstacle_rows : int
        Obstacle rows per UAV (the nearest sensed obstacles).
    separation_gain, obstacle_gain, envelope_gain : float
        Class-K gains ``k`` [1/s] of the CBF conditions ``dh/dt >= -k h``. Each must satisfy
        ``k dt <= 1`` so that the sampled condition cannot overshoot (checked at reset).
    horizontal_inflation : float
        kappa > 1: the separation keep-out is the ellipsoid with horizontal semi-axis
        ``kappa (r_pr + m)`` and vertical semi-axis ``(h_pr + m) / sqrt(1 - 1/kappa^2)``, the
        smallest of that family containing the protection cylinder (margin ``m`` tied to dt).
    head_on_offset : float
        Right-hand rule: the keep-out ball is enlarged and shifted left of the line of sight by
        this fraction of its radius (see :func:`safety_filter.barriers.collision_cone`).
    obstacle_margin, obstacle_vertical_margin : float or None
        Clearance kept from obstacle boundaries, horizontally and vertically [m]; ``None``: the
        protection radius and height (the protection zone stays clear of obstacles).
    turn_fraction : float
        Share of the bank-limited turn (and pull-up, push-over) acceleration that the
        manoeuvre-based barriers assume; the rest is authority left for the QP.
    separation_barrier : str
        ``"cone"`` (the default): the collision cone on the keep-out ellipsoid, with the
        right-hand offset and the look-ahead phase-in; ``"turn"``: the common-turn certificate
        (:func:`safety_filter.kernels.turn_row`, horizontal, every sensed neighbour treated as
        co-altitude), whose safe set the pair's right turns at one rate keep (see
        :mod:`safety_filter.filter`, "Separation certified by a common turn"). Experimental.
    separation_hold : str
        Which sensed neighbours the cone rows hold (with ``look_ahead`` and the cone barrier):
        ``"all"`` (the default) every one within the look-ahead's phase-in; ``"conflicts"`` only
        a pair in conflict, whose straight relative path enters the keep-out (the exact cone
        ``h < 0``): a pair whose path misses it is not held and is ranked after every conflict
        under ``max_neighbour_rows``, so formation neighbours flying near the cone's boundary are
        left to the field. A quarter to a third of the interventions on the paper's formation
        flights, at the price of smaller separation margins and more relaxed rows in dense traffic
        (docs/limitations.md). Experimental.
    weight_speed, weight_turn, weight_climb : float
        Weights of the along-track, lateral and normal acceleration changes in the cost
        ``sum w_k (a_k - a_ref,k)^2``.
    slack_linear, slack_quadratic : float
        Exact penalty ``rho1 s + rho2 s^2`` on each slack [per m/s^2]; ``rho1`` above the
        constraints' multipliers makes the slack zero whenever the hard QP is feasible.
    envelope_priority : float
        Factor >= 1 on ``rho1`` for the envelope rows' slack: when not everything can hold, the
        flight envelope (speed band, vertical rates, altitude) gives way last.
    obstacle_priority : float
        Factor >= 1 by which a static solid's row (the certified evasive circle, see
        :mod:`safety_filter.filter`, "Obstacles") is weighted against the keep-out slack it shares
        with the separation and moving-obstacle rows: missing it by ``d`` costs the slack of
        missing those by ``obstacle_priority * d``, so an uncertified row that cannot hold (a fast
        manned intruder already inside its cone) is not traded for entering a building.
    look_ahead : float or None
        Conflict look-ahead T [s]. A neighbour whose time to reach the keep-out at the current
        closing speed (at least 1 m/s) is below T is held to the full collision-cone condition;
        between T and 2T the condition is phased in linearly, beyond 2T it is not imposed (the
        cone ignores time, so without a look-ahead any slow drift towards a neighbour tens of
        metres away is an intervention). ``None``: every sensed neighbour, always.
    cooperative : tuple of bool or None
        Per-UAV flag: a cooperative UAV runs this filter and takes half of each pairwise
        constraint whose rows exist on both sides this step (a mutual link, both rows kept),
        the whole constraint otherwise; a non-cooperative one (a manned aircraft) is left
        unfiltered and its neighbours take the whole constraint. ``None``: all cooperative.
    geofence : (x_min, x_max, y_min, y_max) or None
        Optional horizontal keep-in box [m], each side a turning-distance wall.
    sensing_range : float or None
        Range within which obstacles are sensed [m]; ``None``: the scenario's field sensing
        range (neighbours are always the simulator's sensing graph).
    side_rule_reach : float
        How much further out [m] a static cylinder under the scenario's side rule is sensed, so
        that a UAV meeting it on the wrong side still has room to turn to the prescribed side
        (:mod:`safety_filter.obstacle_rows`, "Side rule").
    intervention_tol : float
        An acceleration change above this [m/s^2] counts as an intervention.
    eps_abs, eps_rel, max_iter : float, float, int
        OSQP's tolerances and iteration cap (the ``osqp`` solver's, and the ``active-set``
        solver's re-solves of the QPs its pass leaves).
    """

    solver: str = BUILT_IN_SOLVERS[0]
    max_neighbour_rows: int = 12
    max_obstacle_rows: int = 4
    separation_gain: float = 1.0
    obstacle_gain: float = 1.0
    envelope_gain: float = 2.0
    horizontal_inflation: float = 1.2
    head_on_offset: float = 0.15
    obstacle_margin: float | None = None
    obstacle_vertical_margin: float | None = None
    turn_fraction: float = 0.9
    separation_barrier: str = "cone"
    separation_hold: str = "all"
    weight_speed: float = 1.0
    weight_turn: float = 1.0
    weight_climb: float = 1.0
    slack_linear: float = 300.0
    slack_quadratic: float = 100.0
    envelope_priority: float = 10.0
    obstacle_priority: float = 10.0
    look_ahead: float | None = 5.0
    cooperative: tuple | None = None
    geofence: tuple | None = None
    sensing_range: float | None = None
    side_rule_reach: float = 30.0
    intervention_tol: float = 1e-2
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    max_iter: int = 4000

    OPTION_RULES: ClassVar[dict] = {
        "solver": text(), "max_neighbour_rows": whole(1, 256), "max_obstacle_rows": whole(0, 64),
        "separation_gain": number(0.0, lo_open=True, unit="1/s"),
        "obstacle_gain": number(0.0, lo_open=True, unit="1/s"), "envelope_gain": number(0.0, lo_open=True, unit="1/s"),
        "horizontal_inflation": number(1.0, 3.0, lo_open=True), "head_on_offset": number(0.0, 1.0),
        "obstacle_margin": number(0.0, optional=True, unit="m"),
        "obstacle_vertical_margin": number(0.0, optional=True, unit="m"),
        "turn_fraction": number(0.0, 1.0, lo_open=True),
        "separation_barrier": one_of(*SEPARATION_BARRIERS), "separation_hold": one_of("all", "conflicts"),
        "weight_speed": number(0.0, lo_open=True),
        "weight_turn": number(0.0, lo_open=True), "weight_climb": number(0.0, lo_open=True),
        "slack_linear": number(0.0, lo_open=True), "slack_quadratic": number(0.0),
        "envelope_priority": number(1.0), "obstacle_priority": number(1.0),
        "look_ahead": number(0.0, lo_open=True, optional=True, unit="s"), "cooperative": given(),
        "geofence": given("m"), "sensing_range": number(0.0, lo_open=True, optional=True, unit="m"),
        "side_rule_reach": number(0.0, 1000.0, unit="m"),
        "intervention_tol": number(0.0, lo_open=True), "eps_abs": number(0.0, lo_open=True),
        "eps_rel": number(0.0, lo_open=True), "max_iter": whole(10, 1_000_000)}

    def __post_init__(self):
        check_options(self, "FilterConfig")
        _check_combinations(self, "FilterConfig")

    @classmethod
    def from_options(cls, table: dict | None, where: str = "methods.cbf") -> "FilterConfig":
        """Build from a scenario's option table; a bad key or value raises :class:`ScenarioError`
        (a ``ValueError``) naming it as ``<where>.<key>``."""
        return options_from_table(cls, table, where)


def _check_combinations(cfg: FilterConfig, where: str) -> None:
    """What the per-key rules cannot say: the solver's name, the shapes of the lists."""
    if cfg.solver not in BUILT_IN_SOLVERS:   # the others need qpsolvers imported to check
        from .solvers import check_solver

        try:
            check_solver(cfg.solver)
        except ValueError as exc:
            raise ScenarioError(f"{where}.solver: {exc}") from None
    if cfg.cooperative is not None:
        if not isinstance(cfg.cooperative, tuple) or not all(isinstance(b, bool) for b in cfg.cooperative):
            raise ScenarioError(f"{where}.cooperative: must be a list of true/false, one per UAV, "
                                f"got {cfg.cooperative!r}")
    if cfg.geofence is not None:
        g = cfg.geofence
        if not isinstance(g, tuple) or len(g) != 4:
            raise ScenarioError(f"{where}.geofence: must be [x_min, x_max, y_min, y_max], got {g!r}")
        vals = [check_number(x, f"{where}.geofence") for x in g]
        if not (vals[0] < vals[1] and vals[2] < vals[3]):
            raise ScenarioError(f"{where}.geofence: needs x_min < x_max and y_min < y_max, got {g!r}")


__all__ = ["FilterConfig"]
