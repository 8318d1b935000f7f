"""The in-process driver (grid.launch.inprocess): the same transitions as the processes, without Zenoh.

It must give what the processes give: the cut default run's recorded KPIs (the same files
``tests/test_default_run_unchanged.py`` compares a real ``grid run`` with), and the session's
real ``grid run smoke`` period by period.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from grid.launch.inprocess import InProcessGrid
from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario
from grid.record.kpis import write_kpis
from grid.record.mcap_reader import iter_messages
from tests.default_run_baseline import DATA, comparable_rows, cut_scenario_text, differences


def _kpis(grid: InProcessGrid, out: Path) -> Path:
    """kpis.csv and kpi_totals.json of an in-process run, as the launcher writes them."""
    totals, _ = write_kpis(grid.trace(), grid.scenario, out)
    (out / "kpi_totals.json").write_text(json.dumps(totals))
    return out


def test_the_cut_default_run_in_process_gives_the_recorded_kpis(tmp_path):
    path = tmp_path / "default-cut.toml"
    path.write_text(cut_scenario_text())
    grid = InProcessGrid(load_scenario(str(path))).run()
    assert grid.dropped_invalid == {}
    assert grid.coordinator.ledger.periods_completed == 24
    granted = [o.message for o in grid.sent if isinstance(o.message, m.PermitReply) and o.message.granted]
    assert granted, "the cut default run grants permits, whose doublets then pump"
    assert differences(DATA, _kpis(grid, tmp_path)) == []


def test_a_changed_building_is_caught_by_the_comparison(tmp_path):
    """The comparison above can fail: one building more in the cut default run changes the KPIs."""
    path = tmp_path / "default-cut.toml"
    text = cut_scenario_text(periods=6)
    assert "\ncount = 10\n" in text
    path.write_text(text.replace("\ncount = 10\n", "\ncount = 9\n"))
    grid = InProcessGrid(load_scenario(str(path))).run()
    got = comparable_rows(_kpis(grid, tmp_path) / "kpis.csv")
    want = comparable_rows(DATA / "kpis.csv")[:6]
    assert len(got) == 6 and got != want


@pytest.mark.processes
def test_in_process_smoke_is_the_process_runs_smoke_period_by_period(smoke_run_once, tmp_path):
    run = smoke_run_once
    assert run.rc == 0, run.stdout
    grid = InProcessGrid(load_scenario("smoke")).run()
    applied_in_process = {(msg.period, msg.agent_id): msg for msg in grid.messages() if isinstance(msg, m.Applied)}
    applied_by_process = {}
    for _topic, schema, *_, data in iter_messages(run.out / "traffic.mcap"):
        if schema == "Applied":
            msg = m.decode(data)
            assert isinstance(msg, m.Applied)
            applied_by_process[(msg.period, msg.agent_id)] = msg
    assert applied_in_process.keys() == applied_by_process.keys()
    for key, a in applied_by_process.items():
        b = applied_in_process[key]
        assert (a.u_m3_per_h, a.energy_in_gj, a.q_s_gj, a.backup_gj) == (
            b.u_m3_per_h,
            b.energy_in_gj,
            b.q_s_gj,
            b.backup_gj,
        ), key
    want = json.loads((run.out / "summary.json").read_text())["kpi_totals"]
    got = json.loads((_kpis(grid, tmp_path) / "kpi_totals.json").read_text())
    assert want.keys() == got.keys()
    assert all(math.isclose(want[k], got[k], rel_tol=1e-9, abs_tol=1e-12) for k in want), (want, got)
