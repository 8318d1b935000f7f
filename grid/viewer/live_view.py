"""The live Rerun view of a run.

``python -m grid.viewer.live_view --connect tcp/127.0.0.1:7447 --run-id RUN --rrd logs/RUN/recording.rrd [--spawn]``

``grid run`` starts it beside the recorder. It subscribes to the run's whole
key space ``ates/<run>/**`` over Zenoh (a client session with an explicit
endpoint, multicast scouting off — :mod:`grid.runtime.bus`), decodes each sample
with :func:`grid.protocol.messages.decode` against the type its key carries (an
invalid one is dropped, counted and logged, never a crash), and logs it
through :class:`grid.viewer.views.GridViews` — the same views a replay uses — into
``--rrd`` and, with ``--spawn``, a Rerun viewer it starts.
The run's ``scenario.json`` beside ``--rrd`` (written by the launcher before
it starts this process) gives the GHG factors, the building plots and the
spacing policy drawn on the map; without it those are left out.

It declares the liveliness token ``ates/<run>/live_view/alive`` once its
subscriber is in place (before it imports Rerun; samples that arrive
meanwhile wait in a queue), so a launcher that waits for the token knows
nothing published afterwards is missed. It ends after the run's ``RunEnd``
once no sample came for ``--linger-s`` seconds (like the recorder), or on
SIGINT/SIGTERM, always flushing the ``.rrd``. With ``--stats-file`` it
writes its counters (``received``, ``logged``, ``dropped_invalid`` per key).

Live data go out in small pieces (a flush a second, one chunk per entity), so
the saved file holds many tiny chunks — about ten times the size of the same
recording replayed. At the end the file is compacted with ``rerun rrd
optimize`` (bounded by ``--optimize-timeout-s``; written beside and moved over
the original only once it is complete, so a failure keeps the original).
"""

from __future__ import annotations

import argparse
import collections
import logging
import os
import queue
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from grid.errors import BusError, MessageError
from grid.ghg import GhgFactors
from grid.protocol import messages as m
from grid.runtime.bus import open_bus
from grid.runtime.logsetup import configure_logging
from grid.runtime.proc import StopFlag, add_common_args, connect_endpoints, watch_parent, write_stats
from grid.viewer.colours import DEFAULT_FIELD_SCALE_K
from grid.viewer.layout import RunLayout
from grid.viewer.replay import open_recording, rerun_executable
from grid.viewer.views import GridViews

log = logging.getLogger("grid.viewer.live_view")

#: Flush buffered series to the viewer / file at least this often [s].
FLUSH_INTERVAL_S = 1.0


def compact_rrd(path: Path, timeout_s: float = 20.0) -> bool:
    """Rewrite ``path`` with ``rerun rrd optimize`` (compacted chunks); False (original kept) on any failure."""
    exe = rerun_executable()
    if exe is None or not path.exists():
        return False
    tmp = path.with_name(path.name + ".optimizing")
    before = path.stat().st_size
    try:
        done = subprocess.run(
            [exe, "rrd", "optimize", str(path), "-o", str(tmp)],
            capture_output=True,
            timeout=timeout_s,
            env=dict(os.environ, RERUN_ANALYTICS="0"),
        )
        ok = done.returncode == 0 and tmp.exists() and tmp.stat().st_size > 0
        if not ok:
            log.warning(
                "rrd optimize failed (%s); keeping %s as written",
                done.stderr.decode(errors="replace").strip()[-300:],
                path,
            )
            return False
        os.replace(tmp, path)
    except (OSError, subprocess.TimeoutExpired) as exc:
        log.warning("rrd optimize did not complete (%s); keeping %s as written", exc, path)
        return False
    finally:
        tmp.unlink(missing_ok=True)
    log.info("compacted %s: %.1f MB -> %.1f MB", path, before / 1e6, path.stat().st_size / 1e6)
    return True


@dataclass
class LiveStats:
    received: int = 0
    logged: int = 0
    ignored: int = 0
    dropped_invalid: collections.Counter[str] = field(default_factory=collections.Counter)

    def to_dict(self, run_id: str, rrd: Path) -> dict[str, Any]:
        return {
            "process": "live_view",
            "run_id": run_id,
            "rrd": str(rrd),
            "received": self.received,
            "logged": self.logged,
            "ignored": self.ignored,
            "dropped_invalid": dict(self.dropped_invalid),
            "published": {},
        }


def token_key(run_id: str) -> str:
    return m.Keys(run_id).service_alive("live_view")


def run_view(
    inbox: queue.Queue[tuple[str, bytes]],
    stop: StopFlag,
    run_id: str,
    rrd: Path,
    *,
    spawn: bool = False,
    linger_s: float = 1.0,
    stats_file: str | None = None,
    field_scale_k: float | None = None,
    optimize_timeout_s: float = 20.0,
) -> LiveStats:
    """Consume ``(key, payload)`` samples from ``inbox`` into a recording until the run ends."""
    keys = m.Keys(run_id)
    stats = LiveStats()
    rec, viewer = open_recording(rrd, spawn=spawn, recording_id=run_id, name=f"{run_id} (live)")
    run_dir = Path(rrd).parent  # the launcher's run folder: scenario.json is beside the .rrd
    views = GridViews(
        rec,
        field_scale_k=field_scale_k or DEFAULT_FIELD_SCALE_K,
        ghg=GhgFactors.from_run_dir(run_dir),
        layout=RunLayout.from_run_dir(run_dir),
        flush_interval_s=FLUSH_INTERVAL_S,
    )
    log.info("live view of %s -> %s%s", keys.all, rrd, " and a spawned viewer" if viewer else "")
    ended_at: float | None = None
    last_sample = time.monotonic()
    last_stats = 0.0
    try:
        while True:
            try:
                key, payload = inbox.get(timeout=0.1)
            except queue.Empty:
                idle = time.monotonic() - last_sample
                if stop.is_set():
                    break
                if ended_at is not None and idle >= linger_s:
                    log.info("run ended; no sample for %.1f s: finishing", idle)
                    break
                views.flush()
                continue
            last_sample = time.monotonic()
            _handle(views, stats, key, payload)
            if key == keys.run_end:
                ended_at = last_sample
            if stop.is_set():
                break
            if time.monotonic() - last_stats > 1.0:
                write_stats(stats_file, stats.to_dict(run_id, rrd))
                last_stats = time.monotonic()
        # what already arrived is not lost on a stop request
        while True:
            try:
                key, payload = inbox.get_nowait()
            except queue.Empty:
                break
            _handle(views, stats, key, payload)
    finally:
        views.close()
        rec.flush()
        rec.disconnect()
        write_stats(stats_file, stats.to_dict(run_id, rrd))
    log.info(
        "live view: %d samples, %d logged, %d invalid dropped, %d ignored; saved %s",
        stats.received,
        stats.logged,
        sum(stats.dropped_invalid.values()),
        stats.ignored,
        rrd,
    )
    if optimize_timeout_s > 0:
        compact_rrd(Path(rrd), optimize_timeout_s)
    return stats


def _handle(views: GridViews, stats: LiveStats, key: str, payload: bytes) -> None:
    stats.received += 1
    type_name = m.expected_type(key)
    if type_name is None:
        stats.ignored += 1
        return
    try:
        msg = m.decode(payload, m.MESSAGE_TYPES[type_name])
    except MessageError as exc:
        stats.dropped_invalid[key] += 1
        log.warning("dropped invalid message on %s: %s", key, exc)
        return
    try:
        views.log(msg)
    except Exception:  # a view bug must not end the live view: count the message as not logged
        stats.dropped_invalid[key] += 1
        log.exception("could not log %s from %s", msg.TYPE, key)
        return
    stats.logged += 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m grid.viewer.live_view", description=__doc__.splitlines()[0])
    add_common_args(p)
    p.add_argument("--rrd", required=True, type=Path, help="the .rrd file to save (e.g. logs/RUN/recording.rrd)")
    p.add_argument("--spawn", action="store_true", help="also start a Rerun viewer and stream to it")
    p.add_argument(
        "--linger-s", type=float, default=1.0, help="after RunEnd, finish once no sample came for this long [s]"
    )
    p.add_argument(
        "--field-scale-k", type=float, default=None, help="half-width of the ΔT colour scale [K] (default 6)"
    )
    p.add_argument(
        "--optimize-timeout-s",
        type=float,
        default=20.0,
        help="compact the saved .rrd at the end within this time (0: do not) [s]",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args.log_level, process_name="live_view")
    stop = StopFlag().install()
    if args.parent_pid:
        watch_parent(stop, args.parent_pid)

    inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()
    try:
        bus = open_bus(connect_endpoints(args), "live_view", args.zenoh_config)
    except BusError as exc:
        print(f"live_view: error: {exc}", file=sys.stderr)
        return 2
    try:
        bus.subscribe(m.Keys(args.run_id).all, lambda key, payload: inbox.put((key, payload)))
        bus.declare_token(token_key(args.run_id))
        run_view(
            inbox,
            stop,
            args.run_id,
            args.rrd,
            spawn=args.spawn,
            linger_s=args.linger_s,
            stats_file=args.stats_file,
            field_scale_k=args.field_scale_k,
            optimize_timeout_s=args.optimize_timeout_s,
        )
    finally:
        bus.close()
    stop.ignore_late()  # the log is finished: a SIGTERM during teardown must not end it by the signal
    return 0


if __name__ == "__main__":
    sys.exit(main())
