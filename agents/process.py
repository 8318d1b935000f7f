"""One building as its own process: the agent side of the period cycle.

``python -m agents --id b03 --connect tcp/127.0.0.1:7447 --run-id RUN --scenario smoke``

The agent

* subscribes to the run's ``clock``, its own ``coord/round/<id>``,
  ``coord/decision/<id>`` and ``aquifer/wells/<id>``, the public
  ``coord/summary`` and ``coord/end`` (with ``security.per_building_keys =
  false`` the broadcast ``coord/round``, ``coord/decision`` and
  ``aquifer/state``, of which it reads its own part) and to the coordinator's
  liveliness token, then declares its own token ``ates/<run>/agents/<id>/alive``;
* on ``Clock`` (when it is in the agent set) solves its MPC over the horizon
  from its measured state and its demand forecast and publishes a ``Plan``
  (round 0);
* on its ``BuildingRound`` re-solves with the coordinator's coupling terms
  (``CouplingTerms(target, dual, rho)``) or, with ``fix_binaries``, with its
  last modes fixed, and publishes the plan with that round number;
* on its ``BuildingDecision`` applies its accepted first move (Algorithm 1, step 3),
  advances its state with the ATES model, and publishes ``Applied`` with the
  two well flows (see :func:`agents.building_apply.well_flows`);
* on ``RunEnd`` exits.

In a two-way coupled city (``[adoption]``) the building starts on its
conventional system and publishes a zero "conventional" plan each period;
at the start of every period it decides by its seeded economic rule
(:mod:`agents.adoption`) whether to ask the permit authority for a doublet
(``PermitRequest`` on ``permits/<id>/request``); a granted doublet pumps from
the reply's ``active_from_period`` and may inject the reply's yearly
``design_volume_m3`` (plus ``buildings.design_volume_tolerance``) into each
of its wells per storage year (the 52-period years from the run's start):
the MPC plans within what is left of it and the plant clamps at it. The
plant step (:mod:`agents.plant`) uses the well temperatures of the last
``AquiferState`` (the heat pump's COP follows the warm well's), and the MPC's
storage model follows the doublets the building has (a new model when their
number changes) and the measured temperature difference between its wells
(B = rho_w c_w dT tau with dT measured, rounded to
:data:`agents.building_models.DELTA_T_STEP_K`, a parameter of the kept model;
see docs/runtime.md).

A solver failure inside the agent is a typed :class:`grid.errors.SolverError`
and gives the safe fallback plan (storing mode, zero flow, backup covers the
demand), reported in the plan's status.

Without a coordinator — its token disappears, or no clock arrives within
``coordination.coordinator_timeout_s`` — the agent says so (a ``Notice`` and
a log line) and goes on alone: each remaining period it solves its local MPC
(local constraints only), applies the first move and publishes ``Plan`` and
``Applied`` with ``local_only = true``, until the scenario's last period.
Local control is for a coordinator that is really gone: while the agent's
own link to the router is down (a router restart), for
:data:`RECONNECT_GRACE_S` after it came back, or while a liveliness query
still finds the coordinator's token, the agent waits instead; a router gone
for longer than ``coordinator_timeout_s`` does mean local control.

Rejoining (an agent that was paused, partitioned or cut off): the messages
that queued up meanwhile are read as one batch, and a ``Clock``, ``Round``
or ``Decision`` of a period older than the newest ``Clock`` in it, or a
``Clock`` or ``Round`` of a period whose ``Decision`` is in it, is skipped
(counted in ``stale_skipped``): the agent never plans or applies a period
that has passed. It answers the newest clock still open and announces the
rejoin with a ``Notice`` naming the periods it missed. An agent under local
control that sees a live coordinator's clock of a period it has not applied
yet leaves local control there (also with a ``Notice``).

What the building does with each message is a pure transition of
:mod:`agents.building_step` on its :class:`~agents.building_state.BuildingState`
(the plant's period: :mod:`agents.building_apply`); :class:`BuildingAgent`
is their driver: it subscribes, decodes and checks, passes the time and what
it observed of the coordinator in, publishes what a step sends, and keeps the
statistics, the checkpoint (:mod:`agents.building_checkpoint`) and the log.

This module imports numpy, cvxpy/SCIP (through :mod:`agents.mpc`), pydantic
and zenoh only: no flopy, no rerun, no mcap (measured: numpy, cvxpy, SCIP and zenoh import in about 1 s and 120 MB; flopy, mcap and rerun add 3 s and 140 MB).
"""

from __future__ import annotations

import logging
import os
import queue
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from agents.building_checkpoint import checkpoint_of, checkpoint_path, resumed_state
from agents.building_inbox import BuildingInbox, own_part
from agents.building_models import BuildingModels, select_model
from agents.building_state import BuildingSetup, BuildingState, initial_state
from agents.building_step import (
    answer_clock,
    clock_for_us,
    is_stale,
    local_period,
    missed_periods,
    notice,
    on_decision,
    on_permit_reply,
    on_round,
    on_wells,
    skip_stale,
    start_period,
)
from grid.errors import GridError, MessageError
from grid.protocol import messages as m
from grid.protocol.checks import MessageChecks
from grid.protocol.outbox import Outgoing, Step
from grid.protocol.scenario import Scenario
from grid.runtime.bus import Bus, bus_connected, bus_link_losses
from grid.runtime.proc import StopFlag, write_stats

log = logging.getLogger("agents.process")

#: Modules an agent process must not load (measured: numpy, cvxpy, SCIP and zenoh import in about 1 s and 120 MB; flopy, mcap and rerun add 3 s and 140 MB).
HEAVY_MODULES = frozenset({"flopy", "rerun", "mcap", "matplotlib"})

#: After the coordinator's token disappears, wait this long for its RunEnd [s].
COORD_GONE_GRACE_S = 0.5
#: After the router link came back, the tokens of the others take this long to reappear [s].
RECONNECT_GRACE_S = 5.0

#: What the transport queues for the driver: ("msg", key, payload, link losses) or ("coord", key, alive, losses)
Event = tuple[str, str, Any, int]


def _medians(rows: list[tuple[float, float, float]]) -> dict[str, float] | None:
    if not rows:
        return None
    a = np.median(np.asarray(rows), axis=0)
    return {
        "queue_ms": round(float(a[0]), 3),
        "outside_solver_ms": round(float(a[1]), 3),
        "publish_ms": round(float(a[2]), 3),
    }


# --------------------------------------------------------------------------- the agent


class BuildingAgent:
    """One building on a :class:`grid.runtime.bus.Bus` (Zenoh or in-process): the driver of its
    transitions (:mod:`agents.building_step`). ``state`` is the building's state, ``setup`` what it
    is for the run, ``models`` its compiled MPC models (``controller``: one fixed model instead)."""

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        building_id: str,
        run_id: str,
        *,
        controller: Any = None,
        stats_file: str | None = None,
    ) -> None:
        self.bus = bus
        self.sc = scenario
        self.id = building_id
        self.run_id = run_id
        self.setup = BuildingSetup.of(scenario, building_id, run_id)
        self.keys = self.setup.keys
        self.models = BuildingModels(controller)
        self.state: BuildingState = initial_state(self.setup)
        self.stats_file = stats_file
        self.events: queue.Queue[Event] = queue.Queue()
        self.checks = MessageChecks(scenario, run_id)
        self.inbox = BuildingInbox(self.setup, self.checks)
        self.rejoins: list[dict[str, Any]] = []
        self.timing: list[tuple[float, float, float]] = []
        # what the driver observes of the coordinator and the router
        self.coord_seen = False
        self.coord_alive = False
        self.local_mode = False
        self.local_reason = ""
        self.ended = False
        #: an early RunEnd (fewer periods than the scenario's) ends the agent only once the coordinator is gone
        self.end_pending: m.RunEnd | None = None
        self.last_coord_msg = time.monotonic()
        #: router-link losses when the message being handled arrived (stamped on receipt)
        self._losses_at_receipt = 0
        self._link_up_since: float | None = time.monotonic()
        self._losses_seen = 0
        self._t_recv: float | None = None
        #: the building's state after its last applied period, beside the statistics file
        self.checkpoint_file = checkpoint_path(stats_file)
        resumed = resumed_state(self.setup, self.state, self.checkpoint_file)
        self.state = self.state if resumed is None else resumed
        self.resumed_from: int | None = None if resumed is None else resumed.applied_through
        self.state = select_model(self.setup, self.state, self.models, max(self.state.applied_through + 1, 0))

    @property
    def ctrl(self) -> Any:
        """The MPC model in use."""
        return self.models.controller(self.state.model_key)

    def _send(self, step: Step[BuildingState]) -> None:
        """Take a transition's state and publish what it sends, in order."""
        self.state = step.state
        for out in step.send:
            self._publish(out)

    def _publish(self, out: Outgoing) -> None:
        self.bus.publish(out.key, out.message)

    # -- the building's state across a restart
    def _save_checkpoint(self) -> None:
        if self.checkpoint_file is not None:
            write_stats(self.checkpoint_file, checkpoint_of(self.setup, self.state))

    # -- transport
    def _on_sample(self, key: str, payload: bytes) -> None:
        # stamped with the router-link losses so far: a message that arrived before a loss may be
        # all that made it through of its period (see _clock_is_current)
        self.events.put(("msg", key, payload, bus_link_losses(self.bus)))
        self._t_recv = time.perf_counter()

    def _on_coord_live(self, key: str, alive: bool) -> None:
        self.events.put(("coord", key, alive, bus_link_losses(self.bus)))

    def attach(self) -> None:
        k = self.keys
        for kx in self.setup.subscriptions:
            self.bus.subscribe(kx, self._on_sample)
        self.bus.subscribe_liveliness(k.service_alive("coord"), self._on_coord_live)
        self.bus.declare_token(k.alive(self.id))

    # -- message handling
    def handle(self, key: str, payload: bytes) -> None:
        decoded = self.inbox.decoded(key, payload)
        if isinstance(decoded, m.DecisionSummary):  # its period is decided (see _note_clocks)
            self.last_coord_msg = time.monotonic()
            self.coord_seen = True
        msg = None if decoded is None else own_part(self.id, decoded)
        if msg is None:
            return
        if isinstance(msg, m.BuildingWells):
            self._send(on_wells(self.setup, self.state, msg))
            return
        if isinstance(msg, m.PermitReply):
            self._send(on_permit_reply(self.setup, self.state, msg))
            return
        self.last_coord_msg = time.monotonic()
        self.coord_seen = True
        if self.local_mode:
            return
        if isinstance(msg, (m.Clock, m.BuildingRound, m.BuildingDecision)) and self._stale(msg):
            self.state = skip_stale(self.state)  # a period that has passed: never planned or applied
            return
        if isinstance(msg, m.Clock):
            self._on_clock(msg)
        elif isinstance(msg, m.BuildingRound):
            step = on_round(self.setup, self.state, self.models, msg, time.time_ns())
            if step.send and self._stale(msg):
                self.state = skip_stale(step.state)
                return
            self._send(step)
        elif isinstance(msg, m.BuildingDecision):
            step = on_decision(self.setup, self.state, self.models, msg)
            if step.send:
                self._send(step)
                self._save_checkpoint()
                self.write_stats()
        elif isinstance(msg, m.RunEnd):
            if msg.periods_completed < self.sc.periods and self.coord_alive:
                # an early end is final once the coordinator's token is gone (a forged one is not)
                log.info("%s: early run end (%s); waiting for the coordinator to leave", self.id, msg.reason)
                self.end_pending = msg
                return
            log.info("%s: run ended (%s) after %d periods", self.id, msg.reason, msg.periods_completed)
            self.ended = True

    def _on_clock(self, msg: m.Clock) -> None:
        if not clock_for_us(self.setup, self.state, msg):
            return
        if missed_periods(self.state, msg):
            if not self._clock_is_current(msg):
                self.state = skip_stale(self.state)  # it rejoins at a clock it can trust to be current
                return
            self._rejoin(msg.period, f"missed periods {self.state.period + 1}..{msg.period - 1}")
        self._send(start_period(self.setup, self.state, self.models, msg.period))
        t_handle = time.perf_counter()
        step = answer_clock(self.setup, self.state, self.models, msg)
        t_solved = time.perf_counter()
        if self._stale(msg, step.state):  # the process was held up while solving: the period has passed
            self.state = skip_stale(step.state)
            return
        self._send(step)
        assert self.state.plan is not None
        self._timing(t_handle, t_solved, self.state.plan.solve_ms)

    def _stale(self, msg: m.Clock | m.BuildingRound | m.BuildingDecision, state: BuildingState | None = None) -> bool:
        return is_stale(self.setup, self.state if state is None else state, msg, time.time_ns())

    def _timing(self, t_handle: float, t_solved: float, solve_ms: float) -> None:
        """Agent-side time of a round outside the MPC solve (diagnostics in the stats)."""
        t_pub = time.perf_counter()
        t_recv = t_handle if self._t_recv is None else self._t_recv
        self.timing.append(
            ((t_handle - min(t_recv, t_handle)) * 1e3, (t_solved - t_handle) * 1e3 - solve_ms, (t_pub - t_solved) * 1e3)
        )

    def _clock_is_current(self, msg: m.Clock) -> bool:
        """Whether a clock after missed periods is the coordinator's current one.

        An agent that was away (paused, partitioned) reads what queued up before
        its session was dropped; what the coordinator published after that (the
        clock's Decision, newer clocks) never reached it, and its own process may
        notice the lost link only after reading the queue. So before it answers
        such a clock it makes a round trip to the router (a liveliness query for
        the coordinator's token), which brings in a lost link and anything queued
        behind the clock, and answers only if the coordinator answered, the link
        was not lost since the clock arrived, and no newer clock or decision has
        come in. Otherwise it waits for the next clock.
        """
        try:
            alive = self.bus.alive(self.keys.service_alive("coord"), timeout_s=1.0)
        except Exception:  # a failed query (each Bus raises its own errors) is no proof that the clock is current
            alive = []
        with self.events.mutex:
            queued = list(self.events.queue)
        self._note_clocks(queued)
        lost = bus_link_losses(self.bus) != self._losses_at_receipt
        return bool(alive) and not lost and not self._stale(msg)

    def _rejoin(self, k: int, why: str) -> None:
        text = f"{self.id} rejoins at period {k} ({why})"
        log.warning(text)
        self.rejoins.append(dict(period=k, why=why))
        self._publish(notice(self.setup, k, text))

    def _note_clocks(self, batch: list[Event]) -> None:
        """The newest valid clock and decision among the queued events noted (:meth:`BuildingInbox.noted`)."""
        self.state = self.inbox.noted(self.state, batch)

    # -- the coordinator gone: local control
    def coordinator_really_gone(self, since: float) -> bool:
        """Local control only for a coordinator that is really gone (see the module doc)."""
        now = time.monotonic()
        timeout_s = self.sc.coordination.coordinator_timeout_s
        losses = bus_link_losses(self.bus)
        if losses != self._losses_seen:  # the link was lost meanwhile: the grace starts again
            self._losses_seen, self._link_up_since = losses, now
            return False
        if not bus_connected(self.bus):
            self._link_up_since = None
            return now - since > timeout_s  # no router for that long: the building needs control
        if self._link_up_since is None:
            self._link_up_since = now
        if now - self._link_up_since < RECONNECT_GRACE_S or self.coord_alive:
            return False
        try:
            alive = self.bus.alive(self.keys.service_alive("coord"), timeout_s=1.0)
        except Exception:  # a failed query (each Bus raises its own errors) is no proof
            return False
        if alive:
            self.coord_alive = True
            self.last_coord_msg = time.monotonic()
            return False
        return True

    def go_local(self, reason: str) -> None:
        self.local_mode = True
        self.local_reason = reason
        text = f"{reason}; continuing with local MPC control (local constraints only)"
        log.warning(text)
        self._publish(notice(self.setup, max(self.state.applied_through, 0), text))

    def local_step(self) -> bool:
        """One local period; False when the scenario's periods are done."""
        k = self.state.applied_through + 1
        if k >= self.sc.periods:
            return False
        self._send(start_period(self.setup, self.state, self.models, k))
        self._send(local_period(self.setup, self.state, self.models, k))
        self._save_checkpoint()
        self.write_stats()
        return True

    # -- main loop
    def _read_batch(self) -> list[Event]:
        """The next event and whatever queued up meanwhile: one batch (stale periods skipped)."""
        try:
            first = self.events.get(timeout=0.2)
        except queue.Empty:
            return []
        batch = [first]
        while True:
            try:
                batch.append(self.events.get_nowait())
            except queue.Empty:
                return batch

    def _handle_batch(self, batch: list[Event], coord_gone_at: float | None) -> float | None:
        """Handle a batch of events; the time the coordinator's token went (None: it is there)."""
        self._note_clocks(batch)
        for kind, key, value, self._losses_at_receipt in batch:
            if kind == "msg":
                self.handle(key, value)
            elif kind == "coord":
                if value:
                    self.coord_alive = self.coord_seen = True
                    self.last_coord_msg = time.monotonic()
                    coord_gone_at = None
                elif self.coord_alive:
                    # the token and a final RunEnd travel separately: wait a moment for the latter
                    self.coord_alive = False
                    coord_gone_at = time.monotonic()
            if self.ended:
                break
        return coord_gone_at

    def _after_coordinator_left(self, coord_gone_at: float) -> bool | None:
        """The coordinator's token went at ``coord_gone_at``: True done, False local control
        began, None wait on."""
        if time.monotonic() - coord_gone_at < COORD_GONE_GRACE_S:
            return None
        if self.state.applied_through >= self.sc.periods - 1 or self.end_pending is not None:
            log.info(
                "%s: coordinator gone after the %s; done",
                self.id,
                "last period" if self.end_pending is None else "run end",
            )
            return True
        if not self.coordinator_really_gone(coord_gone_at):
            return None
        self.go_local(f"coordinator gone (liveliness token lost) after period {self.state.applied_through}")
        return False

    def _check_silence(self, t_start: float, startup_s: float) -> None:
        """No event: local control if the coordinator never came or has long been silent."""
        c = self.sc.coordination
        silent = time.monotonic() - self.last_coord_msg
        if not self.coord_seen and time.monotonic() - t_start > startup_s:
            self.go_local(f"no coordinator within {startup_s:.0f} s")
        elif (
            self.coord_seen
            and silent > c.coordinator_timeout_s
            and self.state.applied_through < self.sc.periods - 1
            and self.coordinator_really_gone(self.last_coord_msg)
        ):
            self.go_local(f"no message from the coordinator for {silent:.0f} s")

    def run(self, stop: StopFlag, startup_timeout_s: float | None = None) -> dict[str, Any]:
        c = self.sc.coordination
        startup = c.startup_timeout_s + c.coordinator_timeout_s if startup_timeout_s is None else startup_timeout_s
        t_start = time.monotonic()
        coord_gone_at: float | None = None
        while not stop.is_set() and not self.ended:
            if self.local_mode:
                if not self.local_step():
                    break
                self._drain()
                continue
            batch = self._read_batch()
            coord_gone_at = self._handle_batch(batch, coord_gone_at)
            if coord_gone_at is not None and not self.ended:
                done = self._after_coordinator_left(coord_gone_at)
                if done:
                    break
                if done is False:
                    coord_gone_at = None
                continue
            if not batch:
                self._check_silence(t_start, startup)
        self.write_stats()
        return self.stats()

    def _drain(self) -> None:
        while True:
            try:
                kind, key, value, self._losses_at_receipt = self.events.get_nowait()
            except queue.Empty:
                return
            if kind == "coord":
                self.coord_alive = bool(value)
            elif kind == "msg" and key == self.keys.clock and self.coord_alive:
                self._maybe_leave_local(key, value)
            elif kind == "msg" and key in (self.keys.run_end, self.setup.own_keys[2], self.keys.permit_reply(self.id)):
                self.handle(key, value)

    def _maybe_leave_local(self, key: str, payload: bytes) -> None:
        """A live coordinator's clock of a period not applied yet: back under coordination from there."""
        try:
            msg = m.decode_on_key(key, payload, self.run_id)
        except MessageError:
            return
        if not isinstance(msg, m.Clock) or self.checks.reason(key, msg) or self.id not in msg.agents:
            return
        if msg.period <= self.state.applied_through:
            return
        self.local_mode = False
        self.state = self.state.replace(newest_clock=max(self.state.newest_clock, msg.period))
        self._rejoin(msg.period, "back from local control: the coordinator is alive")
        self.handle(key, payload)

    def stats(self) -> dict[str, Any]:
        st = self.state
        return dict(
            process=f"agent-{self.id}",
            agent=self.id,
            run_id=self.run_id,
            pid=os.getpid(),
            published=dict(self.bus.published),
            dropped_invalid=dict(self.inbox.dropped_invalid),
            dropped_by_reason=self.checks.counts(self.bus),
            applied_through=st.applied_through,
            local_mode=self.local_mode,
            local_reason=self.local_reason,
            stale_skipped=st.stale_skipped,
            rejoins=self.rejoins,
            resumed_from_period=self.resumed_from,
            solve_failures=st.solve_failures,
            q_s_gj=st.q_s_gj,
            doublets=[
                dict(warm=d.warm_well_id, cold=d.cold_well_id, active_from=d.active_from, design_volume_m3=d.volume_m3)
                for d in st.doublets
            ],
            volume_year=st.volume_year,
            injected_m3={w: round(v, 3) for w, v in st.injected_m3.items()},
            permits=list(st.permit_log),
            denials=st.denials,
            gave_up=st.gave_up,
            totals={k: round(v, 6) for k, v in st.totals.items()},
            round_timing_ms_median=_medians(self.timing),
            heavy_modules=sorted({n.split(".")[0] for n in list(sys.modules)} & HEAVY_MODULES),
        )

    def write_stats(self) -> None:
        write_stats(self.stats_file, self.stats())


# --------------------------------------------------------------------------- id claim


def claim_building_id(
    bus: Bus, keys: m.Keys, candidates: list[str], settle_s: float = 0.5, sleep: Callable[[float], None] = time.sleep
) -> str:
    """Pick a free building id for ``--id auto`` (scaled compose replicas).

    For each candidate that is neither alive nor already claimed, declare
    ``ates/<run>/claims/<id>/<nonce>``, wait ``settle_s`` for concurrent claims
    to propagate, and keep the id if our nonce is the smallest claim on it;
    otherwise withdraw and try the next. The winner keeps its claim token, so
    a replica that starts later skips the id.
    """
    nonce = os.urandom(6).hex()
    for cand in candidates:
        if bus.alive(keys.alive(cand), timeout_s=settle_s):
            continue
        if bus.alive(keys.claims(cand), timeout_s=settle_s):
            continue  # someone claimed it before us (the winner keeps its claim token)
        mine = keys.claim(cand, nonce)
        bus.declare_token(mine)
        sleep(settle_s)
        claims = bus.alive(keys.claims(cand), timeout_s=settle_s)
        holders = sorted(k.rsplit("/", 1)[-1] for k in claims)
        alive_now = bus.alive(keys.alive(cand), timeout_s=settle_s)
        if holders and holders[0] == nonce and not alive_now:
            log.info("claimed building id %s", cand)
            return cand
        bus.undeclare_token(mine)
    raise GridError(f"no free building id among {len(candidates)} scenario buildings")
