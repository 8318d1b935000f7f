"""Two hosts: router, coordinator, aquifer and recorder in one network namespace, the agents in
another, joined by a veth pair (addresses assigned inside the two namespaces only), over TLS with
mutual authentication, user/password and the access-control policy (docs/security.md).

Skips, with the reason, where network namespaces cannot be made (not root, no `ip`, no
CAP_SYS_ADMIN). The namespaces (and with them the veth pair) and every process are removed
in every case.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from grid.protocol.scenario import load_scenario
from grid.record.mcap_reader import count_messages
from grid.runtime import security
from grid.runtime.proc import read_stats
from tests.procutil import kill_tree, wait_until

pytestmark = pytest.mark.processes

ADDR_A, ADDR_B = "10.200.0.1", "10.200.0.2"
SCENARIO = "secure"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


@pytest.fixture
def two_namespaces():
    if shutil.which("ip") is None:
        pytest.skip("the `ip` command (iproute2) is not installed")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = uuid.uuid4().hex[:6]
    ns_a, ns_b = f"ates-a-{tag}", f"ates-b-{tag}"
    veth_a, veth_b = f"va{tag}", f"vb{tag}"
    made: list[str] = []
    try:
        for ns in (ns_a, ns_b):
            res = _ip("netns", "add", ns, check=False)
            if res.returncode != 0:
                pytest.skip(f"cannot create a network namespace: {res.stderr.strip()}")
            made.append(ns)
        _ip("link", "add", veth_a, "netns", ns_a, "type", "veth", "peer", "name", veth_b, "netns", ns_b)
        for ns, dev, addr in ((ns_a, veth_a, ADDR_A), (ns_b, veth_b, ADDR_B)):
            _ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        ping = subprocess.run(
            ["ip", "netns", "exec", ns_b, "ping", "-c", "1", "-W", "2", ADDR_A],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if shutil.which("ping") and ping.returncode != 0:
            pytest.fail(f"the veth pair does not carry traffic: {ping.stdout} {ping.stderr}")
        yield ns_a, ns_b
    finally:
        for ns in made:
            _ip("netns", "del", ns, check=False)  # removes the veth pair with it


def test_a_run_spread_over_two_hosts_over_tls_completes_with_nothing_lost(two_namespaces, tmp_path: Path):
    ns_a, ns_b = two_namespaces
    sc = load_scenario(SCENARIO)
    run_id = f"twohosts-{uuid.uuid4().hex[:6]}"
    certs = security.make_certs(tmp_path / "certs", security.scenario_roles(sc.building_ids), hosts=[ADDR_A])
    conf = security.write_configs(certs, run_id, tmp_path / "zenoh")
    ep = f"tls/{ADDR_A}:7447"
    procs: dict[str, subprocess.Popen] = {}
    stats = tmp_path / "proc"
    stats.mkdir()

    def start(name: str, ns: str, module: str, *args: str, role: str | None = None) -> None:
        argv = ["ip", "netns", "exec", ns, sys.executable, "-m", module, *args]
        if module != "grid.runtime.router":
            argv += [
                "--connect",
                ep,
                "--run-id",
                run_id,
                "--stats-file",
                str(stats / f"{name}.json"),
                "--zenoh-config",
                str(conf[role or name]),
            ]
        log = open(stats / f"{name}.log", "wb")
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        procs[name] = subprocess.Popen(
            argv,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
            cwd=Path(__file__).resolve().parent.parent,
        )
        log.close()

    try:
        start("router", ns_a, "grid.runtime.router", "--listen", ep, "--zenoh-config", str(conf["router"]))
        wait_until(lambda: b"listening" in (stats / "router.log").read_bytes(), 20.0, what="router up")
        start("recorder", ns_a, "grid.record.recorder", "--out", str(tmp_path / "traffic.mcap"))
        wait_until(lambda: (tmp_path / "traffic.mcap").exists(), 30.0, what="recorder file")
        start("aquifer", ns_a, "aquifer", "--scenario", SCENARIO)
        start(
            "coordinator",
            ns_a,
            "coordinator",
            "--scenario",
            SCENARIO,
            "--wait-for",
            "aquifer",
            "--wait-for",
            "recorder",
        )
        for bid in sc.building_ids:  # the other host
            start(f"agent-{bid}", ns_b, "agents", "--id", bid, "--scenario", SCENARIO, role=bid)
        workers = [n for n in procs if n not in ("router", "recorder")]
        for name in workers:
            procs[name].wait(timeout=150)
        procs["recorder"].wait(timeout=30)
        codes = {n: procs[n].returncode for n in workers + ["recorder"]}
        logs = {n: (stats / f"{n}.log").read_text(errors="replace")[-600:] for n in codes if codes[n]}
        assert all(rc == 0 for rc in codes.values()), (codes, logs)
        coord = read_stats(stats / "coordinator.json")
        assert coord["periods_completed"] == sc.periods
        assert not coord.get("lost_agents")
        published: dict[str, int] = {}
        for f in stats.glob("*.json"):
            for key, n in ((read_stats(f) or {}).get("published") or {}).items():
                published[key] = published.get(key, 0) + n
        recorded = count_messages(tmp_path / "traffic.mcap")
        assert published == recorded  # nothing lost between the hosts
        for bid in sc.building_ids:  # every plan and every applied move crossed the veth pair
            assert recorded[f"ates/{run_id}/agents/{bid}/plan"] == sc.periods
            assert recorded[f"ates/{run_id}/agents/{bid}/applied"] == sc.periods
        for bid in sc.building_ids:
            st = read_stats(stats / f"agent-{bid}.json")
            assert st["applied_through"] == sc.periods - 1 and not st["local_mode"]
    finally:
        live = [p for p in procs.values() if p.poll() is None]
        for p in live:
            p.terminate()
        for p in live:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                kill_tree([p.pid])
                p.wait(timeout=5)
