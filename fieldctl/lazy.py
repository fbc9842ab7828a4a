"""Lazy exports of a package: each name is imported from its submodule on first use.

:func:`lazy_exports` gives a package's module-level ``__getattr__`` and ``__dir__`` (PEP 562)
for a table ``name -> submodule``, so that importing the package loads none of them.
"""

from __future__ import annotations

import importlib


def lazy_exports(package: str, namespace: dict, exports: dict[str, str]):
    """``(__getattr__, __dir__)`` for ``package``, whose globals are ``namespace``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    namespace : dict
        Its ``globals()``: a name, once imported, is stored there (an ordinary attribute after).
    exports : dict
        Exported name -> the submodule of ``package`` that defines it.

    Returns
    -------
    (callable, callable)

    Examples
    --------
    >>> ns = {}
    >>> getattr_, _ = lazy_exports("fieldctl", ns, {"UserError": "errors"})
    >>> getattr_("UserError").__name__, "UserError" in ns
    ('UserError', True)
    """
    def __getattr__(name: str):
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{module}", package), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
