"""``none``: fly straight to the destination with no conflict resolution (the reference for DEP)."""

from __future__ import annotations

from fieldctl.guidance import goal_velocity

from . import register


class StraightToGoal:
    """Commands each UAV's cruise speed straight at its destination; loiters once arrived.

    Obstacles and neighbours are ignored on purpose: this is the unresolved reference that
    DEP and the risk ratio are measured against.
    """

    name = "none"

    def __init__(self, speed):
        self.speed = speed  # [m/s]: one for all, or (N,) per UAV (Scenario.cruise_speeds)

    def reset(self, scenario, rng) -> None:
        """Stateless."""

    def command(self, view):
        return goal_velocity(view.state[:, :3], view.destinations, view.arrived, self.speed)


@register("none", "straight to the destination, no resolution (the DEP reference)")
def build(scenario, seed: int = 0):
    return StraightToGoal(scenario.cruise_speeds()), None
