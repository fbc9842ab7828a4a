"""``field``: the paper's potential/vortex field, flown through the autopilot."""

from __future__ import annotations

from fieldctl.field import FieldController

from . import register


def field_controller(scenario) -> FieldController:
    """The scenario's field controller (its ``[field]`` table, its protection zone and speed band)."""
    if scenario.vehicle == "particle":
        band = (0.0, scenario.particle.speed_max)
    else:
        band = (scenario.envelope.v_min, scenario.envelope.v_max)
    return FieldController(scenario.field_params, scenario.protection_radius, scenario.protection_height,
                           band, mass=scenario.airframe.mass)


@register("field", "the paper's potential/vortex field, through the autopilot")
def build(scenario, seed: int = 0):
    return field_controller(scenario), None
