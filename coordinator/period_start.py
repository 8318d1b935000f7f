"""The coordinator's transitions from a period's clock to its first round.

In the order the driver calls them for period k:

1. :func:`begin_period` — the ``Clock`` goes out (the agents start solving);
2. :func:`wells_to_query` — the wells permitted and built by period k, when they differ
   from the coupling set's: the driver then asks the aquifer for their interaction
   coefficients (``aquifer/interaction``) and hands the answer to :func:`on_interaction`
   (so does its start-up query of every well, with the wells left as they are);
3. :func:`refresh_wells` — the built wells make the period's interaction coefficients
   (corrected by the last simulated field unless the forecast is on), and the held
   state is taken (before the forecast wait, so round-0 plans that come in meanwhile
   do not change the shares halfway);
4. :func:`forecast_awaited` — whether the aquifer's forecast of period k is to be
   waited for; the driver waits (aquifer deadline) while the forecasts come in through
   :func:`coordinator.inbox.receive`;
5. :func:`start_rounds` — the forecast (if awaited) becomes the coupling set's per-step
   coefficients (:func:`coordinator.forecast.coupling_from_forecast`), or a ``Notice``
   says the static coefficients stand in; the algorithm starts the period.
"""

from __future__ import annotations

import numpy as np

from coordinator.algorithm import CouplingLimits, Interaction, PeriodContext
from coordinator.constraints import HeldState, WellSet
from coordinator.correction import model_disturbance_k
from coordinator.forecast import baseline_energy, coupling_from_forecast
from coordinator.held import measured_shares, model_delta_t_k
from coordinator.state import CoordinatorState, PeriodInProgress, envelope, notice
from grid.protocol import messages as m
from grid.protocol.outbox import Outgoing, Step

__all__ = [
    "limits",
    "begin_period",
    "wells_to_query",
    "on_interaction",
    "refresh_wells",
    "held_state",
    "forecast_awaited",
    "start_rounds",
]


def limits(state: CoordinatorState) -> CouplingLimits:
    """The scenario's coupling limits (held-energy shares from the injection temperatures)."""
    return CouplingLimits.from_scenario(state.scenario.coordination, state.scenario.aquifer)


def begin_period(state: CoordinatorState, k: int, agents: list[str]) -> Step[CoordinatorState]:
    """Period k begins with ``agents``: the ``Clock``."""
    sc = state.scenario
    state.current_period = k
    state.period = PeriodInProgress(k, list(agents))
    want_problem = bool(getattr(state.algorithm, "wants_problems_at_clock", False))
    clock = m.Clock(
        **envelope(state, k),
        period_h=sc.period_h,
        horizon=sc.horizon,
        agents=agents,
        periods_total=state.periods_total,
        want_problem=want_problem,
    )
    return Step(state, (Outgoing(state.keys.clock, clock),))


def wells_to_query(state: CoordinatorState, k: int) -> tuple[str, ...] | None:
    """The wells active in period k when they are not the coupling set's wells, else None."""
    active = tuple(w.well_id for w in state.permits.active_wells(k))
    return active if active != state.coupling.active_well_ids else None


def on_interaction(
    state: CoordinatorState, raw: Interaction | None, active: tuple[str, ...] | None = None
) -> Step[CoordinatorState]:
    """The aquifer's interaction coefficients of every well it knows (None: no answer); with
    ``active``, the wells they were asked for (:func:`wells_to_query`) become the active set.
    Without (the start-up query), they are also the coefficients until the first clock."""
    cm = state.coupling
    cm.raw_interaction = raw
    if active is None:
        cm.interaction = raw
    else:
        cm.active_well_ids = active
    return Step(state)


def refresh_wells(state: CoordinatorState) -> Step[CoordinatorState]:
    """At the period boundary: the built wells make the coupling set (the model correction
    learns from the last simulated field first), and the period's held state is taken."""
    p = state.period
    assert p is not None
    cm = state.coupling
    cm.interaction = _built_interaction(state, p.period, p.agents)
    p.held = held_state(state, p.period, p.agents)
    return Step(state)


def _built_interaction(state: CoordinatorState, k: int, agents: list[str]) -> Interaction | None:
    cm = state.coupling
    it = cm.raw_interaction
    if it is None:
        return None
    built = set(cm.active_well_ids)
    keep = [i for i, w in enumerate(it.well_ids) if w in built]
    if not keep:
        return None
    sub = Interaction(
        tuple(it.well_ids[i] for i in keep),
        tuple(it.building_ids[i] for i in keep),
        tuple(it.kinds[i] for i in keep),
        np.asarray(it.g_k_per_gj)[np.ix_(keep, keep)],
    )
    if cm.forecast_on:  # the field's forecast takes the place of the correction (start_rounds)
        return sub
    last = state.inbox.aquifer.get(k - 1)
    if last is not None and last.disturbance_from_field and cm.loss_a:
        lim = limits(state)
        ws = WellSet.from_interaction(
            sub.well_ids, sub.building_ids, sub.kinds, sub.g_k_per_gj, [a for a in agents if a in cm.loss_a]
        )
        modelled = model_disturbance_k(ws, state.ledger.applied_energy, cm.loss_a, lim.warm_share, lim.cold_share)
        cm.correction.update(modelled, {w.well_id: w.disturbance_k for w in last.wells})
    return cm.correction.apply(sub)


def held_state(state: CoordinatorState, k: int, agents: list[str]) -> HeldState | None:
    """Held energies and shares from measured temperatures (coordinator.held), or None
    (``coordination.held_from_measurements`` off)."""
    sc = state.scenario
    if not sc.coordination.held_from_measurements:
        return None
    a_sc = sc.aquifer
    last = state.inbox.aquifer.get(k - 1)
    cm = state.coupling
    shares = {}
    for a in agents:
        plan = cm.decided_plans.get(a)
        dt = model_delta_t_k(plan, sc.period_h) if plan is not None else None
        if dt is None:
            continue
        mine = [w for w in last.wells if w.building_id == a] if last is not None else []
        shares[a] = measured_shares(
            dt, mine, a_sc.warm_injection_temp_c, a_sc.cold_injection_temp_c, a_sc.ambient_temp_c
        )
    return HeldState({a: cm.held_now[a] for a in agents if a in cm.held_now}, shares)


def forecast_awaited(state: CoordinatorState) -> bool:
    """Whether the period's coupling set comes from the aquifer's forecast of it (to be waited
    for): the forecast is on, the wells have coefficients, the last period's state came from a
    present aquifer that sends forecasts (or the forecast is already in)."""
    p = state.period
    assert p is not None
    k = p.period
    last = state.inbox.aquifer.get(k - 1)
    if not state.coupling.forecast_on or state.coupling.interaction is None or last is None:
        return False
    if "aquifer" not in state.members.services:
        return False
    # a backend without a forecast (MODFLOW 6 without attribution): the static G
    return last.forecast_follows or k in state.inbox.forecasts


def start_rounds(state: CoordinatorState, use_forecast: bool) -> Step[CoordinatorState]:
    """The rounds begin: with ``use_forecast`` (:func:`forecast_awaited` before the wait) the
    forecast that came in makes the coupling set; the algorithm gets the period's context."""
    p = state.period
    assert p is not None
    send: tuple[Outgoing, ...] = ()
    if use_forecast:
        send = _use_forecast(state, p.period, p.agents, p.held)
    sc = state.scenario
    k, c = p.period, sc.coordination
    p.ctx = PeriodContext(
        period=k,
        sim_time_h=k * sc.period_h,
        period_h=sc.period_h,
        horizon=sc.horizon,
        agents=tuple(p.agents),
        max_rounds=c.max_rounds,
        limits=limits(state),
        interaction=state.coupling.interaction,
        aquifer=state.inbox.aquifer.get(k - 1),
        cumulative_net_energy_gj=state.ledger.cumulative_net_energy_gj,
        applied_energy_gj={a: list(v) for a, v in state.ledger.applied_energy.items()},
        held=p.held,
    )
    state.algorithm.start_period(p.ctx)
    return Step(state, send)


def _use_forecast(state: CoordinatorState, k: int, agents: list[str], held: HeldState | None) -> tuple[Outgoing, ...]:
    """The coupling set of period k from the aquifer's forecast: per-step sensitivities (kept for
    ``sensitivity_refresh_periods``, new when the wells change) and this period's offsets."""
    cm, sc = state.coupling, state.scenario
    it = cm.interaction
    assert it is not None
    fc = state.inbox.forecasts.pop(k, None)
    for old in [p for p in state.inbox.forecasts if p < k]:
        del state.inbox.forecasts[old]
    if fc is None:
        cm.forecast_figures["missing"] += 1
        text = f"no forecast from the aquifer for period {k}: the static interaction coefficients stand in"
        return (notice(state, k, text),)
    c, lim = sc.coordination, limits(state)
    known = [a for a in agents if a in cm.loss_a]
    baseline = baseline_energy(cm.last_accepted_gj, known, sc.horizon)
    kept = cm.sensitivity
    reuse = (
        kept[2] if kept is not None and kept[1] == it.well_ids and k - kept[0] < c.sensitivity_refresh_periods else None
    )
    out = coupling_from_forecast(
        it,
        fc,
        state.ledger.applied_energy,
        baseline,
        cm.loss_a,
        lim.warm_share,
        lim.cold_share,
        sc.horizon,
        sensitivities=reuse,
        held_state=held,
    )
    if reuse is None:
        assert out.interaction.g_steps_k_per_gj is not None
        cm.sensitivity = (k, it.well_ids, out.interaction.g_steps_k_per_gj)
        cm.forecast_figures["refreshed"] += 1
        cm.forecast_figures["static_columns"] += out.static_columns
    cm.forecast_figures["used"] += 1
    cm.interaction = out.interaction
    return ()
