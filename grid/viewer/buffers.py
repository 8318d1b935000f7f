"""What the views have buffered for a Rerun recording, and the sending of it in columns.

Scalar series, state lanes, text logs, multi-instance rows (points,
ellipses) and the per-building and per-well series wait in a
:class:`RecordingBuffer` and go to ``send_columns`` when the views flush.
The panels (:mod:`grid.viewer.coordinator_panel`, :mod:`grid.viewer.building_panel`,
:mod:`grid.viewer.aquifer_panel`, :mod:`grid.viewer.map_panel`) write into one
shared buffer; it also numbers the buildings and wells the views have seen
(the instances of the multi-instance series).
"""

from __future__ import annotations

import itertools
import operator
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from grid.viewer.arrow_columns import ArrowColumn, TimeIndex, packed, series_style, time_columns, unit_column
from grid.viewer.catalogue import TIMELINE_ROUND, TIMELINE_WALL, TIMELINE_WEEK
from grid.viewer.colours import COLD_RGBA, PALETTE, WARM_RGBA
from grid.viewer.layout import well_label

if TYPE_CHECKING:  # pragma: no cover
    import rerun as rr


class Stamped(Protocol):
    """What places a value on the timelines: a message, or a :class:`Stamp`."""

    @property
    def period(self) -> int: ...
    @property
    def wall_time_ns(self) -> int: ...


@dataclass(frozen=True)
class Stamp:
    """The time of a derived value (a KPI computed over a period)."""

    period: int
    wall_time_ns: int


PERIOD = operator.attrgetter("period")
WALL = operator.attrgetter("wall_time_ns")


def by_key(batch: list[Any], attr: str) -> dict[str, list[Any]]:
    """The messages of ``batch`` grouped by one attribute, in order of first appearance."""
    groups: dict[str, list[Any]] = {}
    for x in batch:
        key = getattr(x, attr)
        got = groups.get(key)
        if got is None:
            got = groups[key] = []
        got.append(x)
    return groups


class Rows:
    """Multi-instance rows of one archetype (points, ellipses) waiting for ``send_columns``."""

    __slots__ = ("archetype", "weeks", "walls", "lengths", "fields")

    def __init__(self, archetype: Any, field_names: tuple[str, ...]) -> None:
        self.archetype = archetype
        self.weeks: list[int] = []
        self.walls: list[int] = []
        self.lengths: list[int] = []
        self.fields: dict[str, list[Any]] = {name: [] for name in field_names}


class Column:
    """Rows of one entity waiting for ``send_columns``."""

    __slots__ = ("kind", "weeks", "walls", "values", "rounds")

    def __init__(self, kind: str) -> None:
        self.kind = kind  # "scalar" | "state" | "text"
        self.weeks: list[int] = []
        self.walls: list[int] = []
        self.values: list[Any] = []
        self.rounds: list[int] | None = None


class MultiSeries:
    """Values of one multi-instance series entity waiting for ``send_columns``.

    ``instances`` is ``"buildings"`` or ``"wells"``: instance ``i`` of a row is
    the ``i``-th building (well) the views have seen. The values are kept as
    they come, ``(period, wall time, instance, value)``, and made into rows
    when sent: a row per period and ``n``, holding the ``n``-th value of each
    instance in that period (a building's plans of one period are one row
    per round), its wall time the latest of its values'; instances without
    a value in a row are NaN.
    """

    __slots__ = ("instances", "weeks", "walls", "insts", "values", "styled")

    def __init__(self, instances: str) -> None:
        self.instances = instances
        self.weeks: list[int] = []
        self.walls: list[int] = []
        self.insts: list[int] = []
        self.values: list[Any] = []
        #: instances whose names and colours were logged (the static SeriesLines)
        self.styled = 0

    def put(self, inst: int, weeks: Sequence[int], walls: Sequence[int], values: Sequence[Any]) -> None:
        self.weeks.extend(weeks)
        self.walls.extend(walls)
        self.insts.extend(itertools.repeat(inst, len(weeks)))
        self.values.extend(values)

    def take(self, before: int | None) -> tuple[Any, Any, Any] | None:
        """``(periods, wall times, values [row, instance])`` of the periods before ``before`` (all with ``None``), removed."""
        if not self.weeks:
            return None
        weeks = np.array(self.weeks, dtype=np.int64)
        walls = np.array(self.walls, dtype=np.int64)
        insts = np.array(self.insts, dtype=np.int64)
        values = np.array(self.values, dtype=np.float64)
        if before is not None:
            later = weeks >= before
            if later.all():
                return None
            if later.any():
                keep = np.flatnonzero(later)
                self.weeks, self.walls = weeks[keep].tolist(), walls[keep].tolist()
                self.insts, self.values = insts[keep].tolist(), [self.values[i] for i in keep]
                done = ~later
                weeks, walls, insts, values = weeks[done], walls[done], insts[done], values[done]
            else:
                self.weeks, self.walls, self.insts, self.values = [], [], [], []
        else:
            self.weeks, self.walls, self.insts, self.values = [], [], [], []
        # n: how many values of the same instance and period came before (a stable sort keeps arrival order)
        width = int(insts.max()) + 1
        base = int(weeks.min())
        span = weeks - base
        order = np.argsort(span * width + insts, kind="stable")
        cell = (span * width + insts)[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = cell[1:] != cell[:-1]
        starts = np.flatnonzero(first)
        n = np.empty(len(order), dtype=np.int64)
        n[order] = np.arange(len(order)) - starts[np.cumsum(first) - 1]
        # rows: (period, n), in that order
        keys, row = np.unique(span * (int(n.max()) + 1) + n, return_inverse=True)
        data = np.full((len(keys), width), np.nan)
        data[row, insts] = values
        row_walls = np.zeros(len(keys), dtype=np.int64)
        np.maximum.at(row_walls, row, walls)
        return keys // (int(n.max()) + 1) + base, row_walls, data


class RecordingBuffer:
    """The rows waiting for ``send_columns``, the buildings and wells seen, and the entities logged.

    ``rr`` is the imported ``rerun`` module, ``rec`` the recording stream.
    """

    def __init__(self, rr_module: Any, recording: rr.RecordingStream) -> None:
        self.rr = rr_module
        self.rec = recording
        self.columns: dict[str, Column] = {}
        self.rows: dict[str, Rows] = {}
        self.multi: dict[str, MultiSeries] = {}
        #: rows buffered since the last flush (a field image counts as several)
        self.n_buffered = 0
        self.last_flush = time.monotonic()
        self._styles: dict[tuple[str, Any], Any] = {}
        self.buildings: list[str] = []
        self.building_index: dict[str, int] = {}
        #: the wells of the per-well series, in instance order: (building, well id, kind)
        self.wells: list[tuple[str, str, str]] = []
        self.well_index: dict[tuple[str, str], int] = {}
        #: the blueprint is sent on the first flush, again when a building or well appears
        self.blueprint_dirty = True
        self.counts: dict[str, int] = defaultdict(int)
        self.entities: set[str] = set()

    # ------------------------------------------------------------------ buffering
    def col(self, path: str, kind: str, with_round: bool = False) -> Column:
        col = self.columns.get(path)
        if col is None:
            col = self.columns[path] = Column(kind)
            if with_round:
                col.rounds = []
            self.entities.add(path)
        return col

    def series(
        self, path: str, name: str, color: tuple[int, int, int] | None = None, with_round: bool = False
    ) -> Column:
        """The column of a scalar series, styled (name, colour) when it is first used."""
        col = self.columns.get(path)
        if col is None:
            col = self.col(path, "scalar", with_round)
            style = self._styles.get((name, color))
            if style is None:
                style = self._styles[(name, color)] = series_style(self.rr, name, color)
            self.rec.log(path, style, static=True)
        return col

    def put(self, col: Column, msg: Stamped, value: Any) -> None:
        col.weeks.append(msg.period)
        col.walls.append(msg.wall_time_ns)
        col.values.append(value)
        self.n_buffered += 1

    def state(self, path: str, msg: Stamped, state: str) -> None:
        self.put(self.col(path, "state"), msg, state)

    def text(self, path: str, msg: Stamped, text: str, level: str = "INFO") -> None:
        self.put(self.col(path, "text"), msg, (text, level))

    def extend(self, col: Column, weeks: Sequence[int], walls: Sequence[int], values: Sequence[Any]) -> None:
        col.weeks.extend(weeks)
        col.walls.extend(walls)
        col.values.extend(values)
        self.n_buffered += len(values)

    def kscalar(self, path: str, name: str, msg: Stamped, value: float, *, round_index: int | None = None) -> None:
        """One value of a scalar series (with ``round_index``: also on the ``round`` timeline)."""
        col = self.series(path, name, with_round=round_index is not None)
        self.put(col, msg, value)
        if col.rounds is not None:
            col.rounds.append(-1 if round_index is None else round_index)

    def row(self, path: str, msg: Stamped, archetype: Any, static: Any, **fields: list[Any]) -> None:
        """Buffer one multi-instance row; ``static()`` (an archetype) is logged once, statically."""
        rows = self.rows.get(path)
        if rows is None:
            rows = self.rows[path] = Rows(archetype, tuple(fields))
            self.entities.add(path)
            if static is not None:
                self.rec.log(path, static(), static=True)
        n = len(next(iter(fields.values())))
        rows.weeks.append(msg.period)
        rows.walls.append(msg.wall_time_ns)
        rows.lengths.append(n)
        for name, values in fields.items():
            rows.fields[name].extend(values)
        self.n_buffered += n

    def log_now(self, path: str, msg: Stamped, *archetypes: Any) -> None:
        """Log at once (not buffered), at the message's period and wall time."""
        self.rec.set_time(TIMELINE_WEEK, sequence=msg.period)
        self.rec.set_time(TIMELINE_WALL, timestamp=np.datetime64(msg.wall_time_ns, "ns"))
        self.rec.log(path, *archetypes)
        self.entities.add(path)

    # ------------------------------------------------------------------ buildings and wells
    def building(self, bid: str) -> int:
        """The instance of a building in the per-building series (a new one makes the blueprint change)."""
        if bid not in self.building_index:
            self.building_index[bid] = len(self.buildings)
            self.buildings.append(bid)
            self.blueprint_dirty = True
        return self.building_index[bid]

    def add_well(self, bid: str, wid: str, kind: str) -> int:
        """The instance of a new well in the per-well series."""
        self.building(bid)
        inst = self.well_index[(bid, wid)] = len(self.wells)
        self.wells.append((bid, wid, kind))
        self.blueprint_dirty = True  # the per-well views show the selected buildings' wells
        return inst

    def multi_of(self, path: str, instances: str) -> MultiSeries:
        multi = self.multi.get(path)
        if multi is None:
            multi = self.multi[path] = MultiSeries(instances)
            self.entities.add(path)
        return multi

    def bseries(
        self, bid: str, quantity: str, weeks: Sequence[int], walls: Sequence[int], values: Sequence[Any]
    ) -> None:
        """Values of a building's series: its instance of ``buildings/<quantity>``, coloured by the building."""
        inst = self.building(bid)
        self.multi_of(f"buildings/{quantity}", "buildings").put(inst, weeks, walls, values)
        self.n_buffered += len(weeks)

    def well_series(
        self,
        bid: str,
        wid: str,
        kind: str,
        quantity: str,
        weeks: Sequence[int],
        walls: Sequence[int],
        values: Sequence[Any],
    ) -> None:
        """Values of a well's series: its instance of ``wells/<quantity>``, coloured by the well's kind."""
        inst = self.well_index.get((bid, wid))
        if inst is None:
            inst = self.add_well(bid, wid, kind)
        self.multi_of(f"wells/{quantity}", "wells").put(inst, weeks, walls, values)
        self.n_buffered += len(weeks)

    # ------------------------------------------------------------------ sending
    def send_columns(self) -> None:
        """The buffered scalar, state and text columns and the multi-instance rows, one ``send_columns`` each."""
        import pyarrow as pa

        rr = self.rr
        scalars, states = rr.Scalars.descriptor_scalars(), rr.StateChange.descriptor_state()
        text_text, text_level = rr.TextLog.descriptor_text(), rr.TextLog.descriptor_level()
        # the series of one message type share their stamps (a building's eight Applied series, ...)
        shared: dict[tuple[tuple[int, ...], tuple[int, ...]], list[Any]] = {}
        for path, col in self.columns.items():
            if not col.weeks:
                continue
            key = (tuple(col.weeks), tuple(col.walls))
            indexes = shared.get(key)
            if indexes is None:
                indexes = shared[key] = time_columns(col.weeks, col.walls)
            indexes = list(indexes)
            if col.rounds is not None:
                indexes.append(rr.TimeColumn(TIMELINE_ROUND, sequence=np.array(col.rounds, dtype=np.int64)))
            n = len(col.values)
            columns: list[Any]  # Rerun's ComponentColumn interface (send_columns reads descriptor and array only)
            if col.kind == "scalar":
                columns = [unit_column(scalars, pa.array(np.array(col.values, dtype=np.float64)), n)]
            elif col.kind == "state":
                columns = [unit_column(states, pa.array(col.values, pa.utf8()), n)]
            else:
                texts, levels = zip(*col.values)
                columns = [
                    unit_column(text_text, pa.array(texts, pa.utf8()), n),
                    unit_column(text_level, pa.array(levels, pa.utf8()), n),
                ]
            self.rec.send_columns(path, indexes=indexes, columns=columns)
            col.weeks, col.walls, col.values = [], [], []
            if col.rounds is not None:
                col.rounds = []
        for path, rows in self.rows.items():
            if not rows.weeks:
                continue
            indexes = time_columns(rows.weeks, rows.walls)
            fields = {name: packed(name, values) for name, values in rows.fields.items()}
            self.rec.send_columns(
                path, indexes=indexes, columns=rows.archetype.columns(**fields).partition(rows.lengths)
            )
            rows.weeks, rows.walls, rows.lengths = [], [], []
            rows.fields = {name: [] for name in rows.fields}

    def send_multi(self, before: int | None) -> None:
        """The multi-instance series' rows of the periods before ``before`` (all with ``None``), one column each."""
        import pyarrow as pa

        scalars = self.rr.Scalars.descriptor_scalars()
        for path, multi in self.multi.items():
            taken = multi.take(before)
            if taken is None:
                continue
            weeks, walls, data = taken
            rows, width = data.shape
            if width > multi.styled:
                self.rec.log(path, self._multi_style(multi.instances), static=True)
                multi.styled = len(self.buildings if multi.instances == "buildings" else self.wells)
            offsets = pa.array(np.arange(0, rows * width + 1, width, dtype=np.int32))
            # Rerun's ComponentColumn interface (send_columns reads descriptor and array only)
            columns: list[Any] = [ArrowColumn(scalars, pa.ListArray.from_arrays(offsets, pa.array(data.ravel())))]
            indexes = [
                TimeIndex(TIMELINE_WEEK, pa.array(weeks, pa.int64())),
                TimeIndex(TIMELINE_WALL, pa.array(walls, pa.timestamp("ns"))),
            ]
            self.rec.send_columns(path, indexes=indexes, columns=columns)

    def _multi_style(self, instances: str) -> list[Any]:
        """The names and colours of every building (well) seen so far, as a ``SeriesLines``'s batches."""
        if instances == "buildings":
            names = list(self.buildings)
            colors = [PALETTE[i % len(PALETTE)] for i in range(len(names))]
        else:
            names = [well_label(bid, wid) for bid, wid, _ in self.wells]
            colors = [(WARM_RGBA if kind == "warm" else COLD_RGBA)[:3] for _, _, kind in self.wells]
        return series_style(self.rr, names, colors)

    # ------------------------------------------------------------------ inspection
    def buffered_series(self, path: str, name: str) -> list[tuple[int, Any]]:
        """``(week, value)`` of the instance named ``name`` (a building, a well's label) of ``path`` not yet sent."""
        multi = self.multi.get(path)
        if multi is None:
            return []
        if multi.instances == "buildings":
            inst = self.building_index.get(name)
        else:
            inst = next((i for i, (b, w, _) in enumerate(self.wells) if well_label(b, w) == name), None)
        return [(week, value) for week, i, value in zip(multi.weeks, multi.insts, multi.values) if i == inst]

    def buffered(self, path: str) -> list[tuple[int, Any]]:
        """``(week, value)`` rows of ``path`` not yet sent."""
        col = self.columns.get(path)
        if col is not None:
            return list(zip(col.weeks, col.values))
        rows = self.rows.get(path)
        if rows is None:
            return []
        out, start = [], 0
        first = next(iter(rows.fields.values()))
        for week, n in zip(rows.weeks, rows.lengths):
            out.append((week, first[start : start + n]))
            start += n
        return out
