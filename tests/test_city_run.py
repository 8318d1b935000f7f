"""A small Section 3 city end to end: real processes over real Zenoh on loopback, MCAP read back.

Three buildings on plots start conventional, adopt ATES in the first weeks (hazard 1),
get permits, and their doublets then pump; the aquifer adds the wells during the run.
The backup is made small so that a shortfall shows in the KPIs (demand_met_frac < 1).
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict

import pytest

from grid.launch.inprocess import InProcessGrid
from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario, scenario_path
from grid.record.kpis import write_kpis
from grid.record.mcap_reader import iter_messages
from tests.procutil import generous_deadlines, run_grid

pytestmark = pytest.mark.processes

BACKUP_GJ = 400.0


@pytest.fixture(scope="module")
def city_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("city")
    text = scenario_path("city-smoke").read_text()
    assert "\n[buildings]\n" in text
    path = tmp / "city.toml"
    # generous deadlines: the first doublet's period builds its MPC, which on a loaded machine can
    # take longer than the scenario's 3 s round; nothing here tests a deadline
    text = generous_deadlines(text.replace("\n[buildings]\n", f"\n[buildings]\nbackup_capacity_gj = {BACKUP_GJ}\n"))
    path.write_text(text)
    out = tmp / "run"
    rc, stdout = run_grid(["run", str(path), "--out", str(out), "--no-live-view"], out, 150)
    msgs = defaultdict(list)
    for _topic, schema, _, _, data in iter_messages(out / "traffic.mcap"):
        if schema in ("PermitRequest", "PermitReply", "Applied", "AquiferState"):
            msgs[schema].append(m.decode(data))
    return out, rc, stdout, msgs


def test_the_city_runs_to_the_end_with_nothing_lost(city_run):
    out, rc, stdout, _ = city_run
    assert rc == 0, stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["periods_completed"] == 16 and s["published_equals_recorded"], s["count_mismatch"]
    assert s["dropped_invalid"] == 0
    assert "city:" in stdout


def test_a_granted_permit_makes_wells_that_then_pump(city_run):
    out, _, _, msgs = city_run
    grants = [r for r in msgs["PermitReply"] if r.granted]
    assert grants, [r.reason for r in msgs["PermitReply"]]
    assert len(msgs["PermitRequest"]) == len(msgs["PermitReply"])
    for g in grants:
        pumped = [
            (a.period, w)
            for a in msgs["Applied"]
            if a.agent_id == g.agent_id
            for w in a.wells
            if w.well_id in (g.warm_well_id, g.cold_well_id) and w.flow_m3_per_h != 0.0
        ]
        if g.active_from_period >= 15:
            continue  # built too late in this short run to pump
        assert pumped, f"{g.warm_well_id} never pumped"
        assert min(p for p, _ in pumped) >= g.active_from_period  # never before it is built
        # the aquifer lists the wells from the period they are built, not before
        listed = [st.period for st in msgs["AquiferState"] if any(w.well_id == g.warm_well_id for w in st.wells)]
        assert min(listed) == g.active_from_period
    # extracting wells carry the temperature they drew, and the ground energy recomputes from the log
    c_w = 4.18e6 / 1e9
    for a in msgs["Applied"]:
        ex = sum(-w.flow_m3_per_h * w.extract_temp_c for w in a.wells if w.flow_m3_per_h < 0)
        inj = sum(w.flow_m3_per_h * w.inj_temp_c for w in a.wells if w.flow_m3_per_h > 0)
        assert all(w.extract_temp_c is not None for w in a.wells if w.flow_m3_per_h < 0)
        assert a.ground_energy_gj == pytest.approx(c_w * 168.0 * abs(ex - inj), rel=1e-9, abs=1e-9)


def test_kpis_show_adoption_permits_ghg_and_a_shortfall(city_run):
    out, _, _, msgs = city_run
    rows = list(csv.DictReader(open(out / "kpis.csv")))
    assert len(rows) == 16
    first, last = rows[0], rows[-1]
    assert float(first["adopted_buildings"]) == 0 and float(last["adopted_buildings"]) >= 1
    assert float(last["active_wells"]) >= 2 and float(last["permits_granted"]) >= 1
    assert float(last["ghg_reduction_t"]) > 0
    # the conventional weeks with more demand than the backup's capacity are a shortfall
    short = [r for r in rows if float(r["unmet_gj"]) > 0]
    assert short and all(float(r["demand_met_frac"]) < 1.0 for r in short)
    s = json.loads((out / "summary.json").read_text())
    city = s["city"]
    assert city["permits_granted"] == sum(1 for r in msgs["PermitReply"] if r.granted)
    assert city["allocated_subsurface_m3"] > 0 and city["specific_ghg_saved_t_per_m3_allocated"] > 0
    d = json.loads((out / "scenario.json").read_text())["buildings"]["spacing_factor"]
    assert city["allocated_subsurface_m3"] == pytest.approx((d / 2) ** 2 * city["design_thermal_subsurface_m3"])
    # the disturbed subsurface is the field's, at the run's end here (16 weeks: no season ends before)
    assert city["disturbed_subsurface_season_end_m3"].keys() == {str(len(rows) - 1)}
    assert city["disturbed_subsurface_m3"] == pytest.approx(float(last["disturbed_subsurface_m3"]))
    assert city["disturbed_subsurface_m3"] > 0 and city["specific_ghg_saved_t_per_m3_disturbed"] > 0


def test_the_processes_grant_and_pump_exactly_as_the_in_process_driver(city_run, tmp_path):
    """The three buildings ask in the same period, and their requests reach the coordinator in
    whatever order the processes happen to send them. The authority decides them together in
    building order, and the KPI sums run in building order, so the process run equals the
    in-process driver's run of the same file (one fixed order) to the last bit."""
    out, rc, stdout, msgs = city_run
    assert rc == 0, stdout
    grid = InProcessGrid(load_scenario(str(out.parent / "city.toml"))).run()

    def grant(r: m.PermitReply) -> tuple:
        return (r.period, r.agent_id, r.request_no, r.granted, r.warm_well_id, r.warm_xy_m, r.cold_xy_m)

    replies = [msg for msg in grid.messages() if isinstance(msg, m.PermitReply)]
    first = [r.period for r in replies if r.granted]
    assert len(first) >= 2 and len(set(first)) < len(first), "two buildings are granted in one period"
    assert [grant(r) for r in msgs["PermitReply"]] == [grant(r) for r in replies]

    def moves(applied: list) -> dict:
        return {(a.period, a.agent_id): (a.u_m3_per_h, a.energy_in_gj, a.q_s_gj, a.backup_gj) for a in applied}

    assert moves(msgs["Applied"]) == moves([x for x in grid.messages() if isinstance(x, m.Applied)])
    totals, _ = write_kpis(grid.trace(), grid.scenario, tmp_path)
    assert json.loads((out / "summary.json").read_text())["kpi_totals"] == json.loads(json.dumps(totals))
