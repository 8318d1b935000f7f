"""The aquifer service's answers to queries: the interaction coefficients and permit checks.

* :func:`interaction_reply`: G[j, i] of every well added so far (K per GJ,
  sparse on the wire), computed once from unit-response runs
  (:func:`aquifer.interaction.interaction_matrix`, or incrementally by
  :class:`aquifer.interaction.SparseInteraction` within the thermal reach) and
  cached in the state until the well set changes.
* A permit check (``buildings.permit_rule = "predicted"``):
  :func:`decode_permit_check` (an invalid query is dropped and counted, not
  answered), :func:`permit_check_refusal` (a model without attribution cannot
  predict), :func:`permit_prediction` on a :class:`FieldSnapshot` the driver
  copied beside the running model, and :func:`permit_check_reply`;
  :func:`check_permit` is all of it for one query.

Pure functions of the :class:`~aquifer.service_state.ServiceState`: the driver
holds the locks and measures the compute times.
"""

from __future__ import annotations

import logging
import time
from contextlib import AbstractContextManager, nullcontext
from typing import Any

import numpy as np

from aquifer.embedded import FlowSolver
from aquifer.interaction import SparseInteraction, interaction_matrix
from aquifer.permit_check import DesignWell, FieldSnapshot, PermitPrediction, design_schedule, predict_disturbance
from aquifer.service_state import SENDER, ServiceState, env
from grid.errors import AquiferError, ConfigError, MessageError
from grid.protocol import messages as m
from grid.protocol.scenario import periods_per_year

log = logging.getLogger("aquifer.service")


def interaction_reply(state: ServiceState) -> tuple[m.InteractionReply, bool]:
    """G[j, i] of every well added so far, and whether it was computed now (recomputed when the
    well set changed, else the cached reply)."""
    wells = list(state.model.wells)
    if state.interaction is not None and list(state.interaction.well_ids) == [w.well_id for w in wells]:
        return state.interaction, False
    if not wells:
        state.interaction = m.InteractionReply(**env(state, -1), well_ids=[], building_ids=[], kinds=[], g_k_per_gj=[])
        state.g_abs = np.zeros((0, 0))
        return state.interaction, False
    sc = state.sc
    reach = sc.aquifer.interaction_reach_factor * sc.design_radius_m
    if reach > 0 and sc.aquifer.backend == "embedded":
        # sparse and incremental: only the columns whose neighbourhood changed
        if state.sparse is None:
            state.sparse = SparseInteraction(
                state.model.spec.with_wells(()), reach, volume_m3=sc.buildings.design_volume_m3
            )
        ids, g = [w.well_id for w in wells], state.sparse.update(wells)
        state.interaction_columns_computed = state.sparse.columns_computed
    else:
        ids, g = interaction_matrix(
            state.model.spec,
            wells,
            volume_m3=sc.buildings.design_volume_m3,  # the permits' yearly volume
            backend=sc.aquifer.backend,
        )
        state.interaction_columns_computed += len(ids)
    by_id = {w.well_id: w for w in wells}
    g = np.asarray(g, dtype=float)
    if not np.all(np.isfinite(g)):
        raise AquiferError("interaction coefficients hold NaN or infinite values")
    # on the wire sparse: the coefficients beyond the thermal reach are exactly zero
    state.interaction = m.InteractionReply.from_matrix(
        g,
        well_ids=list(ids),
        building_ids=[by_id[i].building_id for i in ids],
        kinds=[by_id[i].kind for i in ids],
        **env(state, -1),
    )
    state.g_abs = np.abs(g)
    return state.interaction, True


def decode_permit_check(state: ServiceState, payload: bytes) -> m.PermitCheck | None:
    """The permit check of a query, or None (dropped and counted: invalid or implausible)."""
    qkey = state.keys.aquifer_permit_check
    try:
        req = m.decode(payload, expected=m.PermitCheck)
    except MessageError as exc:
        state.dropped_invalid[qkey] += 1
        state.checks.count_invalid(exc)
        log.warning("dropped invalid permit check: %s", exc)
        return None
    why = state.checks.reason(qkey, req)
    if why:
        state.dropped_invalid[qkey] += 1
        state.checks.drop(qkey, why, SENDER)
        return None
    assert isinstance(req, m.PermitCheck)
    return req


def _reply_base(state: ServiceState, req: m.PermitCheck, period: int) -> dict[str, Any]:
    return dict(**env(state, period), agent_id=req.agent_id, request_no=req.request_no)


def permit_check_refusal(state: ServiceState, req: m.PermitCheck, period: int) -> m.PermitCheckReply | None:
    """The reply to a check the model cannot answer (no source attribution), else None."""
    if hasattr(state.model, "_attr_groups"):
        return None
    return m.PermitCheckReply(
        **_reply_base(state, req, period),
        error=f"the {state.sc.aquifer.backend} model has no source attribution: no prediction",
    )


def permit_prediction(state: ServiceState, req: m.PermitCheck, snap: FieldSnapshot, first: int) -> PermitPrediction:
    """The predicted disturbance of ``req``'s candidate doublet (aquifer.permit_check) from the field
    ``snap`` after ``first`` periods, every doublet on its design schedule (a failure raises
    :class:`grid.errors.ConfigError` or :class:`grid.errors.AquiferError`)."""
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
    sc = state.sc
    ppy = periods_per_year(sc.period_h)
    schedule = design_schedule(
        first,
        req.years * ppy,
        periods_per_year=ppy,
        start_week=sc.demand.start_week,
        periods_per_step=req.periods_per_step,
    )
    reach = sc.aquifer.interaction_reach_factor * sc.design_radius_m
    a = sc.aquifer
    return predict_disturbance(
        snap,
        wells,
        schedule,
        period_h=sc.period_h,
        warm_inj_temp_c=a.warm_injection_temp_c,
        cold_inj_temp_c=a.cold_injection_temp_c,
        reach_m=reach if reach > 0 else None,
        tvd=a.forecast_tvd,
    )


def permit_check_error(state: ServiceState, req: m.PermitCheck, period: int, error: str) -> m.PermitCheckReply:
    """The reply to a check whose prediction failed with ``error``."""
    return m.PermitCheckReply(**_reply_base(state, req, period), error=error[:256])


def permit_check_reply(
    state: ServiceState, req: m.PermitCheck, period: int, pred: PermitPrediction, ms: float
) -> m.PermitCheckReply:
    """The reply with ``pred``, computed in ``ms`` (the check counted)."""
    state.permit_checks += 1
    state.permit_check_ms.append(ms)
    return m.PermitCheckReply(
        **_reply_base(state, req, period),
        well_ids=list(pred.well_ids),
        max_disturbance_k=[round(float(v), 6) for v in pred.max_disturbance_k],
        added_k=[round(float(v), 6) for v in pred.added_k],
        at_period=[int(p) for p in pred.at_period],
        steps=pred.steps,
        compute_ms=ms,
    )


def check_permit(
    state: ServiceState,
    req: m.PermitCheck,
    flow_solver: FlowSolver | None,
    model_lock: AbstractContextManager[Any] | None = None,
) -> tuple[m.PermitCheckReply, FlowSolver | None]:
    """The answer to a permit check, and the flow solver the checks re-use (made on the first).

    The refusal of a model that cannot predict, or the prediction on a snapshot
    of the field (taken under ``model_lock`` when the model runs beside it), or
    the error that kept it from one. The time it took is measured into the reply.
    """
    period = max(state.stepped, -1)
    refusal = permit_check_refusal(state, req, period)
    if refusal is not None:
        return refusal, flow_solver
    t0 = time.perf_counter()
    try:
        if flow_solver is None:
            flow_solver = FlowSolver(state.model.geom)
        with model_lock or nullcontext():
            snap = FieldSnapshot.of(state.model, flow_solver=flow_solver)
            first = int(state.model.period)  # the periods stepped so far: the next one's index
        pred = permit_prediction(state, req, snap, first)
    except (ConfigError, AquiferError) as exc:
        log.warning("permit check of %s request %d: %s", req.agent_id, req.request_no, exc)
        return permit_check_error(state, req, period, str(exc)), flow_solver
    ms = (time.perf_counter() - t0) * 1e3
    return permit_check_reply(state, req, period, pred, ms), flow_solver
