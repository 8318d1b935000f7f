"""The coordinator's transitions for who is there: liveliness tokens, lost agents, the router link.

* :func:`on_token` — an agent's (``ates/<run>/agents/<id>/alive``) or a service's
  (``ates/<run>/<service>/alive``) token came or went. An agent whose token
  (re)appears takes part from the next clock; one whose token vanishes is
  pending: :func:`confirm_losses` makes it *lost* (named with the period and
  in a ``Notice``) after :data:`LOSS_CONFIRM_S`, unless the router link was
  lost meanwhile (a router failure takes every token with it: then it is only
  *gone with the link*).
* :func:`link_restored` — the driver waited for the router link before a
  clock: the agents gone with the link that did not come back are lost.

The router link's condition (:class:`Link`) and the times are the driver's
observations, passed in.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from coordinator.state import CoordinatorState, notice
from grid.protocol.outbox import Outgoing, Step

log = logging.getLogger("coordinator.membership")

__all__ = ["LOSS_CONFIRM_S", "Link", "on_token", "confirm_losses", "link_restored"]

#: a vanished agent token counts as a loss after this long without a router link loss [s]
LOSS_CONFIRM_S = 1.0


@dataclass(frozen=True)
class Link:
    """The coordinator's own router link as the driver sees it: up or not, and how often it was lost."""

    connected: bool
    losses: int


def on_token(
    state: CoordinatorState, key: str, alive: bool, link: Link, wall_ns: int, now_s: float
) -> Step[CoordinatorState]:
    """A liveliness token on ``key`` came (``alive``) or went; ``wall_ns`` / ``now_s``: the
    driver's wall clock [ns] and monotonic clock [s] when it saw it."""
    parts = key.split("/")
    if len(parts) == 5 and parts[2] == "agents":
        return _agent_token(state, parts[3], alive, link, wall_ns, now_s)
    if len(parts) == 4:  # ates/<run>/<service>/alive
        _service_token(state, parts[2], alive)
    return Step(state)


def _agent_token(
    state: CoordinatorState, agent: str, alive: bool, link: Link, wall_ns: int, now_s: float
) -> Step[CoordinatorState]:
    mem = state.members
    if agent not in state.known:
        log.warning("ignoring unknown agent %s (not in scenario %s)", agent, state.scenario.name)
        return Step(state)
    send: tuple[Outgoing, ...] = ()
    if alive:
        if agent not in mem.alive:
            log.info("agent %s is alive", agent)
            if any(x["agent"] == agent for x in mem.lost):
                text = f"agent {agent} is back; it rejoins at the next clock"
                send = (notice(state, state.current_period, text, "info"),)
        mem.alive.add(agent)
    elif agent in mem.alive:
        mem.alive.discard(agent)
        if not link.connected or link.losses > mem.losses_handled:
            # our own router link is (or was just) down: the token vanished with it
            mem.link_gone.add(agent)
        elif state.current_period >= 0 and state.ledger.periods_completed < state.periods_total:
            # confirmed after LOSS_CONFIRM_S unless our own router link turns out to be lost
            # meanwhile (a router failure takes every token with it)
            mem.pending_lost[agent] = (state.current_period, wall_ns, now_s, link.losses)
    return Step(state, send)


def _service_token(state: CoordinatorState, service: str, alive: bool) -> None:
    mem = state.members
    if service in ("agents", "coord"):
        return
    if alive:
        if service == "aquifer" and mem.aquifer_seen and service not in mem.services:
            log.info("the aquifer is back")
        mem.aquifer_seen = mem.aquifer_seen or service == "aquifer"
        mem.services.add(service)
    else:
        mem.services.discard(service)
        if state.current_period >= 0:
            log.warning("service %s is gone", service)


def confirm_losses(state: CoordinatorState, link: Link, now_s: float, final: bool = False) -> Step[CoordinatorState]:
    """Agents whose tokens vanished: lost (after :data:`LOSS_CONFIRM_S` on the monotonic clock
    ``now_s``, or at once when ``final``), or gone with our router link."""
    mem = state.members
    send: list[Outgoing] = []
    for agent, (period, wall_ns, t, losses) in list(mem.pending_lost.items()):
        if link.losses != losses or not link.connected:
            mem.link_gone.add(agent)
        elif final or now_s - t >= LOSS_CONFIRM_S:
            mem.lost.append(dict(agent=agent, period=period, wall_time_ns=wall_ns))
            text = f"agent {agent} lost (liveliness token gone) in period {period}; the run goes on without it"
            send.append(notice(state, period, text))
        else:
            continue
        del mem.pending_lost[agent]
    return Step(state, tuple(send))


def link_restored(
    state: CoordinatorState, k: int, link_losses: int, waited_s: float, wall_ns: int
) -> Step[CoordinatorState]:
    """Before the clock of period k the driver waited ``waited_s`` for the router link and the
    agents' tokens: those gone with the link and not back are lost (at wall time ``wall_ns``)."""
    mem = state.members
    back = sorted(mem.link_gone & mem.alive)
    for agent in sorted(mem.link_gone - mem.alive):  # gone for real
        mem.lost.append(dict(agent=agent, period=k, wall_time_ns=wall_ns))
    mem.link_gone.clear()
    mem.losses_handled = link_losses
    text = f"router link back after {waited_s:.1f} s; agents back: {', '.join(back)}"
    return Step(state, (notice(state, k, text, "info"),))
