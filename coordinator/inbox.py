"""The coordinator's transition for a received message: it is kept until the period needs it.

:func:`receive` takes one decoded and validated message (the driver decodes,
checks and drops; :mod:`grid.protocol.checks`) with the driver's receive
time, and files it in ``state.inbox``:

* a ``Plan`` under its period and round (one made under local control is
  never an answer: only counted);
* an ``Applied`` under its period, an ``AquiferState`` and a ``Forecast`` under theirs;
* a ``PermitRequest`` goes to :func:`coordinator.permit_requests.on_permit_request`.

Nothing is sent except a permit request's reply.
"""

from __future__ import annotations

from coordinator.permit_requests import on_permit_request
from coordinator.state import CoordinatorState
from grid.protocol import messages as m
from grid.protocol.outbox import Step

__all__ = ["receive"]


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
        return on_permit_request(state, msg)
    return Step(state)
