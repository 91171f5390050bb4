"""Package namespaces that import a name's module on first use (PEP 562).

A package's ``__init__`` that imported every module would load torch for anyone who imports its
light part (its settings, which the command line reads to build options and help). With
:func:`exports` the package lists where each public name lives and imports it when it is used.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable


def exports(package: str, names: dict[str, str]) -> tuple[Callable, Callable]:
    """``(__getattr__, __dir__)`` for ``package`` whose attribute NAME is ``names[NAME]``'s."""

    def __getattr__(name: str):
        if name not in names:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(names[name]), name)

    def __dir__() -> list[str]:
        return sorted(names)

    return __getattr__, __dir__
