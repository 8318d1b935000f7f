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

Each panel maps its messages in a module of its own
(:mod:`grid.viewer.coordinator_panel`, :mod:`grid.viewer.building_panel`,
:mod:`grid.viewer.aquifer_panel`, :mod:`grid.viewer.map_panel`, the text
lines of :mod:`grid.viewer.log_texts`) into one shared
:class:`grid.viewer.buffers.RecordingBuffer`; :class:`GridViews` routes the
messages to them and decides when to send.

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

import logging
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from grid.errors import ConfigError
from grid.ghg import GhgFactors
from grid.protocol import messages as m
from grid.viewer import log_texts
from grid.viewer.aquifer_panel import AquiferPanel
from grid.viewer.blueprint import default_blueprint
from grid.viewer.buffers import RecordingBuffer
from grid.viewer.building_panel import BuildingPanel
from grid.viewer.colours import DEFAULT_FIELD_SCALE_K
from grid.viewer.coordinator_panel import CoordinatorPanel
from grid.viewer.layout import RunLayout
from grid.viewer.map_panel import MapPanel

if TYPE_CHECKING:  # pragma: no cover
    import rerun as rr

log = logging.getLogger(__name__)


def _rr() -> Any:
    import rerun

    return rerun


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
        #: what waits for ``send_columns``, shared by the panels
        self.buf = RecordingBuffer(self.rr, recording)
        self.coordinator = CoordinatorPanel(self.buf)
        self.building_panel = BuildingPanel(self.buf, ghg)
        self.map = MapPanel(self.buf, layout, self.field_scale_k)
        self.aquifer = AquiferPanel(self.buf, self.map)
        self.counts: dict[str, int] = defaultdict(int)
        self._last_flush = time.monotonic()
        #: message TYPE -> handler (by name, so replay's field-subset models of
        #: Plan and Round take the same path as the full messages).
        self._handlers: dict[str, Callable[[Any], None]] = {
            "Clock": self._on_clock,
            "Round": self.coordinator.on_round,
            "Decision": self.coordinator.on_decision,
            "Notice": self._on_notice,
            "PermitRequest": self._on_permit_request,
            "PermitReply": self._on_permit_reply,
            "InteractionReply": self._on_interaction,
            "RunEnd": self._on_run_end,
        }
        #: message TYPE -> handler of a batch of them (queued by ``log``, mapped on ``_drain``)
        self._batch_handlers: dict[str, Callable[[list[Any]], None]] = {
            "Plan": self.building_panel.on_plans,
            "Applied": self.building_panel.on_applied,
            "AquiferState": self.aquifer.on_states,
            "AquiferField": self.map.on_fields,
        }
        # messages of the bulk types wait here and are mapped in batches (_drain)
        self._pending: dict[str, list[Any]] = {name: [] for name in self._batch_handlers}
        self._latest_period = -1
        recording.set_log_time_enabled(False)
        recording.set_log_tick_enabled(False)

    @property
    def entities(self) -> set[str]:
        """Every entity path logged so far."""
        return self.buf.entities

    @property
    def buildings(self) -> list[str]:
        """The buildings seen, in instance order."""
        return self.buf.buildings

    @property
    def wells(self) -> list[tuple[str, str, str]]:
        """The wells of the per-well series, in instance order: (building, well id, kind)."""
        return self.buf.wells

    @property
    def field_extent_m(self) -> tuple[float, float, float, float] | None:
        """The extent of the latest ΔT field (None before the first)."""
        return self.map.field_extent_m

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
            self.buf.n_buffered += 1
            self._register(kind, msg)
        else:
            handler = self._handlers.get(kind)
            if handler is not None:
                handler(msg)
        if self.flush_interval_s is not None and time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()
        elif self.buf.n_buffered >= self.max_buffered_rows:
            self.flush()

    def _register(self, kind: str, msg: Any) -> None:
        """Give a queued message's wells their instances now, in message order.

        The wells of the per-well series are numbered in the order they appear
        in the messages, whatever batches the messages are mapped in (the live
        view flushes every few seconds). Buildings are numbered as before: as
        the Clock, the permits and the mapped messages name them.
        """
        index, add = self.buf.well_index, self.buf.add_well
        if kind == "Applied":
            bid = msg.agent_id
            for w in msg.wells:
                if w.extract_temp_c is not None and (bid, w.well_id) not in index:
                    add(bid, w.well_id, w.kind)
        elif kind == "AquiferState":
            for w in msg.wells:
                if (w.building_id, w.well_id) not in index:
                    add(w.building_id, w.well_id, w.kind)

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
        self._drain()
        buf = self.buf
        buf.send_columns()
        buf.send_multi(None if final else self._latest_period)
        self.map.send_images()
        buf.n_buffered = 0
        self._last_flush = time.monotonic()
        if buf.blueprint_dirty and self._send_bp:
            self.rec.send_blueprint(
                default_blueprint(buf.buildings, [bid for bid, _, _ in buf.wells]),
                make_active=True,
                make_default=True,
            )
            buf.blueprint_dirty = False

    def buffered_series(self, path: str, name: str) -> list[tuple[int, Any]]:
        """``(week, value)`` of the instance named ``name`` (a building, a well's label) of ``path`` not yet sent."""
        self._drain()
        return self.buf.buffered_series(path, name)

    def buffered(self, path: str) -> list[tuple[int, Any]]:
        """``(week, value)`` rows of ``path`` not yet flushed (inspection and tests)."""
        self._drain()
        return self.buf.buffered(path)

    def close(self) -> None:
        """Emit the last KPIs, flush everything, and flush the recording's sinks."""
        self._emit_ghg(before=None)
        self._flush(final=True)
        self.rec.flush()

    def _drain(self) -> None:
        """Map the queued messages (in arrival order within each type), then the periods they complete."""
        for kind, pending in self._pending.items():
            if pending:
                self._pending[kind] = []
                self._batch_handlers[kind](pending)
        if self.building_panel.ghg_pending:
            self._emit_ghg(before=self._latest_period)

    def _emit_ghg(self, before: int | None) -> None:
        """GHG KPIs of every accumulated period before ``before`` (all of them, the queue mapped first, with ``None``)."""
        if before is None:
            self._drain()
        self.building_panel.emit_ghg(before)

    # ------------------------------------------------------------------ the messages mapped one by one

    def _on_clock(self, msg: m.Clock) -> None:
        self.coordinator.on_clock(msg)
        self.map.on_clock(msg)

    def _on_notice(self, msg: m.Notice) -> None:
        self.buf.text("log/notices", msg, *log_texts.notice_text(msg))

    def _on_permit_request(self, msg: m.PermitRequest) -> None:
        self.buf.building(msg.agent_id)
        self.buf.text("log/permits", msg, *log_texts.permit_request_text(msg))

    def _on_permit_reply(self, msg: m.PermitReply) -> None:
        self.buf.building(msg.agent_id)
        self.map.grant(msg)
        self.buf.text("log/permits", msg, *log_texts.permit_reply_text(msg))

    def _on_interaction(self, msg: m.InteractionReply) -> None:
        self.buf.text("log/run", msg, *log_texts.interaction_text(msg))

    def _on_run_end(self, msg: m.RunEnd) -> None:
        self.buf.text("log/run", msg, *log_texts.run_end_text(msg))
