"""The period's end in the aquifer service: step the model on the applied flows, then the messages.

The driver calls, for period k once :func:`aquifer.service_inputs.ready` says so,

1. :func:`period_inputs`: the applied flows and injection temperatures of k
   (the buildings that did not apply are idle that period);
2. :func:`step_model`: the model stepped one period on them (the driver times
   it and holds its lock);
3. :func:`period_end`: the :class:`grid.protocol.outbox.Step` with the
   messages of k, in order: per building its wells and the public summary
   (with ``security.per_building_keys``), ``AquiferState``, every
   ``aquifer.field_every`` periods the ``AquiferField``, and the ``Forecast``
   of the next period.

None of them touches a bus, a clock or a thread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from aquifer.metrics import system_efficiency
from aquifer.scenario_model import field_disturbance_k
from aquifer.service_forecast import forecast_expected, forecast_or_none
from aquifer.service_state import ServiceState, env
from grid.errors import AquiferError, ConfigError
from grid.protocol import messages as m
from grid.protocol import privacy
from grid.protocol.outbox import Outgoing, Step
from grid.protocol.scenario import periods_per_year


@dataclass(frozen=True)
class PeriodInputs:
    """What the buildings applied in one period: well flows [m³/h], injection temperatures [°C]."""

    flows_m3_per_h: dict[str, float]
    inj_temps_c: dict[str, float]
    #: the buildings that did not apply (their wells idle)
    idle: list[str]


@dataclass(frozen=True)
class ModelStep:
    """The model's answer to one period: its step result and its metrics after it."""

    result: Any
    metrics: Any


def _finite(x: float | None) -> float | None:
    """A finite float, else None (signed values kept: a negative efficiency is a measurement)."""
    if x is None or not math.isfinite(x):
        return None
    return float(x)


def period_inputs(state: ServiceState, k: int) -> PeriodInputs:
    """Period k's applied flows, taken out of the state (the idle buildings noted)."""
    got = state.applied.pop(k, {})
    flows: dict[str, float] = {}
    temps: dict[str, float] = {}
    for ap in got.values():
        for w in ap.wells:
            flows[w.well_id] = w.flow_m3_per_h
            if w.flow_m3_per_h > 0:
                temps[w.well_id] = w.inj_temp_c
    idle = sorted(set(state.site_of) - set(got))
    if idle:
        state.idle_wells[k] = idle
    return PeriodInputs(flows, temps, idle)


def step_model(state: ServiceState, k: int, inputs: PeriodInputs) -> ModelStep:
    """The model stepped one period on ``inputs`` (a failure is an :class:`AquiferError` naming k)."""
    try:
        res = state.model.step(inputs.flows_m3_per_h, inputs.inj_temps_c, period_h=state.sc.period_h)
        met = state.model.metrics(periods_per_year(state.sc.period_h))
    except (ConfigError, AquiferError) as exc:
        raise AquiferError(f"period {k}: aquifer step failed: {exc}") from exc
    return ModelStep(res, met)


def _well_states(
    state: ServiceState, k: int, stepped: ModelStep, field: dict[str, float] | None
) -> tuple[list[m.WellState], dict[str, float]]:
    """The built wells after period k, and their stored energy |E| [GJ]."""
    wells = []
    stored = {}
    spec = state.model.spec
    for wid, wm in stepped.metrics.wells.items():
        if state.active_from.get(wid, 0) > k:
            continue  # permitted, not built yet
        stored[wid] = abs(float(wm.stored_energy_gj))
        wells.append(
            m.WellState(
                well_id=wid,
                building_id=wm.building_id,
                kind=wm.kind,
                x_m=spec.well(wid).x_m,
                y_m=spec.well(wid).y_m,
                temp_c=float(wm.temp_c),
                flow_m3_per_h=float(stepped.result.well_flow_m3_per_h.get(wid, 0.0)),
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
    return wells, stored


def linear_disturbance_k(state: ServiceState, stored_gj: dict[str, float]) -> float:
    """Largest |G| * E estimate at a well from other buildings' opposite wells [K]."""
    rep = state.interaction
    if rep is None or state.g_abs is None:
        return 0.0
    e = np.array([stored_gj.get(w, 0.0) for w in rep.well_ids])
    b = np.asarray(rep.building_ids)
    kinds = np.asarray(rep.kinds)
    mask = (b[:, None] != b[None, :]) & (kinds[:, None] != kinds[None, :])
    return float(((state.g_abs * mask) @ e).max()) if e.size else 0.0


def systems(state: ServiceState) -> list[m.SystemState]:
    """Each building's signed recovery efficiency over all its wells (so far and last full year)."""
    amb = state.sc.aquifer.ambient_temp_c
    ppy = periods_per_year(state.sc.period_h)
    out = []
    for b in sorted(state.wells_of):
        series = []
        for wid in sorted(state.wells_of[b]):
            w = state.model.spec.well(wid)
            h = state.model.well_history(wid)
            vol = h["flow_m3_per_h"] * h["period_h"]
            v_in, v_out = np.where(vol > 0, vol, 0.0), np.where(vol < 0, -vol, 0.0)
            t_in = np.where(vol > 0, h["temp_in_c"], amb)
            series.append((w.sign, h["temp_out_c"], v_out, t_in, v_in))
        out.append(
            m.SystemState(
                building_id=b,
                doublets=sum(
                    1
                    for wid in state.wells_of[b]
                    if state.active_from[wid] <= state.stepped + 1 and wid.endswith("-warm")
                ),
                recovery_efficiency=_finite(system_efficiency(series, amb, "so_far", ppy)),
                recovery_efficiency_year=_finite(system_efficiency(series, amb, "year", ppy)),
            )
        )
    return out


def aquifer_state(state: ServiceState, k: int, stepped: ModelStep, step_ms: float) -> m.AquiferState:
    """Period k's ``AquiferState`` (the disturbance maxima of the run updated)."""
    field = field_disturbance_k(state.model)
    wells, stored = _well_states(state, k, stepped, field)
    linear = linear_disturbance_k(state, stored)
    state.max_linear_estimate_k = max(state.max_linear_estimate_k, linear)
    simulated = 0.0
    if field:
        simulated = max(field.values(), default=0.0)
        state.max_simulated_disturbance_k = max(state.max_simulated_disturbance_k, simulated)
        state.disturbance_from_field = True
    met, res = stepped.metrics, stepped.result
    return m.AquiferState(
        **env(state, k),
        wells=wells,
        subsurface_use_fraction=min(1.0, max(0.0, float(met.subsurface_use_fraction))),
        energy_balance_error=abs(float(res.energy_balance_error)),
        ambient_temp_c=state.sc.aquifer.ambient_temp_c,
        step_ms=step_ms,
        max_interaction_disturbance_k=simulated if field else linear,
        disturbance_from_field=bool(field),
        systems=systems(state),
        disturbed_subsurface_m3=max(0.0, float(met.disturbed_volume_m3)),
        forecast_follows=forecast_expected(state, k),
    )


def period_end(state: ServiceState, k: int, stepped: ModelStep, step_ms: float) -> Step[ServiceState]:
    """Period k stepped (``stepped``, in ``step_ms`` on the driver's clock): the state moves on to k
    and the step carries the period's messages, in the order they go out. The forecast from the
    end of k is the next step (:func:`period_forecast`): the state goes out first, so that the
    next period's clock and the buildings' first plans do not wait for the forecast."""
    state.step_ms.append(step_ms)
    aq = aquifer_state(state, k, stepped, step_ms)
    keys = state.keys
    out: list[Outgoing] = []
    if state.sc.security.per_building_keys:
        # each building its own wells, the public the area's figures (grid.protocol.privacy); first, so
        # a building has its wells before the coordinator, which waits for the full state, goes on
        for b in sorted(set(state.site_of) | set(state.wells_of)):
            out.append(Outgoing(keys.wells_of(b), privacy.wells_for(aq, b)))
        out.append(Outgoing(keys.aquifer_summary, privacy.aquifer_summary(aq)))
    out.append(Outgoing(keys.aquifer_state, aq))
    if (k + 1) % state.sc.aquifer.field_every == 0 or k == state.sc.periods - 1:
        fld = m.AquiferField.from_array(state.model.delta_t_field_k(), state.model.extent_m, **env(state, k))
        out.append(Outgoing(keys.aquifer_field, fld))
    state.stepped = k
    return Step(state, tuple(out))


def period_forecast(state: ServiceState, k: int) -> Step[ServiceState]:
    """The field carried forward from the end of period k (:func:`forecast_or_none`), sent after the
    period's state (its ``forecast_follows`` says whether to wait for it); made once per period, after
    which the period's decision is dropped."""
    state.forecasted = k
    fc = forecast_or_none(state, k)  # under period k's decision: the plans it carries the field with
    state.decisions.pop(k, None)
    return Step(state, () if fc is None else (Outgoing(state.keys.aquifer_forecast, fc),))


def forecast_due(state: ServiceState) -> bool:
    """The last period stepped still owes its forecast (a service resumed between the two steps)."""
    return state.stepped >= 0 and state.forecasted < state.stepped and forecast_expected(state, state.stepped)
