"""The project's one exception module.

Every package raises these (and only these) for expected failures, so a
caller can tell bad input from a runtime fault:

* :class:`ConfigError` — invalid parameters or scenario values. Always names
  the field (key), the offending value and the allowed range.
  :class:`WeatherFileError` is one for a malformed weather file (its field
  names the file, the line and the column).
* :class:`SolverError` — an optimisation did not return an optimal answer;
  carries the solver status.
* :class:`MessageError` — a message failed validation on receipt.
* :class:`AquiferError` — the aquifer model could not be built or advanced.
* :class:`BusError` — the Zenoh transport could not be opened or used.
* :class:`LogFileError` — an MCAP log could not be read.
* :class:`CallOrderError` — an object was used out of order (a bug in the
  caller, e.g. a coordination algorithm's ``on_plans()`` before its
  ``start_period()``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np


class GridError(Exception):
    """Base of every error the platform raises on purpose."""


class ConfigError(GridError, ValueError):
    """An invalid configuration value.

    The message always has the form ``<field> = <value>: <allowed>``, so a
    person can find and fix the offending key at once.
    """

    def __init__(self, field: str, value: Any, allowed: str, hint: str = "") -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        text = f"{field} = {value!r}: {allowed}"
        if hint:
            text += f" ({hint})"
        super().__init__(text)


class WeatherFileError(ConfigError):
    """A malformed weather file: names the file, the line (1-based) and the column.

    The message has the ConfigError form, its field being
    ``<file>, line <n>, column <name>``.
    """

    def __init__(self, path: str, line: int, column: str, value: Any, allowed: str) -> None:
        self.path = path
        self.line = line
        self.column = column
        super().__init__(f"{path}, line {line}, column {column}", value, allowed)


class SolverError(GridError, RuntimeError):
    """An optimisation problem came back without an optimal solution."""

    def __init__(self, status: str, detail: str = "") -> None:
        self.status = status
        super().__init__(f"solver status {status!r}" + (f": {detail}" if detail else ""))


class InfeasibleError(SolverError):
    """The problem was proven infeasible."""


class MessageError(GridError, ValueError):
    """A received message failed validation (dropped and counted, never fatal)."""


class AquiferError(GridError, RuntimeError):
    """The aquifer model could not be built, run or read back."""


class BusError(GridError, RuntimeError):
    """The message bus (Zenoh) could not be opened or used."""


class LogFileError(GridError, ValueError):
    """An MCAP log file is missing, not MCAP, or unreadable."""


class CallOrderError(GridError, RuntimeError):
    """An object was used out of order: a bug in the caller, not bad input."""


def require_finite(field: str, value: float) -> float:
    """Return ``value`` as float, or raise :class:`ConfigError` if NaN/inf."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ConfigError(field, value, "a finite number") from None
    if not math.isfinite(x):
        raise ConfigError(field, value, "a finite number")
    return x


def require_finite_array(field: str, values: Any, length: int | None = None) -> np.ndarray:
    """A 1-D float array with no NaN/inf (else :class:`ConfigError` naming the index); ``length`` if given."""
    import numpy as np

    try:
        arr = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ConfigError(field, values, "an array of finite numbers") from None
    if length is not None and arr.size != length:
        raise ConfigError(f"len({field})", arr.size, f"exactly {length}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        k = int(bad[0])
        raise ConfigError(f"{field}[{k}]", float(arr[k]), "a finite number")
    return arr


def require_range(
    field: str,
    value: float,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Check ``low <= value <= high`` (open ends where asked); return the float.

    The error text spells the interval in standard notation, e.g.
    ``A = 1.2: allowed range [0, 1)``.
    """
    x = require_finite(field, value)
    lo_ok = low is None or (x > low if low_open else x >= low)
    hi_ok = high is None or (x < high if high_open else x <= high)
    if not (lo_ok and hi_ok):
        left = "(" if (low is None or low_open) else "["
        right = ")" if (high is None or high_open) else "]"
        lo_txt = "-inf" if low is None else f"{low:g}"
        hi_txt = "inf" if high is None else f"{high:g}"
        raise ConfigError(field, value, f"allowed range {left}{lo_txt}, {hi_txt}{right}")
    return x
