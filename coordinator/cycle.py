"""The coordinator process's driver: the period cycle (docs/protocol.md) over a bus.

For each period k:

1. publish ``Clock`` (period, simulated time, the agents taking part);
2. collect round-0 ``Plan`` messages until every agent answered or the round
   deadline passed (missing agents get their last valid plan shifted one
   period, or a zero-flow plan);
3. hand the plans to the :class:`~coordinator.algorithm.CoordinationAlgorithm`;
   while it asks for another round (and the round limit allows), publish
   ``Round`` and collect that round's plans under the same deadline;
4. publish ``Decision`` (accepted first moves, residuals, rounds used);
5. collect the agents' ``Applied`` (applied deadline), then wait for the
   aquifer's ``AquiferState`` of period k (aquifer deadline) before the next
   period begins.

What the coordinator decides is not here: it is a state
(:class:`coordinator.state.CoordinatorState`) and transition functions, one per
input (see :mod:`coordinator.state`). :class:`Coordinator` only moves messages
between the bus and those functions: it subscribes, decodes and validates every
payload (invalid ones are dropped, counted per key and logged), observes the
time (deadlines, how long a phase took, a vanished token's age) and the router
link, makes the queries to the aquifer (interaction coefficients, permit checks)
and hands their answers in, and publishes each step's messages in order.

An aquifer whose token disappears is waited for (bounded by
:data:`AQUIFER_RETURN_S`): the launcher restarts it from its checkpoint and
it steps the period it missed; one that does not come back ends the run
(``end_reason`` "aquifer lost in period k") instead of going on without
physics.

Rejoin and router failures: a ``Plan`` with ``local_only`` (planned under
local control) is never taken as an answer, and an ``Applied`` with
``local_only`` never counts as a coordinated move of the period (its energy
still counts: it went into the ground). While the coordinator's own link to
the router is down, agents whose tokens vanish are not marked lost; before
the next clock it waits (bounded by :data:`ROUTER_RETURN_S`) for the link
and for the agents' tokens to come back (:data:`RECONNECT_GRACE_S`). A
period in which the link was lost before the ``Decision`` and agents went
missing starts again from its ``Clock`` once (no agent has applied it yet).

After the last period it publishes ``RunEnd``. The agent set is tracked
through liveliness tokens (``ates/<run>/agents/<id>/alive``,
:mod:`coordinator.membership`).

Works on any :class:`grid.runtime.bus.Bus` (Zenoh, or the in-process hub in tests).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import queue
import time
from typing import Any

from coordinator.algorithm import CoordinationAlgorithm, Interaction
from coordinator.decision import decide_period
from coordinator.inbox import subscriptions, take
from coordinator.membership import Link, confirm_losses, link_restored, on_token
from coordinator.outcome import outcome, period_figures
from coordinator.period import Decided
from coordinator.period_end import PeriodTimes, close_applied, end_period, end_run, period_lost, restart_period
from coordinator.period_start import (
    begin_period,
    forecast_awaited,
    on_interaction,
    refresh_wells,
    start_rounds,
    wells_to_query,
)
from coordinator.permit_requests import decide_permit_requests, unarrived_permit_requests
from coordinator.queries import query_interaction, query_permit_check
from coordinator.registry import make_algorithm
from coordinator.rounds import RoundClosed, close_round
from coordinator.state import CoordinatorState, new_state, notice
from grid.protocol import messages as m
from grid.protocol.checks import MessageChecks
from grid.protocol.outbox import Step
from grid.protocol.scenario import Scenario
from grid.runtime.bus import Bus, bus_connected, bus_link_losses
from grid.runtime.proc import StopFlag, write_stats

log = logging.getLogger("coordinator.cycle")

#: how long a gone aquifer is waited for (restart from its checkpoint) before the run ends [s]
AQUIFER_RETURN_S = 60.0
#: how long a lost router link is waited for before the next clock [s]
ROUTER_RETURN_S = 60.0
#: after the link came back, how long the agents' tokens may take to reappear [s]
RECONNECT_GRACE_S = 5.0
#: how long the permit requests that the period's plans announce are waited for [s]: they were
#: sent before the plans and are only handed over by another subscriber thread
PERMIT_REQUEST_WAIT_S = 1.0

#: what the bus callbacks queue: ("msg", key, payload, time) or ("live", key, alive, time)
Event = tuple[str, str, Any, float]


class Coordinator:
    """Drives the periods of one run over a :class:`Bus` (see the module doc)."""

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        run_id: str,
        algorithm: CoordinationAlgorithm | None = None,
        *,
        wait_for: tuple[str, ...] = ("aquifer",),
        query_interaction: bool = True,
        stats_file: str | None = None,
        periods: int | None = None,
    ) -> None:
        self.bus = bus
        algorithm = algorithm or make_algorithm(scenario.coordination.algorithm, scenario.coordination)
        self.state: CoordinatorState = new_state(scenario, run_id, algorithm, periods)
        #: PermitAuthority.decide (used directly in tests) asks the aquifer through this driver
        self.state.permits.check = self._permit_check
        self.wait_for = tuple(wait_for)
        self.query_interaction = query_interaction
        self.stats_file = stats_file
        self.events: queue.Queue[Event] = queue.Queue()
        self.checks = MessageChecks(scenario, run_id)
        self.dropped_invalid: collections.Counter[str] = collections.Counter()
        self.interaction_queries = 0
        self.started_wall_ns = time.time_ns()
        self.end_reason = ""
        #: periods in which the router link was lost, and how long the coordinator waited for it
        self.link_gaps: list[dict[str, Any]] = []
        #: the aquifer went away and did not come back within AQUIFER_RETURN_S
        self.aquifer_lost = False
        #: (period, seconds waited) for every period in which the aquifer was gone for a while
        self.aquifer_gaps: list[dict[str, Any]] = []
        #: when the current round's clock or Round went out (perf_counter) [s]
        self._round_t0 = time.perf_counter()

    # ------------------------------------------------------------------ transport
    def _on_sample(self, key: str, payload: bytes) -> None:
        self.events.put(("msg", key, payload, time.perf_counter()))

    def _on_live(self, key: str, alive: bool) -> None:
        self.events.put(("live", key, alive, time.perf_counter()))

    def attach(self) -> None:
        """Subscribe (plans, applied, aquifer state, liveliness) and declare our token."""
        k = self.state.keys
        for kx in subscriptions(k):
            self.bus.subscribe(kx, self._on_sample)
        self.bus.subscribe_liveliness(k.alive_all, self._on_live)
        self.bus.subscribe_liveliness(k.services_alive, self._on_live)
        self.bus.declare_token(k.service_alive("coord"))

    def _publish(self, step: Step[CoordinatorState]) -> None:
        """Publish a transition's messages in order (notices are logged as they go)."""
        for out in step.send:
            if isinstance(out.message, m.Notice):
                text = out.message.text
                log.warning(text) if out.message.level in ("warning", "error") else log.info(text)
            self.bus.publish(out.key, out.message)

    def _notice(self, period: int, text: str, level: m.NoticeLevel = "warning") -> None:
        self._publish(Step(self.state, (notice(self.state, period, text, level),)))

    def _link(self) -> Link:
        return Link(bus_connected(self.bus), bus_link_losses(self.bus))

    def _pump(self, timeout: float) -> None:
        """Handle events for up to ``timeout`` seconds (at least one wait)."""
        end = time.monotonic() + max(timeout, 0.0)
        first = True
        while first or time.monotonic() < end:
            first = False
            try:
                ev = self.events.get(timeout=max(0.0, min(0.05, end - time.monotonic())))
            except queue.Empty:
                continue
            self._handle(ev)
            # drain without blocking
            while True:
                try:
                    ev = self.events.get_nowait()
                except queue.Empty:
                    break
                self._handle(ev)
            self._publish(confirm_losses(self.state, self._link(), time.monotonic()))
            return
        self._publish(confirm_losses(self.state, self._link(), time.monotonic()))

    def _handle(self, ev: Event) -> None:
        """One event: a token to :func:`on_token`; a payload decoded, validated and received."""
        kind, key, value, t_recv = ev
        st = self.state
        if kind == "live":
            self._publish(on_token(st, key, value, self._link(), time.time_ns(), time.monotonic()))
            return
        step, dropped = take(st, self.checks, key, value, t_recv)
        self._publish(step)
        if dropped is not None:
            self.dropped_invalid[key] += 1

    # ------------------------------------------------------------------ queries to the aquifer
    def _permit_check(self, req: m.PermitCheck) -> m.PermitCheckReply | None:
        """Ask the aquifer to predict a permit's site (rule "predicted"; blocks for at most the
        aquifer deadline); None when no valid answer came (the authority then denies)."""
        return query_permit_check(self.bus, self.state, self.checks, self.dropped_invalid, req)

    def _query_interaction(self, quiet: bool = False) -> Interaction | None:
        """The aquifer's interaction coefficients of every well it knows (None: no valid answer)."""
        self.interaction_queries += 1
        raw = query_interaction(self.bus, self.state, self.checks, self.dropped_invalid)
        if raw is None and not quiet:
            self._notice(-1, "no interaction coefficients from the aquifer; interaction residuals are not reported")
        return raw

    # ------------------------------------------------------------------ start-up
    def wait_ready(self, stop: StopFlag) -> None:
        """Wait for the scenario's agents and the required services (bounded)."""
        st, mem = self.state, self.state.members
        deadline = time.monotonic() + st.scenario.coordination.startup_timeout_s
        t0 = time.monotonic()
        while time.monotonic() < deadline and not stop.is_set():
            if st.known <= mem.alive and set(self.wait_for) <= mem.services:
                break
            self._pump(0.1)
        missing_agents = sorted(st.known - mem.alive)
        missing_services = sorted(set(self.wait_for) - mem.services)
        log.info("ready after %.2f s: %d/%d agents", time.monotonic() - t0, len(mem.alive), len(st.known))
        if missing_agents or missing_services:
            self._notice(-1, "start-up timeout: not alive: " + ", ".join(missing_agents + missing_services))
        if self.query_interaction and "aquifer" in mem.services:
            self._publish(on_interaction(st, self._query_interaction()))

    # ------------------------------------------------------------------ the cycle
    def run(self, stop: StopFlag) -> dict[str, Any]:
        st = self.state
        self.wait_ready(stop)
        try:
            for k in range(st.periods_total):
                if stop.is_set():
                    self.end_reason = "stopped"
                    break
                self._await_link(k, stop)
                agents = sorted(st.members.alive & st.known)
                if not agents:
                    self.end_reason = "no agents left"
                    self._notice(k, f"no agents alive at period {k}; ending the run", "error")
                    break
                self.run_period(k, agents, stop)
                if stop.is_set() and st.ledger.periods_completed <= k:
                    self.end_reason = "stopped"
                    break
                if self.aquifer_lost:
                    self.end_reason = f"aquifer lost in period {k}"
                    self._notice(k, f"the aquifer did not come back within {AQUIFER_RETURN_S:.0f} s; ending", "error")
                    break
            else:
                self.end_reason = "done"
        finally:
            self._publish(decide_permit_requests(st, self._permit_check))  # every request is answered
            self._publish(end_run(st, self.end_reason))
            write_stats(self.stats_file, self.stats())
        return self.stats()

    def _await_link(self, k: int, stop: StopFlag) -> None:
        """Before a clock: if the router link is down, wait for it (bounded), then for the agents'
        tokens to come back (a grace period)."""
        mem = self.state.members
        if bus_connected(self.bus) and not mem.link_gone and bus_link_losses(self.bus) == mem.losses_handled:
            return
        t0 = time.monotonic()
        while not bus_connected(self.bus) and not stop.is_set() and time.monotonic() - t0 < ROUTER_RETURN_S:
            self._pump(0.1)
        t1 = time.monotonic()
        while mem.link_gone - mem.alive and not stop.is_set() and time.monotonic() - t1 < RECONNECT_GRACE_S:
            self._pump(0.1)
        back = sorted(mem.link_gone & mem.alive)
        waited_s = time.monotonic() - t0
        self.link_gaps.append(dict(period=k, waited_s=round(waited_s, 3), back=back, connected=bus_connected(self.bus)))
        self._publish(link_restored(self.state, k, bus_link_losses(self.bus), waited_s, time.time_ns()))

    def run_period(self, k: int, agents: list[str], stop: StopFlag, *, again: bool = False) -> None:
        """One period: begin (wells, clock) -> rounds -> decision -> applied -> aquifer -> record."""
        st = self.state
        t_period = time.perf_counter()
        losses = bus_link_losses(self.bus)
        self._begin_period(k, agents)
        decided = self._rounds(stop)
        if not again and decided.missing and bus_link_losses(self.bus) != losses and not stop.is_set():
            # the router went away before the decision: nobody applied period k, so it starts again
            self._publish(period_lost(st, k))
            self._await_link(k, stop)
            self._publish(restart_period(st, k))
            self.run_period(k, sorted(st.members.alive & st.known) or agents, stop, again=True)
            return
        self._await_permit_requests(stop)
        self._publish(decide_permit_requests(st, self._permit_check))  # in a fixed order, not as they came
        self._publish(decide_period(st))
        t_decision = time.perf_counter()
        self._wait_applied(k, [a for a in agents if a not in decided.missing], stop)
        self._publish(close_applied(st))
        t_applied = time.perf_counter()
        aquifer_ok = self._wait_aquifer(k, stop)
        t_end = time.perf_counter()
        times = PeriodTimes.between(t_period, t_decision, t_applied, t_end)
        self._publish(end_period(st, times, aquifer_ok, stopped=stop.is_set()))
        log.info(
            "period %d/%d: %d agents, %d rounds, %.0f ms%s",
            k + 1,
            st.periods_total,
            len(agents),
            decided.rounds_used,
            (t_end - t_period) * 1000.0,
            f", missing {sorted(decided.missing)}" if decided.missing else "",
        )
        write_stats(self.stats_file, self.stats())

    # -- the phases of a period
    def _begin_period(self, k: int, agents: list[str]) -> None:
        """The clock goes out; the built wells and the field's forecast make the coupling set
        while the agents solve their first plans; the algorithm starts the period."""
        st = self.state
        self._publish(begin_period(st, k, agents))
        self._round_t0 = time.perf_counter()
        active = wells_to_query(st, k)
        if active is not None and self.query_interaction and "aquifer" in st.members.services:
            raw = None
            for attempt in range(3):
                raw = self._query_interaction(quiet=bool(active) and attempt < 2)
                if raw is not None and set(active) <= set(raw.well_ids):
                    break
                self._pump(0.2)  # the aquifer may not have added the newest doublet yet
            self._publish(on_interaction(st, raw, active))
        self._publish(refresh_wells(st))
        use_forecast = forecast_awaited(st)
        if use_forecast:  # wait (aquifer deadline) for the field's forecast of period k
            deadline = time.perf_counter() + st.scenario.coordination.aquifer_deadline_ms / 1000.0
            while k not in st.inbox.forecasts and time.perf_counter() < deadline and "aquifer" in st.members.services:
                self._pump(0.02)
        self._publish(start_rounds(st, use_forecast))

    def _rounds(self, stop: StopFlag) -> Decided:
        """Collect each round under its deadline and close it, until the period is decided."""
        p = self.state.period
        assert p is not None
        while p.decided is None:
            self._collect_round(stop)
            closed = RoundClosed(self._round_t0, time.perf_counter(), stop.is_set())
            self._publish(close_round(self.state, closed))
            if p.decided is None:  # another round went out
                self._round_t0 = time.perf_counter()
        return p.decided

    def _collect_round(self, stop: StopFlag) -> None:
        """Wait until every expected agent still alive answered the round, or its deadline passed."""
        st = self.state
        p = st.period
        assert p is not None
        deadline = self._round_t0 + st.scenario.coordination.round_deadline_ms / 1000.0
        while not stop.is_set():
            got = st.inbox.plans.get((p.period, p.round), {})
            waiting = [a for a in p.agents if a not in got and a in st.members.alive]
            now = time.perf_counter()
            if not waiting:
                break
            if now >= deadline:
                # the plans already queued count: a blocking wait before the round (the interaction
                # query of new wells) must not make every agent missing
                self._pump(0.0)
                break
            self._pump(min(deadline - now, 0.05))

    def _await_permit_requests(self, stop: StopFlag) -> None:
        """Wait (at most :data:`PERMIT_REQUEST_WAIT_S`) for the permit requests that the period's
        first plans announce; one that did not come is not waited for again."""
        st = self.state
        deadline = time.perf_counter() + PERMIT_REQUEST_WAIT_S
        while (missing := unarrived_permit_requests(st)) and time.perf_counter() < deadline and not stop.is_set():
            self._pump(0.01)
        if missing:
            log.warning("permit requests announced but not received: %s", missing)
            st.permit_requests_missed.update(missing)

    def _wait_applied(self, k: int, expect: list[str], stop: StopFlag) -> None:
        """Wait (applied deadline) for the agents' ``Applied`` of period k."""
        st = self.state
        deadline = time.perf_counter() + st.scenario.coordination.applied_deadline_ms / 1000.0
        while not stop.is_set():
            got = st.inbox.applied.get(k, {})
            if all(a in got or a not in st.members.alive for a in expect) or time.perf_counter() >= deadline:
                break
            self._pump(0.05)

    def _wait_aquifer(self, k: int, stop: StopFlag) -> bool:
        """Wait (aquifer deadline) for the aquifer's state of period k; True when it came."""
        st, mem = self.state, self.state.members
        wait_s = st.scenario.coordination.aquifer_deadline_ms / 1000.0
        deadline = time.perf_counter() + wait_s
        gone_at: float | None = None
        was_gone = False
        t0 = time.perf_counter()
        while not stop.is_set() and k not in st.inbox.aquifer:
            now = time.perf_counter()
            if "aquifer" not in mem.services:
                if not (mem.aquifer_seen and "aquifer" in self.wait_for):
                    break
                # gone: the launcher restarts it from its checkpoint; wait (bounded) for it
                gone_at, was_gone = gone_at or now, True
                if now - gone_at > AQUIFER_RETURN_S:
                    self.aquifer_lost = True
                    break
            elif gone_at is not None:  # back: a full deadline for the period it missed
                gone_at, deadline = None, now + wait_s
            elif now >= deadline:
                break
            self._pump(0.05)
        ok = k in st.inbox.aquifer
        if was_gone:
            self.aquifer_gaps.append(dict(period=k, waited_s=round(time.perf_counter() - t0, 3), state=ok))
        if not ok and "aquifer" in self.wait_for:
            log.warning("no aquifer state for period %d", k)
        return ok

    # ------------------------------------------------------------------ figures
    def stats(self) -> dict[str, Any]:
        """The coordinator's stats file (the launcher's ``summary.json`` reads it)."""
        st = self.state
        if self.end_reason:
            self._publish(confirm_losses(st, self._link(), time.monotonic(), final=True))
        cm = st.coupling
        return dict(
            process="coordinator",
            run_id=st.run_id,
            algorithm=st.algorithm.name,
            periods_total=st.periods_total,
            periods_completed=st.ledger.periods_completed,
            end_reason=self.end_reason,
            published=dict(self.bus.published),
            dropped_invalid=dict(self.dropped_invalid),
            dropped_by_reason=self.checks.counts(self.bus),
            lost_agents=list(st.members.lost),
            periods=period_figures(st),
            interaction_wells=len(cm.interaction.well_ids) if cm.interaction else 0,
            permits=st.permits.counts(),
            permit_requests_missed=sorted(f"{a}#{no}" for a, no in st.permit_requests_missed),
            wells=[dataclasses.asdict(w) for w in st.permits.wells],
            interaction_queries=self.interaction_queries,
            aquifer_gaps=list(self.aquifer_gaps),
            link_gaps=list(self.link_gaps),
            local_plans_ignored=dict(st.inbox.local_plans),
            model_correction=dict(factors=dict(cm.correction.factors), offsets_k=dict(cm.correction.offsets)),
            outcome=outcome(st),
        )
