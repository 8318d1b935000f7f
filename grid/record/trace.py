"""The messages of a run the KPIs and the end figures are computed from, by period.

:func:`read_trace` makes one pass over a run's MCAP and keeps the ``Applied``,
``Decision``, ``Clock``, ``RunEnd``, ``AquiferState`` and ``PermitReply``
messages in a :class:`Trace`; :mod:`grid.record.kpis`, :mod:`grid.record.city`
and :mod:`grid.record.rules` read only the trace.
"""

from __future__ import annotations

import bisect
import collections
from dataclasses import dataclass, field
from pathlib import Path

from grid.errors import MessageError
from grid.protocol import messages as m
from grid.record.mcap_reader import iter_messages

#: the schemas a trace keeps (every other message is skipped before decoding)
TRACE_SCHEMAS = ("Applied", "Decision", "Clock", "RunEnd", "AquiferState", "PermitReply")


def _applied_lists() -> dict[int, list[m.Applied]]:
    return collections.defaultdict(list)


def _reply_lists() -> dict[int, list[m.PermitReply]]:
    return collections.defaultdict(list)


@dataclass
class Trace:
    """The messages of a run the KPIs are computed from, by period (one pass over the MCAP)."""

    #: period -> its Applied in building order, not the log's: the figures sum floats over them,
    #: and sums in arrival order differ between runs in the last bit
    applied: dict[int, list[m.Applied]] = field(default_factory=_applied_lists)
    decisions: dict[int, m.Decision] = field(default_factory=dict)
    states: dict[int, m.AquiferState] = field(default_factory=dict)
    replies: dict[int, list[m.PermitReply]] = field(default_factory=_reply_lists)
    #: period -> the wall time of its Clock [ns]
    clocks: dict[int, int] = field(default_factory=dict)
    #: the wall time of the RunEnd [ns] (None: the run did not end cleanly)
    end_ns: int | None = None


def add_message(t: Trace, msg: m.Message) -> None:
    """File one decoded message into the trace (messages of other kinds are ignored)."""
    if isinstance(msg, m.Applied):
        bisect.insort(t.applied[msg.period], msg, key=lambda a: a.agent_id)
    elif isinstance(msg, m.Decision):
        t.decisions[msg.period] = msg
    elif isinstance(msg, m.Clock):
        t.clocks[msg.period] = msg.wall_time_ns
    elif isinstance(msg, m.RunEnd):
        t.end_ns = msg.wall_time_ns
    elif isinstance(msg, m.AquiferState):
        t.states[msg.period] = msg
    elif isinstance(msg, m.PermitReply):
        t.replies[msg.period].append(msg)


def read_trace(mcap_path: str | Path) -> Trace:
    """The Applied, Decision, Clock, RunEnd, AquiferState and PermitReply messages of a trace."""
    t = Trace()
    for _topic, schema, _log_time, _publish_time, data in iter_messages(mcap_path):
        if schema not in TRACE_SCHEMAS:
            continue
        try:
            msg = m.decode(data)
        except MessageError:
            continue
        add_message(t, msg)
    return t
