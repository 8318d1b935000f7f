"""What a run of the coordinator adds up to: the per-period records and the run-wide figures.

Read from a :class:`~coordinator.state.CoordinatorState` (no transport):

* :func:`period_figures` — the per-period records as dicts (the stats file, ``summary.json``);
* :func:`outcome` — the run-wide coordination figures (summary.json ``outcome``,
  docs/coordination.md): rounds, planned, simulated and realized disturbances, the
  completed balancing windows, costs, the optimality gap, the prediction scores.

Both keep what they computed once in the state's ledger (records converted, states
scored), so writing the stats every period stays cheap.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from coordinator.constraints import held_energy_gj
from coordinator.forecast import PredictionScores
from coordinator.state import CoordinatorState

__all__ = ["period_figures", "outcome"]


def period_figures(state: CoordinatorState) -> list[dict[str, Any]]:
    """The per-period records as dicts (the stats file and ``summary.json``)."""
    led = state.ledger
    if len(led.period_dicts) != len(led.period_records):  # records are never changed, only added
        led.period_dicts += [r.as_dict() for r in led.period_records[len(led.period_dicts) :]]
    return list(led.period_dicts)


def outcome(state: CoordinatorState) -> dict[str, Any]:
    """Run-wide coordination figures (summary.json ``outcome``, docs/coordination.md)."""
    figs = period_figures(state)
    c = state.scenario.coordination
    led, aquifer = state.ledger, state.inbox.aquifer
    rounds = [f["rounds"] for f in figs]
    sim = [f["simulated_disturbance_k"] for f in figs if f.get("simulated_disturbance_k") is not None]
    last = aquifer.get(max(aquifer)) if aquifer else None
    windows = _completed_windows(state)
    scope_values: list[float] = (
        [x["net_gj"] for x in windows]
        if c.balance_scope == "area"
        else [v for x in windows for v in x["by_building_gj"].values()]
    )
    return dict(
        algorithm=state.algorithm.name,
        periods=len(figs),
        rounds_median=float(np.median(rounds)) if rounds else 0.0,
        rounds_max=max(rounds, default=0),
        periods_with_rounds=sum(1 for x in rounds if x > 0),
        max_planned_disturbance_k=max((f["max_planned_disturbance_k"] for f in figs), default=0.0),
        max_simulated_disturbance_k=max(sim, default=None),
        simulated_from_field=bool(last.disturbance_from_field) if last is not None else None,
        max_realized_model_disturbance_k=round(_realized_disturbance_k(state), 6),
        interaction_limit_k=c.interaction_limit_k,
        max_interaction_violation_k=max((f["interaction_violation_k"] for f in figs), default=0.0),
        max_balance_violation_gj=max((f["balance_violation_gj"] for f in figs), default=0.0),
        balance_tolerance_gj=c.balance_tolerance_gj,
        balance_window_periods=c.balance_window_periods,
        balance_scope=c.balance_scope,
        completed_windows=windows,
        max_realized_balance_violation_gj=max((abs(v) - c.balance_tolerance_gj for v in scope_values), default=0.0),
        cumulative_net_energy_gj=round(led.cumulative_net_energy_gj, 6),
        periods_coupling_infeasible=sum(1 for f in figs if not f["coupling_feasible"]),
        periods_fallback=sum(1 for f in figs if f["fallback"]),
        periods_least_violating=sum(1 for f in figs if f["least_violating"]),
        total_cost=round(led.total_stage_cost, 6),
        **_optimality_gap(figs),
        **_prediction_outcome(state),
    )


def _realized_disturbance_k(state: CoordinatorState) -> float:
    """The applied flows through the planned model: the largest disturbance they hold [K]."""
    cm, led = state.coupling, state.ledger
    cs = cm.report_cache.coupling
    if cs is None or cs.wells is None or not cm.loss_a:
        return 0.0
    s = cs.settings
    held = {}
    for a, hist in led.applied_energy.items():
        if a in cm.loss_a and hist:
            held[a] = held_energy_gj(hist, cm.loss_a[a], s.warm_share, s.cold_share)
    if not held:
        return 0.0
    rows = [
        held[b][0 if kind == "warm" else 1] if b in held else np.zeros(1)
        for b, kind in zip(cs.wells.building_ids, cs.wells.kinds)
    ]
    width = max(len(x) for x in rows)
    h = np.vstack([np.pad(x, (0, width - len(x))) for x in rows])
    return float((cs.wells.g_opposite_k_per_gj @ h).max(initial=0.0))


def _completed_windows(state: CoordinatorState) -> list[dict[str, Any]]:
    """The completed balancing windows: each one's net applied energy, in all and per building [GJ]."""
    applied = state.ledger.applied_energy
    W = state.scenario.coordination.balance_window_periods
    windows: list[dict[str, Any]] = []
    n_done = len(next(iter(applied.values()), []))
    for w in range(n_done // W):
        parts = {a: float(sum(h[w * W : (w + 1) * W])) for a, h in applied.items()}
        windows.append(
            dict(
                window=w,
                periods=[w * W, (w + 1) * W - 1],
                net_gj=round(sum(parts.values()), 6),
                by_building_gj={a: round(v, 6) for a, v in parts.items()},
            )
        )
    return windows


def _prediction_outcome(state: CoordinatorState) -> dict[str, Any]:
    """The Decisions' predictions scored against the states that came later, and the
    well-periods over the limit in the simulated field (docs/coordination.md, §1)."""
    c = state.scenario.coordination
    led = state.ledger
    simulated = led.simulated
    for p, st in state.inbox.aquifer.items():  # each state read once (the stats go out every period)
        if p not in simulated:
            simulated[p] = {w.well_id: w.disturbance_k for w in st.wells}
            led.well_weeks_over += sum(1 for v in simulated[p].values() if v > c.interaction_limit_k)
    made = {k: v for k, v in state.coupling.predictions.items() if v}
    H = max((len(x) for v in made.values() for x in v.values()), default=0)
    if H and (led.scores is None or led.scores.steps != tuple(sorted({1, H}))):
        led.scores = PredictionScores(tuple(sorted({1, H})))
    if led.scores is not None:
        led.scores.update(made, simulated)
    return dict(
        prediction_error_k=led.scores.summary() if H and led.scores is not None else {},
        prediction_steps=H,
        periods_predicted=len(made),
        well_weeks_over_limit=led.well_weeks_over,
        forecast=dict(state.coupling.forecast_figures),
    )


def _optimality_gap(figs: list[dict[str, Any]]) -> dict[str, Any]:
    """Sum over periods of the accepted plans' cost against the centralized optimum of the
    same period (when the algorithm computed it: ``coordination.compare_centralized``)."""
    both = [
        (f["planned_cost"], f["reference_cost"])
        for f in figs
        if f.get("planned_cost") is not None and f.get("reference_cost") is not None
    ]
    if not both:
        return {}
    planned, ref = sum(p for p, _ in both), sum(r for _, r in both)
    worst = max((p - r) / abs(r) for p, r in both if r)
    return dict(
        optimality_gap=(planned - ref) / abs(ref),
        optimality_gap_worst_period=worst,
        reference_periods=len(both),
        reference_s=round(sum(f.get("reference_ms", 0.0) for f in figs) / 1e3, 3),
    )
