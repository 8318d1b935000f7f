"""The coordinator's period cycle on the in-process bus, with real agents and aquifer.

No sockets: every process's logic runs in a thread over grid.runtime.bus.InProcessHub
(DESIGN: transport behind a small interface).
"""

from __future__ import annotations

import threading
import tomllib

import numpy as np
import pytest

from agents.building_apply import well_flows
from agents.plant import model_step
from agents.process import BuildingAgent
from aquifer.service import AquiferService
from coordinator.algorithm import AcceptPlans, DecisionDraft, RoundRequest, accept_as_is
from coordinator.cycle import Coordinator
from coordinator.permit_requests import decide_permit_requests
from coordinator.rounds import substitute
from grid.protocol import messages as m
from grid.protocol.scenario import parse_scenario, scenario_path
from grid.runtime.bus import InProcessHub
from grid.runtime.proc import StopFlag

pytestmark = pytest.mark.usefixtures("instant_tokens")  # agents on an in-process hub (conftest)

RUN = "t1"


#: round deadline of these tests unless one needs a short one: only there to stop a hang, never
#: reached by an agent that answers, however loaded the machine (the smoke file's 3 s was, at load 180)
GENEROUS_ROUND_DEADLINE_MS = 20_000.0


def smoke(**changes):
    raw = tomllib.loads(scenario_path("smoke").read_text())
    raw.setdefault("coordination", {})["round_deadline_ms"] = GENEROUS_ROUND_DEADLINE_MS
    for dotted, value in changes.items():
        sec, _, key = dotted.rpartition("__")
        (raw.setdefault(sec, {}) if sec else raw)[key] = value
    return parse_scenario(raw)


class Grid:
    """Coordinator + agents + aquifer threads on one hub."""

    def __init__(self, sc, algorithm=None, agents=None, with_aquifer=True):
        self.hub = InProcessHub()
        self.sc = sc
        self.stop = StopFlag()
        self.coord = Coordinator(
            self.hub.session("coordinator"),
            sc,
            RUN,
            algorithm,
            wait_for=("aquifer",) if with_aquifer else (),
            query_interaction=False,
        )
        ids = sc.building_ids if agents is None else agents
        self.agents = {a: BuildingAgent(self.hub.session(a), sc, a, RUN) for a in ids}
        self.aquifer = AquiferService(self.hub.session("aquifer"), sc, RUN) if with_aquifer else None
        self.coord.attach()
        for ag in self.agents.values():
            ag.attach()
        if self.aquifer:
            self.aquifer.attach()

    def run(self, timeout_s=60.0, during=None):
        threads = [threading.Thread(target=ag.run, args=(self.stop,), daemon=True) for ag in self.agents.values()]
        if self.aquifer:
            threads.append(threading.Thread(target=self.aquifer.run, args=(self.stop,), daemon=True))
        for t in threads:
            t.start()
        result = {}
        ct = threading.Thread(target=lambda: result.update(self.coord.run(self.stop)), daemon=True)
        ct.start()
        if during:
            during(self)
        ct.join(timeout_s)
        alive = ct.is_alive()
        self.stop.set()
        for t in threads:
            t.join(10)
        assert not alive, "coordinator did not finish in time"
        return result

    def messages(self, type_name):
        out = []
        for key, payload in self.hub.trace:
            if m.expected_type(key) == type_name:
                try:
                    out.append(m.decode(payload))
                except Exception:
                    pass
        return out


def test_default_cycle_accepts_the_agents_plans():
    sc = smoke(periods=3)
    g = Grid(sc)
    stats = g.run()
    assert stats["periods_completed"] == 3 and stats["end_reason"] == "done"
    clocks, plans, decisions = g.messages("Clock"), g.messages("Plan"), g.messages("Decision")
    applied, states = g.messages("Applied"), g.messages("AquiferState")
    assert [c.period for c in clocks] == [0, 1, 2]
    assert len(plans) == len(applied) == 9 and len(states) == 3
    assert [d.rounds_used for d in decisions] == [0, 0, 0] and not g.messages("Round")
    for d in decisions:
        for p in (p for p in plans if p.period == d.period):
            assert d.accepted_u_m3_per_h[p.agent_id] == pytest.approx(p.u_m3_per_h[0])
    for a in applied:  # the aquifer saw each doublet's two flows, opposite and equal
        warm, cold = a.wells
        assert warm.flow_m3_per_h == pytest.approx(-cold.flow_m3_per_h) == pytest.approx(a.u_m3_per_h)
    # the agents' stored energy follows the ATES model from the applied moves
    b01 = [a for a in applied if a.agent_id == "b01"]
    assert b01[1].q_s_gj == pytest.approx(
        g.agents["b01"].state.model_params.loss_a * b01[0].q_s_gj + b01[0].energy_in_gj
    )
    figs = stats["periods"][0]["round_figures"][0]
    assert figs["answered"] == sc.building_ids and figs["overhead_ms"] is not None
    assert g.messages("RunEnd")[0].periods_completed == 3


class ScriptedAdmm:
    """A test algorithm: one coupling round with targets, one fix-binaries round, then decide."""

    name = "scripted"

    def __init__(self):
        self.seen = []

    def start_period(self, ctx):
        self.ctx = ctx

    def on_plans(self, rnd):
        self.seen.append((self.ctx.period, rnd.round, {a: p.round for a, p in rnd.plans.items()}))
        if rnd.round == 0:
            targets = {a: [0.0] * len(p.energy_in_gj) for a, p in rnd.plans.items()}
            return RoundRequest(rho=50.0, targets_gj=targets, duals_gj={}, primal_residual=1.0)
        if rnd.round == 1:
            return RoundRequest(rho=50.0, targets_gj={}, fix_binaries=True)
        return DecisionDraft(
            accepted_u_m3_per_h={a: p.u_m3_per_h[0] for a, p in rnd.plans.items()},
            primal_residual=0.25,
            note="scripted",
        )


def test_round_machinery_drives_agents_through_coupling_and_fixed_binaries():
    sc = smoke(periods=2)
    algo = ScriptedAdmm()
    g = Grid(sc, algo)
    stats = g.run()
    assert stats["periods_completed"] == 2
    rounds = g.messages("Round")
    assert [(r.period, r.round, r.fix_binaries) for r in rounds] == [
        (0, 1, False),
        (0, 2, True),
        (1, 1, False),
        (1, 2, True),
    ]
    # every agent answered every round with that round's number
    assert [s[1] for s in algo.seen] == [0, 1, 2, 0, 1, 2]
    assert all(set(rs.values()) == {s[1]} for s in algo.seen for rs in [s[2]])
    plans = g.messages("Plan")
    by = {(p.period, p.agent_id, p.round): p for p in plans}
    moved = 0
    for a in sc.building_ids:
        p0, p1, p2 = by[(1, a, 0)], by[(1, a, 1)], by[(1, a, 2)]
        # the coupling term pulls the energy towards the target (0): never further away
        assert np.sum(np.square(p1.energy_in_gj)) <= np.sum(np.square(p0.energy_in_gj)) + 1e-6
        moved += np.sum(np.square(p1.energy_in_gj)) < np.sum(np.square(p0.energy_in_gj)) - 1e-6
        # fix_binaries keeps the round-1 modes
        assert p2.s_h == p1.s_h and p2.s_n == p1.s_n
    assert moved >= 1
    decisions = g.messages("Decision")
    assert [d.rounds_used for d in decisions] == [2, 2]
    assert decisions[0].primal_residual == 0.25 and decisions[0].note == "scripted"
    for d in decisions:
        assert d.accepted_u_m3_per_h == {a: by[(d.period, a, 2)].u_m3_per_h[0] for a in sc.building_ids}
    assert len(stats["periods"][0]["round_figures"]) == 3


class NeverSatisfied(AcceptPlans):
    name = "never"

    def on_plans(self, rnd):
        if rnd.final:
            return accept_as_is(rnd.plans, note="gave up")
        return RoundRequest(rho=1.0)


def test_round_limit_ends_the_period():
    sc = smoke(periods=1, coordination__max_rounds=3)
    g = Grid(sc, NeverSatisfied(), with_aquifer=False)
    g.run()
    assert [r.round for r in g.messages("Round")] == [1, 2, 3]
    (d,) = g.messages("Decision")
    assert d.rounds_used == 3 and d.note == "gave up"


def test_silent_agent_gets_a_substitute_plan_after_the_deadline():
    sc = smoke(
        periods=2,
        coordination__round_deadline_ms=1500.0,
        coordination__applied_deadline_ms=500.0,
        coordination__coordinator_timeout_s=2.0,
    )
    g = Grid(sc, agents=["b01", "b02"])
    ghost = g.hub.session("b03")
    ghost.declare_token(m.Keys(RUN).alive("b03"))  # alive but never answers
    stats = g.run()
    decisions = g.messages("Decision")
    # b03 is missing in every period; whether b01 and b02 made the 1.5 s deadline too depends on
    # the machine's load, which this test is not about
    assert len(decisions) == 2 and all("b03" in d.missing_agents for d in decisions)
    assert all(d.accepted_u_m3_per_h["b03"] == 0.0 and d.fallback for d in decisions)
    assert "b03" in stats["periods"][0]["round_figures"][0]["missing"]
    assert len(g.messages("AquiferState")) == 2  # the aquifer stepped without b03's Applied


def test_substitute_plans_carry_a_storage_loss_factor():
    """A substitute for a late agent keeps its last plan's loss factor: the coupling's storage model
    needs one, and a substitute without it stopped ADMM for every agent (plan_loss_a raised)."""
    from coordinator.period_coupling import plan_loss_a

    sc = smoke(periods=3)
    g = Grid(sc, agents=["b01"], with_aquifer=False)
    zero = substitute(g.coord.state, "b01", 0)
    assert zero.status == "substitute-zero" and plan_loss_a(zero, None) == 0.0
    n = sc.horizon
    g.coord.state.inbox.last_plan["b01"] = zero.model_copy(
        update=dict(period=0, u_m3_per_h=[5.0] * n, q_s_gj=[10.0] * (n + 1), loss_a=0.97)
    )
    shifted = substitute(g.coord.state, "b01", 2)
    assert shifted.status == "substitute-shifted" and plan_loss_a(shifted, None) == 0.97
    assert shifted.u_m3_per_h[: n - 2] == [5.0] * (n - 2) and shifted.u_m3_per_h[n - 2 :] == [0.0, 0.0]


def test_lost_agent_and_invalid_plan_are_handled():
    sc = smoke(periods=4)
    g = Grid(sc)
    keys = m.Keys(RUN)

    def during(grid):
        import time

        deadline = time.monotonic() + 30
        while grid.coord.state.ledger.periods_completed < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        grid.hub.session("intruder").publish_raw(keys.plan("b02"), b'{"msg_type": "Plan", "u_m3_per_h": [1e999]}')
        grid.agents["b03"].bus.close()  # its token disappears: lost
        grid.agents["b03"].ended = True

    stats = g.run(during=during)
    assert stats["periods_completed"] == 4
    lost = stats["lost_agents"]
    assert [x["agent"] for x in lost] == ["b03"] and lost[0]["period"] >= 1
    assert stats["dropped_invalid"] == {keys.plan("b02"): 1}
    assert g.messages("Clock")[-1].agents == ["b01", "b02"]
    assert any("b03 lost" in n.text for n in g.messages("Notice"))


def test_agent_goes_local_when_the_coordinator_disappears():
    sc = smoke(periods=4)
    hub = InProcessHub()
    coord_bus = hub.session("coordinator")
    coord_bus.declare_token(f"ates/{RUN}/coord/alive")
    agent = BuildingAgent(hub.session("b01"), sc, "b01", RUN)
    agent.attach()
    stop = StopFlag()
    coord_bus.close()  # the coordinator is gone
    agent.run(stop, startup_timeout_s=5.0)
    applied = [m.decode(p) for k, p in hub.trace if k.endswith("/applied")]
    assert [a.period for a in applied] == [0, 1, 2, 3] and all(a.local_only for a in applied)
    notices = [m.decode(p) for k, p in hub.trace if "/notice/" in k]
    assert notices and "local MPC" in notices[0].text and agent.local_mode


def test_model_step_and_well_flows():
    from agents.ates_model import get_preset

    p = get_preset("physical")
    out = model_step(p, 100.0, -20.0, 150.0, 1, 0)  # heating with the heat pump
    assert out.s_h == 1 and out.energy_in_gj == pytest.approx(-20.0 * p.b_gj_h_per_m3)
    served = min(150.0, p.alpha * 20.0 * p.b_gj_h_per_m3)
    assert out.delivered_heat_gj == pytest.approx(served) and out.backup_gj == pytest.approx(150.0 - served)
    assert out.q_next_gj == pytest.approx(p.loss_a * 100.0 + out.energy_in_gj)
    none = model_step(p, 100.0, 0.0, -80.0, 0, 0)
    assert none.backup_gj == pytest.approx(80.0) and none.delivered_cold_gj == 0.0
    sc = smoke()
    warm, cold = well_flows(sc.sites[0], 30.0, 16.0, 8.0, 12.0)
    assert (warm.flow_m3_per_h, warm.inj_temp_c, cold.flow_m3_per_h) == (30.0, 16.0, -30.0)
    warm, cold = well_flows(sc.sites[0], -30.0, 16.0, 8.0, 12.0)
    assert (warm.flow_m3_per_h, cold.flow_m3_per_h, cold.inj_temp_c) == (-30.0, 30.0, 8.0)


def test_permit_requests_over_the_bus_are_answered_and_bad_ones_denied():
    """Grant, unknown building, duplicate number, unreadable payload: each gets a reply, none crashes
    (a valid request at the period's decision, an unreadable one at once)."""
    sc = smoke()
    hub = InProcessHub()
    coord = Coordinator(hub.session("coordinator"), sc, RUN, wait_for=(), query_interaction=False)
    coord.attach()
    keys = m.Keys(RUN)
    replies = []
    hub.session("watch").subscribe(keys.permit_reply_all, lambda k, p: replies.append(m.decode(p)))
    app = hub.session("b01")

    def ask(agent, no, payload=None):
        env = dict(sender=agent, run_id=RUN, period=0, sim_time_h=0.0)
        if payload is not None:
            app.publish_raw(keys.permit_request(agent), payload)
        else:
            app.publish(
                keys.permit_request(agent),
                m.PermitRequest(**env, agent_id=agent, request_no=no, design_volume_m3=sc.buildings.design_volume_m3),
            )
        coord._pump(0.1)
        coord._publish(decide_permit_requests(coord.state, coord._permit_check))  # the period's decision
        return replies[-1]

    first = ask("b01", 0)
    assert first.agent_id == "b01" and first.request_no == 0
    assert "duplicate" in ask("b01", 0).reason
    assert "unknown building" in ask("b99", 0).reason
    bad = ask("b02", 0, b'{"msg_type": "PermitRequest", "design_volume_m3": "lots"}')
    assert not bad.granted and "invalid request" in bad.reason
    counts = coord.state.permits.counts()
    assert counts["requested"] == 4 and counts["denied"] + counts["granted"] == 4
    assert counts["denied_by_reason"]["duplicate"] == 1 and counts["denied_by_reason"]["invalid"] == 1
