"""Value checks shared by the config objects, the ``--params`` files and the CLI.

Each takes a value as it arrives (a Python number, a YAML scalar, a flag's text) and returns it
as the type the config holds, or raises :class:`~epihome.errors.InvalidParameterError` naming
the parameter, the value and what it must be. A YAML 1.1 reader (PyYAML) reads ``1e9`` (no dot)
as a string: a string that spells a number is taken as that number. A boolean is never a
number (``k_rho: true`` is refused, not read as 1.0) and a number or a string is never a
boolean (``stamped: "yes"`` is refused).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from epihome.errors import InvalidParameterError

_NUMBER = (int, float, np.integer, np.floating)


def as_number(
    value: Any,
    name: str,
    unit: str = "",
    *,
    positive: bool = False,
    integer: bool = False,
    finite: bool = True,
) -> float:
    """``value`` as a float (an int if ``integer``), or an error naming ``name`` (``unit``:
    what it is measured in, for the message)."""
    what = ("a positive " if positive else "a ") + ("whole number" if integer else "number")
    what += f" ({unit})" if unit else ""
    x: Any = value
    if isinstance(value, str):
        try:
            x = float(value.strip())
        except ValueError:
            raise InvalidParameterError(f"{name} must be {what}, got the text {value!r}") from None
    if isinstance(x, bool | np.bool_) or not isinstance(x, _NUMBER):
        kind = "a boolean" if isinstance(x, bool | np.bool_) else type(value).__name__
        raise InvalidParameterError(f"{name} must be {what}, got {kind} {value!r}")
    x = float(x)
    if math.isnan(x) or (finite and not math.isfinite(x)):
        raise InvalidParameterError(f"{name} must be {what} (finite), got {value!r}")
    if positive and not x > 0:
        raise InvalidParameterError(f"{name} must be {what}, got {value!r}")
    if integer:
        if x != math.floor(x):
            raise InvalidParameterError(f"{name} must be {what}, got {value!r}")
        return int(x)
    return x


def as_flag(value: Any, name: str) -> bool:
    """``value`` as a bool: only ``True``/``False`` (YAML ``true``/``false``) are flags."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    raise InvalidParameterError(
        f"{name} must be true or false, got {type(value).__name__} {value!r}"
    )


def as_choice(value: Any, name: str, choices: Iterable[str]) -> str:
    """``value`` as one of ``choices`` (strings), or an error listing them."""
    options = tuple(choices)
    if isinstance(value, str) and value in options:
        return value
    raise InvalidParameterError(f"{name} must be one of {', '.join(options)}, got {value!r}")


def like_default(value: Any, default: Any, name: str) -> Any:
    """A parameters-file value made the type of the field's ``default``: a bool field takes
    only a bool, a number field a number (or a string that spells one); a field whose
    default is a string or None takes a string as it is and a string that spells a number as
    that number. The field's own check then tests the range."""
    if isinstance(default, bool):
        return as_flag(value, name)
    if isinstance(default, int | float):
        return as_number(value, name, integer=isinstance(default, int), finite=False)
    if isinstance(value, str):
        try:
            return float(value.strip())
        except ValueError:
            return value
    return value


__all__ = ["as_choice", "as_flag", "as_number", "like_default"]
