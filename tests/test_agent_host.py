"""Agent hosts (agents/host.py): one import, one forked process per building, each its own failure."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from agents.host import parse_ids
from grid.errors import ConfigError
from grid.protocol.scenario import scenario_path
from grid.runtime.hosts import host_groups
from tests.procutil import kill_tree, run_pids, wait_until

PERIODS = 40


def test_parse_ids_ranges_and_lists() -> None:
    assert parse_ids("b001-b003") == ["b001", "b002", "b003"]
    assert parse_ids("b01,b02,b07") == ["b01", "b02", "b07"]
    assert parse_ids("b08-b10,b01") == ["b08", "b09", "b10", "b01"]
    with pytest.raises(ConfigError, match="--ids"):
        parse_ids("b03-b01")
    with pytest.raises(ConfigError, match="b99"):
        parse_ids("b01,b99", known=["b01", "b02"])


def test_host_groups_even() -> None:
    ids = [f"b{i:03d}" for i in range(1, 101)]
    groups = host_groups(ids, 40)
    assert [len(g) for g in groups] == [34, 34, 32]
    assert sum(groups, []) == ids
    assert host_groups(ids[:5], 50) == [ids[:5]]


def _five(tmp: Path) -> Path:
    """The smoke scenario with 5 buildings on one host, long enough to kill something mid-run."""
    text = scenario_path("smoke").read_text()
    text = text.replace("count = 3", "count = 5\nper_host = 5").replace("periods = 8", f"periods = {PERIODS}")
    path = tmp / "five.toml"
    path.write_text(text)
    return path


def _start(tmp: Path) -> tuple[subprocess.Popen, Path]:
    out = tmp / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "grid", "run", str(_five(tmp)), "--out", str(out), "--no-live-view"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    return proc, out


def _applied(out: Path, bid: str) -> int:
    try:
        return int(json.loads((out / "proc" / f"agent-{bid}.json").read_text())["applied_through"])
    except (OSError, ValueError, KeyError):
        return -1


def _finish(proc: subprocess.Popen, out: Path, timeout_s: float = 90.0) -> dict:
    try:
        proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            kill_tree([proc.pid, *run_pids(out).values()])
            proc.wait(timeout=10)
    return json.loads((out / "summary.json").read_text())


@pytest.mark.processes
def test_one_killed_building_does_not_take_its_host_down(tmp_path: Path) -> None:
    proc, out = _start(tmp_path)
    try:
        pids = wait_until(lambda: run_pids(out), 60.0, what="processes.json")
        assert "agent-host-00" in pids and all(f"agent-b{i}" in pids for i in ("01", "02", "03", "04", "05"))
        assert len({pids[f"agent-b0{i}"] for i in range(1, 6)}) == 5  # five processes
        wait_until(lambda: _applied(out, "b02") >= 1, 60.0, what="b02 applied period 1")
        os.kill(pids["agent-b02"], signal.SIGKILL)
        summ = _finish(proc, out)
    except BaseException:
        kill_tree([proc.pid, *run_pids(out).values()])
        raise
    assert summ["periods_completed"] == PERIODS
    assert [x["agent"] for x in summ["lost_agents"]] == ["b02"]
    assert summ["exit_codes"]["agent-b02"] == -signal.SIGKILL
    for bid in ("b01", "b03", "b04", "b05"):
        assert summ["exit_codes"][f"agent-{bid}"] == 0
        assert _applied(out, bid) == PERIODS - 1
    host = json.loads((out / "proc" / "agent-host-00.json").read_text())
    assert host["buildings"]["b02"]["exit_code"] == -signal.SIGKILL
    assert all(host["buildings"][b]["pid"] == summ["processes"][f"agent-{b}"] for b in host["buildings"])


@pytest.mark.processes
def test_a_killed_host_takes_its_buildings_down_and_they_are_reported_lost(tmp_path: Path) -> None:
    proc, out = _start(tmp_path)
    try:
        pids = wait_until(lambda: run_pids(out), 60.0, what="processes.json")
        wait_until(lambda: _applied(out, "b01") >= 1, 60.0, what="b01 applied period 1")
        # the coordinator is held (SIGSTOP) until the host's buildings are gone, so the run cannot
        # reach its last period before the kill however fast the machine is
        os.kill(pids["coordinator"], signal.SIGSTOP)
        try:
            os.kill(pids["agent-host-00"], signal.SIGKILL)
            buildings = [pids[f"agent-b0{i}"] for i in range(1, 6)]

            def gone() -> bool:
                for pid in buildings:
                    try:
                        os.kill(pid, 0)
                    except ProcessLookupError:
                        continue
                    return False
                return True

            wait_until(gone, 30.0, what="the host's buildings ended")
        finally:
            os.kill(pids["coordinator"], signal.SIGCONT)
        summ = _finish(proc, out)
    except BaseException:
        kill_tree([proc.pid, *run_pids(out).values()])
        raise
    assert sorted(x["agent"] for x in summ["lost_agents"]) == [f"b0{i}" for i in range(1, 6)]
    assert summ["periods_completed"] < PERIODS
    assert summ["exit_codes"]["agent-host-00"] == -signal.SIGKILL


def test_the_hosts_warm_up_leaves_every_building_types_profiles_to_its_forked_children() -> None:
    """With the standard load profiles the host computes one building of each type before it forks:
    every building's demand and climatology then come from the cache (no new BDEW profile)."""
    from agents import building_demand as ap
    from agents import demand as dm
    from agents.host import _warm_up
    from grid.protocol.scenario import load_scenario

    sc = load_scenario("city-smoke")
    assert sc.demand.model == "standard_profiles"
    dm._bdew_year.cache_clear()
    _warm_up(sc, sc.building_ids)
    warm = dm._bdew_year.cache_info()
    assert warm.currsize > 0
    for bid in sc.building_ids:
        ap.building_demand_detail(sc, sc.site(bid))
        ap.building_climatology(sc, sc.site(bid))
    assert dm._bdew_year.cache_info().misses == warm.misses  # nothing computed again
