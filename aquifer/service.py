"""The aquifer behind the bus: applies the agents' flows period by period.

``python -m aquifer --connect tcp/127.0.0.1:7447 --run-id RUN --scenario smoke``

* Builds the scenario's aquifer (the paper's 1000 m x 1000 m x 20 m confined
  aquifer, :func:`aquifer.model.paper_aquifer`) with every building's warm and
  cold well at the scenario's positions, on the embedded backend (or MODFLOW 6
  through FloPy when ``aquifer.backend = "mf6"``; flopy is imported only then).
* Collects ``Applied`` messages. Period k is stepped once the coordinator's
  ``Decision`` for k is in and every agent it expects (accepted and not
  missing) has applied, or ``coordination.applied_deadline_ms`` after the
  decision (a silent agent's wells are idle that period). Without a
  coordinator (its token gone) the agents of the last clock are expected and
  the deadline runs from the first ``Applied`` of the period.
* After each step publishes ``AquiferState`` (per well: temperature, flow,
  stored volume, thermal radii, recovery efficiency; subsurface use and the
  disturbed volume, the cells with |ΔT| > 0.5 K; energy balance error; step time) and every ``aquifer.field_every`` periods an
  ``AquiferField`` snapshot (T - T_ambient, float32).
* The model carries its temperature field split by source (building and
  kind of the injecting well; the MODFLOW 6 backend through a shadow
  embedded model that splits MODFLOW 6's field, :mod:`aquifer.shadow`), so
  each ``WellState`` has the *simulated* disturbance from other buildings'
  opposite wells (``disturbance_k``) and
  ``AquiferState.max_interaction_disturbance_k`` is their largest
  (``disturbance_from_field``); a model without attribution reports the
  linear estimate sum |G| * stored energy.
* After each period's state it publishes a ``Forecast`` for the next: the
  attributed field carried forward under the latest accepted plans
  (:mod:`aquifer.forecast`), as a step of its own, so that the next clock and
  the buildings' round-0 plans go on while it is made.
* Checkpoints: with ``checkpoint`` (``--checkpoint PATH``; the launcher uses
  ``DIR/aquifer.ckpt``) its whole state — the stepping model with its
  temperature field, history and attribution, the wells added by permits,
  its counters — is written atomically after every period; a service started
  with an existing checkpoint of the same run and scenario resumes from it,
  and its subscribers take the publishers' cache (``history``), so the
  ``Decision`` / ``Applied`` messages of the periods it missed still reach it.
  The field after a restart equals the field without one. The MODFLOW 6
  backend cannot be checkpointed (its state lives in libmf6): it runs without.
* Answers interaction queries on ``ates/<run>/aquifer/interaction`` with an
  ``InteractionReply`` (G[j, i], K per GJ, its nonzeros in coordinate form),
  computed once from unit-response runs (:func:`aquifer.interaction.interaction_matrix`)
  and cached.
* Answers permit checks (``buildings.permit_rule = "predicted"``) on
  ``ates/<run>/aquifer/permit_check``: the query's payload is a ``PermitCheck``
  (a candidate doublet and every permitted well), the reply a
  ``PermitCheckReply`` with, per well near the candidate, the largest
  disturbance over the next years with every doublet on its design schedule
  (:mod:`aquifer.permit_check`), computed on a copy of the field beside the
  running model (an invalid query is dropped and counted, not answered).

The logic is a state plus pure transitions (:mod:`aquifer.service_state`,
:mod:`aquifer.service_inputs`, :mod:`aquifer.period_end`,
:mod:`aquifer.service_forecast`, :mod:`aquifer.service_queries`; the model from
the scenario: :mod:`aquifer.scenario_model`). :class:`AquiferService` is their
driver on Zenoh: it queues what arrives, hands it to the transitions with the
time it arrived, steps a period when it is ready, publishes what the steps
return, holds the locks the query threads need and writes the checkpoint
(:mod:`aquifer.checkpoint`).
"""

from __future__ import annotations

import collections
import logging
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from aquifer.checkpoint import checkpoint_bytes, checkpoint_head, read_checkpoint, write_atomically
from aquifer.embedded import FlowSolver
from aquifer.period_end import forecast_due, period_end, period_forecast, period_inputs, step_model
from aquifer.scenario_model import make_model
from aquifer.service_inputs import on_coordinator, on_sample, ready, subscriptions
from aquifer.service_queries import check_permit, decode_permit_check, interaction_reply
from aquifer.service_state import CHECKPOINTED, ServiceState, new_state
from grid.protocol import messages as m
from grid.protocol.outbox import Step
from grid.protocol.scenario import Scenario
from grid.runtime.bus import Bus
from grid.runtime.proc import StopFlag, write_stats

log = logging.getLogger("aquifer.service")

#: an event of the queue: ("msg", key, payload, t_recv) or ("coord", key, alive, t_recv)
Event = tuple[str, str, Any, float]


class AquiferService:
    """The aquifer service's driver on the bus: moves messages between Zenoh and the transitions."""

    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        run_id: str,
        *,
        stats_file: str | None = None,
        model: Any = None,
        checkpoint: str | os.PathLike[str] | None = None,
    ) -> None:
        self.bus = bus
        self.sc = scenario
        self.run_id = run_id
        self.stats_file = stats_file
        t0 = time.perf_counter()
        model = model if model is not None else make_model(scenario)
        self.build_s = time.perf_counter() - t0
        self.state: ServiceState = new_state(scenario, run_id, model)
        self.events: queue.Queue[Event] = queue.Queue()
        self._interaction_lock = threading.Lock()
        #: held while the model steps or gains wells, and while a permit check copies its field
        self._model_lock = threading.Lock()
        #: one permit check at a time, on its own flow solver (the model's is the main thread's)
        self._check_lock = threading.Lock()
        self._check_flow: FlowSolver | None = None
        self.checkpoint = Path(checkpoint) if checkpoint else None
        self.checkpoint_ms: list[float] = []
        self.restored_from_period: int | None = None
        #: the published counts taken over from the checkpoint (the incarnations before this one)
        self.published_inherited: dict[str, int] = {}
        #: the last step's messages, (key, payload), until they are sent
        self._outbox: list[tuple[str, bytes]] = []
        if self.checkpoint is not None and self.checkpoint.exists():
            self.restore(self.checkpoint)

    @property
    def model(self) -> Any:
        """The stepping model (held by the state)."""
        return self.state.model

    # -- checkpoint / restart
    def save_checkpoint(self, counted: list[tuple[str, bytes]] | None = None) -> None:
        """The whole state after period ``stepped``, written atomically (no-op without a checkpoint path).

        Its outbox is what a successor sends again; ``counted``: the part of it not sent yet, counted
        here (default: all of it)."""
        if self.checkpoint is None:
            return
        t0 = time.perf_counter()
        fields = {name: getattr(self.state, name) for name in CHECKPOINTED}
        # what this service has published so far (this incarnation and those before it): a restarted
        # one counts on from there, so published = recorded holds across the restart
        published = collections.Counter(self.bus.published)
        published.update(key for key, _ in (self._outbox if counted is None else counted))  # sent right after
        fields["published"] = dict(published)
        fields["outbox"] = list(self._outbox)
        try:
            data = checkpoint_bytes(checkpoint_head(self.run_id, self.sc.sha256), self.state.model, fields)
        # pickling raises whatever an object's reduction raises (e.g. a backend holding C state,
        # libmf6): any failure only turns checkpoints off
        except Exception as exc:
            log.warning("the %s model cannot be checkpointed (%s); going on without", self.sc.aquifer.backend, exc)
            self.checkpoint = None
            return
        write_atomically(self.checkpoint, data)
        self.checkpoint_ms.append((time.perf_counter() - t0) * 1000.0)

    def restore(self, path: Path) -> None:
        """Resume from a checkpoint of this run and scenario (else :class:`ConfigError`)."""
        model, fields = read_checkpoint(path, checkpoint_head(self.run_id, self.sc.sha256), self.run_id)
        self.state.model = model
        inherited = fields.pop("published", {})
        self._outbox = fields.pop("outbox", [])  # sent again (uncounted) once attached: run()
        for name, value in fields.items():
            setattr(self.state, name, value)
        self.bus.published.update(inherited)
        self.published_inherited = dict(inherited)
        if self.state.interaction is not None:
            # validated again: a checkpoint written before schema version 2 holds the reply with G dense
            self.state.interaction = m.InteractionReply.model_validate(
                {**self.state.interaction.__dict__, "schema_version": m.SCHEMA_VERSION}
            )
        self.restored_from_period = self.state.stepped
        log.info("resumed from the checkpoint of period %d (%s)", self.state.stepped, path)

    # -- transport
    def _on_sample(self, key: str, payload: bytes) -> None:
        self.events.put(("msg", key, payload, time.perf_counter()))

    def _on_coord(self, key: str, alive: bool) -> None:
        self.events.put(("coord", key, alive, time.perf_counter()))

    def attach(self) -> None:
        k = self.state.keys
        for kx in subscriptions(k):
            # history: a restarted aquifer still gets what was sent while it was down (publisher cache)
            self.bus.subscribe(kx, self._on_sample, history=True)
        self.bus.subscribe_liveliness(k.service_alive("coord"), self._on_coord)
        self.bus.declare_queryable(k.aquifer_interaction, self._on_query)
        self.bus.declare_queryable(k.aquifer_permit_check, self._on_permit_check)
        self.bus.declare_token(k.service_alive("aquifer"))

    def _publish(self, step: Step[ServiceState]) -> None:
        for out in step.send:
            self.bus.publish(out.key, out.message)

    # -- queries (on the bus's threads)
    def interaction(self) -> m.InteractionReply:
        """G[j, i] of every well added so far (recomputed when the well set changed)."""
        with self._interaction_lock:
            t0 = time.perf_counter()
            rep, computed = interaction_reply(self.state)
            if computed:
                self.state.interaction_s += time.perf_counter() - t0
                log.info(
                    "interaction coefficients of %d wells (%d nonzero) in %.2f s",
                    len(rep.well_ids),
                    len(rep.g_k_per_gj),
                    time.perf_counter() - t0,
                )
            return rep

    def _on_query(self, key: str, payload: bytes) -> list[tuple[str, bytes]]:
        return [(self.state.keys.aquifer_interaction, self.interaction().to_bytes())]

    def permit_check(self, req: m.PermitCheck) -> m.PermitCheckReply:
        """The predicted disturbance of ``req``'s candidate doublet (aquifer.permit_check), or a
        reply with the error that kept it from one."""
        with self._check_lock:
            reply, self._check_flow = check_permit(self.state, req, self._check_flow, self._model_lock)
        return reply

    def _on_permit_check(self, key: str, payload: bytes) -> list[tuple[str, bytes]]:
        req = decode_permit_check(self.state, payload)
        if req is None:
            return []
        return [(self.state.keys.aquifer_permit_check, self.permit_check(req).to_bytes())]

    # -- the main thread
    def handle(self, ev: Event) -> None:
        """One queued event: the coordinator's token, or a sample (received at ``t_recv``)."""
        kind, key, value, t_recv = ev
        if kind == "coord":
            self._publish(on_coordinator(self.state, bool(value)))
            return
        with self._model_lock:  # a granted permit adds its wells to the model
            step = on_sample(self.state, key, value, t_recv)
        self._publish(step)

    def step(self, k: int) -> m.AquiferState:
        """Step period k and send its messages (checkpointed first: exactly once across a restart)."""
        inputs = period_inputs(self.state, k)
        t0 = time.perf_counter()
        with self._model_lock:
            stepped = step_model(self.state, k, inputs)
        step_ms = (time.perf_counter() - t0) * 1000.0
        out = period_end(self.state, k, stepped, step_ms)
        # exactly once across a restart: the period's messages go into the checkpoint, counted, before
        # they are sent; a successor resumed from it sends them again, byte for byte, uncounted (the
        # recorder keeps one of two equal messages on a key, the receivers take a period's state once)
        period_msgs = self._checkpoint_and_send(out)
        idle = inputs.idle
        log.info(
            "period %d stepped in %.0f ms (%d wells flowing%s)",
            k,
            step_ms,
            len(inputs.flows_m3_per_h),
            f", idle: {', '.join(idle)}" if idle else "",
        )
        state = next(o.message for o in out.send if o.key == self.state.keys.aquifer_state)
        assert isinstance(state, m.AquiferState)
        # the forecast after the state: the next clock and the buildings' first plans go on meanwhile
        self._checkpoint_and_send(period_forecast(self.state, k), sent_before=period_msgs)
        return state

    def _checkpoint_and_send(
        self, step: Step[ServiceState], sent_before: list[tuple[str, bytes]] | None = None
    ) -> list[tuple[str, bytes]]:
        """Exactly once across a restart: a step's messages go into the checkpoint, counted, before
        they are sent; a successor resumed from it sends them again, byte for byte, uncounted (the
        recorder keeps one of two equal messages on a key, the receivers take a period's state once).
        ``sent_before``: the period's messages already sent, kept in the checkpoint's outbox too, so
        that a successor sends the whole period again. Returns the period's messages so far."""
        new = [(o.key, o.message.to_bytes()) for o in step.send]
        before = list(sent_before or [])
        if not new:
            return before
        self._outbox = before + new
        self.save_checkpoint(counted=new)
        self._outbox = new
        self._send_outbox(count=True)
        return before + new

    def _send_outbox(self, *, count: bool) -> None:
        """Send the last step's messages (:meth:`step`); ``count=False``: a resumed service sends what its
        checkpoint holds again, already counted there."""
        for key, payload in self._outbox:
            self.bus.publish_raw(key, payload)
            if not count:
                self.bus.published[key] -= 1
        self._outbox = []
        write_stats(self.stats_file, self.stats())

    def _drain_events(self) -> None:
        """Handle what has arrived (waiting up to 50 ms for the first event)."""
        try:
            self.handle(self.events.get(timeout=0.05))
        except queue.Empty:
            return
        while True:
            try:
                self.handle(self.events.get_nowait())
            except queue.Empty:
                return

    def run(self, stop: StopFlag) -> dict[str, Any]:
        last_stats = 0.0
        st = self.state
        if self._outbox:  # resumed: the checkpointed step's messages may not all have gone out
            log.info("sending the %d messages of period %d again (from the checkpoint)", len(self._outbox), st.stepped)
            resent = list(self._outbox)
            self._send_outbox(count=False)
            if forecast_due(st):  # resumed between a period's state and its forecast
                self._checkpoint_and_send(period_forecast(st, st.stepped), sent_before=resent)
        while not stop.is_set():
            self._drain_events()
            while st.stepped + 1 < self.sc.periods and ready(st, st.stepped + 1, time.perf_counter()):
                self.step(st.stepped + 1)
            if time.monotonic() - last_stats > 1.0:
                write_stats(self.stats_file, self.stats())
                last_stats = time.monotonic()
            if st.ended and self.events.empty():
                break
            if st.stepped >= self.sc.periods - 1 and not st.coord_alive:
                break
        stats = self.stats()
        write_stats(self.stats_file, stats)
        close = getattr(st.model, "close", None)
        if callable(close):
            close()  # MODFLOW 6: finalised, and its temporary workspace removed
        return stats

    def stats(self) -> dict[str, Any]:
        st = self.state
        step_ms = sorted(st.step_ms)
        model = st.model
        return dict(
            process="aquifer",
            run_id=self.run_id,
            pid=os.getpid(),
            published=dict(self.bus.published),
            published_inherited=dict(self.published_inherited),
            dropped_invalid=dict(st.dropped_invalid),
            dropped_by_reason=st.checks.counts(self.bus),
            periods_stepped=st.stepped + 1,
            build_s=round(self.build_s, 3),
            step_ms_median=step_ms[len(step_ms) // 2] if step_ms else None,
            step_ms_max=step_ms[-1] if step_ms else None,
            forecast_ms_median=float(np.median(st.forecast_ms)) if st.forecast_ms else None,
            forecasts=len(st.forecast_ms),
            idle_agents={str(k): v for k, v in st.idle_wells.items()},
            max_energy_balance_error=float(getattr(model, "max_energy_balance_error", 0.0)),
            max_simulated_disturbance_k=st.max_simulated_disturbance_k if st.disturbance_from_field else None,
            max_linear_disturbance_estimate_k=st.max_linear_estimate_k,
            max_attribution_error_k=float(getattr(model, "max_attribution_error_k", 0.0)),
            # the MODFLOW 6 backend's shadow attribution (aquifer.shadow); None on the embedded one
            max_shadow_correction_k=getattr(model, "max_shadow_correction_k", None),
            max_unattributed_k=getattr(model, "max_unattributed_k", None),
            wells_added=st.wells_added,
            backend=getattr(model, "backend", None),
            interaction_backend=self.sc.aquifer.backend if st.interaction is not None else None,
            checkpoint=str(self.checkpoint) if self.checkpoint else None,
            checkpoint_ms_median=sorted(self.checkpoint_ms)[len(self.checkpoint_ms) // 2]
            if self.checkpoint_ms
            else None,
            restored_from_period=self.restored_from_period,
            interaction_columns_computed=st.interaction_columns_computed,
            interaction_s=round(st.interaction_s, 3),
            permit_checks=st.permit_checks,
            permit_check_ms_median=float(np.median(st.permit_check_ms)) if st.permit_check_ms else None,
            permit_check_ms_max=max(st.permit_check_ms, default=None),
        )
