"""The recorder: every message of a run into one MCAP file.

``python -m grid.record.recorder --connect tcp/127.0.0.1:7447 --run-id RUN --out traffic.mcap``

It subscribes to the run's whole key space ``ates/<run_id>/**`` and writes
each message as it arrives. The MCAP convention (read by ``grid.viewer.replay`` /
``grid.record.inspect`` / the Rerun views — see ``docs/protocol.md``):

* one channel per key expression: topic = the full key
  (``ates/<run>/agents/b01/plan``), ``message_encoding = "json"``;
* one schema per message type: schema name = the message TYPE (``Plan``),
  encoding ``jsonschema``, data = :func:`grid.protocol.messages.json_schema_bytes`;
* ``log_time`` = receive time [ns since the epoch], ``publish_time`` = the
  message's ``wall_time_ns``, ``sequence`` = per-channel counter from 1;
* small chunks (128 KiB) and a flush at least every 2 s, so a killed recorder
  loses at most the open chunk; SIGINT/SIGTERM finish the file properly;
* a payload that fails validation (or is not the type its key carries) is
  not written as a message: it is counted per key in ``dropped_invalid``,
  kept as an MCAP attachment named ``invalid/<key>`` (media type
  ``application/octet-stream``) and logged;
* a sample larger than the bus's limit (:func:`grid.runtime.bus.max_payload_bytes`) is
  dropped before parsing: counted per key in ``dropped_oversize`` and kept as
  an attachment ``oversize/<key>`` holding only its size, the limit and the
  reason (JSON), never the payload;
* at the end, a metadata record ``ates.recorder`` holds ``run_id``,
  ``recorded`` and ``dropped_invalid`` (JSON strings, key -> count).

Segments: a recorder restarted by the launcher writes the next segment of
the run folder (``traffic.1.mcap``, ``traffic.2.mcap``, ...; see
:func:`grid.record.mcap_reader.run_segments`). Its subscriber is declared
with ``history`` (:mod:`grid.runtime.bus`: Zenoh's publisher cache), so at
start it receives what the publishers still hold of the messages sent while
no recorder ran; a message already in an earlier segment of the folder (same
key, same payload) is skipped and counted in ``duplicates_skipped``.

The recorder declares the liveliness token ``ates/<run>/recorder/alive`` only
after its subscriber is in place, so a coordinator that waits for it knows
nothing it publishes afterwards is missed. It stops by itself once the run's
``RunEnd`` was recorded, the coordinator's liveliness token is gone (a forged
``RunEnd`` does not end the recording of a running grid) and no message came
for ``--linger-s`` seconds.
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import logging
import queue
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Protocol

from grid.errors import BusError, GridError, MessageError
from grid.protocol import messages as m
from grid.record.mcap_reader import RECORDER_METADATA, read_mcap, run_segments, segment_index
from grid.runtime.bus import Bus, open_bus
from grid.runtime.logsetup import configure_logging
from grid.runtime.proc import StopFlag, add_common_args, connect_endpoints, watch_parent, write_stats

log = logging.getLogger("grid.record.recorder")

CHUNK_SIZE = 128 * 1024
FLUSH_EVERY_S = 2.0
METADATA_NAME = RECORDER_METADATA


if TYPE_CHECKING:  # mcap is imported when a log is written
    from mcap.writer import CompressionType


class McapWriter(Protocol):
    """The methods of ``mcap.writer.Writer`` a log calls (the library leaves some unannotated)."""

    def start(self, profile: str = ..., library: str = ...) -> None: ...

    def register_schema(self, name: str, encoding: str, data: bytes) -> int: ...

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int: ...

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None: ...

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = ...
    ) -> None: ...

    def add_metadata(self, name: str, data: dict[str, str]) -> None: ...

    def flush(self) -> None: ...

    def finish(self) -> None: ...


def _compression() -> CompressionType:
    from mcap.writer import CompressionType

    try:
        import zstandard  # noqa: F401

        return CompressionType.ZSTD
    except ImportError:  # pragma: no cover - depends on the environment
        return CompressionType.NONE


@dataclass(frozen=True)
class Oversize:
    """Stands for a sample the bus dropped before parsing (larger than its limit)."""

    size: int
    limit: int


@dataclass
class McapLog:
    """Writes messages with the platform's MCAP convention (see module doc)."""

    stream: IO[bytes]
    run_id: str
    chunk_size: int = CHUNK_SIZE
    recorded: collections.Counter[str] = field(default_factory=collections.Counter)
    dropped_invalid: collections.Counter[str] = field(default_factory=collections.Counter)
    dropped_oversize: collections.Counter[str] = field(default_factory=collections.Counter)
    invalid_reasons: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        from mcap.writer import Writer

        self.writer: McapWriter = Writer(self.stream, chunk_size=self.chunk_size, compression=_compression())
        self.writer.start(profile="", library="ates-grid recorder")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: collections.Counter[str] = collections.Counter()
        self._last_flush = time.monotonic()
        self._dirty = False
        self._finished = False

    def _channel(self, key: str, type_name: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            sid = self._schemas.get(type_name)
            if sid is None:
                sid = self.writer.register_schema(type_name, "jsonschema", m.json_schema_bytes(type_name))
                self._schemas[type_name] = sid
            cid = self.writer.register_channel(key, "json", sid)
            self._channels[key] = cid
        return cid

    def write_oversize(self, key: str, size: int, limit: int, recv_ns: int) -> None:
        """A sample the bus dropped before parsing: its size and the reason, never its payload."""
        self.dropped_oversize[key] += 1
        note = {
            "key": key,
            "size_bytes": int(size),
            "limit_bytes": int(limit),
            "reason": "payload larger than the limit; dropped before parsing",
        }
        self.writer.add_attachment(
            recv_ns, recv_ns, f"oversize/{key}", "application/json", json.dumps(note, sort_keys=True).encode()
        )
        self._dirty = True

    def write(self, key: str, payload: bytes | Oversize, recv_ns: int) -> bool:
        """Validate and write one message; False (and counted) when invalid."""
        if isinstance(payload, Oversize):
            self.write_oversize(key, payload.size, payload.limit, recv_ns)
            return False
        try:
            msg = m.decode_on_key(key, payload)
        except MessageError as exc:
            self.dropped_invalid[key] += 1
            if len(self.invalid_reasons) < 50:
                self.invalid_reasons.append(f"{key}: {exc}")
            log.warning("dropped invalid message on %s: %s", key, exc)
            self.writer.add_attachment(recv_ns, recv_ns, f"invalid/{key}", "application/octet-stream", bytes(payload))
            self._dirty = True
            return False
        cid = self._channel(key, msg.TYPE)
        self._sequence[key] += 1
        self.writer.add_message(
            cid, log_time=recv_ns, data=bytes(payload), publish_time=int(msg.wall_time_ns), sequence=self._sequence[key]
        )
        self.recorded[key] += 1
        self._dirty = True
        return True

    def maybe_flush(self) -> None:
        if self._dirty and time.monotonic() - self._last_flush >= FLUSH_EVERY_S:
            self.writer.flush()
            self._dirty = False
            self._last_flush = time.monotonic()

    def finish(self) -> None:
        if self._finished:
            return
        self._finished = True
        self.writer.add_metadata(
            METADATA_NAME,
            {
                "run_id": self.run_id,
                "recorded": json.dumps(dict(self.recorded), sort_keys=True),
                "dropped_invalid": json.dumps(dict(self.dropped_invalid), sort_keys=True),
                "dropped_oversize": json.dumps(dict(self.dropped_oversize), sort_keys=True),
            },
        )
        self.writer.finish()

    def stats(self) -> dict[str, Any]:
        return {
            "recorded": dict(self.recorded),
            "dropped_invalid": dict(self.dropped_invalid),
            "dropped_oversize": dict(self.dropped_oversize),
            "invalid_reasons": list(self.invalid_reasons),
            "messages": sum(self.recorded.values()),
        }


class Recorder:
    """Subscribes to a run and feeds an :class:`McapLog` from one thread."""

    def __init__(self, bus: Bus, run_id: str, out: Path, stats_file: str | None = None, linger_s: float = 1.5) -> None:
        self.bus = bus
        self.keys = m.Keys(run_id)
        self.out = Path(out)
        self.stats_file = stats_file
        self.linger_s = linger_s
        #: (receive time [ns], key, payload or the note of a dropped oversized one)
        self.inbox: queue.Queue[tuple[int, str, bytes | Oversize]] = queue.Queue()
        self.saw_end = False
        #: (key, payload digest) of every message in the earlier segments and in this one
        self.seen: set[tuple[str, bytes]] = set()
        self.duplicates_skipped = 0
        self.segment = segment_index(self.out) or 0
        #: the coordinator's liveliness token: a RunEnd ends the recording only once it is gone
        #: (a forged RunEnd while the coordinator runs on does not stop the recorder)
        self.coord_alive = False

    def _on_sample(self, key: str, payload: bytes) -> None:
        self.inbox.put((time.time_ns(), key, payload))

    def _on_coord(self, key: str, alive: bool) -> None:
        self.coord_alive = alive

    def _on_oversize(self, key: str, size: int) -> None:
        self.inbox.put((time.time_ns(), key, Oversize(size, self.bus.max_payload)))

    def _load_earlier_segments(self) -> None:
        """Remember the messages of the folder's earlier segments (a restarted recorder skips them)."""
        if self.segment == 0 or not self.out.parent.is_dir():
            return
        try:
            earlier = [p for p in run_segments(self.out.parent) if (segment_index(p) or 0) < self.segment]
        except GridError:
            return
        for seg in earlier:
            for raw in read_mcap(seg, warn=False):
                self.seen.add((raw.topic, _digest(raw.data)))
        log.info("segment %d: %d messages already in %d earlier segments", self.segment, len(self.seen), len(earlier))

    def _write(self, mlog: McapLog, key: str, payload: bytes | Oversize, recv_ns: int) -> None:
        if not isinstance(payload, Oversize):
            d = (key, _digest(payload))
            if d in self.seen:
                self.duplicates_skipped += 1
                return
            self.seen.add(d)
        mlog.write(key, payload, recv_ns)

    def run(self, stop: StopFlag) -> dict[str, Any]:
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self._load_earlier_segments()
        with open(self.out, "wb") as f:
            mlog = McapLog(f, self.keys.run_id)
            self.bus.subscribe(self.keys.all, self._on_sample, on_oversize=self._on_oversize, history=True)
            self.bus.subscribe_liveliness(self.keys.service_alive("coord"), self._on_coord)
            self.bus.declare_token(self.keys.service_alive("recorder"))
            log.info("recording %s to %s", self.keys.all, self.out)
            last_msg = time.monotonic()
            last_stats = 0.0
            try:
                while True:
                    try:
                        recv_ns, key, payload = self.inbox.get(timeout=0.2)
                    except queue.Empty:
                        mlog.maybe_flush()
                        idle = time.monotonic() - last_msg
                        if stop.is_set():
                            break
                        if self.saw_end and idle >= self.linger_s and not self.coord_alive:
                            log.info("run ended; no message for %.1f s: finishing", idle)
                            break
                        continue
                    last_msg = time.monotonic()
                    self._write(mlog, key, payload, recv_ns)
                    if key == self.keys.run_end:
                        self.saw_end = True
                    mlog.maybe_flush()
                    if time.monotonic() - last_stats > 1.0:
                        write_stats(self.stats_file, self._stats(mlog))
                        last_stats = time.monotonic()
                    if stop.is_set() and self.inbox.empty():
                        break
                # drain what is already queued (a stop request does not lose it)
                self.bus.undeclare_token(self.keys.service_alive("recorder"))
                deadline = time.monotonic() + 2.0
                while time.monotonic() < deadline:
                    try:
                        recv_ns, key, payload = self.inbox.get(timeout=0.3)
                    except queue.Empty:
                        break
                    self._write(mlog, key, payload, recv_ns)
            finally:
                mlog.finish()
                stats = self._stats(mlog)
                write_stats(self.stats_file, stats)
        log.info(
            "recorded %d messages (%d invalid dropped) to %s",
            sum(mlog.recorded.values()),
            sum(mlog.dropped_invalid.values()),
            self.out,
        )
        return stats

    def _stats(self, mlog: McapLog) -> dict[str, Any]:
        out = mlog.stats()
        out.update(
            process="recorder",
            run_id=self.keys.run_id,
            out=str(self.out),
            segment=self.segment,
            duplicates_skipped=self.duplicates_skipped,
            published=dict(self.bus.published),
        )
        return out


def _digest(payload: bytes) -> bytes:
    return hashlib.blake2b(bytes(payload), digest_size=12).digest()


# --------------------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m grid.record.recorder", description="Record a run's messages to MCAP.")
    add_common_args(p)
    p.add_argument("--out", required=True, help="MCAP file to write")
    p.add_argument(
        "--linger-s", type=float, default=1.5, help="after RunEnd, finish once no message came for this long"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args.log_level, process_name="recorder")
    stop = StopFlag().install()
    if args.parent_pid:
        watch_parent(stop, args.parent_pid)
    try:
        bus = open_bus(connect_endpoints(args), "recorder", args.zenoh_config)
    except BusError as exc:
        print(f"recorder: error: {exc}", file=sys.stderr)
        return 2
    try:
        Recorder(bus, args.run_id, Path(args.out), args.stats_file, args.linger_s).run(stop)
    finally:
        bus.close()
    stop.ignore_late()  # the log is finished: a SIGTERM during teardown must not end it by the signal
    return 0


if __name__ == "__main__":
    sys.exit(main())
