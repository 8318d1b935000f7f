"""A killed router and a paused agent (issue: no silent data loss), with real processes.

The router comes back on the same endpoint and every client reconnects; the
run completes. A paused agent is lost while it is away, rejoins at a clock
when it resumes, and never plans or applies a period that has passed.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest

from grid.protocol import messages as m
from grid.record.mcap_reader import read_run
from grid.runtime.bus import BusConfig, ZenohBus
from tests.procutil import run_pids, wait_until
from tests.test_faults_launcher import coord_periods, finish, scenario, start

pytestmark = pytest.mark.processes


def test_a_killed_router_is_restarted_on_its_endpoint_and_every_client_reconnects(tmp_path):
    out = tmp_path / "run"
    proc = start(scenario(tmp_path, "router", 30, short_deadlines=True), out)
    try:
        pids = wait_until(lambda: run_pids(out), 60.0, what="processes.json")
        endpoint = json.loads((out / "processes.json").read_text())["endpoint"]
        wait_until(lambda: coord_periods(out) >= 8, 90.0, what="period 8")
        in_flight = coord_periods(out)  # the period under way when the router dies
        os.kill(pids["router"], signal.SIGKILL)
    finally:
        rc, stdout = finish(proc, out, 150.0)
    s = json.loads((out / "summary.json").read_text())
    (restart,) = [r for r in s["restarts"] if r["service"] == "router"]
    assert restart["exit_status"] == -signal.SIGKILL and restart["spawned_after_s"] < 5.0
    assert s["endpoint"] == endpoint  # the same endpoint
    assert s["periods_completed"] == 30 and s["end_reason"] == "done", stdout
    assert s["lost_agents"] == [], s["lost_agents"]  # the router's loss is not the agents'
    assert s["local_control"] == {}
    # whatever did not make it through the gap is counted, never silently missing
    gap = sum(s["published"].values()) - sum(s["recorded"].values())
    assert s["losses"].get("messages_lost", {}).get("count", 0) == max(gap, 0)
    assert rc == s["exit_status"] and rc in (0, 4, 5), (stdout, s["losses"])
    # A plan in flight when the router dies can miss its round while the links are back
    # before the coordinator notices: that agent is held at its last plan for that one
    # period, counted (exit 5), never silent. Nothing else may be lost.
    assert set(s["losses"]) <= {"messages_lost", "periods_uncoordinated"}, s["losses"]
    unco = s["losses"].get("periods_uncoordinated", {}).get("by_agent", {})
    assert all(set(per) <= {in_flight, in_flight + 1} for per in unco.values()), (in_flight, unco)
    assert (rc == 5) == bool(unco)


PAUSE_PERIODS = 30
#: longer than the smoke scenario's round (3 s) and applied (2 s) deadlines [s]
STALE_AFTER_S = 4.0


def test_a_paused_agent_rejoins_at_a_clock_and_never_uses_a_passed_period(tmp_path):
    """b02 is stopped until the router drops it (its lease); at that moment the coordinator is
    stopped too (from an observer's liveliness callback). b02 resumes once everything it still
    has queued is past its deadline, and the coordinator goes on once b02's token is back. So
    b02 is back before the next clock however fast the machine is. While b02 is stopped but not
    yet dropped every period waits the round deadline, so the pause spans a few periods, not a
    number that depends on the machine's speed. (Held only once the coordinator had counted b02
    lost, 1 s after the token went, the periods without b02 took 50 ms each on an idle machine,
    and b02 once came back in the last period.)"""
    out = tmp_path / "run"
    proc = start(scenario(tmp_path, "pause", PAUSE_PERIODS, short_deadlines=True), out)
    coord: int | None = None
    bus = None
    held = threading.Event()
    try:
        pids = wait_until(lambda: run_pids(out), 60.0, what="processes.json")
        wait_until(lambda: coord_periods(out) >= 5, 90.0, what="period 5")
        procs = json.loads((out / "processes.json").read_text())
        bus = ZenohBus(BusConfig.client(procs["endpoint"]), "observer")
        token = m.Keys(procs["run_id"]).alive("b02")
        coord = coord_pid = pids["coordinator"]

        def on_token(key: str, alive: bool) -> None:
            if not alive and not held.is_set():  # the router dropped b02: hold the coordinator now
                os.kill(coord_pid, signal.SIGSTOP)
                held.set()

        os.kill(pids["agent-b02"], signal.SIGSTOP)
        bus.subscribe_liveliness(token, on_token)
        # longer than the 10 s lease: the router drops b02's token
        wait_until(held.is_set, 90.0, poll_s=0.05, what="b02's token dropped")
        time.sleep(STALE_AFTER_S)  # what b02 still has queued is past its deadline when it reads it
        os.kill(pids["agent-b02"], signal.SIGCONT)
        wait_until(lambda: bus.alive(token), 30.0, poll_s=0.1, what="b02's token back")
        os.kill(coord, signal.SIGCONT)
        coord = None
    finally:
        if coord is not None:
            os.kill(coord, signal.SIGCONT)
        if bus is not None:
            bus.close()
        rc, stdout = finish(proc, out, 180.0)
    s = json.loads((out / "summary.json").read_text())
    assert s["periods_completed"] == PAUSE_PERIODS, stdout
    assert [x["agent"] for x in s["lost_agents"]] == ["b02"]
    b02 = json.loads((out / "proc" / "agent-b02.json").read_text())
    assert not b02["local_mode"] and b02["rejoins"], b02  # back under coordination, announced
    rejoined_at = b02["rejoins"][0]["period"]
    missed = s["losses"]["periods_uncoordinated"]["by_agent"]["b02"]
    decisions: dict[int, m.Decision] = {}
    late_plans, late_applied, local = [], [], []
    for raw in read_run(out):
        msg = m.decode(raw.data)
        if isinstance(msg, m.Decision):
            decisions[msg.period] = msg
        elif isinstance(msg, m.Plan) and msg.agent_id == "b02":
            if msg.period in decisions and msg.wall_time_ns > decisions[msg.period].wall_time_ns:
                late_plans.append(msg.period)  # a plan for a period already decided
            local += [msg.period] if msg.local_only else []
        elif isinstance(msg, m.Applied) and msg.agent_id == "b02" and min(missed) <= msg.period < rejoined_at:
            late_applied.append(msg.period)  # a period that passed while it was paused
    assert late_plans == [] and late_applied == [] and local == []
    # the periods it missed are counted, and it took part again from its rejoin on
    assert missed == list(range(min(missed), max(missed) + 1)) and max(missed) < rejoined_at < PAUSE_PERIODS - 1
    assert rc == 5 == s["exit_status"], stdout
