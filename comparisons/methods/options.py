"""Option tables of the baselines (``[methods.<name>]`` of a scenario), checked one way.

:func:`option_table` refuses a key the method's options dataclass does not have, and
:func:`check_option_number` a value that is not a finite number in its range, each with a
:class:`fieldctl.scenario.ScenarioError` that names the field (``methods.mvp.lookahead``) and what
is allowed; the command line turns it into one line and exit code 2. Used by ``mvp``, ``tcas``
and ``orca``; the planners' tables go through :func:`comparisons.planning.options_from_table`.
"""

from __future__ import annotations

import math
from dataclasses import fields

from fieldctl.scenario import ScenarioError


def check_option_number(where: str, value, lo=None, hi=None, lo_open=False) -> float:
    """A finite number within ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), else :class:`ScenarioError`.

    Parameters
    ----------
    where : str
        The field, as the message names it (``methods.mvp.lookahead``).
    value
        What the table gave.
    lo, hi : float or None
        The bounds (None: unbounded on that side).
    lo_open : bool
        Exclude ``lo`` itself.

    Returns
    -------
    float

    Examples
    --------
    >>> check_option_number("methods.mvp.lookahead", 10, 0.0, 600.0, lo_open=True)
    10.0
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where}: must be a finite number, got {value!r}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        bound = f"> {lo}" if lo_open else f">= {lo}"
        raise ScenarioError(f"{where}: must be {bound}" + (f" and <= {hi}" if hi is not None else "")
                            + f", got {value!r}")
    if hi is not None and value > hi:
        raise ScenarioError(f"{where}: must be <= {hi}" + (f" and >= {lo}" if lo is not None else "")
                            + f", got {value!r}")
    return float(value)


def option_table(scenario, method: str, cls) -> dict:
    """The scenario's ``[methods.<method>]`` table as a dict, every key a field of ``cls``.

    Raises :class:`ScenarioError` for the first unknown key (sorted), listing the allowed ones.
    """
    table = dict(scenario.methods.get(method, {}) or {})
    allowed = [f.name for f in fields(cls)]
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ScenarioError(f"methods.{method}.{unknown[0]}: unknown key; allowed keys here: {', '.join(allowed)}")
    return table
