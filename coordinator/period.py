"""The period cycle without transport: collect -> decide -> apply, as functions over plans.

The coordinator process (:mod:`coordinator.cycle`) and the in-process tests
run the same code:

* :func:`decide` is the round loop: hand each round's plans to the
  coordination algorithm; while it asks for another round (and the round
  limit allows) send that request and collect the next round; at the round
  limit a request is overridden by accepting the plans as they are;
* :func:`round_step` is one turn of it (the coordinator's transition
  :func:`coordinator.rounds.close_round` calls it once per round);
* :func:`accepted_moves` reads the accepted first moves and horizons of
  every agent from the algorithm's draft (a plan's own horizon where the
  draft has none);
* :class:`PeriodRecord` is the typed per-period record the coordinator
  keeps (``summary.json`` ``coordination`` rows are its :meth:`~PeriodRecord.as_dict`).

How plans are collected and requests sent is the caller's business: over
Zenoh with deadlines in the coordinator, by calling the agents' step
functions directly in tests.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from coordinator.algorithm import (
    CoordinationAlgorithm,
    DecisionDraft,
    PeriodContext,
    RoundInput,
    RoundRequest,
    accept_as_is,
)
from grid.protocol import messages as m

__all__ = ["Decided", "decide", "round_step", "accepted_moves", "PeriodRecord", "ROUND_LIMIT_NOTE"]

ROUND_LIMIT_NOTE = "round limit reached; plans accepted as they are"

#: collect(round) -> (every agent's plan of that round, the agents whose plan is a substitute)
Collect = Callable[[int], tuple[dict[str, m.Plan], frozenset[str]]]
#: send(round, request): ask the agents to re-solve for that round
SendRound = Callable[[int, RoundRequest], None]


@dataclass(frozen=True)
class Decided:
    """What the round loop ends with."""

    draft: DecisionDraft
    #: rounds after round 0
    rounds_used: int
    #: the last round's plans (substitutes included)
    plans: dict[str, m.Plan]
    #: agents without a plan of their own in any round
    missing: frozenset[str]


def decide(
    algorithm: CoordinationAlgorithm,
    ctx: PeriodContext,
    collect: Collect,
    send_round: SendRound,
    *,
    stopped: Callable[[], bool] = lambda: False,
) -> Decided:
    """The round loop of one period (see the module doc); ``start_period`` must have been called."""
    r = 0
    missing_all: set[str] = set()
    while True:
        plans, missing = collect(r)
        missing_all |= missing
        out = round_step(algorithm, ctx, r, plans, missing, stopped=stopped)
        if isinstance(out, RoundRequest):
            r += 1
            send_round(r, out)
            continue
        return Decided(out, r, plans, frozenset(missing_all))


def round_step(
    algorithm: CoordinationAlgorithm,
    ctx: PeriodContext,
    r: int,
    plans: dict[str, m.Plan],
    missing: frozenset[str],
    *,
    stopped: Callable[[], bool] = lambda: False,
) -> RoundRequest | DecisionDraft:
    """One turn of the round loop: the algorithm's answer to round r's plans, another round or
    the draft; at the round limit (or once ``stopped``) a request is overridden by accepting the
    plans as they are."""
    final = r >= ctx.max_rounds or stopped()
    out = algorithm.on_plans(RoundInput(r, plans, frozenset(missing), final))
    if isinstance(out, RoundRequest) and not final:
        return out
    if not isinstance(out, DecisionDraft):
        out = accept_as_is(plans, note=ROUND_LIMIT_NOTE)
    return out


def accepted_moves(decided: Decided, agents: list[str]) -> tuple[dict[str, float], dict[str, list[float]]]:
    """(first move u [m³/h], accepted B*u over the horizon [GJ]) per agent; an agent the draft
    leaves out gets u = 0 and its own plan's horizon."""
    out = decided.draft
    u = {a: out.accepted_u_m3_per_h.get(a, 0.0) for a in agents}
    energy = {a: list(out.accepted_energy_gj.get(a) or decided.plans[a].energy_in_gj) for a in agents}
    return u, energy


@dataclass
class PeriodRecord:
    """One coordinated period as the coordinator saw it (times in ms, energies in GJ)."""

    period: int
    agents: list[str]
    rounds: int
    round_figures: list[dict[str, Any]]
    missing: list[str]
    lost: list[str]
    applied: list[str]
    wall_ms: float
    decision_ms: float
    applied_wait_ms: float
    aquifer_wait_ms: float
    aquifer_state: bool
    max_planned_disturbance_k: float
    coupling_residual_k: float
    cumulative_net_energy_gj: float
    balance_residual_gj: float
    primal_residual_gj: float
    interaction_violation_k: float
    balance_violation_gj: float
    planned_window_net_gj: list[float]
    coupling_feasible: bool
    fallback: bool
    least_violating: bool
    planned_cost: float | None
    reference_cost: float | None
    reference_ms: float
    stage_cost: float
    note: str
    simulated_disturbance_k: float | None
    active_wells: int
    model_correction_max: float
    model_offset_max_k: float
    permits: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
