"""grid certs, the generated access-control policy and the [security] scenario section (no processes)."""

from __future__ import annotations

import json
import stat
import tomllib
from pathlib import Path

import pytest

from grid.cli.main import main as grid_main
from grid.errors import ConfigError
from grid.protocol.scenario import load_scenario, parse_scenario, scenario_path
from grid.runtime import security


def test_grid_certs_makes_a_ca_a_certificate_per_role_and_credentials(tmp_path: Path, capsys):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    out = tmp_path / "certs"
    assert grid_main(["certs", str(out), "--scenario", "smoke", "--run-id", "r1"]) == 0
    roles = ["router", "coordinator", "aquifer", "recorder", "live_view", "launcher", "b01", "b02", "b03"]
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    for role in roles:
        cert = x509.load_pem_x509_certificate((out / f"{role}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        cert.verify_directly_issued_by(ca)
        assert stat.S_IMODE((out / f"{role}.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((out / "ca.key").stat().st_mode) == 0o600
    creds = dict(line.split(":", 1) for line in (out / "credentials.txt").read_text().split())
    assert sorted(creds) == sorted(r for r in roles if r != "router")
    assert len(set(creds.values())) == len(creds) and all(len(p) >= 24 for p in creds.values())
    assert stat.S_IMODE((out / "credentials.txt").stat().st_mode) == 0o600
    b01 = json.loads((out / "zenoh" / "b01.json5").read_text())
    assert b01["transport"]["auth"]["usrpwd"] == {"user": "b01", "password": creds["b01"]}
    assert b01["transport"]["link"]["tls"]["connect_certificate"].endswith("b01.pem")
    assert stat.S_IMODE((out / "zenoh" / "b01.json5").stat().st_mode) == 0o600
    router = json.loads((out / "zenoh" / "router.json5").read_text())
    assert router["access_control"]["default_permission"] == "deny"
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True


def test_the_policy_lets_a_building_put_only_on_its_own_keys():
    acl = security.acl_policy(["coordinator", "aquifer", "recorder", "b01", "b02"], "r1")
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["b01:put"]["key_exprs"] == [
        "ates/r1/agents/b01/**",
        "ates/r1/permits/b01/request",
        "ates/r1/notice/b01",
    ]
    assert rules["b01:put"]["flows"] == ["ingress"]
    assert "ates/r1/permits/b01/reply" in rules["b01:subscribe"]["key_exprs"]
    assert not any("b02" in k for k in rules["b01:subscribe"]["key_exprs"])
    assert "recorder:put" not in rules and "ates/r1/**" in rules["recorder:subscribe"]["key_exprs"]
    assert "ates/r1/coord/**" in rules["coordinator:put"]["key_exprs"]
    assert rules["aquifer:queryable"]["key_exprs"] == ["ates/r1/aquifer/interaction", "ates/r1/aquifer/permit_check"]
    assert rules["coordinator:query"]["key_exprs"][0] == "ates/r1/aquifer/interaction"
    subj = {s["id"]: s for s in acl["subjects"]}
    assert subj["subject:b01"] == {"id": "subject:b01", "usernames": ["b01"], "cert_common_names": ["b01"]}
    pol = {p["id"]: p for p in acl["policies"]}
    assert all(r.startswith("b01:") for r in pol["policy:b01"]["rules"])


def test_the_policy_lets_a_building_receive_only_its_own_keys_and_the_public_ones():
    acl = security.acl_policy(["coordinator", "aquifer", "recorder", "b01", "b02"], "r1")
    rules = {r["id"]: r for r in acl["rules"]}
    root = "ates/r1/"
    got = {k.removeprefix(root) for k in rules["b01:receive"]["key_exprs"]}
    assert got == {
        "clock",
        "coord/round/b01",
        "coord/decision/b01",
        "aquifer/wells/b01",
        "coord/summary",
        "aquifer/summary",
        "coord/end",
        "permits/b01/reply",
    }
    assert rules["b01:receive"]["flows"] == ["egress"] and rules["b01:subscribe"]["flows"] == ["ingress"]
    # the full forms, every building's figures, go only to the roles that need them
    assert "ates/r1/coord/decision" in rules["aquifer:receive"]["key_exprs"]
    assert "ates/r1/aquifer/state" in rules["coordinator:receive"]["key_exprs"]
    for role in ("b01", "b02"):
        assert not {"ates/r1/coord/decision", "ates/r1/coord/round", "ates/r1/aquifer/state"} & set(
            rules[f"{role}:receive"]["key_exprs"] + rules[f"{role}:history-replies"]["key_exprs"]
        )
    # the broadcast of before (per_building_keys = false), for comparing
    old = {r["id"]: r for r in security.acl_policy(["b01"], "r1", per_building_keys=False)["rules"]}
    assert {"ates/r1/coord/decision", "ates/r1/aquifer/state"} <= set(old["b01:receive"]["key_exprs"])


def test_the_policy_lets_a_building_serve_the_publisher_cache_of_its_own_keys_only():
    """Zenoh's ``@adv`` key space (publisher cache): what b01 may declare, answer and receive."""
    acl = security.acl_policy(["coordinator", "recorder", "b01", "b02"], "r1")
    allowed: dict[tuple[str, str], set[str]] = {}
    for r in acl["rules"]:
        role = r["id"].split(":")[0]
        for msg in r["messages"]:
            for flow in r["flows"]:
                allowed.setdefault((role, f"{flow}:{msg}"), set()).update(r["key_exprs"])
    b01_queryables = allowed[("b01", "ingress:declare_queryable")]
    assert "ates/r1/agents/b01/**/@adv/**" in b01_queryables
    assert not any("b02" in k for k in b01_queryables | allowed[("b01", "ingress:reply")])
    assert "ates/r1/agents/b01/**" in allowed[("b01", "ingress:reply")]  # the cache's replies
    # the recorder asks every cache with one wildcard; each publisher must be allowed to receive it
    assert "ates/r1/**/@adv/**" in allowed[("recorder", "ingress:query")]
    assert "ates/r1/**/@adv/**" in allowed[("b01", "egress:query")]
    assert ("recorder", "ingress:declare_queryable") not in allowed
    assert ("recorder", "ingress:reply") not in allowed


def test_security_section_off_in_smoke_on_in_secure():
    assert load_scenario("smoke").security.enabled is False
    sec = load_scenario("secure")
    assert (sec.security.enabled, sec.security.tls, sec.security.auth, sec.security.access_control) == (True,) * 4
    smoke = tomllib.loads(scenario_path("smoke").read_text())
    secure = tomllib.loads(scenario_path("secure").read_text())
    for k in ("name", "description", "security"):
        smoke.pop(k), secure.pop(k)
    assert smoke == secure  # a copy of smoke, security aside


def test_security_section_rejects_unknown_keys():
    raw = tomllib.loads(scenario_path("smoke").read_text())
    raw["security"] = {"enabled": True, "tsl": True}
    with pytest.raises(ConfigError, match="security.tsl"):
        parse_scenario(raw)


def test_compose_secure_services_mount_only_their_own_key(tmp_path: Path):
    import importlib

    from tests.test_compose import ROOT, load_yaml

    services = load_yaml((ROOT / "compose.yaml").read_text())["services"]
    secure = {n: s for n, s in services.items() if n.endswith("-secure")}
    assert set(secure) == {"router-secure", "recorder-secure", "aquifer-secure", "coordinator-secure", "b01-secure"}
    for name, svc in secure.items():
        role = name.removesuffix("-secure")
        keys = [v for v in svc["volumes"] if v.split(":")[0].endswith(".key")]
        assert keys == [f"./certs/{role}.key:/certs/{role}.key:ro"], name
        assert any(v.startswith("./certs/ca.pem:") for v in svc["volumes"])
        cmd = svc["command"]
        conf = cmd[cmd.index("-c" if role == "router" else "--zenoh-config") + 1]
        assert conf == f"/certs/zenoh/{role}.json5"
        if role != "router":
            module = cmd[2]
            main_mod = module if module.startswith("grid.") else f"{module}.__main__"
            args = (
                importlib.import_module(main_mod)
                .build_parser()
                .parse_args(
                    [
                        a.replace("${RUN_ID:-compose}", "compose").replace("${SCENARIO:-default}", "default")
                        for a in cmd[3:]
                    ]
                )
            )
            assert args.connect == ["tls/router-secure:7448"]
    # the files the services mount are what `grid certs` writes (paths under --path-root /certs)
    assert (
        grid_main(
            [
                "certs",
                str(tmp_path),
                "--scenario",
                "default",
                "--run-id",
                "demo",
                "--host",
                "router-secure",
                "--path-root",
                "/certs",
            ]
        )
        == 0
    )
    for svc in secure.values():
        for v in svc["volumes"]:
            src = v.split(":")[0]
            if src.startswith("./certs/"):
                assert (tmp_path / src.removeprefix("./certs/")).exists(), src
    conf = json.loads((tmp_path / "zenoh" / "b01.json5").read_text())
    assert conf["transport"]["link"]["tls"]["connect_private_key"] == "/certs/b01.key"
