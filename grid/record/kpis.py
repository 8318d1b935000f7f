"""Key performance indicators of a run, computed from its MCAP trace.

One row per period (``kpis.csv``):

=========================  =====================================================
``period``                 period index k
``agents_applied``         agents whose ``Applied`` of k is in the trace
``demand_gj``              sum of |demand| of those agents [GJ]
``ates_delivered_gj``      heat + cold delivered by the ATES systems [GJ]
``backup_gj``              demand left to backup boilers / chillers [GJ]
``demand_met_frac``        (ATES + backup) / demand: below 1 when the backup's
                           capacity (``buildings.backup_capacity_gj``) ran out
``unmet_gj``               demand neither the ATES nor the backup met [GJ]
``ates_share``             ATES / demand
``electricity_gj``         heat-pump + groundwater-pump electricity [GJ]
``ghg_emitted_t``          CO2 of electricity, backup boiler gas and backup
                           chiller electricity [t]
``ghg_reference_t``        CO2 of the conventional system (gas boiler for heat,
                           electric chiller for cold) for the same demand [t]
``max_coupling_residual_k`` largest planned interaction disturbance above the
                           limit, max(0, dT - dT_max) [K], from the Decision
``net_energy_gj``          cumulative applied net energy B*u of the area [GJ]
``rounds``                 coordination rounds after the first plans
``missing_agents``         agents without a plan by the deadline
``local_only``             agents that applied without a coordinator decision
``wall_ms``                wall time of the period (coordinator's figure, else
                           clock to clock)
``active_wells``           wells built and in the aquifer model (AquiferState)
``permits_requested``      permit requests answered so far (cumulative)
``permits_granted``        ... granted (cumulative)
``permits_denied``         ... denied (cumulative)
``adopted_buildings``      buildings with at least one doublet pumping or ready
``ghg_reduction_t``        cumulative CO2 saved against the conventional
                           reference [t]
``ghg_reduction_pct``      the same, % of the cumulative reference
``mean_efficiency``        mean signed recovery efficiency of the systems over
                           their last full year (systems with one; empty before)
``ground_per_nominal``     ground energy delivered per m³ pumped against the
                           nominal (injection temperatures' difference), this
                           period (empty without flow)
``subsurface_use_fraction`` aquifer cells with |dT| > 0.5 K
``planned_disturbance_k``  largest planned interaction disturbance (Decision)
``simulated_disturbance_k`` largest simulated one (AquiferState)
``predicted_disturbance_k`` largest disturbance the Decision of the period predicted
                           for the end of that period (h = 1 of its
                           ``predicted_disturbance_k``; made before the state)
``disturbed_subsurface_m3`` volume of the aquifer cells with |dT| > 0.5 K at the
                           end of the period (AquiferState) [m³]
``forecast_error_gj``      sum over the agents of |actual demand - the demand their
                           plan forecast for the period| [GJ] (``mpc.forecast``)
``unplanned_backup_gj``    backup that met demand the forecast did not foresee [GJ]
``forecast_gj``            sum over the agents of |the demand their plan forecast for
                           the period| [GJ] (beside ``demand_gj``, the actual)
``outdoor_temp_c``         the period's mean outdoor temperature of the demand
                           model's weather [°C] (empty: a model without weather)
``heat_peak_gj_per_h``     sum over the agents of their period's peak hour of heating
                           [GJ/h] (standard profiles; an upper bound of the area's
                           coincident peak; empty for models without hours)
``cool_peak_gj_per_h``     ... of cooling [GJ/h]
=========================  =====================================================

Emission factors and efficiencies come from the scenario's ``[ghg]`` section.
The rows are computed from a :class:`grid.record.trace.Trace`; ``kpis.png`` is
drawn by :mod:`grid.record.kpi_plot`, and the run's end figures of
``summary.json`` by :mod:`grid.record.city` (``city``, ``well_volumes``) and
:mod:`grid.record.rules` (``rules``).
"""

from __future__ import annotations

import collections
import csv
import json
import logging
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from grid.ghg import ghg_t
from grid.physics import water_energy_gj
from grid.protocol import messages as m
from grid.protocol.scenario import Scenario
from grid.record.kpi_plot import plot
from grid.record.trace import Trace, read_trace

log = logging.getLogger(__name__)

COLUMNS = [
    "period",
    "agents_applied",
    "demand_gj",
    "ates_delivered_gj",
    "backup_gj",
    "demand_met_frac",
    "unmet_gj",
    "ates_share",
    "electricity_gj",
    "ghg_emitted_t",
    "ghg_reference_t",
    "max_coupling_residual_k",
    "net_energy_gj",
    "rounds",
    "missing_agents",
    "local_only",
    "wall_ms",
    "active_wells",
    "permits_requested",
    "permits_granted",
    "permits_denied",
    "adopted_buildings",
    "ghg_reduction_t",
    "ghg_reduction_pct",
    "mean_efficiency",
    "ground_per_nominal",
    "subsurface_use_fraction",
    "planned_disturbance_k",
    "simulated_disturbance_k",
    "predicted_disturbance_k",
    "disturbed_subsurface_m3",
    "forecast_error_gj",
    "unplanned_backup_gj",
    "forecast_gj",
    "outdoor_temp_c",
    "heat_peak_gj_per_h",
    "cool_peak_gj_per_h",
]

NAN = float("nan")


@dataclass
class RunningTotals:
    """What the KPI rows carry from period to period (cumulative columns)."""

    net_energy_gj: float = 0.0
    ghg_saved_t: float = 0.0
    ghg_reference_t: float = 0.0
    #: permit replies so far: "requested", "granted", "denied"
    permits: collections.Counter[str] = field(default_factory=collections.Counter)


def kpi_rows(
    mcap_path: str | Path | Trace, scenario: Scenario, coordinator_periods: list[dict[str, Any]] | None = None
) -> list[dict[str, Any]]:
    """One row of :data:`COLUMNS` per period with an ``Applied`` or a ``Decision`` (the module's table).

    ``coordinator_periods``: the coordinator's per-period records (``period``, ``wall_ms``), whose
    wall time is preferred over the one from clock to clock.
    """
    trace = mcap_path if isinstance(mcap_path, Trace) else read_trace(mcap_path)
    wall_by_period = {int(p["period"]): float(p["wall_ms"]) for p in (coordinator_periods or [])}
    aq = scenario.aquifer
    nominal_gj_per_m3 = float(water_energy_gj(1.0, aq.warm_injection_temp_c - aq.cold_injection_temp_c))
    running = RunningTotals()
    rows = []
    for k in sorted(set(trace.applied) | set(trace.decisions)):
        aps = trace.applied.get(k, [])
        values: dict[str, Any] = {"period": k, "agents_applied": len(aps)}
        values.update(_energy_columns(aps, scenario, running))
        values.update(_coordination_columns(trace.decisions.get(k), scenario.coordination.interaction_limit_k))
        values["net_energy_gj"] = running.net_energy_gj
        values["local_only"] = sum(1 for a in aps if a.local_only)
        values["wall_ms"] = _wall_ms(k, wall_by_period, trace.clocks, trace.end_ns)
        values.update(_permit_columns(trace.replies.get(k, []), running.permits))
        values["adopted_buildings"] = sum(1 for a in aps if a.doublets > 0)
        values["ghg_reduction_t"] = running.ghg_saved_t
        values["ghg_reduction_pct"] = (
            100.0 * running.ghg_saved_t / running.ghg_reference_t if running.ghg_reference_t > 0 else 0.0
        )
        st = trace.states.get(k)
        values.update(_aquifer_columns(st))
        values["ground_per_nominal"] = _ground_per_nominal(aps, scenario.period_h, nominal_gj_per_m3)
        values.update(_forecast_columns(aps))
        rows.append({c: values[c] for c in COLUMNS})
    return rows


def _energy_columns(aps: list[m.Applied], scenario: Scenario, running: RunningTotals) -> dict[str, Any]:
    """The period's energies and GHG (adds its net energy and savings to ``running``)."""
    demand = sum(abs(a.demand_gj) for a in aps)
    delivered = sum(a.delivered_heat_gj + a.delivered_cold_gj for a in aps)
    backup = sum(a.backup_gj for a in aps)
    emitted = ref = 0.0
    for a in aps:
        # unmet demand is counted as if the backup had served it (no saving from a shortfall)
        e, r = ghg_t(a.demand_gj, a.backup_gj + a.unmet_gj, a.electricity_gj, scenario.ghg)
        emitted += e
        ref += r
    running.ghg_saved_t += ref - emitted
    running.ghg_reference_t += ref
    running.net_energy_gj += sum(a.energy_in_gj for a in aps)
    return dict(
        demand_gj=demand,
        ates_delivered_gj=delivered,
        backup_gj=backup,
        demand_met_frac=(delivered + backup) / demand if demand > 0 else 1.0,
        unmet_gj=sum(a.unmet_gj for a in aps),
        ates_share=delivered / demand if demand > 0 else 0.0,
        electricity_gj=sum(a.electricity_gj for a in aps),
        ghg_emitted_t=emitted,
        ghg_reference_t=ref,
    )


def _coordination_columns(dec: m.Decision | None, limit_k: float) -> dict[str, Any]:
    """The coordinator's figures of the period, from its Decision (None: no decision)."""
    if dec is None:
        return dict(
            max_coupling_residual_k=0.0,
            rounds=0,
            missing_agents="",
            planned_disturbance_k=NAN,
            predicted_disturbance_k=NAN,
        )
    return dict(
        max_coupling_residual_k=max(0.0, dec.max_planned_disturbance_k - limit_k),
        rounds=dec.rounds_used,
        missing_agents=" ".join(dec.missing_agents),
        planned_disturbance_k=dec.max_planned_disturbance_k,
        predicted_disturbance_k=(
            max(v[0] for v in dec.predicted_disturbance_k.values() if v)
            if any(dec.predicted_disturbance_k.values())
            else NAN
        ),
    )


def _wall_ms(k: int, wall_by_period: dict[int, float], clocks: dict[int, int], end_ns: int | None) -> float:
    """The period's wall time: the coordinator's figure, else from its clock to the next (or the run's end)."""
    wall = wall_by_period.get(k)
    if wall is None and k in clocks:
        nxt = clocks.get(k + 1, end_ns)
        wall = (nxt - clocks[k]) / 1e6 if nxt else NAN
    return wall if wall is not None else NAN


def _permit_columns(replies: list[m.PermitReply], permits: collections.Counter[str]) -> dict[str, Any]:
    """The cumulative permit counts after the period's replies (counted into ``permits``)."""
    for rep in replies:
        permits["requested"] += 1
        permits["granted" if rep.granted else "denied"] += 1
    return dict(
        permits_requested=permits["requested"],
        permits_granted=permits["granted"],
        permits_denied=permits["denied"],
    )


def _aquifer_columns(st: m.AquiferState | None) -> dict[str, Any]:
    """The aquifer's figures at the end of the period, from its AquiferState (None: no state)."""
    if st is None:
        return dict(
            active_wells=NAN,
            mean_efficiency=NAN,
            subsurface_use_fraction=NAN,
            simulated_disturbance_k=NAN,
            disturbed_subsurface_m3=NAN,
        )
    effs = [x.recovery_efficiency_year for x in st.systems if x.recovery_efficiency_year is not None]
    return dict(
        active_wells=len(st.wells),
        mean_efficiency=sum(effs) / len(effs) if effs else NAN,
        subsurface_use_fraction=st.subsurface_use_fraction,
        simulated_disturbance_k=st.max_interaction_disturbance_k,
        disturbed_subsurface_m3=st.disturbed_subsurface_m3 if st.disturbed_subsurface_m3 is not None else NAN,
    )


def _ground_per_nominal(aps: list[m.Applied], period_h: float, nominal_gj_per_m3: float) -> float:
    """Ground energy delivered per m³ pumped against the nominal (NaN without flow)."""
    pumped_m3 = sum(abs(a.u_m3_per_h) * period_h for a in aps if a.doublets)
    ground = sum(a.ground_energy_gj for a in aps)
    return ground / (pumped_m3 * nominal_gj_per_m3) if pumped_m3 > 0 else NAN


def _forecast_columns(aps: list[m.Applied]) -> dict[str, Any]:
    """The demand model's figures: forecast, weather and peak hours (NaN where the messages carry none)."""
    return dict(
        forecast_error_gj=sum(abs(a.demand_gj - a.forecast_gj) for a in aps if a.forecast_gj is not None),
        unplanned_backup_gj=sum(a.unplanned_backup_gj for a in aps),
        forecast_gj=_sum_of(abs(a.forecast_gj) for a in aps if a.forecast_gj is not None),
        outdoor_temp_c=_mean_of([a.outdoor_temp_c for a in aps if a.outdoor_temp_c is not None]),
        heat_peak_gj_per_h=_sum_of(a.heat_peak_gj_per_h for a in aps if a.heat_peak_gj_per_h is not None),
        cool_peak_gj_per_h=_sum_of(a.cool_peak_gj_per_h for a in aps if a.cool_peak_gj_per_h is not None),
    )


def _sum_of(values: Iterable[float]) -> float:
    """The sum of ``values``, NaN when there are none (a quantity the period's messages do not carry)."""
    got = list(values)
    return float(sum(got)) if got else NAN


def _mean_of(values: list[float]) -> float:
    return float(sum(values) / len(values)) if values else NAN


def write_csv(rows: list[dict[str, Any]], path: str | Path) -> None:
    """``kpis.csv``: the rows in :data:`COLUMNS` order, floats to 6 significant digits."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def totals(rows: list[dict[str, Any]]) -> dict[str, float]:
    """The run's totals of the rows (``kpis_totals.json``, summary.json ``kpi_totals``)."""

    def s(name: str) -> float:
        return float(sum(r[name] for r in rows))

    demand = s("demand_gj")
    return dict(
        demand_gj=demand,
        ates_delivered_gj=s("ates_delivered_gj"),
        backup_gj=s("backup_gj"),
        electricity_gj=s("electricity_gj"),
        ghg_emitted_t=s("ghg_emitted_t"),
        ghg_reference_t=s("ghg_reference_t"),
        ghg_saved_t=s("ghg_reference_t") - s("ghg_emitted_t"),
        ates_share=s("ates_delivered_gj") / demand if demand else 0.0,
        unmet_gj=s("unmet_gj"),
        demand_met_frac=(s("ates_delivered_gj") + s("backup_gj")) / demand if demand else 1.0,
    )


def forecast_figures(trace: Trace, scenario: Scenario) -> dict[str, Any]:
    """How good the agents' demand forecasts were (summary.json ``forecast``; docs/demand.md).

    Over every applied building-period whose ``Applied`` carries the forecast
    its plan made for that period (lead 1, the first step of the horizon):
    ``mae_gj`` mean |forecast - actual|, ``bias_gj`` mean (forecast - actual)
    [GJ per building-period], ``forecast_error_gj`` the sum of |forecast -
    actual| and ``unplanned_backup_gj`` the backup that met demand the
    forecast did not foresee [GJ], ``demand_gj`` the sum of |actual|.
    """
    errs: list[float] = []
    demand = unplanned = 0.0
    for aps in trace.applied.values():
        for a in aps:
            demand += abs(a.demand_gj)
            unplanned += a.unplanned_backup_gj
            if a.forecast_gj is not None:
                errs.append(a.forecast_gj - a.demand_gj)
    n = len(errs)
    return dict(
        kind=scenario.mpc.forecast,
        tau_periods=scenario.mpc.forecast_tau_periods,
        memory_periods=scenario.mpc.forecast_memory_periods,
        building_periods=n,
        mae_gj=sum(abs(e) for e in errs) / n if n else None,
        bias_gj=sum(errs) / n if n else None,
        forecast_error_gj=sum(abs(e) for e in errs),
        unplanned_backup_gj=unplanned,
        demand_gj=demand,
    )


def write_kpis(
    mcap_path: str | Path | Trace,
    scenario: Scenario,
    out_dir: str | Path,
    coordinator_periods: list[dict[str, Any]] | None = None,
    title: str = "",
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """kpis.csv + kpis.png into ``out_dir``; returns the totals and the rows."""
    out = Path(out_dir)
    rows = kpi_rows(mcap_path, scenario, coordinator_periods)
    write_csv(rows, out / "kpis.csv")
    if rows:
        try:
            plot(rows, out / "kpis.png", title, scenario.coordination.interaction_limit_k)
        except Exception:  # plotting must never lose a run's other outputs
            log.exception("KPI plot failed")
    tot = totals(rows) if rows else {}
    (out / "kpis_totals.json").write_text(json.dumps(tot, indent=1))
    return tot, rows
