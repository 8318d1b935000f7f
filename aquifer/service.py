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
* Before each period it publishes a ``Forecast``: the attributed field
  carried forward under the latest accepted plans (:mod:`aquifer.forecast`).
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
"""

from __future__ import annotations

import collections
import inspect
import io
import logging
import math
import os
import pickle
import queue
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from aquifer.embedded import EmbeddedAquifer, FlowSolver
from aquifer.forecast import Forecaster, opposite_parts
from aquifer.interaction import SparseInteraction, interaction_matrix
from aquifer.metrics import system_efficiency
from aquifer.model import BoundarySpec, Well, WellKind, box_aquifer
from aquifer.permit_check import DesignWell, FieldSnapshot, design_schedule, predict_disturbance
from grid.errors import AquiferError, ConfigError, MessageError
from grid.protocol import messages as m
from grid.protocol import privacy
from grid.protocol.checks import MessageChecks
from grid.protocol.scenario import Scenario, periods_per_year
from grid.runtime.bus import Bus
from grid.runtime.proc import StopFlag, write_stats

log = logging.getLogger("aquifer.service")

SENDER = "aquifer"


def scenario_wells(sc: Scenario):
    wells = []
    for s in sc.sites:
        if s.warm_xy_m is None or s.cold_xy_m is None:  # not pre-placed
            continue
        wells.append(Well(s.warm_well_id, s.building_id, s.warm_xy_m[0], s.warm_xy_m[1], kind="warm"))
        wells.append(Well(s.cold_well_id, s.building_id, s.cold_xy_m[0], s.cold_xy_m[1], kind="cold"))
    return wells


def scenario_spec(sc: Scenario):
    """The scenario's :class:`aquifer.model.AquiferSpec` (wells included)."""
    a = sc.aquifer
    return box_aquifer(
        a.size_m,  # sized to the city (the paper's 1000 m by default)
        a.cell_size_m,
        name="paper2016" if a.size_m == 1000.0 else f"city_{a.size_m:.0f}m",
        wells=tuple(scenario_wells(sc)),
        ambient_temp_c=a.ambient_temp_c,
        layer_thickness_m=(a.thickness_m,),
        porosity=a.porosity,
        hydraulic_conductivity_m_per_d=a.hydraulic_conductivity_m_per_d,
        solid_density_kg_per_m3=a.solid_density_kg_per_m3,
        solid_heat_capacity_j_per_kg_k=a.solid_heat_capacity_j_per_kg_k,
        boundary=BoundarySpec(regional_gradient=a.regional_gradient),
    )


def make_model(sc: Scenario):
    """The stepping model of the scenario's backend."""
    spec = scenario_spec(sc)
    # the field split by source (building and kind of the injecting well): the simulated
    # disturbance at a well from other buildings' opposite wells and the field's forecast
    # (docs/coordination.md)
    groups = {w.well_id: source_group(w.building_id, w.kind) for w in spec.wells}
    if sc.aquifer.backend == "mf6":
        from aquifer.mf6_live import Mf6Aquifer  # lazy: flopy and libmf6 only here

        # MODFLOW 6 TDIS needs the number and length of the periods up front; the split by
        # source is carried by a shadow embedded model on the whole grid (aquifer.shadow)
        return Mf6Aquifer(spec, sc.periods, period_h=sc.period_h, attribution=groups)

    # with a thermal reach each group's part is carried only on a window around its wells
    reach = sc.aquifer.interaction_reach_factor * sc.design_radius_m
    return EmbeddedAquifer(spec, attribution=groups, attribution_reach_m=reach if reach > 0 else None)


def source_group(building_id: str, kind: str) -> str:
    return f"{building_id}:{kind}"


def field_disturbance_k(model) -> dict[str, float] | None:
    """Simulated |ΔT| at each well from other buildings' wells of the opposite kind [K].

    From the model's source-attributed field (:meth:`EmbeddedAquifer.attributed_delta_t_k`);
    None for a model without attribution.
    """
    if not hasattr(model, "attributed_delta_t_k"):
        return None
    out = {}
    for w in model.wells:
        parts = model.attributed_delta_t_k(w.well_id)
        if not parts:
            return None
        opposite = "cold" if w.kind == "warm" else "warm"
        out[w.well_id] = abs(
            sum(
                v for g, v in parts.items() if g.endswith(":" + opposite) and g != source_group(w.building_id, opposite)
            )
        )
    return out


def _finite(x: float | None) -> float | None:
    """A finite float, else None (signed values kept: a negative efficiency is a measurement)."""
    if x is None or not math.isfinite(x):
        return None
    return float(x)


def _takes_group(model) -> bool:
    """Does the model's add_well take an attribution group (both stepping backends do)?"""
    return "group" in inspect.signature(model.add_well).parameters


#: parts of the forecast smaller than this at a well are not sent (they change nothing) [K]
FORECAST_MIN_PART_K = 1e-5

#: version of the checkpoint's layout
CHECKPOINT_VERSION = 1
#: the service's attributes a checkpoint holds (besides the model)
_CHECKPOINTED = (
    "stepped",
    "wells_of",
    "active_from",
    "wells_added",
    "step_ms",
    "idle_wells",
    "max_simulated_disturbance_k",
    "max_linear_estimate_k",
    "disturbance_from_field",
    "clock_agents",
    "_interaction",
    "_g_abs",
)


class _Pickler(pickle.Pickler):
    """Pickles a model whose flow solver holds a SuperLU factorisation: the solver is rebuilt from
    its geometry on load (the same factorisation, so the same numbers)."""

    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is FlowSolver:
            return (FlowSolver, (obj.geom,))
        return NotImplemented


class AquiferService:
    def __init__(
        self,
        bus: Bus,
        scenario: Scenario,
        run_id: str,
        *,
        stats_file: str | None = None,
        model: Any = None,
        checkpoint: str | os.PathLike | None = None,
    ) -> None:
        self.bus = bus
        self.sc = scenario
        self.run_id = run_id
        self.keys = m.Keys(run_id)
        self.stats_file = stats_file
        t0 = time.perf_counter()
        self.model = model if model is not None else make_model(scenario)
        self.build_s = time.perf_counter() - t0
        self.events: queue.Queue = queue.Queue()
        self.applied: dict[int, dict[str, m.Applied]] = collections.defaultdict(dict)
        self.first_applied_t: dict[int, float] = {}
        self.decisions: dict[int, tuple[m.Decision, float]] = {}
        self.clock_agents: list[str] = []
        self.stepped = -1
        self.coord_alive = False
        self.coord_seen = False
        self.ended = False
        self.dropped_invalid: collections.Counter = collections.Counter()
        self.checks = MessageChecks(scenario, run_id)
        self.end_pending = False
        self.step_ms: list[float] = []
        self.forecast_ms: list[float] = []
        self.forecaster: Any = None  # aquifer.forecast.Forecaster, made on the first forecast
        self.idle_wells: dict[int, list[str]] = {}
        self._interaction: m.InteractionReply | None = None
        self._interaction_lock = threading.Lock()
        #: held while the model steps or gains wells, and while a permit check copies its field
        self._model_lock = threading.Lock()
        #: one permit check at a time, on its own flow solver (the model's is the main thread's)
        self._check_lock = threading.Lock()
        self._check_flow: Any = None
        self.permit_checks = 0
        self.permit_check_ms: list[float] = []
        #: the sparse, incremental coefficients (aquifer.interaction_reach_factor > 0)
        self._sparse: Any = None
        self.interaction_columns_computed = 0
        self.interaction_s = 0.0
        self._g_abs: np.ndarray | None = None
        self.max_simulated_disturbance_k = 0.0
        self.max_linear_estimate_k = 0.0
        self.disturbance_from_field = False
        self.site_of = {s.building_id: s for s in scenario.sites}
        #: building -> its well ids (pre-placed, then every granted permit)
        self.wells_of: dict[str, set[str]] = collections.defaultdict(set)
        for w in self.model.wells:
            self.wells_of[w.building_id].add(w.well_id)
        self.active_from: dict[str, int] = {w.well_id: 0 for w in self.model.wells}
        self.wells_added: list[dict[str, Any]] = []
        self.checkpoint = Path(checkpoint) if checkpoint else None
        self.checkpoint_ms: list[float] = []
        self.restored_from_period: int | None = None
        #: the published counts taken over from the checkpoint (the incarnations before this one)
        self.published_inherited: dict[str, int] = {}
        #: the last step's messages, (key, payload), until they are sent
        self._outbox: list[tuple[str, bytes]] = []
        if self.checkpoint is not None and self.checkpoint.exists():
            self.restore(self.checkpoint)

    # -- checkpoint / restart
    def save_checkpoint(self) -> None:
        """The whole state after period ``stepped``, written atomically (no-op without a checkpoint path)."""
        if self.checkpoint is None:
            return
        t0 = time.perf_counter()
        state = {name: getattr(self, name) for name in _CHECKPOINTED}
        # what this service has published so far (this incarnation and those before it): a restarted
        # one counts on from there, so published = recorded holds across the restart
        published = collections.Counter(self.bus.published)
        published.update(key for key, _ in self._outbox)  # counted here, sent right after the checkpoint
        state["published"] = dict(published)
        state["outbox"] = list(self._outbox)
        head = dict(version=CHECKPOINT_VERSION, run_id=self.run_id, scenario_sha256=self.sc.sha256)
        buf = io.BytesIO()
        try:
            _Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump((head, self.model, state))
        # pickling raises whatever an object's reduction raises (e.g. a backend holding C state,
        # libmf6): any failure only turns checkpoints off
        except Exception as exc:
            log.warning("the %s model cannot be checkpointed (%s); going on without", self.sc.aquifer.backend, exc)
            self.checkpoint = None
            return
        tmp = self.checkpoint.with_name(self.checkpoint.name + f".tmp{os.getpid()}")
        tmp.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(buf.getvalue())
        os.replace(tmp, self.checkpoint)
        self.checkpoint_ms.append((time.perf_counter() - t0) * 1000.0)

    def restore(self, path: Path) -> None:
        """Resume from a checkpoint of this run and scenario (else :class:`ConfigError`)."""
        try:
            head, model, state = pickle.loads(path.read_bytes())
        except Exception as exc:  # unpickling a damaged or foreign file can raise anything: a bad --checkpoint
            raise ConfigError("--checkpoint", str(path), f"a readable aquifer checkpoint ({exc})") from None
        want = dict(version=CHECKPOINT_VERSION, run_id=self.run_id, scenario_sha256=self.sc.sha256)
        if head != want:
            raise ConfigError("--checkpoint", str(path), f"a checkpoint of run {self.run_id} with this scenario")
        self.model = model
        inherited = state.pop("published", {})
        self._outbox = state.pop("outbox", [])  # sent again (uncounted) once attached: run()
        for name, value in state.items():
            setattr(self, name, value)
        self.bus.published.update(inherited)
        self.published_inherited = dict(inherited)
        if self._interaction is not None:
            # validated again: a checkpoint written before schema version 2 holds the reply with G dense
            self._interaction = m.InteractionReply.model_validate(
                {**self._interaction.__dict__, "schema_version": m.SCHEMA_VERSION}
            )
        self.restored_from_period = self.stepped
        log.info("resumed from the checkpoint of period %d (%s)", self.stepped, path)

    # -- transport
    def _on_sample(self, key: str, payload: bytes) -> None:
        self.events.put(("msg", key, payload, time.perf_counter()))

    def _on_coord(self, key: str, alive: bool) -> None:
        self.events.put(("coord", key, alive, time.perf_counter()))

    def attach(self) -> None:
        k = self.keys
        for kx in (k.applied_all, k.decision, k.clock, k.run_end, k.permit_reply_all):
            # history: a restarted aquifer still gets what was sent while it was down (publisher cache)
            self.bus.subscribe(kx, self._on_sample, history=True)
        self.bus.subscribe_liveliness(k.service_alive("coord"), self._on_coord)
        self.bus.declare_queryable(k.aquifer_interaction, self._on_query)
        self.bus.declare_queryable(k.aquifer_permit_check, self._on_permit_check)
        self.bus.declare_token(k.service_alive("aquifer"))

    def _env(self, period: int) -> dict[str, Any]:
        return dict(sender=SENDER, run_id=self.run_id, period=period, sim_time_h=max(period, 0) * self.sc.period_h)

    # -- interaction queries
    def interaction(self) -> m.InteractionReply:
        """G[j, i] of every well added so far (recomputed when the well set changed)."""
        with self._interaction_lock:
            wells = list(self.model.wells)
            if self._interaction is None or list(self._interaction.well_ids) != [w.well_id for w in wells]:
                t0 = time.perf_counter()
                if not wells:
                    self._interaction = m.InteractionReply(
                        **self._env(-1), well_ids=[], building_ids=[], kinds=[], g_k_per_gj=[]
                    )
                    self._g_abs = np.zeros((0, 0))
                    return self._interaction
                reach = self.sc.aquifer.interaction_reach_factor * self.sc.design_radius_m
                if reach > 0 and self.sc.aquifer.backend == "embedded":
                    # sparse and incremental: only the columns whose neighbourhood changed

                    if self._sparse is None:
                        self._sparse = SparseInteraction(
                            self.model.spec.with_wells(()), reach, volume_m3=self.sc.buildings.design_volume_m3
                        )
                    ids, g = [w.well_id for w in wells], self._sparse.update(wells)
                    self.interaction_columns_computed = self._sparse.columns_computed
                else:
                    ids, g = interaction_matrix(
                        self.model.spec,
                        wells,
                        volume_m3=self.sc.buildings.design_volume_m3,  # the permits' yearly volume
                        backend=self.sc.aquifer.backend,
                    )
                    self.interaction_columns_computed += len(ids)
                self.interaction_s += time.perf_counter() - t0
                by_id = {w.well_id: w for w in wells}
                g = np.asarray(g, dtype=float)
                if not np.all(np.isfinite(g)):
                    raise AquiferError("interaction coefficients hold NaN or infinite values")
                # on the wire sparse: the coefficients beyond the thermal reach are exactly zero
                self._interaction = m.InteractionReply.from_matrix(
                    g,
                    well_ids=list(ids),
                    building_ids=[by_id[i].building_id for i in ids],
                    kinds=[by_id[i].kind for i in ids],
                    **self._env(-1),
                )
                self._g_abs = np.abs(g)
                log.info(
                    "interaction coefficients of %d wells (%d nonzero) in %.2f s",
                    len(ids),
                    len(self._interaction.g_k_per_gj),
                    time.perf_counter() - t0,
                )
            return self._interaction

    def _on_query(self, key: str, payload: bytes) -> list[tuple[str, bytes]]:
        return [(self.keys.aquifer_interaction, self.interaction().to_bytes())]

    # -- permit checks
    def permit_check(self, req: m.PermitCheck) -> m.PermitCheckReply:
        """The predicted disturbance of ``req``'s candidate doublet (aquifer.permit_check), or a
        reply with the error that kept it from one."""
        env = self._env(max(self.stepped, -1))
        base = dict(**env, agent_id=req.agent_id, request_no=req.request_no)
        if not hasattr(self.model, "_attr_groups"):
            return m.PermitCheckReply(
                **base, error=f"the {self.sc.aquifer.backend} model has no source attribution: no prediction"
            )
        with self._check_lock:
            t0 = time.perf_counter()
            try:
                if self._check_flow is None:
                    self._check_flow = FlowSolver(self.model.geom)
                with self._model_lock:
                    snap = FieldSnapshot.of(self.model, flow_solver=self._check_flow)
                    first = int(self.model.period)  # the periods stepped so far: the next one's index
                cand_ids = {c.well_id for c in req.candidates}
                wells = [
                    DesignWell(
                        w.well_id,
                        w.building_id,
                        w.kind,
                        w.x_m,
                        w.y_m,
                        w.volume_m3,
                        w.active_from_period,
                        candidate,
                        w.storage_volume_m3,
                        w.recovery_volume_m3,
                    )
                    for ws, candidate in ((req.wells, False), (req.candidates, True))
                    for w in ws
                    if candidate or w.well_id not in cand_ids
                ]
                ppy = periods_per_year(self.sc.period_h)
                schedule = design_schedule(
                    first,
                    req.years * ppy,
                    periods_per_year=ppy,
                    start_week=self.sc.demand.start_week,
                    periods_per_step=req.periods_per_step,
                )
                reach = self.sc.aquifer.interaction_reach_factor * self.sc.design_radius_m
                a = self.sc.aquifer
                pred = predict_disturbance(
                    snap,
                    wells,
                    schedule,
                    period_h=self.sc.period_h,
                    warm_inj_temp_c=a.warm_injection_temp_c,
                    cold_inj_temp_c=a.cold_injection_temp_c,
                    reach_m=reach if reach > 0 else None,
                    tvd=a.forecast_tvd,
                )
            except (ConfigError, AquiferError) as exc:
                log.warning("permit check of %s request %d: %s", req.agent_id, req.request_no, exc)
                return m.PermitCheckReply(**base, error=str(exc)[:256])
            ms = (time.perf_counter() - t0) * 1e3
        self.permit_checks += 1
        self.permit_check_ms.append(ms)
        return m.PermitCheckReply(
            **base,
            well_ids=list(pred.well_ids),
            max_disturbance_k=[round(float(v), 6) for v in pred.max_disturbance_k],
            added_k=[round(float(v), 6) for v in pred.added_k],
            at_period=[int(p) for p in pred.at_period],
            steps=pred.steps,
            compute_ms=ms,
        )

    def _on_permit_check(self, key: str, payload: bytes) -> list[tuple[str, bytes]]:
        qkey = self.keys.aquifer_permit_check
        try:
            req = m.decode(payload, expected=m.PermitCheck)
        except MessageError as exc:
            self.dropped_invalid[qkey] += 1
            self.checks.count_invalid(exc)
            log.warning("dropped invalid permit check: %s", exc)
            return []
        why = self.checks.reason(qkey, req)
        if why:
            self.dropped_invalid[qkey] += 1
            self.checks.drop(qkey, why, SENDER)
            return []
        assert isinstance(req, m.PermitCheck)
        return [(qkey, self.permit_check(req).to_bytes())]

    # -- message handling
    def handle(self, ev: tuple) -> None:
        kind, key, value, t_recv = ev
        if kind == "coord":
            if value:
                self.coord_alive = self.coord_seen = True
            elif self.coord_alive:
                self.coord_alive = False
                if self.end_pending:
                    self.ended = True  # the early RunEnd was the coordinator's: it has left
                if self.ended or self.stepped >= self.sc.periods - 1:
                    return  # the run is over; the coordinator simply left
                log.warning("coordinator gone: stepping on the agents' local moves")
                self.bus.publish(
                    self.keys.notice(SENDER),
                    m.Notice(
                        **self._env(self.stepped + 1),
                        level="warning",
                        text="coordinator gone; the aquifer steps on the agents' local moves",
                    ),
                )
            return
        try:
            msg = m.decode_on_key(key, value, self.run_id)
            if isinstance(msg, (m.Applied, m.PermitReply)):
                if key.split("/")[-2] != msg.agent_id or msg.agent_id not in self.site_of:
                    raise MessageError(f"agent_id {msg.agent_id!r} does not match the key or the scenario")
            if isinstance(msg, m.Applied):
                foreign = {w.well_id for w in msg.wells} - self.wells_of[msg.agent_id]
                if foreign:
                    raise MessageError(f"{msg.agent_id} applied flows to wells that are not its own: {sorted(foreign)}")
                early = [w.well_id for w in msg.wells if w.flow_m3_per_h and self.active_from[w.well_id] > msg.period]
                if early:
                    raise MessageError(f"{msg.agent_id} pumps wells before they are built: {early}")
        except MessageError as exc:
            self.dropped_invalid[key] += 1
            self.checks.count_invalid(exc)
            log.warning("dropped invalid message on %s: %s", key, exc)
            return
        why = self.checks.reason(
            key, msg, doublets=len(self.wells_of[msg.agent_id]) // 2 if isinstance(msg, m.Applied) else None
        )
        if why:  # grid.protocol.checks: sender, run, period, bounds, horizon
            self.dropped_invalid[key] += 1
            self.checks.drop(key, why, SENDER)
            return
        if isinstance(msg, m.Applied):
            if msg.period > self.stepped:
                self.applied[msg.period][msg.agent_id] = msg
                self.first_applied_t.setdefault(msg.period, t_recv)
        elif isinstance(msg, m.Decision):
            self.decisions[msg.period] = (msg, t_recv)
        elif isinstance(msg, m.Clock):
            self.clock_agents = list(msg.agents)
        elif isinstance(msg, m.PermitReply):
            self.add_doublet(msg)
        elif isinstance(msg, m.RunEnd):
            if msg.periods_completed < self.sc.periods and self.coord_alive:
                self.end_pending = True  # an early end is final once the coordinator is gone (a forged one is not)
                return
            self.ended = True

    def ready(self, k: int, now: float) -> bool:
        """May period k be stepped now? (see module doc)"""
        got = self.applied.get(k, {})
        applied_deadline_s = self.sc.coordination.applied_deadline_ms / 1000.0
        if k in self.decisions:
            dec, t_dec = self.decisions[k]
            expect = set(dec.accepted_u_m3_per_h) - set(dec.missing_agents)
            return expect <= set(got) or now - t_dec >= applied_deadline_s
        if self.coord_seen and not self.coord_alive and got:
            expect = set(self.clock_agents) or set(self.site_of)
            return expect <= set(got) or now - self.first_applied_t[k] >= applied_deadline_s
        return False

    def add_doublet(self, rep: m.PermitReply) -> None:
        """A granted permit's two wells join the model now (idle until they are built)."""
        if not rep.granted or rep.warm_well_id is None or rep.cold_well_id is None:
            return
        if rep.warm_well_id in self.active_from or rep.cold_well_id in self.active_from:
            return  # a repeated reply

        doublet: tuple[tuple[str, WellKind, tuple[float, float] | None], ...] = (
            (rep.warm_well_id, "warm", rep.warm_xy_m),
            (rep.cold_well_id, "cold", rep.cold_xy_m),
        )
        for wid, kind, xy in doublet:
            if xy is None:
                return
            try:
                with self._model_lock:
                    self.model.add_well(
                        Well(wid, rep.agent_id, float(xy[0]), float(xy[1]), kind=kind),
                        **({"group": source_group(rep.agent_id, kind)} if _takes_group(self.model) else {}),
                    )
            except ConfigError as exc:
                self.dropped_invalid[self.keys.permit_reply(rep.agent_id)] += 1
                log.warning("permit reply for %s: well %s not added: %s", rep.agent_id, wid, exc)
                return
            self.wells_of[rep.agent_id].add(wid)
            self.active_from[wid] = rep.active_from_period
            self.wells_added.append(
                dict(
                    well_id=wid,
                    building_id=rep.agent_id,
                    kind=kind,
                    x_m=xy[0],
                    y_m=xy[1],
                    active_from_period=rep.active_from_period,
                    added_after_period=self.stepped,
                )
            )
        log.info(
            "doublet %s / %s of %s added (pumps from period %d)",
            rep.warm_well_id,
            rep.cold_well_id,
            rep.agent_id,
            rep.active_from_period,
        )

    def systems(self) -> list[m.SystemState]:
        """Each building's signed recovery efficiency over all its wells (so far and last full year)."""
        amb = self.sc.aquifer.ambient_temp_c
        ppy = periods_per_year(self.sc.period_h)
        out = []
        for b in sorted(self.wells_of):
            series = []
            for wid in sorted(self.wells_of[b]):
                w = self.model.spec.well(wid)
                h = self.model.well_history(wid)
                vol = h["flow_m3_per_h"] * h["period_h"]
                v_in, v_out = np.where(vol > 0, vol, 0.0), np.where(vol < 0, -vol, 0.0)
                t_in = np.where(vol > 0, h["temp_in_c"], amb)
                series.append((w.sign, h["temp_out_c"], v_out, t_in, v_in))
            out.append(
                m.SystemState(
                    building_id=b,
                    doublets=sum(
                        1
                        for wid in self.wells_of[b]
                        if self.active_from[wid] <= self.stepped + 1 and wid.endswith("-warm")
                    ),
                    recovery_efficiency=_finite(system_efficiency(series, amb, "so_far", ppy)),
                    recovery_efficiency_year=_finite(system_efficiency(series, amb, "year", ppy)),
                )
            )
        return out

    # -- stepping
    def step(self, k: int) -> m.AquiferState:
        got = self.applied.pop(k, {})
        flows: dict[str, float] = {}
        temps: dict[str, float] = {}
        for ap in got.values():
            for w in ap.wells:
                flows[w.well_id] = w.flow_m3_per_h
                if w.flow_m3_per_h > 0:
                    temps[w.well_id] = w.inj_temp_c
        idle = sorted(set(self.site_of) - set(got))
        if idle:
            self.idle_wells[k] = idle
        t0 = time.perf_counter()
        try:
            with self._model_lock:
                res = self.model.step(flows, temps, period_h=self.sc.period_h)
            met = self.model.metrics(periods_per_year(self.sc.period_h))
        except (ConfigError, AquiferError) as exc:
            raise AquiferError(f"period {k}: aquifer step failed: {exc}") from exc
        step_ms = (time.perf_counter() - t0) * 1000.0
        self.step_ms.append(step_ms)
        wells = []
        stored = {}
        field = field_disturbance_k(self.model)
        for wid, wm in met.wells.items():
            if self.active_from.get(wid, 0) > k:
                continue  # permitted, not built yet
            stored[wid] = abs(float(wm.stored_energy_gj))
            wells.append(
                m.WellState(
                    well_id=wid,
                    building_id=wm.building_id,
                    kind=wm.kind,
                    x_m=self.model.spec.well(wid).x_m,
                    y_m=self.model.spec.well(wid).y_m,
                    temp_c=float(wm.temp_c),
                    flow_m3_per_h=float(res.well_flow_m3_per_h.get(wid, 0.0)),
                    stored_volume_m3=float(wm.stored_volume_m3),
                    thermal_radius_m=max(0.0, float(wm.thermal_radius_volume_m)),
                    thermal_radius_field_m=max(0.0, float(wm.thermal_radius_field_m)),
                    recovery_efficiency=_finite(wm.recovery_efficiency),
                    recovery_efficiency_year=_finite(
                        wm.recovery_efficiency_by_year[-1] if wm.recovery_efficiency_by_year else None
                    ),
                    disturbance_k=field.get(wid, 0.0) if field else 0.0,
                )
            )
        linear = self._disturbance(stored)
        self.max_linear_estimate_k = max(self.max_linear_estimate_k, linear)
        if field:
            simulated = max(field.values(), default=0.0)
            self.max_simulated_disturbance_k = max(self.max_simulated_disturbance_k, simulated)
            self.disturbance_from_field = True
        state = m.AquiferState(
            **self._env(k),
            wells=wells,
            subsurface_use_fraction=min(1.0, max(0.0, float(met.subsurface_use_fraction))),
            energy_balance_error=abs(float(res.energy_balance_error)),
            ambient_temp_c=self.sc.aquifer.ambient_temp_c,
            step_ms=step_ms,
            max_interaction_disturbance_k=simulated if field else linear,
            disturbance_from_field=bool(field),
            systems=self.systems(),
            disturbed_subsurface_m3=max(0.0, float(met.disturbed_volume_m3)),
            forecast_follows=self.forecast_expected(k),
        )
        out: list[tuple[str, m.Message]] = []
        if self.sc.security.per_building_keys:
            # each building its own wells, the public the area's figures (grid.protocol.privacy); first, so
            # a building has its wells before the coordinator, which waits for the full state, goes on
            for b in sorted(set(self.site_of) | set(self.wells_of)):
                out.append((self.keys.wells_of(b), privacy.wells_for(state, b)))
            out.append((self.keys.aquifer_summary, privacy.aquifer_summary(state)))
        out.append((self.keys.aquifer_state, state))
        if (k + 1) % self.sc.aquifer.field_every == 0 or k == self.sc.periods - 1:
            fld = m.AquiferField.from_array(self.model.delta_t_field_k(), self.model.extent_m, **self._env(k))
            out.append((self.keys.aquifer_field, fld))
        self.stepped = k
        fc = self._forecast_or_none(k)
        if fc is not None:
            out.append((self.keys.aquifer_forecast, fc))
        self.decisions.pop(k, None)
        # exactly once across a restart: the period's messages go into the checkpoint, counted, before
        # they are sent; a successor resumed from it sends them again, byte for byte, uncounted (the
        # recorder keeps one of two equal messages on a key, the receivers take a period's state once)
        self._outbox = [(key, msg.to_bytes()) for key, msg in out]
        self.save_checkpoint()
        self._send_outbox(count=True)
        log.info(
            "period %d stepped in %.0f ms (%d wells flowing%s)",
            k,
            step_ms,
            len(flows),
            f", idle: {', '.join(idle)}" if idle else "",
        )
        return state

    def baseline_flows(self, k: int, steps: int) -> list[dict[str, float]]:
        """The well flows of steps 1..``steps`` after period k under Decision k's accepted plans,
        shifted one step (the plant splits a building's pump flow equally over its built
        doublets: + u / n into the warm wells, - u / n into the cold ones) [m³/h]."""
        got = self.decisions.get(k)
        plans = got[0].planned_flow_m3_per_h if got is not None else {}
        out: list[dict[str, float]] = []
        for h in range(steps):
            period = k + 1 + h
            flows: dict[str, float] = {}
            for b, u in plans.items():
                if not u:
                    continue
                q = float(u[min(h + 1, len(u) - 1)])
                built = [w for w in self.wells_of.get(b, ()) if self.active_from.get(w, 0) <= period]
                warm = [w for w in built if self.model.spec.well(w).kind == "warm"]
                cold = [w for w in built if self.model.spec.well(w).kind == "cold"]
                n = min(len(warm), len(cold))
                if n == 0 or q == 0.0:
                    continue
                for w in warm:
                    flows[w] = q / n
                for w in cold:
                    flows[w] = -q / n
            out.append(flows)
        return out

    def forecast_expected(self, k: int) -> bool:
        """Will a forecast follow the state of period k (the conditions of :meth:`forecast`)?"""
        return (
            self.sc.coordination.forecast_periods > 0
            and k + 1 < self.sc.periods
            and getattr(self.model, "attributed_model", lambda: None)() is not None
            and any(self.active_from.get(w.well_id, 0) <= k + 1 for w in self.model.wells)
        )

    def forecast(self, k: int) -> m.Forecast | None:
        """The field carried forward from the end of period k (aquifer.forecast), or None
        (forecasts off, no attribution in the model, no well built, the run's last period).
        Both backends answer it from the field split by source: the embedded model's own, or
        MODFLOW 6's field split by its shadow (``attributed_model``, aquifer.shadow)."""
        if not self.forecast_expected(k):
            return None

        # the whole forecast horizon, also where it reaches past the run's end (the plans do too): the
        # coupling set keeps one shape
        steps = self.sc.coordination.forecast_periods
        built = [w for w in self.model.wells if self.active_from.get(w.well_id, 0) <= k + 1]
        a = self.sc.aquifer
        temps = {w.well_id: (a.warm_injection_temp_c if w.kind == "warm" else a.cold_injection_temp_c) for w in built}
        if self.forecaster is None:
            reach = a.forecast_reach_factor * self.sc.design_radius_m
            self.forecaster = Forecaster(reach if reach > 0 else None)
        fc = self.forecaster.forecast(
            self.model.attributed_model(),
            self.baseline_flows(k, steps),
            {w.well_id: temps.get(w.well_id, a.ambient_temp_c) for w in self.model.wells},
            self.sc.period_h,
            substeps=a.forecast_substeps,
            tvd=a.forecast_tvd,
        )
        ids = {w.well_id for w in built}
        parts = opposite_parts(
            fc, {w.well_id: w.building_id for w in self.model.wells}, {w.well_id: w.kind for w in self.model.wells}
        )
        well_ids = [w for w in fc.well_ids if w in ids]
        sources = []
        rows = []
        for r, wid in enumerate(well_ids):
            mine = parts[wid]
            total = np.zeros(steps)
            for label, series in mine.items():
                total += series
                b, _, kind = label.rpartition(":")
                if np.max(np.abs(series)) > FORECAST_MIN_PART_K:
                    sources.append(
                        m.ForecastSource(well=r, building_id=b, kind=kind, part_k=[round(float(v), 7) for v in series])  # type: ignore[arg-type]
                    )
            rows.append([round(float(v), 7) for v in np.abs(total)])
        self.forecast_ms.append(fc.compute_ms)
        got = self.decisions.get(k)
        return m.Forecast(
            **self._env(k + 1),
            steps=steps,
            baseline_period=k if got is not None else -1,
            well_ids=well_ids,
            disturbance_k=rows,
            sources=sources,
            compute_ms=fc.compute_ms,
        )

    def _forecast_or_none(self, k: int) -> m.Forecast | None:
        try:
            return self.forecast(k)
        except (ConfigError, AquiferError) as exc:
            log.warning("period %d: no forecast: %s", k + 1, exc)
            return None

    def _send_outbox(self, *, count: bool) -> None:
        """Send the last step's messages (:meth:`step`); ``count=False``: a resumed service sends what its
        checkpoint holds again, already counted there."""
        for key, payload in self._outbox:
            self.bus.publish_raw(key, payload)
            if not count:
                self.bus.published[key] -= 1
        self._outbox = []
        write_stats(self.stats_file, self.stats())

    def _disturbance(self, stored_gj: dict[str, float]) -> float:
        """Largest |G| * E estimate at a well from other buildings' opposite wells [K]."""
        rep = self._interaction
        if rep is None or self._g_abs is None:
            return 0.0
        e = np.array([stored_gj.get(w, 0.0) for w in rep.well_ids])
        b = np.asarray(rep.building_ids)
        kinds = np.asarray(rep.kinds)
        mask = (b[:, None] != b[None, :]) & (kinds[:, None] != kinds[None, :])
        return float(((self._g_abs * mask) @ e).max()) if e.size else 0.0

    def run(self, stop: StopFlag) -> dict[str, Any]:
        last_stats = 0.0
        if self._outbox:  # resumed: the checkpointed step's messages may not all have gone out
            log.info(
                "sending the %d messages of period %d again (from the checkpoint)", len(self._outbox), self.stepped
            )
            self._send_outbox(count=False)
        while not stop.is_set():
            try:
                ev = self.events.get(timeout=0.05)
                self.handle(ev)
                while True:
                    try:
                        self.handle(self.events.get_nowait())
                    except queue.Empty:
                        break
            except queue.Empty:
                pass
            while self.stepped + 1 < self.sc.periods and self.ready(self.stepped + 1, time.perf_counter()):
                self.step(self.stepped + 1)
            if time.monotonic() - last_stats > 1.0:
                write_stats(self.stats_file, self.stats())
                last_stats = time.monotonic()
            if self.ended and self.events.empty():
                break
            if self.stepped >= self.sc.periods - 1 and not self.coord_alive:
                break
        stats = self.stats()
        write_stats(self.stats_file, stats)
        close = getattr(self.model, "close", None)
        if callable(close):
            close()  # MODFLOW 6: finalised, and its temporary workspace removed
        return stats

    def stats(self) -> dict[str, Any]:
        st = sorted(self.step_ms)
        return dict(
            process="aquifer",
            run_id=self.run_id,
            pid=os.getpid(),
            published=dict(self.bus.published),
            published_inherited=dict(self.published_inherited),
            dropped_invalid=dict(self.dropped_invalid),
            dropped_by_reason=self.checks.counts(self.bus),
            periods_stepped=self.stepped + 1,
            build_s=round(self.build_s, 3),
            step_ms_median=st[len(st) // 2] if st else None,
            step_ms_max=st[-1] if st else None,
            forecast_ms_median=float(np.median(self.forecast_ms)) if self.forecast_ms else None,
            forecasts=len(self.forecast_ms),
            idle_agents={str(k): v for k, v in self.idle_wells.items()},
            max_energy_balance_error=float(getattr(self.model, "max_energy_balance_error", 0.0)),
            max_simulated_disturbance_k=self.max_simulated_disturbance_k if self.disturbance_from_field else None,
            max_linear_disturbance_estimate_k=self.max_linear_estimate_k,
            max_attribution_error_k=float(getattr(self.model, "max_attribution_error_k", 0.0)),
            # the MODFLOW 6 backend's shadow attribution (aquifer.shadow); None on the embedded one
            max_shadow_correction_k=getattr(self.model, "max_shadow_correction_k", None),
            max_unattributed_k=getattr(self.model, "max_unattributed_k", None),
            wells_added=self.wells_added,
            backend=getattr(self.model, "backend", None),
            interaction_backend=self.sc.aquifer.backend if self._interaction is not None else None,
            checkpoint=str(self.checkpoint) if self.checkpoint else None,
            checkpoint_ms_median=sorted(self.checkpoint_ms)[len(self.checkpoint_ms) // 2]
            if self.checkpoint_ms
            else None,
            restored_from_period=self.restored_from_period,
            interaction_columns_computed=self.interaction_columns_computed,
            interaction_s=round(self.interaction_s, 3),
            permit_checks=self.permit_checks,
            permit_check_ms_median=float(np.median(self.permit_check_ms)) if self.permit_check_ms else None,
            permit_check_ms_max=max(self.permit_check_ms, default=None),
        )
