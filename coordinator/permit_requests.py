"""The coordinator's transitions for permit requests (the authority is :mod:`coordinator.permits`).

* :func:`decide_permit_requests` — the valid requests received since the last decision
  (``state.permit_requests``), decided one after the other in the order (period, building,
  request number), at the period's decision; the driver calls it just before
  :func:`coordinator.decision.decide_period` (and once more at the run's end);
* :func:`unarrived_permit_requests` — the requests the period's first plans announce
  (``Plan.permit_requests_sent``) that have not come yet: the driver waits for them (a
  short bound) before it decides;
* :func:`on_permit_request` — one valid ``PermitRequest``: the reply and a ``Notice``, or,
  under ``buildings.permit_rule = "predicted"``, a question to the aquifer first;
* :func:`on_permit_check_reply` — the aquifer's answer to that question (None: no valid
  answer came): the reply, or the next site's question;
* :func:`on_unreadable_permit` — a request that failed validation still gets an answer
  (a denial with the reason).

A question to the aquifer is not a message to publish but a query the driver
makes: :func:`on_permit_request` leaves it in ``state.permit_query``
(:class:`coordinator.permits.PredictedCheck`, its ``query`` the ``PermitCheck``
to send on ``aquifer/permit_check``), and :func:`decide_permit_requests` answers
it with the driver's query function through :func:`on_permit_check_reply` until
``state.permit_query`` is None, before it takes the next request.

Why the requests wait for the decision: the authority grants sites first come, first
served, and the order of the granted wells is the order of the aquifer's and the
coordinator's well lists. Decided on arrival, two buildings asking in the same period
were served in the order their messages happened to arrive, and two runs of one seed
could differ (two runs of a 25-building city at d = 1.75 gave 0.656 and 0.584 K as the
largest simulated disturbance; their logs first differ in the order of the same 89
permits). A building publishes its request before its first plan of the period, on the
same session, and Zenoh delivers one session's messages in order; but zenoh-python runs
each subscriber's callbacks in a thread of its own, so the coordinator's plan subscriber
can hand over the plan before its request subscriber hands over the request (measured
through a router: 24 of 60 such pairs came in the other order). So each plan says how
many requests its building has sent (``Plan.permit_requests_sent``), and the driver
waits, for at most a second, until every request announced by the period's first plans
is in. A request that does not come in that time (an unreadable one, denied at once,
never comes as a valid one) is not waited for again, and whatever comes later waits for
the next decision.
"""

from __future__ import annotations

from collections.abc import Callable

from coordinator.permits import PredictedCheck
from coordinator.state import CoordinatorState, envelope, notice
from grid.errors import MessageError
from grid.protocol import messages as m
from grid.protocol.outbox import Outgoing, Step

__all__ = [
    "decide_permit_requests",
    "unarrived_permit_requests",
    "on_permit_request",
    "on_permit_check_reply",
    "on_unreadable_permit",
    "permit_notice_text",
]


def unarrived_permit_requests(state: CoordinatorState) -> list[tuple[str, int]]:
    """(building, request number) of each building's latest request announced by its plan of
    the current period's round 0 (``permit_requests_sent``) that is neither decided, nor
    waiting, nor given up (``state.permit_requests_missed``), in building order."""
    p = state.period
    if p is None:
        return []
    waiting = {(r.agent_id, r.request_no) for r in state.permit_requests}
    known = (waiting, state.permits.decided, state.permit_requests_missed)
    out = []
    for a, (plan, _) in sorted(state.inbox.plans.get((p.period, 0), {}).items()):
        latest = (a, plan.permit_requests_sent - 1)
        if latest[1] >= 0 and not any(latest in seen for seen in known):
            out.append(latest)
    return out


def decide_permit_requests(
    state: CoordinatorState, check: Callable[[m.PermitCheck], m.PermitCheckReply | None]
) -> Step[CoordinatorState]:
    """Decide every waiting request (module doc), in the order (period, building, request number);
    ``check`` answers the aquifer questions of the rule "predicted" (the driver's query, None when
    no valid answer came). Returns every reply and notice, in the order decided."""
    waiting = sorted(state.permit_requests, key=lambda r: (r.period, r.agent_id, r.request_no))
    state.permit_requests = []
    sent: list[Outgoing] = []
    for req in waiting:
        step = on_permit_request(state, req)
        sent.extend(step.send)
        while state.permit_query is not None:
            step = on_permit_check_reply(state, check(state.permit_query.query))
            sent.extend(step.send)
    return Step(state, tuple(sent))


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
