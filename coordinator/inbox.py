"""The coordinator's transition for a received message: it is kept until the period needs it.

:func:`receive` takes one decoded and validated message (the driver decodes,
checks and drops; :mod:`grid.protocol.checks`) with the driver's receive
time, and files it in ``state.inbox``:

* a ``Plan`` under its period and round (one made under local control is
  never an answer: only counted);
* an ``Applied`` under its period, an ``AquiferState`` and a ``Forecast`` under theirs;
* a ``PermitRequest`` joins ``state.permit_requests``, decided at the period's decision
  (:func:`coordinator.permit_requests.decide_permit_requests`), not in the order it came.

Nothing is sent except the denial of an unreadable permit request.

:func:`take` is what a driver does with a raw sample of one of the keys of
:func:`subscriptions`: decode it, check it (:class:`grid.protocol.checks.MessageChecks`,
whose counters it updates) and :func:`receive` it, or say why it was dropped
(an unreadable permit request is still answered, with a denial).
"""

from __future__ import annotations

import logging

from coordinator.permit_requests import on_unreadable_permit
from coordinator.state import SENDER, CoordinatorState
from grid.errors import MessageError
from grid.protocol import messages as m
from grid.protocol.checks import MessageChecks
from grid.protocol.outbox import Step

__all__ = ["subscriptions", "take", "receive"]

log = logging.getLogger("coordinator.inbox")


def subscriptions(keys: m.Keys) -> tuple[str, ...]:
    """The keys whose samples the coordinator takes: plans, applied moves, the aquifer's state and
    forecast, permit requests."""
    return (keys.plan_all, keys.applied_all, keys.aquifer_state, keys.aquifer_forecast, keys.permit_request_all)


def take(
    state: CoordinatorState, checks: MessageChecks, key: str, payload: bytes, received_s: float
) -> tuple[Step[CoordinatorState], str | None]:
    """A raw sample on ``key``: received (:func:`receive`), or dropped, with the reason as the second
    value (counted in ``checks``; a dropped permit request is answered with a denial)."""
    try:
        msg = m.decode_on_key(key, payload, state.run_id)
        if isinstance(msg, (m.Plan, m.Applied, m.PermitRequest)) and key.split("/")[-2] != msg.agent_id:
            raise MessageError(f"agent_id {msg.agent_id!r} does not match the key")
    except MessageError as exc:
        checks.count_invalid(exc)
        log.warning("dropped invalid message on %s: %s", key, exc)
        return _unreadable(state, key, str(exc)), str(exc)
    doublets = state.permits.doublets_of(msg.agent_id) if isinstance(msg, (m.Plan, m.Applied)) else None
    why = checks.reason(key, msg, doublets=doublets)
    if why:  # grid.protocol.checks: sender, run, period, bounds, horizon
        checks.drop(key, why, SENDER)
        return _unreadable(state, key, why), why
    return receive(state, msg, received_s), None


def _unreadable(state: CoordinatorState, key: str, why: str) -> Step[CoordinatorState]:
    """A dropped sample: a permit request is answered (denied, with ``why``), anything else is not."""
    if m.expected_type(key) == "PermitRequest":
        return on_unreadable_permit(state, key.split("/")[-2], why)
    return Step(state)


def receive(state: CoordinatorState, msg: m.Message, received_s: float) -> Step[CoordinatorState]:
    """File one valid message (module doc); ``received_s``: when the driver got it (its clock) [s]."""
    box = state.inbox
    if isinstance(msg, m.Plan):
        if msg.local_only:  # planned without a coordinator: never counted as coordinated
            box.local_plans[msg.agent_id] += 1
            return Step(state)
        box.plans[(msg.period, msg.round)][msg.agent_id] = (msg, received_s)
        box.last_plan[msg.agent_id] = msg
    elif isinstance(msg, m.Applied):
        box.applied[msg.period][msg.agent_id] = msg
    elif isinstance(msg, m.AquiferState):
        box.aquifer[msg.period] = msg
    elif isinstance(msg, m.Forecast):
        box.forecasts[msg.period] = msg
    elif isinstance(msg, m.PermitRequest):
        state.permit_requests.append(msg)
    return Step(state)
