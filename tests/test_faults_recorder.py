"""A killed recorder (issue: no silent data loss), with real processes.

The launcher restarts it into the next segment; the publishers' cache fills the
gap; ``grid inspect`` and ``grid replay`` read the folder's segments as one.
Without the cache the gap is counted, and the run says so.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from grid.protocol import messages as m
from grid.record.inspect import inspect_mcap
from grid.record.mcap_reader import count_messages, run_segments
from tests.procutil import run_pids, wait_until
from tests.secutil import secure_scenario
from tests.test_faults_launcher import coord_periods, finish, scenario, start

pytestmark = pytest.mark.processes


def _kill_recorder_at(tmp_path, period: int, env: dict[str, str] | None = None, secure: bool = False):
    out = tmp_path / "run"
    scen = secure_scenario(tmp_path, "rec", 30) if secure else scenario(tmp_path, "rec", 30)
    proc = start(scen, out, env=env)
    try:
        pids = wait_until(lambda: run_pids(out), 60.0, what="processes.json")
        wait_until(lambda: coord_periods(out) >= period, 90.0, what=f"period {period}")
        os.kill(pids["recorder"], signal.SIGKILL)
    finally:
        rc, stdout = finish(proc, out)
    return out, rc, stdout, json.loads((out / "summary.json").read_text())


def test_a_killed_recorder_is_restarted_into_the_next_segment_and_nothing_is_lost(tmp_path):
    out, rc, stdout, s = _kill_recorder_at(tmp_path, 8)
    _assert_nothing_lost(out, rc, stdout, s)


def test_with_security_on_the_cache_fills_the_gap_too(tmp_path):
    """TLS, passwords and the default-deny policy: the policy grants the cache's ``@adv`` keys."""
    out, rc, stdout, s = _kill_recorder_at(tmp_path, 8, secure=True)
    assert json.loads((out / "processes.json").read_text())["endpoint"].startswith("tls/")
    _assert_nothing_lost(out, rc, stdout, s)


def _assert_nothing_lost(out, rc, stdout, s) -> None:
    (restart,) = [r for r in s["restarts"] if r["service"] == "recorder"]
    assert restart["exit_status"] == -signal.SIGKILL and restart["segment"] == "traffic.1.mcap"
    assert restart["spawned_after_s"] < 1.0 and restart["recovery_s"] is not None
    assert [p.name for p in run_segments(out)] == ["traffic.mcap", "traffic.1.mcap"]
    # the gap was filled from the publishers' cache: every published message is in the folder, once
    assert s["published_equals_recorded"], s["count_mismatch"]
    assert "messages_lost" not in s["losses"] and rc == 0 == s["exit_status"], stdout
    total = sum(s["published"].values())
    assert sum(count_messages(out).values()) == total
    # exactly, key by key: each period's state, each building's own wells and decision, once
    assert s["published"] == s["recorded"] == count_messages(out)
    keys = m.Keys(s["run_id"])
    for key in (keys.aquifer_state, keys.aquifer_summary, keys.wells_of("b02"), keys.decision_of("b02")):
        assert s["recorded"][key] == 30, (key, s["recorded"].get(key))
    report = inspect_mcap(out)
    assert report.messages == total and len(report.segments) == 2
    res = subprocess.run(
        [sys.executable, "-m", "grid", "replay", str(out), "--rrd", str(out / "r.rrd")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0 and f"replayed {total} messages" in res.stdout, res.stdout + res.stderr


def test_without_the_publisher_cache_the_gap_is_counted_and_the_status_says_so(tmp_path):
    out, rc, stdout, s = _kill_recorder_at(tmp_path, 8, {"GRID_PUBLISHER_CACHE": "0"})
    assert [r["segment"] for r in s["restarts"]] == ["traffic.1.mcap"]
    recorded = count_messages(out)
    gap = {k: n - recorded.get(k, 0) for k, n in s["published"].items() if n > recorded.get(k, 0)}
    assert gap, "a restart without the cache loses the messages of the gap"
    lost = s["losses"]["messages_lost"]
    assert lost["by_key"] == gap and lost["count"] == sum(gap.values())
    assert rc == 4 == s["exit_status"], stdout
    assert "messages published but not recorded" in stdout
