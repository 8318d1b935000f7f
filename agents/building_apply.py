"""The plant's period: an accepted move applied to the building, and the ``Applied`` it reports.

:func:`apply_period` is the pure step behind a ``BuildingDecision`` (and a
period under local control): the plant (:func:`agents.plant.apply_flow`)
serves the period's actual demand with the accepted flow, on the wells'
measured temperatures and within the permits' yearly volumes when the grid
is two-way coupled, and the building's store, volume counts and totals move
on. With the model plant (not coupled) the doublet's two wells are
:func:`well_flows`.
"""

from __future__ import annotations

import logging
from typing import Any

from agents.building_state import BuildingSetup, BuildingState, active_doublets, roll_volume_year, volume_left_m3
from agents.forecast import unforeseen_gj
from agents.mpc import CostWeights, stage_cost
from agents.plant import PlantOutcome, apply_flow, injection_temp_violations
from grid.protocol import messages as m
from grid.protocol.outbox import Outgoing, Step
from grid.protocol.scenario import BuildingSite

log = logging.getLogger(__name__)

__all__ = ["apply_period", "well_flows"]


def well_flows(
    site: BuildingSite, u_m3_per_h: float, warm_temp_c: float, cold_temp_c: float, ambient_temp_c: float
) -> list[m.WellFlow]:
    """The doublet's two well flows for a pump flow u (docs/runtime.md).

    u > 0 (charging): the cold well extracts |u| and the warm well injects
    |u| at ``warm_temp_c``; u < 0 the reverse, the cold well injecting at
    ``cold_temp_c``. An extracting well's ``inj_temp_c`` is not used by the
    aquifer; it is set to the ambient temperature.
    """
    u = float(u_m3_per_h)
    warm = m.WellFlow(
        well_id=site.warm_well_id, kind="warm", flow_m3_per_h=u, inj_temp_c=warm_temp_c if u > 0 else ambient_temp_c
    )
    cold = m.WellFlow(
        well_id=site.cold_well_id, kind="cold", flow_m3_per_h=-u, inj_temp_c=cold_temp_c if u < 0 else ambient_temp_c
    )
    return [warm, cold]


def _coupled_plant(
    setup: BuildingSetup, state: BuildingState, k: int, u: float, demand_gj: float
) -> tuple[BuildingState, PlantOutcome, list[m.WellFlow], dict[str, Any]]:
    """The two-way coupled plant of period k: its outcome, its wells, the Applied message's extra
    fields, and the state with the wells' injected volumes, the totals and the backup history."""
    sc = setup.scenario
    b = sc.buildings
    warm_c, cold_c, amb_c = setup.temps_c
    active = active_doublets(state, k)
    params = state.model_params
    left = volume_left_m3(setup, state, k)
    state = roll_volume_year(setup, state, k)
    out = apply_flow(
        params,
        state.q_s_gj,
        u,
        demand_gj,
        doublets=active,
        well_temps_c=dict(state.well_temps_c),
        warm_inj_c=warm_c,
        cold_inj_c=cold_c,
        ambient_c=amb_c,
        backup_capacity_gj=b.backup_capacity_gj,
        heating_supply_temp_c=b.heating_supply_temp_c,
        free_cooling_limit_c=b.free_cooling_limit_c,
        chiller_eer=sc.ghg.chiller_eer,
        volume_left_m3=left,
        hourly_demand_gj=None if setup.demand.hourly_net_gj is None else setup.demand.hourly_net_gj[k],
        max_injection_temp_c=setup.max_injection_temp_c,
    )
    injected = dict(state.injected_m3)
    for w in out.wells:
        if w.flow_m3_per_h > 0:
            injected[w.well_id] = injected.get(w.well_id, 0.0) + w.flow_m3_per_h * sc.period_h
    wells = [
        m.WellFlow(
            well_id=w.well_id,
            kind=w.kind,
            flow_m3_per_h=w.flow_m3_per_h,
            inj_temp_c=w.inj_temp_c,
            extract_temp_c=w.extract_temp_c,
        )
        for w in out.wells
    ]
    extra: dict[str, Any] = dict(
        ground_energy_gj=out.ground_energy_gj,
        clamped_gj=out.clamped_gj,
        unmet_gj=out.unmet_gj,
        doublets=len(active),
        model_delta_t_k=params.delta_t_aq_k if active else None,
        backup_electricity_gj=out.backup_electricity_gj,
        clamped_volume_m3=out.clamped_volume_m3,
        cop=out.cop,
    )
    totals = dict(state.totals)
    for name in ("clamped_gj", "unmet_gj", "ground_energy_gj", "clamped_volume_m3"):
        totals[name] += extra[name]
    _log_clamps(setup.building_id, k, u, out)
    state = state.replace(
        injected_m3=injected,
        totals=totals,
        backup_history=(*state.backup_history, (out.backup_gj + out.unmet_gj, abs(demand_gj))),
    )
    return state, out, wells, extra


def _log_clamps(building_id: str, k: int, u: float, out: PlantOutcome) -> None:
    if out.clamped_volume_m3 > 1e-6:
        log.info(
            "%s: period %d: %.0f m3 clamped to keep the wells' yearly permit volumes",
            building_id,
            k,
            out.clamped_volume_m3,
        )
    if out.clamped_gj > 1e-9:
        log.info(
            "%s: period %d: accepted flow %.1f m3/h clamped to %.1f (%.1f GJ the building could not use)",
            building_id,
            k,
            u,
            out.u_m3_per_h,
            out.clamped_gj,
        )


def apply_period(
    setup: BuildingSetup,
    state: BuildingState,
    k: int,
    u_m3_per_h: float,
    *,
    local_only: bool,
    weights: CostWeights | None,
) -> Step[BuildingState]:
    """Apply the accepted move of period k (Algorithm 1, step 3): the plant serves the actual demand,
    the store advances, and the ``Applied`` goes out. ``weights`` (the MPC's, None without a model)
    price the period's stage cost."""
    u = u_m3_per_h
    plan = state.plan if state.plan is not None and state.plan.period == k else None
    d = float(setup.demand_gj[k])  # the actual demand: the plant serves it, whatever was forecast
    fc = float(plan.forecast_gj[0]) if plan is not None and plan.forecast_gj else float(setup.forecast(k)[0])
    extra: dict[str, Any] = {}
    if setup.coupled:
        state, out, wells, extra = _coupled_plant(setup, state, k, u, d)
    else:
        modes = (plan.s_h[0], plan.s_n[0]) if plan else (0, 0)
        out = apply_flow(state.model_params, state.q_s_gj, u, d, modes=modes)
        wells = well_flows(setup.site, out.u_m3_per_h, *setup.temps_c)
    totals = dict(state.totals)
    too_warm = injection_temp_violations(wells, setup.max_injection_temp_c)
    if too_warm:
        totals["injection_temp_violations"] += too_warm
        log.warning(
            "%s: period %d: %d well(s) injected above the %.1f C limit (aquifer.max_injection_temp_c)",
            setup.building_id,
            k,
            too_warm,
            setup.max_injection_temp_c,
        )
    unplanned = min(out.backup_gj, unforeseen_gj(d, fc))
    totals["forecast_error_gj"] += abs(d - fc)
    totals["unplanned_backup_gj"] += unplanned
    params = state.model_params
    cost = (
        stage_cost(weights, params, out.backup_gj, state.q_s_gj, out.u_m3_per_h, out.s_h)
        if weights is not None
        else None
    )
    applied = m.Applied(
        **setup.envelope(k),
        agent_id=setup.building_id,
        u_m3_per_h=out.u_m3_per_h,
        wells=wells,
        demand_gj=d,
        delivered_heat_gj=out.delivered_heat_gj,
        delivered_cold_gj=out.delivered_cold_gj,
        backup_gj=out.backup_gj,
        electricity_gj=out.electricity_gj,
        q_s_gj=state.q_s_gj,
        energy_in_gj=out.energy_in_gj,
        s_h=out.s_h,
        s_n=out.s_n,
        status=(plan.status if plan else "no-plan")[:64],
        solve_ms=plan.solve_ms if plan else 0.0,
        local_only=local_only,
        stage_cost=cost,
        forecast_gj=fc,
        unplanned_backup_gj=unplanned,
        **setup.period_weather(k),
        **extra,
    )
    state = state.replace(q_s_gj=out.q_next_gj, applied_through=k, totals=totals)
    return Step(state, (Outgoing(setup.keys.applied(setup.building_id), applied),))
