"""GeoJSON areas (buildings.area): the example loads, bad input names the feature, id and property."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from grid import physics
from grid.errors import ConfigError
from grid.protocol.area import point_in_ring
from grid.protocol.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "areas" / "city-block.geojson"
EXAMPLE_SCENARIO = ROOT / "examples" / "areas" / "city-block.toml"


def _doc() -> dict:
    return json.loads(EXAMPLE.read_text())


def _scenario(tmp_path: Path, doc: dict, extra: str = "") -> Path:
    (tmp_path / "area.geojson").write_text(json.dumps(doc))
    path = tmp_path / "s.toml"
    path.write_text(f'name = "t"\nseed = 3\nperiods = 4\n{extra}\n[buildings]\narea = "area.geojson"\n')
    return path


def _index(doc: dict, role: str, nth: int = 0) -> int:
    return [i for i, f in enumerate(doc["features"]) if f["properties"]["role"] == role][nth]


def test_the_example_area_is_illustrative_and_loads_with_the_default_city():
    doc = _doc()
    assert "illustrative" in doc["name"] and "not a real place" in doc["description"]
    sc = load_scenario(EXAMPLE_SCENARIO)
    default = load_scenario("default")
    assert len(sc.sites) == 25 and sc.buildings.count == 25
    assert sc.building_ids[:3] == ["B01", "B02", "B03"]
    # the default city's values for everything the scenario does not set
    assert sc.coordination == default.coordination and sc.adoption == default.adoption
    assert sc.buildings.spacing_factor == default.buildings.spacing_factor and sc.buildings.layout == "plots"
    # two existing doublets with their own volumes, every other building on its plot polygon
    existing = [s for s in sc.sites if s.preplaced]
    assert [s.building_id for s in existing] == ["B07", "B19"]
    assert {s.existing_volume_m3 for s in existing} == {(120_000.0, 120_000.0), (90_000.0, 90_000.0)}
    assert all(s.plot_ring_m and len(s.plot_ring_m) >= 4 for s in sc.sites)
    assert all(s.in_plot(s.warm_xy_m) and s.in_plot(s.cold_xy_m) for s in existing)
    # the model's square covers the aquifer polygon with the margin; back in the area's own coordinates
    area = sc.area
    assert area is not None and area.epsg == 28992
    xs = [p[0] for p in area.aquifer_m]
    assert min(xs) >= sc.buildings.margin_m and max(xs) <= sc.aquifer.size_m - sc.buildings.margin_m
    x, y = area.to_area(existing[0].warm_xy_m)
    assert 119_000 < x < 122_000 and 485_000 < y < 488_000
    assert sc.to_dict()["area"]["origin"] == list(area.origin)
    # the demand scale follows the building's annual heat
    b01 = next(f for f in doc["features"] if f["properties"].get("id") == "B01")
    assert sc.sites[0].demand_scale == pytest.approx(b01["properties"]["annual_heat_gj"] / 13000.0, abs=1e-4)
    assert sc.building_type(sc.sites[0]) == b01["properties"]["type"]


def test_a_buildings_annual_cooling_sets_its_cooling_year(tmp_path):
    from agents import demand as dm
    from agents.building_demand import building_demand_detail, scenario_weather

    doc = _doc()
    sc = load_scenario(EXAMPLE_SCENARIO)
    b01 = next(f for f in doc["features"] if f["properties"].get("id") == "B01")["properties"]
    site = sc.sites[0]
    assert site.annual_cool_gj == pytest.approx(b01["annual_cool_gj"])
    # the reference year's cooling is the building's own figure, not its type's ratio to heat
    weather = scenario_weather(sc, 60)
    kind = dm.building_type(sc.building_type(site))
    heat = sc.demand.annual_heat_gj * site.demand_scale
    cool = dm.cooling_hourly_gj(weather, kind, heat, site.annual_cool_gj)
    assert cool[: dm.HOURS_PER_YEAR].sum() == pytest.approx(b01["annual_cool_gj"], rel=1e-9)
    assert dm.cooling_hourly_gj(weather, kind, heat)[: dm.HOURS_PER_YEAR].sum() == pytest.approx(
        kind.cooling_ratio * heat, rel=1e-9
    )
    with_own = building_demand_detail(sc, site, weeks=52).net_gj
    without = building_demand_detail(sc, dataclasses.replace(site, annual_cool_gj=None), weeks=52).net_gj
    assert not np.allclose(with_own, without)
    bad = copy.deepcopy(doc)
    bad["features"][_index(bad, "building")]["properties"]["annual_cool_gj"] = 1e9
    with pytest.raises(ConfigError, match="annual_cool_gj"):
        load_scenario(_scenario(tmp_path, bad))


def test_permit_sites_lie_inside_the_plot_polygon():
    from coordinator.permits import PermitAuthority
    from grid.protocol import messages as m

    sc = load_scenario(EXAMPLE_SCENARIO)
    pa = PermitAuthority(sc)
    site = sc.site("B01")
    cands = pa._candidates(site, sc.design_radius_m, sc.buildings.spacing_factor, 0)
    assert len(cands) == sc.adoption.site_tries
    assert all(site.in_plot(w) for w, _ in cands)
    env = dict(sender="coordinator", run_id="t", period=0, sim_time_h=0.0)
    for bid in ("B01", "B02", "B13"):
        req = m.PermitRequest(**{**env, "sender": bid}, agent_id=bid, request_no=0, design_volume_m3=1e5)
        rep = pa.decide(req, env)
        assert rep.granted, rep.reason
        assert sc.site(bid).in_plot(rep.warm_xy_m) and sc.site(bid).in_plot(rep.cold_xy_m)
    # the existing wells hold their own design radii
    radii = {w.well_id: w.radius_m for w in pa.wells if w.building_id == "B07"}
    a = sc.aquifer
    assert radii["B07-warm"] == pytest.approx(
        physics.thermal_radius_m(120_000.0, a.thickness_m, a.heat_capacity_j_per_m3_k)
    )


def test_point_in_ring():
    ring = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (5.0, 4.0), (0.0, 10.0))
    assert point_in_ring((2.0, 2.0), ring) and point_in_ring((10.0, 5.0), ring)
    assert not point_in_ring((5.0, 8.0), ring) and not point_in_ring((-1.0, 1.0), ring)


def _error(tmp_path: Path, doc: dict, extra: str = "") -> str:
    with pytest.raises(ConfigError) as exc:
        load_scenario(_scenario(tmp_path, doc, extra))
    return str(exc.value)


def test_a_well_outside_the_aquifer_names_the_feature(tmp_path):
    doc = _doc()
    i = _index(doc, "well")
    doc["features"][i]["geometry"]["coordinates"] = [100.0, 100.0]
    text = _error(tmp_path, doc)
    assert f"features[{i}] (id 'B07-W1').geometry" in text and "inside the aquifer polygon" in text


def test_a_plot_without_its_building(tmp_path):
    doc = _doc()
    i = _index(doc, "plot", 3)
    doc["features"][i]["properties"]["building_id"] = "B99"
    text = _error(tmp_path, doc)
    assert f"features[{i}].properties.building_id = 'B99'" in text and 'role "building"' in text


def test_a_missing_required_property(tmp_path):
    doc = _doc()
    i = _index(doc, "building", 4)
    bid = doc["features"][i]["properties"]["id"]
    doc["features"][i]["properties"]["annual_heat_gj"] = -5
    assert f"features[{i}] (id '{bid}').properties.annual_heat_gj = -5" in _error(tmp_path, copy.deepcopy(doc))
    del doc["features"][i]["properties"]["id"]
    assert f"features[{i}].properties.id = None: required" in _error(tmp_path, doc)
    doc = _doc()
    a = _index(doc, "aquifer")
    del doc["features"][a]["properties"]["thickness_m"]
    assert f"features[{a}].properties.thickness_m = None: required" in _error(tmp_path, doc)
    doc = _doc()
    w = _index(doc, "well", 1)
    del doc["features"][w]["properties"]["volume_m3"]
    assert f"features[{w}] (id 'B07-C1').properties.volume_m3 = None: required" in _error(tmp_path, doc)


def test_a_geographic_crs_is_refused(tmp_path):
    doc = _doc()
    doc["crs"] = {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::4326"}}
    assert "'EPSG:4326': a projected CRS in metres" in _error(tmp_path, doc)
    del doc["crs"]
    assert "buildings.area_epsg" in _error(tmp_path, doc)
    # degrees under a projected code: caught by the extent
    doc["crs"] = {"type": "name", "properties": {"name": "EPSG:28992"}}
    for f in doc["features"]:
        g = f["geometry"]
        if g["type"] == "Point":
            g["coordinates"] = [
                4.9 + (g["coordinates"][0] - 120_000) / 1e5,
                52.3 + (g["coordinates"][1] - 486_000) / 1e5,
            ]
        else:
            g["coordinates"] = [
                [[4.9 + (x - 120_000) / 1e5, 52.3 + (y - 486_000) / 1e5] for x, y in ring] for ring in g["coordinates"]
            ]
    assert "looks like degrees" in _error(tmp_path, doc, "")


def test_an_unpaired_well_an_unknown_role_and_a_conflicting_key(tmp_path):
    doc = _doc()
    w = _index(doc, "well", 1)
    del doc["features"][w]
    i = _index(doc, "well", 0)
    assert f"features[{i}] (id 'B07-W1').properties.building_id = 'B07': a doublet" in _error(tmp_path, doc)
    doc = _doc()
    doc["features"][2]["properties"]["role"] = "tree"
    assert "features[2]" in _error(tmp_path, doc) and "properties.role = 'tree'" in _error(tmp_path, doc)
    text = _error(tmp_path, _doc(), "[aquifer]\nthickness_m = 30.0\n")
    assert "aquifer.thickness_m = 30.0: unset with buildings.area" in text
    assert math.isfinite(load_scenario(_scenario(tmp_path, _doc())).aquifer.size_m)


def test_a_study_on_the_area_finds_it_from_the_experiments_folders():
    from grid.study.design import load_study_spec, resolve_study

    spec, path = load_study_spec(ROOT / "examples" / "areas" / "city-block-study.toml")
    study = resolve_study(spec, spec_path=path, quick=True)
    assert study.buildings == 25
    area = Path(study.base_raw["buildings"]["area"])
    assert area.is_absolute() and area == EXAMPLE


def test_the_predicted_rule_also_keeps_sites_inside_the_plot_polygon(monkeypatch):
    import dataclasses

    from coordinator.permits import PermitAuthority
    from grid.protocol import messages as m

    sc = load_scenario(EXAMPLE_SCENARIO)
    sc = dataclasses.replace(sc, buildings=sc.buildings.model_copy(update={"permit_rule": "predicted"}))
    site = sc.site("B01")
    x0, x1, y0, y1 = site.plot_m
    grid = [(x0 + (x1 - x0) * i / 20, y0 + (y1 - y0) * j / 20) for i in range(21) for j in range(21)]
    outside = [p for p in grid if not site.in_plot(p)]
    inside = [p for p in grid if site.in_plot(p)]
    assert outside and inside  # an irregular plot: its box holds points outside it
    # one site with its cold well in the plot's box but outside the polygon, one inside
    w_in = max(inside, key=lambda p: math.dist(p, outside[0]))  # far enough from its cold well to pass screening
    far = max(inside, key=lambda p: math.dist(p, w_in))
    cands = [(w_in, outside[0]), (w_in, far)]
    sent: list[m.PermitCheck] = []
    pa = PermitAuthority(sc, check=lambda msg: sent.append(msg))
    monkeypatch.setattr(pa, "_candidates", lambda *a: cands)
    env = dict(sender="coordinator", run_id="t", period=0, sim_time_h=0.0)
    req = m.PermitRequest(**{**env, "sender": "B01"}, agent_id="B01", request_no=0, design_volume_m3=1e5)
    pa.decide(req, env)
    checked = [tuple((w.x_m, w.y_m) for w in msg.candidates) for msg in sent]
    assert checked == [(w_in, far)]


def test_the_viewer_draws_the_plot_polygons():
    from grid.viewer.layout import RunLayout

    sc = load_scenario(EXAMPLE_SCENARIO)
    layout = RunLayout.from_scenario(json.loads(json.dumps(sc.to_dict())))
    rings = dict(layout.plot_rings_m)
    assert len(layout.plots_m) == 25 and set(rings) == set(sc.building_ids)
    assert rings["B01"] == sc.site("B01").plot_ring_m


def test_a_missing_file_a_layout_and_a_count_that_contradict_the_area(tmp_path):
    path = _scenario(tmp_path, _doc())
    path.write_text(path.read_text().replace('area = "area.geojson"', 'area = "nowhere.geojson"'))
    with pytest.raises(ConfigError, match="nowhere.geojson': an existing GeoJSON file"):
        load_scenario(path)
    for extra, key in (('layout = "random"', "buildings.layout = 'random'"), ("count = 3", "buildings.count = 3")):
        path = _scenario(tmp_path, _doc())
        path.write_text(path.read_text() + extra + "\n")
        with pytest.raises(ConfigError, match=re.escape(key)):
            load_scenario(path)
