"""``field+cbf``: the paper's potential/vortex field, its command through the CBF-QP safety filter.

Filter options come from the scenario's ``[methods.cbf]`` table, with a
``[methods."field+cbf"]`` table on top of it (keys: the fields of
:class:`safety_filter.FilterConfig`).
"""

from __future__ import annotations

from safety_filter import CBFSafetyFilter, FilterConfig

from . import register
from .field import field_controller


def filter_config(scenario, *tables: str) -> FilterConfig:
    """The filter options of ``scenario``: its ``[methods.cbf]`` table, then each of ``tables`` on top.

    Raises ``ValueError`` naming the offending key (``methods.cbf.<key>``).
    """
    merged, where = {}, "methods.cbf"
    for name in ("cbf",) + tables:
        table = scenario.methods.get(name, {})
        if not isinstance(table, dict):
            raise ValueError(f"methods.{name}: must be a table, got {table!r}")
        merged.update(table)
        if table:
            where = f"methods.{name}" if name == "cbf" else f'methods."{name}"'
    return FilterConfig.from_options(merged, where)


@register("field+cbf", "the potential/vortex field through the CBF-QP safety filter", options=FilterConfig)
def build(scenario, seed: int = 0):
    controller = field_controller(scenario)
    controller.name = "field+cbf"
    return controller, CBFSafetyFilter(filter_config(scenario, "field+cbf"))
