"""The progress lines of ``grid run``: always into ``DIR/run.log``, onto stdout while it is open.

A closed standard output (``grid run | head``) does not stop the run: the
stream's descriptor is pointed at ``/dev/null`` and progress goes on in the
log file. :func:`event_line` is the line a message seen by the launcher makes.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from pathlib import Path
from typing import TextIO

from grid.protocol import messages as m

log = logging.getLogger("grid.launch.progress")


def safe_print(text: str, stream: TextIO | None = None) -> bool:
    """Print one line; on a closed pipe, point the stream's descriptor at /dev/null and return False.

    A reader that went away (``grid run | head -3``) must not end the run, nor
    make the interpreter's final flush fail.
    """
    stream = sys.stdout if stream is None else stream
    try:
        print(text, file=stream, flush=True)
        return True
    except (BrokenPipeError, ValueError, OSError):
        with contextlib.suppress(OSError, ValueError, AttributeError):
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, stream.fileno())
            os.close(null)
        return False


class ProgressLog:
    """Where a run's progress lines go: ``run_log`` (opened on the first line) and ``stream`` while open."""

    def __init__(self, run_log: Path, stream: TextIO | None) -> None:
        self.path = run_log
        #: progress lines go here too (None: silent, or standard output was closed)
        self.stream = stream
        self._file: TextIO | None = None

    def write(self, text: str) -> None:
        """One progress line."""
        if self._file is None:
            with contextlib.suppress(OSError):
                self._file = open(self.path, "a", encoding="utf-8")
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.write(text + "\n")
                self._file.flush()
        if self.stream is not None and not safe_print(text, self.stream):
            log.info("standard output closed; progress goes on in %s", self.path)
            self.stream = None

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def event_line(kind: str, msg: m.Message, periods: int, elapsed_s: float) -> str | None:
    """The progress line of a message the launcher follows (None: it makes none).

    ``kind`` is what the launcher subscribed it as (``decision``, ``notice``,
    ``end``); ``periods`` the scenario's number of periods; ``elapsed_s`` the
    time since the launcher started.
    """
    if kind == "decision" and isinstance(msg, m.Decision):
        extra = ""
        if msg.missing_agents:
            extra += f"  missing {','.join(msg.missing_agents)}"
        return (
            f"period {msg.period + 1:>4}/{periods}  agents {len(msg.accepted_u_m3_per_h):>3}"
            f"  rounds {msg.rounds_used}  t {elapsed_s:7.1f} s{extra}"
        )
    if kind == "notice" and isinstance(msg, m.Notice) and msg.level in ("warning", "error"):
        return f"  {msg.sender}: {msg.text}"
    if kind == "end" and isinstance(msg, m.RunEnd):
        return f"run end: {msg.periods_completed} periods ({msg.reason})"
    return None
