"""The coordinator's period cycle (docs/protocol.md), independent of the transport.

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
through liveliness tokens (``ates/<run>/agents/<id>/alive``): an agent whose
token disappears is *lost* (named with the period in the statistics and in
a ``Notice``) and is not waited for; an agent whose token (re)appears takes
part from the next clock. Every received payload is validated; invalid ones
are dropped, counted per key and logged.

Works on any :class:`grid.runtime.bus.Bus` (Zenoh, or the in-process hub in tests).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import queue
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coordinator.algorithm import (
    CoordinationAlgorithm,
    CouplingLimits,
    Interaction,
    PeriodContext,
    RoundRequest,
)
from coordinator.constraints import CouplingReport, HeldState, WellSet, held_energy_gj
from coordinator.correction import InteractionCorrection, model_disturbance_k
from coordinator.coupling import balance_residual_gj, interaction_residual_k, planned_disturbance_k
from coordinator.forecast import PredictionScores, baseline_energy, coupling_from_forecast, planned_flows
from coordinator.held import measured_shares, model_delta_t_k, update_held
from coordinator.period import Decided, PeriodRecord, accepted_moves, decide
from coordinator.period_coupling import CouplingCache
from coordinator.permits import PermitAuthority
from coordinator.registry import make_algorithm
from grid.errors import GridError, MessageError
from grid.protocol import messages as m
from grid.protocol import privacy
from grid.protocol.checks import MessageChecks
from grid.protocol.scenario import Scenario
from grid.runtime.bus import Bus, bus_connected, bus_link_losses
from grid.runtime.proc import StopFlag, write_stats

log = logging.getLogger("coordinator.cycle")

SENDER = "coordinator"

#: how long a gone aquifer is waited for (restart from its checkpoint) before the run ends [s]
AQUIFER_RETURN_S = 60.0
#: how long a lost router link is waited for before the next clock [s]
ROUTER_RETURN_S = 60.0
#: after the link came back, how long the agents' tokens may take to reappear [s]
RECONNECT_GRACE_S = 5.0
#: a vanished agent token counts as a loss after this long without a router link loss [s]
LOSS_CONFIRM_S = 1.0


@dataclass
class RoundFigures:
    round: int
    wall_ms: float
    max_solve_ms: float
    answered: list[str]
    missing: list[str]

    @property
    def overhead_ms(self) -> float | None:
        """Round wall time minus the slowest agent's solve time (complete rounds only)."""
        if self.missing or not self.answered:
            return None
        return max(0.0, self.wall_ms - self.max_solve_ms)

    def as_dict(self) -> dict[str, Any]:
        return dict(
            round=self.round,
            wall_ms=round(self.wall_ms, 3),
            max_solve_ms=round(self.max_solve_ms, 3),
            overhead_ms=None if self.overhead_ms is None else round(self.overhead_ms, 3),
            answered=self.answered,
            missing=self.missing,
        )


@dataclass
class _State:
    alive: set[str] = field(default_factory=set)
    services: set[str] = field(default_factory=set)
    lost: list[dict[str, Any]] = field(default_factory=list)
    plans: dict[tuple[int, int], dict[str, tuple[m.Plan, float]]] = field(
        default_factory=lambda: collections.defaultdict(dict)
    )
    last_plan: dict[str, m.Plan] = field(default_factory=dict)
    applied: dict[int, dict[str, m.Applied]] = field(default_factory=lambda: collections.defaultdict(dict))
    aquifer: dict[int, m.AquiferState] = field(default_factory=dict)
    #: the aquifer's forecast for planning period k (sent after the state of period k - 1)
    forecasts: dict[int, m.Forecast] = field(default_factory=dict)
    dropped_invalid: collections.Counter = field(default_factory=collections.Counter)
    stale: collections.Counter = field(default_factory=collections.Counter)
    #: plans made under local control (never an answer), per agent
    local_plans: collections.Counter = field(default_factory=collections.Counter)


class Coordinator:
    """Drives the periods of one run over a :class:`Bus`."""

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
        self.sc = scenario
        self.keys = m.Keys(run_id)
        self.run_id = run_id
        self.algorithm = algorithm or make_algorithm(scenario.coordination.algorithm, scenario.coordination)
        self.wait_for = tuple(wait_for)
        self.query_interaction = query_interaction
        self.stats_file = stats_file
        self.periods_total = periods or scenario.periods
        self.known = set(scenario.building_ids)
        #: each building its own round and decision (coord/round/<id>, coord/decision/<id>; docs/security.md)
        self.per_building_keys = scenario.security.per_building_keys
        #: the buildings of the period being coordinated (each gets its part of every round)
        self.round_agents: list[str] = []
        self.events: queue.Queue = queue.Queue()
        self.st = _State()
        self.period_records: list[PeriodRecord] = []
        #: the records as dicts, made once each (the stats file is written every period: converting
        #: every record again each time was half the coordinator's time in periods without rounds)
        self._period_dicts: list[dict[str, Any]] = []
        self._round_t0 = time.perf_counter()
        self.periods_completed = 0
        self.interaction: Interaction | None = None
        self.cumulative_net_energy_gj = 0.0
        #: per known agent, the applied B*u of every completed period (0 when none) [GJ]
        self.applied_energy: dict[str, list[float]] = {a: [] for a in sorted(self.known)}
        #: the accepted plans measured against the coupling constraints (both always on)
        self.report_cache = CouplingCache()
        self.total_stage_cost = 0.0
        self.loss_a: dict[str, float] = {}
        self.current_period = -1
        self.started_wall_ns = time.time_ns()
        self.end_reason = ""
        self.permits = PermitAuthority(scenario, check=self._permit_check)
        self.checks = MessageChecks(scenario, run_id)
        #: G of every well the aquifer knows (active or not yet built), and the active set of this period
        self.raw_interaction: Interaction | None = None
        self.active_well_ids: tuple[str, ...] = ()
        self.interaction_queries = 0
        self.correction = InteractionCorrection(limit_k=scenario.coordination.interaction_limit_k)
        #: the field's forecast in the coupling set (coordinator.forecast); its sensitivities and
        #: the period and wells they were made for
        self.forecast_on = scenario.coordination.forecast_periods > 0
        self._sensitivity: tuple[int, tuple[str, ...], np.ndarray] | None = None
        self.forecast_figures: dict[str, Any] = dict(used=0, missing=0, refreshed=0, static_columns=0)
        #: per agent, what its wells hold now from the measured flows and temperatures [GJ]
        self.held_now: dict[str, tuple[float, float]] = {}
        #: the last decision's accepted energies (the next period's baseline) [GJ]
        self.last_accepted_gj: dict[str, list[float]] = {}
        #: the plans the last Decision was made from (what the held shares read: never a plan of
        #: the current period that arrived early, nor a late one of an earlier period)
        self.decided_plans: dict[str, m.Plan] = {}
        #: per period, the prediction its Decision made (well -> steps 1..H) [K]
        self.predictions: dict[int, dict[str, list[float]]] = {}
        #: the predictions scored so far, and each AquiferState's disturbances by well
        self._scores: PredictionScores | None = None
        self._simulated: dict[int, dict[str, float]] = {}
        self._well_weeks_over = 0  # over the limit in the states read into _simulated
        #: agents whose tokens vanished while our router link was down (not lost)
        self.link_gone: set[str] = set()
        #: agent -> (period, wall time, monotonic time, link losses) of a vanished token, not yet confirmed
        self._pending_lost: dict[str, tuple[int, int, float, int]] = {}
        #: link losses already waited for (a newer one explains vanished tokens)
        self._losses_handled = 0
        #: periods in which the router link was lost, and how long the coordinator waited for it
        self.link_gaps: list[dict[str, Any]] = []
        self.aquifer_seen = False
        #: the aquifer went away and did not come back within AQUIFER_RETURN_S
        self.aquifer_lost = False
        #: (period, seconds waited) for every period in which the aquifer was gone for a while
        self.aquifer_gaps: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ transport
    def _on_sample(self, key: str, payload: bytes) -> None:
        self.events.put(("msg", key, payload, time.perf_counter()))

    def _on_live(self, key: str, alive: bool) -> None:
        self.events.put(("live", key, alive, time.perf_counter()))

    def attach(self) -> None:
        """Subscribe (plans, applied, aquifer state, liveliness) and declare our token."""
        k = self.keys
        for kx in (k.plan_all, k.applied_all, k.aquifer_state, k.aquifer_forecast, k.permit_request_all):
            self.bus.subscribe(kx, self._on_sample)
        self.bus.subscribe_liveliness(k.alive_all, self._on_live)
        self.bus.subscribe_liveliness(k.services_alive, self._on_live)
        self.bus.declare_token(k.service_alive("coord"))

    def _envelope(self, period: int) -> dict[str, Any]:
        return dict(sender=SENDER, run_id=self.run_id, period=period, sim_time_h=max(period, 0) * self.sc.period_h)

    def _notice(self, period: int, text: str, level: m.NoticeLevel = "warning") -> None:
        log.warning(text) if level in ("warning", "error") else log.info(text)
        self.bus.publish(self.keys.notice(SENDER), m.Notice(**self._envelope(period), level=level, text=text[:1024]))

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
            self._confirm_losses()
            return
        self._confirm_losses()

    def _handle(self, ev: tuple) -> None:
        kind, key, value, t_recv = ev
        if kind == "live":
            self._handle_live(key, value)
            return
        try:
            msg = m.decode_on_key(key, value, self.run_id)
            if isinstance(msg, (m.Plan, m.Applied, m.PermitRequest)) and key.split("/")[-2] != msg.agent_id:
                raise MessageError(f"agent_id {msg.agent_id!r} does not match the key")
        except MessageError as exc:
            self.st.dropped_invalid[key] += 1
            self.checks.count_invalid(exc)
            log.warning("dropped invalid message on %s: %s", key, exc)
            if m.expected_type(key) == "PermitRequest":
                self._deny_unreadable(key, str(exc))
            return
        why = self.checks.reason(
            key, msg, doublets=self.permits.doublets_of(msg.agent_id) if isinstance(msg, (m.Plan, m.Applied)) else None
        )
        if why:  # grid.protocol.checks: sender, run, period, bounds, horizon
            self.st.dropped_invalid[key] += 1
            self.checks.drop(key, why, SENDER)
            if isinstance(msg, m.PermitRequest):
                self._deny_unreadable(key, why)
            return
        if isinstance(msg, m.Plan):
            if msg.local_only:  # planned without a coordinator: never counted as coordinated
                self.st.local_plans[msg.agent_id] += 1
                return
            self.st.plans[(msg.period, msg.round)][msg.agent_id] = (msg, t_recv)
            self.st.last_plan[msg.agent_id] = msg
        elif isinstance(msg, m.Applied):
            self.st.applied[msg.period][msg.agent_id] = msg
        elif isinstance(msg, m.AquiferState):
            self.st.aquifer[msg.period] = msg
        elif isinstance(msg, m.Forecast):
            self.st.forecasts[msg.period] = msg
        elif isinstance(msg, m.PermitRequest):
            k = max(self.current_period, 0)
            reply = self.permits.decide(msg, self._envelope(k), period=k)
            self.bus.publish(self.keys.permit_reply(msg.agent_id), reply)
            self._permit_notice(reply)

    def _confirm_losses(self, final: bool = False) -> None:
        """Agents whose tokens vanished: lost, or gone with our router link (see :meth:`_handle_live`)."""
        for agent, (period, wall_ns, t, losses) in list(self._pending_lost.items()):
            if bus_link_losses(self.bus) != losses or not bus_connected(self.bus):
                self.link_gone.add(agent)
            elif final or time.monotonic() - t >= LOSS_CONFIRM_S:
                self.st.lost.append(dict(agent=agent, period=period, wall_time_ns=wall_ns))
                self._notice(
                    period, f"agent {agent} lost (liveliness token gone) in period {period}; the run goes on without it"
                )
            else:
                continue
            del self._pending_lost[agent]

    def _deny_unreadable(self, key: str, reason: str) -> None:
        """A permit request that failed validation still gets an answer (a denial with the reason)."""
        agent = key.split("/")[-2]
        try:
            reply = self.permits.deny_invalid(agent, reason, self._envelope(max(self.current_period, 0)))
        except (MessageError, ValueError):  # not even a usable id in the key: counted as dropped only
            return
        self.bus.publish(self.keys.permit_reply(agent), reply)
        self._permit_notice(reply)

    def _permit_notice(self, reply: m.PermitReply) -> None:
        if reply.granted and reply.warm_xy_m is not None and reply.cold_xy_m is not None:
            text = (
                f"permit granted to {reply.agent_id}: doublet {reply.warm_well_id} / {reply.cold_well_id} at "
                f"({reply.warm_xy_m[0]:.0f}, {reply.warm_xy_m[1]:.0f}) / ({reply.cold_xy_m[0]:.0f}, "
                f"{reply.cold_xy_m[1]:.0f}) m, R_th {reply.thermal_radius_m:.0f} m, pumps from period "
                f"{reply.active_from_period} (site {reply.sites_tried} tried)"
            )
        else:
            text = f"permit denied to {reply.agent_id} (request {reply.request_no}): {reply.reason}"
        self._notice(max(self.current_period, 0), text, "info")

    def _handle_live(self, key: str, alive: bool) -> None:
        parts = key.split("/")
        if len(parts) == 5 and parts[2] == "agents":
            agent = parts[3]
            if agent not in self.known:
                log.warning("ignoring unknown agent %s (not in scenario %s)", agent, self.sc.name)
                return
            if alive:
                if agent not in self.st.alive:
                    log.info("agent %s is alive", agent)
                    if any(x["agent"] == agent for x in self.st.lost):
                        self._notice(
                            self.current_period, f"agent {agent} is back; it rejoins at the next clock", "info"
                        )
                self.st.alive.add(agent)
            elif agent in self.st.alive:
                self.st.alive.discard(agent)
                if not bus_connected(self.bus) or bus_link_losses(self.bus) > self._losses_handled:
                    # our own router link is (or was just) down: the token vanished with it
                    self.link_gone.add(agent)
                    return
                if self.current_period >= 0 and self.periods_completed < self.periods_total:
                    # confirmed after LOSS_CONFIRM_S unless our own router link turns out to be lost
                    # meanwhile (a router failure takes every token with it)
                    self._pending_lost[agent] = (
                        self.current_period,
                        time.time_ns(),
                        time.monotonic(),
                        bus_link_losses(self.bus),
                    )
        elif len(parts) == 4:  # ates/<run>/<service>/alive
            service = parts[2]
            if service in ("agents", "coord"):
                return
            if alive:
                if service == "aquifer" and self.aquifer_seen and service not in self.st.services:
                    log.info("the aquifer is back")
                self.aquifer_seen = self.aquifer_seen or service == "aquifer"
                self.st.services.add(service)
            else:
                self.st.services.discard(service)
                if self.current_period >= 0:
                    log.warning("service %s is gone", service)

    # ------------------------------------------------------------------ start-up
    def wait_ready(self, stop: StopFlag) -> None:
        """Wait for the scenario's agents and the required services (bounded)."""
        deadline = time.monotonic() + self.sc.coordination.startup_timeout_s
        t0 = time.monotonic()
        while time.monotonic() < deadline and not stop.is_set():
            if self.known <= self.st.alive and set(self.wait_for) <= self.st.services:
                break
            self._pump(0.1)
        missing_agents = sorted(self.known - self.st.alive)
        missing_services = sorted(set(self.wait_for) - self.st.services)
        log.info("ready after %.2f s: %d/%d agents", time.monotonic() - t0, len(self.st.alive), len(self.known))
        if missing_agents or missing_services:
            self._notice(-1, "start-up timeout: not alive: " + ", ".join(missing_agents + missing_services))
        if self.query_interaction and "aquifer" in self.st.services:
            self.raw_interaction = self._query_interaction()
            self.interaction = self.raw_interaction

    def _refresh_wells(self, k: int, agents: list[str]) -> None:
        """At the period boundary: wells built by now join the coupling set (G re-queried when the
        set changed), and the model correction learns from the last simulated field."""
        active = tuple(w.well_id for w in self.permits.active_wells(k))
        if active != self.active_well_ids and self.query_interaction and "aquifer" in self.st.services:
            for attempt in range(3):
                raw = self._query_interaction(quiet=bool(active) and attempt < 2)
                if raw is not None and set(active) <= set(raw.well_ids):
                    break
                self._pump(0.2)  # the aquifer may not have added the newest doublet yet
            self.raw_interaction = raw
            self.active_well_ids = active
        it = self.raw_interaction
        if it is None:
            self.interaction = None
            return
        built = set(self.active_well_ids)
        keep = [i for i, w in enumerate(it.well_ids) if w in built]
        if not keep:
            self.interaction = None
            return
        sub = Interaction(
            tuple(it.well_ids[i] for i in keep),
            tuple(it.building_ids[i] for i in keep),
            tuple(it.kinds[i] for i in keep),
            np.asarray(it.g_k_per_gj)[np.ix_(keep, keep)],
        )
        if self.forecast_on:  # the field's forecast takes the place of the correction (_use_forecast)
            self.interaction = sub
            return
        state = self.st.aquifer.get(k - 1)
        if state is not None and state.disturbance_from_field and self.loss_a:
            lim = self.limits()
            ws = WellSet.from_interaction(
                sub.well_ids, sub.building_ids, sub.kinds, sub.g_k_per_gj, [a for a in agents if a in self.loss_a]
            )
            modelled = model_disturbance_k(ws, self.applied_energy, self.loss_a, lim.warm_share, lim.cold_share)
            self.correction.update(modelled, {w.well_id: w.disturbance_k for w in state.wells})
        self.interaction = self.correction.apply(sub)

    def _permit_check(self, req: m.PermitCheck) -> m.PermitCheckReply | None:
        """Ask the aquifer to predict a permit's site (rule "predicted"; blocks for at most the
        aquifer deadline); None when no valid answer came (the authority then denies)."""
        if "aquifer" not in self.st.services:
            log.warning("permit check of %s: the aquifer is not there", req.agent_id)
            return None
        key = self.keys.aquifer_permit_check
        try:
            replies = self.bus.query(
                key, payload=req.to_bytes(), timeout_s=self.sc.coordination.aquifer_deadline_ms / 1000.0
            )
        except Exception as exc:  # each Bus raises its own errors; a failed query is answered as no reply
            log.warning("permit check query failed: %s", exc)
            replies = []
        for rkey, payload in replies:
            try:
                rep = m.decode_on_key(rkey, payload, self.run_id)
                if not isinstance(rep, m.PermitCheckReply):
                    raise MessageError(f"{rep.TYPE} on the permit check queryable")
                why = self.checks.reason(rkey, rep)
                if why:
                    raise MessageError(why)
                if (rep.agent_id, rep.request_no) != (req.agent_id, req.request_no):
                    raise MessageError(f"a reply for {rep.agent_id} request {rep.request_no}")
            except MessageError as exc:
                self.st.dropped_invalid[rkey] += 1
                log.warning("invalid permit check reply: %s", exc)
                continue
            return rep
        return None

    def _query_interaction(self, quiet: bool = False) -> Interaction | None:
        self.interaction_queries += 1
        t0 = time.monotonic()
        try:
            replies = self.bus.query(
                self.keys.aquifer_interaction, timeout_s=self.sc.coordination.aquifer_deadline_ms / 1000.0
            )
        except Exception as exc:  # each Bus raises its own errors; a failed query is answered as no reply
            log.warning("interaction query failed: %s", exc)
            replies = []
        for key, payload in replies:
            try:
                rep = m.decode(payload, expected=m.InteractionReply)
                if not isinstance(rep, m.InteractionReply):
                    raise MessageError(f"{rep.TYPE} on the interaction queryable")
                why = self.checks.reason(key, rep)
                if why:
                    raise MessageError(why)
            except MessageError as exc:
                self.st.dropped_invalid[key] += 1
                log.warning("invalid interaction reply: %s", exc)
                continue
            log.info("interaction coefficients for %d wells in %.2f s", len(rep.well_ids), time.monotonic() - t0)
            return Interaction(tuple(rep.well_ids), tuple(rep.building_ids), tuple(rep.kinds), rep.g_dense_k_per_gj())
        if not quiet:
            self._notice(-1, "no interaction coefficients from the aquifer; interaction residuals are not reported")
        return None

    # ------------------------------------------------------------------ the cycle
    def run(self, stop: StopFlag) -> dict[str, Any]:
        self.wait_ready(stop)
        try:
            for k in range(self.periods_total):
                if stop.is_set():
                    self.end_reason = "stopped"
                    break
                self._await_link(k, stop)
                agents = sorted(self.st.alive & self.known)
                if not agents:
                    self.end_reason = "no agents left"
                    self._notice(k, f"no agents alive at period {k}; ending the run", "error")
                    break
                self.run_period(k, agents, stop)
                if stop.is_set() and self.periods_completed <= k:
                    self.end_reason = "stopped"
                    break
                if self.aquifer_lost:
                    self.end_reason = f"aquifer lost in period {k}"
                    self._notice(k, f"the aquifer did not come back within {AQUIFER_RETURN_S:.0f} s; ending", "error")
                    break
            else:
                self.end_reason = "done"
        finally:
            end = m.RunEnd(
                **self._envelope(self.periods_completed),
                periods_completed=self.periods_completed,
                reason=self.end_reason or "stopped",
            )
            self.bus.publish(self.keys.run_end, end)
            write_stats(self.stats_file, self.stats())
        return self.stats()

    def _await_link(self, k: int, stop: StopFlag) -> None:
        """Before a clock: if the router link is down, wait for it (bounded), then for the agents'
        tokens to come back (a grace period)."""
        if bus_connected(self.bus) and not self.link_gone and bus_link_losses(self.bus) == self._losses_handled:
            return
        t0 = time.monotonic()
        while not bus_connected(self.bus) and not stop.is_set() and time.monotonic() - t0 < ROUTER_RETURN_S:
            self._pump(0.1)
        t1 = time.monotonic()
        while self.link_gone - self.st.alive and not stop.is_set() and time.monotonic() - t1 < RECONNECT_GRACE_S:
            self._pump(0.1)
        back = sorted(self.link_gone & self.st.alive)
        self.link_gaps.append(
            dict(period=k, waited_s=round(time.monotonic() - t0, 3), back=back, connected=bus_connected(self.bus))
        )
        for agent in sorted(self.link_gone - self.st.alive):  # gone for real
            self.st.lost.append(dict(agent=agent, period=k, wall_time_ns=time.time_ns()))
        self.link_gone.clear()
        self._losses_handled = bus_link_losses(self.bus)
        self._notice(k, f"router link back after {time.monotonic() - t0:.1f} s; agents back: {', '.join(back)}", "info")

    def limits(self) -> CouplingLimits:
        """The scenario's coupling limits (held-energy shares from the injection temperatures)."""
        return CouplingLimits.from_scenario(self.sc.coordination, self.sc.aquifer)

    def _ctx(self, k: int, agents: list[str], held: HeldState | None) -> PeriodContext:
        c = self.sc.coordination
        return PeriodContext(
            period=k,
            sim_time_h=k * self.sc.period_h,
            period_h=self.sc.period_h,
            horizon=self.sc.horizon,
            agents=tuple(agents),
            max_rounds=c.max_rounds,
            limits=self.limits(),
            interaction=self.interaction,
            aquifer=self.st.aquifer.get(k - 1),
            cumulative_net_energy_gj=self.cumulative_net_energy_gj,
            applied_energy_gj={a: list(v) for a, v in self.applied_energy.items()},
            held=held,
        )

    def _held_state(self, k: int, agents: list[str]) -> HeldState | None:
        """Held energies and shares from measured temperatures (coordinator.held), or None
        (``coordination.held_from_measurements`` off)."""
        if not self.sc.coordination.held_from_measurements:
            return None
        a_sc = self.sc.aquifer
        state = self.st.aquifer.get(k - 1)
        shares = {}
        for a in agents:
            plan = self.decided_plans.get(a)
            dt = model_delta_t_k(plan, self.sc.period_h) if plan is not None else None
            if dt is None:
                continue
            mine = [w for w in state.wells if w.building_id == a] if state is not None else []
            shares[a] = measured_shares(
                dt, mine, a_sc.warm_injection_temp_c, a_sc.cold_injection_temp_c, a_sc.ambient_temp_c
            )
        return HeldState({a: self.held_now[a] for a in agents if a in self.held_now}, shares)

    def _evaluate(
        self, ctx: PeriodContext, plans: dict[str, m.Plan], energy: dict[str, list[float]]
    ) -> CouplingReport | None:
        """The accepted plans against both coupling constraints (whatever the algorithm enforces)."""
        for a in ctx.agents:
            loss_a = plans[a].loss_a
            if loss_a is not None:
                self.loss_a[a] = loss_a
        if any(a not in self.loss_a for a in ctx.agents):
            return None  # plans without a storage model (none seen yet for some agent)
        lim = dataclasses.replace(ctx.limits, interaction=True, balance=True)
        try:
            cs = self.report_cache.for_period(dataclasses.replace(ctx, limits=lim))
            cs.set_period(ctx.period, self.loss_a, ctx.applied_energy_gj, ctx.held)
            return cs.evaluate(energy)
        except GridError as exc:
            log.warning("period %d: coupling figures not available: %s", ctx.period, exc)
            return None

    def _collect(self, k: int, r: int, expected: list[str], t0: float, stop: StopFlag) -> RoundFigures:
        deadline = t0 + self.sc.coordination.round_deadline_ms / 1000.0
        while not stop.is_set():
            got = self.st.plans.get((k, r), {})
            waiting = [a for a in expected if a not in got and a in self.st.alive]
            now = time.perf_counter()
            if not waiting:
                break
            if now >= deadline:
                # the plans already queued count: a blocking wait before the round (the interaction
                # query of new wells) must not make every agent missing
                self._pump(0.0)
                break
            self._pump(min(deadline - now, 0.05))
        got = self.st.plans.get((k, r), {})
        answered = [a for a in expected if a in got]
        missing = [a for a in expected if a not in got]
        last_t = max((got[a][1] for a in answered), default=time.perf_counter())
        wall_ms = ((last_t if not missing else time.perf_counter()) - t0) * 1000.0
        max_solve = max((got[a][0].solve_ms for a in answered), default=0.0)
        return RoundFigures(r, wall_ms, max_solve, answered, missing)

    def _substitute(self, agent: str, k: int) -> m.Plan:
        """The agent's last valid plan shifted to period k, or a zero-flow plan."""
        n = self.sc.horizon
        last = self.st.last_plan.get(agent)
        env = self._envelope(k)
        if last is not None and last.period < k:
            s = k - last.period
            pad = lambda xs, v=0.0: (list(xs[s:]) + [v] * n)[: len(xs)]  # noqa: E731
            q = list(last.q_s_gj[s:]) + [last.q_s_gj[-1]] * n
            return m.Plan(
                **env,
                agent_id=agent,
                round=0,
                u_m3_per_h=pad(last.u_m3_per_h),
                energy_in_gj=pad(last.energy_in_gj),
                q_s_gj=q[: len(last.q_s_gj)],
                demand_gj=pad(last.demand_gj),
                s_h=pad(last.s_h, 0),
                s_n=pad(last.s_n, 0),
                cost=0.0,
                status="substitute-shifted",
                solve_ms=0.0,
                loss_a=last.loss_a,  # the coupling's storage model needs it (None stopped ADMM)
            )
        if last is not None and last.period == k:
            return last
        return m.Plan(
            **env,
            agent_id=agent,
            round=0,
            u_m3_per_h=[0.0] * n,
            energy_in_gj=[0.0] * n,
            q_s_gj=[0.0] * (n + 1),
            demand_gj=[0.0] * n,
            s_h=[0] * n,
            s_n=[0] * n,
            cost=0.0,
            status="substitute-zero",
            solve_ms=0.0,
            # zero flow from zero storage stays zero whatever the loss factor: any A in [0, 1) is exact
            loss_a=last.loss_a if last is not None else 0.0,
        )

    def run_period(self, k: int, agents: list[str], stop: StopFlag, *, again: bool = False) -> None:
        """One period: begin (wells, clock) -> rounds -> decision -> applied -> aquifer -> record."""
        t_period = time.perf_counter()
        losses = bus_link_losses(self.bus)
        ctx = self._begin_period(k, agents)
        self.round_agents = list(agents)
        rounds: list[RoundFigures] = []
        decided = decide(
            self.algorithm,
            ctx,
            lambda r: self._round_plans(k, r, agents, rounds, stop),
            lambda r, req: self._send_round(k, r, req),
            stopped=stop.is_set,
        )
        if not again and decided.missing and bus_link_losses(self.bus) != losses and not stop.is_set():
            # the router went away before the decision: nobody applied period k, so it starts again
            self._notice(k, f"router link lost in period {k} before the decision; the period starts again")
            self._await_link(k, stop)
            for key in [x for x in self.st.plans if x[0] == k]:
                del self.st.plans[key]
            self.run_period(k, sorted(self.st.alive & self.known) or agents, stop, again=True)
            return
        decision, coupling = self._publish_decision(ctx, decided)
        t_decision = time.perf_counter()
        got, stage_cost = self._collect_applied(k, [a for a in agents if a not in decided.missing], stop)
        t_applied = time.perf_counter()
        aquifer_ok = self._wait_aquifer(k, stop)
        t_end = time.perf_counter()
        c = self.sc.coordination
        out = decided.draft
        self.period_records.append(
            PeriodRecord(
                period=k,
                agents=agents,
                rounds=decided.rounds_used,
                round_figures=[f.as_dict() for f in rounds],
                missing=sorted(decided.missing),
                lost=[x["agent"] for x in self.st.lost if x["period"] == k],
                applied=sorted(a for a, ap in got.items() if not ap.local_only),
                wall_ms=round((t_end - t_period) * 1000.0, 3),
                decision_ms=round((t_decision - t_period) * 1000.0, 3),
                applied_wait_ms=round((t_applied - t_decision) * 1000.0, 3),
                aquifer_wait_ms=round((t_end - t_applied) * 1000.0, 3),
                aquifer_state=aquifer_ok,
                max_planned_disturbance_k=round(coupling.disturbance_k, 6),
                coupling_residual_k=round(interaction_residual_k(coupling.disturbance_k, c.interaction_limit_k), 6),
                cumulative_net_energy_gj=round(self.cumulative_net_energy_gj, 6),
                balance_residual_gj=round(
                    balance_residual_gj(self.cumulative_net_energy_gj, c.balance_tolerance_gj), 6
                ),
                primal_residual_gj=round(out.primal_residual, 6),
                interaction_violation_k=coupling.violation_k,
                balance_violation_gj=coupling.violation_gj,
                planned_window_net_gj=[round(v, 6) for v in coupling.windows_gj],
                coupling_feasible=coupling.feasible,
                fallback=decision.fallback,
                least_violating=out.least_violating,
                planned_cost=out.planned_cost,
                reference_cost=out.reference_cost,
                reference_ms=round(out.reference_ms, 3),
                stage_cost=round(stage_cost, 6),
                note=out.note[:512],
                simulated_disturbance_k=(self.st.aquifer[k].max_interaction_disturbance_k if aquifer_ok else None),
                active_wells=len(self.active_well_ids),
                model_correction_max=round(self.correction.max_factor_seen, 4),
                model_offset_max_k=round(self.correction.max_offset_k, 4),
                permits=self.permits.counts(),
            )
        )
        if not stop.is_set():
            self.periods_completed = k + 1
        log.info(
            "period %d/%d: %d agents, %d rounds, %.0f ms%s",
            k + 1,
            self.periods_total,
            len(agents),
            decided.rounds_used,
            (t_end - t_period) * 1000.0,
            f", missing {sorted(decided.missing)}" if decided.missing else "",
        )
        write_stats(self.stats_file, self.stats())
        for key in [x for x in self.st.plans if x[0] < k]:  # forget old plans
            del self.st.plans[key]

    # -- the phases of a period
    def _begin_period(self, k: int, agents: list[str]) -> PeriodContext:
        """Built wells join, the algorithm gets the period's context, the clock goes out."""
        self.current_period = k
        want_problem = bool(getattr(self.algorithm, "wants_problems_at_clock", False))
        self.bus.publish(
            self.keys.clock,
            m.Clock(
                **self._envelope(k),
                period_h=self.sc.period_h,
                horizon=self.sc.horizon,
                agents=agents,
                periods_total=self.periods_total,
                want_problem=want_problem,
            ),
        )
        self._round_t0 = time.perf_counter()
        # the agents solve their first plans while the wells and the field's forecast come in
        self._refresh_wells(k, agents)
        # one held state for the forecast's offsets and the coupling rows, taken before the wait
        # (so round-0 plans that come in meanwhile do not change the shares halfway)
        held = self._held_state(k, agents)
        self._use_forecast(k, agents, held)
        ctx = self._ctx(k, agents, held)
        self.algorithm.start_period(ctx)
        return ctx

    def _use_forecast(self, k: int, agents: list[str], held: HeldState | None) -> None:
        """The coupling set of period k from the aquifer's forecast (coordinator.forecast): wait
        (aquifer deadline) for it, then per-step sensitivities (kept for
        ``sensitivity_refresh_periods``, new when the wells change) and this period's offsets."""
        it = self.interaction
        state = self.st.aquifer.get(k - 1)
        if not self.forecast_on or it is None or state is None or "aquifer" not in self.st.services:
            return
        if not state.forecast_follows and k not in self.st.forecasts:
            return  # a backend without a forecast (MODFLOW 6 without attribution): the static G
        deadline = time.perf_counter() + self.sc.coordination.aquifer_deadline_ms / 1000.0
        while k not in self.st.forecasts and time.perf_counter() < deadline and "aquifer" in self.st.services:
            self._pump(0.02)
        fc = self.st.forecasts.pop(k, None)
        for old in [p for p in self.st.forecasts if p < k]:
            del self.st.forecasts[old]
        if fc is None:
            self.forecast_figures["missing"] += 1
            self._notice(
                k, f"no forecast from the aquifer for period {k}: the static interaction coefficients stand in"
            )
            return
        c, lim = self.sc.coordination, self.limits()
        known = [a for a in agents if a in self.loss_a]
        baseline = baseline_energy(self.last_accepted_gj, known, self.sc.horizon)
        kept = self._sensitivity
        reuse = (
            kept[2]
            if kept is not None and kept[1] == it.well_ids and k - kept[0] < c.sensitivity_refresh_periods
            else None
        )
        out = coupling_from_forecast(
            it,
            fc,
            self.applied_energy,
            baseline,
            self.loss_a,
            lim.warm_share,
            lim.cold_share,
            self.sc.horizon,
            sensitivities=reuse,
            held_state=held,
        )
        if reuse is None:
            assert out.interaction.g_steps_k_per_gj is not None
            self._sensitivity = (k, it.well_ids, out.interaction.g_steps_k_per_gj)
            self.forecast_figures["refreshed"] += 1
            self.forecast_figures["static_columns"] += out.static_columns
        self.forecast_figures["used"] += 1
        self.interaction = out.interaction

    def _round_plans(
        self, k: int, r: int, agents: list[str], rounds: list[RoundFigures], stop: StopFlag
    ) -> tuple[dict[str, m.Plan], frozenset[str]]:
        """Collect round r under its deadline; a missing answer is replaced by the agent's latest
        plan of this period, else a substitute (:meth:`_substitute`)."""
        fig = self._collect(k, r, agents, self._round_t0, stop)
        rounds.append(fig)
        plans: dict[str, m.Plan] = {}
        for a in agents:
            got = self.st.plans.get((k, r), {}).get(a)
            if got is not None:
                plans[a] = got[0]
            else:
                earlier = [
                    self.st.plans[(k, rr)][a][0] for rr in range(r - 1, -1, -1) if a in self.st.plans.get((k, rr), {})
                ]
                plans[a] = earlier[0] if earlier else self._substitute(a, k)
        return plans, frozenset(fig.missing)

    def _send_round(self, k: int, r: int, req: RoundRequest) -> None:
        c = self.sc.coordination
        rnd = m.Round(
            **self._envelope(k),
            round=r,
            rho=req.rho,
            targets_gj=req.targets_gj,
            duals_gj=req.duals_gj,
            fix_binaries=req.fix_binaries,
            primal_residual=req.primal_residual,
            dual_residual=req.dual_residual,
            deadline_ms=c.round_deadline_ms,
            want_problem=req.want_problem,
        )
        if self.per_building_keys:  # each building its own target and dual (grid.protocol.privacy)
            for a in self.round_agents:
                self.bus.publish(self.keys.round_of(a), privacy.round_for(rnd, a))
        # the full round: every building's targets, for the observers (and the buildings of a broadcast grid)
        self.bus.publish(self.keys.round, rnd)
        self._round_t0 = time.perf_counter()

    def _publish_decision_msg(self, decision: m.Decision) -> None:
        """The full decision (the aquifer and the observers; every building of a broadcast grid), and with
        per-building keys each building's own move and the public summary."""
        if self.per_building_keys:
            owner = {w.well_id: w.building_id for w in self.permits.wells}
            for a in sorted(decision.accepted_u_m3_per_h):
                part = privacy.decision_for(decision, a, owner)
                if part is not None:
                    self.bus.publish(self.keys.decision_of(a), part)
            self.bus.publish(self.keys.decision_summary, privacy.decision_summary(decision))
        self.bus.publish(self.keys.decision, decision)

    def _publish_decision(self, ctx: PeriodContext, decided: Decided) -> tuple[m.Decision, _CouplingFigures]:
        """The accepted plans measured against both coupling constraints, and the ``Decision``."""
        c = self.sc.coordination
        k, agents, out, plans = ctx.period, list(ctx.agents), decided.draft, decided.plans
        accepted, accepted_energy = accepted_moves(decided, agents)
        planned_net = self.cumulative_net_energy_gj + sum(accepted_energy[a][0] for a in agents)
        report = self._evaluate(ctx, plans, accepted_energy)
        if report is not None:
            fig = _CouplingFigures(
                report.max_disturbance_k,
                report.interaction_violation_k,
                report.balance_violation_gj,
                [v for _, v in report.balance_values_gj],
                _binding(report),
            )
        else:  # no storage model from the agents: the plans' peak stored energies (coordinator.coupling)
            disturbance_k, at_well = planned_disturbance_k(self.interaction, plans)
            binding = (
                [
                    m.ConstraintReport(
                        name=f"interaction at {at_well}", value=disturbance_k, limit=c.interaction_limit_k, unit="K"
                    )
                ]
                if at_well
                else []
            )
            fig = _CouplingFigures(
                disturbance_k, interaction_residual_k(disturbance_k, c.interaction_limit_k), 0.0, [], binding
            )
        fig.feasible = out.coupling_feasible and fig.violation_k <= 1e-6 and fig.violation_gj <= 1e-6
        predicted: dict[str, list[float]] = {}
        if report is not None and self.interaction is not None and self.interaction.g_steps_k_per_gj is not None:
            steps = int(self.interaction.g_steps_k_per_gj.shape[0])
            for j, wid in enumerate(report.well_ids):
                predicted[wid] = [round(max(0.0, float(v)), 6) for v in report.disturbance_k[j, :steps]]
        decision = m.Decision(
            **self._envelope(k),
            rounds_used=decided.rounds_used,
            accepted_u_m3_per_h=accepted,
            accepted_energy_gj=accepted_energy,
            missing_agents=sorted(decided.missing),
            primal_residual=out.primal_residual,
            dual_residual=out.dual_residual,
            coupling_feasible=fig.feasible,
            fallback=bool(decided.missing) or out.fallback,
            note=out.note[:512],
            max_planned_disturbance_k=fig.disturbance_k,
            cumulative_net_energy_gj=planned_net,
            binding=fig.binding,
            algorithm=self.algorithm.name[:32],
            interaction_violation_k=fig.violation_k,
            balance_violation_gj=fig.violation_gj,
            planned_window_net_gj=fig.windows_gj,
            least_violating=out.least_violating,
            planned_cost=out.planned_cost,
            reference_cost=out.reference_cost,
            predicted_disturbance_k=predicted,
            planned_flow_m3_per_h=planned_flows(plans, accepted_energy),
        )
        self.last_accepted_gj = accepted_energy
        self.decided_plans = dict(plans)
        self.predictions[k] = predicted
        if out.least_violating and fig.violation_k > 0:
            # heat already in the ground (or the balance's history) leaves no plan within the limit:
            # say so, with the least harm that was planned instead
            self._notice(
                k,
                f"period {k}: no plans keep every well within {c.interaction_limit_k:g} K "
                f"(the least violating plans reach {fig.disturbance_k:.3f} K"
                + (f" at {fig.binding[0].name.removeprefix('interaction at ')}" if fig.binding else "")
                + "); applied the least violating plans",
            )
        self._publish_decision_msg(decision)
        return decision, fig

    def _collect_applied(self, k: int, expect: list[str], stop: StopFlag) -> tuple[dict[str, m.Applied], float]:
        """The agents' ``Applied`` (applied deadline): the balance and the stage cost move on."""
        deadline = time.perf_counter() + self.sc.coordination.applied_deadline_ms / 1000.0
        while not stop.is_set():
            got = self.st.applied.get(k, {})
            if all(a in got or a not in self.st.alive for a in expect) or time.perf_counter() >= deadline:
                break
            self._pump(0.05)
        got = self.st.applied.get(k, {})
        for a, hist in self.applied_energy.items():
            hist.append(got[a].energy_in_gj if a in got else 0.0)
        amb = self.sc.aquifer.ambient_temp_c
        for a in set(self.held_now) | set(got):
            loss = self.loss_a.get(a, 0.99)
            if a in got:
                self.held_now[a] = update_held(self.held_now.get(a, (0.0, 0.0)), got[a], loss, amb, self.sc.period_h)
            else:  # nothing pumped: what the wells hold only decays
                w, c = self.held_now[a]
                self.held_now[a] = (loss * w, loss * c)
        stage_cost = 0.0
        for ap in got.values():
            self.cumulative_net_energy_gj += ap.energy_in_gj
            stage_cost += ap.stage_cost or 0.0
        self.total_stage_cost += stage_cost
        return got, stage_cost

    def _wait_aquifer(self, k: int, stop: StopFlag) -> bool:
        """Wait (aquifer deadline) for the aquifer's state of period k; True when it came."""
        wait_s = self.sc.coordination.aquifer_deadline_ms / 1000.0
        deadline = time.perf_counter() + wait_s
        gone_at: float | None = None
        was_gone = False
        t0 = time.perf_counter()
        while not stop.is_set() and k not in self.st.aquifer:
            now = time.perf_counter()
            if "aquifer" not in self.st.services:
                if not (self.aquifer_seen and "aquifer" in self.wait_for):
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
        ok = k in self.st.aquifer
        if was_gone:
            self.aquifer_gaps.append(dict(period=k, waited_s=round(time.perf_counter() - t0, 3), state=ok))
        if not ok and "aquifer" in self.wait_for:
            log.warning("no aquifer state for period %d", k)
        return ok

    @property
    def period_figures(self) -> list[dict[str, Any]]:
        """The per-period records as dicts (the stats file and ``summary.json``)."""
        if len(self._period_dicts) != len(self.period_records):  # records are never changed, only added
            self._period_dicts += [r.as_dict() for r in self.period_records[len(self._period_dicts) :]]
        return list(self._period_dicts)

    def outcome(self) -> dict[str, Any]:
        """Run-wide coordination figures (summary.json ``outcome``, docs/coordination.md)."""
        figs = self.period_figures
        c = self.sc.coordination
        rounds = [f["rounds"] for f in figs]
        sim = [f["simulated_disturbance_k"] for f in figs if f.get("simulated_disturbance_k") is not None]
        last = self.st.aquifer.get(max(self.st.aquifer)) if self.st.aquifer else None
        # realized: the applied flows through the planned model, and the completed balancing windows
        realized_k = 0.0
        cs = self.report_cache.coupling
        if cs is not None and cs.wells is not None and self.loss_a:
            s = cs.settings
            held = {}
            for a, hist in self.applied_energy.items():
                if a in self.loss_a and hist:
                    held[a] = held_energy_gj(hist, self.loss_a[a], s.warm_share, s.cold_share)
            if held:
                rows = [
                    held[b][0 if kind == "warm" else 1] if b in held else np.zeros(1)
                    for b, kind in zip(cs.wells.building_ids, cs.wells.kinds)
                ]
                width = max(len(x) for x in rows)
                h = np.vstack([np.pad(x, (0, width - len(x))) for x in rows])
                realized_k = float((cs.wells.g_opposite_k_per_gj @ h).max(initial=0.0))
        windows: list[dict[str, Any]] = []
        W = c.balance_window_periods
        n_done = len(next(iter(self.applied_energy.values()), []))
        for w in range(n_done // W):
            parts = {a: float(sum(h[w * W : (w + 1) * W])) for a, h in self.applied_energy.items()}
            windows.append(
                dict(
                    window=w,
                    periods=[w * W, (w + 1) * W - 1],
                    net_gj=round(sum(parts.values()), 6),
                    by_building_gj={a: round(v, 6) for a, v in parts.items()},
                )
            )
        scope_values: list[float] = (
            [x["net_gj"] for x in windows]
            if c.balance_scope == "area"
            else [v for x in windows for v in x["by_building_gj"].values()]
        )
        return dict(
            algorithm=self.algorithm.name,
            periods=len(figs),
            rounds_median=float(np.median(rounds)) if rounds else 0.0,
            rounds_max=max(rounds, default=0),
            periods_with_rounds=sum(1 for x in rounds if x > 0),
            max_planned_disturbance_k=max((f["max_planned_disturbance_k"] for f in figs), default=0.0),
            max_simulated_disturbance_k=max(sim, default=None),
            simulated_from_field=bool(last.disturbance_from_field) if last is not None else None,
            max_realized_model_disturbance_k=round(realized_k, 6),
            interaction_limit_k=c.interaction_limit_k,
            max_interaction_violation_k=max((f["interaction_violation_k"] for f in figs), default=0.0),
            max_balance_violation_gj=max((f["balance_violation_gj"] for f in figs), default=0.0),
            balance_tolerance_gj=c.balance_tolerance_gj,
            balance_window_periods=W,
            balance_scope=c.balance_scope,
            completed_windows=windows,
            max_realized_balance_violation_gj=max((abs(v) - c.balance_tolerance_gj for v in scope_values), default=0.0),
            cumulative_net_energy_gj=round(self.cumulative_net_energy_gj, 6),
            periods_coupling_infeasible=sum(1 for f in figs if not f["coupling_feasible"]),
            periods_fallback=sum(1 for f in figs if f["fallback"]),
            periods_least_violating=sum(1 for f in figs if f["least_violating"]),
            total_cost=round(self.total_stage_cost, 6),
            **_optimality_gap(figs),
            **self._prediction_outcome(),
        )

    def _prediction_outcome(self) -> dict[str, Any]:
        """The Decisions' predictions scored against the states that came later, and the
        well-periods over the limit in the simulated field (docs/coordination.md, §1)."""
        c = self.sc.coordination
        simulated = self._simulated
        for p, st in self.st.aquifer.items():  # each state read once (the stats go out every period)
            if p not in simulated:
                simulated[p] = {w.well_id: w.disturbance_k for w in st.wells}
                self._well_weeks_over += sum(1 for v in simulated[p].values() if v > c.interaction_limit_k)
        over = self._well_weeks_over
        made = {k: v for k, v in self.predictions.items() if v}
        H = max((len(x) for v in made.values() for x in v.values()), default=0)
        if H and (self._scores is None or self._scores.steps != tuple(sorted({1, H}))):
            self._scores = PredictionScores(tuple(sorted({1, H})))
        if self._scores is not None:
            self._scores.update(made, simulated)
        return dict(
            prediction_error_k=self._scores.summary() if H and self._scores is not None else {},
            prediction_steps=H,
            periods_predicted=len(made),
            well_weeks_over_limit=over,
            forecast=dict(self.forecast_figures),
        )

    def stats(self) -> dict[str, Any]:
        if self.end_reason:
            self._confirm_losses(final=True)
        return dict(
            process="coordinator",
            run_id=self.run_id,
            algorithm=self.algorithm.name,
            periods_total=self.periods_total,
            periods_completed=self.periods_completed,
            end_reason=self.end_reason,
            published=dict(self.bus.published),
            dropped_invalid=dict(self.st.dropped_invalid),
            dropped_by_reason=self.checks.counts(self.bus),
            lost_agents=list(self.st.lost),
            periods=self.period_figures,
            interaction_wells=len(self.interaction.well_ids) if self.interaction else 0,
            permits=self.permits.counts(),
            wells=[dataclasses.asdict(w) for w in self.permits.wells],
            interaction_queries=self.interaction_queries,
            aquifer_gaps=list(self.aquifer_gaps),
            link_gaps=list(self.link_gaps),
            local_plans_ignored=dict(self.st.local_plans),
            model_correction=dict(factors=dict(self.correction.factors), offsets_k=dict(self.correction.offsets)),
            outcome=self.outcome(),
        )


@dataclass
class _CouplingFigures:
    """The accepted plans against the coupling constraints (K, GJ)."""

    disturbance_k: float
    violation_k: float
    violation_gj: float
    windows_gj: list[float]
    binding: list[m.ConstraintReport]
    feasible: bool = True


def _optimality_gap(figs: list[dict[str, Any]]) -> dict[str, Any]:
    """Sum over periods of the accepted plans' cost against the centralized optimum of the
    same period (when the algorithm computed it: ``coordination.compare_centralized``)."""
    both = [
        (f["planned_cost"], f["reference_cost"])
        for f in figs
        if f.get("planned_cost") is not None and f.get("reference_cost") is not None
    ]
    if not both:
        return {}
    planned, ref = sum(p for p, _ in both), sum(r for _, r in both)
    worst = max((p - r) / abs(r) for p, r in both if r)
    return dict(
        optimality_gap=(planned - ref) / abs(ref),
        optimality_gap_worst_period=worst,
        reference_periods=len(both),
        reference_s=round(sum(f.get("reference_ms", 0.0) for f in figs) / 1e3, 3),
    )


def _binding(report: CouplingReport) -> list[m.ConstraintReport]:
    """The tight constraints, plus the tightest interaction well and every balance row."""
    out = [m.ConstraintReport(name=b.name[:128], value=b.value, limit=b.limit, unit=b.unit) for b in report.binding]
    names = {b.name for b in out}
    if report.max_disturbance_well and f"interaction at {report.max_disturbance_well}" not in names:
        out.append(
            m.ConstraintReport(
                name=f"interaction at {report.max_disturbance_well}",
                value=report.max_disturbance_k,
                limit=report.interaction_limit_k,
                unit="K",
            )
        )
    for label, value in report.balance_values_gj:
        if label[:128] not in names:
            out.append(m.ConstraintReport(name=label[:128], value=value, limit=report.balance_tolerance_gj, unit="GJ"))
    return out
