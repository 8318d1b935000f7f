"""``grid inspect FILE.mcap`` / ``grid inspect RUN_DIR``: what a run's log holds.

A run folder is read as one log: its segments ``traffic.mcap``,
``traffic.1.mcap``, ... in order (:func:`grid.record.mcap_reader.run_segments`).

Prints one line per channel (topic, schema, message encoding, message
count, first and last ``log_time`` and the span between them), the totals,
the invalid payloads the recorder kept as ``invalid/<key>`` attachments, and
— when the run's ``summary.json`` is beside the file — the run's own counts:
published vs recorded, dropped invalid messages, lost agents. A truncated
file is inspected as far as it is readable (with the recovery warning of
:func:`grid.record.mcap_reader.read_mcap`); a file that is not MCAP raises
:class:`grid.errors.LogFileError`.
"""

from __future__ import annotations

import collections
import json
import logging
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from grid.errors import MessageError
from grid.record.mcap_reader import ReadStatus, decode_raw, read_run, run_dir_of, run_segments

log = logging.getLogger(__name__)


@dataclass
class ChannelInfo:
    topic: str
    schema: str
    message_encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    bytes: int = 0
    invalid: int = 0

    @property
    def span_s(self) -> float:
        if self.first_ns is None or self.last_ns is None:
            return 0.0
        return (self.last_ns - self.first_ns) / 1e9


@dataclass
class LogReport:
    path: Path
    status: ReadStatus
    channels: list[ChannelInfo] = field(default_factory=list)
    invalid_attachments: dict[str, int] = field(default_factory=dict)
    summary: dict[str, Any] | None = None
    validated: bool = False
    #: the files read, in order (one, or a run folder's segments)
    segments: list[str] = field(default_factory=list)

    @property
    def messages(self) -> int:
        return sum(c.count for c in self.channels)

    @property
    def first_ns(self) -> int | None:
        firsts = [c.first_ns for c in self.channels if c.first_ns is not None]
        return min(firsts) if firsts else None

    @property
    def last_ns(self) -> int | None:
        lasts = [c.last_ns for c in self.channels if c.last_ns is not None]
        return max(lasts) if lasts else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "segments": self.segments,
            "complete": self.status.complete,
            "size_bytes": self.status.size_bytes,
            "readable_bytes": self.status.readable_bytes,
            "messages": self.messages,
            "first_log_time_ns": self.first_ns,
            "last_log_time_ns": self.last_ns,
            "channels": [
                {
                    "topic": c.topic,
                    "schema": c.schema,
                    "message_encoding": c.message_encoding,
                    "count": c.count,
                    "first_log_time_ns": c.first_ns,
                    "last_log_time_ns": c.last_ns,
                    "span_s": c.span_s,
                    "bytes": c.bytes,
                    **({"invalid": c.invalid} if self.validated else {}),
                }
                for c in self.channels
            ],
            "invalid_attachments": self.invalid_attachments,
            "summary": _summary_counts(self.summary) if self.summary is not None else None,
        }


def inspect_mcap(path: Path | str, *, validate: bool = False) -> LogReport:
    """Read the whole file once (sequentially) and gather its channels' figures.

    ``validate`` also decodes every message against its schema's message
    type and counts the invalid ones per channel.
    """
    segs = run_segments(path)
    p = Path(path) if Path(path).is_dir() else segs[0]
    status = ReadStatus(p)
    channels: dict[str, ChannelInfo] = {}
    for raw in read_run(segs, status):
        ch = channels.get(raw.topic)
        if ch is None:
            ch = channels[raw.topic] = ChannelInfo(raw.topic, raw.schema_name, raw.message_encoding)
        ch.count += 1
        ch.bytes += len(raw.data)
        t = raw.log_time_ns
        if ch.first_ns is None or t < ch.first_ns:
            ch.first_ns = t
        if ch.last_ns is None or t > ch.last_ns:
            ch.last_ns = t
        if validate:
            try:
                decode_raw(raw)
            except MessageError:
                ch.invalid += 1
    status.path = p
    report = LogReport(p, status, sorted(channels.values(), key=lambda c: c.topic), validated=validate)
    report.segments = [str(x) for x in segs]
    if status.complete:
        for seg in segs:
            for k, n in _invalid_attachments(seg).items():
                report.invalid_attachments[k] = report.invalid_attachments.get(k, 0) + n
    report.summary = _read_summary(run_dir_of(path) / "summary.json")
    return report


def _invalid_attachments(p: Path) -> dict[str, int]:
    """Counts of the recorder's ``invalid/<key>`` attachments (finished files only)."""
    from mcap.reader import make_reader

    counts: collections.Counter[str] = collections.Counter()
    try:
        with open(p, "rb") as f:
            summary = make_reader(f).get_summary()
        for idx in summary.attachment_indexes if summary else []:
            if idx.name.startswith("invalid/"):
                counts[idx.name[len("invalid/") :]] += 1
    except Exception as exc:  # the summary is optional in MCAP; without it there is nothing to count
        log.debug("%s: no attachment index (%s)", p, exc)
    return dict(counts)


def _read_summary(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        log.warning("%s: unreadable (%s)", path, exc)
        return None
    return data if isinstance(data, dict) else None


def _total(value: Any) -> int | None:
    if isinstance(value, dict):
        return int(sum(int(v) for v in value.values()))
    if isinstance(value, (int, float)):
        return int(value)
    return None


def _summary_counts(s: dict[str, Any]) -> dict[str, Any]:
    scen = s.get("scenario")
    return {
        "run_id": s.get("run_id"),
        "scenario": scen.get("name") if isinstance(scen, dict) else scen,
        "periods_completed": s.get("periods_completed"),
        "published": _total(s.get("published")),
        "recorded": _total(s.get("recorded")),
        "dropped_invalid": _total(s.get("dropped_invalid")),
        "dropped_invalid_by_key": s.get("dropped_invalid_by_key") or {},
        "dropped_invalid_by_process": s.get("dropped_invalid_by_process") or {},
        "lost_agents": s.get("lost_agents") or [],
    }


def _ts(ns: int | None) -> str:
    if ns is None:
        return "-"
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def format_report(report: LogReport) -> str:
    """The human-readable table ``grid inspect`` prints."""
    st = report.status
    lines = [
        f"{report.path}: {st.size_bytes} bytes, "
        + ("complete" if st.complete else f"TRUNCATED (readable up to byte {st.readable_bytes})")
    ]
    if len(report.segments) > 1:
        lines.append(
            f"{len(report.segments)} segments read as one: " + ", ".join(Path(x).name for x in report.segments)
        )
    width = max([len(c.topic) for c in report.channels] + [5])
    swidth = max([len(c.schema) for c in report.channels] + [6])
    head = f"{'topic':<{width}}  {'schema':<{swidth}}  {'enc':<4}  {'count':>7}  {'first (UTC)':<23}  {'last (UTC)':<23}  {'span s':>9}"
    if report.validated:
        head += f"  {'invalid':>7}"
    lines += [head, "-" * len(head)]
    for c in report.channels:
        line = (
            f"{c.topic:<{width}}  {c.schema:<{swidth}}  {c.message_encoding:<4}  {c.count:>7}  "
            f"{_ts(c.first_ns):<23}  {_ts(c.last_ns):<23}  {c.span_s:>9.3f}"
        )
        if report.validated:
            line += f"  {c.invalid:>7}"
        lines.append(line)
    span = (
        (report.last_ns - report.first_ns) / 1e9 if report.first_ns is not None and report.last_ns is not None else 0.0
    )
    lines.append(
        f"{len(report.channels)} channels, {report.messages} messages, "
        f"{_ts(report.first_ns)} .. {_ts(report.last_ns)} UTC ({span:.3f} s)"
    )
    if report.validated:
        lines.append(f"invalid on decoding: {sum(c.invalid for c in report.channels)}")
    if report.invalid_attachments:
        kept = ", ".join(f"{k}: {n}" for k, n in sorted(report.invalid_attachments.items()))
        lines.append(f"invalid payloads kept by the recorder: {sum(report.invalid_attachments.values())} ({kept})")
    if report.summary is None:
        lines.append("no summary.json beside the file: the run's dropped/invalid counts are unknown")
    else:
        s = _summary_counts(report.summary)
        lines.append(
            f"run {s['run_id']} ({s['scenario']}): periods completed {s['periods_completed']}, "
            f"published {s['published']}, recorded {s['recorded']}, "
            f"dropped invalid {s['dropped_invalid']}"
        )
        if s["dropped_invalid_by_process"] and any(s["dropped_invalid_by_process"].values()):
            by = ", ".join(f"{k}: {v}" for k, v in sorted(s["dropped_invalid_by_process"].items()) if v)
            lines.append(f"  dropped invalid by process: {by}")
        if s["recorded"] is not None and s["recorded"] != report.messages:
            lines.append(f"  note: summary.json says {s['recorded']} recorded, the file holds {report.messages}")
        lost = s["lost_agents"]
        if lost:
            txt = ", ".join(f"{x.get('agent')}@{x.get('period')}" if isinstance(x, dict) else str(x) for x in lost)
            lines.append(f"  lost agents: {txt}")
        else:
            lines.append("  lost agents: none")
    return "\n".join(lines)
