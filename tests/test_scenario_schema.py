"""The scenario file's pydantic models, their JSON Schema and ``grid scenario schema | check``."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

from grid.cli.main import main
from grid.errors import ConfigError
from grid.ghg import GhgFactors
from grid.protocol.scenario import (
    SECTION_MODELS,
    TOP_KEYS,
    ScenarioFile,
    SiteSpec,
    load_scenario,
    parse_scenario,
    scenario_json_schema,
    scenario_path,
    shipped_scenarios,
    validate_scenario,
)

DOCS = Path(__file__).resolve().parents[1] / "docs" / "scenarios.md"
JSON_TYPES = {"object", "array", "string", "number", "integer", "boolean", "null"}


def _deref(schema: dict[str, Any], node: dict[str, Any]) -> dict[str, Any]:
    ref = node.get("$ref")
    if ref is None:
        return node
    assert ref.startswith("#/$defs/"), ref
    return schema["$defs"][ref.removeprefix("#/$defs/")]


def _schema_errors(schema: dict[str, Any], node: dict[str, Any], value: Any, where: str) -> list[str]:
    """The keywords the scenario schema uses, checked by hand (jsonschema is not a dependency)."""
    node = _deref(schema, node)
    if "anyOf" in node:
        options = [_schema_errors(schema, n, value, where) for n in node["anyOf"]]
        return [] if any(not o for o in options) else [f"{where}: no anyOf option fits"]
    kind = node.get("type")
    checks = {
        "object": isinstance(value, dict),
        "array": isinstance(value, list),
        "string": isinstance(value, str),
        "boolean": isinstance(value, bool),
        "integer": isinstance(value, int) and not isinstance(value, bool),
        "number": isinstance(value, (int, float)) and not isinstance(value, bool),
    }
    if kind is not None and not checks[kind]:
        return [f"{where}: not {kind}"]
    errors = []
    if "enum" in node and value not in node["enum"]:
        errors.append(f"{where}: not in enum")
    if "minimum" in node and value < node["minimum"]:
        errors.append(f"{where}: below minimum")
    if "exclusiveMinimum" in node and value <= node["exclusiveMinimum"]:
        errors.append(f"{where}: not above exclusiveMinimum")
    if "maximum" in node and value > node["maximum"]:
        errors.append(f"{where}: above maximum")
    if "maxLength" in node and len(value) > node["maxLength"]:
        errors.append(f"{where}: too long")
    if kind == "array":
        if not node.get("minItems", 0) <= len(value) <= node.get("maxItems", math.inf):
            errors.append(f"{where}: wrong length")
        errors += [e for i, v in enumerate(value) for e in _schema_errors(schema, node["items"], v, f"{where}[{i}]")]
    if kind == "object":
        props = node.get("properties", {})
        for key, v in value.items():
            if key not in props:
                errors.append(f"{where}.{key}: not allowed") if node.get("additionalProperties") is False else None
                continue
            errors += _schema_errors(schema, props[key], v, f"{where}.{key}".lstrip("."))
        errors += [f"{where}.{k}: missing" for k in node.get("required", []) if k not in value]
    return errors


def _nodes(node: Any):
    if isinstance(node, dict):
        yield node
        for v in node.values():
            yield from _nodes(v)
    elif isinstance(node, list):
        for v in node:
            yield from _nodes(v)


# --------------------------------------------------------------------------- the schema


def test_schema_is_json_schema_with_every_section_and_key():
    schema = json.loads(json.dumps(scenario_json_schema()))  # plain JSON
    assert schema["$schema"].endswith("/draft/2020-12/schema")
    assert schema["type"] == "object" and schema["additionalProperties"] is False
    for node in _nodes(schema):
        if "type" in node and isinstance(node["type"], str):
            assert node["type"] in JSON_TYPES, node
        if "$ref" in node:
            _deref(schema, node)  # resolves
    props = schema["properties"]
    assert list(props) == list(ScenarioFile.model_fields)
    assert set(TOP_KEYS) | set(SECTION_MODELS) == set(props)
    for sec, model in SECTION_MODELS.items():
        table = _deref(schema, props[sec])
        assert table["additionalProperties"] is False
        assert set(model.model_fields) <= set(table["properties"]), sec
        for key, field in table["properties"].items():
            if key == "site":
                continue
            assert "default" in field and field.get("description"), f"{sec}.{key}"
            if field.get("type") in ("number", "integer"):
                assert "maximum" in field and ("minimum" in field or "exclusiveMinimum" in field), f"{sec}.{key}"
                assert "Range " in field["description"], f"{sec}.{key}"
    site = _deref(schema, _deref(schema, props["buildings"])["properties"]["site"]["items"])
    assert set(site["properties"]) == set(SiteSpec.model_fields) and set(site["required"]) == {"warm_xy_m", "cold_xy_m"}


def test_schema_descriptions_carry_units_and_ranges():
    d = scenario_json_schema()["$defs"]
    assert d["DemandSection"]["properties"]["heat_gj_per_kd"]["description"] == (
        "Heat demand per heating degree-day [GJ/(K day)]. Range [0, 1000], default 2.5."
    )
    assert "[kg CO2/kWh]" in d["GhgSection"]["properties"]["gas_kg_co2_per_kwh"]["description"]
    assert "Range (0, 50]" in d["GhgSection"]["properties"]["chiller_eer"]["description"]
    assert d["MpcSection"]["properties"]["preset"]["enum"] == ["paper2016", "physical"]


@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_scenario_fits_the_schema_and_the_models(name):
    doc = tomllib.loads(scenario_path(name).read_text())
    assert _schema_errors(scenario_json_schema(), scenario_json_schema(), doc, "") == []
    validate_scenario(doc)


@pytest.mark.parametrize(
    "doc",
    [
        {"periods": 0},
        {"perods": 3},
        {"mpc": {"preset": "fancy"}},
        {"ghg": {"chiller_eer": 0}},
        {"buildings": {"count": 2.0}},
        {"buildings": {"site": [{"warm_xy_m": [1, 2]}]}},
        {"security": {"enabled": 1}},
        {"name": "x" * 201},
    ],
)
def test_schema_and_models_reject_the_same_simple_mistakes(doc):
    assert _schema_errors(scenario_json_schema(), scenario_json_schema(), doc, "")
    with pytest.raises(ConfigError):
        validate_scenario(doc)


def test_ghg_defaults_are_the_accounting_defaults():
    sc = parse_scenario({})
    assert GhgFactors.from_mapping(sc.to_dict()["ghg"]) == GhgFactors()
    d = scenario_json_schema()["$defs"]["GhgSection"]["properties"]
    assert {k: v["default"] for k, v in d.items()} == vars(GhgFactors())


# --------------------------------------------------------------------------- error texts


@pytest.mark.parametrize(
    "doc, text",
    [
        ({"periods": 2.0}, "periods = 2.0: an integer in [1, 5000]"),
        ({"period_h": True}, "period_h = True: a number in (0, 8760]"),
        ({"period_h": float("nan")}, "period_h = nan: a finite number"),
        ({"demand": {"noise_rel": 2.0}}, "demand.noise_rel = 2.0: allowed range [0, 1]"),
        ({"mpc": {"preset": "fancy"}}, "mpc.preset = 'fancy': one of paper2016, physical"),
        ({"security": {"enabled": 1}}, "security.enabled = 1: true or false"),
        ({"name": 5}, "name = 5: a string"),
        ({"name": "x" * 201}, f"name = '{'x' * 40}...': at most 200 characters"),
        ({"mpc": 3}, "mpc = 3: a table [mpc]"),
        (
            {"mpc": {"horizn": 4}},
            "mpc.horizn = 4: unknown key; allowed: beta, epsilon, forecast, forecast_memory_periods, "
            "forecast_tau_periods, mip_gap, mode, preset, scenarios, time_limit_s",
        ),
        (
            {"buildings": {"count": 1, "layout": "explicit", "site": [{"warm_xy_m": [200, 200]}]}},
            "buildings.site[0].cold_xy_m = None: a list [x, y] in metres",
        ),
        (
            {
                "buildings": {
                    "count": 1,
                    "layout": "explicit",
                    "site": [{"warm_xy_m": [200, 200], "cold_xy_m": [400, "a"]}],
                }
            },
            "buildings.site[0].cold_xy_m[1] = 'a': a finite number",
        ),
        (
            {
                "buildings": {
                    "count": 1,
                    "layout": "explicit",
                    "site": [{"warm_xy_m": [200, 200], "cold_xy_m": [400, 200], "colour": "red"}],
                }
            },
            "buildings.site[0].colour = 'red': unknown key; allowed: id, warm_xy_m, cold_xy_m, demand_scale",
        ),
        (
            {
                "buildings": {
                    "count": 1,
                    "layout": "explicit",
                    "site": [{"id": "a b", "warm_xy_m": [200, 200], "cold_xy_m": [400, 200]}],
                }
            },
            "buildings.site[0].id = 'a b': 1-40 letters, digits, '_', '.', '-'",
        ),
        (
            {"coordination": {"central_time_limit_s": 30.0}},
            "coordination.central_time_limit_s = 30.0: allowed range (0, 20]",
        ),
        ({"periods": 0, "perods": 3}, "perods = 3: unknown key"),
    ],
)
def test_errors_name_key_value_and_allowed_values(doc, text):
    with pytest.raises(ConfigError) as exc:
        parse_scenario(doc)
    assert str(exc.value).startswith(text)


def test_derived_defaults():
    sc = parse_scenario({"coordination": {"coordinator_timeout_s": 30.0}})
    assert sc.coordination.central_time_limit_s == 10.0
    sc = parse_scenario({"period_h": 24.0, "coordination": {"balance_window": "legal"}})
    assert sc.coordination.balance_window_periods == 5 * 365


def test_study_key_view_checks_one_value():
    from grid.protocol.scenario import SECTIONS, TOP

    assert TOP["seed"].kind is int and SECTIONS["coordination"]["algorithm"].kind is str
    assert SECTIONS["ghg"]["chiller_eer"].default == GhgFactors().chiller_eer
    assert SECTIONS["buildings"]["spacing_factor"].check("buildings.spacing_factor", 2) == 2.0
    with pytest.raises(ConfigError, match=r"buildings.spacing_factor = 99.0: allowed range \[0.5, 10\]"):
        SECTIONS["buildings"]["spacing_factor"].check("buildings.spacing_factor", 99.0)
    assert "site" not in SECTIONS["buildings"]


# --------------------------------------------------------------------------- the command


def test_cli_writes_the_schema(tmp_path, capsys):
    out = tmp_path / "sub" / "scenario.schema.json"
    assert main(["scenario", "schema", "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == json.loads(json.dumps(scenario_json_schema()))
    assert main(["scenario", "schema"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(out.read_text())


def test_cli_check(tmp_path, capsys):
    assert main(["scenario", "check", "smoke"]) == 0
    assert capsys.readouterr().out.startswith("OK smoke")
    bad = tmp_path / "bad.toml"
    bad.write_text("[buildings]\ncount = 500\n")
    assert main(["scenario", "check", str(bad)]) == 2
    assert "buildings.count = 500: allowed range [1, 200]" in capsys.readouterr().err


def test_docs_list_every_key():
    text = DOCS.read_text()
    assert "grid scenario schema" in text
    keys = list(TOP_KEYS) + [k for m in SECTION_MODELS.values() for k in m.model_fields] + list(SiteSpec.model_fields)
    missing = [k for k in keys if f"`{k}`" not in text]
    assert not missing, missing


def test_loaded_scenario_sections_are_the_models():
    sc = load_scenario("smoke")
    for sec, model in SECTION_MODELS.items():
        assert type(getattr(sc, sec)) is model
    assert list(sc.to_dict()["buildings"]) == list(SECTION_MODELS["buildings"].model_fields)
