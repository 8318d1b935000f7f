"""Helpers for tests that start real processes: free ports (port 0, bound by the router itself),
bounded waits, clean-up by pid."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

#: deadlines for test runs that must not miss one: far beyond any step of a test scenario (a round
#: there takes well under a second), only there to end a hung run, so a loaded machine gives
#: the same run as an idle one (the shipped smoke scenario's 3 s / 2 s are for seeing a deadline)
GENEROUS_DEADLINES = {
    "round_deadline_ms": 120_000.0,
    "applied_deadline_ms": 60_000.0,
    "aquifer_deadline_ms": 300_000.0,
    "startup_timeout_s": 300.0,
    "coordinator_timeout_s": 600.0,
}


def generous_deadlines(text: str) -> str:
    """A scenario file's text with :data:`GENEROUS_DEADLINES` in its ``[coordination]`` table."""
    import re

    for key, value in GENEROUS_DEADLINES.items():
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value!r}", text)
        if n == 0:
            text, n = re.subn(r"(?m)^\[coordination\]$", f"[coordination]\n{key} = {value!r}", text)
        assert n == 1, key
    return text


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
    """A Python Zenoh router on 127.0.0.1:port; without a port the operating system picks a free
    one as the router binds it (port 0, read back from its ready file), so tests running in
    parallel never race for a port."""
    tmp = tempfile.TemporaryDirectory(prefix="router-")
    ready = Path(tmp.name) / "ready.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "grid.runtime.router",
            "--listen",
            f"tcp/127.0.0.1:{port or 0}",
            "--ready-file",
            str(ready),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:

        def endpoint() -> str | None:
            if proc.poll() is not None:
                raise RuntimeError(f"router ended with status {proc.returncode}")
            try:
                return json.loads(ready.read_text())["endpoints"][0]
            except (OSError, ValueError, KeyError, IndexError):
                return None

        ep = wait_until(endpoint, 20.0, what="router ready file")
        bound = int(ep.rsplit(":", 1)[1])

        def listening():
            try:
                with socket.create_connection(("127.0.0.1", bound), timeout=0.2):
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
        tmp.cleanup()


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


def run_grids(runs: list[tuple[list[str], Path]], timeout_s: float) -> list[tuple[int, str]]:
    """Several :func:`run_grid` at the same time (each its own launcher, router and free port).

    A run of a few buildings keeps about one core busy, so two runs of one fixture side
    by side take little longer than the slower one; each is bounded by ``timeout_s`` and
    cleaned up by :func:`run_grid` whatever happens to the other.
    """
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=len(runs)) as pool:
        futures = [pool.submit(run_grid, args, out, timeout_s) for args, out in runs]
        return [f.result() for f in futures]


def run_algorithms(
    scenario: str | Path, folder: Path, algorithms: tuple[str, ...], timeout_s: float
) -> dict[str, tuple[Path, int, str]]:
    """``grid run SCENARIO --algorithm A`` for each of ``algorithms`` at once (:func:`run_grids`),
    each into ``folder / A`` without the live view: ``{A: (its folder, exit code, output)}``."""
    runs = [
        (["run", str(scenario), "--algorithm", alg, "--out", str(folder / alg), "--no-live-view"], folder / alg)
        for alg in algorithms
    ]
    results = run_grids(runs, timeout_s)
    return {alg: (folder / alg, rc, stdout) for alg, (rc, stdout) in zip(algorithms, results)}
