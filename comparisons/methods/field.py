"""``field``: the paper's potential/vortex field, flown through the autopilot."""

from __future__ import annotations

from fieldctl.field import FieldController

from . import register


def field_controller(scenario) -> FieldController:
    """The scenario's field controller (its ``[field]`` table, its protection zone and speed band)."""
    return FieldController.for_scenario(scenario)


@register("field", "the paper's potential/vortex field, through the autopilot")
def build(scenario, seed: int = 0):
    return field_controller(scenario), None
