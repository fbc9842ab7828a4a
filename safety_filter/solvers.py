"""The filter's QP solvers, chosen by name: ``[methods.cbf] solver`` (the pattern of qpsolvers).

:class:`safety_filter.filter.CBFSafetyFilter` builds every UAV's QP the same way whatever solves
it (the rows, the look-ahead phasing, the capping, the slack judge, the fallback and the report
do not depend on the solver) and hands them to a *bank*, an object that solves the QPs of a set
of UAVs in one call (:class:`QPBank`). The registry maps a name to a factory
``factory(layout, count, config) -> bank``:

``active-set`` (the default)
    :class:`safety_filter.active_set.ActiveSetBank`: every UAV's QP solved exactly in one
    compiled dual active-set pass (Goldfarb and Idnani 1983); a QP it does not solve is re-solved
    by that UAV's OSQP solver.
``osqp``
    :class:`safety_filter.qp.OSQPBank`: one persistent OSQP solver per UAV, warm-started and
    equilibrated, the reference. A QP OSQP leaves unfinished is answered by the exact solver
    (``CBFSafetyFilter._rescue_unfinished``).
any installed :mod:`qpsolvers` backend (``daqp``, ``proxqp``, ``quadprog``, ...; ``qpsolvers:osqp``)
    :class:`safety_filter.qp.QpsolversBank`: the same QPs through ``qpsolvers.solve_qp``, dense,
    fresh each step (slow; for cross-checks).

:func:`register_solver` adds a name, for a solver of your own.

Examples
--------
>>> from safety_filter import CBFSafetyFilter, FilterConfig
>>> CBFSafetyFilter(FilterConfig(solver="osqp")).config.solver
'osqp'
>>> available_solvers()[:2]
['active-set', 'osqp']
"""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from .active_set import ActiveSetBank
from .config import BUILT_IN_SOLVERS
from .qp import OSQPBank, QPLayout, QpsolversBank

class QPBank(Protocol):
    """What the filter needs of a solver: solve a batch of its QPs, and judge and name the results.

    ``wants_csc`` says whether :meth:`solve` takes the CSC values of ``A`` on
    :meth:`QPLayout.pattern`, equilibrated (:meth:`OSQPBank.solver_data`), or the barrier rows
    (len(idx), n_barrier, 3) in the weighted coordinates. ``ok_codes`` are the status codes of a
    usable solution; a bank may also have ``exact_codes`` (the codes of an exact optimum, whose
    slack the filter's judge takes as real infeasibility) and ``last_resolved`` (the UAVs whose QP
    it re-solved on another path at the last call).
    """

    wants_csc: bool
    ok_codes: np.ndarray

    def solve(self, idx: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, data: np.ndarray):
        """Solve the QPs of UAVs ``idx``; returns ``x`` (len(idx), 5), status codes (len(idx),), times [s]."""

    def ok(self, status: np.ndarray) -> np.ndarray:
        """Which status codes are usable solutions."""

    def status_text(self, code: int) -> str:
        """One status code in words, for the report."""


BankFactory = Callable[[QPLayout, int, object], QPBank]
"""``factory(layout, count, config)``: the bank of ``count`` UAVs for a :class:`FilterConfig` ``config``."""


def _active_set(layout: QPLayout, count: int, cfg) -> QPBank:
    return ActiveSetBank(layout, count, cfg.slack_quadratic, cfg.eps_abs, cfg.eps_rel,
                         reference_max_iter=cfg.max_iter, slack_linear=cfg.slack_linear,
                         envelope_priority=cfg.envelope_priority)


def _osqp(layout: QPLayout, count: int, cfg) -> QPBank:
    return OSQPBank(layout, count, cfg.slack_quadratic, cfg.eps_abs, cfg.eps_rel, cfg.max_iter, cfg.slack_linear,
                    cfg.envelope_priority)


_REGISTRY: dict[str, BankFactory] = dict(zip(BUILT_IN_SOLVERS, (_active_set, _osqp)))


def register_solver(name: str, factory: BankFactory) -> None:
    """Register ``factory`` under ``name``, so that ``solver = name`` selects it.

    Parameters
    ----------
    name : str
        The solver's name; may not be one of the built-in ``active-set``, ``osqp``.
    factory : callable
        ``factory(layout, count, config) -> bank`` (:class:`QPBank`), called at each reset.
    """
    if name in BUILT_IN_SOLVERS:
        raise ValueError(f"solver {name!r} is built in and cannot be replaced")
    if not callable(factory):
        raise TypeError(f"solver {name!r}: the factory must be callable, got {factory!r}")
    _REGISTRY[name] = factory


def _qpsolvers_names() -> list[str]:
    import qpsolvers

    names = [s for s in qpsolvers.available_solvers if s != "osqp"]
    return names + (["qpsolvers:osqp"] if "osqp" in qpsolvers.available_solvers else [])


def available_solvers() -> list[str]:
    """The solver names the filter accepts here: the registered ones, then every installed qpsolvers backend.

    Returns
    -------
    list of str
        ``["active-set", "osqp", <registered>, <qpsolvers backends>, "qpsolvers:osqp"]``.
    """
    return list(_REGISTRY) + [s for s in _qpsolvers_names() if s not in _REGISTRY]


def check_solver(name: str) -> str:
    """Validate a solver name; a ``ValueError`` lists the available ones."""
    if name in _REGISTRY:
        return name
    avail = available_solvers()
    if name not in avail:
        import qpsolvers

        known = {n[: -len("_solve_qp")] for n in dir(qpsolvers.solvers) if n.endswith("_solve_qp")}
        hint = f" ({name!r} is a qpsolvers backend that is not installed here)" if name in known else ""
        raise ValueError(f"unknown or unavailable QP solver {name!r}{hint}; available: {', '.join(avail)}")
    return name


def make_bank(name: str, layout: QPLayout, count: int, cfg) -> QPBank:
    """The bank of solver ``name`` for ``count`` UAVs on ``layout`` with the options ``cfg``."""
    factory = _REGISTRY.get(name)
    if factory is not None:
        return factory(layout, count, cfg)
    check_solver(name)
    return QpsolversBank(layout, name, cfg.slack_quadratic, cfg.eps_abs)


__all__ = ["BankFactory", "QPBank", "available_solvers", "check_solver", "make_bank",
           "register_solver"]
