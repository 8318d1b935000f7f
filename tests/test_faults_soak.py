"""Soak run (issue: no silent data loss): one of every fault in one secure run, every loss accounted for.

Runs ``benchmarks/faults.py`` on the ``secure`` scenario (the smoke city with
TLS, passwords and the access policy) for 60 periods with a fault every 8:
recorder, aquifer and router killed, an agent paused and an agent killed.
The benchmark's own soak (the default city, 180 periods, a random fault
every 20) is the same code at full size.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.procutil import kill_tree, run_pids

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[1]
SEQUENCE = ("recorder_kill", "agent_pause", "router_kill", "aquifer_kill", "agent_kill")


def test_a_soak_run_with_every_kind_of_fault_accounts_for_every_loss(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "faults.py"), "--scenario", "secure", "--periods", "60"]
    cmd += ["--every", "8", "--pause-s", "5", "--seed", "4", "--out", str(out), "--sequence", ",".join(SEQUENCE)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=420)
    finally:
        launcher = json.loads((out / "processes.json").read_text()).get("launcher") if run_pids(out) else None
        kill_tree([p for p in (launcher, *run_pids(out).values()) if p])
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    last = json.loads(res.stdout.strip().splitlines()[-1])
    assert last["security"] is True and last["periods_completed"] == 60, last
    assert last["faults_injected"] == len(SEQUENCE) == last["faults_survived"], res.stdout[-2000:]
    assert last["messages_lost_unaccounted"] == 0 and last["periods_without_physics"] == 0, last
    assert set(last["recovery_s_median"]) == {"recorder", "aquifer", "router"}, last
    summary = json.loads((out / "summary.json").read_text())
    # the recorder's gap was filled from the publishers' cache under the access policy: nothing
    # published is missing (a process killed with kill -9 loses only the counts of its last
    # period, so recorded may exceed published for its keys, docs/runtime.md)
    assert last["messages_lost"] == 0 and "messages_lost" not in summary["losses"]
    for key, (published, recorded) in summary.get("count_mismatch", {}).items():
        assert recorded > published, (key, published, recorded)
    # the paused and the killed agent missed periods, and the status says so (5), nothing else
    assert last["exit_status"] == 5 and set(summary["losses"]) == {"periods_uncoordinated"}, summary["losses"]
