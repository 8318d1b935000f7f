"""The launcher under operator mistakes and signals (issue: no silent data loss), with real processes.

Rows of the fault table covered here: SIGHUP / SIGTERM of ``grid run``, SIGINT,
``grid run | head -3``, two runs with the same ``--out``, two runs with the
same ``--port``, the coordinator killed.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from grid.protocol.scenario import scenario_path
from grid.record.mcap_reader import count_messages
from tests.procutil import generous_deadlines, kill_tree, run_pids, wait_until

pytestmark = pytest.mark.processes

GRID = [sys.executable, "-m", "grid"]


def scenario(tmp: Path, name: str, periods: int, *, short_deadlines: bool = False) -> Path:
    """The smoke scenario with another number of periods, and generous deadlines
    (tests.procutil.generous_deadlines) unless a test needs the smoke scenario's short ones
    to see a deadline at work."""
    text = scenario_path("smoke").read_text()
    assert tomllib.loads(text)["periods"] == 8
    path = tmp / f"{name}.toml"
    text = text.replace("periods = 8\n", f"periods = {periods}\n", 1)
    path.write_text(text if short_deadlines else generous_deadlines(text))
    return path


def start(scen: Path, out: Path, *extra: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    return subprocess.Popen(
        [*GRID, "run", str(scen), "--out", str(out), "--no-live-view", *extra],
        env=dict(os.environ, **(env or {})),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def coord_periods(out: Path) -> int:
    try:
        return int(json.loads((out / "proc" / "coordinator.json").read_text())["periods_completed"])
    except (OSError, ValueError, KeyError):
        return 0


def finish(proc: subprocess.Popen, out: Path, timeout_s: float = 120.0) -> tuple[int, str]:
    try:
        stdout, _ = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            kill_tree([proc.pid])
            proc.wait(timeout=10)
        kill_tree(list(run_pids(out).values()))
    return proc.returncode, stdout or ""


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_ends_the_run_with_a_summary_and_no_lost_agents(tmp_path, sig):
    out = tmp_path / "run"
    proc = start(scenario(tmp_path, "long", 400), out)
    try:
        wait_until(lambda: coord_periods(out) >= 2, 90.0, what="period 2")
        os.kill(proc.pid, sig)
    finally:
        rc, stdout = finish(proc, out, 90.0)
    s = json.loads((out / "summary.json").read_text())
    assert rc == 128 + sig == s["exit_status"], stdout
    assert s["interrupted"] and s["signal"] == sig.name
    assert s["end_reason"] == f"interrupted by {sig.name}"
    assert s["lost_agents"] == [], s["lost_agents"]  # ended by the stop, not lost
    assert "periods_uncoordinated" not in s["losses"], s["losses"]
    assert s["published_equals_recorded"], s["count_mismatch"]
    assert not (out / "run.lock").exists()


def test_a_closed_stdout_does_not_stop_the_run(tmp_path):
    out = tmp_path / "run"
    proc = start(scenario(tmp_path, "piped", 8), out)
    try:
        assert proc.stdout is not None
        head = [proc.stdout.readline() for _ in range(3)]  # `| head -3`
        proc.stdout.close()
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            kill_tree([proc.pid])
            proc.wait(timeout=10)
        kill_tree(list(run_pids(out).values()))
    assert all(head)
    s = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 0 == s["exit_status"], s["losses"]
    assert s["periods_completed"] == 8
    log = (out / "run.log").read_text()
    assert "period    8/8" in log and "run end: 8 periods (done)" in log


def test_an_output_folder_in_use_or_holding_a_run_is_refused(tmp_path):
    out = tmp_path / "shared"
    scen = scenario(tmp_path, "shared", 8)
    first = start(scen, out)
    try:
        wait_until(lambda: (out / "run.lock").exists() and run_pids(out), 60.0, what="first run started")
        second = subprocess.run(
            [*GRID, "run", str(scen), "--out", str(out), "--no-live-view"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert second.returncode == 2, second.stdout + second.stderr
        assert f"run.lock is held by the run of pid {first.pid}" in second.stderr
    finally:
        rc, stdout = finish(first, out)
    assert rc == 0, stdout
    s = json.loads((out / "summary.json").read_text())
    # 77 messages of the 8-period smoke run, the aquifer's 7 forecasts (one after every state but the
    # last), and per period each building's own decision and wells and the two public summaries (8 x 8)
    assert sum(count_messages(out / "traffic.mcap").values()) == sum(s["published"].values()) == 148
    third = subprocess.run(
        [*GRID, "run", str(scen), "--out", str(out), "--no-live-view"], capture_output=True, text=True, timeout=60
    )
    assert third.returncode == 2 and "it holds a run" in third.stderr, third.stderr
    assert json.loads((out / "summary.json").read_text())["run_id"] == s["run_id"]  # untouched


def test_a_taken_port_is_refused_before_any_process_starts(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = tmp_path / "run"
        res = subprocess.run(
            [*GRID, "run", str(scenario(tmp_path, "port", 8)), "--out", str(out), "--port", str(port)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert res.returncode == 2, res.stdout + res.stderr
    assert f"--port = {port}" in res.stderr and "taken" in res.stderr
    assert not (out / "processes.json").exists()


def test_a_killed_coordinator_sets_the_end_reason_and_the_status(tmp_path):
    out = tmp_path / "run"
    proc = start(scenario(tmp_path, "headless", 10), out)
    try:
        pids = wait_until(lambda: run_pids(out), 60.0, what="processes.json")
        wait_until(lambda: coord_periods(out) >= 3, 90.0, what="period 3")
        os.kill(pids["coordinator"], signal.SIGKILL)
    finally:
        rc, stdout = finish(proc, out)
    s = json.loads((out / "summary.json").read_text())
    assert rc == 1 == s["exit_status"], stdout
    assert s["end_reason"].startswith("coordinator lost (exit status -9) after period"), s["end_reason"]
    assert "ended_early" in s["losses"]
    unco = s["losses"]["periods_uncoordinated"]["by_agent"]  # the local periods of every agent
    assert set(unco) == {"b01", "b02", "b03"} and all(9 in v for v in unco.values())
