"""In-process buildings and a period loop for coordination tests (no bus, no processes).

Nothing here re-implements the agent or the cycle: :class:`LocalAgent` plans
with :func:`agents.step.solve_plan` / :func:`agents.step.plan_message` and
applies with :func:`agents.plant.apply_flow` (what ``agents.process.BuildingAgent``
does), and :func:`run_period` runs :func:`coordinator.period.decide` (what
``coordinator.cycle.Coordinator`` does), only with direct calls in place of
Zenoh and deadlines.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agents import ates_model as am
from agents.mpc import CouplingTerms, MpcController, stage_cost
from agents.plant import apply_flow
from agents.step import plan_message, solve_plan
from coordinator.algorithm import CouplingLimits, DecisionDraft, Interaction, PeriodContext, RoundRequest
from coordinator.period import decide
from grid.protocol import messages as m


@dataclass
class LocalAgent:
    agent_id: str
    demand_gj: np.ndarray
    params: am.AtesParams = am.PHYSICAL
    horizon: int = 12
    q_s_gj: float = 0.0
    ctrl: MpcController = None
    plan: m.Plan | None = None
    applied: list[float] = field(default_factory=list)
    stage_costs: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.ctrl is None:
            self.ctrl = MpcController(self.params, horizon=self.horizon)

    def forecast(self, k: int) -> np.ndarray:
        return np.asarray(self.demand_gj[k : k + self.horizon], dtype=float)

    def solve(self, k: int, rnd: int, coupling=None, fixed=None, want_problem=False) -> m.Plan:
        d = self.forecast(k)
        res = solve_plan(self.ctrl, self.q_s_gj, d, coupling=coupling, fixed_modes=fixed, label=self.agent_id)
        problem = self.ctrl.local_problem() if want_problem else None
        env = dict(sender=self.agent_id, run_id="test", period=k, sim_time_h=k * 168.0)
        self.plan = plan_message(res, env, self.agent_id, rnd, d, self.params.loss_a, problem=problem)
        return self.plan

    def answer(self, k: int, req: RoundRequest, rnd: int) -> m.Plan:
        coupling = None
        if self.agent_id in req.targets_gj:
            coupling = CouplingTerms(
                np.asarray(req.targets_gj[self.agent_id]),
                np.asarray(req.duals_gj.get(self.agent_id, [0.0] * self.horizon)),
                req.rho,
            )
        fixed = None
        if req.fix_binaries and self.plan is not None:
            fixed = (np.asarray(self.plan.s_h, dtype=float), np.asarray(self.plan.s_n, dtype=float))
        return self.solve(k, rnd, coupling=coupling, fixed=fixed, want_problem=req.want_problem)

    def apply(self, k: int, u: float) -> float:
        out = apply_flow(self.params, self.q_s_gj, u, float(self.demand_gj[k]))
        self.stage_costs.append(stage_cost(self.ctrl.weights, self.params, out.backup_gj, self.q_s_gj, u, out.s_h))
        self.q_s_gj = out.q_next_gj
        self.applied.append(out.energy_in_gj)
        return out.energy_in_gj


def interaction_of(agents: list[str], g_pairs: dict[tuple[str, str], float]) -> Interaction:
    """Two wells per agent; ``g_pairs[(target_well, source_well)] = |G|`` (signs set by the source kind)."""
    ids = [f"{a}-{k}" for a in agents for k in ("warm", "cold")]
    g = np.zeros((len(ids), len(ids)))
    for (tj, si), val in g_pairs.items():
        j, i = ids.index(tj), ids.index(si)
        g[j, i] = val if si.endswith("warm") else -val
    return Interaction(tuple(ids), tuple(a for a in agents for _ in range(2)), ("warm", "cold") * len(agents), g)


def context(
    k: int, agents: list[LocalAgent], limits: CouplingLimits, interaction: Interaction | None, max_rounds: int = 10
) -> PeriodContext:
    ids = tuple(a.agent_id for a in agents)
    return PeriodContext(
        period=k,
        sim_time_h=k * 168.0,
        period_h=168.0,
        horizon=agents[0].horizon,
        agents=ids,
        max_rounds=max_rounds,
        limits=limits,
        interaction=interaction,
        cumulative_net_energy_gj=float(sum(sum(a.applied) for a in agents)),
        applied_energy_gj={a.agent_id: list(a.applied) for a in agents},
    )


def run_period(
    algorithm,
    k: int,
    agents: list[LocalAgent],
    limits: CouplingLimits,
    interaction: Interaction | None,
    max_rounds: int = 10,
    apply: bool = True,
) -> tuple[DecisionDraft, int, dict[str, m.Plan]]:
    """One period of the cycle; returns (decision draft, rounds used, plans of the last round)."""
    ctx = context(k, agents, limits, interaction, max_rounds)
    algorithm.start_period(ctx)
    want0 = bool(getattr(algorithm, "wants_problems_at_clock", False))
    requests: dict[int, RoundRequest] = {}

    def collect(r: int) -> tuple[dict[str, m.Plan], frozenset[str]]:
        if r == 0:
            return {a.agent_id: a.solve(k, 0, want_problem=want0) for a in agents}, frozenset()
        return {a.agent_id: a.answer(k, requests[r], r) for a in agents}, frozenset()

    decided = decide(algorithm, ctx, collect, lambda r, req: requests.__setitem__(r, req))
    if apply:
        for a in agents:
            a.apply(k, decided.draft.accepted_u_m3_per_h[a.agent_id])
    return decided.draft, decided.rounds_used, decided.plans


__all__ = ["LocalAgent", "interaction_of", "context", "run_period"]
