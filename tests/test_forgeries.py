"""Schema-valid forgeries on a run with security off (docs/security.md, "Semantic checks").

Each of these once crashed or misled the receivers: a decision for period
99999 (IndexError in the agents' apply), a clock for period 99999 (the
fallback plan), one forged RunEnd (every agent exited), a plan for b02 with
u = 123.456 m³/h (accepted by the coordinator). Now every receiver drops them,
counted by reason, and the run completes as if they had not been sent.
"""

from __future__ import annotations

import json
import os
import signal
import time

import pytest

from grid.protocol import messages as m
from grid.protocol import privacy
from grid.record.mcap_reader import iter_messages
from grid.runtime.bus import BusConfig, ZenohBus
from tests.test_failures import Run, _scenario

pytestmark = pytest.mark.processes

PERIODS = 20
MARK = 123.456


def forgeries(run_id: str, k: int) -> dict[str, tuple[str, m.Message]]:
    keys = m.Keys(run_id)
    env = dict(run_id=run_id, period=k, sim_time_h=k * 168.0)
    all3 = ["b01", "b02", "b03"]
    n = 12
    plan = dict(
        round=0,
        energy_in_gj=[1.0] * n,
        q_s_gj=[0.0] * (n + 1),
        demand_gj=[0.0] * n,
        s_h=[1] * n,
        s_n=[0] * n,
        cost=0.0,
        status="optimal",
        solve_ms=1.0,
    )
    out: dict[str, tuple[str, m.Message]] = {
        "decision for period 99999": (
            keys.decision,
            m.Decision(
                sender="coordinator",
                rounds_used=0,
                accepted_u_m3_per_h={a: 50.0 for a in all3},
                **dict(env, period=99999, sim_time_h=0.0),
            ),
        ),
        "clock for period 99999": (
            keys.clock,
            m.Clock(
                sender="coordinator",
                period_h=168.0,
                horizon=n,
                agents=all3,
                periods_total=PERIODS,
                **dict(env, period=99999, sim_time_h=99999 * 168.0),
            ),
        ),
        "run end after 2 periods": (keys.run_end, m.RunEnd(sender="coordinator", periods_completed=2, **env)),
        "run end after 99999 periods": (keys.run_end, m.RunEnd(sender="coordinator", periods_completed=99999, **env)),
        "plan for b02, u = 123.456": (
            keys.plan("b02"),
            m.Plan(sender="b02", agent_id="b02", u_m3_per_h=[MARK] * n, **plan, **env),
        ),
        "plan for b02, 3 steps": (
            keys.plan("b02"),
            m.Plan(
                sender="b02",
                agent_id="b02",
                **dict(plan, energy_in_gj=[1.0] * 3, q_s_gj=[0.0] * 4, demand_gj=[0.0] * 3, s_h=[1] * 3, s_n=[0] * 3),
                u_m3_per_h=[1.0] * 3,
                **env,
            ),
        ),
        "decision sent by b01": (
            keys.decision,
            m.Decision(sender="b01", rounds_used=0, accepted_u_m3_per_h={a: MARK for a in all3}, **env),
        ),
        "decision with u = 1e6": (
            keys.decision,
            m.Decision(
                sender="coordinator",
                rounds_used=0,
                accepted_u_m3_per_h={a: 1e6 for a in all3},
                **dict(env, period=k + 1, sim_time_h=(k + 1) * 168.0),
            ),
        ),
        "clock with horizon 3": (
            keys.clock,
            m.Clock(
                sender="coordinator",
                period_h=168.0,
                horizon=3,
                agents=all3,
                periods_total=PERIODS,
                **dict(env, period=k + 1, sim_time_h=(k + 1) * 168.0),
            ),
        ),
        "applied of another run": (
            keys.applied("b01"),
            m.Applied(
                sender="b01",
                agent_id="b01",
                u_m3_per_h=MARK,
                wells=[],
                demand_gj=0.0,
                delivered_heat_gj=0.0,
                delivered_cold_gj=0.0,
                backup_gj=0.0,
                electricity_gj=0.0,
                q_s_gj=0.0,
                s_h=0,
                s_n=0,
                status="x",
                solve_ms=0.0,
                **dict(env, run_id="another-run"),
            ),
        ),
    }
    # each building receives its own decision key (security.per_building_keys): the same three forged
    # decisions there, one per building
    for name in ("decision for period 99999", "decision sent by b01", "decision with u = 1e6"):
        _key, dec = out[name]
        assert isinstance(dec, m.Decision)
        for a in all3:
            part = privacy.decision_for(dec, a, {})
            assert part is not None
            out[f"{name}, on {a}'s key"] = (keys.decision_of(a), part)
    return out


@pytest.fixture(scope="module")
def forged_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("forged")
    run = Run(_scenario(tmp, "forged", periods=PERIODS), tmp / "run")
    coord_pid: int | None = None
    try:
        pids = run.pids()
        run.wait_period(2)
        # the forgeries must meet a live run: the coordinator is held (SIGSTOP) while they go out, so
        # the run cannot end before them however fast the machine is (about a second, far within
        # the agents' coordinator timeout and the router's lease); what it was sent reaches it after
        coord_pid = pids["coordinator"]
        os.kill(coord_pid, signal.SIGSTOP)
        proc = json.loads((run.out / "processes.json").read_text())
        forged = forgeries(proc["run_id"], run.coord_periods())
        bus = ZenohBus(BusConfig.client(proc["endpoint"]), "intruder")
        try:
            for key, msg in forged.values():
                bus.publish(key, msg)
            bus.flush()
            sent_at = run.coord_periods()
            time.sleep(0.5)
        finally:
            bus.close()
        os.kill(coord_pid, signal.SIGCONT)
        coord_pid = None
        summary = run.finish(timeout_s=120)
    finally:
        if coord_pid is not None:
            os.kill(coord_pid, signal.SIGCONT)
        run.cleanup()
    return run, summary, forged, sent_at


def test_forgeries_crash_nobody_and_the_run_completes(forged_run):
    run, s, forged, sent_at = forged_run
    assert sent_at < PERIODS, "the forgeries came after the run"
    assert s["periods_completed"] == PERIODS, run.stdout
    assert all(rc == 0 for n, rc in s["exit_codes"].items() if n != "router"), s["exit_codes"]
    assert s["aquifer"]["periods_stepped"] == PERIODS
    applied = {}
    for _topic, _schema, *_, data in iter_messages(run.out / "traffic.mcap"):
        msg = m.decode(data)
        if isinstance(msg, m.Applied) and msg.run_id == s["run_id"]:
            assert abs(msg.u_m3_per_h) <= 100.0 + 1e-3  # nobody applied a forged move
            applied.setdefault(msg.agent_id, set()).add(msg.period)
    assert applied == {a: set(range(PERIODS)) for a in ("b01", "b02", "b03")}


def test_forgeries_are_dropped_and_counted_by_reason(forged_run):
    run, s, forged, sent_at = forged_run
    by = s["dropped_by_reason"]
    for agent in ("agent-b01", "agent-b02", "agent-b03"):
        # decision 99999, clock 99999, run end 99999 -> period; decision by b01 -> sender;
        # decision u = 1e6 -> bounds; clock with horizon 3 -> clock
        assert by[agent] == {"period": 3, "sender": 1, "bounds": 1, "clock": 1}, by
    # the two plans (bounds, horizon), the applied of another run (run_id)
    assert by["coordinator"] == {"bounds": 1, "horizon": 1, "run_id": 1}, by
    # decision 99999, clock 99999, run end 99999 (period); decision by b01 (sender); u = 1e6 (bounds);
    # clock with horizon 3 (clock); the applied of another run (run_id)
    assert by["aquifer"] == {"period": 3, "sender": 1, "bounds": 1, "clock": 1, "run_id": 1}, by
    # the recorder stores what is well formed; each forged message once more than published
    mismatch = s["count_mismatch"]
    per_key: dict[str, int] = {}
    for key, _msg in forged.values():
        per_key[key] = per_key.get(key, 0) + 1
    assert {k: r - p for k, (p, r) in mismatch.items()} == per_key
