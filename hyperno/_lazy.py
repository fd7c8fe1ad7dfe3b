"""Lazy attributes of a package (PEP 562): names resolved from their module on first access.

A package's ``__init__`` lists ``{name: module}`` and gets a module ``__getattr__`` and
``__dir__``; ``from package import name`` and ``package.name`` import ``module`` only then, and
the value is cached in the package's namespace, so each name costs one import once.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

_PLUMBING = frozenset({"TYPE_CHECKING", "annotations", "lazy_attributes"})
"""Names an ``__init__`` imports to build itself (``typing.TYPE_CHECKING``, the ``__future__``
feature, this helper), left out of its ``dir()`` like its private ``_names``."""


def lazy_attributes(package: str, names: Mapping[str, str]
                    ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """Module ``__getattr__`` and ``__dir__`` for ``package`` resolving ``names`` lazily.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    names : mapping of str -> str
        Public name -> the module that defines it, absolute (``"hyperno.discretize"``) or
        relative to ``package`` (``"._train"``); ``""`` for a subpackage ``package.name``
        itself.

    Returns
    -------
    (__getattr__, __dir__)
        ``__getattr__`` raises ``AttributeError`` for a name that is not listed. ``__dir__``
        lists the names, the public and dunder names of the namespace (``__version__``), and
        neither private ``_names`` (submodules such as ``_cli`` once imported) nor
        :data:`_PLUMBING`.
    """
    namespace = importlib.import_module(package).__dict__

    def __getattr__(name: str) -> Any:
        module = names.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        if module:
            value = getattr(importlib.import_module(module, package), name)
        else:
            value = importlib.import_module(f"{package}.{name}")
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        shown = {n for n in namespace if n not in _PLUMBING
                 and (not n.startswith("_") or (n.startswith("__") and n.endswith("__")))}
        return sorted(shown | set(names))

    return __getattr__, __dir__
