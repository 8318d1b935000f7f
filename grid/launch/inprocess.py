"""A whole grid in one process, without Zenoh: the same transitions the processes run.

What you do with it: run a scenario's buildings, coordinator and aquifer in
one Python process, to test or study what they decide without starting a
router and a dozen processes, or to measure how much of a run is the logic
itself (``python benchmarks/grid_run.py --inprocess``).

:class:`InProcessGrid` holds each role's state (a building's
:class:`~agents.building_state.BuildingState`, the coordinator's
:class:`~coordinator.state.CoordinatorState`, the aquifer service's
:class:`~aquifer.service_state.ServiceState`) and calls their transitions
(:mod:`agents.building_step`, the coordinator's period modules,
:mod:`aquifer.service_inputs` and :mod:`aquifer.period_end`) in the order the
process drivers call them (docs/architecture.md). Every message a transition
sends is encoded and decoded on its way, as on the bus, and delivered to the
roles whose subscriptions match its key; everything sent is kept in
``sent``, in order, as a recorder would log it.

The coordinator, as its process does, reads what came in only at the points
of its period where it waits (before each round closes, after the decision,
after the aquifer's step): a permit granted in period k enters the coupling
set at period k + 1, as in a process run. Buildings and the aquifer take each
message at once. There are no deadlines: every building answers every round,
every ``Applied`` comes, the aquifer steps each period; nothing is late or
lost. So an in-process run is a process run on a machine that is never slow.

:func:`coordinated_period` is the smaller piece: one period of a coordination
algorithm over :class:`agents.period_building.PeriodBuilding` (an MPC and a
store on a given demand series, without wells, adoption or permits), for
coordination studies and tests.

This module and the launcher are the two places that compose the roles; it
is the one module of ``grid`` that imports ``agents``, ``coordinator`` and
``aquifer`` (the import-linter contract names it).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from agents.building_inbox import BuildingInbox, own_part
from agents.building_models import BuildingModels, select_model
from agents.building_state import BuildingSetup, BuildingState, initial_state
from agents.building_step import (
    answer_clock,
    clock_for_us,
    on_decision,
    on_permit_reply,
    on_round,
    on_wells,
    start_period,
)
from agents.period_building import PeriodBuilding
from aquifer.period_end import period_end, period_forecast, period_inputs, step_model
from aquifer.scenario_model import make_model
from aquifer.service_inputs import on_coordinator, on_sample, ready
from aquifer.service_inputs import subscriptions as aquifer_subscriptions
from aquifer.service_queries import check_permit, interaction_reply
from aquifer.service_state import ServiceState
from aquifer.service_state import new_state as new_aquifer_state
from coordinator.algorithm import CoordinationAlgorithm, CouplingLimits, Interaction, RoundRequest
from coordinator.arrays import PeriodRun, period_context, run_period
from coordinator.decision import decide_period
from coordinator.inbox import subscriptions as coordinator_subscriptions
from coordinator.inbox import take
from coordinator.membership import Link, on_token
from coordinator.period_end import PeriodTimes, close_applied, end_period, end_run
from coordinator.period_start import (
    begin_period,
    forecast_awaited,
    on_interaction,
    refresh_wells,
    start_rounds,
    wells_to_query,
)
from coordinator.permit_requests import decide_permit_requests
from coordinator.registry import make_algorithm
from coordinator.rounds import RoundClosed, close_round
from coordinator.state import CoordinatorState
from coordinator.state import new_state as new_coordinator_state
from grid.protocol import messages as m
from grid.protocol.checks import MessageChecks
from grid.protocol.outbox import Outgoing, Step
from grid.protocol.scenario import Scenario
from grid.record.trace import Trace, add_message
from grid.runtime.bus import key_matches

log = logging.getLogger("grid.launch.inprocess")

__all__ = ["InProcessGrid", "coordinated_period"]


@dataclass
class _Building:
    """One building's part of the grid: what it is for the run, its state and its compiled models."""

    setup: BuildingSetup
    state: BuildingState
    models: BuildingModels
    inbox: BuildingInbox

    def take(self, key: str, payload: bytes) -> tuple[Outgoing, ...]:
        """One sample, as ``BuildingAgent.handle`` takes it (no message is ever late here)."""
        decoded = self.inbox.decoded(key, payload)
        msg = None if decoded is None else own_part(self.setup.building_id, decoded)
        if msg is None:
            return ()
        su, md = self.setup, self.models
        if isinstance(msg, m.BuildingWells):
            return self._took(on_wells(su, self.state, msg))
        if isinstance(msg, m.PermitReply):
            return self._took(on_permit_reply(su, self.state, msg))
        if isinstance(msg, m.Clock):
            if not clock_for_us(su, self.state, msg):
                return ()
            first = self._took(start_period(su, self.state, md, msg.period))
            return first + self._took(answer_clock(su, self.state, md, msg))
        if isinstance(msg, m.BuildingRound):
            return self._took(on_round(su, self.state, md, msg, msg.wall_time_ns))
        if isinstance(msg, m.BuildingDecision):
            return self._took(on_decision(su, self.state, md, msg))
        return ()

    def _took(self, step: Step[BuildingState]) -> tuple[Outgoing, ...]:
        self.state = step.state
        return step.send


def _building(scenario: Scenario, building_id: str, run_id: str) -> _Building:
    setup = BuildingSetup.of(scenario, building_id, run_id)
    models = BuildingModels(None)
    state = select_model(setup, initial_state(setup), models, 0)
    return _Building(setup, state, models, BuildingInbox(setup, MessageChecks(scenario, run_id)))


@dataclass
class InProcessGrid:
    """A scenario's grid in one process; :meth:`run` plays its periods (see the module doc).

    ``algorithm``: a coordination algorithm instead of the scenario's
    (``coordinator.registry.make_algorithm``); ``periods``: fewer periods than
    the scenario's.
    """

    scenario: Scenario
    run_id: str = "inprocess"
    algorithm: CoordinationAlgorithm | None = None
    periods: int | None = None
    #: every message sent, in the order it was sent
    sent: list[Outgoing] = field(default_factory=list)
    #: messages dropped by the coordinator's checks, per key (none are expected)
    dropped_invalid: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        sc = self.scenario
        algorithm = self.algorithm or make_algorithm(sc.coordination.algorithm, sc.coordination)
        self.coordinator: CoordinatorState = new_coordinator_state(sc, self.run_id, algorithm, self.periods)
        self.coordinator.permits.check = self._permit_check
        self.coordinator_checks = MessageChecks(sc, self.run_id)
        self.buildings = {b: _building(sc, b, self.run_id) for b in sc.building_ids}
        self.aquifer: ServiceState = new_aquifer_state(sc, self.run_id, make_model(sc))
        self._check_flow: Any = None
        self._for_coordinator: deque[tuple[str, bytes]] = deque()
        self._routes: dict[str, tuple[bool, tuple[_Building, ...], bool]] = {}
        self.keys = self.coordinator.keys
        self.period_ms: list[float] = []
        self._join()

    # -- delivery
    def _join(self) -> None:
        """Every building's and the aquifer's token, as the coordinator sees them come up."""
        link, now_ns = Link(True, 0), time.time_ns()
        for b in sorted(self.buildings):
            self._send(on_token(self.coordinator, self.keys.alive(b), True, link, now_ns, 0.0))
        self._send(on_token(self.coordinator, self.keys.service_alive("aquifer"), True, link, now_ns, 0.0))
        self._send(on_coordinator(self.aquifer, True))

    def _send(self, step: Step[Any]) -> None:
        """Deliver a step's messages, and what they make the buildings and the aquifer send, in order."""
        queue: deque[Outgoing] = deque(step.send)
        while queue:
            out = queue.popleft()
            self.sent.append(out)
            payload = out.message.to_bytes()
            to_coordinator, buildings, to_aquifer = self._route(out.key)
            if to_coordinator:
                self._for_coordinator.append((out.key, payload))
            for b in buildings:
                queue.extend(b.take(out.key, payload))
            if to_aquifer:
                queue.extend(on_sample(self.aquifer, out.key, payload, time.perf_counter()).send)

    def _route(self, key: str) -> tuple[bool, tuple[_Building, ...], bool]:
        """Who subscribes to ``key``: the coordinator, which buildings, the aquifer (kept per key)."""
        route = self._routes.get(key)
        if route is None:
            route = (
                any(key_matches(kx, key) for kx in coordinator_subscriptions(self.keys)),
                tuple(b for b in self.buildings.values() if any(key_matches(kx, key) for kx in b.setup.subscriptions)),
                any(key_matches(kx, key) for kx in aquifer_subscriptions(self.keys)),
            )
            self._routes[key] = route
        return route

    def _pump(self) -> None:
        """The coordinator reads what has come in (``Coordinator._handle``), until nothing is left."""
        st = self.coordinator
        while self._for_coordinator:
            key, payload = self._for_coordinator.popleft()
            step, dropped = take(st, self.coordinator_checks, key, payload, time.perf_counter())
            self._send(step)
            if dropped is not None:
                self.dropped_invalid[key] = self.dropped_invalid.get(key, 0) + 1

    # -- the coordinator's queries to the aquifer, answered directly
    def _permit_check(self, req: m.PermitCheck) -> m.PermitCheckReply | None:
        reply, self._check_flow = check_permit(self.aquifer, req, self._check_flow)
        return reply

    def _interaction(self) -> Interaction:
        rep, _ = interaction_reply(self.aquifer)
        return Interaction.of_reply(rep)

    # -- the periods
    def run(self) -> InProcessGrid:
        """Every period of the run, then its ``RunEnd``; returns itself (``sent``, the states)."""
        st = self.coordinator
        self._send(on_interaction(st, self._interaction()))
        reason = "done"
        for k in range(st.periods_total):
            agents = sorted(st.members.alive & st.known)
            if not agents:
                reason = "no agents left"
                break
            self.run_period(k, agents)
        self._send(decide_permit_requests(st, self._permit_check))
        self._send(end_run(st, reason))
        return self

    def run_period(self, k: int, agents: list[str]) -> None:
        """Period k as ``Coordinator.run_period`` plays it: clock, rounds, decision, applied, aquifer."""
        st = self.coordinator
        t0 = time.perf_counter()
        self._send(begin_period(st, k, agents))
        active = wells_to_query(st, k)
        if active is not None:
            self._send(on_interaction(st, self._interaction(), active))
        self._send(refresh_wells(st))
        self._send(start_rounds(st, forecast_awaited(st)))
        p = st.period
        assert p is not None
        while p.decided is None:
            t_round = time.perf_counter()
            self._pump()
            self._send(close_round(st, RoundClosed(t_round, time.perf_counter())))
        self._send(decide_permit_requests(st, self._permit_check))
        self._send(decide_period(st))
        t_decision = time.perf_counter()
        self._pump()
        self._send(close_applied(st))
        t_applied = time.perf_counter()
        aquifer_ok = self._step_aquifer(k)
        self._pump()
        t_end = time.perf_counter()
        times = PeriodTimes.between(t0, t_decision, t_applied, t_end)
        self.period_ms.append(times.wall_ms)
        self._send(end_period(st, times, aquifer_ok))

    def _step_aquifer(self, k: int) -> bool:
        """The aquifer steps period k once it may (``AquiferService.run``); False if it may not."""
        aq = self.aquifer
        if aq.stepped + 1 != k or not ready(aq, k, time.perf_counter()):
            log.warning("the aquifer may not step period %d", k)
            return False
        inputs = period_inputs(aq, k)
        t0 = time.perf_counter()
        stepped = step_model(aq, k, inputs)
        self._send(period_end(aq, k, stepped, (time.perf_counter() - t0) * 1000.0))
        self._send(period_forecast(aq, k))
        return True

    # -- what the run gave
    def messages(self) -> list[m.Message]:
        """Every message sent, in order."""
        return [out.message for out in self.sent]

    def trace(self) -> Trace:
        """The run's messages as the KPIs read them (:mod:`grid.record.kpis`), as a log would give them."""
        trace = Trace()
        for out in self.sent:
            add_message(trace, out.message)
        return trace


def coordinated_period(
    algorithm: CoordinationAlgorithm,
    k: int,
    buildings: Sequence[PeriodBuilding],
    limits: CouplingLimits,
    interaction: Interaction | None,
    *,
    max_rounds: int = 10,
    apply: bool = True,
) -> PeriodRun:
    """Period k of ``algorithm`` over ``buildings``: round 0, the rounds it asks for, the decision.

    The buildings answer each round with their own MPC
    (:meth:`agents.period_building.PeriodBuilding.answer`), as a building
    process does over the bus; the algorithm runs as the coordinator runs it
    (:func:`coordinator.arrays.run_period`). With ``apply`` each building then
    applies its accepted first flow. Returns the decision and every round's plans.
    """
    ctx = period_context(
        tuple(b.agent_id for b in buildings),
        buildings[0].horizon,
        limits,
        interaction=interaction,
        period=k,
        max_rounds=max_rounds,
        applied_energy_gj={b.agent_id: b.applied for b in buildings},
    )

    def respond(request: RoundRequest, round_no: int) -> dict[str, m.Plan]:
        return {b.agent_id: b.answer(k, request, round_no) for b in buildings}

    run = run_period(algorithm, ctx, respond)
    if apply:
        for b in buildings:
            b.apply(k, run.decision.accepted_u_m3_per_h[b.agent_id])
    return run
