"""safety_filter: the per-UAV CBF-QP safety filter (docs/design.md, "The safety filter").

:class:`CBFSafetyFilter` follows the simulator's filter protocol (``reset(scenario, vehicle)``,
``filter(view, u_ref) -> (u, FilterStepReport)``) on the virtual controls u = (V', chi', gamma')
of :class:`fieldctl.vehicle.FixedWing`. The barriers live in :mod:`safety_filter.barriers`, the
QP layout and solvers in :mod:`safety_filter.qp`, the options in :mod:`safety_filter.config`.
This package depends on :mod:`fieldctl` only.
"""

from .config import FilterConfig
from .filter import CBFSafetyFilter, FilterInputError
from .qp import available_solvers

__all__ = ["CBFSafetyFilter", "FilterConfig", "FilterInputError", "available_solvers"]
