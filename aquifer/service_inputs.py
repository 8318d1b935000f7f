"""The aquifer service's transitions on what it receives: a message, the coordinator's token.

:func:`on_sample` takes one sample of a subscribed key (decoded, checked and
applied to the :class:`~aquifer.service_state.ServiceState`: an ``Applied``,
the ``Decision``, the ``Clock``, a granted ``PermitReply``, which adds its
doublet to the model, and the ``RunEnd``); :func:`on_coordinator` the
coordinator's liveliness token appearing or going; :func:`ready` says whether
a period may be stepped at the driver's time ``now``. Each transition returns
a :class:`grid.protocol.outbox.Step`; none touches a bus, a clock or a thread.
"""

from __future__ import annotations

import logging

from aquifer.model import Well, WellKind
from aquifer.scenario_model import source_group, takes_group
from aquifer.service_state import SENDER, ServiceState, env
from grid.errors import ConfigError, MessageError
from grid.protocol import messages as m
from grid.protocol.outbox import Outgoing, Step

log = logging.getLogger("aquifer.service")


def subscriptions(keys: m.Keys) -> tuple[str, ...]:
    """The keys whose samples :func:`on_sample` takes: every building's applied, the decision, the
    clock, the run's end, every permit reply."""
    return (keys.applied_all, keys.decision, keys.clock, keys.run_end, keys.permit_reply_all)


def on_coordinator(state: ServiceState, alive: bool) -> Step[ServiceState]:
    """The coordinator's token appeared (``alive``) or went: without it the aquifer steps on the
    agents' local moves, and says so in a ``Notice``."""
    if alive:
        state.coord_alive = state.coord_seen = True
        return Step(state)
    if not state.coord_alive:
        return Step(state)
    state.coord_alive = False
    if state.end_pending:
        state.ended = True  # the early RunEnd was the coordinator's: it has left
    if state.ended or state.stepped >= state.sc.periods - 1:
        return Step(state)  # the run is over; the coordinator simply left
    log.warning("coordinator gone: stepping on the agents' local moves")
    notice = m.Notice(
        **env(state, state.stepped + 1),
        level="warning",
        text="coordinator gone; the aquifer steps on the agents' local moves",
    )
    return Step(state, (Outgoing(state.keys.notice(SENDER), notice),))


def _decoded(state: ServiceState, key: str, payload: bytes) -> m.Message:
    """The message of a sample, decoded and matched to its key, its sender and its wells
    (else :class:`MessageError`)."""
    msg = m.decode_on_key(key, payload, state.run_id)
    if isinstance(msg, (m.Applied, m.PermitReply)):
        if key.split("/")[-2] != msg.agent_id or msg.agent_id not in state.site_of:
            raise MessageError(f"agent_id {msg.agent_id!r} does not match the key or the scenario")
    if isinstance(msg, m.Applied):
        foreign = {w.well_id for w in msg.wells} - state.wells_of[msg.agent_id]
        if foreign:
            raise MessageError(f"{msg.agent_id} applied flows to wells that are not its own: {sorted(foreign)}")
        early = [w.well_id for w in msg.wells if w.flow_m3_per_h and state.active_from[w.well_id] > msg.period]
        if early:
            raise MessageError(f"{msg.agent_id} pumps wells before they are built: {early}")
    return msg


def on_sample(state: ServiceState, key: str, payload: bytes, t_recv: float) -> Step[ServiceState]:
    """One sample received on ``key`` at the driver's time ``t_recv`` [s]: an invalid one is dropped
    and counted, a valid one applied to the state."""
    try:
        msg = _decoded(state, key, payload)
    except MessageError as exc:
        state.dropped_invalid[key] += 1
        state.checks.count_invalid(exc)
        log.warning("dropped invalid message on %s: %s", key, exc)
        return Step(state)
    why = state.checks.reason(
        key, msg, doublets=len(state.wells_of[msg.agent_id]) // 2 if isinstance(msg, m.Applied) else None
    )
    if why:  # grid.protocol.checks: sender, run, period, bounds, horizon
        state.dropped_invalid[key] += 1
        state.checks.drop(key, why, SENDER)
        return Step(state)
    if isinstance(msg, m.Applied):
        if msg.period > state.stepped:
            state.applied[msg.period][msg.agent_id] = msg
            state.first_applied_t.setdefault(msg.period, t_recv)
    elif isinstance(msg, m.Decision):
        state.decisions[msg.period] = (msg, t_recv)
    elif isinstance(msg, m.Clock):
        state.clock_agents = list(msg.agents)
    elif isinstance(msg, m.PermitReply):
        add_doublet(state, msg)
    elif isinstance(msg, m.RunEnd):
        if msg.periods_completed < state.sc.periods and state.coord_alive:
            state.end_pending = True  # an early end is final once the coordinator is gone (a forged one is not)
        else:
            state.ended = True
    return Step(state)


def ready(state: ServiceState, k: int, now: float) -> bool:
    """May period k be stepped at the driver's time ``now`` [s]?

    Once the coordinator's ``Decision`` for k is in and every agent it expects
    (accepted and not missing) has applied, or ``coordination.applied_deadline_ms``
    after the decision. Without a coordinator (its token gone) the agents of the
    last clock are expected and the deadline runs from the first ``Applied`` of
    the period.
    """
    got = state.applied.get(k, {})
    applied_deadline_s = state.sc.coordination.applied_deadline_ms / 1000.0
    if k in state.decisions:
        dec, t_dec = state.decisions[k]
        expect = set(dec.accepted_u_m3_per_h) - set(dec.missing_agents)
        return expect <= set(got) or now - t_dec >= applied_deadline_s
    if state.coord_seen and not state.coord_alive and got:
        expect = set(state.clock_agents) or set(state.site_of)
        return expect <= set(got) or now - state.first_applied_t[k] >= applied_deadline_s
    return False


def add_doublet(state: ServiceState, rep: m.PermitReply) -> None:
    """A granted permit's two wells join the model now (idle until they are built)."""
    if not rep.granted or rep.warm_well_id is None or rep.cold_well_id is None:
        return
    if rep.warm_well_id in state.active_from or rep.cold_well_id in state.active_from:
        return  # a repeated reply

    doublet: tuple[tuple[str, WellKind, tuple[float, float] | None], ...] = (
        (rep.warm_well_id, "warm", rep.warm_xy_m),
        (rep.cold_well_id, "cold", rep.cold_xy_m),
    )
    for wid, kind, xy in doublet:
        if xy is None:
            return
        try:
            state.model.add_well(
                Well(wid, rep.agent_id, float(xy[0]), float(xy[1]), kind=kind),
                **({"group": source_group(rep.agent_id, kind)} if takes_group(state.model) else {}),
            )
        except ConfigError as exc:
            state.dropped_invalid[state.keys.permit_reply(rep.agent_id)] += 1
            log.warning("permit reply for %s: well %s not added: %s", rep.agent_id, wid, exc)
            return
        state.wells_of[rep.agent_id].add(wid)
        state.active_from[wid] = rep.active_from_period
        state.wells_added.append(
            dict(
                well_id=wid,
                building_id=rep.agent_id,
                kind=kind,
                x_m=xy[0],
                y_m=xy[1],
                active_from_period=rep.active_from_period,
                added_after_period=state.stepped,
            )
        )
    log.info(
        "doublet %s / %s of %s added (pumps from period %d)",
        rep.warm_well_id,
        rep.cold_well_id,
        rep.agent_id,
        rep.active_from_period,
    )
