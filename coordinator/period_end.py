"""The coordinator's transitions after the ``Decision``: the applied moves, the record, the run's end.

* :func:`close_applied` — the driver waited (applied deadline) for the agents' ``Applied``:
  the balance, the held energies and the stage cost move on;
* :func:`end_period` — the driver waited (aquifer deadline) for the aquifer's state of the
  period: the period's :class:`~coordinator.period.PeriodRecord` is kept, with the
  driver's :class:`PeriodTimes`; plans of earlier periods are forgotten;
* :func:`period_lost` — the router link went away before the decision and agents went
  missing: nobody applied the period, so it starts again (a ``Notice``); once the driver
  waited for the link, :func:`restart_period` drops the period's plans before its clock;
* :func:`end_run` — the ``RunEnd``.
"""

from __future__ import annotations

from dataclasses import dataclass

from coordinator.coupling import balance_residual_gj, interaction_residual_k
from coordinator.held import update_held
from coordinator.period import PeriodRecord
from coordinator.state import CoordinatorState, envelope, notice
from grid.protocol import messages as m
from grid.protocol.outbox import Outgoing, Step

__all__ = ["PeriodTimes", "close_applied", "end_period", "period_lost", "restart_period", "end_run"]


@dataclass(frozen=True)
class PeriodTimes:
    """How long the phases of a period took on the driver's clock [ms]."""

    wall_ms: float
    decision_ms: float
    applied_wait_ms: float
    aquifer_wait_ms: float

    @classmethod
    def between(cls, start_s: float, decision_s: float, applied_s: float, end_s: float) -> PeriodTimes:
        """The phases from the driver's clock readings [s]: the period's start, its decision sent,
        the applied moves booked, the aquifer's state in."""
        return cls(
            wall_ms=round((end_s - start_s) * 1000.0, 3),
            decision_ms=round((decision_s - start_s) * 1000.0, 3),
            applied_wait_ms=round((applied_s - decision_s) * 1000.0, 3),
            aquifer_wait_ms=round((end_s - applied_s) * 1000.0, 3),
        )


def close_applied(state: CoordinatorState) -> Step[CoordinatorState]:
    """The applied deadline passed (or every expected agent applied): book what came."""
    p = state.period
    assert p is not None
    sc, led, cm = state.scenario, state.ledger, state.coupling
    got = state.inbox.applied.get(p.period, {})
    for a, hist in led.applied_energy.items():
        hist.append(got[a].energy_in_gj if a in got else 0.0)
    amb = sc.aquifer.ambient_temp_c
    for a in set(cm.held_now) | set(got):
        loss = cm.loss_a.get(a, 0.99)
        if a in got:
            cm.held_now[a] = update_held(cm.held_now.get(a, (0.0, 0.0)), got[a], loss, amb, sc.period_h)
        else:  # nothing pumped: what the wells hold only decays
            w, c = cm.held_now[a]
            cm.held_now[a] = (loss * w, loss * c)
    stage_cost = 0.0
    got = {a: got[a] for a in sorted(got)}  # in building order: float sums in arrival order vary
    for ap in got.values():
        led.cumulative_net_energy_gj += ap.energy_in_gj
        stage_cost += ap.stage_cost or 0.0
    led.total_stage_cost += stage_cost
    p.applied, p.stage_cost = got, stage_cost
    return Step(state)


def end_period(
    state: CoordinatorState, times: PeriodTimes, aquifer_ok: bool, stopped: bool = False
) -> Step[CoordinatorState]:
    """The period is over (``aquifer_ok``: its aquifer state came): its record; it counts as
    completed unless the run is being stopped."""
    p = state.period
    assert p is not None and p.decided is not None and p.decision is not None and p.coupling is not None
    k, c, led = p.period, state.scenario.coordination, state.ledger
    out, coupling, cm = p.decided.draft, p.coupling, state.coupling
    led.period_records.append(
        PeriodRecord(
            period=k,
            agents=p.agents,
            rounds=p.decided.rounds_used,
            round_figures=[f.as_dict() for f in p.rounds],
            missing=sorted(p.decided.missing),
            lost=[x["agent"] for x in state.members.lost if x["period"] == k],
            applied=sorted(a for a, ap in p.applied.items() if not ap.local_only),
            wall_ms=times.wall_ms,
            decision_ms=times.decision_ms,
            applied_wait_ms=times.applied_wait_ms,
            aquifer_wait_ms=times.aquifer_wait_ms,
            aquifer_state=aquifer_ok,
            max_planned_disturbance_k=round(coupling.disturbance_k, 6),
            coupling_residual_k=round(interaction_residual_k(coupling.disturbance_k, c.interaction_limit_k), 6),
            cumulative_net_energy_gj=round(led.cumulative_net_energy_gj, 6),
            balance_residual_gj=round(balance_residual_gj(led.cumulative_net_energy_gj, c.balance_tolerance_gj), 6),
            primal_residual_gj=round(out.primal_residual, 6),
            interaction_violation_k=coupling.violation_k,
            balance_violation_gj=coupling.violation_gj,
            planned_window_net_gj=[round(v, 6) for v in coupling.windows_gj],
            coupling_feasible=coupling.feasible,
            fallback=p.decision.fallback,
            least_violating=out.least_violating,
            planned_cost=out.planned_cost,
            reference_cost=out.reference_cost,
            reference_ms=round(out.reference_ms, 3),
            stage_cost=round(p.stage_cost, 6),
            note=out.note[:512],
            simulated_disturbance_k=(state.inbox.aquifer[k].max_interaction_disturbance_k if aquifer_ok else None),
            active_wells=len(cm.active_well_ids),
            model_correction_max=round(cm.correction.max_factor_seen, 4),
            model_offset_max_k=round(cm.correction.max_offset_k, 4),
            permits=state.permits.counts(),
        )
    )
    if not stopped:
        led.periods_completed = k + 1
    for key in [x for x in state.inbox.plans if x[0] < k]:  # forget old plans
        del state.inbox.plans[key]
    return Step(state)


def period_lost(state: CoordinatorState, k: int) -> Step[CoordinatorState]:
    """The router link went away before period k's decision and agents went missing (module doc)."""
    text = f"router link lost in period {k} before the decision; the period starts again"
    return Step(state, (notice(state, k, text),))


def restart_period(state: CoordinatorState, k: int) -> Step[CoordinatorState]:
    """Period k starts again from its clock (after the driver waited for the link): its plans so
    far are dropped."""
    for key in [x for x in state.inbox.plans if x[0] == k]:
        del state.inbox.plans[key]
    return Step(state)


def end_run(state: CoordinatorState, reason: str) -> Step[CoordinatorState]:
    """The ``RunEnd`` after the completed periods (``reason``: "done", "stopped", ...)."""
    led = state.ledger
    end = m.RunEnd(
        **envelope(state, led.periods_completed), periods_completed=led.periods_completed, reason=reason or "stopped"
    )
    return Step(state, (Outgoing(state.keys.run_end, end),))
