"""The package's errors and its input checks: the ground floor every room may import.

Every error that hyperno raises on purpose derives from :class:`HypernoError`; an input out of
its allowed range raises :class:`ParameterError` (also a ``ValueError``), which names the field,
the value and the allowed range. The rooms subclass it (``PlantParameterError``, ``BoundsError``,
...) so that a caller can catch one room's errors or all of them.

The ``check_*`` helpers return the value converted (``float``, ``int``, ``str``) and raise the
error class given as ``error`` (a :class:`ParameterError` subclass), so that a room keeps its own
exception type and every message has one shape::

    <name> = <value> is out of range; allowed: <range>.
    <name> must be <kind>; got <value> of type <type>.

This module imports nothing of hyperno and nothing heavier than ``math``, ``numbers`` and
``importlib`` (:func:`require_extra` imports only the modules it is asked for).
"""

from __future__ import annotations

import importlib
import math
import numbers
from collections.abc import Callable, Iterable, Sequence
from typing import TypeVar

__all__ = [
    "HypernoError",
    "MissingExtraError",
    "ParameterError",
    "ParameterTypeError",
    "check_choice",
    "check_finite",
    "check_int",
    "check_interval",
    "check_positive",
    "check_real",
    "check_sequence",
    "require_extra",
]


class HypernoError(Exception):
    """Base class of every error hyperno raises on purpose."""


class ParameterError(HypernoError, ValueError):
    """An input is out of its allowed range.

    Parameters
    ----------
    message : str, optional
        The full message; built from ``name``, ``value`` and ``allowed`` when omitted.
    name : str, optional
        The parameter (or field) that is wrong, as the caller spells it.
    value : object, optional
        The value given.
    allowed : str, optional
        The allowed range or choices, in words ("finite and > 0", "one of 'a', 'b'").
    """

    def __init__(self, message: str | None = None, *, name: str | None = None,
                 value: object = None, allowed: str | None = None) -> None:
        if message is None:
            message = f"{name} = {_show(value)} is out of range; allowed: {allowed}."
        super().__init__(message)
        self.name = name
        self.value = value
        self.allowed = allowed


class ParameterTypeError(ParameterError, TypeError):
    """An input of the wrong type (also a ``TypeError``); the message names the field."""


class MissingExtraError(HypernoError, ImportError):
    """An optional extra of the package is not installed (also an ``ImportError``); the
    message names the extra and the command that installs it."""


E = TypeVar("E", bound=ParameterError)
T = TypeVar("T")


def _show(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _kind_error(error: type[ParameterError], name: str, kind: str, value: object
                ) -> ParameterError:
    return error(f"{name} must be {kind}; got {_show(value)} of type {type(value).__name__}.",
                 name=name, value=value, allowed=kind)


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _describe(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    parts = ["finite"]
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {high:g}")
    return " and ".join(parts) if len(parts) < 3 else f"finite, {parts[1]} and {parts[2]}"


def check_real(name: str, value: object, *, low: float | None = None, high: float | None = None,
               low_open: bool = False, high_open: bool = False,
               error: type[ParameterError] = ParameterError) -> float:
    """Return ``value`` as a finite float inside the given bounds, or raise ``error``.

    Parameters
    ----------
    name : str
        How the message names the parameter.
    value : object
        A real number (``bool`` is refused); NaN and infinities are refused.
    low, high : float, optional
        Bounds; inclusive unless ``low_open`` / ``high_open``.
    error : type
        The :class:`ParameterError` subclass to raise.
    """
    if not _is_real(value):
        bounds = _describe(low, high, low_open, high_open)
        kind = "a real number" if bounds == "finite" else f"a real number ({bounds})"
        raise _kind_error(error, name, kind, value)
    v = float(value)  # type: ignore[arg-type]
    ok = math.isfinite(v)
    if ok and low is not None:
        ok = v > low if low_open else v >= low
    if ok and high is not None:
        ok = v < high if high_open else v <= high
    if not ok:
        raise error(name=name, value=value, allowed=_describe(low, high, low_open, high_open))
    return v


def check_finite(name: str, value: object, *, error: type[ParameterError] = ParameterError
                 ) -> float:
    """:func:`check_real` without bounds: a finite real number."""
    return check_real(name, value, error=error)


def check_positive(name: str, value: object, *, allow_zero: bool = False,
                   error: type[ParameterError] = ParameterError) -> float:
    """A finite real number > 0 (>= 0 with ``allow_zero``), as a float."""
    return check_real(name, value, low=0.0, low_open=not allow_zero, error=error)


def check_int(name: str, value: object, *, low: int | None = None, high: int | None = None,
              error: type[ParameterError] = ParameterError) -> int:
    """An integer (``bool`` and floats refused, numpy integers accepted) in ``[low, high]``."""
    if high is None:
        allowed = "an integer" if low is None else f"an integer >= {low}"
    elif low is None:
        allowed = f"an integer <= {high}"
    else:
        allowed = f"an integer {low} <= {name} <= {high}"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise _kind_error(error, name, allowed, value)
    v = int(value)
    if (low is not None and v < low) or (high is not None and v > high):
        raise error(name=name, value=value, allowed=allowed)
    return v


def check_choice(name: str, value: object, choices: Iterable[str], *,
                 error: type[ParameterError] = ParameterError) -> str:
    """One of ``choices`` (exact match); the message lists them all."""
    options = tuple(choices)
    if not isinstance(value, str) or value not in options:
        listed = ", ".join(repr(c) for c in options)
        raise error(name=name, value=value, allowed=f"one of {listed}")
    return value


def check_interval(name: str, pair: object, *, error: type[ParameterError] = ParameterError
                   ) -> tuple[float, float]:
    """A pair ``(low, high)`` of finite numbers with ``low < high``."""
    try:
        lo, hi = pair  # type: ignore[misc]
    except (TypeError, ValueError):
        raise _kind_error(error, name, "a pair (low, high)", pair) from None
    lo = check_finite(f"{name}[0]", lo, error=error)
    hi = check_finite(f"{name}[1]", hi, error=error)
    if not lo < hi:
        raise error(name=name, value=pair, allowed="an interval with low < high")
    return lo, hi


def check_sequence(name: str, values: object, n: int, check: Callable[[str, object], T], *,
                   error: type[ParameterError] = ParameterError) -> tuple[T, ...]:
    """A sequence of exactly ``n`` items, each passed through ``check(f"{name}[i]", item)``."""
    if isinstance(values, str | bytes) or not isinstance(values, Sequence | Iterable):
        raise _kind_error(error, name, f"a sequence of {n} values", values)
    items = tuple(values)  # type: ignore[arg-type]
    if len(items) != n:
        raise error(f"{name} must have {n} values; got {len(items)}.", name=name, value=values,
                    allowed=f"{n} values")
    return tuple(check(f"{name}[{i}]", v) for i, v in enumerate(items))


def require_extra(extra: str, *modules: str, what: str) -> None:
    """Import ``modules`` or raise :class:`MissingExtraError` naming the optional ``extra``.

    Parameters
    ----------
    extra : str
        The extra of ``pyproject.toml`` that installs them (``"lmi"``, ``"rl"``, ...).
    *modules : str
        Top-level modules to import (``"cvxpy"``, ``"gymnasium"``, ...).
    what : str
        What needs them, as the message's subject (``"hyperno rl"``, ``"common_margin"``).

    Raises
    ------
    MissingExtraError
        One line: ``<what> needs the optional extra '<extra>' (<module> is not installed):
        pip install -e '.[<extra>]' (or pip install 'hyperno[<extra>]').``
    """
    for module in modules:
        try:
            importlib.import_module(module)
        except ImportError:
            raise MissingExtraError(
                f"{what} needs the optional extra '{extra}' ({module} is not installed): "
                f"pip install -e '.[{extra}]' (or pip install 'hyperno[{extra}]').") from None
