"""demandlib's BDEW year profiles kept on disk between runs (``joblib.Memory``).

A standard-profile building needs demandlib's normalised BDEW heat profile of
its type for every weather year of its run and of its climatology: 13 years
for the default city, about 75 ms each, most of it pandas inside demandlib.
The default city's five types cost about 5 s of CPU before its first period,
in every run, although the profiles depend only on the type, the calendar
year, the hourly temperatures and demandlib's version. Kept on disk, a run of
a weather that has run before (every run of a study, every test after the
first) reads them instead of computing them.

* Where: ``$ATES_GRID_CACHE_DIR``, else ``$XDG_CACHE_HOME/ates-grid``, else
  ``~/.cache/ates-grid``. ``ATES_GRID_CACHE_DIR=off`` turns the cache off.
* What: one entry per (type, building class, calendar year, temperatures,
  demandlib version), written by joblib (atomically: runs in parallel may
  share the folder). An entry read back is the array that was written, so a
  run with the cache plans exactly as one without it (tested).
* A cache that cannot be used (a folder that cannot be written, an entry that
  cannot be read) is passed by: the profile is computed as without a cache.
* Size: :func:`trim` keeps the newest entries up to :data:`CACHE_BYTES_LIMIT`
  (an entry is about 70 kB; a seed's generated weather years are new entries).

joblib rather than a hand-written file cache: it hashes the arguments and the
function's code (a changed function is a new key), writes atomically, and
trims by size.
"""

from __future__ import annotations

import functools
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

log = logging.getLogger(__name__)

__all__ = ["CACHE_ENV", "CACHE_BYTES_LIMIT", "cache_dir", "cached_call", "trim"]

#: The environment variable naming the cache folder ("off": no cache).
CACHE_ENV = "ATES_GRID_CACHE_DIR"
#: :func:`trim` keeps the newest entries up to this size [bytes].
CACHE_BYTES_LIMIT = 200 * 1024 * 1024

T = TypeVar("T")


def cache_dir() -> Path | None:
    """The cache folder, or None when ``ATES_GRID_CACHE_DIR=off``."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ates-grid"


@functools.lru_cache(maxsize=4)
def _memory(location: str) -> Any:
    import joblib

    return joblib.Memory(location, verbose=0)


def cached_call(func: Callable[..., T], *args: Any, ignore: tuple[str, ...] = ()) -> T:
    """``func(*args)``, from the disk cache when it holds it (else computed and written there).

    ``ignore``: names of arguments left out of the key (large data that another
    argument, e.g. its digest, stands for)."""
    where = cache_dir()
    if where is None:
        return func(*args)
    try:
        cached = _memory(str(where)).cache(func, ignore=list(ignore))
    except OSError as exc:  # a folder that cannot be made
        log.debug("profile cache %s not usable (%s); computing", where, exc)
        return func(*args)
    try:
        return cached(*args)  # type: ignore[no-any-return]
    except OSError as exc:  # an entry that cannot be written or read
        log.debug("profile cache %s not usable (%s); computing", where, exc)
        return func(*args)


def trim() -> None:
    """Drop the oldest entries beyond :data:`CACHE_BYTES_LIMIT` (nothing without a cache)."""
    where = cache_dir()
    if where is None or not where.exists():
        return
    try:
        _memory(str(where)).reduce_size(bytes_limit=CACHE_BYTES_LIMIT)
    except OSError as exc:
        log.debug("profile cache %s not trimmed (%s)", where, exc)
