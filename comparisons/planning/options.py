"""The centralized planners' shared options (:class:`PlannerOptions`), read from a scenario's table
by :func:`fieldctl.scenario.options.options_from_table` like every method's."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from fieldctl.scenario.options import check_options, number, whole


# ------------------------------------------------------------------------------------------
# options
@dataclass(frozen=True)
class PlannerOptions:
    """Options shared by the centralized planners (``scenario.methods["nlp" | "milp"]``).

    Attributes
    ----------
    horizon : float
        Planning horizon [s].
    step : float
        Knot interval of the plan [s].
    replan_period : float
        The plan is recomputed from the measured state every ``replan_period`` seconds of
        simulated time (receding horizon); must not exceed ``horizon - step``.
    separation_margin : float
        The planner keeps pairs ``r_pr (1 + separation_margin)`` apart horizontally (see each
        planner for the exact keep-out shape); the margin covers the tracking error.
    obstacle_margin : float
        Clearance [m] kept from every obstacle's boundary.
    envelope_fraction : float
        Fraction of the vehicle's rate bounds (turn, thrust, load factor, vertical rate) that the
        plan may use; the rest is the tracker's authority.
    speed_margin : float
        The planned speed band is ``[v_min + speed_margin, v_max - speed_margin]`` [m/s].
    position_gain : float
        Tracker feedback gain k_p on the position error [1/s].
    lead_time : float
        The tracker's feed-forward reads the plan velocity this far ahead [s], to cover the
        autopilot's lag. The defaults (0.8 1/s, 0.6 s) were tuned on a 90-degree turn flown at 75 %
        of the turn bound: the largest tracking error fell from 5.3 m (0.4 1/s, no lead) to 0.4 m.
    pair_buffer : float
        Pairs (and UAV-obstacle pairs) whose straight-line plans stay farther apart than the
        keep-out plus this buffer [m] are left out of the optimisation (constraint generation
        puts them back if the plan brings them close).
    max_rounds : int
        Maximum solves per plan of the constraint-generation loop.
    verify_substeps : int
        Straight pieces per knot interval in :func:`verify_plan_separation`.
    """

    horizon: float = 12.0
    step: float = 0.5
    replan_period: float = 3.0
    separation_margin: float = 1.0
    obstacle_margin: float = 6.0
    envelope_fraction: float = 0.75
    speed_margin: float = 1.0
    position_gain: float = 0.8
    lead_time: float = 0.6
    pair_buffer: float = 10.0
    max_rounds: int = 3
    verify_substeps: int = 8

    OPTION_RULES: ClassVar[dict] = {
        "horizon": number(0.0, 600.0, lo_open=True, unit="s"), "step": number(0.0, 10.0, lo_open=True, unit="s"),
        "replan_period": number(0.0, 600.0, lo_open=True, unit="s"), "separation_margin": number(0.0, 10.0),
        "obstacle_margin": number(0.0, unit="m"), "envelope_fraction": number(0.0, 1.0, lo_open=True),
        "speed_margin": number(0.0, unit="m/s"), "position_gain": number(0.0, 10.0, unit="1/s"),
        "lead_time": number(0.0, 10.0, unit="s"), "pair_buffer": number(0.0, unit="m"),
        "max_rounds": whole(1, 20), "verify_substeps": whole(1, 1000),
    }

    def __post_init__(self):
        check_options(self)
        if self.horizon < 2 * self.step:
            raise ValueError(f"horizon ({self.horizon} s) must cover at least two knot intervals of step "
                             f"({self.step} s)")
        if self.replan_period > self.horizon - self.step + 1e-9:
            raise ValueError(f"replan_period ({self.replan_period} s) must not exceed horizon - step "
                             f"({self.horizon - self.step} s): the plan must still cover the next re-plan")

    @property
    def knots(self) -> int:
        return int(round(self.horizon / self.step)) + 1
