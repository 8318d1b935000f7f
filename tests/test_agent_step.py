"""One agent step: the building process and the single-building closed loop plan and apply alike.

The process (:class:`agents.process.BuildingAgent`, here under local control
on the in-process hub) and :func:`agents.closed_loop.run_closed_loop` both
plan with :func:`agents.step.solve_plan` and apply with
:func:`agents.plant.apply_flow`; this checks that what each feeds them (the
forecast window, the measured state, the plan's first move and modes) is the
same, so the two give the same trajectory.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from agents.ates_model import get_preset
from agents.closed_loop import run_closed_loop
from agents.plant import Doublet, apply_flow, model_step, plant_step
from agents.process import BuildingAgent
from agents.step import conventional_plan, fallback_plan, plan_message, solve_plan
from grid.errors import SolverError
from grid.protocol import messages as m
from grid.protocol import privacy
from grid.protocol.scenario import parse_scenario, scenario_path
from grid.runtime.bus import InProcessHub
from grid.runtime.proc import StopFlag

pytestmark = pytest.mark.usefixtures("instant_tokens")  # agents on an in-process hub (conftest)

RUN = "step"
PERIODS = 10


def _scenario():
    raw = tomllib.loads(scenario_path("smoke").read_text())
    raw["periods"] = PERIODS
    raw.setdefault("mpc", {})["preset"] = "paper2016"
    return parse_scenario(raw)


def test_process_and_closed_loop_give_the_same_trajectory():
    sc = _scenario()
    hub = InProcessHub()
    coord = hub.session("coordinator")
    coord.declare_token(f"ates/{RUN}/coord/alive")
    agent = BuildingAgent(hub.session("b01"), sc, "b01", RUN)
    agent.attach()
    coord.close()  # no coordinator: the agent runs every period under local control
    agent.run(StopFlag(), startup_timeout_s=5.0)
    applied = [m.decode(p) for k, p in hub.trace if k.endswith("/applied")]
    assert [a.period for a in applied] == list(range(PERIODS))

    loop = run_closed_loop(
        get_preset("paper2016"),
        agent.setup.demand_gj,
        PERIODS,
        horizon=sc.horizon,
        mip_gap=sc.mpc.mip_gap,
        time_limit_s=sc.mpc.time_limit_s,
    )
    assert [a.q_s_gj for a in applied] == pytest.approx(list(loop.q_s_gj), rel=1e-6, abs=1e-6)
    assert [a.u_m3_per_h for a in applied] == pytest.approx(list(loop.u_m3_per_h), rel=1e-6, abs=1e-6)
    assert [a.electricity_gj for a in applied] == pytest.approx(list(loop.electricity_gj), rel=1e-6, abs=1e-6)
    assert [a.energy_in_gj for a in applied] == pytest.approx(list(loop.energy_in_gj), rel=1e-6, abs=1e-6)
    # the process reports backup >= 0 (what the boiler/chiller served); the closed loop the paper's
    # signed mismatch d + Q_th: equal in size wherever the ATES does not oversupply
    for a, mismatch in zip(applied, loop.backup_gj):
        if np.sign(mismatch) == np.sign(a.demand_gj) or abs(mismatch) < 1e-9:
            assert a.backup_gj == pytest.approx(abs(mismatch), abs=1e-6)
    assert any(abs(u) > 0 for u in loop.u_m3_per_h)  # the case is not trivial


def test_apply_flow_is_the_model_without_doublets_and_the_plant_with_them():
    p = get_preset("physical")
    assert apply_flow(p, 50.0, -10.0, 120.0, modes=(1, 0)) == model_step(p, 50.0, -10.0, 120.0, 1, 0)
    dbl = [Doublet("w", "c", 0)]
    temps = {"w": 17.0, "c": 8.0}
    kw = dict(warm_inj_c=18.0, cold_inj_c=7.0, ambient_c=12.0)
    assert apply_flow(p, 50.0, -10.0, 120.0, doublets=dbl, well_temps_c=temps, **kw) == plant_step(
        p, dbl, 50.0, -10.0, 120.0, temps, **kw
    )
    heat = model_step(p, 50.0, -10.0, 120.0, 1, 0)
    assert heat.thermal_output_gj < 0 and heat.delivered_heat_gj == pytest.approx(-heat.thermal_output_gj)


class _Failing:
    horizon = 4

    class params:
        loss_a = 0.9

    def solve(self, *a, **kw):
        raise SolverError("infeasible", "no solution")


def test_a_failed_solve_is_the_storing_fallback_and_conventional_plans_pump_nothing():
    res = solve_plan(_Failing(), 10.0, np.ones(4))
    assert res.failed and res.status == "fallback:infeasible" and not np.any(res.u_m3_per_h)
    assert res.q_s_gj == pytest.approx([10.0, 9.0, 8.1, 7.29, 6.561])
    assert fallback_plan(10.0, 4, 0.9, "x").status == "fallback:x"
    conv = conventional_plan(10.0, 4, 0.9)
    assert conv.status == "conventional" and not conv.failed and conv.q_s_gj[-1] == pytest.approx(6.561)


def test_a_period_whose_decision_is_queued_has_passed():
    """A paused agent reads its queue as one batch: a Clock (or Round) of a period whose Decision is
    in the batch is stale (never planned: its plan would come after the decision), the Decision
    itself and a later period's Clock are not."""
    sc = _scenario()
    hub = InProcessHub()
    agent = BuildingAgent(hub.session("b01"), sc, "b01", RUN)
    keys = m.Keys(RUN)

    def env(k: int) -> dict:
        return dict(sender="coordinator", run_id=RUN, period=k, sim_time_h=k * sc.period_h)

    def clock(k: int) -> m.Clock:
        return m.Clock(**env(k), period_h=sc.period_h, horizon=sc.horizon, agents=["b01"], periods_total=PERIODS)

    decision = m.BuildingDecision(**env(3), agent_id="b01", rounds_used=0, accepted_u_m3_per_h=0.0)
    batch = [("msg", keys.clock, clock(3).to_bytes(), 0), ("msg", keys.decision_of("b01"), decision.to_bytes(), 0)]
    assert not agent._stale(clock(3))
    agent._note_clocks(batch)
    assert agent._stale(clock(3))
    assert not agent._stale(decision)
    assert not agent._stale(clock(4))
    # the public summary says so too (a building the decision gives no move); another building's
    # decision key is not ours, and the broadcast decision is not read with per-building keys
    summary = privacy.decision_summary(m.Decision(**env(4), rounds_used=0, accepted_u_m3_per_h={"b02": 1.0}))
    other = m.BuildingDecision(**env(5), agent_id="b02", rounds_used=0, accepted_u_m3_per_h=1.0)
    broadcast = m.Decision(**env(5), rounds_used=0, accepted_u_m3_per_h={"b01": 1.0})
    agent._note_clocks(
        [("msg", keys.decision_of("b02"), other.to_bytes(), 0), ("msg", keys.decision, broadcast.to_bytes(), 0)]
    )
    assert not agent._stale(clock(4))
    agent._note_clocks([("msg", keys.decision_summary, summary.to_bytes(), 0)])
    assert agent._stale(clock(4)) and not agent._stale(clock(5))


def test_a_clock_after_missed_periods_is_answered_only_when_it_is_current():
    """An agent back from a pause may hold a clock that arrived before its session was dropped, whose
    Decision never reached it: it answers a clock after missed periods only if the coordinator's token
    answers a query, its router link was not lost since the clock arrived and nothing newer is queued."""
    sc = _scenario()
    hub = InProcessHub()
    agent = BuildingAgent(hub.session("b01"), sc, "b01", RUN)
    keys = m.Keys(RUN)
    coord = hub.session("coordinator")
    plans: list[int] = []
    coord.subscribe(keys.plan("b01"), lambda _k, p: plans.append(m.decode(p).period))

    def clock(k: int) -> bytes:
        env = dict(sender="coordinator", run_id=RUN, period=k, sim_time_h=k * sc.period_h)
        return m.Clock(
            **env, period_h=sc.period_h, horizon=sc.horizon, agents=["b01"], periods_total=PERIODS
        ).to_bytes()

    agent.state = agent.state.replace(period=1, applied_through=1)  # it took part up to period 1, then was away
    # no coordinator token: nothing proves the clock current
    agent._losses_at_receipt = 0
    agent.handle(keys.clock, clock(4))
    assert plans == [] and agent.rejoins == [] and agent.state.stale_skipped == 1
    coord.declare_token(keys.service_alive("coord"))
    # the link was lost after the clock arrived (noticed on the round trip): it waits for the next
    agent.bus.link_losses = 1
    agent.handle(keys.clock, clock(5))
    assert plans == [] and agent.state.stale_skipped == 2
    # a newer clock queued behind it: that one is answered, not this
    agent._losses_at_receipt = 1
    agent.events.put(("msg", keys.clock, clock(7), 1))
    agent.handle(keys.clock, clock(6))
    assert plans == [] and agent.state.stale_skipped == 3
    # the coordinator's token is there, the link held and nothing newer is queued: it rejoins here
    agent.handle(keys.clock, clock(7))
    assert plans == [7] and [r["period"] for r in agent.rejoins] == [7]


def test_a_fresh_decision_of_a_period_the_building_did_not_plan_is_stale():
    """Away at period 7's clock (its last plan is of period 5), the building gets period 7's
    decision fresh from a coordinator that waited for it and then decided without it: never
    applied. A building without a plan (just restored from its checkpoint) still applies one."""
    sc = _scenario()
    agent = BuildingAgent(InProcessHub().session("b01"), sc, "b01", RUN)

    def env(k: int) -> dict:
        return dict(sender="coordinator", run_id=RUN, period=k, sim_time_h=k * sc.period_h)

    decision = m.BuildingDecision(**env(7), agent_id="b01", rounds_used=0, accepted_u_m3_per_h=0.0)
    assert agent.state.plan is None and not agent._stale(decision)
    conv = conventional_plan(10.0, sc.horizon, 0.9)
    planned_5 = plan_message(conv, {**env(5), "sender": "b01"}, "b01", 0, np.zeros(sc.horizon), 0.9)
    agent.state = agent.state.replace(plan=planned_5)
    assert agent._stale(decision)
    agent.state = agent.state.replace(plan=planned_5.model_copy(update={"period": 7}))
    assert not agent._stale(decision)
