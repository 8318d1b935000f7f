"""coordinator.arrays: plans, interaction and period context from arrays; one period in process."""

from __future__ import annotations

import numpy as np
import pytest

from coordinator import (
    AcceptPlans,
    CouplingLimits,
    RoundRequest,
    interaction_from_pairs,
    period_context,
    plan_from_arrays,
    plan_from_solution,
    run_period,
)
from grid.errors import ConfigError

LIMITS = CouplingLimits(interaction_limit_k=0.5, balance_window_periods=10, balance_tolerance_gj=500.0)


def test_plan_defaults_follow_the_arrays():
    p = plan_from_arrays("A", [10.0, -20.0, 0.0], [50.0, -100.0, 0.0], loss_a=0.5)
    assert p.q_s_gj == pytest.approx([0.0, 50.0, -75.0, -37.5])
    assert p.s_n == [1, 0, 0] and p.s_h == [0, 1, 0]
    assert p.agent_id == "A" and p.round == 0 and p.demand_gj == [0.0] * 3


@pytest.mark.parametrize("kwargs", [dict(energy_in_gj=[1.0]), dict(energy_in_gj=[1.0, float("nan")])])
def test_bad_arrays_are_config_errors(kwargs):
    with pytest.raises(ConfigError):
        plan_from_arrays("A", [1.0, 2.0], **kwargs)


def test_plan_from_an_mpc_like_answer_keeps_its_local_cost():
    class Answer:
        u_m3_per_h = np.array([10.0, 0.0])
        energy_in_gj = np.array([56.0, 0.0])
        q_s_gj = np.array([0.0, 56.0, 55.0])
        demand_gj = np.array([-60.0, 0.0])
        s_h = np.array([0.0, 0.0])
        s_n = np.array([1.0, 0.0])
        cost, local_cost, status = 7.0, 5.0, "optimal"

    p = plan_from_solution("B", Answer(), loss_a=0.99, round_no=2)
    assert (p.cost, p.local_cost, p.round, p.s_n) == (7.0, 5.0, 2, [1, 0])
    Answer.local_cost = float("nan")
    assert plan_from_solution("B", Answer()).local_cost == 7.0


def test_interaction_signs_follow_the_source_well():
    it = interaction_from_pairs(["A", "B"], {("B-cold", "A-warm"): 1e-3, ("A-warm", "B-cold"): 2e-3})
    i = it.well_ids.index
    assert it.g_k_per_gj[i("B-cold"), i("A-warm")] == 1e-3
    assert it.g_k_per_gj[i("A-warm"), i("B-cold")] == -2e-3
    assert np.count_nonzero(it.g_k_per_gj) == 2
    with pytest.raises(ConfigError):
        interaction_from_pairs(["A"], {("A-warm", "B-cold"): 1e-3})


def test_run_period_with_the_default_algorithm():
    ctx = period_context(["A", "B"], 2, LIMITS, applied_energy_gj={"A": [10.0, 5.0]})
    assert ctx.cumulative_net_energy_gj == 15.0 and ctx.applied_energy_gj["B"] == []
    seen = []

    def respond(request, round_no):
        seen.append((round_no, request))
        return {a: plan_from_arrays(a, [u, u], [5.0 * u, 5.0 * u]) for a, u in (("A", 1.0), ("B", -2.0))}

    run = run_period(AcceptPlans(), ctx, respond)
    assert run.rounds == 0 and len(seen) == 1 and isinstance(seen[0][1], RoundRequest)
    assert not seen[0][1].targets_gj
    assert run.decision.accepted_u_m3_per_h == {"A": 1.0, "B": -2.0}


def test_round_limit_overrides_a_request_and_missing_agents_keep_their_plan():
    class AlwaysAsk:
        name = "ask"

        def start_period(self, ctx):
            self.inputs = []

        def on_plans(self, rnd):
            self.inputs.append(rnd)
            return RoundRequest(rho=1.0)

    alg = AlwaysAsk()
    ctx = period_context(["A", "B"], 1, LIMITS, max_rounds=2)

    def respond(request, round_no):
        plans = {"A": plan_from_arrays("A", [float(round_no)], [0.0], round_no=round_no)}
        if round_no == 0:
            plans["B"] = plan_from_arrays("B", [3.0], [0.0])
        return plans

    run = run_period(alg, ctx, respond)
    assert run.rounds == 2 and "round limit" in run.decision.note
    assert [r.missing for r in alg.inputs] == [frozenset(), {"B"}, {"B"}] and alg.inputs[-1].final
    assert run.decision.accepted_u_m3_per_h == {"A": 2.0, "B": 3.0}
    with pytest.raises(ConfigError):
        run_period(alg, ctx, lambda request, round_no: {"A": plan_from_arrays("A", [0.0], [0.0])})
