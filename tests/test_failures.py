"""Failure behaviour of `grid run` (DESIGN §6), with real processes on loopback.

One run shares three failures (a killed agent, a stopped agent, a malformed
plan message); the coordinator's death, SIGINT and a bad scenario file get
their own runs.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import psutil
import pytest
from mcap.reader import make_reader

from grid.protocol import messages as m
from grid.protocol.scenario import scenario_path
from grid.record.mcap_reader import iter_messages
from grid.runtime.bus import BusConfig, ZenohBus
from tests.procutil import kill_tree, run_pids, wait_until

pytestmark = pytest.mark.processes

GRID = [sys.executable, "-m", "grid"]


def _scenario(tmp: Path, name: str, **top) -> Path:
    text = scenario_path("smoke").read_text()
    raw = tomllib.loads(text)
    lines = [f"{k} = {json.dumps(v)}" for k, v in top.items()]
    # top-level keys must come before the first table
    body = "\n".join(x for x in text.splitlines() if not any(x.startswith(f"{k} =") for k in top))
    head, _, tail = body.partition("\n[")
    path = tmp / f"{name}.toml"
    path.write_text(head + "\n" + "\n".join(lines) + "\n\n[" + tail + "\n")
    assert raw["name"] == "smoke"
    return path


class Run:
    def __init__(self, scenario: Path | str, out: Path, *extra: str):
        self.out = out
        self.proc = subprocess.Popen(
            [*GRID, "run", str(scenario), "--out", str(out), "--no-live-view", *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.stdout = ""

    def pids(self) -> dict[str, int]:
        return wait_until(lambda: run_pids(self.out), 30.0, what="processes.json")

    def coord_periods(self) -> int:
        try:
            return json.loads((self.out / "proc" / "coordinator.json").read_text())["periods_completed"]
        except (OSError, ValueError, KeyError):
            return 0

    def wait_period(self, k: int, timeout_s: float = 60.0) -> None:
        wait_until(lambda: self.coord_periods() >= k, timeout_s, what=f"period {k}")

    def finish(self, timeout_s: float = 90.0) -> dict:
        try:
            self.stdout, _ = self.proc.communicate(timeout=timeout_s)
        finally:
            self.cleanup()
        return json.loads((self.out / "summary.json").read_text())

    def cleanup(self) -> None:
        if self.proc.poll() is None:
            kill_tree([self.proc.pid])
            self.proc.wait(timeout=10)
        kill_tree(list(run_pids(self.out).values()))


@pytest.fixture(scope="module")
def troubled_run(tmp_path_factory):
    """kill -9 of b02 at period 2, SIGSTOP of b03 at period 4, a malformed plan on b01's key; one
    ``python -m agents`` per building (the other runs fork their buildings from an agent host)."""
    tmp = tmp_path_factory.mktemp("troubled")
    run = Run(_scenario(tmp, "troubled", periods=10), tmp / "run", "--per-host", "1")
    try:
        pids = run.pids()
        run.wait_period(2)
        os.kill(pids["agent-b02"], signal.SIGKILL)
        run.wait_period(4)
        os.kill(pids["agent-b03"], signal.SIGSTOP)
        ep = json.loads((run.out / "processes.json").read_text())["endpoint"]
        run_id = json.loads((run.out / "processes.json").read_text())["run_id"]
        bus = ZenohBus(BusConfig.client(ep), "intruder")
        try:
            bus.publish_raw(m.Keys(run_id).plan("b01"), b'{"msg_type": "Plan", "u_m3_per_h": "lots"}')
            time.sleep(0.3)
        finally:
            bus.close()
        summary = run.finish(timeout_s=120)
    finally:
        run.cleanup()
    return run, summary


def test_killed_agent_is_named_with_its_period_and_the_run_completes(troubled_run):
    run, s = troubled_run
    assert s["periods_completed"] == 10, run.stdout
    assert not any(name.startswith("agent-host") for name in run_pids(run.out))  # a process per building
    lost = {x["agent"]: x["period"] for x in s["lost_agents"]}
    assert "b02" in lost and 2 <= lost["b02"] <= 4
    later = [p for p in s["coordination"] if p["period"] > lost["b02"] + 1]
    assert later and all("b02" not in p["agents"] for p in later)


def test_stopped_agent_meets_the_deadline_and_the_run_completes(troubled_run):
    run, s = troubled_run
    missed = [p["period"] for p in s["coordination"] if "b03" in p["missing"]]
    assert missed, "the stopped agent never missed a deadline"
    assert min(missed) >= 4
    late = [p for p in s["coordination"] if p["period"] == missed[0]][0]
    # the round waited the whole deadline for the stopped agent, and the deadline ended it (b03 never
    # came back): the run's completion shows it; the bound above is the aquifer's deadline, the next
    # longer wait a period has, only there to catch a round that waited on something else
    sc = json.loads((run.out / "scenario.json").read_text())["coordination"]
    wall = late["round_figures"][0]["wall_ms"]
    assert sc["round_deadline_ms"] - 1.0 <= wall < sc["aquifer_deadline_ms"], (wall, sc)
    assert s["exit_codes"]["coordinator"] == 0


def test_malformed_plan_is_dropped_and_counted(troubled_run):
    run, s = troubled_run
    key = m.Keys(s["run_id"]).plan("b01")
    assert s["dropped_invalid"] == 1 and s["dropped_invalid_by_key"] == {key: 1}
    assert s["dropped_invalid_by_process"]["coordinator"] == 1
    assert s["recorded"][key] == s["published"][key] == 10


def test_coordinator_gone_agents_go_on_locally_and_say_so(tmp_path):
    run = Run(_scenario(tmp_path, "headless", periods=10), tmp_path / "run")
    try:
        pids = run.pids()
        run.wait_period(3)
        os.kill(pids["coordinator"], signal.SIGKILL)
        s = run.finish(timeout_s=90)
    finally:
        run.cleanup()
    assert s["coordinator_lost"] and run.proc.returncode == 1
    assert set(s["local_control"]) == {"agent-b01", "agent-b02", "agent-b03"}
    assert all("coordinator gone" in why for why in s["local_control"].values())
    notices, local = [], set()
    for _topic, _schema, *_, data in iter_messages(run.out / "traffic.mcap"):
        msg = m.decode(data)
        if isinstance(msg, m.Notice) and "local MPC" in msg.text:
            notices.append(msg.sender)
        if isinstance(msg, m.Applied) and msg.local_only:
            local.add(msg.period)
    assert sorted(notices) == ["b01", "b02", "b03"]
    assert max(local) == 9 and min(local) >= 3
    assert s["aquifer"]["periods_stepped"] == 10  # the aquifer kept stepping on the local moves


def test_sigint_ends_every_process_and_leaves_a_readable_mcap(tmp_path):
    run = Run(_scenario(tmp_path, "long", periods=400), tmp_path / "run")
    try:
        pids = run.pids()
        run.wait_period(2)
        # the coordinator is held while the interrupt goes out: the run is mid-way however fast
        # the machine is, and it completes at most the period it was in. The launcher itself
        # resumes it, together with its SIGTERM (a SIGCONT from here would let it run on first)
        os.kill(pids["coordinator"], signal.SIGSTOP)
        held_at = run.coord_periods()
        os.kill(run.proc.pid, signal.SIGINT)
        s = run.finish(timeout_s=60)
    finally:
        run.cleanup()
    assert run.proc.returncode == 130 and s["interrupted"]
    for name, pid in pids.items():
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE, name
    with open(run.out / "traffic.mcap", "rb") as f:
        summary = make_reader(f).get_summary()  # finished properly: the seeking reader accepts it
    assert summary is not None and summary.statistics.message_count > 10
    assert 2 <= held_at <= s["periods_completed"] <= held_at + 1 < 400


def test_invalid_scenario_is_rejected_before_any_process_starts(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(scenario_path("smoke").read_text().replace("count = 3", "count = 0"))
    out = tmp_path / "never"
    res = subprocess.run([*GRID, "run", str(bad), "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "buildings.count = 0: allowed range [1, 200]" in res.stderr
    assert not out.exists()
    typo = tmp_path / "typo.toml"
    typo.write_text(scenario_path("smoke").read_text().replace("[aquifer]", "[aquifer]\ncell_sise_m = 5"))
    res = subprocess.run([*GRID, "run", str(typo), "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "aquifer.cell_sise_m" in res.stderr and "unknown key" in res.stderr
    assert not out.exists()
