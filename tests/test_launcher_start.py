"""The launcher's start order, without processes: every process is spawned before the
launcher waits for the observers, and the coordinator's first clock waits for both
observers' tokens (``--wait-for``), so that published = recorded still holds
(the end-to-end check of that invariant is in tests/test_run_smoke.py and
tests/test_replay.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from grid.launch import launcher as la
from grid.launch.processes import Child


class FakeBus:
    def subscribe(self, key: str, cb: Any) -> None:
        pass

    def subscribe_liveliness(self, key: str, cb: Any) -> None:
        pass

    def close(self) -> None:
        pass


class FakePopen:
    pid = 999_999

    def poll(self) -> int | None:
        return None


def start_without_processes(tmp_path: Path, monkeypatch, **opts: Any) -> tuple[la.Launcher, list[tuple[str, Any]]]:
    """``Launcher.start`` with spawning, the router, the bus and the waits replaced by a log of events."""
    events: list[tuple[str, Any]] = []
    # one process per building (a host's forked buildings need a real host to be adopted)
    opts.setdefault("buildings_per_host", 1)
    launcher = la.Launcher(la.RunOptions(out=tmp_path / "run", progress=None, **opts))

    def spawn(name: str, module: str, args: list[str], kind: str) -> Child:
        ch = Child(name, [module, *args], popen=FakePopen(), kind=kind)  # type: ignore[arg-type]
        launcher.children[name] = ch
        events.append(("spawn", (name, args)))
        return ch

    def start_router(name: str = "router") -> Child:
        launcher.endpoint = "tcp/127.0.0.1:1"
        return spawn(name, "grid.runtime.router", [], "router")

    monkeypatch.setattr(launcher, "_spawn", spawn)
    monkeypatch.setattr(launcher, "_start_router", start_router)
    monkeypatch.setattr(launcher, "_wait_observer", lambda name, required: events.append(("wait", name)))
    monkeypatch.setattr(launcher, "_write_processes", lambda: None)
    monkeypatch.setattr(la, "open_bus", lambda *a, **k: FakeBus())
    try:
        launcher.start()
    finally:
        launcher.rss.stop.set()  # the memory sampler's thread ends at once
        launcher.release_out()
    return launcher, events


def wait_fors(args: list[str]) -> list[str]:
    return [args[i + 1] for i, a in enumerate(args) if a == "--wait-for"]


@pytest.mark.parametrize("live_view", [None, False])
def test_every_process_starts_before_the_launcher_waits_for_the_observers(tmp_path, monkeypatch, live_view):
    launcher, events = start_without_processes(tmp_path, monkeypatch, scenario="smoke", live_view=live_view)
    spawned = [e[1][0] for e in events if e[0] == "spawn"]
    waited = [e[1] for e in events if e[0] == "wait"]
    first_wait = next(i for i, e in enumerate(events) if e[0] == "wait")
    assert all(e[0] == "spawn" for e in events[:first_wait]) and all(e[0] == "wait" for e in events[first_wait:])
    n = len(launcher.scenario.building_ids)
    assert spawned[0] == "router" and {"recorder", "aquifer", "coordinator"} <= set(spawned)
    assert len([s for s in spawned if s.startswith("agent-")]) == n
    coord_args = dict((e[1][0], e[1][1]) for e in events if e[0] == "spawn")["coordinator"]
    if live_view is None:  # the live view is started: the coordinator and the launcher wait for it too
        assert "live_view" in spawned and waited == ["recorder", "live_view"]
        assert sorted(wait_fors(coord_args)) == ["aquifer", "live_view", "recorder"]
    else:
        assert "live_view" not in spawned and waited == ["recorder"]
        assert sorted(wait_fors(coord_args)) == ["aquifer", "recorder"]


def test_observers_are_niced_only_once_subscribed(tmp_path, monkeypatch):
    launcher, events = start_without_processes(tmp_path, monkeypatch, scenario="smoke")
    niced: list[int] = []
    monkeypatch.setattr(la.os, "setpriority", lambda which, pid, prio: niced.append(prio))
    rec = launcher.children["recorder"]
    launcher.live.add(launcher.keys.service_alive("recorder"))
    launcher.OBSERVER_READY_S = 1.0
    la.Launcher._wait_observer(launcher, "recorder", required=True)
    assert niced == [launcher.NICE[rec.kind]]
