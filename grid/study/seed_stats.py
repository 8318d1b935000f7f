"""Statistics over a study's seeds: median and 10-90 % range, and the finite value of a row's outcome.

Used by the study's checks (:mod:`grid.study.fig5_checks`,
:mod:`grid.study.dense_checks`) and its summary (:mod:`grid.study.report`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: a row of study.csv as a dict (column -> value; outcomes are floats, NaN when missing)
Row = dict[str, Any]


def stats(values: list[float]) -> dict[str, Any]:
    """Median and 10-90 % range over the finite values (None when there are none)."""
    x = np.asarray([v for v in values if isinstance(v, (int, float)) and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"median": None, "p10": None, "p90": None, "n": 0}
    p10, med, p90 = np.percentile(x, [10, 50, 90])
    return {"median": float(med), "p10": float(p10), "p90": float(p90), "n": int(x.size)}


def finite_or_none(r: Row | None, name: str) -> float | None:
    """The row's outcome ``name`` as a float, None when the row is missing or the value is not finite."""
    if r is None:
        return None
    v = r.get(name)
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def fraction_positive(values: list[float]) -> float | None:
    """The share of ``values`` above 0 (None without values)."""
    return (sum(x > 0 for x in values) / len(values)) if values else None


def ratio_of_medians(a: float | None, b: float | None) -> float | None:
    """a / b, None when a is missing or b missing or 0."""
    return (a / b) if (a is not None and b) else None
