"""The coordinator's transitions for permit requests (the authority is :mod:`coordinator.permits`).

* :func:`on_permit_request` — a valid ``PermitRequest``: the reply and a ``Notice``, or,
  under ``buildings.permit_rule = "predicted"``, a question to the aquifer first;
* :func:`on_permit_check_reply` — the aquifer's answer to that question (None: no valid
  answer came): the reply, or the next site's question;
* :func:`on_unreadable_permit` — a request that failed validation still gets an answer
  (a denial with the reason).

A question to the aquifer is not a message to publish but a query the driver
makes: the transition leaves it in ``state.permit_query``
(:class:`coordinator.permits.PredictedCheck`, its ``query`` the ``PermitCheck``
to send on ``aquifer/permit_check``), and the driver answers it with
:func:`on_permit_check_reply` until ``state.permit_query`` is None, before it
hands the coordinator its next input.
"""

from __future__ import annotations

from coordinator.permits import PredictedCheck
from coordinator.state import CoordinatorState, envelope, notice
from grid.errors import MessageError
from grid.protocol import messages as m
from grid.protocol.outbox import Outgoing, Step

__all__ = ["on_permit_request", "on_permit_check_reply", "on_unreadable_permit", "permit_notice_text"]


def on_permit_request(state: CoordinatorState, req: m.PermitRequest) -> Step[CoordinatorState]:
    """A valid request, decided at the current period (module doc)."""
    k = max(state.current_period, 0)
    return _answer(state, state.permits.begin(req, envelope(state, k), period=k))


def on_permit_check_reply(state: CoordinatorState, reply: m.PermitCheckReply | None) -> Step[CoordinatorState]:
    """The aquifer's answer to ``state.permit_query`` (None: no valid answer came in time)."""
    pending = state.permit_query
    if pending is None:
        return Step(state)
    state.permit_query = None
    return _answer(state, state.permits.resume(pending, reply))


def on_unreadable_permit(state: CoordinatorState, agent: str, reason: str) -> Step[CoordinatorState]:
    """The denial of a request that did not parse or failed a check (``agent``: from its key);
    nothing when not even the key names a usable id (then it is only counted as dropped)."""
    try:
        reply = state.permits.deny_invalid(agent, reason, envelope(state, max(state.current_period, 0)))
    except (MessageError, ValueError):
        return Step(state)
    return _answer(state, reply)


def _answer(state: CoordinatorState, out: m.PermitReply | PredictedCheck) -> Step[CoordinatorState]:
    if isinstance(out, PredictedCheck):
        state.permit_query = out
        return Step(state)
    text = permit_notice_text(out)
    return Step(
        state,
        (
            Outgoing(state.keys.permit_reply(out.agent_id), out),
            notice(state, max(state.current_period, 0), text, "info"),
        ),
    )


def permit_notice_text(reply: m.PermitReply) -> str:
    """What the ``Notice`` of a permit reply says."""
    if reply.granted and reply.warm_xy_m is not None and reply.cold_xy_m is not None:
        return (
            f"permit granted to {reply.agent_id}: doublet {reply.warm_well_id} / {reply.cold_well_id} at "
            f"({reply.warm_xy_m[0]:.0f}, {reply.warm_xy_m[1]:.0f}) / ({reply.cold_xy_m[0]:.0f}, "
            f"{reply.cold_xy_m[1]:.0f}) m, R_th {reply.thermal_radius_m:.0f} m, pumps from period "
            f"{reply.active_from_period} (site {reply.sites_tried} tried)"
        )
    return f"permit denied to {reply.agent_id} (request {reply.request_no}): {reply.reason}"
