"""The output folder of one run: its run id, and the lock that keeps a second run out of it.

``DIR`` is refused when it already holds a run (one of :data:`RUN_MARKERS` or a
``traffic.*.mcap`` segment) or is locked by a live run (``DIR/run.lock``: an
exclusive ``flock`` held for the run's life, with the launcher's pid in it).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from pathlib import Path

from grid.errors import ConfigError

#: files that mean "this folder already holds a run"
RUN_MARKERS = ("summary.json", "processes.json", "traffic.mcap")
#: the lock file of a live run inside its folder
LOCK_NAME = "run.lock"


def new_run_id(scenario_name: str) -> str:
    """``<scenario>-<yyyymmdd-hhmmss>-<4 hex>``: the scenario's name made safe for a key chunk."""
    safe = "".join(c if c.isalnum() or c in "_.-" else "_" for c in scenario_name)[:24] or "run"
    return f"{safe}-{time.strftime('%Y%m%d-%H%M%S')}-{os.urandom(2).hex()}"


def runs_held(out: Path) -> list[str]:
    """The files in ``out`` that say it already holds a run (empty: a new or empty folder)."""
    return [n for n in RUN_MARKERS if (out / n).exists()] + sorted(p.name for p in out.glob("traffic.*.mcap"))


def claim_run_folder(out: Path) -> int:
    """Lock ``out/run.lock`` (flock, pid inside) and return its descriptor; refuse a folder in use or holding a run."""
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), "a folder (this is a file)")
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
        os.close(fd)
        raise ConfigError(
            "--out", str(out), f"a folder no live run uses (run.lock is held by the run of pid {holder})"
        ) from None
    held = runs_held(out)
    if held:
        os.close(fd)
        raise ConfigError("--out", str(out), f"a new or empty folder (it holds a run: {', '.join(held)})")
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def release_run_folder(out: Path, fd: int) -> None:
    """Remove ``out/run.lock`` and unlock it (the folder now holds a finished run)."""
    with contextlib.suppress(OSError):
        (out / LOCK_NAME).unlink()
    os.close(fd)
