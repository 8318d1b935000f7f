"""Where the MODFLOW 6 executable ``mf6`` and its shared library ``libmf6`` are.

MODFLOW 6 is on no package registry, so the project never installs it; the
aquifer's ``mf6`` backend and the launcher (before any process starts) ask
here. Lookup order:

* executable: the environment variable ``MF6_EXE`` (a file path), else
  ``mf6`` on PATH;
* library: the environment variable ``LIBMF6`` (a file path), else
  ``libmf6.so`` / ``libmf6.dylib`` / ``libmf6.dll`` beside the executable
  or in ``../lib`` next to its folder (the layout of the USGS release and of
  FloPy's installer).

A variable that is set but names no file is an error of its own (a typo must
not silently fall back to another MODFLOW 6). ``grid`` only; never imports
``aquifer``.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from grid.errors import ConfigError

__all__ = ["Mf6Paths", "locate_mf6", "require_mf6", "INSTALL_HINT", "ENV_EXE", "ENV_LIB"]

log = logging.getLogger("grid.runtime.mf6_locate")

ENV_EXE = "MF6_EXE"
ENV_LIB = "LIBMF6"

INSTALL_HINT = (
    "install MODFLOW 6 with FloPy's installer (`get-modflow :flopy`, which puts mf6 and libmf6 on PATH "
    "of the environment) or from the USGS release page (github.com/MODFLOW-ORG/modflow6/releases), "
    f"or name the files with the environment variables {ENV_EXE}=/path/to/mf6 and {ENV_LIB}=/path/to/libmf6"
)

_LIB_NAMES = {"linux": ("libmf6.so",), "darwin": ("libmf6.dylib", "libmf6.so"), "win32": ("libmf6.dll",)}


@dataclass(frozen=True)
class Mf6Paths:
    """Found files (None when not found) and why not, per file."""

    exe: str | None
    lib: str | None
    exe_problem: str = ""
    lib_problem: str = ""


def _from_env(var: str) -> tuple[str | None, str]:
    value = os.environ.get(var, "").strip()
    if not value:
        return None, ""
    p = Path(value).expanduser()
    if not p.is_file():
        return None, f"{var}={value} names no file"
    return str(p.resolve()), ""


def locate_mf6() -> Mf6Paths:
    """Look for ``mf6`` and ``libmf6`` (see module doc); never raises."""
    exe, exe_problem = _from_env(ENV_EXE)
    if exe is None and not exe_problem:
        found = shutil.which("mf6")
        exe = str(Path(found).resolve()) if found else None
        exe_problem = "" if exe else "the executable mf6 is not on PATH"
    lib, lib_problem = _from_env(ENV_LIB)
    if lib is None and not lib_problem:
        names = _LIB_NAMES.get(sys.platform, _LIB_NAMES["linux"])
        if exe is not None:
            d = Path(exe).parent
            for cand in [d / n for n in names] + [d.parent / "lib" / n for n in names]:
                if cand.is_file():
                    lib = str(cand.resolve())
                    break
        if lib is None:
            where = f"beside {exe} or in its ../lib" if exe else "(no mf6 executable to look beside)"
            lib_problem = f"the MODFLOW 6 library {names[0]} is not set ({ENV_LIB}) nor found {where}"
    return Mf6Paths(exe, lib, exe_problem, lib_problem)


def require_mf6(*, exe: bool = True, lib: bool = True, field: str = "aquifer.backend") -> Mf6Paths:
    """The paths, or a :class:`ConfigError` naming what is missing and how to install it."""
    paths = locate_mf6()
    missing = [p for need, p in ((exe, paths.exe_problem), (lib, paths.lib_problem)) if need and p]
    if missing:
        raise ConfigError(
            field, "mf6", "'embedded', or 'mf6' with MODFLOW 6 installed", "; ".join(missing) + "; " + INSTALL_HINT
        )
    log.debug("MODFLOW 6: exe %s, lib %s", paths.exe, paths.lib)
    return paths
