"""A building's period as pure transitions: one per input it reacts to.

Each takes the building's :class:`~agents.building_state.BuildingSetup`, its
:class:`~agents.building_state.BuildingState` and one input, and returns a
:class:`grid.protocol.outbox.Step`: the new state and the messages to send,
in order. The inputs:

* a ``Clock`` of period k: :func:`start_period` (the period's adoption draw,
  its MPC model, perhaps a ``PermitRequest``), then :func:`answer_clock`
  (the round-0 ``Plan``). A driver sends the first step's messages before it
  computes the second (the request goes out before the solve);
* a ``BuildingRound``: :func:`on_round` (the re-solved or repeated ``Plan``);
* a ``BuildingDecision``: :func:`on_decision` (the ``Applied``;
  :func:`agents.building_apply.apply_period`);
* the aquifer's ``BuildingWells`` after a period: :func:`on_wells`;
* a ``PermitReply``: :func:`on_permit_reply`;
* a period under local control (the coordinator gone): :func:`start_period`,
  then :func:`local_period` (``Plan`` and ``Applied``, ``local_only``).

Whether a message's period has passed (:func:`is_stale`) is decided on the
time the driver passes in (``now_ns``). The MPC models are an explicit input
too (:class:`agents.building_models.BuildingModels`, the compiled problems);
no transition touches a bus, a clock or a thread.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from agents.adoption import PayBackInputs, expected_season_volumes_m3, payback_years, wants_doublet
from agents.building_apply import apply_period
from agents.building_models import BuildingModels, draw_scenarios, select_model, with_problem
from agents.building_state import BuildingSetup, BuildingState, active_doublets, roll_volume_year, volume_cap
from agents.mpc import CouplingTerms
from agents.plant import Doublet
from agents.step import conventional_plan, plan_message, solve_plan
from grid import physics
from grid.protocol import messages as m
from grid.protocol.outbox import Outgoing, Step

log = logging.getLogger(__name__)

__all__ = [
    "start_period",
    "answer_clock",
    "on_round",
    "on_decision",
    "on_wells",
    "on_permit_reply",
    "local_period",
    "plan_period",
    "is_stale",
    "note_newest",
    "skip_stale",
    "clock_for_us",
    "missed_periods",
    "notice",
    "PERMIT_TIMEOUT_PERIODS",
]

#: A permit request unanswered this many periods is given up (and may be asked again).
PERMIT_TIMEOUT_PERIODS = 2


# --------------------------------------------------------------------------- staleness


def is_stale(
    setup: BuildingSetup, state: BuildingState, msg: m.Clock | m.BuildingRound | m.BuildingDecision, now_ns: int
) -> bool:
    """Older than the newest clock, or older than its deadline at ``now_ns`` (the coordinator or the
    aquifer has gone on without us: a paused process reads its queue late), or a decision of a
    period other than the one the building's last plan is for (it was away at that period's
    clock; a coordinator that waited for it then decided without it, and the decision can come
    fresh). A building without a plan (just restored from its checkpoint) still applies a
    decision in its deadline. Host clocks are assumed to agree within the deadlines."""
    if msg.period < state.newest_clock:
        return True
    if not isinstance(msg, m.BuildingDecision) and msg.period <= state.newest_decided:
        return True  # its Decision is queued behind it (a paused process reads its queue late)
    if isinstance(msg, m.BuildingDecision) and state.plan is not None and state.plan.period != msg.period:
        return True  # we did not plan that period (away at its clock): it was decided without us
    c = setup.scenario.coordination
    limit_ms = c.applied_deadline_ms if isinstance(msg, m.BuildingDecision) else c.round_deadline_ms
    return (now_ns - msg.wall_time_ns) / 1e6 > limit_ms


def note_newest(state: BuildingState, msg: m.Message) -> BuildingState:
    """The state with a queued valid message's period noted: a Clock's is the newest clock, a
    decision's (or its public summary's) period has passed too."""
    if isinstance(msg, m.Clock):
        return state.replace(newest_clock=max(state.newest_clock, msg.period))
    if isinstance(msg, (m.Decision, m.BuildingDecision, m.DecisionSummary)):
        return state.replace(newest_decided=max(state.newest_decided, msg.period))
    return state


def skip_stale(state: BuildingState) -> BuildingState:
    """A message of a period that has passed, counted (never planned or applied)."""
    return state.replace(stale_skipped=state.stale_skipped + 1)


def clock_for_us(setup: BuildingSetup, state: BuildingState, clock: m.Clock) -> bool:
    """Whether the building takes part in the clock's period and has not applied it yet."""
    return setup.building_id in clock.agents and clock.period > state.applied_through


def missed_periods(state: BuildingState, clock: m.Clock) -> bool:
    """Whether periods passed since the last clock answered (the building was away): the driver
    then answers only a clock it can trust to be the coordinator's current one."""
    return state.period >= 0 and clock.period > state.period + 1


def notice(setup: BuildingSetup, k: int, text: str) -> Outgoing:
    """A warning ``Notice`` of this building about period k."""
    bid = setup.building_id
    return Outgoing(setup.keys.notice(bid), m.Notice(**setup.envelope(k), level="warning", text=text[:1024]))


# --------------------------------------------------------------------------- the period's start


def _draw(rng_state: Any) -> tuple[float, dict[str, Any]]:
    """The next adoption draw and the generator's state after it."""
    bitgen = np.random.PCG64(0)
    bitgen.state = rng_state
    draw = float(np.random.Generator(bitgen).random())
    return draw, dict(bitgen.state)


def start_period(setup: BuildingSetup, state: BuildingState, models: BuildingModels, k: int) -> Step[BuildingState]:
    """Period k begins (once, before planning): built doublets join, the model follows the measured
    temperatures, and the building decides whether to ask for a (further) doublet."""
    state = state.replace(period=k)
    if k <= state.begun:
        return Step(state)
    draw, rng_state = _draw(state.rng_state)  # one draw every period keeps the seeded stream aligned
    state = select_model(setup, state.replace(begun=k, rng_state=rng_state), models, k)
    ad = setup.scenario.adoption
    if not ad.enabled or state.gave_up:
        return Step(state)
    if state.pending_request is not None:
        if k - state.pending_request[1] < PERMIT_TIMEOUT_PERIODS:
            return Step(state)
        log.warning("%s: permit request %d unanswered; giving it up", setup.building_id, state.pending_request[0])
        state = state.replace(pending_request=None)
    if k < ad.first_period or k < state.next_request_period or len(state.doublets) >= ad.max_doublets:
        return Step(state)
    return _maybe_ask(setup, state, k, draw)


def _maybe_ask(setup: BuildingSetup, state: BuildingState, k: int, draw: float) -> Step[BuildingState]:
    """The seeded economic rule (:mod:`agents.adoption`): ask for a doublet, or not this period."""
    sc = setup.scenario
    ad, b, g = sc.adoption, sc.buildings, sc.ghg
    warm_c, cold_c, _ = setup.temps_c
    inputs = PayBackInputs(
        ad.capex_eur_per_doublet,
        ad.gas_price_eur_per_gj,
        ad.electricity_price_eur_per_gj,
        g.boiler_efficiency,
        g.chiller_eer,
        b.design_volume_m3,
        ad.max_payback_years,
    )
    # the investment rule looks at the demand year ahead whatever the MPC's forecast (mpc.forecast is
    # the operation's foresight; the same adoption draws keep runs of different forecasts comparable)
    year = setup.demand_gj[k : k + 52]
    n_next = len(state.doublets) + 1
    payback = payback_years(year, n_next, setup.base_params, inputs, warm_c - cold_c)
    share = None
    W = ad.expand_window_periods
    if state.doublets and all(k - d.active_from >= W for d in state.doublets) and len(state.backup_history) >= W:
        recent = state.backup_history[-W:]
        need = sum(x[1] for x in recent)
        share = sum(x[0] for x in recent) / need if need > 0 else 0.0
    if not wants_doublet(
        draw=draw,
        hazard=ad.hazard_per_period,
        payback=payback,
        max_payback_years=ad.max_payback_years,
        backup_share=share,
        expand_backup_share=ad.expand_backup_share,
        has_doublets=bool(state.doublets),
    ):
        return Step(state)
    storage_m3, recovery_m3 = expected_season_volumes_m3(
        year,
        n_next,
        setup.base_params,
        physics.yearly_volume_limit_m3(b.design_volume_m3, b.design_volume_tolerance),
        warm_c - cold_c,
    )
    req = m.PermitRequest(
        **setup.envelope(k),
        agent_id=setup.building_id,
        request_no=state.request_no,
        design_volume_m3=b.design_volume_m3,
        storage_volume_m3=round(storage_m3, 1),
        recovery_volume_m3=round(recovery_m3, 1),
    )
    entry = dict(
        period=k,
        request_no=req.request_no,
        payback_years=round(payback, 2),
        backup_share=None if share is None else round(share, 3),
    )
    state = state.replace(
        pending_request=(state.request_no, k), request_no=state.request_no + 1, permit_log=(*state.permit_log, entry)
    )
    log.info("%s: asks for doublet %d in period %d (payback %.1f years)", setup.building_id, n_next, k, payback)
    return Step(state, (Outgoing(setup.keys.permit_request(setup.building_id), req),))


# --------------------------------------------------------------------------- planning


def plan_period(
    setup: BuildingSetup,
    state: BuildingState,
    models: BuildingModels,
    k: int,
    rnd: int,
    *,
    coupling: CouplingTerms | None = None,
    fixed_modes: tuple[np.ndarray, np.ndarray] | None = None,
    want_problem: bool = False,
) -> BuildingState:
    """The state with period k's plan of round ``rnd`` (``state.plan``): the MPC from the measured
    store over the forecast, or the conventional zero plan of a building without an active doublet.
    With ``want_problem`` the plan carries the period's MIQP in standard form."""
    d = setup.forecast(k)
    bid, loss_a = setup.building_id, setup.base_params.loss_a
    if setup.coupled and not active_doublets(state, k):
        res = conventional_plan(state.q_s_gj, setup.scenario.horizon, loss_a)
        plan = plan_message(res, setup.envelope(k), bid, rnd, d, loss_a, permit_requests_sent=state.request_no)
        return state.replace(plan=plan)
    ctrl = models.controller(state.model_key)
    draw_scenarios(setup, ctrl, models, k)
    cap = None
    if models.fixed is None:
        cap = volume_cap(setup, state, k)
        if cap is not None:  # the cap counts the wells' volumes of k's storage year
            state = roll_volume_year(setup, state, k)
    res = solve_plan(
        ctrl,
        state.q_s_gj,
        d,
        coupling=coupling,
        fixed_modes=fixed_modes,
        volume_cap=cap,
        label=f"{bid}: period {k} round {rnd}",
    )
    if res.failed:
        state = state.replace(solve_failures=state.solve_failures + 1)
    loss = state.model_params.loss_a
    plan = plan_message(res, setup.envelope(k), bid, rnd, d, loss, permit_requests_sent=state.request_no)
    if want_problem:
        plan = with_problem(ctrl, plan, bid)
    return state.replace(plan=plan)


def _plan_step(setup: BuildingSetup, state: BuildingState) -> Step[BuildingState]:
    """The state's plan sent."""
    assert state.plan is not None
    return Step(state, (Outgoing(setup.keys.plan(setup.building_id), state.plan),))


def answer_clock(
    setup: BuildingSetup, state: BuildingState, models: BuildingModels, clock: m.Clock
) -> Step[BuildingState]:
    """The round-0 plan of the clock's period (after :func:`start_period`)."""
    return _plan_step(setup, plan_period(setup, state, models, clock.period, 0, want_problem=clock.want_problem))


def on_round(
    setup: BuildingSetup, state: BuildingState, models: BuildingModels, rnd: m.BuildingRound, now_ns: int
) -> Step[BuildingState]:
    """Answer a coordination round of the current period: re-solve with the coupling terms, or with
    ``fix_binaries`` with the last plan's modes fixed; nothing asked of this building: the plan again
    under the new round number (stamped ``now_ns``). Nothing to send for a round not ours."""
    if rnd.agent_id != setup.building_id or rnd.period != state.period or state.plan is None:
        return Step(state)
    coupling = None
    if rnd.target_gj is not None:
        n = setup.scenario.horizon
        target = np.asarray(rnd.target_gj, dtype=float)
        dual = np.asarray(rnd.dual_gj if rnd.dual_gj is not None else [0.0] * n, dtype=float)
        coupling = CouplingTerms(target_gj=target, dual_gj=dual, rho=float(rnd.rho))
    fixed = None
    if rnd.fix_binaries:
        fixed = (np.asarray(state.plan.s_h, dtype=float), np.asarray(state.plan.s_n, dtype=float))
    if coupling is None and fixed is None:
        plan = state.plan.model_copy(update=dict(round=rnd.round, solve_ms=0.0, solver_ms=0.0, wall_time_ns=now_ns))
        if rnd.want_problem:
            plan = with_problem(models.controller(state.model_key), plan, setup.building_id)
        return _plan_step(setup, state.replace(plan=plan))
    state = plan_period(
        setup, state, models, rnd.period, rnd.round, coupling=coupling, fixed_modes=fixed, want_problem=rnd.want_problem
    )
    return _plan_step(setup, state)


# --------------------------------------------------------------------------- the period's end


def on_decision(
    setup: BuildingSetup, state: BuildingState, models: BuildingModels, decision: m.BuildingDecision
) -> Step[BuildingState]:
    """Apply the decision's accepted first move (nothing for a period applied or a decision not ours)."""
    if decision.period <= state.applied_through or decision.agent_id != setup.building_id:
        return Step(state)
    ctrl = models.controller(state.model_key)
    weights = ctrl.weights if ctrl is not None else None
    return apply_period(setup, state, decision.period, decision.accepted_u_m3_per_h, local_only=False, weights=weights)


def local_period(setup: BuildingSetup, state: BuildingState, models: BuildingModels, k: int) -> Step[BuildingState]:
    """Period k under local control (after :func:`start_period`): the local MPC's plan (local
    constraints only), its first move applied."""
    state = plan_period(setup, state, models, k, 0)
    assert state.plan is not None
    state = state.replace(plan=state.plan.model_copy(update=dict(local_only=True)))
    assert state.plan is not None
    ctrl = models.controller(state.model_key)
    weights = ctrl.weights if ctrl is not None else None
    applied = apply_period(setup, state, k, state.plan.u_m3_per_h[0], local_only=True, weights=weights)
    return _plan_step(setup, state).then(applied)


def on_wells(setup: BuildingSetup, state: BuildingState, wells: m.BuildingWells) -> Step[BuildingState]:
    """The aquifer's report after a period: this building's wells' temperatures."""
    temps = dict(state.well_temps_c)
    temps.update({w.well_id: w.temp_c for w in wells.wells if w.building_id == setup.building_id})
    return Step(state.replace(well_temps_c=temps))


def on_permit_reply(setup: BuildingSetup, state: BuildingState, rep: m.PermitReply) -> Step[BuildingState]:
    """The permit authority's answer to the pending request: a granted doublet pumps from the reply's
    ``active_from_period`` within its yearly volume; a denial waits ``adoption.retry_after_periods``,
    and ``adoption.max_denials`` of them end the asking."""
    bid = setup.building_id
    if rep.agent_id != bid:
        return Step(state)
    if state.pending_request is None or rep.request_no != state.pending_request[0]:
        log.warning("%s: permit reply to request %d not pending; ignored", bid, rep.request_no)
        return Step(state)
    ad = setup.scenario.adoption
    k = max(state.begun, 0)
    state = state.replace(pending_request=None)
    entry: dict[str, Any] = dict(request_no=rep.request_no, period=rep.period, granted=rep.granted, reason=rep.reason)
    if rep.granted and rep.warm_well_id and rep.cold_well_id:
        # the permit's yearly volume per well (an authority that names none: the design volume asked for)
        volume = rep.design_volume_m3 or setup.scenario.buildings.design_volume_m3
        doublet = Doublet(rep.warm_well_id, rep.cold_well_id, rep.active_from_period, volume)
        state = state.replace(doublets=(*state.doublets, doublet))
        entry["active_from_period"] = rep.active_from_period
        entry["design_volume_m3"] = volume
        log.info(
            "%s: doublet %s/%s granted, pumps from period %d",
            bid,
            rep.warm_well_id,
            rep.cold_well_id,
            rep.active_from_period,
        )
    else:
        denials = state.denials + 1
        state = state.replace(
            denials=denials,
            next_request_period=k + ad.retry_after_periods,
            gave_up=state.gave_up or denials >= ad.max_denials,
        )
        log.info("%s: permit denied (%s)%s", bid, rep.reason, "; gives up" if state.gave_up else "")
    return Step(state.replace(permit_log=(*state.permit_log, entry)))
