"""The coordinator's transition once a period is decided: the ``Decision`` and what it measured.

:func:`decide_period` takes the decided plans (``state.period.decided``, set by
:func:`coordinator.rounds.close_round`), measures the accepted energies against both
coupling constraints whatever the algorithm enforces (:func:`coupling_figures`), and
sends, in order: a ``Notice`` when no plans keep every well within the limit (the least
violating ones were applied), then with per-building keys each building's own move and
the public summary, then the full ``Decision``.
"""

from __future__ import annotations

import dataclasses
import logging

from coordinator.algorithm import PeriodContext
from coordinator.constraints import CouplingReport
from coordinator.coupling import interaction_residual_k, planned_disturbance_k
from coordinator.forecast import planned_flows
from coordinator.period import Decided, accepted_moves
from coordinator.state import CoordinatorState, CouplingFigures, envelope, notice
from grid.errors import GridError
from grid.protocol import messages as m
from grid.protocol import privacy
from grid.protocol.outbox import Outgoing, Step

log = logging.getLogger("coordinator.decision")

__all__ = ["decide_period", "coupling_figures", "decision_messages"]


def decide_period(state: CoordinatorState) -> Step[CoordinatorState]:
    """The decided period's ``Decision`` (module doc)."""
    p = state.period
    assert p is not None and p.ctx is not None and p.decided is not None
    ctx, decided = p.ctx, p.decided
    c = state.scenario.coordination
    k, agents, out, plans = ctx.period, list(ctx.agents), decided.draft, decided.plans
    accepted, accepted_energy = accepted_moves(decided, agents)
    planned_net = state.ledger.cumulative_net_energy_gj + sum(accepted_energy[a][0] for a in agents)
    fig, report = coupling_figures(state, ctx, decided, accepted_energy)
    cm = state.coupling
    predicted: dict[str, list[float]] = {}
    if report is not None and cm.interaction is not None and cm.interaction.g_steps_k_per_gj is not None:
        steps = int(cm.interaction.g_steps_k_per_gj.shape[0])
        for j, wid in enumerate(report.well_ids):
            predicted[wid] = [round(max(0.0, float(v)), 6) for v in report.disturbance_k[j, :steps]]
    decision = m.Decision(
        **envelope(state, k),
        rounds_used=decided.rounds_used,
        accepted_u_m3_per_h=accepted,
        accepted_energy_gj=accepted_energy,
        missing_agents=sorted(decided.missing),
        primal_residual=out.primal_residual,
        dual_residual=out.dual_residual,
        coupling_feasible=fig.feasible,
        fallback=bool(decided.missing) or out.fallback,
        note=out.note[:512],
        max_planned_disturbance_k=fig.disturbance_k,
        cumulative_net_energy_gj=planned_net,
        binding=fig.binding,
        algorithm=state.algorithm.name[:32],
        interaction_violation_k=fig.violation_k,
        balance_violation_gj=fig.violation_gj,
        planned_window_net_gj=fig.windows_gj,
        least_violating=out.least_violating,
        planned_cost=out.planned_cost,
        reference_cost=out.reference_cost,
        predicted_disturbance_k=predicted,
        planned_flow_m3_per_h=planned_flows(plans, accepted_energy),
    )
    cm.last_accepted_gj = accepted_energy
    cm.decided_plans = dict(plans)
    cm.predictions[k] = predicted
    p.decision, p.coupling = decision, fig
    send: list[Outgoing] = []
    if out.least_violating and fig.violation_k > 0:
        # heat already in the ground (or the balance's history) leaves no plan within the limit:
        # say so, with the least harm that was planned instead
        text = (
            f"period {k}: no plans keep every well within {c.interaction_limit_k:g} K "
            f"(the least violating plans reach {fig.disturbance_k:.3f} K"
            + (f" at {fig.binding[0].name.removeprefix('interaction at ')}" if fig.binding else "")
            + "); applied the least violating plans"
        )
        send.append(notice(state, k, text))
    return Step(state, tuple(send) + decision_messages(state, decision))


def coupling_figures(
    state: CoordinatorState, ctx: PeriodContext, decided: Decided, energy: dict[str, list[float]]
) -> tuple[CouplingFigures, CouplingReport | None]:
    """The accepted energies against the coupling constraints, and the report they came from
    (None without a storage model from every agent: then the plans' peak stored energies)."""
    c = state.scenario.coordination
    out, plans = decided.draft, decided.plans
    report = _evaluate(state, ctx, plans, energy)
    if report is not None:
        fig = CouplingFigures(
            report.max_disturbance_k,
            report.interaction_violation_k,
            report.balance_violation_gj,
            [v for _, v in report.balance_values_gj],
            _binding(report),
        )
    else:  # no storage model from the agents: the plans' peak stored energies (coordinator.coupling)
        disturbance_k, at_well = planned_disturbance_k(state.coupling.interaction, plans)
        binding = (
            [
                m.ConstraintReport(
                    name=f"interaction at {at_well}", value=disturbance_k, limit=c.interaction_limit_k, unit="K"
                )
            ]
            if at_well
            else []
        )
        fig = CouplingFigures(
            disturbance_k, interaction_residual_k(disturbance_k, c.interaction_limit_k), 0.0, [], binding
        )
    fig.feasible = out.coupling_feasible and fig.violation_k <= 1e-6 and fig.violation_gj <= 1e-6
    return fig, report


def _evaluate(
    state: CoordinatorState, ctx: PeriodContext, plans: dict[str, m.Plan], energy: dict[str, list[float]]
) -> CouplingReport | None:
    """The accepted plans against both coupling constraints (whatever the algorithm enforces)."""
    loss = state.coupling.loss_a
    for a in ctx.agents:
        loss_a = plans[a].loss_a
        if loss_a is not None:
            loss[a] = loss_a
    if any(a not in loss for a in ctx.agents):
        return None  # plans without a storage model (none seen yet for some agent)
    lim = dataclasses.replace(ctx.limits, interaction=True, balance=True)
    try:
        cs = state.coupling.report_cache.for_period(dataclasses.replace(ctx, limits=lim))
        cs.set_period(ctx.period, loss, ctx.applied_energy_gj, ctx.held)
        return cs.evaluate(energy)
    except GridError as exc:
        log.warning("period %d: coupling figures not available: %s", ctx.period, exc)
        return None


def decision_messages(state: CoordinatorState, decision: m.Decision) -> tuple[Outgoing, ...]:
    """With per-building keys each building's own move and the public summary; then the full
    decision (the aquifer and the observers; every building of a broadcast grid)."""
    keys = state.keys
    out: list[Outgoing] = []
    if state.per_building_keys:
        owner = {w.well_id: w.building_id for w in state.permits.wells}
        for a in sorted(decision.accepted_u_m3_per_h):
            part = privacy.decision_for(decision, a, owner)
            if part is not None:
                out.append(Outgoing(keys.decision_of(a), part))
        out.append(Outgoing(keys.decision_summary, privacy.decision_summary(decision)))
    out.append(Outgoing(keys.decision, decision))
    return tuple(out)


def _binding(report: CouplingReport) -> list[m.ConstraintReport]:
    """The tight constraints, plus the tightest interaction well and every balance row."""
    out = [m.ConstraintReport(name=b.name[:128], value=b.value, limit=b.limit, unit=b.unit) for b in report.binding]
    names = {b.name for b in out}
    if report.max_disturbance_well and f"interaction at {report.max_disturbance_well}" not in names:
        out.append(
            m.ConstraintReport(
                name=f"interaction at {report.max_disturbance_well}",
                value=report.max_disturbance_k,
                limit=report.interaction_limit_k,
                unit="K",
            )
        )
    for label, value in report.balance_values_gj:
        if label[:128] not in names:
            out.append(m.ConstraintReport(name=label[:128], value=value, limit=report.balance_tolerance_gj, unit="GJ"))
    return out
