"""Read-only name -> factory mappings whose unknown names give a helpful ``KeyError``."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Any

from hyperno._validation import HypernoError


class UnknownNameError(HypernoError, KeyError):
    """A name that is not in a :class:`NamedFactories`; the message lists the valid names."""

    def __str__(self) -> str:  # KeyError's own __str__ would print the message in quotes
        return str(self.args[0]) if self.args else ""


class NamedFactories(Mapping[str, Callable[[], Any]]):
    """A read-only mapping of names to factories (``hyperno.PRESETS``, ``hyperno.SCENARIOS``).

    Looking up an unknown name raises :class:`UnknownNameError` (a ``KeyError``) whose message
    lists the valid names. The command line takes its ``choices`` from these mappings.

    Parameters
    ----------
    kind : str
        What a name denotes (``"preset"``), used in the error message.
    factories : mapping of str -> callable
        The entries, in the order they are listed.
    """

    def __init__(self, kind: str, factories: Mapping[str, Callable[[], Any]]) -> None:
        self._kind = kind
        self._factories = dict(factories)

    def __getitem__(self, name: str) -> Callable[[], Any]:
        try:
            return self._factories[name]
        except (KeyError, TypeError):  # TypeError: an unhashable key
            raise UnknownNameError(
                f"unknown {self._kind} {name!r}; the {self._kind}s are "
                f"{', '.join(repr(k) for k in self._factories)}.") from None

    def __contains__(self, name: object) -> bool:
        try:
            return name in self._factories
        except TypeError:
            return False

    def __iter__(self) -> Iterator[str]:
        return iter(self._factories)

    def __len__(self) -> int:
        return len(self._factories)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._kind!r}, {self._factories!r})"
