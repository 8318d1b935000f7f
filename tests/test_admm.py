"""ADMM coordination in process: dual update by hand, the schedule, exact finish, fallbacks,
and the distributed answer against the centralized one on a small case."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.ates_model import PHYSICAL
from agents.period_building import PeriodBuilding
from coordinator.admm import AdmmCoordination, AdmmSettings
from coordinator.algorithm import CouplingLimits, DecisionDraft, RoundInput, RoundRequest
from coordinator.arrays import interaction_from_pairs, period_context
from coordinator.centralized import solve_joint
from grid.errors import ConfigError
from grid.launch.inprocess import coordinated_period
from grid.protocol import messages as m
from grid.protocol.local_problem import LocalProblem

N = 12
IDS = ["A", "B", "C"]
#: A's warm well next to B's cold well, B's warm well next to C's cold well
G_PAIRS = {
    ("B-cold", "A-warm"): 1e-3,
    ("A-warm", "B-cold"): 1e-3,
    ("C-cold", "B-warm"): 8e-4,
    ("B-warm", "C-cold"): 8e-4,
}
BINDING = CouplingLimits(interaction_limit_k=0.5, balance_window_periods=10, balance_tolerance_gj=500.0)
LOOSE = CouplingLimits(interaction_limit_k=50.0, balance_window_periods=10, balance_tolerance_gj=1e6)


def summer_agents(n_weeks: int = 30) -> list[PeriodBuilding]:
    """Three buildings with surplus heat to store (different sizes)."""
    return [
        PeriodBuilding(a, -np.linspace(500.0, 200.0, n_weeks) * (1 + 0.2 * i), horizon=N) for i, a in enumerate(IDS)
    ]


def summer_first_round(limits: CouplingLimits) -> tuple[AdmmCoordination, dict[str, m.Plan], dict[str, LocalProblem]]:
    """The three summer buildings' round-0 plans and problems in period 0, with the ADMM
    coordination's coupling set at held energies 0.99 (the finish tests' common start)."""
    agents = summer_agents()
    alg = AdmmCoordination()
    alg.start_period(period_context(IDS, N, limits, interaction=interaction_from_pairs(IDS, G_PAIRS)))
    plans = {a.agent_id: a.solve(0, 0, want_problem=True) for a in agents}
    assert alg.coupling is not None
    alg.coupling.set_period(0, {a: 0.99 for a in IDS}, {})
    problems = {a: p.problem for a, p in plans.items() if p.problem is not None}
    return alg, plans, problems


def fake_plan(agent: str, energy: list[float], rnd: int = 0, period: int = 0) -> m.Plan:
    n = len(energy)
    return m.Plan(
        sender=agent,
        run_id="test",
        period=period,
        sim_time_h=0.0,
        agent_id=agent,
        round=rnd,
        u_m3_per_h=[e / 5.0 for e in energy],
        energy_in_gj=energy,
        q_s_gj=[0.0] * (n + 1),
        demand_gj=[0.0] * n,
        s_h=[0] * n,
        s_n=[0] * n,
        cost=0.0,
        status="optimal",
        solve_ms=0.0,
        loss_a=0.9,
    )


# --------------------------------------------------------------------------- the ADMM step by hand


def test_projection_and_scaled_dual_update_by_hand():
    """One agent, horizon 1, every period ends a window with tolerance 0: the coupling set is {0}."""
    alg = AdmmCoordination(AdmmSettings(rho=0.5, adaptive_rho=False, fix_round=5, warm_start=False))
    limits = CouplingLimits(interaction_limit_k=1.0, balance_window_periods=1, balance_tolerance_gj=0.0)
    ctx = period_context(("A",), 1, limits)
    alg.start_period(ctx)
    # round 0: x = 4 -> z = Proj(4 + 0) = 0, w = 0 + 4 - 0 = 4
    req = alg.on_plans(RoundInput(0, {"A": fake_plan("A", [4.0])}, frozenset(), False))
    assert isinstance(req, RoundRequest) and not req.fix_binaries
    assert req.rho == 0.5
    assert req.targets_gj["A"] == pytest.approx([0.0], abs=1e-6)
    assert req.duals_gj["A"] == pytest.approx([4.0], abs=1e-6)
    assert req.primal_residual == pytest.approx(4.0, abs=1e-6)
    # round 1: x = 1 -> z = Proj(1 + 4) = 0, w = 4 + 1 - 0 = 5, r = |x - z| = 1, s = rho |z - z_prev| = 0
    req = alg.on_plans(RoundInput(1, {"A": fake_plan("A", [1.0], rnd=1)}, frozenset(), False))
    assert isinstance(req, RoundRequest)
    assert req.duals_gj["A"] == pytest.approx([5.0], abs=1e-6)
    assert req.primal_residual == pytest.approx(1.0, abs=1e-6)
    assert req.dual_residual == pytest.approx(0.0, abs=1e-6)


def test_adaptive_rho_rescales_the_scaled_duals():
    alg = AdmmCoordination(AdmmSettings(rho=1.0, rho_mu=10.0, rho_tau=2.0, fix_round=5, warm_start=False))
    limits = CouplingLimits(interaction_limit_k=1.0, balance_window_periods=1, balance_tolerance_gj=0.0)
    alg.start_period(period_context(("A",), 1, limits))
    alg.on_plans(RoundInput(0, {"A": fake_plan("A", [4.0])}, frozenset(), False))  # w = 4
    # x = 30: r = 30 > 10 * s = 0 -> rho doubles, w = (4 + 30) / 2
    req = alg.on_plans(RoundInput(1, {"A": fake_plan("A", [30.0], rnd=1)}, frozenset(), False))
    assert req.rho == 2.0
    assert req.duals_gj["A"] == pytest.approx([17.0], abs=1e-6)


# --------------------------------------------------------------------------- the schedule with real MPCs


def test_no_rounds_when_the_first_plans_satisfy_the_coupling():
    agents = summer_agents()
    alg = AdmmCoordination()
    run = coordinated_period(alg, 0, agents, LOOSE, interaction_from_pairs(IDS, G_PAIRS))
    out, rounds = run.decision, run.rounds
    assert rounds == 0 and out.coupling_feasible
    assert "first plans" in out.note


def test_admm_finish_meets_the_coupling_exactly_and_matches_centralized():
    inter = interaction_from_pairs(IDS, G_PAIRS)
    agents = summer_agents()
    alg = AdmmCoordination(AdmmSettings(rho=0.005))
    local = {a.agent_id: a.solve(0, 0).energy_in_gj for a in agents}
    run = coordinated_period(alg, 0, agents, BINDING, inter, apply=False)
    out, rounds, plans = run.decision, run.rounds, run.last_plans
    oc = alg.outcomes[-1]
    # uncoordinated, both constraints are violated
    coupling = alg.coupling
    unc = coupling.evaluate(local)
    assert unc.interaction_violation_k > 0.1 and unc.balance_violation_gj > 1000.0
    # coordinated: rounds used, finished, exact
    assert isinstance(out, DecisionDraft) and 1 <= rounds <= 10
    assert out.coupling_feasible and not oc.fallback
    rep = coupling.evaluate(out.accepted_energy_gj)
    assert rep.interaction_violation_k <= 1e-6 and rep.balance_violation_gj <= 1e-6
    assert rep.max_disturbance_k == pytest.approx(out.max_planned_disturbance_k)
    # the accepted first moves are what the finish planned
    for a in IDS:
        assert out.accepted_energy_gj[a][0] == pytest.approx(
            PHYSICAL.b_gj_h_per_m3 * out.accepted_u_m3_per_h[a], rel=1e-3
        )
    # the centralized MIQP on the same period: the distributed cost within 0.5 %
    problems = {a: plans[a].problem for a in IDS}
    cen = solve_joint(problems, coupling, fix_binaries=False)
    assert cen.coupling_feasible
    gap = (oc.planned_cost - cen.total_cost) / cen.total_cost
    assert -1e-6 <= gap <= 0.005, gap


def test_distributed_matches_centralized_period_by_period():
    """Closed loop over three periods; in each, the centralized MIQP from the same state."""
    inter = interaction_from_pairs(IDS, G_PAIRS)
    agents = summer_agents()
    alg = AdmmCoordination(AdmmSettings(rho=0.005))
    gaps = []
    for k in range(3):
        run = coordinated_period(alg, k, agents, BINDING, inter, apply=False)
        out, plans = run.decision, run.last_plans
        assert out.coupling_feasible, (k, out.note)
        problems = {a: plans[a].problem for a in IDS}
        assert all(p is not None for p in problems.values()), "every binding period ends with the finish"
        cen = solve_joint(problems, alg.coupling, fix_binaries=False)
        gaps.append((alg.outcomes[-1].planned_cost - cen.total_cost) / cen.total_cost)
        for a in agents:
            a.apply(k, out.accepted_u_m3_per_h[a.agent_id])
    assert all(-1e-6 <= g <= 0.005 for g in gaps), gaps


def test_round_limit_zero_gives_the_safe_fallback():
    agents = summer_agents()
    alg = AdmmCoordination()
    run = coordinated_period(alg, 0, agents, BINDING, interaction_from_pairs(IDS, G_PAIRS), max_rounds=0)
    out, rounds = run.decision, run.rounds
    assert rounds == 0 and alg.outcomes[-1].fallback
    assert "safe fallback" in out.note and "zero flow" in out.note
    assert out.accepted_u_m3_per_h == {a: 0.0 for a in IDS}


def test_admm_stopped_early_still_finishes_and_says_so():
    agents = summer_agents()
    alg = AdmmCoordination(AdmmSettings(fix_round=1))
    run = coordinated_period(alg, 0, agents, BINDING, interaction_from_pairs(IDS, G_PAIRS))
    out, rounds = run.decision, run.rounds
    assert rounds == 1  # one ADMM round; its plans carry the problems, the finish needs no round
    assert "did not converge" in out.note and "safe fallback" in out.note and alg.outcomes[-1].finished
    assert out.fallback
    assert out.coupling_feasible


def test_finish_with_infeasible_binaries_is_least_violating():
    """The agents' own binaries run every pump at least at its minimum flow: with a tight
    balance that cannot be met; the finish says so and returns the least-violating plans."""
    inter = interaction_from_pairs(IDS, G_PAIRS)
    agents = summer_agents()
    alg = AdmmCoordination()
    alg.start_period(period_context(IDS, N, BINDING, interaction=inter))
    plans = {a.agent_id: a.solve(0, 0, want_problem=True) for a in agents}
    alg.coupling.set_period(0, {a: 0.99 for a in IDS}, {})
    sol = solve_joint({a: p.problem for a, p in plans.items()}, alg.coupling, fix_binaries=True)
    assert sol.least_violating and not sol.coupling_feasible
    assert "least-violating" in sol.note
    free = solve_joint({a: p.problem for a, p in plans.items()}, alg.coupling, fix_binaries=False)
    assert free.coupling_feasible and not free.least_violating  # switching pumps off makes it feasible
    assert sol.report.normalized_violation > 0


def test_missing_agent_is_held_at_its_plan_in_the_finish():
    inter = interaction_from_pairs(IDS, G_PAIRS)
    agents = summer_agents()
    alg = AdmmCoordination(AdmmSettings(fix_round=1))
    ctx = period_context(IDS, N, BINDING, interaction=inter)
    alg.start_period(ctx)
    plans = {a.agent_id: a.solve(0, 0) for a in agents}
    req = alg.on_plans(RoundInput(0, plans, frozenset(), False))
    assert isinstance(req, RoundRequest) and req.want_problem and not req.fix_binaries
    answers = {a.agent_id: a.answer(0, req, 1) for a in agents}
    assert all(p.problem is not None for p in answers.values())
    answers["C"] = plans["C"]  # C missed the last ADMM round: its round-0 plan (no problem) stands in
    out = alg.on_plans(RoundInput(1, answers, frozenset({"C"}), False))
    assert isinstance(out, DecisionDraft)  # the finish right after the last ADMM round
    assert out.accepted_energy_gj["C"] == pytest.approx(list(plans["C"].energy_in_gj))
    assert "held at their last plans: C" in out.note


def test_lost_agent_leaves_the_coupling_set():
    inter = interaction_from_pairs(IDS, G_PAIRS)
    agents = summer_agents()
    alg = AdmmCoordination()
    coordinated_period(alg, 0, agents, BINDING, inter)
    assert alg.coupling.n_wells == 6
    coordinated_period(alg, 1, agents[:2], BINDING, inter)  # C is gone
    assert alg.coupling.agents == ("A", "B") and alg.coupling.n_wells == 4
    assert "C-cold" not in alg.coupling.wells.well_ids


def test_bad_input_never_reaches_a_solver():
    with pytest.raises(ConfigError):
        AdmmSettings(rho=0.0)
    with pytest.raises(ConfigError):
        AdmmSettings(fix_round=0)
    agents = summer_agents()
    lp = agents[0].solve(0, 0, want_problem=True).problem
    bad = lp.model_dump()
    bad["b"][3] = math.nan
    with pytest.raises(ValueError):
        LocalProblem.model_validate(bad)
    bad = lp.model_dump()
    bad["flow_cols"][0] = lp.n_cols + 5
    with pytest.raises(ValueError, match="flow_cols"):
        LocalProblem.model_validate(bad)
