"""Each building sees only its own: the per-building and public forms of the broadcast messages.

The coordinator makes one ``Round`` and one ``Decision`` per period, the
aquifer one ``AquiferState``; those full forms go only to the roles that need
every building's figures (the aquifer reads the full decision, the coordinator
the full state, the observers everything). What a building receives is cut
from them here, so every process cuts the same way (docs/security.md, "Who
learns what"):

* :func:`round_for` — a building's :class:`~grid.protocol.messages.BuildingRound`;
* :func:`decision_for` and :func:`decision_summary` — a building's
  :class:`~grid.protocol.messages.BuildingDecision` and the public
  :class:`~grid.protocol.messages.DecisionSummary`;
* :func:`wells_for` and :func:`aquifer_summary` — a building's
  :class:`~grid.protocol.messages.BuildingWells` and the public
  :class:`~grid.protocol.messages.AquiferSummary`.

An agent of a grid that still broadcasts (``security.per_building_keys =
false``) cuts its own part from the broadcast with the same functions.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from grid.protocol import messages as m


def _envelope(msg: m.Message) -> dict[str, Any]:
    return dict(
        sender=msg.sender,
        run_id=msg.run_id,
        period=msg.period,
        sim_time_h=msg.sim_time_h,
        wall_time_ns=msg.wall_time_ns,
    )


def round_for(rnd: m.Round, agent_id: str) -> m.BuildingRound:
    """The part of a round that is ``agent_id``'s: its own target and dual, the round's common terms."""
    return m.BuildingRound(
        **_envelope(rnd),
        agent_id=agent_id,
        round=rnd.round,
        rho=rnd.rho,
        target_gj=rnd.targets_gj.get(agent_id),
        dual_gj=rnd.duals_gj.get(agent_id),
        fix_binaries=rnd.fix_binaries,
        primal_residual=rnd.primal_residual,
        dual_residual=rnd.dual_residual,
        deadline_ms=rnd.deadline_ms,
        want_problem=rnd.want_problem,
    )


def decision_for(dec: m.Decision, agent_id: str, well_owner: Mapping[str, str]) -> m.BuildingDecision | None:
    """``agent_id``'s accepted move (None when the decision gives it none); ``well_owner``: well id -> building."""
    if agent_id not in dec.accepted_u_m3_per_h:
        return None
    return m.BuildingDecision(
        **_envelope(dec),
        agent_id=agent_id,
        rounds_used=dec.rounds_used,
        accepted_u_m3_per_h=dec.accepted_u_m3_per_h[agent_id],
        accepted_energy_gj=dec.accepted_energy_gj.get(agent_id, []),
        planned_flow_m3_per_h=dec.planned_flow_m3_per_h.get(agent_id, []),
        predicted_disturbance_k={w: v for w, v in dec.predicted_disturbance_k.items() if well_owner.get(w) == agent_id},
        missing=agent_id in dec.missing_agents,
        coupling_feasible=dec.coupling_feasible,
        fallback=dec.fallback,
        algorithm=dec.algorithm,
        note=_own_note(dec, agent_id),
    )


def _own_note(dec: m.Decision, agent_id: str) -> str:
    """The decision's note when it names no other building (it may: "b02 missing"), else a generic one."""
    others = (set(dec.accepted_u_m3_per_h) | set(dec.missing_agents)) - {agent_id}
    if any(b in dec.note for b in others):
        return f"{dec.algorithm or 'coordinator'}: {dec.rounds_used} rounds" + (", fallback" if dec.fallback else "")
    return dec.note


def decision_summary(dec: m.Decision) -> m.DecisionSummary:
    """The public summary of a decision: the area's figures, no building's."""
    return m.DecisionSummary(
        **_envelope(dec),
        rounds_used=dec.rounds_used,
        agents=len(dec.accepted_u_m3_per_h),
        missing=len(dec.missing_agents),
        primal_residual=dec.primal_residual,
        dual_residual=dec.dual_residual,
        coupling_feasible=dec.coupling_feasible,
        fallback=dec.fallback,
        algorithm=dec.algorithm,
        max_planned_disturbance_k=dec.max_planned_disturbance_k,
        cumulative_net_energy_gj=dec.cumulative_net_energy_gj,
        interaction_violation_k=dec.interaction_violation_k,
        balance_violation_gj=dec.balance_violation_gj,
        planned_window_net_gj=list(dec.planned_window_net_gj),
        least_violating=dec.least_violating,
    )


def wells_for(state: m.AquiferState, agent_id: str) -> m.BuildingWells:
    """``agent_id``'s wells (and its system) of an aquifer state."""
    return m.BuildingWells(
        **_envelope(state),
        agent_id=agent_id,
        wells=[w for w in state.wells if w.building_id == agent_id],
        system=next((s for s in state.systems if s.building_id == agent_id), None),
        ambient_temp_c=state.ambient_temp_c,
    )


def aquifer_summary(state: m.AquiferState) -> m.AquiferSummary:
    """The public summary of an aquifer state: counts and the area's figures, no well's."""
    return m.AquiferSummary(
        **_envelope(state),
        wells=len(state.wells),
        systems=sum(1 for s in state.systems if s.doublets > 0),
        subsurface_use_fraction=state.subsurface_use_fraction,
        energy_balance_error=state.energy_balance_error,
        ambient_temp_c=state.ambient_temp_c,
        step_ms=state.step_ms,
        max_interaction_disturbance_k=state.max_interaction_disturbance_k,
        disturbance_from_field=state.disturbance_from_field,
        disturbed_subsurface_m3=state.disturbed_subsurface_m3,
    )
