"""The one MCAP reader of the platform: recorded runs read back in file order.

The files follow the recorder's convention (``docs/protocol.md``,
``docs/observability.md``): one channel per key expression, ``json``
message encoding, one ``jsonschema`` schema per message type, ``log_time`` =
receive time, ``publish_time`` = the message's ``wall_time_ns``.

Files are read sequentially, in the order the recorder wrote them, by a
small reader of MCAP's record layout (memory-mapped, ``struct``-split;
written here because it is several times faster than the ``mcap``
library's reader objects on a long run, and tests check the two agree). A
file whose recorder was killed before it finished (no summary, no footer, a
cut-off chunk) is read as far as it is readable; :func:`read_mcap` then
logs one warning saying how much was recovered. A file that is not MCAP
raises :class:`LogFileError`. Replay, ``grid inspect``, the KPI tables and
the launcher's message counts all read through here.

A run folder may hold several *segments*: ``traffic.mcap``, then
``traffic.1.mcap``, ``traffic.2.mcap``, ... (a recorder restarted by the
launcher writes the next one). :func:`run_segments` lists a folder's
segments in order and :func:`read_run` reads them as one log; every function
here that takes a path takes a run folder too.
"""

from __future__ import annotations

import collections
import functools
import logging
import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, cast

from pydantic import BaseModel, ConfigDict, ValidationError, create_model

from grid.errors import LogFileError, MessageError
from grid.protocol import messages as m

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: name of the metadata record the recorder writes (run id, scenario, counts)
RECORDER_METADATA = "ates.recorder"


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


#: the first segment of a run folder; the n-th restart of the recorder writes ``traffic.<n>.mcap``
SEGMENT_NAME = "traffic.mcap"


def segment_path(folder: Path | str, index: int) -> Path:
    """``traffic.mcap`` for index 0, ``traffic.<index>.mcap`` after that."""
    return Path(folder) / (SEGMENT_NAME if index == 0 else f"traffic.{index}.mcap")


def segment_index(path: Path | str) -> int | None:
    """0 for ``traffic.mcap``, n for ``traffic.<n>.mcap``, None for any other name."""
    name = Path(path).name
    if name == SEGMENT_NAME:
        return 0
    parts = name.split(".")
    if len(parts) == 3 and parts[0] == "traffic" and parts[2] == "mcap" and parts[1].isdigit():
        return int(parts[1])
    return None


def run_segments(path: Path | str) -> list[Path]:
    """The MCAP files of ``path``: a file alone, or a run folder's segments in recording order.

    A folder without any segment raises :class:`LogFileError`; each segment
    is checked with :func:`check_mcap`.
    """
    p = Path(path)
    if p.is_dir():
        found = sorted(
            ((i, f) for f in p.iterdir() if f.is_file() and (i := segment_index(f)) is not None), key=lambda x: x[0]
        )
        if not found:
            raise LogFileError(f"{p}: a folder without {SEGMENT_NAME} (or traffic.<n>.mcap segments)")
        return [check_mcap(f) for _, f in found]
    return [check_mcap(p)]


def run_dir_of(path: Path | str) -> Path:
    """The run folder of a log: the path itself when it is a folder, else the file's folder."""
    p = Path(path)
    return p if p.is_dir() else p.parent


def read_run(
    path: Path | str | list[Path], status: ReadStatus | None = None, *, warn: bool = True
) -> Iterator[RawMessage]:
    """Every readable message of a file or of a run folder's segments, segment after segment.

    ``status`` sums the segments: sizes, readable bytes and messages add up;
    ``complete`` only when every segment is complete; ``error`` names the
    first damaged segment.
    """
    segs = list(path) if isinstance(path, list) else run_segments(path)
    st = status if status is not None else ReadStatus(segs[0])
    st.path = Path(path) if not isinstance(path, list) else segs[0]
    st.size_bytes = st.readable_bytes = st.messages = 0
    st.complete, st.error = True, ""
    for seg in segs:
        sub = ReadStatus(seg)
        yield from read_mcap(seg, sub, warn=warn)
        st.size_bytes += sub.size_bytes
        st.readable_bytes += sub.readable_bytes
        st.messages += sub.messages
        if not sub.complete:
            st.complete = False
            st.error = st.error or f"{seg.name}: {sub.error or 'no footer'}"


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
    p = check_mcap(path)
    st = status if status is not None else ReadStatus(p)
    st.path = p
    st.size_bytes = size = p.stat().st_size
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}
    ready: dict[int, memoryview] = {}  # chunk body offset -> its records, decompressed ahead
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
                    data: bytes | memoryview | None = ready.pop(body, None)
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


#: what records are read from: the mapped file, or a chunk's decompressed records
_Records = bytes | memoryview | mmap.mmap

#: How much decompressed data one look-ahead may hold [bytes] (zstd chunks are
#: decompressed in batches on two threads, the GIL released).
_AHEAD_BYTES = 64 * 1024 * 1024


def _chunk_parts(buf: mmap.mmap, body: int, end: int) -> tuple[str, int, bytes]:
    """(compression, uncompressed size, compressed records) of the chunk whose body spans ``buf[body:end]``."""
    _, _, size, _, n = _CHUNK_HEAD.unpack_from(buf, body)
    q = body + _CHUNK_HEAD.size
    compression = bytes(buf[q : q + n]).decode("ascii")
    q += n
    (length,) = _U64.unpack_from(buf, q)
    q += 8
    if q + length > end:
        raise LogFileError("chunk records run past the end of the chunk")
    return compression, size, buf[q : q + length]


def _decompress_ahead(buf: mmap.mmap, pos: int, size: int) -> tuple[dict[int, memoryview], int]:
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
            list[bytes | bytearray | memoryview](frames),
            decompressed_sizes=struct.pack(f"<{len(sizes)}Q", *sizes),
            threads=2,
        )
        # read in place: a message's bytes are copied out of its chunk once, by _records
        # (a BufferSegment is a buffer; zstandard's type stubs do not say so)
        ready = {body: memoryview(cast(Any, out[i])) for i, body in enumerate(bodies)}
    except Exception:  # noqa: BLE001 - a damaged chunk: the one-by-one path reports it
        return {}, pos
    if any(len(ready[b]) != n for b, n in zip(bodies, sizes)):
        return {}, pos
    return ready, pos


def _chunk_bytes(buf: mmap.mmap, body: int, end: int) -> bytes:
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
        raise LogFileError(f"chunk holds {len(data)} bytes, expected {size}")
    return data


def _string(buf: _Records, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    return bytes(buf[pos : pos + n]).decode("utf-8"), pos + n


def _records(
    buf: _Records, pos: int, end: int | None, schemas: dict[int, str], channels: dict[int, tuple[str, str, str]]
) -> Iterator[RawMessage]:
    """The messages among the records in ``buf[pos:end]``; schemas and channels met on the way are registered."""
    end = len(buf) if end is None else end
    head, mhead = _REC_HEAD.unpack_from, _MSG_HEAD.unpack_from
    while pos < end:
        op, length = head(buf, pos)
        body = pos + 9
        pos = body + length
        if pos > end:
            raise LogFileError("record runs past the end of its chunk")
        if op == _OP_MESSAGE:
            channel_id, sequence, log_time, publish_time = mhead(buf, body)
            ch = channels.get(channel_id)
            if ch is not None:
                yield RawMessage(ch[0], ch[1], ch[2], log_time, publish_time, sequence, bytes(buf[body + 22 : pos]))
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


def _summary_model(
    cls: type[BaseModel], fields: tuple[str, ...], *, envelope: bool = True, **nested: type[BaseModel]
) -> type[BaseModel]:
    """A model of ``cls`` that validates only ``fields`` (same types and ranges) and ignores the rest.

    ``nested`` replaces a list field's item model (``wells=WellSummary``).
    """
    head = (
        ("msg_type", "schema_version", "sender", "run_id", "period", "sim_time_h", "wall_time_ns") if envelope else ()
    )
    defs: dict[str, Any] = {}
    for name in head + fields:
        if name not in cls.model_fields:  # not (yet) in the contract: the views read it with a default
            continue
        info = cls.model_fields[name]
        item: Any = nested.get(name)
        defs[name] = (list[item] if item is not None else info.annotation, info)
    model: type[BaseModel] = create_model(
        f"{getattr(cls, 'TYPE', '') or cls.__name__}Summary",
        __config__=ConfigDict(extra="ignore", allow_inf_nan=False, frozen=True),
        **defs,
    )
    setattr(model, "TYPE", getattr(cls, "TYPE", ""))  # noqa: B010 - a class attribute pydantic does not declare
    return model


_WELL_SUMMARY = _summary_model(
    m.WellState,
    (
        "well_id",
        "building_id",
        "kind",
        "x_m",
        "y_m",
        "temp_c",
        "flow_m3_per_h",
        "thermal_radius_m",
        "thermal_radius_field_m",
        "recovery_efficiency",
        "recovery_efficiency_year",
    ),
    envelope=False,
)
_WELL_FLOW_SUMMARY = _summary_model(m.WellFlow, ("well_id", "kind", "flow_m3_per_h", "extract_temp_c"), envelope=False)

#: Replay checks these messages only on the fields the views show (horizon
#: vectors, injection temperatures and the like are not drawn; of an
#: Applied's well flows, the extraction temperatures are); ``strict`` validates them
#: whole. The recorder writes only messages that passed full validation on
#: receipt, so for its files the two agree.
SUMMARY_MODELS: dict[str, type[BaseModel]] = {
    "Plan": _summary_model(m.Plan, ("agent_id", "round", "status", "solve_ms")),
    "Round": _summary_model(m.Round, ("round", "rho", "primal_residual", "dual_residual")),
    "Decision": _summary_model(
        m.Decision,
        (
            "rounds_used",
            "missing_agents",
            "primal_residual",
            "dual_residual",
            "coupling_feasible",
            "fallback",
            "note",
            "max_planned_disturbance_k",
            "cumulative_net_energy_gj",
            "binding",
            "interaction_violation_k",
            "balance_violation_gj",
        ),
    ),
    "Applied": _summary_model(
        m.Applied,
        (
            "agent_id",
            "u_m3_per_h",
            "demand_gj",
            "delivered_heat_gj",
            "delivered_cold_gj",
            "backup_gj",
            "electricity_gj",
            "q_s_gj",
            "s_h",
            "s_n",
            "status",
            "solve_ms",
            "local_only",
            "wells",
            "ground_energy_gj",
            "clamped_gj",
            "unmet_gj",
            "doublets",
            "forecast_gj",
            "outdoor_temp_c",
            "heat_peak_gj_per_h",
            "cool_peak_gj_per_h",
        ),
        wells=_WELL_FLOW_SUMMARY,
    ),
    "AquiferState": _summary_model(
        m.AquiferState,
        (
            "wells",
            "subsurface_use_fraction",
            "energy_balance_error",
            "step_ms",
            "max_interaction_disturbance_k",
            "systems",
        ),
        wells=_WELL_SUMMARY,
    ),
}


class Cut(NamedTuple):
    """Top-level keys of a type's JSON, as the platform writes it, that bound the members a summary needs.

    The members from ``start`` up to ``resume`` are not read, nor, with an
    ``end``, those from ``end`` on.
    """

    start: bytes
    resume: bytes
    end: bytes | None = None


#: Where :func:`decode_raw` cuts a type's JSON before validating it with its
#: summary model, when that gives every field of the summary (else it reads
#: the whole object). A Plan's horizon vectors (``u_m3_per_h`` up to ``cost``)
#: and its ``problem`` (the LP data, most of its bytes), a Round's per-agent
#: targets and duals over the horizon (nearly all of its bytes) and a
#: Decision's accepted moves and energies per agent are not drawn.
SUMMARY_CUTS: dict[str, Cut] = {
    "Plan": Cut(b',"u_m3_per_h":', b',"cost":', b',"problem":'),
    "Round": Cut(b',"targets_gj":', b',"fix_binaries":'),
    "Decision": Cut(b',"accepted_u_m3_per_h":', b',"missing_agents":'),
}


def _decode_cut(model: type[BaseModel], data: bytes, cut: Cut) -> BaseModel | None:
    """``model`` from the JSON object ``data`` without the members ``cut`` leaves out (:func:`_cut_text`), or ``None``.

    The result is the whole object's when each field of the model was given
    by the kept members (pydantic's ``model_fields_set``: no default stands
    in for a field that comes later); else it is ``None`` and the caller
    reads the whole object. An object with a key twice may read otherwise
    than whole (pydantic keeps the last value); the platform never writes one.
    """
    text = _cut_text(data, cut)
    if text is None:
        return None
    try:
        head = _validate_json(model, text)
    except ValidationError:
        return None
    return head if len(head.model_fields_set) == _field_count(model) else None


def _cut_text(data: bytes, cut: Cut) -> bytes | None:
    """``data`` without the members from ``cut.start`` to ``cut.resume`` (and from ``cut.end`` on); ``None`` unless that can be told.

    In valid JSON the bytes ``,"<key>":`` can only be a key after a comma (a
    ``"`` inside a string is escaped), and a top-level one when no other
    object opens before it: no ``{`` after the first byte (one inside a
    string only makes this function give up). The text left out is not
    parsed.

    With an ``end``: ``start``, the next ``resume`` and the next ``end``,
    with no ``{`` before the last. The object cut there and closed with one
    ``}`` holds exactly the top-level members outside the cut, as written.

    Without an end: the first ``start``, with no ``{`` before it, and the
    last ``resume`` (the members after it are few and short). The text so
    cut is valid JSON only if ``resume`` is a top-level key too (the rest of
    the text after a key nested deeper closes more than the one object left
    open), and then it holds exactly the top-level members outside the cut,
    as written.
    """
    a = data.find(cut.start)
    if a <= 0:
        return None
    if cut.end is None:
        b = data.rfind(cut.resume)
        if b < a or data.find(b"{", 1, a) >= 0:
            return None
        return data[:a] + data[b:]
    b = data.find(cut.resume, a)
    e = data.find(cut.end, b) if b > 0 else -1
    if e < 0 or data.find(b"{", 1, e) >= 0:
        return None
    return data[:a] + data[b:e] + b"}"


def _validate_json(model: type[BaseModel], data: bytes) -> BaseModel:
    """``model.model_validate_json(data)``, by the model's validator itself (the same call, less overhead)."""
    return cast(BaseModel, model.__pydantic_validator__.validate_json(data))


@functools.cache
def _field_count(model: type[BaseModel]) -> int:
    """How many fields ``model`` has (pydantic's ``model_fields`` is costly to read per message)."""
    return len(model.model_fields)


def decode_raw(raw: RawMessage, *, strict: bool = True) -> m.Message:
    """Decode one record with the schema it was recorded under; :class:`MessageError` if invalid.

    With ``strict=False``, the types of :data:`SUMMARY_MODELS` are validated
    on the fields the views use only; every other type is always validated
    whole, by its own model (a record of an unknown schema by its
    ``msg_type``, :func:`grid.protocol.messages.decode`).
    """
    if raw.message_encoding != "json":
        raise MessageError(f"{raw.topic}: message encoding {raw.message_encoding!r}, expected 'json'")
    model: type[BaseModel] | None = None if strict else SUMMARY_MODELS.get(raw.schema_name)
    if model is None:
        model = m.MESSAGE_TYPES.get(raw.schema_name)
        if model is None:
            return m.decode(raw.data)
    cut = None if strict else SUMMARY_CUTS.get(raw.schema_name)
    if cut is not None:
        head = _decode_cut(model, raw.data, cut)
        if head is not None:
            return cast(m.Message, head)
    try:
        return cast(m.Message, _validate_json(model, raw.data))
    except ValidationError as exc:
        raise m.invalid_message(exc) from None


# --------------------------------------------------------------------------- simple reading


def iter_messages(path: str | Path) -> Iterator[tuple[str, str, int, int, bytes]]:
    """Yield ``(topic, schema_name, log_time, publish_time, data)`` in file order.

    :func:`read_mcap` underneath: a file whose writer was killed before it
    finished is read as far as it is readable (one warning says how much).
    """
    p = Path(path)
    if not p.is_file() and not p.is_dir():
        raise LogFileError(f"{p}: no such MCAP file")
    for raw in read_run(p):
        yield raw.topic, raw.schema_name, raw.log_time_ns, raw.publish_time_ns, raw.data


def count_messages(path: str | Path) -> dict[str, int]:
    """Messages per topic as written to the MCAP file (or to all segments of a run folder)."""
    counts: collections.Counter[str] = collections.Counter()
    for raw in read_run(path):
        counts[raw.topic] += 1
    return dict(counts)


def read_metadata(path: str | Path, name: str = RECORDER_METADATA) -> dict[str, str]:
    """The metadata record ``name`` of a finished file (empty if the file is unfinished or has none).

    Read through the ``mcap`` library's seeking reader: metadata sits in the
    summary section, which the sequential reader above skips.
    """
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            for md in make_reader(f).iter_metadata():
                if md.name == name:
                    return dict(md.metadata)
    except Exception:  # unfinished or damaged: no summary section
        pass
    return {}
