"""Replay an MCAP log into a Rerun recording / viewer: the views of :mod:`grid.viewer.views` over a log.

Files are read with the platform's one MCAP reader
(:mod:`grid.record.mcap_reader`): in file order, a truncated file as far as
it is readable. Putting a log back onto Zenoh is :mod:`grid.record.republish`.

``rerun`` is imported only by the functions that need it.
"""

from __future__ import annotations

import gc
import logging
import shutil
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from grid.errors import ConfigError, GridError, MessageError
from grid.ghg import GhgFactors
from grid.record.mcap_reader import ReadStatus, decode_raw, read_run, run_dir_of, run_segments
from grid.viewer.blueprint import new_recording
from grid.viewer.colours import DEFAULT_FIELD_SCALE_K
from grid.viewer.layout import RunLayout
from grid.viewer.views import GridViews

if TYPE_CHECKING:  # pragma: no cover
    import rerun as rr

log = logging.getLogger(__name__)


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
    beside = Path(sys.executable).parent / "rerun"
    if beside.exists():
        return str(beside)
    return shutil.which("rerun")


#: Port of the viewer that ``spawn`` starts (Rerun's default).
VIEWER_PORT = 9876


def _port_open(host: str, port: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.1)


def open_recording(
    rrd: Path | str | None, *, spawn: bool, recording_id: str | None = None, name: str | None = None
) -> tuple[rr.RecordingStream, bool]:
    """``(recording, viewer)``: a stream that saves to ``rrd`` and/or streams to a spawned viewer.

    ``viewer`` says whether the spawned viewer is up; when it does not come up
    (no display) the recording goes to ``rrd`` alone, or :class:`GridError`
    without an ``rrd``.
    """
    import rerun as rr

    if rrd is None and not spawn:
        raise ConfigError("rrd", rrd, "an .rrd path, or spawn=True")
    rec = new_recording(recording_id)
    sinks: list[Any] = []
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
    ghg: GhgFactors | None = None,
    layout: RunLayout | None = None,
) -> ReplayResult:
    """Build a Rerun recording from an MCAP log alone (to ``rrd`` and/or a spawned viewer).

    ``strict``: validate every message whole (see :func:`decode_raw`).
    ``ghg``: emission factors (:class:`grid.ghg.GhgFactors`); by default those
    of the run's ``scenario.json`` beside the file, else the scenario defaults.
    ``layout``: building plots and spacing policy on the map
    (:class:`grid.viewer.layout.RunLayout`); by default from the same ``scenario.json``,
    else none.
    """
    segs = run_segments(path)  # a file, or a run folder's segments read as one
    p = segs[0]
    run_dir = run_dir_of(path)
    t0 = time.perf_counter()
    result = ReplayResult(status=ReadStatus(p))
    rec, result.viewer = open_recording(rrd, spawn=spawn, name=f"{run_dir.name}/{p.name} (replay)")
    result.setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    # Replay allocates many short-lived objects and no reference cycles to
    # speak of; the cyclic collector's passes over the growing buffers cost
    # about a fifth of the time (benchmarks/replay.py), so it is paused.
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        views = GridViews(
            rec,
            field_scale_k=field_scale_k or DEFAULT_FIELD_SCALE_K,
            ghg=ghg if ghg is not None else GhgFactors.from_run_dir(run_dir),
            layout=layout if layout is not None else RunLayout.from_run_dir(run_dir),
        )
        for raw in read_run(segs, result.status):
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
