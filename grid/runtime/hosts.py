"""The launcher's side of agent hosts (``python -m agents --ids ...``, see ``agents/host.py``).

A host forks its buildings itself, so the launcher holds no ``Popen`` for them.
:class:`HostedProcess` stands in for one: it knows the building's pid (from the
host's statistics file) and its exit status (the host reaps its children and
rewrites the file whenever one ends), and it signals the pid directly. The
launcher can then treat every building as a process of its own: pid in
``processes.json`` and ``summary.json``, exit code, statistics file, a kill by pid.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

from grid.errors import ConfigError
from grid.runtime.proc import read_stats

__all__ = ["HostedProcess", "host_groups", "wait_host_pids"]


def host_groups(ids: list[str], per_host: int) -> list[list[str]]:
    """``ids`` in consecutive groups of at most ``per_host`` (as even as possible)."""
    if per_host < 1:
        raise ConfigError("per_host", per_host, "an integer >= 1")
    n_hosts = -(-len(ids) // per_host)
    size = -(-len(ids) // max(n_hosts, 1))
    return [ids[i : i + size] for i in range(0, len(ids), size)]


class _HostStats:
    """The host's statistics file, re-read only when it changed."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._mtime: int | None = None
        self.data: dict[str, Any] = {}

    def buildings(self) -> dict[str, Any]:
        try:
            mt = os.stat(self.path).st_mtime_ns
        except OSError:
            return {}
        if mt != self._mtime:
            data = read_stats(self.path)
            if data is not None:
                self.data, self._mtime = data, mt
        return dict(self.data.get("buildings") or {})


def wait_host_pids(
    stats_path: Path, ids: list[str], host: subprocess.Popen[bytes], timeout_s: float
) -> dict[str, int] | None:
    """The pids of a host's buildings once it forked them all; None when the host ended or time ran out."""
    st = _HostStats(stats_path)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        b = st.buildings()
        if all(i in b for i in ids):
            return {i: int(b[i]["pid"]) for i in ids}
        if host.poll() is not None:
            return None
        time.sleep(0.02)
    return None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class HostedProcess:
    """A ``subprocess.Popen`` look-alike for a building forked by an agent host."""

    def __init__(self, pid: int, building_id: str, host: subprocess.Popen[bytes], host_stats: Path) -> None:
        self.pid = pid
        self.building_id = building_id
        self.host = host
        self._stats = _HostStats(host_stats)
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is not None:
            return self.returncode
        code = (self._stats.buildings().get(self.building_id) or {}).get("exit_code")
        if code is not None:
            self.returncode = int(code)
        elif self.host.poll() is not None and not _pid_alive(self.pid):
            # the host is gone without a word on this building (it was killed): the death
            # signal ended the building; its status went to whoever reaped it
            self.returncode = -signal.SIGKILL if self.host.returncode == -signal.SIGKILL else -1
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"building {self.building_id}", timeout or 0.0)
            time.sleep(0.05)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)
