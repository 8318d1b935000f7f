"""One BLAS / OpenMP thread per process.

A run's parallelism is its processes (and the test suite's, its workers): a
BLAS or OpenMP thread pool in each of a dozen processes on a two-core machine
only makes them fight over the cores, and an agent host must not hold one when
it forks its buildings (threads do not survive ``fork``). The pools are sized
when numpy's libraries load, so :func:`one_blas_thread` runs before the first
``import numpy`` of a process, or on the environment of a child it starts.
This module imports nothing of the packages, so it can come first.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

__all__ = ["THREAD_VARS", "one_blas_thread"]

#: The variables that size the OpenBLAS, OpenMP and MKL thread pools.
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread(env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Set each of :data:`THREAD_VARS` to 1 in ``env`` (default: this process's environment)
    where it is not set already; returns ``env``."""
    target: MutableMapping[str, str] = os.environ if env is None else env
    for var in THREAD_VARS:
        target.setdefault(var, "1")
    return target
