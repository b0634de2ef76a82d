"""One validator for every parameter: the config objects, the ``--params`` files and the CLI.

A config field says what it must be once, as a :class:`Check` in its metadata
(:func:`checked`); the config's ``__post_init__`` runs :func:`check_fields`, a parameters file
runs the same check on each value (:func:`field_check`), and a CLI flag that sets a field takes
its type from it (``epihome.cli.app.FieldFloat``), range and message included. So
``k_rho = 1e308`` is refused the same way, with the same words, from Python, YAML or a flag.

A check takes a value as it arrives and returns it as the type the config holds, or raises
:class:`~epihome.errors.InvalidParameterError` naming the parameter, the value and what it
must be. Text (a flag, a YAML scalar) that spells a number is that number only where the input
is text (``text=True``): a YAML 1.1 reader (PyYAML) reads ``1e9`` (no dot) as a string. A
boolean is never a number (``k_rho: true`` is refused, not read as 1.0), and a number or a
string is never a boolean (``stamped: "yes"`` is refused).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from epihome.errors import InvalidParameterError

_NUMBER = (int, float, np.integer, np.floating)
_KINDS = ("number", "integer", "flag", "choice")


@dataclass(frozen=True)
class Check:
    """What one parameter must be.

    ``kind``: ``"number"``, ``"integer"``, ``"flag"`` or ``"choice"`` (one of ``choices``).
    Numbers: ``unit`` (for the message), ``lo``/``hi`` bounds (``lo_open``/``hi_open``: strict),
    ``hi_name`` (the constant the upper bound is, e.g. ``MAX_GAIN``), ``finite``. ``optional``:
    None is allowed and means ``none_means`` (e.g. "off"). ``example``: a value that works,
    quoted in the message.
    """

    kind: str = "number"
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    hi_name: str = ""
    finite: bool = True
    optional: bool = False
    none_means: str = "off"
    choices: tuple[str, ...] = ()
    example: str = ""

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"Check kind must be one of {', '.join(_KINDS)}, got {self.kind!r}")

    # ------------------------------------------------------------------ the check
    def __call__(self, value: Any, name: str, *, text: bool = False) -> Any:
        """``value`` as the parameter ``name`` holds it, or an error; ``text``: the value came
        as text (a flag, a YAML scalar), so a string that spells a number is that number."""
        if value is None and self.optional:
            return None
        if self.kind == "flag":
            if isinstance(value, bool | np.bool_):
                return bool(value)
            self._fail(name, value)
        if self.kind == "choice":
            if isinstance(value, str) and value in self.choices:
                return value
            self._fail(name, value)
        x: Any = value
        if isinstance(value, str) and text:
            try:
                x = float(value.strip())
            except ValueError:
                self._fail(name, value)
        if isinstance(x, bool | np.bool_) or not isinstance(x, _NUMBER):
            self._fail(name, value)
        number = float(x)
        if not self.admits(number) or (self.kind == "integer" and number != math.floor(number)):
            self._fail(name, value)
        if self.kind == "integer":  # an int stays exact (a float has 53 bits)
            return int(x) if isinstance(x, int | np.integer) else int(number)
        return number

    def admits(self, number: float) -> bool:
        """Whether the number lies in the range (NaN never; inf only if not ``finite``)."""
        if math.isnan(number) or (self.finite and not math.isfinite(number)):
            return False
        if self.lo is not None and not (number > self.lo if self.lo_open else number >= self.lo):
            return False
        return self.hi is None or (number < self.hi if self.hi_open else number <= self.hi)

    # ------------------------------------------------------------------ the words
    def describe(self) -> str:
        """What the value must be, as a phrase: ``a number (1/s) > 0 and <= 1000 (MAX_GAIN)``."""
        if self.kind == "flag":
            what = "true or false"
        elif self.kind == "choice":
            what = "one of " + ", ".join(self.choices)
        else:
            what = "a whole number" if self.kind == "integer" else "a number"
            if self.unit:
                what += f" ({self.unit})"
            bounds = [] if self.lo is None else [f"{'>' if self.lo_open else '>='} {self.lo:g}"]
            if self.hi is not None:
                bound = f"{'<' if self.hi_open else '<='} {self.hi:g}"
                bounds.append(f"{bound} ({self.hi_name})" if self.hi_name else bound)
            if bounds:
                what += " " + " and ".join(bounds)
        if self.optional:
            what += f", or None ({self.none_means})"
        return what

    def _fail(self, name: str, value: Any) -> None:
        if isinstance(value, str):
            got = f"the text {value!r}"
        elif isinstance(value, bool | np.bool_):
            got = f"a boolean {value!r}"
        elif isinstance(value, _NUMBER):
            got = repr(value)
        else:
            got = f"{type(value).__name__} {value!r}"
        example = f"; e.g. {self.example}" if self.example else ""
        raise InvalidParameterError(f"{name} must be {self.describe()}, got {got}{example}")


def number(unit: str = "", **kw: Any) -> Check:
    """A real number; ``positive=True`` is ``lo=0, lo_open=True``."""
    if kw.pop("positive", False):
        kw.update(lo=0.0, lo_open=True)
    return Check("number", unit, **kw)


def integer(unit: str = "", **kw: Any) -> Check:
    """A whole number (an int is returned)."""
    return Check("integer", unit, **kw)


def flag(**kw: Any) -> Check:
    """``True`` or ``False`` only."""
    return Check("flag", **kw)


def choice(options: Iterable[str], **kw: Any) -> Check:
    """One of ``options`` (strings)."""
    return Check("choice", choices=tuple(options), **kw)


def checked(default: Any, check: Check, **kw: Any) -> Any:
    """A dataclass field with its check: ``k_rho: float = checked(0.03, number("1/s", ...))``."""
    return dataclasses.field(default=default, metadata={"check": check}, **kw)


def field_check(cls: type, name: str) -> Check | None:
    """The check of field ``name`` of the dataclass ``cls`` (None if it has none)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get("check")
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def check_fields(obj: Any) -> None:
    """Run every field's check on a (frozen) dataclass instance and store what it returns
    (``1`` -> ``1.0`` for a number): for ``__post_init__``."""
    for f in dataclasses.fields(obj):
        check = f.metadata.get("check")
        if check is not None:
            object.__setattr__(obj, f.name, check(getattr(obj, f.name), f.name))


def float_array(value: Any, must: str) -> np.ndarray:
    """``np.asarray(value, dtype=float)``, or :class:`~epihome.errors.InvalidParameterError`
    ``"{must}, got {value!r}"`` when ``value`` is not numbers (a string, a ragged list)."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{must}, got {value!r}") from None


__all__ = [
    "Check",
    "check_fields",
    "checked",
    "choice",
    "field_check",
    "flag",
    "float_array",
    "integer",
    "number",
]
