"""The city's subsurface three ways (summary.json ``city``), on hand-placed wells and hand-made KPI rows:
what the spacing rule allocates, the design thermal volume, the disturbed volume at season ends."""

from __future__ import annotations

import dataclasses
import math
import tomllib

import pytest

from coordinator.permits import PermitAuthority
from grid import physics
from grid.protocol import messages as m
from grid.protocol.scenario import parse_scenario, scenario_path
from grid.record.city import city_figures, season_end_periods
from grid.record.kpis import COLUMNS

ENV = dict(sender="coordinator", run_id="t", period=0, sim_time_h=0.0)
D = 2.5  # not the shipped 3: the allocated volume must follow the scenario's d


def _city(d: float = D):
    doc = tomllib.loads(scenario_path("city-smoke").read_text())
    doc["buildings"]["spacing_factor"] = d
    doc["aquifer"]["thickness_m"] = 25.0  # not the default 20 m either
    return parse_scenario(doc)


def _grant(pa: PermitAuthority, agent: str, no: int, warm, cold, volume: float) -> None:
    req = m.PermitRequest(
        **{**ENV, "sender": agent},
        agent_id=agent,
        request_no=no,
        design_volume_m3=volume,
        warm_xy_m=warm,
        cold_xy_m=cold,
    )
    rep = pa.decide(req, ENV)
    assert rep.granted, rep.reason


def _rows(saved_t: float, disturbed_m3: dict[int, float]) -> list[dict]:
    rows = []
    for k in range(max(disturbed_m3) + 1):
        r = {c: float("nan") for c in COLUMNS}
        r.update(period=k, ghg_reduction_t=saved_t * (k + 1) / len(disturbed_m3), permits_requested=0)
        r.update(permits_granted=0, permits_denied=0, adopted_buildings=0)
        r["disturbed_subsurface_m3"] = disturbed_m3.get(k, float("nan"))
        rows.append(r)
    return rows


def test_the_three_subsurface_volumes_and_the_ghg_saved_per_m3_of_each():
    sc = _city()
    pa = PermitAuthority(sc)
    r_small, r_big = (
        physics.thermal_radius_m(100_000.0, sc.aquifer.thickness_m, sc.aquifer.heat_capacity_j_per_m3_k),
        physics.thermal_radius_m(250_000.0, sc.aquifer.thickness_m, sc.aquifer.heat_capacity_j_per_m3_k),
    )
    # two buildings' doublets, far enough apart under d = 2.5 for either radius
    _grant(pa, "b01", 0, (150.0, 200.0), (150.0, 500.0), 100_000.0)
    _grant(pa, "b03", 0, (800.0, 200.0), (800.0, 600.0), 250_000.0)
    wells = [dataclasses.asdict(w) for w in pa.wells]
    assert [w["radius_m"] for w in wells] == pytest.approx([r_small, r_small, r_big, r_big])
    # a week-based run of 60 periods: season ends at k = 25 and 51 (26 periods each) and the run's end, 59
    disturbed = {k: 1000.0 * k for k in range(60)}
    disturbed[40] = 1e9  # mid-season: not an instant the KPI looks at
    saved = 30.0
    city = city_figures(_rows(saved, disturbed), sc, wells, {})
    h = 25.0
    allocated = 2 * math.pi * (D * r_small / 2) ** 2 * h + 2 * math.pi * (D * r_big / 2) ** 2 * h
    design = 2 * math.pi * r_small**2 * h + 2 * math.pi * r_big**2 * h
    assert city["allocated_subsurface_m3"] == pytest.approx(allocated, rel=1e-12)
    assert city["design_thermal_subsurface_m3"] == pytest.approx(design, rel=1e-12)
    assert city["allocated_subsurface_m3"] == pytest.approx((D / 2) ** 2 * city["design_thermal_subsurface_m3"])
    assert city["disturbed_subsurface_season_end_m3"] == {"25": 25_000.0, "51": 51_000.0, "59": 59_000.0}
    assert city["disturbed_subsurface_m3"] == 59_000.0
    assert city["ghg_reduction_t"] == pytest.approx(saved)
    assert city["specific_ghg_saved_t_per_m3_allocated"] == pytest.approx(saved / allocated)
    assert city["specific_ghg_saved_t_per_m3_design_thermal"] == pytest.approx(saved / design)
    assert city["specific_ghg_saved_t_per_m3_disturbed"] == pytest.approx(saved / 59_000.0)
    # the same wells under a denser rule allocate less subsurface, the design volume is the same
    dense = city_figures(_rows(saved, disturbed), _city(1.75), wells, {})
    assert dense["allocated_subsurface_m3"] == pytest.approx((1.75 / D) ** 2 * allocated)
    assert dense["design_thermal_subsurface_m3"] == pytest.approx(design)


def test_no_wells_and_no_field_give_no_specific_figure():
    city = city_figures(_rows(5.0, {0: float("nan"), 3: float("nan")}), _city(), [], {})
    assert city["allocated_subsurface_m3"] == 0.0 and city["disturbed_subsurface_m3"] is None
    assert city["disturbed_subsurface_season_end_m3"] == {}
    for key in ("allocated", "design_thermal", "disturbed"):
        assert city[f"specific_ghg_saved_t_per_m3_{key}"] is None


def test_season_ends_are_every_half_year_from_the_start_and_the_runs_end():
    assert season_end_periods(list(range(16)), 26) == [15]  # a run shorter than a season: its end
    assert season_end_periods(list(range(52)), 26) == [25, 51]
    assert season_end_periods(list(range(60)), 26) == [25, 51, 59]
    assert season_end_periods([3, 25, 30], 26) == [25, 30]  # only the periods there are
    assert season_end_periods([], 26) == []


def test_the_predicted_rule_allocates_the_distance_each_well_keeps():
    """No fixed spacing under ``permit_rule = "predicted"``: a well's share is half the distance
    to the nearest opposite well of another building, at most d R_th / 2."""
    doc = tomllib.loads(scenario_path("city-smoke").read_text())
    doc["buildings"].update(spacing_factor=D, permit_rule="predicted")
    doc["aquifer"]["thickness_m"] = 25.0
    sc = parse_scenario(doc)
    r = physics.thermal_radius_m(100_000.0, sc.aquifer.thickness_m, sc.aquifer.heat_capacity_j_per_m3_k)
    h = 25.0

    def well(wid: str, b: str, kind: str, x: float, y: float) -> dict:
        return dict(well_id=wid, building_id=b, kind=kind, radius_m=r, volume_m3=100_000.0, x_m=x, y_m=y)

    near = 80.0  # b01's warm well and b02's cold well, closer than d R_th = 2.5 * 51 m
    assert near < D * r
    wells = [
        well("b01-warm", "b01", "warm", 300.0, 300.0),
        well("b01-cold", "b01", "cold", 300.0, 300.0 - 10 * r),  # its own cold well does not count
        well("b02-cold", "b02", "cold", 300.0 + near, 300.0),
        well("b02-warm", "b02", "warm", 300.0 + near, 300.0 + 10 * r),
    ]
    city = city_figures(_rows(1.0, {0: 1.0, 1: 1.0}), sc, wells, {})
    share = math.pi * h
    expected = 2 * share * (near / 2) ** 2 + 2 * share * (D * r / 2) ** 2
    assert city["allocated_subsurface_m3"] == pytest.approx(expected, rel=1e-12)
    # the same wells under the spacing rule: d R_th circles for all four
    spaced = city_figures(_rows(1.0, {0: 1.0, 1: 1.0}), _city(), wells, {})
    assert spaced["allocated_subsurface_m3"] == pytest.approx(4 * share * (D * r / 2) ** 2, rel=1e-12)
    assert city["allocated_subsurface_m3"] < spaced["allocated_subsurface_m3"]
