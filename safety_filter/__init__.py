"""safety_filter: the decentralized CBF-QP safety filter (docs/design.md, "The safety filter").

:class:`CBFSafetyFilter` follows the simulator's filter protocol (``reset(scenario, vehicle)``,
``filter(view, u_ref) -> (u, FilterStepReport)``) on the virtual controls u = (V', chi', gamma')
of :class:`fieldctl.vehicle.FixedWing`. The barriers live in :mod:`safety_filter.barriers`, the
QP layout in :mod:`safety_filter.qp`, the solvers by name in :mod:`safety_filter.solvers`, the
options in :mod:`safety_filter.config`.
This package depends on :mod:`fieldctl` only.
"""

from .config import FilterConfig
from .filter import CBFSafetyFilter, FilterInputError
from .solvers import available_solvers, register_solver

__all__ = ["CBFSafetyFilter", "FilterConfig", "FilterInputError", "available_solvers", "register_solver"]
