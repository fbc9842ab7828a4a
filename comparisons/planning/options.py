"""The centralized planners' shared options (:class:`PlannerOptions`) and their validation."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import ClassVar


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

    # name -> (low, high, low_open, integer); None: unbounded on that side
    BOUNDS: ClassVar[dict] = {
        "horizon": (0.0, 600.0, True, False), "step": (0.0, 10.0, True, False),
        "replan_period": (0.0, 600.0, True, False), "separation_margin": (0.0, 10.0, False, False),
        "obstacle_margin": (0.0, None, False, False), "envelope_fraction": (0.0, 1.0, True, False),
        "speed_margin": (0.0, None, False, False), "position_gain": (0.0, 10.0, False, False),
        "lead_time": (0.0, 10.0, False, False), "pair_buffer": (0.0, None, False, False),
        "max_rounds": (1, 20, False, True), "verify_substeps": (1, 1000, False, True),
    }
    CHOICES: ClassVar[dict] = {}

    def __post_init__(self):
        if self.horizon < 2 * self.step:
            raise ValueError(f"horizon ({self.horizon} s) must cover at least two knot intervals of step "
                             f"({self.step} s)")
        if self.replan_period > self.horizon - self.step + 1e-9:
            raise ValueError(f"replan_period ({self.replan_period} s) must not exceed horizon - step "
                             f"({self.horizon - self.step} s): the plan must still cover the next re-plan")

    @property
    def knots(self) -> int:
        return int(round(self.horizon / self.step)) + 1


def options_from_table(cls, table, method: str):
    """Validate an option table and build ``cls`` (a :class:`PlannerOptions` subclass).

    Raises ValueError naming the offending key, what was given and what is allowed.
    """
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise ValueError(f"methods.{method}: must be a table of options, got {type(table).__name__} {table!r}")
    allowed = [f.name for f in fields(cls)]
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ValueError(f"methods.{method}.{unknown[0]}: unknown option; allowed options: {', '.join(allowed)}")
    values = {}
    for key, value in table.items():
        where = f"methods.{method}.{key}"
        if key in cls.CHOICES:
            if value not in cls.CHOICES[key]:
                raise ValueError(f"{where}: must be one of {', '.join(map(str, cls.CHOICES[key]))}, got {value!r}")
            values[key] = value
            continue
        lo, hi, lo_open, integer = cls.BOUNDS[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{where}: must be a finite number, got {value!r}")
        if integer and not float(value).is_integer():
            raise ValueError(f"{where}: must be a whole number, got {value!r}")
        below = lo is not None and (value < lo or (lo_open and value == lo))
        above = hi is not None and value > hi
        if below or above:
            low = "" if lo is None else (f"> {lo}" if lo_open else f">= {lo}")
            high = "" if hi is None else f"<= {hi}"
            rng = " and ".join(x for x in (low, high) if x)
            raise ValueError(f"{where}: must be {rng}, got {value!r}")
        values[key] = int(value) if integer else float(value)
    try:
        return cls(**values)
    except ValueError as exc:
        raise ValueError(f"methods.{method}: {exc}") from None
