"""Array-facing helpers: the coordination algorithms without the runtime.

The algorithms (:class:`coordinator.admm.AdmmCoordination`,
:class:`coordinator.centralized.CentralizedCoordination`,
:class:`coordinator.algorithm.AcceptPlans`) read wire messages
(:class:`grid.protocol.messages.Plan`) and a :class:`PeriodContext`. These
helpers build both from numpy arrays and play one period of the cycle in
process:

* :func:`plan_from_arrays` — a plan from flows and energies per horizon step;
* :func:`plan_from_solution` — a plan from any object with the arrays of an
  MPC answer (``agents.mpc.MpcPlan``: ``u_m3_per_h``, ``energy_in_gj``,
  ``q_s_gj``, ``s_h``, ``s_n``, ``cost``, ...), read by attribute, so this
  package still does not import ``agents``;
* :func:`interaction_from_pairs` — interaction coefficients for two wells per
  building (``<building>-warm``, ``<building>-cold``) from a few pairs;
* :func:`period_context` — the context of one period;
* :func:`run_period` — one period: round 0, then as many rounds as the
  algorithm asks for, each answered by a callback (the buildings' re-solve),
  until the algorithm decides (the round loop is :func:`coordinator.period.decide`,
  the coordinator process's own).

Units as everywhere: energies in GJ per period, flows in m3/h, G in K per GJ.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from coordinator.algorithm import CouplingLimits, DecisionDraft, Interaction, PeriodContext, RoundRequest
from coordinator.period import decide
from grid.errors import ConfigError, require_finite_array
from grid.physics import PERIOD_H
from grid.protocol.messages import Plan

log = logging.getLogger(__name__)

#: run id of the plans built here (any valid id; the algorithms do not read it)
RUN_ID = "local"

#: answers one round: ``respond(request, round_no) -> {agent id: plan}``
Responder = Callable[[RoundRequest, int], Mapping[str, Plan]]


def plan_from_arrays(
    agent_id: str,
    u_m3_per_h: Sequence[float],
    energy_in_gj: Sequence[float],
    *,
    q_s_gj: Sequence[float] | None = None,
    demand_gj: Sequence[float] | None = None,
    s_h: Sequence[float] | None = None,
    s_n: Sequence[float] | None = None,
    cost: float = 0.0,
    local_cost: float | None = None,
    loss_a: float | None = None,
    problem: Any = None,
    period: int = 0,
    round_no: int = 0,
    period_h: float = PERIOD_H,
    status: str = "optimal",
) -> Plan:
    """A :class:`Plan` over the horizon ``len(u_m3_per_h)``.

    Defaults: ``q_s_gj`` from 0 with ``Q' = A Q + B u`` (A = ``loss_a``, 1
    when None), demand zero, modes from the flow's sign (``s_h`` where
    ``u < 0``, ``s_n`` where ``u > 0``). Raises :class:`ConfigError` on
    NaN/inf or arrays of the wrong length.
    """
    u = require_finite_array("u_m3_per_h", u_m3_per_h)
    n = u.size
    if n < 1:
        raise ConfigError("len(u_m3_per_h)", n, ">= 1")
    e = require_finite_array("energy_in_gj", energy_in_gj, n)
    if q_s_gj is None:
        a = 1.0 if loss_a is None else float(loss_a)
        q = np.zeros(n + 1)
        for k in range(n):
            q[k + 1] = a * q[k] + e[k]
    else:
        q = require_finite_array("q_s_gj", q_s_gj, n + 1)
    d = np.zeros(n) if demand_gj is None else require_finite_array("demand_gj", demand_gj, n)
    h = (u < 0) if s_h is None else require_finite_array("s_h", s_h, n) >= 0.5
    c = (u > 0) if s_n is None else require_finite_array("s_n", s_n, n) >= 0.5
    return Plan(
        sender=agent_id,
        run_id=RUN_ID,
        period=period,
        sim_time_h=period * period_h,
        agent_id=agent_id,
        round=round_no,
        u_m3_per_h=u.tolist(),
        energy_in_gj=e.tolist(),
        q_s_gj=q.tolist(),
        demand_gj=d.tolist(),
        s_h=[int(x) for x in h],
        s_n=[int(x) for x in c],
        cost=float(cost),
        status=status[:64],
        solve_ms=0.0,
        loss_a=loss_a,
        local_cost=local_cost,
        problem=problem,
    )


def plan_from_solution(
    agent_id: str,
    solution: Any,
    *,
    loss_a: float | None = None,
    problem: Any = None,
    period: int = 0,
    round_no: int = 0,
    period_h: float = PERIOD_H,
) -> Plan:
    """A :class:`Plan` from an MPC answer (``agents.mpc.MpcPlan`` or anything with its arrays).

    ``local_cost`` is the answer's cost without the coordination term when it
    has a finite one, else its ``cost``. ``problem``: the building's local
    problem (``MpcController.local_problem()``) when the round asks for it.
    """
    local = float(getattr(solution, "local_cost", math.nan))
    cost = float(solution.cost)
    demand = getattr(solution, "demand_gj", None)
    return plan_from_arrays(
        agent_id,
        solution.u_m3_per_h,
        solution.energy_in_gj,
        q_s_gj=solution.q_s_gj,
        demand_gj=demand if demand is not None and len(demand) else None,
        s_h=solution.s_h,
        s_n=solution.s_n,
        cost=cost,
        local_cost=local if math.isfinite(local) else cost,
        loss_a=loss_a,
        problem=problem,
        period=period,
        round_no=round_no,
        period_h=period_h,
        status=str(getattr(solution, "status", "optimal")),
    )


def interaction_from_pairs(
    building_ids: Sequence[str], g_pairs_k_per_gj: Mapping[tuple[str, str], float]
) -> Interaction:
    """Two wells per building; ``g_pairs_k_per_gj[(target_well, source_well)] = |G|`` [K per GJ].

    Well ids are ``<building>-warm`` and ``<building>-cold``; the sign of each
    coefficient is the source's (a warm well heats its neighbours, a cold
    one cools them), every other pair is zero.
    """
    ids = [f"{b}-{kind}" for b in building_ids for kind in ("warm", "cold")]
    g = np.zeros((len(ids), len(ids)))
    for (target, source), value in g_pairs_k_per_gj.items():
        for name, well in (("target", target), ("source", source)):
            if well not in ids:
                raise ConfigError(f"g_pairs_k_per_gj[{target!r}, {source!r}].{name}", well, "one of " + ", ".join(ids))
        if not math.isfinite(value) or value < 0:
            raise ConfigError(f"g_pairs_k_per_gj[{target!r}, {source!r}]", value, "a finite number >= 0")
        g[ids.index(target), ids.index(source)] = value if source.endswith("-warm") else -value
    kinds = ("warm", "cold") * len(building_ids)
    return Interaction(tuple(ids), tuple(b for b in building_ids for _ in range(2)), kinds, g)


def period_context(
    agents: Sequence[str],
    horizon: int,
    limits: CouplingLimits,
    *,
    interaction: Interaction | None = None,
    period: int = 0,
    period_h: float = PERIOD_H,
    max_rounds: int = 10,
    applied_energy_gj: Mapping[str, Sequence[float]] | None = None,
) -> PeriodContext:
    """The :class:`PeriodContext` of one period; ``applied_energy_gj`` per agent, oldest period first."""
    applied = {a: [float(x) for x in (applied_energy_gj or {}).get(a, [])] for a in agents}
    return PeriodContext(
        period=period,
        sim_time_h=period * period_h,
        period_h=period_h,
        horizon=horizon,
        agents=tuple(agents),
        max_rounds=max_rounds,
        limits=limits,
        interaction=interaction,
        cumulative_net_energy_gj=float(sum(sum(v) for v in applied.values())),
        applied_energy_gj=applied,
    )


@dataclass(frozen=True)
class PeriodRun:
    """What :func:`run_period` saw: the decision and every round's plans (round 0 first)."""

    decision: DecisionDraft
    plans: tuple[dict[str, Plan], ...]
    requests: tuple[RoundRequest, ...]

    @property
    def rounds(self) -> int:
        """Coordination rounds after round 0."""
        return len(self.plans) - 1

    @property
    def first_plans(self) -> dict[str, Plan]:
        return self.plans[0]

    @property
    def last_plans(self) -> dict[str, Plan]:
        return self.plans[-1]


def run_period(algorithm: Any, ctx: PeriodContext, respond: Responder) -> PeriodRun:
    """One period of the cycle in process, as :mod:`coordinator.cycle` plays it over the bus.

    ``respond(request, round_no)`` returns the agents' plans for a round.
    Round 0 gets a request without targets (the agents' own plans; with
    ``want_problem`` when the algorithm wants the local problems at the
    clock). An agent missing from an answer keeps its last plan and is listed
    as missing to the algorithm; every agent must answer round 0. At the round
    limit (``ctx.max_rounds``) a request is overridden by accepting the plans
    as they are, as the cycle does.
    """
    algorithm.start_period(ctx)
    requests: list[RoundRequest] = [
        RoundRequest(rho=0.0, want_problem=bool(getattr(algorithm, "wants_problems_at_clock", False)))
    ]
    history: list[dict[str, Plan]] = []

    def collect(round_no: int) -> tuple[dict[str, Plan], frozenset[str]]:
        answer = dict(respond(requests[round_no], round_no))
        missing = frozenset(a for a in ctx.agents if a not in answer)
        if round_no == 0 and missing:
            raise ConfigError("round 0 plans", sorted(missing), "a plan from every agent of the period")
        before = history[-1] if history else {}
        plans = {a: answer[a] if a in answer else before[a] for a in ctx.agents}
        history.append(plans)
        return plans, missing

    decided = decide(algorithm, ctx, collect, lambda round_no, request: requests.append(request))
    log.debug("period %d decided after %d rounds", ctx.period, decided.rounds_used)
    return PeriodRun(decided.draft, tuple(history), tuple(requests))


__all__ = [
    "plan_from_arrays",
    "plan_from_solution",
    "interaction_from_pairs",
    "period_context",
    "run_period",
    "PeriodRun",
    "Responder",
    "RUN_ID",
]
