"""Lazy exports for the packages' ``__init__``: a public name's module is imported on first use.

``import grid, agents, coordinator, aquifer`` then stays cheap (no cvxpy, Zenoh,
Rerun or FloPy) while ``from agents import MpcController`` still works.
Written here because the standard library's ``importlib.util.LazyLoader``
makes whole modules lazy, not single names.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module
from typing import Any


def lazy_exports(package: str, exports: dict[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package`` whose public names live in ``exports`` (name -> module)."""
    namespace = import_module(package).__dict__

    def __getattr__(name: str) -> Any:
        try:
            module = exports[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(import_module(module), name)
        namespace[name] = value  # later look-ups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
