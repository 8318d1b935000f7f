"""Rerun views of a grid run: one mapping from messages to entities.

The same :class:`GridViews` serves the live viewer (``grid.viewer.live_view``) and
the replay of an MCAP log (``grid.viewer.replay``), so a live ``recording.rrd`` and
a replayed one hold the same entity paths and the same values.

Everything is placed on the ``week`` sequence timeline (the message's
``period``) and on a ``wall_time`` timestamp timeline (the message's
``wall_time_ns``), never on the time of logging, so replaying a file gives
the recording that was seen live. The entity paths are listed in
:data:`grid.viewer.catalogue.ENTITY_PATHS` and in ``docs/observability.md``;
colours, the map's layout and the blueprint are in the sibling modules.

Scalar series, state lanes, text logs, well points and ellipses are buffered
and sent in columns (``send_columns``) on :meth:`GridViews.flush`; that is
what makes replay of a long run fast. Field images are logged as they come.

The per-building and per-well series are one entity per quantity
(``buildings/<quantity>``, ``wells/<quantity>``) holding every building (well)
as one instance of a multi-instance ``Scalars`` row per period, named by a
static ``SeriesLines``: a Rerun entity costs the replay more than its values
do, and a city of 100 buildings had some 2 250 of them. A period's row is
sent once the period is complete (a message of a later period has arrived,
or the views close), so the live view and the replay cut it the same way.

``rerun`` is imported lazily, when the first view is made.
"""

from __future__ import annotations

import functools
import itertools
import logging
import operator
import time
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from grid.errors import ConfigError
from grid.ghg import GhgFactors, ghg_kg
from grid.protocol import messages as m
from grid.viewer.blueprint import default_blueprint
from grid.viewer.catalogue import TIMELINE_ROUND, TIMELINE_WALL, TIMELINE_WEEK
from grid.viewer.colours import (
    COLD_RGBA,
    DEFAULT_FIELD_SCALE_K,
    LABEL_RGB,
    LUT_SIZE,
    MODE_COLORS,
    MODE_STATES,
    NOTICE_LEVELS,
    PALETTE,
    PLOT_LINE_PT,
    PLOT_RGBA,
    RING_ALPHA,
    RING_LINE_PT,
    SAME_RING_ALPHA,
    SAME_RING_LINE_PT,
    WARM_RGBA,
    diverging_rgb,
)
from grid.viewer.layout import RunLayout, building_mode, well_label

if TYPE_CHECKING:  # pragma: no cover
    import rerun as rr

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------- the views


def _rr() -> Any:
    import rerun

    return rerun


class _Rows:
    """Multi-instance rows of one archetype (points, ellipses) waiting for ``send_columns``."""

    __slots__ = ("archetype", "weeks", "walls", "lengths", "fields")

    def __init__(self, archetype: Any, field_names: tuple[str, ...]) -> None:
        self.archetype = archetype
        self.weeks: list[int] = []
        self.walls: list[int] = []
        self.lengths: list[int] = []
        self.fields: dict[str, list[Any]] = {name: [] for name in field_names}


class _Column:
    """Rows of one entity waiting for ``send_columns``."""

    __slots__ = ("kind", "weeks", "walls", "values", "rounds")

    def __init__(self, kind: str) -> None:
        self.kind = kind  # "scalar" | "state" | "text"
        self.weeks: list[int] = []
        self.walls: list[int] = []
        self.values: list[Any] = []
        self.rounds: list[int] | None = None


class _Multi:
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


class GridViews:
    """Map grid messages to a Rerun recording.

    ``log(msg)`` for every decoded message in order, ``flush()`` now and then
    (live) or once at the end, ``close()`` when done (flushes, emits the last
    period's KPIs, sends the blueprint if the building set changed).

    ``layout``: building plots and spacing policy of the run (usually
    :meth:`RunLayout.from_run_dir`); without it the map has no rings or plots.

    ``flush_interval_s``: flush by itself when this much wall time has passed
    since the last flush (live views); ``None`` buffers until ``flush``
    (replay), with ``max_buffered_rows`` as a memory bound.
    """

    def __init__(
        self,
        recording: rr.RecordingStream,
        *,
        field_scale_k: float = DEFAULT_FIELD_SCALE_K,
        ghg: GhgFactors = GhgFactors(),  # noqa: B008 - frozen, immutable default
        layout: RunLayout = RunLayout(),  # noqa: B008 - frozen, immutable default
        flush_interval_s: float | None = None,
        max_buffered_rows: int = 200_000,
        send_blueprint: bool = True,
    ) -> None:
        if not field_scale_k > 0:
            raise ConfigError("field_scale_k", field_scale_k, "a number > 0")
        self.rr = _rr()
        self.rec = recording
        self.field_scale_k = float(field_scale_k)
        self.ghg = ghg
        self.layout = layout
        self.flush_interval_s = flush_interval_s
        self.max_buffered_rows = max_buffered_rows
        self._send_bp = send_blueprint
        self._columns: dict[str, _Column] = {}
        self._rows: dict[str, _Rows] = {}
        self._multi: dict[str, _Multi] = {}
        self._buffered = 0
        self._last_flush = time.monotonic()
        self._styled: set[str] = set()
        self._styles: dict[tuple[str, Any], Any] = {}
        self._mode_style: Any = None
        self.buildings: list[str] = []
        self._building_index: dict[str, int] = {}
        #: the wells of the per-well series, in instance order: (building, well id, kind)
        self.wells: list[tuple[str, str, str]] = []
        self._well_index: dict[tuple[str, str], int] = {}
        self._blueprint_dirty = True  # sent on the first flush, again when a building appears
        self._legend_done = False
        self.field_extent_m: tuple[float, float, float, float] | None = None
        self._field_geometry: tuple[Any, ...] | None = None
        # coordination rounds over the run
        self._round_base = 0
        self._rounds_total = 0
        # GHG accounting per period: period -> [reference kg, ates kg]
        self._ghg_pending: dict[int, list[float]] = defaultdict(lambda: [0.0, 0.0])
        self._ghg_pending_wall: dict[int, int] = {}
        self._ghg_ref_total_kg = 0.0
        self._ghg_ates_total_kg = 0.0
        self.counts: dict[str, int] = defaultdict(int)
        self.entities: set[str] = set()
        # messages of the bulk types wait here and are mapped in batches (_drain)
        self._pending: dict[str, list[Any]] = {name: [] for name in _BATCH_HANDLERS}
        self._images: list[tuple[int, int, bytes, int, int]] = []
        self._map_flipped = False
        self._well_set_key: tuple[Any, ...] | None = None
        #: design thermal radius of each permitted well [m], from the grants
        self._design_radius_m: dict[str, float] = {}
        self._duplicate_wells_warned: set[str] = set()
        self._policy_logged = False
        self._latest_period = -1
        #: periods whose outdoor temperature is logged (every building's Applied carries the same)
        self._outdoor_periods: set[int] = set()
        recording.set_log_time_enabled(False)
        recording.set_log_tick_enabled(False)

    # ------------------------------------------------------------------ public

    def log(self, msg: m.Message) -> None:
        """Log one decoded message.

        Plans, Applied, AquiferState and AquiferField messages (most of a
        run's traffic) are queued and mapped in batches, column by column, when the views flush
        (or :meth:`buffered` is asked); the result is the same as one by one.
        """
        kind = msg.TYPE
        self.counts[kind] += 1
        if msg.period > self._latest_period:
            self._latest_period = msg.period
        pending = self._pending.get(kind)
        if pending is not None:
            pending.append(msg)
            self._buffered += 1
            self._register(kind, msg)
        else:
            handler = _HANDLERS.get(kind)
            if handler is not None:
                handler(self, msg)
        if self.flush_interval_s is not None and time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()
        elif self._buffered >= self.max_buffered_rows:
            self.flush()

    def _register(self, kind: str, msg: Any) -> None:
        """Give a queued message's wells their instances now, in message order.

        The wells of the per-well series are numbered in the order they appear
        in the messages, whatever batches the messages are mapped in (the live
        view flushes every few seconds). Buildings are numbered as before: as
        the Clock, the permits and the mapped messages name them.
        """
        if kind == "Applied":
            bid = msg.agent_id
            for w in msg.wells:
                if w.extract_temp_c is not None and (bid, w.well_id) not in self._well_index:
                    self._add_well(bid, w.well_id, w.kind)
        elif kind == "AquiferState":
            for w in msg.wells:
                if (w.building_id, w.well_id) not in self._well_index:
                    self._add_well(w.building_id, w.well_id, w.kind)

    def log_many(self, messages: Iterable[m.Message]) -> int:
        n = 0
        for msg in messages:
            self.log(msg)
            n += 1
        return n

    def flush(self) -> None:
        """Send the buffered columns (and the blueprint, if it changed).

        The rows of the multi-instance series are sent for complete periods
        only (before the latest period seen); :meth:`close` sends the rest.

        Scalar columns go to ``send_columns`` as Arrow arrays built here
        (through Rerun's ``TimeColumnLike`` and ``ComponentBatchLike``
        interfaces), which halves the per-entity cost of ``rr.Scalars.columns``;
        a test checks the arrays equal the archetype API's.
        """
        self._flush(final=False)

    def _flush(self, final: bool) -> None:
        import pyarrow as pa

        self._drain()
        rr = self.rr
        scalars, states = rr.Scalars.descriptor_scalars(), rr.StateChange.descriptor_state()
        text_text, text_level = rr.TextLog.descriptor_text(), rr.TextLog.descriptor_level()
        # the series of one message type share their stamps (a building's eight Applied series, ...)
        shared: dict[tuple[tuple[int, ...], tuple[int, ...]], list[Any]] = {}
        for path, col in self._columns.items():
            if not col.weeks:
                continue
            key = (tuple(col.weeks), tuple(col.walls))
            indexes = shared.get(key)
            if indexes is None:
                indexes = shared[key] = _time_columns(col.weeks, col.walls)
            indexes = list(indexes)
            if col.rounds is not None:
                indexes.append(rr.TimeColumn(TIMELINE_ROUND, sequence=np.array(col.rounds, dtype=np.int64)))
            n = len(col.values)
            columns: list[Any]  # Rerun's ComponentColumn interface (send_columns reads descriptor and array only)
            if col.kind == "scalar":
                columns = [_unit_column(scalars, pa.array(np.array(col.values, dtype=np.float64)), n)]
            elif col.kind == "state":
                columns = [_unit_column(states, pa.array(col.values, pa.utf8()), n)]
            else:
                texts, levels = zip(*col.values)
                columns = [
                    _unit_column(text_text, pa.array(texts, pa.utf8()), n),
                    _unit_column(text_level, pa.array(levels, pa.utf8()), n),
                ]
            self.rec.send_columns(path, indexes=indexes, columns=columns)
            col.weeks, col.walls, col.values = [], [], []
            if col.rounds is not None:
                col.rounds = []
        for path, rows in self._rows.items():
            if not rows.weeks:
                continue
            indexes = _time_columns(rows.weeks, rows.walls)
            fields = {name: _packed(name, values) for name, values in rows.fields.items()}
            columns = rows.archetype.columns(**fields).partition(rows.lengths)
            self.rec.send_columns(path, indexes=indexes, columns=columns)
            rows.weeks, rows.walls, rows.lengths = [], [], []
            rows.fields = {name: [] for name in rows.fields}
        self._send_multi(None if final else self._latest_period)
        if self._images:
            self._send_images()
        self._buffered = 0
        self._last_flush = time.monotonic()
        if self._blueprint_dirty and self._send_bp:
            self.rec.send_blueprint(
                default_blueprint(self.buildings, [bid for bid, _, _ in self.wells]),
                make_active=True,
                make_default=True,
            )
            self._blueprint_dirty = False

    def _send_multi(self, before: int | None) -> None:
        """The multi-instance series' rows of the periods before ``before`` (all with ``None``), one column each."""
        import pyarrow as pa

        scalars = self.rr.Scalars.descriptor_scalars()
        for path, multi in self._multi.items():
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
            columns: list[Any] = [_ArrowColumn(scalars, pa.ListArray.from_arrays(offsets, pa.array(data.ravel())))]
            indexes = [
                _TimeIndex(TIMELINE_WEEK, pa.array(weeks, pa.int64())),
                _TimeIndex(TIMELINE_WALL, pa.array(walls, pa.timestamp("ns"))),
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
        return _series_style(self.rr, names, colors)

    def buffered_series(self, path: str, name: str) -> list[tuple[int, Any]]:
        """``(week, value)`` of the instance named ``name`` (a building, a well's label) of ``path`` not yet sent."""
        self._drain()
        multi = self._multi.get(path)
        if multi is None:
            return []
        if multi.instances == "buildings":
            inst = self._building_index.get(name)
        else:
            inst = next((i for i, (b, w, _) in enumerate(self.wells) if well_label(b, w) == name), None)
        return [(week, value) for week, i, value in zip(multi.weeks, multi.insts, multi.values) if i == inst]

    def buffered(self, path: str) -> list[tuple[int, Any]]:
        """``(week, value)`` rows of ``path`` not yet flushed (inspection and tests)."""
        self._drain()
        col = self._columns.get(path)
        if col is not None:
            return list(zip(col.weeks, col.values))
        rows = self._rows.get(path)
        if rows is None:
            return []
        out, start = [], 0
        first = next(iter(rows.fields.values()))
        for week, n in zip(rows.weeks, rows.lengths):
            out.append((week, first[start : start + n]))
            start += n
        return out

    def close(self) -> None:
        """Emit the last KPIs, flush everything, and flush the recording's sinks."""
        self._emit_ghg(before=None)
        self._flush(final=True)
        self.rec.flush()

    # ------------------------------------------------------------------ buffering helpers

    def _col(self, path: str, kind: str, with_round: bool = False) -> _Column:
        col = self._columns.get(path)
        if col is None:
            col = self._columns[path] = _Column(kind)
            if with_round:
                col.rounds = []
            self.entities.add(path)
        return col

    def _series(
        self, path: str, name: str, color: tuple[int, int, int] | None = None, with_round: bool = False
    ) -> _Column:
        """The column of a scalar series, styled (name, colour) when it is first used."""
        col = self._columns.get(path)
        if col is None:
            col = self._col(path, "scalar", with_round)
            style = self._styles.get((name, color))
            if style is None:
                style = self._styles[(name, color)] = _series_style(self.rr, name, color)
            self.rec.log(path, style, static=True)
        return col

    def _put(self, col: _Column, msg: Any, value: float) -> None:
        col.weeks.append(msg.period)
        col.walls.append(msg.wall_time_ns)
        col.values.append(value)
        self._buffered += 1

    def _state(self, path: str, msg: m.Message, state: str) -> None:
        col = self._col(path, "state")
        col.weeks.append(msg.period)
        col.walls.append(msg.wall_time_ns)
        col.values.append(state)
        self._buffered += 1

    def _text(self, path: str, msg: m.Message, text: str, level: str = "INFO") -> None:
        col = self._col(path, "text")
        col.weeks.append(msg.period)
        col.walls.append(msg.wall_time_ns)
        col.values.append((text, level))
        self._buffered += 1

    def _row(self, path: str, msg: m.Message, archetype: Any, static: Any, **fields: list[Any]) -> None:
        """Buffer one multi-instance row; ``static()`` (an archetype) is logged once, statically."""
        rows = self._rows.get(path)
        if rows is None:
            rows = self._rows[path] = _Rows(archetype, tuple(fields))
            self.entities.add(path)
            if static is not None:
                self.rec.log(path, static(), static=True)
        n = len(next(iter(fields.values())))
        rows.weeks.append(msg.period)
        rows.walls.append(msg.wall_time_ns)
        rows.lengths.append(n)
        for name, values in fields.items():
            rows.fields[name].extend(values)
        self._buffered += n

    def _set_time(self, msg: m.Message) -> None:
        self.rec.set_time(TIMELINE_WEEK, sequence=msg.period)
        self.rec.set_time(TIMELINE_WALL, timestamp=np.datetime64(msg.wall_time_ns, "ns"))

    def _log_now(self, path: str, msg: m.Message, *archetypes: Any) -> None:
        self._set_time(msg)
        self.rec.log(path, *archetypes)
        self.entities.add(path)

    def _map(self) -> None:
        """Flip the map's y axis once: Rerun's 2-D views draw +y down, the map has north (+y) up."""
        if not self._map_flipped:
            self._map_flipped = True
            self.rec.log("aquifer/map", self.rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
            self.entities.add("aquifer/map")
            if self.layout.plots_m:
                self._log_plots()

    def _log_plots(self) -> None:
        """The buildings' plots as light rectangles (static: plots do not change during a run)."""
        rr = self.rr
        strips, labels = [], []
        rings = dict(self.layout.plot_rings_m)  # a GeoJSON area's polygons instead of their boxes
        for bid, (x0, x1, y0, y1) in self.layout.plots_m:
            ring = rings.get(bid)
            strips.append([*ring, ring[0]] if ring else [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)])
            labels.append(bid)
        self.rec.log(
            "aquifer/map/plots",
            rr.LineStrips2D(
                strips,
                radii=rr.components.Radius.ui_points([PLOT_LINE_PT] * len(strips)),
                # labelled for hover only: at the plot's centre a label would sit on the wells' labels
                colors=[PLOT_RGBA] * len(strips),
                labels=labels,
                show_labels=False,
                draw_order=5.0,
            ),
            static=True,
        )
        self.entities.add("aquifer/map/plots")

    def _building(self, bid: str) -> int:
        if bid not in self._building_index:
            self._building_index[bid] = len(self.buildings)
            self.buildings.append(bid)
            self._blueprint_dirty = True
        return self._building_index[bid]

    def _multi_of(self, path: str, instances: str) -> _Multi:
        multi = self._multi.get(path)
        if multi is None:
            multi = self._multi[path] = _Multi(instances)
            self.entities.add(path)
        return multi

    def _bseries(
        self, bid: str, quantity: str, weeks: Sequence[int], walls: Sequence[int], values: Sequence[Any]
    ) -> None:
        """Values of a building's series: its instance of ``buildings/<quantity>``, coloured by the building."""
        inst = self._building(bid)
        self._multi_of(f"buildings/{quantity}", "buildings").put(inst, weeks, walls, values)
        self._buffered += len(weeks)

    def _kscalar(self, path: str, name: str, msg: Any, value: float, *, round_index: int | None = None) -> None:
        col = self._series(path, name, with_round=round_index is not None)
        self._put(col, msg, value)
        if col.rounds is not None:
            col.rounds.append(-1 if round_index is None else round_index)

    # ------------------------------------------------------------------ handlers

    def _on_clock(self, msg: m.Clock) -> None:
        for bid in msg.agents:
            self._building(bid)
        self._round_base = self._rounds_total
        self._kscalar("coordinator/agents", "agents", msg, len(msg.agents))
        if msg.period <= 0:
            self._text(
                "log/run",
                msg,
                f"run {msg.run_id}: {msg.periods_total} periods of {msg.period_h:g} h, "
                f"horizon {msg.horizon}, agents {', '.join(msg.agents)}",
            )
        if not self._policy_logged:
            self._policy_logged = True
            lay = self.layout
            if lay.plots_m:
                self._map()
            if lay.spacing_factor is not None:
                r = lay.design_radius_m
                text = f"spacing policy: d = {lay.spacing_factor:g}, d_same = {lay.same_kind_factor or 0:g}"
                if r is not None:
                    text += f"; design R_th {r:.0f} m: rings at {lay.spacing_factor * r:.0f} m (opposite kind)" + (
                        f", {lay.same_kind_factor * r:.0f} m (same kind)" if lay.same_kind_factor else ""
                    )
                self._text("log/run", msg, text)

    def _on_round(self, msg: m.Round) -> None:
        # Round messages count from 1 in each period (round 0 is the first plans):
        # the run-wide index is the number of rounds so far.
        index = self._round_base + msg.round
        self._rounds_total = max(self._rounds_total, index)
        self._kscalar(
            "coordinator/rounds/primal_residual", "primal (round)", msg, msg.primal_residual, round_index=index
        )
        self._kscalar("coordinator/rounds/dual_residual", "dual (round)", msg, msg.dual_residual, round_index=index)
        self._kscalar("coordinator/rounds/rho", "rho", msg, msg.rho, round_index=index)

    def _on_decision(self, msg: m.Decision) -> None:
        rr = self.rr
        self._kscalar("coordinator/rounds_used", "rounds", msg, msg.rounds_used)
        self._kscalar("coordinator/primal_residual", "primal", msg, msg.primal_residual)
        self._kscalar("coordinator/dual_residual", "dual", msg, msg.dual_residual)
        self._kscalar("coordinator/max_disturbance_k", "max planned ΔT [K]", msg, msg.max_planned_disturbance_k)
        self._kscalar("coordinator/net_energy_gj", "cumulative net energy [GJ]", msg, msg.cumulative_net_energy_gj)
        # the accepted plans' violations of the coupling constraints (fields of newer contracts)
        for attr, path, name in (
            ("interaction_violation_k", "coordinator/interaction_violation_k", "interaction violation [K]"),
            ("balance_violation_gj", "coordinator/balance_violation_gj", "balance violation [GJ]"),
        ):
            value = getattr(msg, attr, None)
            if value is not None:
                self._kscalar(path, name, msg, value)
        self._kscalar("coordinator/missing_agents", "missing agents", msg, len(msg.missing_agents))
        status = "fallback" if msg.fallback else ("coupled" if msg.coupling_feasible else "coupling infeasible")
        self._state("coordinator/status", msg, status)
        tight = sorted(msg.binding, key=_utilisation, reverse=True)[:_TIGHTEST]
        if tight:
            self._row(
                "coordinator/tightest",
                msg,
                rr.Scalars,
                lambda: rr.SeriesLines(names=[_ordinal(i + 1) for i in range(_TIGHTEST)]),
                scalars=[_utilisation(c) for c in tight],
            )
        parts = [
            f"period {msg.period}: {msg.rounds_used} rounds, primal {msg.primal_residual:.3g}, dual {msg.dual_residual:.3g}"
        ]
        if tight:
            parts.append("tightest: " + "; ".join(f"{c.name} {c.value:.3g}/{c.limit:.3g} {c.unit}" for c in tight))
        if msg.missing_agents:
            parts.append("missing: " + ", ".join(msg.missing_agents))
        if msg.note:
            parts.append(msg.note)
        level = "WARN" if (msg.fallback or not msg.coupling_feasible or msg.missing_agents) else "INFO"
        self._text("log/coordinator", msg, " | ".join(parts), level)

    def _extend(self, col: _Column, weeks: Sequence[int], walls: Sequence[int], values: Sequence[Any]) -> None:
        col.weeks.extend(weeks)
        col.walls.extend(walls)
        col.values.extend(values)
        self._buffered += len(values)

    def _on_plans(self, batch: list[m.Plan]) -> None:
        for bid, msgs in _by_key(batch, "agent_id").items():
            self._bseries(
                bid, "plan_solve_ms", list(map(_PERIOD, msgs)), list(map(_WALL, msgs)), [x.solve_ms for x in msgs]
            )

    _APPLIED_SERIES = (
        ("demand_gj", "demand_gj"),
        ("delivered_heat_gj", "delivered_heat_gj"),
        ("delivered_cold_gj", "delivered_cold_gj"),
        ("backup_gj", "backup_gj"),
        ("electricity_gj", "electricity_gj"),
        ("stored_energy_gj", "q_s_gj"),
        ("pump_flow_m3_per_h", "u_m3_per_h"),
        ("solve_ms", "solve_ms"),
        ("ground_energy_gj", "ground_energy_gj"),
        ("unmet_gj", "unmet_gj"),
        ("clamped_gj", "clamped_gj"),
        ("doublets", "doublets"),
    )

    def _on_applied(self, batch: list[m.Applied]) -> None:
        for bid, msgs in _by_key(batch, "agent_id").items():
            weeks, walls = list(map(_PERIOD, msgs)), list(map(_WALL, msgs))
            # one pass over the messages for all the series (columns of the rows' values)
            series = zip(*map(_APPLIED_VALUES, msgs))
            for (quantity, _), values in zip(self._APPLIED_SERIES, series):
                self._bseries(bid, quantity, weeks, walls, values)
            # what the plan forecast for the period, beside the actual demand (absent in older logs)
            fc = [(w, t, x.forecast_gj) for w, t, x in zip(weeks, walls, msgs) if x.forecast_gj is not None]
            if fc:
                self._bseries(bid, "forecast_gj", [r[0] for r in fc], [r[1] for r in fc], [r[2] for r in fc])
            # the period's peak hours (standard-profile demand; absent in older logs and other models)
            for quantity in ("heat_peak_gj_per_h", "cool_peak_gj_per_h"):
                pk = [(w, t, getattr(x, quantity)) for w, t, x in zip(weeks, walls, msgs)]
                pk = [r for r in pk if r[2] is not None]
                if pk:
                    self._bseries(bid, quantity, [r[0] for r in pk], [r[1] for r in pk], [r[2] for r in pk])
            # the area's outdoor temperature: one value per period, from the first building that carries it
            for x in msgs:
                if x.outdoor_temp_c is not None and x.period not in self._outdoor_periods:
                    self._outdoor_periods.add(x.period)
                    self._kscalar("kpi/outdoor_temp_c", "outdoor temperature [°C]", x, x.outdoor_temp_c)
            mode_path = f"buildings/{bid}/mode"
            if mode_path not in self._styled:
                self._styled.add(mode_path)
                if self._mode_style is None:  # made once: the same for every building
                    self._mode_style = self.rr.StateConfiguration(values=list(MODE_STATES), colors=list(MODE_COLORS))
                self.rec.log(mode_path, self._mode_style, static=True)
            self._extend(self._col(mode_path, "state"), weeks, walls, [building_mode(x.s_h, x.s_n) for x in msgs])
            self._extend(
                self._col(f"buildings/{bid}/solver_status", "state"),
                weeks,
                walls,
                [x.status + " (local only)" if x.local_only else x.status for x in msgs],
            )
            # what each extracting well drew, per well (a well appears once it extracts)
            drawn: dict[str, tuple[str, list[int], list[int], list[float]]] = {}
            for x in msgs:
                for w in x.wells:
                    if w.extract_temp_c is None:
                        continue
                    got = drawn.get(w.well_id)
                    if got is None:
                        got = drawn[w.well_id] = (w.kind, [], [], [])
                    got[1].append(x.period)
                    got[2].append(x.wall_time_ns)
                    got[3].append(w.extract_temp_c)
            for wid, (kind, k, t, temps) in drawn.items():
                self._well_series(bid, wid, kind, "extract_temp_c", k, t, temps)
        pending, pending_wall, f = self._ghg_pending, self._ghg_pending_wall, self.ghg
        for x in batch:
            ates_kg, reference_kg = ghg_kg(x.demand_gj, x.backup_gj, x.electricity_gj, f)
            acc = pending[x.period]
            acc[0] += reference_kg
            acc[1] += ates_kg
            if x.wall_time_ns > pending_wall.get(x.period, 0):
                pending_wall[x.period] = x.wall_time_ns

    def _drain(self) -> None:
        """Map the queued messages (in arrival order within each type), then the periods they complete."""
        for kind, pending in self._pending.items():
            if pending:
                self._pending[kind] = []
                _BATCH_HANDLERS[kind](self, pending)
        if self._ghg_pending:
            self._emit_ghg(before=self._latest_period)

    def _emit_ghg(self, before: int | None) -> None:
        """GHG KPIs of every accumulated period before ``before`` (all of them with ``None``)."""
        if before is None:
            self._drain()
        for period in sorted(self._ghg_pending):
            if before is not None and period >= before:
                break
            ref_kg, ates_kg = self._ghg_pending.pop(period)
            wall = self._ghg_pending_wall.pop(period)
            self._ghg_ref_total_kg += ref_kg
            self._ghg_ates_total_kg += ates_kg
            saved = self._ghg_ref_total_kg - self._ghg_ates_total_kg
            stamp = _Stamp(period, wall)
            self._kscalar("kpi/ghg_saved_t", "GHG saved [t CO2]", stamp, saved / 1000.0)
            self._kscalar("kpi/ghg_reference_t", "reference GHG [t CO2]", stamp, self._ghg_ref_total_kg / 1000.0)
            if self._ghg_ref_total_kg > 0:
                self._kscalar(
                    "kpi/ghg_reduction_pct", "GHG reduction [%]", stamp, 100.0 * saved / self._ghg_ref_total_kg
                )

    #: per-well series from the aquifer: entity quantity, WellState attribute
    _WELL_SERIES = (
        ("well_temp_c", "temp_c"),
        ("thermal_radius_m", "thermal_radius_m"),
        ("recovery_efficiency", "recovery_efficiency"),
        ("recovery_efficiency_year", "recovery_efficiency_year"),
    )

    def _well_series(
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
        inst = self._well_index.get((bid, wid))
        if inst is None:
            inst = self._add_well(bid, wid, kind)
        self._multi_of(f"wells/{quantity}", "wells").put(inst, weeks, walls, values)
        self._buffered += len(weeks)

    def _add_well(self, bid: str, wid: str, kind: str) -> int:
        """The instance of a new well in the per-well series."""
        self._building(bid)
        inst = self._well_index[(bid, wid)] = len(self.wells)
        self.wells.append((bid, wid, kind))
        self._blueprint_dirty = True  # the per-well views show the selected buildings' wells
        return inst

    def _built_wells(self, state: m.AquiferState) -> list[Any]:
        """The state's wells, each once (a well id listed twice is drawn once, with a warning)."""
        seen: set[str] = set()
        out = []
        for w in state.wells:
            if w.well_id in seen:
                if w.well_id not in self._duplicate_wells_warned:
                    self._duplicate_wells_warned.add(w.well_id)
                    log.warning(
                        "AquiferState of period %d lists well %s more than once; drawn once", state.period, w.well_id
                    )
                continue
            seen.add(w.well_id)
            out.append(w)
        return out

    def _on_aquifer_states(self, batch: list[m.AquiferState]) -> None:
        weeks, walls = list(map(_PERIOD, batch)), list(map(_WALL, batch))
        built = [self._built_wells(x) for x in batch]
        for path, name, values in (
            ("kpi/active_wells", "active wells", [len(w) for w in built]),
            ("kpi/pumping_wells", "pumping wells", [sum(1 for w in ws if w.flow_m3_per_h != 0.0) for ws in built]),
            ("kpi/subsurface_use_fraction", "subsurface use [-]", [x.subsurface_use_fraction for x in batch]),
            ("aquifer/max_interaction_k", "max interaction ΔT [K]", [x.max_interaction_disturbance_k for x in batch]),
            ("aquifer/energy_balance_error", "energy balance error", [x.energy_balance_error for x in batch]),
            ("aquifer/step_ms", "aquifer step [ms]", [x.step_ms for x in batch]),
        ):
            self._extend(self._series(path, name), weeks, walls, values)
        per_state = [
            (x.period, x.wall_time_ns, [w.recovery_efficiency for w in ws if w.recovery_efficiency is not None])
            for x, ws in zip(batch, built)
        ]
        effs = [(k, t, float(np.mean(e))) for k, t, e in per_state if e]
        if effs:
            self._extend(
                self._series("kpi/mean_recovery_efficiency", "mean recovery efficiency"),
                [e[0] for e in effs],
                [e[1] for e in effs],
                [e[2] for e in effs],
            )
        # per well and per building system: their rows over the batch, (well or building) -> [(stamp, state)]
        rows: dict[tuple[str, str], list[tuple[int, int, Any]]] = {}
        systems: dict[str, list[tuple[int, int, Any]]] = {}
        for x, ws in zip(batch, built):
            for w in ws:
                rows.setdefault((w.building_id, w.well_id), []).append((x.period, x.wall_time_ns, w))
            for sys_ in getattr(x, "systems", None) or ():
                systems.setdefault(sys_.building_id, []).append((x.period, x.wall_time_ns, sys_))
        for (bid, wid), got in rows.items():
            kind = got[0][2].kind
            for quantity, attr in self._WELL_SERIES:
                picked = [(k, t, getattr(w, attr, None)) for k, t, w in got]
                picked = [p for p in picked if p[2] is not None]  # efficiencies: once a cycle is complete
                if picked:
                    self._well_series(
                        bid, wid, kind, quantity, [p[0] for p in picked], [p[1] for p in picked], [p[2] for p in picked]
                    )
        for bid, got in systems.items():
            for attr in ("recovery_efficiency", "recovery_efficiency_year"):
                picked = [(k, t, getattr(sys_, attr)) for k, t, sys_ in got if getattr(sys_, attr) is not None]
                if picked:
                    self._bseries(
                        bid, f"system_{attr}", [p[0] for p in picked], [p[1] for p in picked], [p[2] for p in picked]
                    )
        for x, ws in zip(batch, built):
            self._map_wells(x, ws)

    def _map_wells(self, x: m.AquiferState, wells: list[Any]) -> None:
        """The built wells on the map at ``x``'s period: a well is drawn from the state that first lists it.

        Points (R_th from stored volume) go in every period; labels and spacing
        rings only when the set of wells changes (wells do not move). A period
        before any well is built draws nothing.
        """
        rr = self.rr
        if not wells and self._well_set_key is None:
            return
        self._map()
        xy = [(w.x_m, w.y_m) for w in wells]
        colors = [WARM_RGBA if w.kind == "warm" else COLD_RGBA for w in wells]
        labels = [well_label(w.building_id, w.well_id) for w in wells]
        self._row(
            "aquifer/map/wells",
            x,
            rr.Points2D,
            lambda: rr.Points2D.from_fields(show_labels=False, draw_order=30.0),
            positions=xy,
            radii=[max(w.thermal_radius_m, 1.0) for w in wells],
            colors=colors,
            labels=labels,
        )
        reach = [max(w.thermal_radius_field_m, 0.0) for w in wells]
        self._row(
            "aquifer/map/reach",
            x,
            rr.Ellipses2D,
            lambda: rr.Ellipses2D.from_fields(draw_order=31.0),
            centers=xy,
            half_sizes=[(r, r) for r in reach],
            colors=[c[:3] for c in colors],
        )
        key = tuple((w.well_id, w.x_m, w.y_m) for w in wells)
        if key == self._well_set_key:
            return
        self._well_set_key = key
        self._row(
            "aquifer/map/well_labels",
            x,
            rr.Points2D,
            lambda: rr.Points2D.from_fields(show_labels=True, draw_order=40.0),
            positions=xy,
            radii=[0.5] * len(xy),
            colors=[LABEL_RGB] * len(xy),
            labels=labels,
        )
        self._map_rings(x, wells)

    def _ring_base_m(self, well_id: str) -> float | None:
        """The R_th a well's spacing rings are stated in: its granted design radius, else the scenario's."""
        return self._design_radius_m.get(well_id, self.layout.design_radius_m)

    def _map_rings(self, x: m.AquiferState, wells: list[Any]) -> None:
        """Spacing rings of the policy around each built well (none when d or R_th is unknown)."""
        rr = self.rr
        lay = self.layout
        for path, factor, same, alpha, line_pt in (
            ("aquifer/map/spacing_opposite", lay.spacing_factor, False, RING_ALPHA, RING_LINE_PT),
            ("aquifer/map/spacing_same", lay.same_kind_factor, True, SAME_RING_ALPHA, SAME_RING_LINE_PT),
        ):
            if factor is None:
                continue
            centers, sizes, colors = [], [], []
            for w in wells:
                base = self._ring_base_m(w.well_id)
                if base is None or not base > 0:
                    continue
                warm_ring = (w.kind == "warm") == same  # opposite rule: the other kind's colour
                centers.append((w.x_m, w.y_m))
                sizes.append((factor * base, factor * base))
                colors.append((*(WARM_RGBA if warm_ring else COLD_RGBA)[:3], alpha))
            if not centers and path not in self._rows:
                continue
            self._row(
                path,
                x,
                rr.Ellipses2D,
                lambda line_pt=line_pt: rr.Ellipses2D.from_fields(
                    line_radii=rr.components.Radius.ui_points(line_pt), draw_order=20.0
                ),
                centers=centers,
                half_sizes=sizes,
                colors=colors,
            )

    def _on_fields(self, batch: list[m.AquiferField]) -> None:
        rr = self.rr
        self._map()
        maxima, minima = [], []
        for msg in batch:
            arr = msg.to_array()
            x0, x1, y0, y1 = msg.extent_m
            geometry = (tuple(msg.extent_m), msg.nx, msg.ny)
            if geometry != self._field_geometry:  # the placement holds until the grid changes
                # Row 0 of the array is at y_min; image pixel (c, r) spans [c, c+1] x [r, r+1],
                # so translation + scale put cell centres at their world coordinates.
                dx, dy = (x1 - x0) / msg.nx, (y1 - y0) / msg.ny
                self._log_now("aquifer/map/field", msg, rr.Transform3D(translation=[x0, y0, 0.0], scale=[dx, dy, 1.0]))
                self._field_geometry = geometry
            self._images.append(
                (msg.period, msg.wall_time_ns, diverging_rgb(arr, self.field_scale_k).tobytes(), msg.nx, msg.ny)
            )
            self._buffered += _IMAGE_ROWS
            maxima.append(float(arr.max()))
            minima.append(float(arr.min()))
            if not self._legend_done or self.field_extent_m != msg.extent_m:
                self._log_legend(msg.extent_m)
            x0, x1, y0, y1 = msg.extent_m
            self.field_extent_m = (x0, x1, y0, y1)
        weeks, walls = list(map(_PERIOD, batch)), list(map(_WALL, batch))
        self._extend(self._series("aquifer/delta_t_max_k", "max ΔT [K]"), weeks, walls, maxima)
        self._extend(self._series("aquifer/delta_t_min_k", "min ΔT [K]"), weeks, walls, minima)

    def _send_images(self) -> None:
        """The buffered field images, in one column per image size."""
        rr = self.rr
        if "aquifer/map/field" not in self.entities:
            self.entities.add("aquifer/map/field")
            self.rec.log("aquifer/map/field", rr.Image.from_fields(draw_order=0.0), static=True)
        by_size: dict[tuple[int, int], list[tuple[int, int, bytes]]] = {}
        for week, wall, rgb, nx, ny in self._images:
            by_size.setdefault((nx, ny), []).append((week, wall, rgb))
        self._images = []
        for (nx, ny), rows in by_size.items():
            weeks, walls, buffers = zip(*rows)
            fmt = rr.components.ImageFormat(width=nx, height=ny, color_model="RGB", channel_datatype="U8")
            self.rec.send_columns(
                "aquifer/map/field",
                indexes=_time_columns(weeks, walls),
                columns=rr.Image.columns(buffer=list(buffers), format=[fmt] * len(buffers)),
            )

    def _log_legend(self, extent_m: tuple[float, float, float, float]) -> None:
        rr = self.rr
        x0, x1, y0, y1 = extent_m
        width, height = x1 - x0, y1 - y0
        bar_x0 = x1 + 0.04 * width
        bar_w = 0.04 * width
        # World y points north (the map is flipped, see _map): row 0 of the bar, at y0, is −scale.
        values = np.linspace(-self.field_scale_k, self.field_scale_k, LUT_SIZE, dtype=np.float32)
        bar = diverging_rgb(values.reshape(-1, 1), self.field_scale_k)
        self.rec.log(
            "aquifer/map/legend",
            rr.Image(bar, draw_order=1.0),
            rr.Transform3D(translation=[bar_x0, y0, 0.0], scale=[bar_w, height / LUT_SIZE, 1.0]),
            static=True,
        )
        ticks = np.linspace(self.field_scale_k, -self.field_scale_k, 5)
        ys = y0 + (ticks + self.field_scale_k) / (2 * self.field_scale_k) * height
        self.rec.log(
            "aquifer/map/legend_labels",
            rr.Points2D(
                [(bar_x0 + bar_w * 2.2, y) for y in ys],
                radii=[0.002 * width] * len(ys),
                colors=[LABEL_RGB] * len(ys),
                labels=[f"{t:+.1f} K" for t in ticks],
                show_labels=True,
                draw_order=2.0,
            ),
            static=True,
        )
        self.entities.update(("aquifer/map/legend", "aquifer/map/legend_labels"))
        self._legend_done = True

    def _on_notice(self, msg: m.Notice) -> None:
        self._text("log/notices", msg, f"[{msg.sender}] {msg.text}", NOTICE_LEVELS.get(msg.level, "INFO"))

    def _on_permit_request(self, msg: m.PermitRequest) -> None:
        self._building(msg.agent_id)
        text = (
            f"{msg.agent_id} request {msg.request_no}: a doublet of {msg.design_volume_m3:.0f} m³ per well and season"
        )
        sites = [f"{kind} {_xy(xy)}" for kind, xy in (("warm", msg.warm_xy_m), ("cold", msg.cold_xy_m)) if xy]
        text += f" at {', '.join(sites)}" if sites else " on its plot"
        self._text("log/permits", msg, text)

    def _on_permit_reply(self, msg: m.PermitReply) -> None:
        self._building(msg.agent_id)
        no = f"request {msg.request_no}" if msg.request_no >= 0 else "request"
        if msg.granted:
            wells = [
                f"{wid or kind} at {_xy(xy)}" if xy else (wid or kind)
                for kind, wid, xy in (
                    ("warm", msg.warm_well_id, msg.warm_xy_m),
                    ("cold", msg.cold_well_id, msg.cold_xy_m),
                )
            ]
            text = f"{msg.agent_id} {no} granted: {', '.join(wells)}"
            if msg.thermal_radius_m > 0:
                text += f", R_th {msg.thermal_radius_m:.0f} m"
                for wid in (msg.warm_well_id, msg.cold_well_id):
                    if wid:
                        self._design_radius_m[wid] = msg.thermal_radius_m
            text += f", pumps from period {msg.active_from_period}"
            level = "INFO"
        else:
            text = f"{msg.agent_id} {no} denied: {msg.reason or 'no reason given'}"
            level = "WARN"
        if msg.sites_tried:
            text += f" ({msg.sites_tried} site{'s' if msg.sites_tried != 1 else ''} tried)"
        self._text("log/permits", msg, text, level)

    def _on_interaction(self, msg: m.InteractionReply) -> None:
        g = np.asarray(msg.g_k_per_gj, dtype=np.float64)  # the nonzero coefficients (the rest are exactly 0)
        peak = float(np.abs(g).max()) if g.size else 0.0
        self._text(
            "log/run",
            msg,
            f"interaction coefficients for {len(msg.well_ids)} wells ({g.size} nonzero), max |G| {peak:.3g} K/GJ",
        )

    def _on_run_end(self, msg: m.RunEnd) -> None:
        self._text("log/run", msg, f"run ended after {msg.periods_completed} periods: {msg.reason}")


def _xy(xy: tuple[float, float]) -> str:
    return f"({xy[0]:.0f}, {xy[1]:.0f}) m"


@dataclass(frozen=True)
class _Stamp:
    """The time of a derived value (a KPI computed over a period)."""

    period: int
    wall_time_ns: int


#: How many of the tightest coupling constraints are shown.
_TIGHTEST = 5


def _ordinal(n: int) -> str:
    return {1: "tightest", 2: "2nd", 3: "3rd"}.get(n, f"{n}th")


def _utilisation(c: m.ConstraintReport) -> float:
    """|value| / limit (1 = at the limit); the energy balance is two-sided, its value signed."""
    return abs(c.value) / c.limit if c.limit > 0.0 else abs(c.value)


#: message TYPE -> handler (by name, so replay's field-subset models of
#: Plan and Round take the same path as the full messages).
_HANDLERS: dict[str, Callable[[GridViews, Any], None]] = {
    "Clock": GridViews._on_clock,
    "Round": GridViews._on_round,
    "Decision": GridViews._on_decision,
    "Notice": GridViews._on_notice,
    "PermitRequest": GridViews._on_permit_request,
    "PermitReply": GridViews._on_permit_reply,
    "InteractionReply": GridViews._on_interaction,
    "RunEnd": GridViews._on_run_end,
}


#: message TYPE -> handler of a batch of them (queued by ``log``, mapped on ``_drain``)
_BATCH_HANDLERS: dict[str, Callable[[GridViews, list[Any]], None]] = {
    "Plan": GridViews._on_plans,
    "Applied": GridViews._on_applied,
    "AquiferState": GridViews._on_aquifer_states,
    "AquiferField": GridViews._on_fields,
}

#: What one buffered field image counts for against ``max_buffered_rows``.
_IMAGE_ROWS = 100


class _TimeIndex:
    """An index column for ``send_columns`` (Rerun's ``TimeColumnLike`` interface) from a ready Arrow array."""

    __slots__ = ("name", "array")

    def __init__(self, name: str, array: Any) -> None:
        self.name = name
        self.array = array

    def timeline_name(self) -> str:
        return self.name

    def as_arrow_array(self) -> Any:
        return self.array


class _ArrowBatch:
    """A component batch (Rerun's ``ComponentBatchLike``) from a ready Arrow array."""

    __slots__ = ("array",)

    def __init__(self, array: Any) -> None:
        self.array = array

    def as_arrow_array(self) -> Any:
        return self.array


class _ArrowColumn:
    """A component column (Rerun's ``ComponentColumn`` interface) from a ready Arrow list array."""

    __slots__ = ("descriptor", "array")

    def __init__(self, descriptor: Any, array: Any) -> None:
        self.descriptor = descriptor
        self.array = array

    def component_descriptor(self) -> Any:
        return self.descriptor

    def as_arrow_array(self) -> Any:
        return self.array


def _unit_column(descriptor: Any, values: Any, n: int) -> _ArrowColumn:
    """A component column of one value per row from a ready Arrow array.

    ``rr.ComponentColumn`` and the archetypes' ``columns()`` make the same
    list array (a test compares the recordings) at several times the cost
    per entity: their converters, and the offsets rebuilt for every column.
    """
    import pyarrow as pa

    return _ArrowColumn(descriptor, pa.ListArray.from_arrays(_unit_offsets(n), values))


@functools.lru_cache(maxsize=256)
def _unit_offsets(n: int) -> Any:
    """``0, 1, ..., n`` as an Arrow int32 array (the offsets of a column of ``n`` one-value rows)."""
    import pyarrow as pa

    return pa.array(np.arange(n + 1, dtype=np.int32))


def _series_style(rr: Any, names: str | list[str], colors: Any = None) -> list[Any]:
    """``rr.SeriesLines(names=names, colors=colors)`` as ready component batches.

    The same Arrow arrays the archetype makes (a test compares the
    recordings), without its converters. ``names``: one series' name, or
    one per instance; ``colors``: one RGB(A) tuple, one per instance, or ``None``.
    """
    import pyarrow as pa

    if isinstance(names, str):
        names, colors = [names], None if colors is None else [colors]
    batches = [rr.DescribedComponentBatch(_ArrowBatch(pa.array(names, pa.utf8())), rr.SeriesLines.descriptor_names())]
    if colors is not None:
        packed = []
        for r, g, b, *alpha in colors:
            packed.append((int(r) << 24) | (int(g) << 16) | (int(b) << 8) | (int(alpha[0]) if alpha else 255))
        batches.append(
            rr.DescribedComponentBatch(_ArrowBatch(pa.array(packed, pa.uint32())), rr.SeriesLines.descriptor_colors())
        )
    return batches


def _time_columns(weeks: Sequence[int], walls: Sequence[int]) -> list[Any]:
    """The ``week`` and ``wall_time`` index columns of buffered rows."""
    import pyarrow as pa

    return [
        _TimeIndex(TIMELINE_WEEK, pa.array(np.array(weeks, dtype=np.int64), pa.int64())),
        _TimeIndex(TIMELINE_WALL, pa.array(np.array(walls, dtype=np.int64), pa.timestamp("ns"))),
    ]


def _packed(name: str, values: list[Any]) -> Any:
    """A list of equal-length tuples (positions, sizes, colours) as one 2-D array (fast to hand to Rerun)."""
    if not values or not isinstance(values[0], tuple):
        return values
    width = len(values[0])
    dtype = np.uint8 if name == "colors" else np.float32  # float colours would be read as 0..1
    if len(set(map(len, values))) != 1:  # tuples of mixed lengths: let Rerun convert them
        return values
    return np.fromiter(itertools.chain.from_iterable(values), dtype=dtype, count=width * len(values)).reshape(-1, width)


_PERIOD = operator.attrgetter("period")
#: an Applied's values of GridViews._APPLIED_SERIES, in that order
_APPLIED_VALUES = operator.attrgetter(*(attr for _, attr in GridViews._APPLIED_SERIES))
_WALL = operator.attrgetter("wall_time_ns")


def _by_key(batch: list[Any], attr: str) -> dict[str, list[Any]]:
    """The messages of ``batch`` grouped by one attribute, in order of first appearance."""
    groups: dict[str, list[Any]] = {}
    for x in batch:
        key = getattr(x, attr)
        got = groups.get(key)
        if got is None:
            got = groups[key] = []
        got.append(x)
    return groups
