"""The forecast the aquifer service publishes before each period (docs/coordination.md).

The attributed field carried forward from the end of a period under the latest
accepted plans (:mod:`aquifer.forecast`), as the ``Forecast`` message: per
built well the disturbance from other buildings' opposite wells, and its parts
by source. Pure functions of the :class:`~aquifer.service_state.ServiceState`.
"""

from __future__ import annotations

import logging

import numpy as np

from aquifer.forecast import Forecaster, opposite_parts
from aquifer.service_state import ServiceState, env
from grid.errors import AquiferError, ConfigError
from grid.protocol import messages as m

log = logging.getLogger("aquifer.service")

#: parts of the forecast smaller than this at a well are not sent (they change nothing) [K]
FORECAST_MIN_PART_K = 1e-5


def baseline_flows(state: ServiceState, k: int, steps: int) -> list[dict[str, float]]:
    """The well flows of steps 1..``steps`` after period k under Decision k's accepted plans,
    shifted one step (the plant splits a building's pump flow equally over its built
    doublets: + u / n into the warm wells, - u / n into the cold ones) [m³/h]."""
    got = state.decisions.get(k)
    plans = got[0].planned_flow_m3_per_h if got is not None else {}
    out: list[dict[str, float]] = []
    for h in range(steps):
        period = k + 1 + h
        flows: dict[str, float] = {}
        for b, u in plans.items():
            if not u:
                continue
            q = float(u[min(h + 1, len(u) - 1)])
            built = [w for w in state.wells_of.get(b, ()) if state.active_from.get(w, 0) <= period]
            warm = [w for w in built if state.model.spec.well(w).kind == "warm"]
            cold = [w for w in built if state.model.spec.well(w).kind == "cold"]
            n = min(len(warm), len(cold))
            if n == 0 or q == 0.0:
                continue
            for w in warm:
                flows[w] = q / n
            for w in cold:
                flows[w] = -q / n
        out.append(flows)
    return out


def forecast_expected(state: ServiceState, k: int) -> bool:
    """Will a forecast follow the state of period k (the conditions of :func:`forecast`)?"""
    return (
        state.sc.coordination.forecast_periods > 0
        and k + 1 < state.sc.periods
        and getattr(state.model, "attributed_model", lambda: None)() is not None
        and any(state.active_from.get(w.well_id, 0) <= k + 1 for w in state.model.wells)
    )


def forecast(state: ServiceState, k: int) -> m.Forecast | None:
    """The field carried forward from the end of period k (aquifer.forecast), or None
    (forecasts off, no attribution in the model, no well built, the run's last period).
    Both backends answer it from the field split by source: the embedded model's own, or
    MODFLOW 6's field split by its shadow (``attributed_model``, aquifer.shadow)."""
    if not forecast_expected(state, k):
        return None

    # the whole forecast horizon, also where it reaches past the run's end (the plans do too): the
    # coupling set keeps one shape
    steps = state.sc.coordination.forecast_periods
    model = state.model
    built = [w for w in model.wells if state.active_from.get(w.well_id, 0) <= k + 1]
    a = state.sc.aquifer
    temps = {w.well_id: (a.warm_injection_temp_c if w.kind == "warm" else a.cold_injection_temp_c) for w in built}
    if state.forecaster is None:
        reach = a.forecast_reach_factor * state.sc.design_radius_m
        state.forecaster = Forecaster(reach if reach > 0 else None)
    fc = state.forecaster.forecast(
        model.attributed_model(),
        baseline_flows(state, k, steps),
        {w.well_id: temps.get(w.well_id, a.ambient_temp_c) for w in model.wells},
        state.sc.period_h,
        substeps=a.forecast_substeps,
        tvd=a.forecast_tvd,
    )
    ids = {w.well_id for w in built}
    parts = opposite_parts(
        fc, {w.well_id: w.building_id for w in model.wells}, {w.well_id: w.kind for w in model.wells}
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
    state.forecast_ms.append(fc.compute_ms)
    got = state.decisions.get(k)
    return m.Forecast(
        **env(state, k + 1),
        steps=steps,
        baseline_period=k if got is not None else -1,
        well_ids=well_ids,
        disturbance_k=rows,
        sources=sources,
        compute_ms=fc.compute_ms,
    )


def forecast_or_none(state: ServiceState, k: int) -> m.Forecast | None:
    """:func:`forecast`, or None (logged) when the model cannot carry the field forward."""
    try:
        return forecast(state, k)
    except (ConfigError, AquiferError) as exc:
        log.warning("period %d: no forecast: %s", k + 1, exc)
        return None
