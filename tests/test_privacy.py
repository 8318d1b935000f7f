"""Each building sees only its own (docs/security.md, "Who learns what"), in a real secure run.

An insider holds b01's certificate and password (the run's own ``b01.json5``)
and, during a ``grid run`` of the secure scenario, subscribes to everything
it can name: ``**``, the run's ``ates/<run>/**``, every key expression of the
protocol with wildcards and for each building, with and without the
publishers' history, and queries the run's keys. Every payload it receives is
checked for another building's id or well id (a ``Clock``'s list of who takes
part is public). With per-building keys (the default) it receives its own
round, decision and wells and the public summaries, and nothing naming b02 or
b03; with ``security.per_building_keys = false`` (the broadcast of before)
the same insider reads b02's and b03's moves and wells: the check can fail.
"""

from __future__ import annotations

import json
import os
import signal
import threading
from pathlib import Path

import pytest

from grid.protocol import messages as m
from grid.protocol import privacy
from grid.record.mcap_reader import read_run
from tests.secutil import names_of_others, open_session, secure_scenario
from tests.test_failures import Run

PERIODS = 10
OTHERS = {"b02", "b03"}
DATA = Path(__file__).parent / "data" / "schema2"


def _key_exprs(run_id: str) -> list[str]:
    """Everything the insider asks for: the wildcards and each building's instance of every key."""
    root = f"ates/{run_id}"
    out = ["**", f"{root}/**", "ates/*/**"]
    for pattern in m.KEY_TYPES:
        out.append(f"{root}/{pattern}")
        if "*" in pattern:
            out += [f"{root}/{pattern.replace('*', b)}" for b in ("b01", "b02", "b03")]
    return sorted(set(out))


def _insider_run(tmp: Path, per_building_keys: bool) -> tuple[dict, list[tuple[str, bytes]], int, Run]:
    scen = secure_scenario(tmp, "insider", periods=PERIODS)
    text = scen.read_text()
    assert "\n[security]\n" in text
    scen.write_text(
        text.replace("\n[security]\n", f"\n[security]\nper_building_keys = {str(per_building_keys).lower()}\n")
    )
    run = Run(scen, tmp / "run")
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()
    coord_pid: int | None = None
    session = None

    def on_sample(sample) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    try:
        pids = run.pids()
        run.wait_period(1)
        # the insider must meet a running grid: the coordinator is held while it subscribes
        coord_pid = pids["coordinator"]
        os.kill(coord_pid, signal.SIGSTOP)
        held_at = run.coord_periods()
        proc = json.loads((run.out / "processes.json").read_text())
        run_id, ep = proc["run_id"], proc["endpoint"]
        conf = json.loads((run.out / "security" / "zenoh" / "b01.json5").read_text())
        session = open_session(conf, ep)
        import zenoh.ext as zext

        for kx in _key_exprs(run_id):
            session.declare_subscriber(kx, on_sample)
        for kx in ("**", f"ates/{run_id}/**"):
            zext.declare_advanced_subscriber(
                session, kx, on_sample, history=zext.HistoryConfig(detect_late_publishers=True)
            )
        for kx in (f"ates/{run_id}/**", f"ates/{run_id}/coord/decision/b02", f"ates/{run_id}/aquifer/wells/*"):
            for reply in session.get(kx, timeout=2.0):
                if reply.ok is not None:
                    on_sample(reply.ok)
        for _ in session.get(f"ates/_flush/{session.zid()}", timeout=3.0):  # the declarations are in
            pass
        os.kill(coord_pid, signal.SIGCONT)
        coord_pid = None
        summary = run.finish(timeout_s=180)
    finally:
        if coord_pid is not None:
            os.kill(coord_pid, signal.SIGCONT)
        if session is not None:
            session.close()
        run.cleanup()
    with lock:
        return summary, list(got), held_at, run


@pytest.fixture(scope="module")
def per_building(tmp_path_factory):
    return _insider_run(tmp_path_factory.mktemp("private"), True)


@pytest.mark.processes
def test_an_insider_with_b01s_credentials_receives_nothing_of_another_building(per_building):
    s, got, held_at, run = per_building
    assert s["periods_completed"] == PERIODS and s["security"]["access_control"], run.stdout
    assert got, "the insider received nothing at all (not a test of what it may see)"
    findings = {}
    for key, payload in got:
        hits = names_of_others(payload, OTHERS)
        if hits:
            findings.setdefault(key, hits[:3])
    assert findings == {}
    types: dict[str, int] = {}
    own_decisions = set()
    for key, payload in got:
        msg = m.decode_on_key(key, payload)
        types[msg.TYPE] = types.get(msg.TYPE, 0) + 1
        if isinstance(msg, m.BuildingDecision):
            assert msg.agent_id == "b01" and key.endswith("/coord/decision/b01")
            own_decisions.add(msg.period)
    # none of the full forms, nobody else's plans, moves or fields
    assert not set(types) & {"Decision", "Round", "AquiferState", "Plan", "Applied", "Forecast", "AquiferField"}
    # its own decision of every period from the one the insider met to the last, its wells, the summaries
    assert own_decisions and own_decisions == set(range(min(own_decisions), PERIODS))
    assert min(own_decisions) <= held_at + 1
    assert types["BuildingWells"] >= PERIODS - held_at - 1
    assert types["DecisionSummary"] >= PERIODS - held_at - 1 and types["AquiferSummary"] >= PERIODS - held_at - 1


@pytest.mark.processes
def test_the_run_with_per_building_keys_is_whole_and_its_counts_are_exact(per_building):
    s, got, held_at, run = per_building
    assert s["published_equals_recorded"], s["count_mismatch"]
    assert s["exit_status"] == 0, s["losses"]
    keys = m.Keys(s["run_id"])
    for b in ("b01", "b02", "b03"):
        for key in (keys.decision_of(b), keys.wells_of(b)):
            assert s["recorded"][key] == PERIODS, key
    # the recorder (an observer) still has every building's figures, in the full forms too
    full = [raw for raw in read_run(run.out) if raw.topic == keys.decision]
    assert len(full) == PERIODS and all(
        set(m.decode(raw.data).accepted_u_m3_per_h) == {"b01", "b02", "b03"} for raw in full
    )


@pytest.mark.processes
def test_with_the_broadcast_the_same_insider_reads_the_other_buildings(tmp_path):
    s, got, held_at, run = _insider_run(tmp_path, False)
    assert s["periods_completed"] == PERIODS, run.stdout
    leaked = {m.decode_on_key(k, p).TYPE for k, p in got if names_of_others(p, OTHERS)}
    assert {"Decision", "AquiferState"} <= leaked, leaked


def test_the_check_finds_other_buildings_in_the_old_broadcast_and_none_in_the_parts():
    """The broadcast Decision and AquiferState of a schema-2 log name b02 and b03; the parts cut for
    b01 from the same messages (grid.protocol.privacy) and the public summaries name nobody."""
    found: dict[str, int] = {}
    for raw in read_run(DATA / "smoke-run.mcap"):
        msg = m.decode_on_key(raw.topic, raw.data)
        if names_of_others(raw.data, OTHERS):
            found[msg.TYPE] = found.get(msg.TYPE, 0) + 1
        parts: list[m.Message] = []
        if isinstance(msg, m.Decision):
            owner = {f"{b}-{kind}": b for b in ("b01", "b02", "b03") for kind in ("warm", "cold")}
            part = privacy.decision_for(msg, "b01", owner)
            assert part is not None and part.accepted_u_m3_per_h == msg.accepted_u_m3_per_h["b01"]
            parts += [part, privacy.decision_summary(msg)]
        elif isinstance(msg, m.AquiferState):
            own = privacy.wells_for(msg, "b01")
            assert own.wells and {w.well_id for w in own.wells} == {"b01-warm", "b01-cold"}
            parts += [own, privacy.aquifer_summary(msg)]
        elif isinstance(msg, m.Clock):
            parts.append(msg)  # who takes part is public
        for p in parts:
            assert names_of_others(p.to_bytes(), OTHERS) == [], p.TYPE
    assert found["Decision"] == 4 and found["AquiferState"] == 4
