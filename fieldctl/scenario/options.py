"""The one check of a user's numbers, and the one reader of a method's option table.

:func:`check_number` is the number check of every scenario key (:mod:`fieldctl.scenario.validation`)
and of every method option. A method's options are a frozen dataclass whose class attribute
``OPTION_RULES`` gives one :class:`Rule` per field (:func:`number`, :func:`whole`, :func:`flag`,
:func:`one_of`, :func:`text`, :func:`given`); :func:`options_from_table` reads a scenario's
``[methods.<name>]`` table into it and :func:`check_options` checks an instance built in code, so
a table and a constructor call are refused alike, with a :class:`ScenarioError` naming the key
(``methods.mvp.lookahead``) and what is allowed; the command line turns it into one line and exit
code 2. The rules are also what ``fieldctl schema`` documents.

Examples
--------
>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class Options:
...     gain: float = 1.0
...     OPTION_RULES = {"gain": number(0.0, 10.0, lo_open=True)}
>>> options_from_table(Options, {"gain": 2}, "methods.demo")
Options(gain=2.0)
>>> options_from_table(Options, {"gain": 0}, "methods.demo")
Traceback (most recent call last):
...
fieldctl.scenario.parts.ScenarioError: methods.demo.gain: must be > 0.0 and <= 10.0, got 0
"""

from __future__ import annotations

import inspect
import math
import re
from dataclasses import dataclass, fields

from .parts import ScenarioError


class _Required:
    def __repr__(self) -> str:
        return "required"


REQUIRED = _Required()
"""The default of a key that must be given (:mod:`fieldctl.scenario.schema`)."""


def _fail(where: str, message: str):
    raise ScenarioError(f"{where}: {message}")


def range_text(lo=None, hi=None, lo_open: bool = False, choices: tuple = ()) -> str:
    """The allowed values in words, as the references print them: ``> 0``, ``[0, 1]``, ``(0, 80]``."""
    if choices:
        return "one of " + ", ".join(f"`{c}`" for c in choices)
    def num(x) -> str:
        return f"{x:g}" if isinstance(x, float) else str(x)

    if lo is None and hi is None:
        return ""
    if hi is None:
        return f"{'>' if lo_open else '>='} {num(lo)}"
    if lo is None:
        return f"<= {num(hi)}"
    return f"{'(' if lo_open else '['}{num(lo)}, {num(hi)}]"


def check_number(value, where: str, lo=None, hi=None, lo_open: bool = False, integer: bool = False):
    """A finite number in its bounds (a whole one with ``integer``), else :class:`ScenarioError`.

    Parameters
    ----------
    value
        What the user gave.
    where : str
        The key, as the message names it (``simulation.dt``, ``methods.mvp.lookahead``).
    lo, hi : float or None
        The bounds (None: unbounded on that side).
    lo_open : bool
        Refuse ``lo`` itself.
    integer : bool
        Require a whole number (returned as ``int``).

    Returns
    -------
    float or int

    Examples
    --------
    >>> check_number(10, "methods.mvp.lookahead", 0.0, 600.0, lo_open=True)
    10.0
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(where, f"must be a number, got {type(value).__name__} {value!r}")
    if integer and not float(value).is_integer():
        _fail(where, f"must be a whole number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        _fail(where, f"must be a finite number, got {value!r}")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        rng = f"> {lo}" if lo_open else f">= {lo}"
        _fail(where, f"must be {rng}" + (f" and <= {hi}" if hi is not None else "") + f", got {value!r}")
    if hi is not None and x > hi:
        low = "" if lo is None else f" and {'>' if lo_open else '>='} {lo}"
        _fail(where, f"must be <= {hi}{low}, got {value!r}")
    return int(x) if integer else x


@dataclass(frozen=True)
class Rule:
    """What one option may be.

    Parameters
    ----------
    kind : str
        ``number``, ``whole number``, ``true or false``, ``string`` (one of ``choices``, or any
        non-empty string without them) or ``value`` (checked by the options' own ``__post_init__``).
    lo, hi, lo_open
        The bounds of a number (:func:`check_number`).
    choices : tuple
        The allowed values of a ``string``.
    optional : bool
        ``None`` (the key left out) is allowed.
    unit : str
        The unit the reference prints.
    """

    kind: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple = ()
    optional: bool = False
    unit: str = ""

    def check(self, value, where: str):
        """``value`` as the options hold it (a whole number as ``int``, a number as ``float``)."""
        if value is None and self.optional:
            return None
        if self.kind in ("number", "whole number"):
            return check_number(value, where, self.lo, self.hi, self.lo_open, self.kind == "whole number")
        if self.kind == "true or false":
            if not isinstance(value, bool):
                _fail(where, f"must be true or false, got {value!r}")
            return value
        if self.kind == "string":
            if self.choices:
                if isinstance(value, bool) or value not in self.choices:
                    _fail(where, f"must be one of {', '.join(map(str, self.choices))}, got {value!r}")
            elif value == "":
                _fail(where, "required: a non-empty string")
            elif not isinstance(value, str):
                _fail(where, f"must be a non-empty string, got {value!r}")
            return value
        return tuple(value) if isinstance(value, list) else value

    def range_text(self) -> str:
        text = range_text(self.lo, self.hi, self.lo_open, self.choices)
        return text + (" or unset" if self.optional and text else "")


def number(lo=None, hi=None, *, lo_open: bool = False, optional: bool = False, unit: str = "") -> Rule:
    """A finite number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    return Rule("number", lo, hi, lo_open, optional=optional, unit=unit)


def whole(lo=None, hi=None, *, optional: bool = False) -> Rule:
    """A whole number in ``[lo, hi]``."""
    return Rule("whole number", lo, hi, optional=optional)


def flag() -> Rule:
    """``true`` or ``false``."""
    return Rule("true or false")


def one_of(*choices) -> Rule:
    """One of ``choices`` (strings, or numbers such as TCAS's sensitivity levels)."""
    if choices and all(isinstance(c, int) for c in choices):
        return Rule("whole number", min(choices), max(choices), choices=choices)
    return Rule("string", choices=tuple(choices))


def text(*, optional: bool = False) -> Rule:
    """Any non-empty string (a solver's or a callable's name)."""
    return Rule("string", optional=optional)


def given(unit: str = "", *, optional: bool = True) -> Rule:
    """A value the options check themselves (a list of numbers, a table); a TOML array becomes a tuple."""
    return Rule("value", optional=optional, unit=unit)


def _choice_check(rule: Rule, value, where: str):
    """A whole-number choice (TCAS's sensitivity level): a whole number, then one of the list."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not float(value).is_integer() \
            or int(value) not in rule.choices:
        _fail(where, f"must be one of {', '.join(map(str, rule.choices))}, got {value!r}")
    return int(value)


def _checked(rule: Rule, value, where: str):
    if rule.kind == "whole number" and rule.choices and not (value is None and rule.optional):
        return _choice_check(rule, value, where)
    return rule.check(value, where)


def check_options(options, where: str | None = None) -> None:
    """Check every field of an options dataclass against its ``OPTION_RULES`` (for ``__post_init__``).

    Raises :class:`ScenarioError` naming ``<where>.<field>`` (``where``: the class name by default).
    """
    where = where or type(options).__name__
    rules = type(options).OPTION_RULES
    for f in fields(options):
        _checked(rules[f.name], getattr(options, f.name), f"{where}.{f.name}")


def options_from_table(cls, table, where: str):
    """Build the options dataclass ``cls`` from a scenario's option table.

    Parameters
    ----------
    cls : type
        A frozen dataclass with ``OPTION_RULES`` (one :class:`Rule` per field).
    table : dict or None
        The ``[methods.<name>]`` table (None: all defaults).
    where : str
        Its name in messages (``methods.mvp``).

    Returns
    -------
    cls
        The options, each value converted as its rule says (whole numbers ``int``, numbers
        ``float``, arrays tuples).

    Raises
    ------
    ScenarioError
        For a table that is not a table, the first unknown key (sorted, with the allowed ones), a
        value its rule refuses, or a combination the class's ``__post_init__`` refuses.
    """
    table = {} if table is None else table
    if not isinstance(table, dict):
        _fail(where, f"must be a table of options, got {type(table).__name__} {table!r}")
    rules = cls.OPTION_RULES
    allowed = [f.name for f in fields(cls)]
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        _fail(f"{where}.{unknown[0]}", f"unknown key; allowed keys: {', '.join(allowed)}")
    values = {k: _checked(rules[k], v, f"{where}.{k}") for k, v in table.items()}
    try:
        return cls(**values)
    except ValueError as exc:  # a combination __post_init__ refuses (ScenarioError is a ValueError)
        msg, own = str(exc), cls.__name__ + "."
        if msg.startswith(own):
            msg = f"{where}.{msg[len(own):]}"
        elif not msg.startswith(where):
            msg = f"{where}: {msg}"
        raise ScenarioError(msg) from None


def default_text(value) -> str:
    """A default as the references print it: ``required``, ``unset``, ```30```, ```"osqp"```."""
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, float):
        return f"`{value:g}`"
    if isinstance(value, tuple):
        return "`[" + ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value) + "]`"
    if isinstance(value, str):
        return f'`"{value}"`'
    return "required" if value is REQUIRED else f"`{value}`"


def attribute_docs(cls) -> dict[str, str]:
    """The first sentence of each entry of the numpydoc ``Attributes`` section of ``cls``'s
    docstring (``a, b : float`` documents both), by name."""
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "Attributes") + 2
    except StopIteration:
        return {}
    out: dict[str, str] = {}
    names: list[str] = []
    for line in lines[start:]:
        if line and not line.startswith(" "):
            if " : " not in line and line.strip() not in out:
                if not line.strip() or set(lines[lines.index(line) + 1].strip()) <= {"-"}:
                    break
            names = [n.strip() for n in line.split(" : ")[0].split(",")]
            for n in names:
                out[n] = ""
        elif line.strip() and names:
            for n in names:
                out[n] = (out[n] + " " + line.strip()).strip()
    return {n: _first_sentence(text) for n, text in out.items()}


def _first_sentence(text: str) -> str:
    """Up to the first full stop outside parentheses, reST markup made Markdown."""
    depth = 0
    for i, ch in enumerate(text):
        depth += (ch == "(") - (ch == ")")
        if ch == "." and depth == 0 and (i + 1 == len(text) or text[i + 1] == " "):
            text = text[:i + 1]
            break
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", text)
    return text.replace("``", "`").replace("|", "\\|")


def option_reference(cls) -> list[tuple[str, str, str, str, str, str]]:
    """``[(key, type, unit, default, allowed, meaning), ...]`` of an options dataclass, for
    ``fieldctl schema``."""
    docs = attribute_docs(cls)
    rows = []
    for f in fields(cls):
        rule = cls.OPTION_RULES[f.name]
        rows.append((f.name, rule.kind, rule.unit, default_text(f.default), rule.range_text(), docs.get(f.name, "")))
    return rows
