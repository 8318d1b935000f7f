"""Put an MCAP log back onto Zenoh, under a new run id (``grid replay --republish``).

Files are read with the platform's one MCAP reader
(:mod:`grid.record.mcap_reader`): in file order, a truncated file as far as
it is readable. Replaying into Rerun is :mod:`grid.viewer.replay`.

``zenoh`` is imported only when the bus is opened (:mod:`grid.runtime.bus`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from grid.errors import MessageError
from grid.protocol import messages as m
from grid.record.mcap_reader import ReadStatus, decode_raw, read_run, run_segments
from grid.runtime.bus import open_bus


@dataclass
class RepublishResult:
    messages: int = 0
    invalid_unchanged: int = 0
    seconds: float = 0.0
    run_id: str = ""
    source_run_id: str = ""
    status: ReadStatus | None = None


def new_run_id(old: str) -> str:
    """A fresh run id derived from ``old`` (fits the message id pattern)."""
    return f"{old[:40]}-replay-{time.strftime('%Y%m%d-%H%M%S')}"


def rekey(topic: str, new_run_id: str) -> str:
    """``ates/<old>/rest`` -> ``ates/<new>/rest`` (other topics unchanged)."""
    parts = topic.split("/", 2)
    if len(parts) == 3 and parts[0] == m.KEY_ROOT:
        return f"{m.KEY_ROOT}/{new_run_id}/{parts[2]}"
    return topic


def republish(
    path: Path | str,
    *,
    connect: list[str],
    run_id: str | None = None,
    speed: float = 1.0,
    zenoh_config: str | None = None,
    sleep: Callable[[float], None] = time.sleep,
) -> RepublishResult:
    """Put the recorded messages back on Zenoh under a new run id.

    A client session to ``connect`` (a router; :mod:`grid.runtime.bus`). Order is the
    file's order; the gaps between ``log_time`` stamps are kept, divided by
    ``speed`` (``speed <= 0`` or infinite: as fast as possible). Every
    message's ``run_id`` field is rewritten with its key; a record that fails
    validation is republished byte for byte under the new key.
    """
    segs = run_segments(path)  # a file, or a run folder's segments read as one
    status = ReadStatus(segs[0])
    result = RepublishResult(status=status)
    paced = 0 < speed < float("inf")
    first_log_ns: int | None = None
    bus = open_bus(connect, "replay", zenoh_config)
    t_start = time.perf_counter()
    try:
        for raw in read_run(segs, status):
            try:
                msg = decode_raw(raw)
            except MessageError:
                msg = None
            if not result.run_id:
                parts = raw.topic.split("/")
                result.source_run_id = msg.run_id if msg is not None else (parts[1] if len(parts) > 1 else "")
                result.run_id = run_id or new_run_id(result.source_run_id or "run")
            if msg is not None:
                payload = msg.model_copy(update={"run_id": result.run_id}).to_bytes()
            else:
                payload = raw.data
                result.invalid_unchanged += 1
            if paced:
                if first_log_ns is None:
                    first_log_ns = raw.log_time_ns
                wait = (raw.log_time_ns - first_log_ns) / 1e9 / speed - (time.perf_counter() - t_start)
                if wait > 0:
                    sleep(wait)
            bus.publish_raw(rekey(raw.topic, result.run_id), payload)
            result.messages += 1
    finally:
        bus.close()  # flushes first: nothing still queued is dropped (grid.runtime.bus)
    result.seconds = time.perf_counter() - t_start
    return result
