"""`grid run smoke` end to end: real processes over real Zenoh on loopback, MCAP read back."""

from __future__ import annotations

import csv
import json
from collections import Counter

import pytest

from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario
from grid.record.mcap_reader import iter_messages

pytestmark = pytest.mark.processes


@pytest.fixture
def smoke_run(smoke_run_once):
    return smoke_run_once.out, smoke_run_once.rc, smoke_run_once.stdout


def test_run_completes_and_shows_progress(smoke_run):
    out, rc, stdout = smoke_run
    assert rc == 0, stdout
    assert "period    8/8" in stdout and "done: 8/8 periods" in stdout
    for name in ("traffic.mcap", "summary.json", "kpis.csv", "kpis.png"):
        assert (out / name).stat().st_size > 0, name


def test_summary_counts_processes_and_recording(smoke_run):
    out, rc, _ = smoke_run
    s = json.loads((out / "summary.json").read_text())
    sc = load_scenario("smoke")
    assert s["periods_completed"] == sc.periods == 8
    assert s["scenario"]["name"] == "smoke"
    names = set(s["processes"])
    assert {"router", "recorder", "aquifer", "coordinator", "agent-b01", "agent-b02", "agent-b03"} <= names
    assert len(set(s["processes"].values())) == len(s["processes"])  # one OS process each
    assert all(code == 0 for code in s["exit_codes"].values()), s["exit_codes"]
    assert s["published"] and s["published"] == s["recorded"], s["count_mismatch"]
    keys = m.Keys(s["run_id"])
    assert s["published"][keys.plan("b02")] == 8 and s["published"][keys.clock] == 8
    assert s["dropped_invalid"] == 0 and s["lost_agents"] == []
    assert len(s["coordination"]) == 8 and all(p["rounds"] == 0 for p in s["coordination"])
    assert s["round_overhead_ms_median"] is not None


def test_mcap_holds_the_whole_cycle_with_schemas(smoke_run):
    out, _, _ = smoke_run
    run_id = json.loads((out / "summary.json").read_text())["run_id"]
    types = Counter()
    periods = {}
    for topic, schema, log_time, publish_time, data in iter_messages(out / "traffic.mcap"):
        msg = m.decode(data)
        assert msg.TYPE == schema == m.expected_type(topic)
        assert msg.run_id == run_id and log_time >= publish_time - 1_000_000_000
        types[schema] += 1
        if isinstance(msg, m.Applied):
            periods.setdefault(msg.agent_id, []).append(msg.period)
    assert types["Clock"] == types["Decision"] == types["AquiferState"] == 8
    assert types["Plan"] == types["Applied"] == 24 and types["RunEnd"] == 1
    assert types["AquiferField"] >= 4  # every second period in the smoke scenario
    assert periods == {b: list(range(8)) for b in ("b01", "b02", "b03")}


def test_kpi_table_has_one_row_per_period(smoke_run):
    out, _, _ = smoke_run
    with open(out / "kpis.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["period"]) for r in rows] == list(range(8))
    for col in (
        "demand_met_frac",
        "backup_gj",
        "electricity_gj",
        "ghg_emitted_t",
        "max_coupling_residual_k",
        "rounds",
        "wall_ms",
    ):
        assert col in rows[0]
    assert all(float(r["demand_met_frac"]) == pytest.approx(1.0) for r in rows if float(r["demand_gj"]) > 0)
    assert sum(float(r["ghg_reference_t"]) for r in rows) > sum(float(r["ghg_emitted_t"]) for r in rows) > 0


def test_agent_processes_stay_light(smoke_run):
    out, _, _ = smoke_run
    for b in ("b01", "b02", "b03"):
        st = json.loads((out / "proc" / f"agent-{b}.json").read_text())
        assert st["heavy_modules"] == [], st["heavy_modules"]
        assert st["applied_through"] == 7 and not st["local_mode"]
