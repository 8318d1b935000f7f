"""Lazy exports for the packages' ``__init__``: a public name's module is imported on first use.

``import grid, agents, coordinator, aquifer`` then stays cheap (no cvxpy, Zenoh,
Rerun or FloPy) while ``from agents import MpcController`` still works.
Written here because the standard library's ``importlib.util.LazyLoader``
makes whole modules lazy, not single names.
"""

from __future__ import annotations

import sys
import types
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


#: what cvxpy's import takes from ``scipy.stats`` (``cvxpy.atoms.quantum_rel_entr``)
_CVXPY_STATS_NAMES = ("entropy",)


def import_cvxpy() -> None:
    """Import cvxpy without importing ``scipy.stats`` along with it.

    ``import cvxpy`` imports every atom, and ``cvxpy.atoms.quantum_rel_entr``
    takes ``entropy`` from ``scipy.stats`` at import time: loading
    ``scipy.stats`` is about 0.7 s of CPU of cvxpy's 1.1 s (measured on 2
    cores), paid by every process that solves an MPC, for an atom the platform
    never uses (cvxpy 1.9.4 dropped that import; with it the stand-in is never
    asked for anything and this costs nothing). While cvxpy imports, ``sys.modules["scipy.stats"]`` holds a
    stand-in whose ``entropy`` calls the real function (imported on that call)
    and whose every other name loads the real module; afterwards the stand-in
    is removed, so a later ``import scipy.stats`` gets the real module.
    Does nothing when cvxpy or ``scipy.stats`` is already imported. Call it
    before the first ``import cvxpy`` of a process.
    """
    if "cvxpy" in sys.modules or "scipy.stats" in sys.modules:
        return

    def real() -> types.ModuleType:
        if sys.modules.get("scipy.stats") is stand_in:
            del sys.modules["scipy.stats"]
        return import_module("scipy.stats")

    class _Stats(types.ModuleType):
        def __getattr__(self, name: str) -> Any:
            if name.startswith("__"):  # the import system asks for __path__, __spec__ ...: not a reason to load
                raise AttributeError(name)
            return getattr(real(), name)

    stand_in = _Stats("scipy.stats", "stand-in for scipy.stats while cvxpy imports (grid.lazy.import_cvxpy)")

    def forward(name: str) -> Callable[..., Any]:
        def call(*args: Any, **kwargs: Any) -> Any:
            return getattr(real(), name)(*args, **kwargs)

        call.__name__ = call.__qualname__ = name
        return call

    for name in _CVXPY_STATS_NAMES:
        setattr(stand_in, name, forward(name))
    sys.modules["scipy.stats"] = stand_in
    try:
        import_module("cvxpy")
    finally:
        if sys.modules.get("scipy.stats") is stand_in:
            del sys.modules["scipy.stats"]
        scipy = sys.modules.get("scipy")
        if scipy is not None and scipy.__dict__.get("stats") is stand_in:
            del scipy.__dict__["stats"]
