"""Ready Arrow arrays in the shapes Rerun's ``send_columns`` reads (its column interfaces).

``rr.ComponentColumn``, ``rr.TimeColumn`` and the archetypes' ``columns()``
make the same arrays at several times the cost per entity (their converters,
and the offsets rebuilt for every column); a test compares the recordings.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from grid.viewer.catalogue import TIMELINE_WALL, TIMELINE_WEEK


class TimeIndex:
    """An index column for ``send_columns`` (Rerun's ``TimeColumnLike`` interface) from a ready Arrow array."""

    __slots__ = ("name", "array")

    def __init__(self, name: str, array: Any) -> None:
        self.name = name
        self.array = array

    def timeline_name(self) -> str:
        return self.name

    def as_arrow_array(self) -> Any:
        return self.array


class ArrowBatch:
    """A component batch (Rerun's ``ComponentBatchLike``) from a ready Arrow array."""

    __slots__ = ("array",)

    def __init__(self, array: Any) -> None:
        self.array = array

    def as_arrow_array(self) -> Any:
        return self.array


class ArrowColumn:
    """A component column (Rerun's ``ComponentColumn`` interface) from a ready Arrow list array."""

    __slots__ = ("descriptor", "array")

    def __init__(self, descriptor: Any, array: Any) -> None:
        self.descriptor = descriptor
        self.array = array

    def component_descriptor(self) -> Any:
        return self.descriptor

    def as_arrow_array(self) -> Any:
        return self.array


def unit_column(descriptor: Any, values: Any, n: int) -> ArrowColumn:
    """A component column of one value per row from a ready Arrow array.

    ``rr.ComponentColumn`` and the archetypes' ``columns()`` make the same
    list array (a test compares the recordings) at several times the cost
    per entity: their converters, and the offsets rebuilt for every column.
    """
    import pyarrow as pa

    return ArrowColumn(descriptor, pa.ListArray.from_arrays(unit_offsets(n), values))


@functools.lru_cache(maxsize=256)
def unit_offsets(n: int) -> Any:
    """``0, 1, ..., n`` as an Arrow int32 array (the offsets of a column of ``n`` one-value rows)."""
    import pyarrow as pa

    return pa.array(np.arange(n + 1, dtype=np.int32))


def series_style(rr: Any, names: str | list[str], colors: Any = None) -> list[Any]:
    """``rr.SeriesLines(names=names, colors=colors)`` as ready component batches.

    The same Arrow arrays the archetype makes (a test compares the
    recordings), without its converters. ``names``: one series' name, or
    one per instance; ``colors``: one RGB(A) tuple, one per instance, or ``None``.
    """
    import pyarrow as pa

    if isinstance(names, str):
        names, colors = [names], None if colors is None else [colors]
    batches = [rr.DescribedComponentBatch(ArrowBatch(pa.array(names, pa.utf8())), rr.SeriesLines.descriptor_names())]
    if colors is not None:
        packed = []
        for r, g, b, *alpha in colors:
            packed.append((int(r) << 24) | (int(g) << 16) | (int(b) << 8) | (int(alpha[0]) if alpha else 255))
        batches.append(
            rr.DescribedComponentBatch(ArrowBatch(pa.array(packed, pa.uint32())), rr.SeriesLines.descriptor_colors())
        )
    return batches


def time_columns(weeks: Sequence[int], walls: Sequence[int]) -> list[Any]:
    """The ``week`` and ``wall_time`` index columns of buffered rows."""
    import pyarrow as pa

    return [
        TimeIndex(TIMELINE_WEEK, pa.array(np.array(weeks, dtype=np.int64), pa.int64())),
        TimeIndex(TIMELINE_WALL, pa.array(np.array(walls, dtype=np.int64), pa.timestamp("ns"))),
    ]


def packed(name: str, values: list[Any]) -> Any:
    """A list of equal-length tuples (positions, sizes, colours) as one 2-D array (fast to hand to Rerun)."""
    if not values or not isinstance(values[0], tuple):
        return values
    width = len(values[0])
    dtype = np.uint8 if name == "colors" else np.float32  # float colours would be read as 0..1
    if len(set(map(len, values))) != 1:  # tuples of mixed lengths: let Rerun convert them
        return values
    return np.fromiter(itertools.chain.from_iterable(values), dtype=dtype, count=width * len(values)).reshape(-1, width)
