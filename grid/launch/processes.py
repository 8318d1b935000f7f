"""The launcher's process set: one :class:`Child` per OS process of a run, and what is done to them.

* :func:`spawn_child` starts one ``python -m MODULE`` in its own session, its
  output into ``DIR/proc/<name>.log``;
* :func:`terminate` ends a group (SIGCONT, SIGTERM, then SIGKILL after a timeout);
* :func:`newest` and :func:`service_chains` read the set: a restarted service
  (``recorder.1``, ``aquifer.2``) replaces the one before but stays in the set;
* :func:`write_processes_file` is ``DIR/processes.json``;
* :func:`renice` lowers an observer's priority (:data:`NICE`);
* :class:`RssSampler` follows the peak memory of the whole run.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import psutil

from grid.errors import GridError
from grid.runtime.hosts import HostedProcess, wait_host_pids
from grid.runtime.proc import read_stats
from grid.threads import one_blas_thread

log = logging.getLogger("grid.launch.processes")

#: how long the launcher waits for a process it killed (SIGKILL) before it goes on [s]
KILL_WAIT_S = 60.0

#: processes that only observe the run get a lower CPU priority once they are
#: subscribed (their token seen), so that on a small machine they do not delay the
#: agents' solves inside a round
NICE = {"recorder": 10, "view": 10}

#: the services that are restarted and so may have several incarnations (one chain each)
RESTARTED_KINDS = ("router", "recorder", "aquifer")


class ProcessHandle(Protocol):
    """What the launcher needs of a process: a :class:`subprocess.Popen`, or a building of an agent host
    (:class:`grid.runtime.hosts.HostedProcess`)."""

    @property
    def pid(self) -> int: ...
    def poll(self) -> int | None: ...
    def wait(self, timeout: float | None = None) -> int: ...
    def send_signal(self, sig: int) -> None: ...
    def kill(self) -> None: ...


@dataclass
class Child:
    """One process of the run: its name, command line, files and kind (``router``, ``recorder``,
    ``view``, ``aquifer``, ``coordinator``, ``agent``, ``hosted``)."""

    name: str
    argv: list[str]
    popen: ProcessHandle | None = None
    log_path: Path | None = None
    stats_path: Path | None = None
    kind: str = ""

    @property
    def pid(self) -> int:
        return self.popen.pid if self.popen else -1

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.popen is None else self.popen.poll()


def child_env() -> dict[str, str]:
    """The environment of a child: unbuffered output, one BLAS / OpenMP thread.

    The run's parallelism is its processes, and a thread pool in each of a dozen
    processes only oversubscribes the cores.
    """
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    one_blas_thread(env)
    return env


def spawn_child(name: str, module: str, args: list[str], kind: str, proc_dir: Path) -> Child:
    """Start ``python -m module args`` as ``name`` in a session of its own, output into ``proc_dir/name.log``."""
    log_path = proc_dir / f"{name}.log"
    argv = [sys.executable, "-m", module, *args]
    ch = Child(name, argv, log_path=log_path, stats_path=proc_dir / f"{name}.json", kind=kind)
    fh = open(log_path, "ab")
    try:
        ch.popen = subprocess.Popen(
            argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=child_env(), start_new_session=True
        )
    finally:
        fh.close()
    log.debug("started %s (pid %d): %s", name, ch.pid, " ".join(argv))
    return ch


def terminate(children: list[Child], timeout_s: float = 10.0) -> None:
    """End ``children``: SIGCONT and SIGTERM to each, then SIGKILL to those still there after ``timeout_s``."""
    for c in children:
        if c.popen is not None and c.alive():
            try:
                os.kill(c.pid, signal.SIGCONT)  # a stopped process cannot handle SIGTERM
                c.popen.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + timeout_s
    for c in children:
        if c.popen is None:
            continue
        try:
            c.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s (pid %d) did not end; killing it", c.name, c.pid)
            c.popen.kill()
            try:
                # a killed process with a large address space can take its time to go on a
                # loaded machine (seen: an agent host of 50 buildings at load 180)
                c.popen.wait(timeout=KILL_WAIT_S)
            except subprocess.TimeoutExpired:
                log.error("%s (pid %d) still there %.0f s after SIGKILL; going on", c.name, c.pid, KILL_WAIT_S)


def wait_or_terminate(child: Child, wait_s: float, timeout_s: float) -> None:
    """Give ``child`` ``wait_s`` to end by itself, then :func:`terminate` it."""
    if child.popen is None:
        return
    try:
        child.popen.wait(timeout=wait_s)
    except subprocess.TimeoutExpired:
        terminate([child], timeout_s=timeout_s)


def of_kind(children: Iterable[Child], kind: str) -> list[Child]:
    """The children of one kind, in start order."""
    return [c for c in children if c.kind == kind]


def newest(children: Iterable[Child], kind: str) -> Child | None:
    """The newest child of a kind (a restarted service replaces the one before)."""
    found = of_kind(children, kind)
    return found[-1] if found else None


def service_chains(children: Iterable[Child]) -> list[list[Child]]:
    """The run's services, each as its incarnations in start order: a restarted service's
    (router, recorder, aquifer) are one chain; every other process is one of its own."""
    chains: dict[str, list[Child]] = {}
    for c in children:
        chains.setdefault(c.kind if c.kind in RESTARTED_KINDS else c.name, []).append(c)
    return list(chains.values())


def write_processes_file(out: Path, run_id: str, endpoint: str, children: Iterable[Child]) -> None:
    """``out/processes.json``: every process started so far (restarted services included)."""
    info = {
        "run_id": run_id,
        "endpoint": endpoint,
        "launcher": os.getpid(),
        "processes": {c.name: c.pid for c in children},
    }
    tmp = out / "processes.json.tmp"
    tmp.write_text(json.dumps(info, indent=1))
    os.replace(tmp, out / "processes.json")


def renice(ch: Child) -> None:
    """Lower an observer's priority to its :data:`NICE` value (other kinds are left as they are)."""
    if ch.kind in NICE:
        try:
            os.setpriority(os.PRIO_PROCESS, ch.pid, NICE[ch.kind])
        except OSError:
            pass


class RssSampler:
    """The peak resident memory of the launcher and its live children, sampled every 0.25 s on a thread."""

    def __init__(self, pids: Callable[[], list[int]]) -> None:
        self._pids = pids
        self.peak_mb = 0.0
        self.stop = threading.Event()

    def start(self) -> None:
        threading.Thread(target=self._run, name="rss", daemon=True).start()

    def _run(self) -> None:
        procs: dict[int, Any] = {}
        while not self.stop.wait(0.25):
            total = 0
            for pid in [os.getpid(), *self._pids()]:
                try:
                    p = procs.get(pid) or procs.setdefault(pid, psutil.Process(pid))
                    total += p.memory_info().rss
                except (psutil.NoSuchProcess, psutil.AccessDenied):
                    procs.pop(pid, None)
            self.peak_mb = max(self.peak_mb, total / 2**20)


def adopt_hosted(hosts: list[tuple[Child, list[str]]], proc_dir: Path, timeout_s: float = 120.0) -> list[Child]:
    """Each building of each agent host as a child of its own (its pid from the host's statistics)."""
    adopted: list[Child] = []
    for host, group in hosts:
        assert isinstance(host.popen, subprocess.Popen) and host.stats_path is not None
        pids = wait_host_pids(host.stats_path, group, host.popen, timeout_s=timeout_s)
        if pids is None:
            raise GridError(f"{host.name} did not start its buildings (see {host.log_path})")
        for bid, pid in pids.items():
            hosted: ProcessHandle = HostedProcess(pid, bid, host.popen, host.stats_path)
            adopted.append(
                Child(
                    f"agent-{bid}",
                    host.argv,
                    popen=hosted,
                    log_path=proc_dir / f"agent-{bid}.log",
                    stats_path=proc_dir / f"agent-{bid}.json",
                    kind="hosted",
                )
            )
    return adopted


def run_going(children: Iterable[Child]) -> bool:
    """Is anything that drives the run still alive (the newest coordinator, or an agent process)?"""
    children = list(children)
    coord = newest(children, "coordinator")
    return (coord is not None and coord.alive()) or any(c.alive() for c in of_kind(children, "agent"))


def periods_completed(children: Iterable[Child]) -> int:
    """The periods the newest coordinator completed so far (from its statistics file; 0 without)."""
    coord = newest(children, "coordinator")
    st = read_stats(coord.stats_path) if coord is not None and coord.stats_path else None
    return int((st or {}).get("periods_completed", 0))
