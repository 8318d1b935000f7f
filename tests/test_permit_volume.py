"""A permit grants a yearly volume per well, and the building keeps to it (MPC and plant)."""

from __future__ import annotations

import collections
import tomllib

import pytest

from agents.building_state import volume_cap, volume_left_m3
from agents.building_step import on_permit_reply
from agents.process import BuildingAgent
from coordinator.permits import PermitAuthority
from grid import physics
from grid.physics import storage_year, yearly_volume_limit_m3
from grid.protocol import messages as m
from grid.protocol.scenario import load_scenario, parse_scenario, scenario_path
from grid.runtime.bus import InProcessHub
from tests.test_agent_checkpoint import _run_local

pytestmark = pytest.mark.usefixtures("instant_tokens")  # agents on an in-process hub (conftest)

ENV = dict(sender="coordinator", run_id="t", period=3, sim_time_h=504.0)


def _request(agent: str, no: int, volume: float) -> m.PermitRequest:
    return m.PermitRequest(
        sender=agent, run_id="t", period=3, sim_time_h=504.0, agent_id=agent, request_no=no, design_volume_m3=volume
    )


def test_a_permit_answer_carries_the_yearly_volume_and_the_building_keeps_it():
    city = load_scenario("city-smoke")
    pa = PermitAuthority(city)
    rep = pa.decide(_request("b01", 0, 80_000.0), ENV)
    assert rep.granted and rep.design_volume_m3 == 80_000.0
    assert rep.thermal_radius_m == pytest.approx(
        physics.thermal_radius_m(80_000.0, city.aquifer.thickness_m, city.aquifer.heat_capacity_j_per_m3_k)
    )  # the radius is that volume's
    assert all(w.volume_m3 == 80_000.0 for w in pa.wells)
    back = m.decode(rep.to_bytes())
    assert isinstance(back, m.PermitReply) and back.design_volume_m3 == 80_000.0
    denied = pa.decide(_request("b77", 0, 80_000.0), ENV)
    assert not denied.granted and denied.design_volume_m3 == 0.0
    # the building holds the granted volume and plans within it from the doublet's first period
    agent = BuildingAgent(InProcessHub().session("b01"), city, "b01", "t")
    setup = agent.setup
    state = on_permit_reply(setup, agent.state.replace(pending_request=(0, 3)), rep).state
    assert state.doublets[-1].volume_m3 == 80_000.0
    k = rep.active_from_period
    limit = yearly_volume_limit_m3(80_000.0, city.buildings.design_volume_tolerance)
    cap = volume_cap(setup, state, k)
    assert cap is not None and cap.warm_left_m3 == pytest.approx(limit) and cap.year_m3 == pytest.approx(limit)
    assert cap.first_year_steps == 52 - k % 52
    state = state.replace(injected_m3={"b01-warm": 30_000.0})
    assert volume_left_m3(setup, state, k)["b01-warm"] == pytest.approx(limit - 30_000.0)
    # a new storage year starts the count afresh
    assert storage_year(52, 52) == storage_year(0, 52) + 1
    assert volume_left_m3(setup, state, 52 + k)["b01-warm"] == pytest.approx(limit)


def _injected(volume_m3: float, tmp_path) -> dict[str, float]:
    raw = tomllib.loads(scenario_path("smoke").read_text())
    raw["buildings"]["design_volume_m3"] = volume_m3
    _agent, applied = _run_local(parse_scenario(raw), tmp_path / f"v{volume_m3:.0f}" / "agent-b01.json")
    inj: collections.Counter[str] = collections.Counter()
    for a in applied:
        assert storage_year(a.period, 52) == 0
        for w in a.wells:
            if w.flow_m3_per_h > 0:
                inj[w.well_id] += w.flow_m3_per_h * 168.0
    return dict(inj)


def test_a_building_keeps_each_well_within_its_yearly_volume(tmp_path):
    """The same building with a large and a small permit: the small one binds, and no well takes
    more than its volume plus the tolerance in the storage year."""
    large = _injected(100_000.0, tmp_path)
    small = _injected(20_000.0, tmp_path)
    limit = yearly_volume_limit_m3(20_000.0, 0.1)
    assert max(large.values()) > 1.05 * limit  # the demand wants more than the small permit allows
    assert small and max(small.values()) <= limit * (1 + 1e-9)
    assert max(small.values()) > 0.9 * limit


def _applied(k: int, flow_warm: float, clamped_m3: float = 0.0) -> m.Applied:
    """b01's doublet in period k: warm well injecting ``flow_warm`` (> 0) or extracting it."""
    wells = [
        m.WellFlow(well_id="b01-warm", kind="warm", flow_m3_per_h=flow_warm, inj_temp_c=16.0),
        m.WellFlow(well_id="b01-cold", kind="cold", flow_m3_per_h=-flow_warm, inj_temp_c=8.0),
    ]
    return m.Applied(
        sender="b01", run_id="t", period=k, sim_time_h=168.0 * k, agent_id="b01", u_m3_per_h=flow_warm,
        wells=wells, demand_gj=-100.0, delivered_heat_gj=0.0, delivered_cold_gj=10.0, backup_gj=0.0,
        electricity_gj=1.0, q_s_gj=0.0, s_h=0, s_n=1, status="optimal", solve_ms=1.0, doublets=1,
        clamped_volume_m3=clamped_m3,
    )  # fmt: skip


def test_the_summary_reports_realised_against_design_radius_and_the_well_years_over_volume():
    from grid.record.city import well_volume_figures
    from grid.record.trace import Trace

    sc = load_scenario("city-smoke")
    v = 50_000.0
    wells = [dict(well_id="b01-warm", kind="warm", volume_m3=v), dict(well_id="b01-cold", kind="cold", volume_m3=v)]
    trace = Trace()
    # storage year 0: 10 periods at 30 m3/h = 50 400 m3 (within 55 000); year 1: 12 periods = 60 480 m3 (over)
    for k in range(10):
        trace.applied[k].append(_applied(k, 30.0))
    for k in range(52, 64):
        trace.applied[k].append(_applied(k, 30.0, clamped_m3=5.0))
    trace.applied[70].append(_applied(70, -40.0))  # extraction: the cold well's volume
    out = well_volume_figures(trace, sc, wells)
    warm = next(r for r in out["wells"] if r["well_id"] == "b01-warm")
    assert warm["year_volumes_m3"] == {"0": pytest.approx(50_400.0), "1": pytest.approx(60_480.0)}
    assert warm["years_over_volume"] == 1 and warm["years_over_design_volume"] == 2
    assert warm["design_radius_m"] == pytest.approx(
        physics.thermal_radius_m(v, sc.aquifer.thickness_m, sc.aquifer.heat_capacity_j_per_m3_k)
    )
    assert warm["realised_radius_m"] == pytest.approx(
        physics.thermal_radius_m(60_480.0, sc.aquifer.thickness_m, sc.aquifer.heat_capacity_j_per_m3_k)
    )
    city = out["city"]
    assert city["well_years"] == 3 and city["well_years_over_volume"] == 1
    assert city["clamped_volume_m3"] == pytest.approx(60.0)
    assert city["realised_thermal_radius_m_max"] == pytest.approx(
        physics.thermal_radius_m(60_480.0, sc.aquifer.thickness_m, sc.aquifer.heat_capacity_j_per_m3_k)
    )
    assert city["year_volume_m3_median_cold"] == pytest.approx(40 * 168.0)
