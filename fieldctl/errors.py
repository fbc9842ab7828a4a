"""The project's exceptions, under one base.

* :class:`FieldctlError`: every exception the project raises on purpose.
* :class:`UserError` (also a :class:`ValueError`): what a user can cause and fix, a scenario,
  option, method name, column or command-line value that is not allowed; the message names the
  field and what is allowed. The command line prints it as one line and exits with code 2.
* :class:`RunFailure` (also a :class:`RuntimeError`): a run that cannot go on or finish (a
  non-finite state, a wall-time limit); in a sweep it becomes a row with its ``error``.

Each module keeps its own subclass (``ScenarioError``, ``UnknownMethodError``, ...), so that a
caller can catch exactly what it expects, or all user errors at once.
"""

from __future__ import annotations


class FieldctlError(Exception):
    """Base of every exception the project raises on purpose."""


class UserError(FieldctlError, ValueError):
    """Input a user can fix; the message names what was wrong and what is allowed."""


class RunFailure(FieldctlError, RuntimeError):
    """A run that cannot go on or finish."""


__all__ = ["FieldctlError", "UserError", "RunFailure"]
