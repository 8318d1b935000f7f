"""Scenario files: unknown keys rejected, ranges checked, seeded placement."""

from __future__ import annotations

import math
import tomllib
from itertools import combinations

import pytest

from grid.errors import ConfigError
from grid.scenario import load_scenario, parse_scenario, scenario_path, shipped_scenarios, thermal_radius_m


def test_shipped_scenarios_load():
    assert {"default", "smoke"} <= set(shipped_scenarios())
    default = load_scenario("default")
    assert (default.periods, len(default.sites), default.period_h) == (180, 10, 168.0)
    assert default.aquifer.backend == "embedded"
    smoke = load_scenario("smoke")
    assert (smoke.periods, len(smoke.sites)) == (8, 3)


def test_design_radius_matches_reference_value():
    # REFERENCES.md: V = 100 000 m3, L = 20 m -> R_th ~ 48.9 m
    assert thermal_radius_m(100_000, 20.0) == pytest.approx(48.9, abs=0.1)


def test_random_layout_respects_the_spacing_policy():
    sc = load_scenario("default")
    r = sc.design_radius_m * sc.buildings.spacing_factor
    warm = [s.warm_xy_m for s in sc.sites]
    cold = [s.cold_xy_m for s in sc.sites]
    assert min(math.dist(w, c) for w in warm for c in cold) >= r - 0.02
    for p in warm + cold:
        assert sc.buildings.margin_m <= p[0] <= 1000 - sc.buildings.margin_m
        assert sc.buildings.margin_m <= p[1] <= 1000 - sc.buildings.margin_m
    same = sc.buildings.same_kind_factor * sc.design_radius_m
    assert min(math.dist(a, b) for a, b in combinations(warm, 2)) >= same - 0.02


def test_same_seed_same_run_other_seed_other_layout():
    raw = tomllib.loads(scenario_path("smoke").read_text())
    a, b = parse_scenario(raw), parse_scenario(raw)
    assert a.sites == b.sites
    raw["seed"] = raw["seed"] + 1
    assert parse_scenario(raw).sites != a.sites


@pytest.mark.parametrize("doc, key", [
    ({"periods": 8, "perods": 3}, "perods"),
    ({"mpc": {"preset": "physical", "horizn": 4}}, "mpc.horizn"),
    ({"buildings": {"cout": 3}}, "buildings.cout"),
    ({"nonsense": {}}, "nonsense"),
])
def test_unknown_keys_are_rejected_naming_the_key(doc, key):
    with pytest.raises(ConfigError) as exc:
        parse_scenario(doc)
    assert exc.value.field == key
    assert "unknown key" in str(exc.value)


@pytest.mark.parametrize("doc, key, text", [
    ({"periods": 0}, "periods", "[1, 5000]"),
    ({"period_h": -1.0}, "period_h", "(0, 8760]"),
    ({"buildings": {"count": 500}}, "buildings.count", "[1, 200]"),
    ({"aquifer": {"cell_size_m": 7.0}}, "aquifer.cell_size_m", "divisor of 1000"),
    ({"coordination": {"round_deadline_ms": 1.0}}, "coordination.round_deadline_ms", "[10, 600000]"),
    ({"mpc": {"preset": "fancy"}}, "mpc.preset", "paper2016"),
    ({"ghg": {"chiller_eer": 0}}, "ghg.chiller_eer", "(0, 50]"),
    ({"seed": 1.5}, "seed", "integer"),
    ({"demand": {"scale_min": 2.0, "scale_max": 1.0}}, "demand.scale_max", ">= demand.scale_min"),
    ({"aquifer": {"warm_injection_temp_c": 10.0}}, "aquifer.warm_injection_temp_c", "above"),
])
def test_out_of_range_values_name_key_value_and_range(doc, key, text):
    with pytest.raises(ConfigError) as exc:
        parse_scenario(doc)
    msg = str(exc.value)
    assert exc.value.field == key and msg.startswith(f"{key} = ") and text in msg


def test_policy_that_does_not_fit_is_an_error():
    with pytest.raises(ConfigError, match="buildings.count"):
        parse_scenario({"buildings": {"count": 30, "spacing_factor": 6.0}})


def test_explicit_layout():
    doc = {"buildings": {"count": 2, "layout": "explicit", "site": [
        {"id": "north", "warm_xy_m": [200, 800], "cold_xy_m": [400, 800]},
        {"id": "south", "warm_xy_m": [200, 200], "cold_xy_m": [400, 200], "demand_scale": 2.0},
    ]}}
    sc = parse_scenario(doc)
    assert sc.building_ids == ["north", "south"] and sc.site("south").demand_scale == 2.0
    doc["buildings"]["site"][1]["cold_xy_m"] = [2000, 200]
    with pytest.raises(ConfigError, match=r"buildings.site\[1\].cold_xy_m\[0\]"):
        parse_scenario(doc)
    doc["buildings"]["site"] = doc["buildings"]["site"][:1]
    with pytest.raises(ConfigError, match="buildings.site"):
        parse_scenario(doc)


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("periods = [\n")
    with pytest.raises(ConfigError, match="valid TOML"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match="shipped scenario"):
        load_scenario("no-such-scenario")
