"""Helpers for tests that start real processes: free ports, bounded waits, clean-up by pid."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(cond: Callable[[], object], timeout_s: float, poll_s: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(poll_s)
    raise TimeoutError(f"{what} not reached within {timeout_s} s")


def kill_tree(pids: list[int]) -> None:
    """SIGCONT + SIGKILL each pid (and its session, started with start_new_session)."""
    for pid in pids:
        for sig in (signal.SIGCONT, signal.SIGKILL):
            try:
                os.killpg(pid, sig)
            except (ProcessLookupError, PermissionError):
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass


@contextmanager
def router(port: int | None = None) -> Iterator[str]:
    """A Python Zenoh router on 127.0.0.1:port (free port when None)."""
    port = port or free_port()
    ep = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "grid.runtime.router", "--listen", ep],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:

        def listening():
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                    return True
            except OSError:
                return False

        wait_until(listening, 20.0, what="router listening")
        yield ep
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            kill_tree([proc.pid])
            proc.wait(timeout=5)


def run_pids(out: Path) -> dict[str, int]:
    import json

    try:
        return json.loads((out / "processes.json").read_text())["processes"]
    except (OSError, ValueError, KeyError):
        return {}


def run_grid(args: list[str], out: Path, timeout_s: float) -> tuple[int, str]:
    """``python -m grid ARGS`` to its end, bounded by ``timeout_s``; stdout and stderr joined.

    Whatever happens, every process of the run (by the pids in ``out/processes.json``)
    and the launcher itself are killed before this returns or raises.
    """
    proc = subprocess.Popen(
        [sys.executable, "-m", "grid", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, _ = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            kill_tree([proc.pid, *run_pids(out).values()])
            proc.wait(timeout=10)
    return proc.returncode, stdout
