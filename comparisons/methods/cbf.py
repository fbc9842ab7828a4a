"""``cbf``: a go-to-goal command (cruise speed straight at the destination) through the CBF-QP safety filter.

No field: this isolates what the filter alone does. Filter options come from the scenario's
``[methods.cbf]`` table (keys: the fields of :class:`safety_filter.FilterConfig`).
"""

from __future__ import annotations

from safety_filter import CBFSafetyFilter, FilterConfig

from . import register
from .field_cbf import filter_config
from .none import StraightToGoal


@register("cbf", "go-to-goal command through the CBF-QP safety filter (no field)", options=FilterConfig)
def build(scenario, seed: int = 0):
    controller = StraightToGoal(scenario.cruise_speeds())
    controller.name = "cbf"
    return controller, CBFSafetyFilter(filter_config(scenario))
