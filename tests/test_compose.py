"""compose.yaml: the pinned official router image and services that run the project's real entry points."""

from __future__ import annotations

import importlib
import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _scalar(text: str):
    text = text.strip()
    if text.startswith("["):
        return json.loads(text)
    if text[:1] in "\"'":
        return text[1:-1]
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    return text


def load_yaml(text: str):
    """PyYAML when installed, else a parser for the block subset compose.yaml uses."""
    try:
        import yaml

        return yaml.safe_load(text)
    except ImportError:
        pass
    lines = [
        (len(line) - len(line.lstrip(" ")), line.strip())
        for line in text.splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]

    def block(i: int, indent: int):
        if lines[i][1].startswith("- "):
            out = []
            while i < len(lines) and lines[i][0] == indent and lines[i][1].startswith("- "):
                out.append(_scalar(lines[i][1][2:]))
                i += 1
            return out, i
        out = {}
        while i < len(lines) and lines[i][0] == indent:
            key, _, rest = lines[i][1].partition(":")
            i += 1
            if rest.strip():
                out[key.strip()] = _scalar(rest)
            else:
                out[key.strip()], i = block(i, lines[i][0])
        return out, i

    doc, _ = block(0, 0)
    return doc


@pytest.fixture(scope="module")
def compose():
    return load_yaml((ROOT / "compose.yaml").read_text())


ENTRY = {"aquifer": "aquifer", "coordinator": "coordinator", "recorder": "grid.record.recorder", "building": "agents"}


def test_router_is_the_official_image_pinned(compose):
    router = compose["services"]["router"]
    assert re.fullmatch(r"eclipse/zenoh:\d+\.\d+\.\d+", router["image"]), router["image"]
    cmd = router["command"]
    assert "--no-multicast-scouting" in cmd
    assert cmd[cmd.index("--listen") + 1].endswith(":7447")


def test_services_and_a_scalable_building(compose):
    services = compose["services"]
    assert set(ENTRY) | {"router"} <= set(services)
    building = services["building"]
    assert "container_name" not in building and "ports" not in building  # replicas must not clash
    assert building["deploy"]["replicas"] >= 1
    assert "--id" in building["command"] and building["command"][building["command"].index("--id") + 1] == "auto"


def _expand(arg: str) -> str:
    return re.sub(r"\$\{(\w+):-([^}]*)\}", lambda mt: mt.group(2), arg)


@pytest.mark.parametrize("service", sorted(ENTRY))
def test_each_command_is_a_real_entry_point_that_accepts_its_arguments(compose, service):
    svc = compose["services"][service]
    cmd = [_expand(a) for a in svc["command"]]
    assert cmd[:2] == ["python", "-m"]
    module = cmd[2]
    assert module == ENTRY[service]
    assert importlib.util.find_spec(module) is not None
    main_mod = module if module.startswith("grid.") else f"{module}.__main__"
    parser = importlib.import_module(main_mod).build_parser()
    args = parser.parse_args(cmd[3:])  # exits (fails the test) on an unknown option
    assert args.connect == ["tcp/router:7447"]  # explicit endpoint: the router service
    assert args.run_id == "compose"
    if hasattr(args, "scenario"):
        from grid.protocol.scenario import load_scenario

        assert load_scenario(args.scenario).name == "default"
    assert svc["build"] == "." and "router" in svc["depends_on"]


def test_dockerfile_installs_the_project():
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.1\d", text, re.M)
    for pkg in ("grid", "agents", "coordinator", "aquifer"):
        assert re.search(rf"^COPY {pkg} ", text, re.M), pkg
    assert "pip install" in text


def test_one_agent_host_per_machine_each_on_its_own_meshed_router(compose):
    from agents.__main__ import build_parser
    from agents.host import parse_ids
    from grid.protocol.scenario import load_scenario

    services = compose["services"]
    hosts = {n: s for n, s in services.items() if n.startswith("agent-host-")}
    assert len(hosts) >= 2
    ids: list[str] = []
    routers = set()
    for svc in hosts.values():
        cmd = [_expand(a) for a in svc["command"]]
        assert cmd[:3] == ["python", "-m", "agents"]
        args = build_parser().parse_args(cmd[3:])
        assert args.id is None and args.ids
        ids += parse_ids(args.ids, load_scenario(args.scenario).building_ids)
        (endpoint,) = args.connect
        router = endpoint.split("/")[1].split(":")[0]
        assert router in services and router in svc["depends_on"]
        routers.add(router)
    assert sorted(ids) == load_scenario("default").building_ids  # every building once
    assert len(routers) == len(hosts)  # one router per machine
    for name in routers - {"router"}:
        cmd = services[name]["command"]
        assert "--no-multicast-scouting" in cmd and cmd[cmd.index("--connect") + 1] == "tcp/router:7447"
