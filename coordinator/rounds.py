"""The coordinator's transition at the end of a round: another round, or the period decided.

The driver collects round r's plans (through :func:`coordinator.inbox.receive`) until
every expected agent that is still alive answered or the round deadline passed, then
calls :func:`close_round` with a :class:`RoundClosed`: when the round went out and
when it closed, on the driver's clock, and whether the run is being stopped.

:func:`close_round` makes the round's figures, replaces every missing answer by the
agent's latest plan of this period, else a :func:`substitute`, and hands the plans to
the algorithm (:func:`coordinator.period.round_step`). Another round: the ``Round``
messages (with per-building keys, each building its own part first, then the full
round for the observers). Decided: nothing is sent yet; ``state.period.decided`` is
set and :func:`coordinator.decision.decide_period` sends the ``Decision``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

from coordinator.algorithm import RoundRequest
from coordinator.period import Decided, round_step
from coordinator.state import CoordinatorState, RoundFigures, envelope
from grid.protocol import messages as m
from grid.protocol import privacy
from grid.protocol.outbox import Outgoing, Step

T = TypeVar("T")

__all__ = ["RoundClosed", "close_round", "round_figures", "round_plans", "substitute", "round_messages"]


@dataclass(frozen=True)
class RoundClosed:
    """The driver's observation that the current round is over (times on its clock [s])."""

    #: when the round's clock or ``Round`` went out
    started_s: float
    #: when every expected agent had answered or the deadline passed
    closed_s: float
    #: the run is being stopped: decide now
    stopped: bool = False


def close_round(state: CoordinatorState, closed: RoundClosed) -> Step[CoordinatorState]:
    """The current round is over (module doc)."""
    p = state.period
    assert p is not None and p.ctx is not None
    k, r = p.period, p.round
    fig = round_figures(state, closed)
    p.rounds.append(fig)
    plans = round_plans(state, k, r, p.agents)
    missing = frozenset(fig.missing)
    p.missing_all |= missing
    out = round_step(state.algorithm, p.ctx, r, plans, missing, stopped=lambda: closed.stopped)
    if isinstance(out, RoundRequest):
        p.round = r + 1
        return Step(state, round_messages(state, k, r + 1, out))
    p.decided = Decided(out, r, plans, frozenset(p.missing_all))
    return Step(state)


def round_figures(state: CoordinatorState, closed: RoundClosed) -> RoundFigures:
    """Who answered the current round, and how long it took (up to the last answer when complete)."""
    p = state.period
    assert p is not None
    got = state.inbox.plans.get((p.period, p.round), {})
    answered = [a for a in p.agents if a in got]
    missing = [a for a in p.agents if a not in got]
    last_t = max((got[a][1] for a in answered), default=closed.closed_s)
    wall_ms = ((last_t if not missing else closed.closed_s) - closed.started_s) * 1000.0
    max_solve = max((got[a][0].solve_ms for a in answered), default=0.0)
    return RoundFigures(p.round, wall_ms, max_solve, answered, missing)


def round_plans(state: CoordinatorState, k: int, r: int, agents: list[str]) -> dict[str, m.Plan]:
    """Every agent's plan of round r: its answer, else its latest plan of this period, else a
    :func:`substitute`."""
    box = state.inbox.plans
    plans: dict[str, m.Plan] = {}
    for a in agents:
        got = box.get((k, r), {}).get(a)
        if got is not None:
            plans[a] = got[0]
        else:
            earlier = [box[(k, rr)][a][0] for rr in range(r - 1, -1, -1) if a in box.get((k, rr), {})]
            plans[a] = earlier[0] if earlier else substitute(state, a, k)
    return plans


def substitute(state: CoordinatorState, agent: str, k: int) -> m.Plan:
    """The agent's last valid plan shifted to period k, or a zero-flow plan."""
    n = state.scenario.horizon
    last = state.inbox.last_plan.get(agent)
    env = envelope(state, k)
    if last is not None and last.period < k:
        s = k - last.period

        q = list(last.q_s_gj[s:]) + [last.q_s_gj[-1]] * n
        return m.Plan(
            **env,
            agent_id=agent,
            round=0,
            u_m3_per_h=_shifted(last.u_m3_per_h, s, n, 0.0),
            energy_in_gj=_shifted(last.energy_in_gj, s, n, 0.0),
            q_s_gj=q[: len(last.q_s_gj)],
            demand_gj=_shifted(last.demand_gj, s, n, 0.0),
            s_h=_shifted(last.s_h, s, n, 0),
            s_n=_shifted(last.s_n, s, n, 0),
            cost=0.0,
            status="substitute-shifted",
            solve_ms=0.0,
            loss_a=last.loss_a,  # the coupling's storage model needs it (None stopped ADMM)
        )
    if last is not None and last.period == k:
        return last
    return m.Plan(
        **env,
        agent_id=agent,
        round=0,
        u_m3_per_h=[0.0] * n,
        energy_in_gj=[0.0] * n,
        q_s_gj=[0.0] * (n + 1),
        demand_gj=[0.0] * n,
        s_h=[0] * n,
        s_n=[0] * n,
        cost=0.0,
        status="substitute-zero",
        solve_ms=0.0,
        # zero flow from zero storage stays zero whatever the loss factor: any A in [0, 1) is exact
        loss_a=last.loss_a if last is not None else 0.0,
    )


def _shifted(xs: Sequence[T], s: int, n: int, fill: T) -> list[T]:
    """``xs`` shifted ``s`` steps earlier, the end filled with ``fill`` (the same length)."""
    return (list(xs[s:]) + [fill] * n)[: len(xs)]


def round_messages(state: CoordinatorState, k: int, r: int, req: RoundRequest) -> tuple[Outgoing, ...]:
    """Round r of period k: each building its part (per-building keys), then the full round."""
    assert state.period is not None
    rnd = m.Round(
        **envelope(state, k),
        round=r,
        rho=req.rho,
        targets_gj=req.targets_gj,
        duals_gj=req.duals_gj,
        fix_binaries=req.fix_binaries,
        primal_residual=req.primal_residual,
        dual_residual=req.dual_residual,
        deadline_ms=state.scenario.coordination.round_deadline_ms,
        want_problem=req.want_problem,
    )
    out: list[Outgoing] = []
    if state.per_building_keys:  # each building its own target and dual (grid.protocol.privacy)
        out += [Outgoing(state.keys.round_of(a), privacy.round_for(rnd, a)) for a in state.period.agents]
    # the full round: every building's targets, for the observers (and the buildings of a broadcast grid)
    out.append(Outgoing(state.keys.round, rnd))
    return tuple(out)
