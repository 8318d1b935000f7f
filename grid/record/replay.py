"""Replay an MCAP log: into a Rerun recording / viewer, or back onto Zenoh.

The MCAP files follow the recorder's convention (docs/protocol.md,
``docs/observability.md``): one channel per key expression, ``json``
message encoding, one ``jsonschema`` schema per message type, ``log_time`` =
receive time, ``publish_time`` = the message's ``wall_time_ns``.

Files are read sequentially, in the order the recorder wrote them, by a
small reader of MCAP's record layout (memory-mapped, ``struct``-split;
tests check it against :mod:`mcap`'s own reader). A file whose recorder was killed
before it finished (no summary, no footer, a cut-off chunk) is read as far
as it is readable; :func:`read_mcap` then logs one warning saying how much
was recovered. A file that is not MCAP raises :class:`LogFileError`.

``rerun`` and ``zenoh`` are imported only by the functions that need them.
"""

from __future__ import annotations

import logging
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, NamedTuple

from pydantic import ValidationError

from grid.protocol import messages as m
from grid.errors import GridError, LogFileError, MessageError

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"


class RawMessage(NamedTuple):
    """One message record of an MCAP log, not yet decoded."""

    topic: str
    schema_name: str
    message_encoding: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass
class ReadStatus:
    """How far a file was read; filled in while iterating :func:`read_mcap`."""

    path: Path
    size_bytes: int = 0
    messages: int = 0
    complete: bool = False
    readable_bytes: int = 0
    error: str = ""

    @property
    def truncated(self) -> bool:
        return not self.complete

    def recovery_line(self) -> str:
        pct = 100.0 * self.readable_bytes / self.size_bytes if self.size_bytes else 0.0
        return (
            f"{self.path}: truncated or damaged MCAP ({self.error or 'no footer'}): recovered "
            f"{self.messages} messages from the first {self.readable_bytes} of {self.size_bytes} bytes "
            f"({pct:.1f} %); the rest is lost"
        )


def check_mcap(path: Path | str) -> Path:
    """The path, if it names a readable file that starts with the MCAP magic; else :class:`LogFileError`."""
    p = Path(path)
    if not p.exists():
        raise LogFileError(f"{p}: no such file")
    if not p.is_file():
        raise LogFileError(f"{p}: not a file")
    try:
        with open(p, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise LogFileError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if not head:
        raise LogFileError(f"{p}: empty file, not an MCAP log")
    if head != MCAP_MAGIC:
        raise LogFileError(f"{p}: not an MCAP file (it does not start with the MCAP magic bytes)")
    return p


def read_mcap(path: Path | str, status: ReadStatus | None = None, *, warn: bool = True) -> Iterator[RawMessage]:
    """Yield every readable message of an MCAP log in file order.

    ``status`` (optional) is updated as the file is read; when the file ends
    before its footer, iteration stops at the last complete record and (with
    ``warn``) one warning line says how much was recovered.

    The file is memory-mapped and its records are split here with ``struct``
    (several times faster than :mod:`mcap`'s reader objects; a test checks
    the two agree). Index and summary records are skipped: replay needs none.
    """
    import mmap

    p = check_mcap(path)
    st = status if status is not None else ReadStatus(p)
    st.path = p
    st.size_bytes = size = p.stat().st_size
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}
    ready: dict[int, bytes] = {}  # chunk body offset -> its records, decompressed ahead
    ahead_until = 0  # the last look-ahead covered the file up to here (tried once, even if it failed)
    with open(p, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        pos = len(MCAP_MAGIC)
        st.readable_bytes = pos
        while True:
            if pos + 9 > size:
                st.error = "" if pos == size else "record header cut off"
                break
            op, length = _REC_HEAD.unpack_from(buf, pos)
            body, end = pos + 9, pos + 9 + length
            if end > size:
                st.error = f"record of {length} bytes at offset {pos} runs past the end of the file"
                break
            try:
                if op == _OP_CHUNK:
                    data = ready.pop(body, None)
                    if data is None and pos >= ahead_until:
                        ready, ahead_until = _decompress_ahead(buf, pos, size)
                        data = ready.pop(body, None)
                    if data is None:
                        data = _chunk_bytes(buf, body, end)
                    batch = list(_records(data, 0, None, schemas, channels))
                elif op in (_OP_MESSAGE, _OP_CHANNEL, _OP_SCHEMA):
                    batch = list(_records(buf, pos, end, schemas, channels))
                else:
                    batch = None
            except Exception as exc:  # a record that does not parse: the file was cut or damaged here
                st.error = type(exc).__name__ + (f": {exc}" if str(exc) else "")
                break
            pos = end
            st.readable_bytes = pos
            if batch:
                st.messages += len(batch)
                yield from batch
            elif op == _OP_FOOTER:
                st.complete = True
                st.readable_bytes = size
                break
    if not st.complete and warn:
        log.warning(st.recovery_line())


_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_REC_HEAD = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, length of the compression name
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


#: How much decompressed data one look-ahead may hold [bytes] (zstd chunks are
#: decompressed in batches on two threads, the GIL released).
_AHEAD_BYTES = 64 * 1024 * 1024


def _chunk_parts(buf, body: int, end: int) -> tuple[str, int, bytes]:
    """(compression, uncompressed size, compressed records) of the chunk whose body spans ``buf[body:end]``."""
    _, _, size, _, n = _CHUNK_HEAD.unpack_from(buf, body)
    q = body + _CHUNK_HEAD.size
    compression = bytes(buf[q:q + n]).decode("ascii")
    q += n
    (length,) = _U64.unpack_from(buf, q)
    q += 8
    if q + length > end:
        raise ValueError("chunk records run past the end of the chunk")
    return compression, size, buf[q:q + length]


def _decompress_ahead(buf, pos: int, size: int) -> tuple[dict[int, bytes], int]:
    """The zstd chunks from ``pos`` on (up to :data:`_AHEAD_BYTES`), decompressed in one threaded call.

    Returns them by body offset, and the offset up to which the file was
    looked at. Stops at the first record that is not complete or does not
    parse; on any failure nothing is returned, and the caller decompresses
    that stretch chunk by chunk, which finds and reports the bad one.
    """
    bodies, frames, sizes, total = [], [], [], 0
    try:
        while pos + 9 <= size and total < _AHEAD_BYTES:
            op, length = _REC_HEAD.unpack_from(buf, pos)
            body, end = pos + 9, pos + 9 + length
            if end > size:
                break
            if op == _OP_CHUNK:
                compression, n, data = _chunk_parts(buf, body, end)
                if compression != "zstd":
                    break
                bodies.append(body)
                frames.append(data)
                sizes.append(n)
                total += n
            elif op == _OP_FOOTER:
                break
            pos = end
        if len(frames) < 2:
            return {}, pos
        import zstandard

        out = zstandard.ZstdDecompressor().multi_decompress_to_buffer(
            frames, decompressed_sizes=struct.pack(f"<{len(sizes)}Q", *sizes), threads=2)
        ready = {body: out[i].tobytes() for i, body in enumerate(bodies)}
    except Exception:  # noqa: BLE001 - a damaged chunk: the one-by-one path reports it
        return {}, pos
    if any(len(ready[b]) != n for b, n in zip(bodies, sizes)):
        return {}, pos
    return ready, pos


def _chunk_bytes(buf, body: int, end: int) -> bytes:
    """The uncompressed records of the chunk record whose body spans ``buf[body:end]``."""
    compression, size, data = _chunk_parts(buf, body, end)
    if compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(data)
    elif compression != "":
        raise LogFileError(f"unsupported chunk compression {compression!r}")
    if len(data) != size:
        raise ValueError(f"chunk holds {len(data)} bytes, expected {size}")
    return data


def _string(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    return bytes(buf[pos:pos + n]).decode("utf-8"), pos + n


def _records(buf, pos: int, end: int | None, schemas: dict[int, str],
             channels: dict[int, tuple[str, str, str]]) -> Iterator[RawMessage]:
    """The messages among the records in ``buf[pos:end]``; schemas and channels met on the way are registered."""
    end = len(buf) if end is None else end
    head, mhead = _REC_HEAD.unpack_from, _MSG_HEAD.unpack_from
    while pos < end:
        op, length = head(buf, pos)
        body = pos + 9
        pos = body + length
        if pos > end:
            raise ValueError("record runs past the end of its chunk")
        if op == _OP_MESSAGE:
            channel_id, sequence, log_time, publish_time = mhead(buf, body)
            ch = channels.get(channel_id)
            if ch is not None:
                yield RawMessage(ch[0], ch[1], ch[2], log_time, publish_time, sequence, bytes(buf[body + 22:pos]))
        elif op == _OP_CHANNEL:
            (cid,) = _U16.unpack_from(buf, body)
            (sid,) = _U16.unpack_from(buf, body + 2)
            topic, q = _string(buf, body + 4)
            encoding, _ = _string(buf, q)
            channels[cid] = (topic, schemas.get(sid, ""), encoding)
        elif op == _OP_SCHEMA:
            (sid,) = _U16.unpack_from(buf, body)
            name, _ = _string(buf, body + 2)
            schemas[sid] = name


def _summary_model(cls: type, fields: tuple[str, ...], *, envelope: bool = True, **nested: type):
    """A model of ``cls`` that validates only ``fields`` (same types and ranges) and ignores the rest.

    ``nested`` replaces a list field's item model (``wells=WellSummary``).
    """
    from pydantic import ConfigDict, create_model

    head = ("msg_type", "schema_version", "sender", "run_id", "period", "sim_time_h", "wall_time_ns") if envelope else ()
    defs = {}
    for name in head + fields:
        if name not in cls.model_fields:  # not (yet) in the contract: the views read it with a default
            continue
        info = cls.model_fields[name]
        defs[name] = (list[nested[name]] if name in nested else info.annotation, info)
    model = create_model(f"{getattr(cls, 'TYPE', '') or cls.__name__}Summary",
                         __config__=ConfigDict(extra="ignore", allow_inf_nan=False, frozen=True), **defs)
    model.TYPE = getattr(cls, "TYPE", "")
    return model


_WELL_SUMMARY = _summary_model(m.WellState, (
    "well_id", "building_id", "kind", "x_m", "y_m", "temp_c", "flow_m3_per_h", "thermal_radius_m",
    "thermal_radius_field_m", "recovery_efficiency", "recovery_efficiency_year"), envelope=False)
_WELL_FLOW_SUMMARY = _summary_model(m.WellFlow, ("well_id", "kind", "flow_m3_per_h", "extract_temp_c"),
                                    envelope=False)

#: Replay checks these messages only on the fields the views show (horizon
#: vectors, injection temperatures and the like are not drawn; of an
#: Applied's well flows, the extraction temperatures are); ``strict`` validates them
#: whole. The recorder writes only messages that passed full validation on
#: receipt, so for its files the two agree.
SUMMARY_MODELS: dict[str, type] = {
    "Plan": _summary_model(m.Plan, ("agent_id", "round", "status", "solve_ms")),
    "Round": _summary_model(m.Round, ("round", "rho", "primal_residual", "dual_residual")),
    "Decision": _summary_model(m.Decision, (
        "rounds_used", "missing_agents", "primal_residual", "dual_residual", "coupling_feasible", "fallback",
        "note", "max_planned_disturbance_k", "cumulative_net_energy_gj", "binding",
        "interaction_violation_k", "balance_violation_gj")),
    "Applied": _summary_model(m.Applied, (
        "agent_id", "u_m3_per_h", "demand_gj", "delivered_heat_gj", "delivered_cold_gj", "backup_gj",
        "electricity_gj", "q_s_gj", "s_h", "s_n", "status", "solve_ms", "local_only", "wells",
        "ground_energy_gj", "clamped_gj", "unmet_gj", "doublets"), wells=_WELL_FLOW_SUMMARY),
    "AquiferState": _summary_model(m.AquiferState, (
        "wells", "subsurface_use_fraction", "energy_balance_error", "step_ms", "max_interaction_disturbance_k",
        "systems"), wells=_WELL_SUMMARY),
}


def decode_raw(raw: RawMessage, *, strict: bool = True) -> m.Message:
    """Decode one record with the schema it was recorded under; :class:`MessageError` if invalid.

    With ``strict=False``, the types of :data:`SUMMARY_MODELS` are validated
    on the fields the views use only; every other type is always validated
    whole, by its own model (a record of an unknown schema by its
    ``msg_type``, :func:`grid.protocol.messages.decode`).
    """
    if raw.message_encoding != "json":
        raise MessageError(f"{raw.topic}: message encoding {raw.message_encoding!r}, expected 'json'")
    model = None if strict else SUMMARY_MODELS.get(raw.schema_name)
    if model is None:
        model = m.MESSAGE_TYPES.get(raw.schema_name)
        if model is None:
            return m.decode(raw.data)
    try:
        return model.model_validate_json(raw.data)
    except ValidationError as exc:
        raise m.invalid_message(exc) from None


# --------------------------------------------------------------------------- into Rerun


@dataclass
class ReplayResult:
    messages: int = 0
    logged: int = 0
    invalid: int = 0
    #: reading, decoding and logging, once the recording is open
    seconds: float = 0.0
    #: opening the recording (the first one in a process imports Rerun)
    setup_s: float = 0.0
    run_id: str = ""
    status: ReadStatus | None = None
    entities: set[str] = field(default_factory=set)
    viewer: bool = False


def rerun_executable() -> str | None:
    """The ``rerun`` viewer beside this interpreter, else on PATH."""
    import shutil
    import sys

    beside = Path(sys.executable).parent / "rerun"
    if beside.exists():
        return str(beside)
    return shutil.which("rerun")


#: Port of the viewer that ``spawn`` starts (Rerun's default).
VIEWER_PORT = 9876


def _port_open(host: str, port: int, timeout_s: float) -> bool:
    import socket

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.1)


def open_recording(rrd: Path | str | None, *, spawn: bool, recording_id: str | None = None,
                   name: str | None = None):
    """``(recording, viewer)``: a stream that saves to ``rrd`` and/or streams to a spawned viewer.

    ``viewer`` says whether the spawned viewer is up; when it does not come up
    (no display) the recording goes to ``rrd`` alone, or :class:`GridError`
    without an ``rrd``.
    """
    import rerun as rr

    from grid.viewer.views import new_recording

    if rrd is None and not spawn:
        raise ValueError("need an .rrd path or spawn=True")
    rec = new_recording(recording_id)
    sinks = []
    if spawn:
        exe = rerun_executable()
        if exe is None:
            raise GridError("cannot spawn a viewer: no `rerun` executable found")
        rr.spawn(connect=False, executable_path=exe, port=VIEWER_PORT, recording=rec)
        if _port_open("127.0.0.1", VIEWER_PORT, timeout_s=5.0):
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"))
        elif rrd is not None:
            log.warning("the Rerun viewer did not start (no display?); saving %s only", rrd)
        else:
            raise GridError("the Rerun viewer did not start (no display?); use --rrd and open the file later")
    if rrd is not None:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(rrd)))
    rec.set_sinks(*sinks)
    if name:
        rec.send_recording_name(name)
    return rec, len(sinks) > (1 if rrd is not None else 0)


def replay_to_rerun(
    path: Path | str,
    rrd: Path | str | None = None,
    *,
    spawn: bool = False,
    field_scale_k: float | None = None,
    strict: bool = False,
    ghg=None,
    layout=None,
) -> ReplayResult:
    """Build a Rerun recording from an MCAP log alone (to ``rrd`` and/or a spawned viewer).

    ``strict``: validate every message whole (see :func:`decode_raw`).
    ``ghg``: emission factors (:class:`grid.ghg.GhgFactors`); by default those
    of the run's ``scenario.json`` beside the file, else the scenario defaults.
    ``layout``: building plots and spacing policy on the map
    (:class:`grid.viewer.views.RunLayout`); by default from the same ``scenario.json``,
    else none.
    """
    from grid.ghg import GhgFactors
    from grid.viewer.views import DEFAULT_FIELD_SCALE_K, GridViews, RunLayout

    import gc

    p = check_mcap(path)
    t0 = time.perf_counter()
    result = ReplayResult(status=ReadStatus(p))
    rec, result.viewer = open_recording(rrd, spawn=spawn, name=f"{p.parent.name}/{p.name} (replay)")
    result.setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    # Replay allocates many short-lived objects and no reference cycles to
    # speak of; the cyclic collector's passes over the growing buffers cost
    # about a fifth of the time (benchmarks/replay.py), so it is paused.
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        views = GridViews(rec, field_scale_k=field_scale_k or DEFAULT_FIELD_SCALE_K,
                          ghg=ghg if ghg is not None else GhgFactors.from_run_dir(p.parent),
                          layout=layout if layout is not None else RunLayout.from_run_dir(p.parent))
        for raw in read_mcap(p, result.status):
            result.messages += 1
            try:
                msg = decode_raw(raw, strict=strict)
            except MessageError as exc:
                result.invalid += 1
                log.debug("dropped %s #%d: %s", raw.topic, raw.sequence, exc)
                continue
            if not result.run_id:
                result.run_id = msg.run_id
            views.log(msg)
            result.logged += 1
        views.close()
        result.entities = set(views.entities)
    finally:
        if gc_was_enabled:
            gc.enable()
        rec.flush()
        rec.disconnect()
    if result.invalid:
        log.warning("%s: %d of %d messages failed validation and were skipped", p, result.invalid, result.messages)
    result.seconds = time.perf_counter() - t0
    return result


# --------------------------------------------------------------------------- back onto Zenoh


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
    from grid.runtime.bus import open_bus

    p = check_mcap(path)
    status = ReadStatus(p)
    result = RepublishResult(status=status)
    paced = 0 < speed < float("inf")
    first_log_ns: int | None = None
    bus = open_bus(connect, "replay", zenoh_config)
    t_start = time.perf_counter()
    try:
        for raw in read_mcap(p, status):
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
