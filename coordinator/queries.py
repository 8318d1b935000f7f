"""The coordinator driver's queries to the aquifer, each answered by a valid reply or None.

* :func:`query_interaction` — the interaction coefficients of every well the aquifer knows
  (``aquifer/interaction``), handed to :func:`coordinator.period_start.on_interaction`;
* :func:`query_permit_check` — the aquifer's prediction for one permit site
  (``aquifer/permit_check``), handed to
  :func:`coordinator.permit_requests.on_permit_check_reply`.

Both block for at most the aquifer deadline. A reply that does not decode or fails
its checks (:mod:`grid.protocol.checks`) is counted in ``dropped`` per key and logged.
"""

from __future__ import annotations

import collections
import logging
import time

from coordinator.algorithm import Interaction
from coordinator.state import CoordinatorState
from grid.errors import MessageError
from grid.protocol import messages as m
from grid.protocol.checks import MessageChecks
from grid.runtime.bus import Bus

log = logging.getLogger("coordinator.queries")

__all__ = ["query_interaction", "query_permit_check"]


def query_permit_check(
    bus: Bus,
    state: CoordinatorState,
    checks: MessageChecks,
    dropped: collections.Counter[str],
    req: m.PermitCheck,
) -> m.PermitCheckReply | None:
    """The aquifer's answer to ``req`` (None at once when the aquifer is not there)."""
    if "aquifer" not in state.members.services:
        log.warning("permit check of %s: the aquifer is not there", req.agent_id)
        return None
    key = state.keys.aquifer_permit_check
    try:
        replies = bus.query(
            key, payload=req.to_bytes(), timeout_s=state.scenario.coordination.aquifer_deadline_ms / 1000.0
        )
    except Exception as exc:  # each Bus raises its own errors; a failed query is answered as no reply
        log.warning("permit check query failed: %s", exc)
        replies = []
    for rkey, payload in replies:
        try:
            rep = m.decode_on_key(rkey, payload, state.run_id)
            if not isinstance(rep, m.PermitCheckReply):
                raise MessageError(f"{rep.TYPE} on the permit check queryable")
            why = checks.reason(rkey, rep)
            if why:
                raise MessageError(why)
            if (rep.agent_id, rep.request_no) != (req.agent_id, req.request_no):
                raise MessageError(f"a reply for {rep.agent_id} request {rep.request_no}")
        except MessageError as exc:
            dropped[rkey] += 1
            log.warning("invalid permit check reply: %s", exc)
            continue
        return rep
    return None


def query_interaction(
    bus: Bus, state: CoordinatorState, checks: MessageChecks, dropped: collections.Counter[str]
) -> Interaction | None:
    """The aquifer's interaction coefficients of every well it knows."""
    t0 = time.monotonic()
    try:
        replies = bus.query(
            state.keys.aquifer_interaction, timeout_s=state.scenario.coordination.aquifer_deadline_ms / 1000.0
        )
    except Exception as exc:  # each Bus raises its own errors; a failed query is answered as no reply
        log.warning("interaction query failed: %s", exc)
        replies = []
    for key, payload in replies:
        try:
            rep = m.decode(payload, expected=m.InteractionReply)
            if not isinstance(rep, m.InteractionReply):
                raise MessageError(f"{rep.TYPE} on the interaction queryable")
            why = checks.reason(key, rep)
            if why:
                raise MessageError(why)
        except MessageError as exc:
            dropped[key] += 1
            log.warning("invalid interaction reply: %s", exc)
            continue
        log.info("interaction coefficients for %d wells in %.2f s", len(rep.well_ids), time.monotonic() - t0)
        return Interaction.of_reply(rep)
    return None
