"""Helpers shared by the process mains (router, recorder, agents, coordinator, aquifer).

* :class:`StopFlag` — SIGINT/SIGTERM set a flag instead of raising, so every
  process finishes its work (closes its Zenoh session, finalizes its files).
* :func:`watch_parent` — a process started by ``grid run`` exits when the
  launcher dies (it was re-parented), so no orphan keeps running.
* :func:`write_stats` — each process writes its counters (``published`` per
  key expression, drops, ...) as JSON, atomically, after every period and at
  exit; the launcher sums them into ``summary.json``. A process killed with
  ``kill -9`` loses at most its last period's counts.
* :func:`add_common_args` — the ``--connect`` / ``--run-id`` / ... options
  every process shares (like the zenoh examples' ``common.py``).
* :func:`run_scenario_process` — the start-up and shutdown every scenario
  process (agent, aquifer, coordinator) shares: logging, stop flag, parent
  watch, scenario, bus, one-line errors with exit status 2, bus closed.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

from grid.errors import GridError
from grid.runtime.bus import open_bus
from grid.runtime.logsetup import configure_logging

log = logging.getLogger(__name__)


class StopFlag:
    """Set by SIGINT/SIGTERM (once installed); ``wait`` sleeps until set."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signal: int | None = None

    def install(self) -> StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)
        return self

    def _handler(self, signum: int, frame: FrameType | None) -> None:  # noqa: ARG002
        self.signal = signum
        self._event.set()

    def set(self) -> None:
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._event.wait(timeout)

    def __bool__(self) -> bool:
        return self._event.is_set()

    def ignore_late(self) -> None:
        """Ignore SIGINT and SIGTERM from now on: the process has saved what it holds and is leaving.

        The launcher gives a process (the recorder, the live view, the aquifer) a few
        seconds to end by itself after the run, then sends SIGTERM. One that comes while
        the interpreter tears down (Zenoh's threads, the modules) would end the process by
        the signal (exit status -15) although its work is saved: at its finalisation Python
        resets the handlers it installed to the default action, but leaves an ignored
        signal ignored. A process that hangs there still gets the launcher's SIGKILL.
        Called by :func:`run_scenario_process` after its ``serve`` and by the observers'
        ``main`` after their file is complete.
        """
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)


def watch_parent(stop: StopFlag, parent_pid: int, poll_s: float = 1.0) -> threading.Thread:
    """Set ``stop`` when ``parent_pid`` is gone (our parent changed)."""

    def _watch() -> None:
        while not stop.wait(poll_s):
            if os.getppid() != parent_pid:
                log.warning("parent %d is gone; stopping", parent_pid)
                stop.set()
                return

    t = threading.Thread(target=_watch, name="parent-watch", daemon=True)
    t.start()
    return t


def write_stats(path: str | os.PathLike[str] | None, stats: dict[str, Any]) -> None:
    """Write ``stats`` as JSON to ``path`` atomically (no-op without a path)."""
    if not path:
        return
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(stats, indent=1, sort_keys=True, default=str))
    os.replace(tmp, p)


def read_stats(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    try:
        stats: dict[str, Any] | None = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return stats


def add_common_args(parser: argparse.ArgumentParser, *, need_run_id: bool = True) -> None:
    parser.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable); default from $GRID_CONNECT or tcp/127.0.0.1:7447",
    )
    parser.add_argument(
        "--zenoh-config",
        default=None,
        metavar="FILE",
        help="a Zenoh JSON5 config file (TLS, auth, access control); "
        "endpoints and scouting set here are applied on top",
    )
    if need_run_id:
        parser.add_argument(
            "--run-id",
            default=os.environ.get("GRID_RUN_ID"),
            required=os.environ.get("GRID_RUN_ID") is None,
            help="run identifier (the ates/<run_id>/ key space); default $GRID_RUN_ID",
        )
    parser.add_argument(
        "--stats-file",
        default=None,
        metavar="PATH",
        help="write this process's counters (JSON) here after each period and at exit",
    )
    parser.add_argument(
        "--parent-pid", type=int, default=None, help="exit when this parent process is gone (set by the launcher)"
    )
    parser.add_argument("--log-level", default=None)


def connect_endpoints(args: argparse.Namespace) -> list[str]:
    if args.connect:
        return list(args.connect)
    env = os.environ.get("GRID_CONNECT")
    if env:
        return [e.strip() for e in env.split(",") if e.strip()]
    return ["tcp/127.0.0.1:7447"]


def now_ms() -> float:
    return time.perf_counter() * 1000.0


def run_scenario_process(name: str, args: argparse.Namespace, serve: Callable[[Any, Any, StopFlag], int | None]) -> int:
    """Run one scenario process: ``serve(bus, scenario, stop)`` between a clean start and close.

    Configures logging, installs the :class:`StopFlag`, watches the parent
    (``--parent-pid``), loads ``args.scenario`` and opens the bus as ``name``.
    A :class:`grid.errors.GridError` anywhere prints ``<name>: error: ...`` on
    one line and gives exit status 2; the bus is closed in every case.
    """
    # here, not at the top: the router and the recorder import this module and never read a
    # scenario (pydantic and numpy would add to their start-up, which the launcher waits for)
    from grid.protocol.scenario import load_scenario

    configure_logging(args.log_level, process_name=name)
    stop = StopFlag().install()
    if args.parent_pid:
        watch_parent(stop, args.parent_pid)
    try:
        scenario = load_scenario(args.scenario)
        bus = open_bus(connect_endpoints(args), name, args.zenoh_config)
    except GridError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    try:
        return int(serve(bus, scenario, stop) or 0)
    except GridError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        bus.close()
        stop.ignore_late()  # done: a SIGTERM during teardown must not end it by the signal
