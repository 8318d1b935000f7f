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
"""

from __future__ import annotations

import collections
import csv
import dataclasses
import json
import logging
import math
import statistics
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from grid.errors import MessageError
from grid.ghg import ghg_t
from grid.physics import (
    LEGAL_BALANCE_YEARS,
    design_thermal_volume_m3,
    kept_distance_volume_m3,
    spacing_volume_m3,
    storage_year,
    thermal_radius_m,
    water_energy_gj,
    yearly_volume_limit_m3,
)
from grid.protocol import messages as m
from grid.protocol.scenario import Scenario, periods_per_year
from grid.record.mcap_reader import iter_messages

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


@dataclass
class Trace:
    """The messages of a run the KPIs are computed from, by period (one pass over the MCAP)."""

    applied: dict[int, list[m.Applied]] = field(default_factory=lambda: collections.defaultdict(list))
    decisions: dict[int, m.Decision] = field(default_factory=dict)
    states: dict[int, m.AquiferState] = field(default_factory=dict)
    replies: dict[int, list[m.PermitReply]] = field(default_factory=lambda: collections.defaultdict(list))
    clocks: dict[int, int] = field(default_factory=dict)
    end_ns: int | None = None


def read_trace(mcap_path: str | Path) -> Trace:
    """The Applied, Decision, Clock, RunEnd, AquiferState and PermitReply messages of a trace."""
    t = Trace()
    for _topic, schema, _log_time, _publish_time, data in iter_messages(mcap_path):
        if schema not in ("Applied", "Decision", "Clock", "RunEnd", "AquiferState", "PermitReply"):
            continue
        try:
            msg = m.decode(data)
        except MessageError:
            continue
        if isinstance(msg, m.Applied):
            t.applied[msg.period].append(msg)
        elif isinstance(msg, m.Decision):
            t.decisions[msg.period] = msg
        elif isinstance(msg, m.Clock):
            t.clocks[msg.period] = msg.wall_time_ns
        elif isinstance(msg, m.RunEnd):
            t.end_ns = msg.wall_time_ns
        elif isinstance(msg, m.AquiferState):
            t.states[msg.period] = msg
        elif isinstance(msg, m.PermitReply):
            t.replies[msg.period].append(msg)
    return t


def kpi_rows(
    mcap_path: str | Path | Trace, scenario: Scenario, coordinator_periods: list[dict] | None = None
) -> list[dict[str, Any]]:
    trace = mcap_path if isinstance(mcap_path, Trace) else read_trace(mcap_path)
    applied, decisions, states, replies = trace.applied, trace.decisions, trace.states, trace.replies
    clocks, end_ns = trace.clocks, trace.end_ns
    wall_by_period = {int(p["period"]): float(p["wall_ms"]) for p in (coordinator_periods or [])}
    limit = scenario.coordination.interaction_limit_k
    rows = []
    net = 0.0
    cum_saved = cum_ref = 0.0
    permits: collections.Counter[str] = collections.Counter()
    aq = scenario.aquifer
    nominal_gj_per_m3 = water_energy_gj(1.0, aq.warm_injection_temp_c - aq.cold_injection_temp_c)
    for k in sorted(set(applied) | set(decisions)):
        aps = applied.get(k, [])
        demand = sum(abs(a.demand_gj) for a in aps)
        delivered = sum(a.delivered_heat_gj + a.delivered_cold_gj for a in aps)
        backup = sum(a.backup_gj for a in aps)
        unmet = sum(a.unmet_gj for a in aps)
        elec = sum(a.electricity_gj for a in aps)
        emitted = ref = 0.0
        for a in aps:
            # unmet demand is counted as if the backup had served it (no saving from a shortfall)
            e, r = ghg_t(a.demand_gj, a.backup_gj + a.unmet_gj, a.electricity_gj, scenario.ghg)
            emitted += e
            ref += r
        cum_saved += ref - emitted
        cum_ref += ref
        for rep in replies.get(k, []):
            permits["requested"] += 1
            permits["granted" if rep.granted else "denied"] += 1
        st = states.get(k)
        effs = [x.recovery_efficiency_year for x in st.systems if x.recovery_efficiency_year is not None] if st else []
        pumped_m3 = sum(abs(a.u_m3_per_h) * scenario.period_h for a in aps if a.doublets)
        ground = sum(a.ground_energy_gj for a in aps)
        net += sum(a.energy_in_gj for a in aps)
        dec = decisions.get(k)
        wall = wall_by_period.get(k)
        if wall is None and k in clocks:
            nxt = clocks.get(k + 1, end_ns)
            wall = (nxt - clocks[k]) / 1e6 if nxt else float("nan")
        rows.append(
            dict(
                period=k,
                agents_applied=len(aps),
                demand_gj=demand,
                ates_delivered_gj=delivered,
                backup_gj=backup,
                demand_met_frac=(delivered + backup) / demand if demand > 0 else 1.0,
                unmet_gj=unmet,
                ates_share=delivered / demand if demand > 0 else 0.0,
                electricity_gj=elec,
                ghg_emitted_t=emitted,
                ghg_reference_t=ref,
                max_coupling_residual_k=max(0.0, dec.max_planned_disturbance_k - limit) if dec else 0.0,
                net_energy_gj=net,
                rounds=dec.rounds_used if dec else 0,
                missing_agents=" ".join(dec.missing_agents) if dec else "",
                local_only=sum(1 for a in aps if a.local_only),
                wall_ms=wall if wall is not None else float("nan"),
                active_wells=len(st.wells) if st else float("nan"),
                permits_requested=permits["requested"],
                permits_granted=permits["granted"],
                permits_denied=permits["denied"],
                adopted_buildings=sum(1 for a in aps if a.doublets > 0),
                ghg_reduction_t=cum_saved,
                ghg_reduction_pct=100.0 * cum_saved / cum_ref if cum_ref > 0 else 0.0,
                mean_efficiency=sum(effs) / len(effs) if effs else float("nan"),
                ground_per_nominal=ground / (pumped_m3 * nominal_gj_per_m3) if pumped_m3 > 0 else float("nan"),
                subsurface_use_fraction=st.subsurface_use_fraction if st else float("nan"),
                planned_disturbance_k=dec.max_planned_disturbance_k if dec else float("nan"),
                simulated_disturbance_k=st.max_interaction_disturbance_k if st else float("nan"),
                predicted_disturbance_k=(
                    max(v[0] for v in dec.predicted_disturbance_k.values() if v)
                    if dec and any(dec.predicted_disturbance_k.values())
                    else float("nan")
                ),
                disturbed_subsurface_m3=(
                    st.disturbed_subsurface_m3 if st and st.disturbed_subsurface_m3 is not None else float("nan")
                ),
                forecast_error_gj=sum(abs(a.demand_gj - a.forecast_gj) for a in aps if a.forecast_gj is not None),
                unplanned_backup_gj=sum(a.unplanned_backup_gj for a in aps),
                forecast_gj=_sum_of(abs(a.forecast_gj) for a in aps if a.forecast_gj is not None),
                outdoor_temp_c=_mean_of([a.outdoor_temp_c for a in aps if a.outdoor_temp_c is not None]),
                heat_peak_gj_per_h=_sum_of(a.heat_peak_gj_per_h for a in aps if a.heat_peak_gj_per_h is not None),
                cool_peak_gj_per_h=_sum_of(a.cool_peak_gj_per_h for a in aps if a.cool_peak_gj_per_h is not None),
            )
        )
    return rows


def _sum_of(values: Iterable[float]) -> float:
    """The sum of ``values``, NaN when there are none (a quantity the period's messages do not carry)."""
    got = list(values)
    return float(sum(got)) if got else float("nan")


def _mean_of(values: list[float]) -> float:
    return float(sum(values) / len(values)) if values else float("nan")


def write_csv(rows: list[dict[str, Any]], path: str | Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def plot(
    rows: list[dict[str, Any]], path: str | Path, title: str = "", interaction_limit_k: float | None = None
) -> None:
    """One PNG with the KPI panels (matplotlib, Agg); the top row is the paper's Fig. 5
    (active wells, GHG reduction, individual efficiency over time)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = np.array([r["period"] for r in rows])
    col = lambda name: np.array([float(r[name]) for r in rows])  # noqa: E731
    fig, ax = plt.subplots(4, 3, figsize=(16, 14.5), constrained_layout=True)
    a = ax[0, 0]
    a.plot(k, col("active_wells"), color="tab:blue", label="active wells")
    a.plot(k, col("permits_granted") * 2, color="tab:blue", ls=":", label="permitted wells")
    a.plot(k, col("permits_denied"), color="tab:red", ls="--", label="permits denied")
    a.set_ylabel("wells / permits")
    a.set_title("active wells (Fig. 5a)")
    a.legend()
    a = ax[0, 1]
    a.plot(k, col("ghg_reduction_pct"), color="tab:green")
    a.set_ylabel("% of the conventional reference (cumulative)")
    a.set_title("GHG reduction (Fig. 5b)")
    a2 = a.twinx()
    a2.plot(k, col("ghg_reduction_t"), color="tab:gray", ls=":")
    a2.set_ylabel("t CO2 saved (dotted)")
    a = ax[0, 2]
    a.plot(k, col("mean_efficiency"), color="tab:purple", label="recovery efficiency, last full year")
    a.plot(k, col("ground_per_nominal"), color="tab:orange", alpha=0.6, label="ground energy per m³ / nominal")
    a.set_ylim(-0.2, 1.2)
    a.set_title("individual efficiency (Fig. 5c)")
    a.legend()
    a = ax[1, 0]
    a.plot(k, col("demand_gj"), label="|demand|")
    a.plot(k, col("ates_delivered_gj"), label="ATES delivered")
    a.plot(k, col("backup_gj"), label="backup")
    if col("unmet_gj").any():
        a.plot(k, col("unmet_gj"), label="unmet", color="tab:red")
    a.set_ylabel("GJ per period")
    a.set_title("demand met")
    a.legend()
    a = ax[1, 1]
    a.plot(k, col("electricity_gj"), color="tab:purple")
    a.set_ylabel("GJ per period")
    a.set_title("electricity (heat pumps + pumps)")
    a = ax[1, 2]
    a.plot(k, np.cumsum(col("ghg_emitted_t")), label="ATES grid")
    a.plot(k, np.cumsum(col("ghg_reference_t")), label="conventional")
    a.set_ylabel("t CO2 (cumulative)")
    a.set_title("GHG emitted")
    a.legend()
    a = ax[2, 0]
    a.plot(k, col("planned_disturbance_k"), label="planned, over the horizon")
    a.plot(k, col("predicted_disturbance_k"), label="predicted one period ahead")
    a.plot(k, col("simulated_disturbance_k"), label="simulated (aquifer field)", ls=":")
    if interaction_limit_k is not None:
        a.axhline(interaction_limit_k, color="tab:red", ls="--", label="limit")
    a.set_ylabel("K")
    a.set_title("largest interaction disturbance")
    a.legend()
    a = ax[2, 1]
    a.plot(k, col("net_energy_gj"), color="tab:gray")
    a.set_ylabel("GJ")
    a.set_title("cumulative net energy of the area")
    a = ax[2, 2]
    a.step(k, col("rounds"), where="mid")
    a.set_title("coordination rounds")
    a.set_ylabel("rounds")
    # the weather and the demand the buildings planned on (docs/demand.md)
    opt = lambda name: col(name) if name in rows[0] else np.full(len(rows), np.nan)  # noqa: E731
    a = ax[3, 0]
    a.plot(k, opt("outdoor_temp_c"), color="tab:red")
    a.set_ylabel("°C")
    a.set_title("outdoor temperature (period mean)")
    if np.isnan(opt("outdoor_temp_c")).all():
        a.text(0.5, 0.5, "no weather in this demand model", ha="center", va="center", transform=a.transAxes)
    a = ax[3, 1]
    a.plot(k, col("demand_gj"), label="|demand|, actual")
    a.plot(k, opt("forecast_gj"), label="|demand|, forecast (lead 1)", ls="--")
    a.set_ylabel("GJ per period")
    a.set_title("demand: actual and forecast")
    a.legend()
    a = ax[3, 2]
    a.plot(k, opt("heat_peak_gj_per_h"), color="tab:red", label="heating")
    a.plot(k, opt("cool_peak_gj_per_h"), color="tab:blue", label="cooling")
    a.set_ylabel("GJ/h (sum of the buildings' peak hours)")
    a.set_title("peak hour of the period")
    if np.isnan(opt("heat_peak_gj_per_h")).all() and np.isnan(opt("cool_peak_gj_per_h")).all():
        a.text(0.5, 0.5, "no hourly demand in this demand model", ha="center", va="center", transform=a.transAxes)
        a.set_xlim(ax[3, 1].get_xlim())
    else:
        a.legend()
    for a in ax.ravel():
        a.set_xlabel("period")
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def totals(rows: list[dict[str, Any]]) -> dict[str, float]:
    s = lambda name: float(sum(r[name] for r in rows))  # noqa: E731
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


def season_end_periods(periods: list[int], periods_per_season: int) -> list[int]:
    """The periods of ``periods`` that end a season: every ``periods_per_season``-th counted from the
    run's start (k + 1 a multiple of it: the end of a charging and of a discharging season), and the
    last period of the run, where its last, possibly incomplete, season ends (sorted, no repeats)."""
    if not periods:
        return []
    n = max(1, int(periods_per_season))
    ends = {k for k in periods if (k + 1) % n == 0}
    ends.add(max(periods))
    return sorted(ends)


def disturbed_at_season_ends(rows: list[dict[str, Any]], periods_per_season: int) -> dict[int, float]:
    """Period -> disturbed subsurface [m³] (kpis.csv ``disturbed_subsurface_m3``) at the
    :func:`season_end_periods` of the rows that carry it."""
    have = {
        int(r["period"]): float(r["disturbed_subsurface_m3"])
        for r in rows
        if not math.isnan(float(r.get("disturbed_subsurface_m3", float("nan"))))
    }
    return {k: have[k] for k in season_end_periods(sorted(have), periods_per_season)}


def city_figures(
    rows: list[dict[str, Any]], scenario: Scenario, wells: list[dict[str, Any]], outcome: dict[str, Any]
) -> dict[str, Any]:
    """The run's end figures of the city (summary.json ``city``): the last row's KPIs, the
    subsurface of the permitted wells three ways and the GHG saved per m³ of each:

    * ``allocated_subsurface_m3``: what the spacing rule reserves, sum pi (d R_th / 2)^2 H; under
      ``permit_rule = "predicted"``, which reserves no fixed spacing, the distance s each well
      keeps to the nearest opposite well of another building, sum pi (min(s, d R_th) / 2)^2 H;
    * ``design_thermal_subsurface_m3``: the wells' design thermal volumes, sum pi R_th^2 H;
    * ``disturbed_subsurface_m3``: the largest volume of cells with |dT| > 0.5 K at a season's
      end (:func:`season_end_periods`, half a year of periods from the start, and the run's end).

    and the permits' volumes: each well's realised against its design thermal radius and the
    well-years over their yearly volume.
    """
    last = rows[-1] if rows else {}
    sims = [r["simulated_disturbance_k"] for r in rows if not math.isnan(float(r["simulated_disturbance_k"]))]
    radii = [float(w.get("radius_m", 0.0)) for w in wells]
    length_m = scenario.aquifer.thickness_m
    d = scenario.buildings.spacing_factor
    if scenario.buildings.permit_rule == "predicted":  # no fixed spacing: the distance each well keeps
        xy = [(float(w.get("x_m", 0.0)), float(w.get("y_m", 0.0))) for w in wells]
        kinds = [str(w.get("kind", "")) for w in wells]
        owners = [str(w.get("building_id", "")) for w in wells]
        allocated = kept_distance_volume_m3(radii, xy, kinds, owners, d, length_m)
    else:
        allocated = spacing_volume_m3(radii, d, length_m)
    design_thermal = design_thermal_volume_m3(radii, length_m)
    ends = disturbed_at_season_ends(rows, periods_per_year(scenario.period_h) // 2)
    disturbed = max(ends.values()) if ends else None
    saved = float(last.get("ghg_reduction_t", 0.0))
    eff = last.get("mean_efficiency", float("nan"))

    def per_m3(volume_m3: float | None) -> float | None:
        return saved / volume_m3 if volume_m3 else None

    def num(x: Any) -> float | None:
        try:
            v = float(x)
        except (TypeError, ValueError):
            return None
        return None if math.isnan(v) else v

    return dict(
        active_wells=num(last.get("active_wells")),
        permits_requested=int(last.get("permits_requested", 0)),
        permits_granted=int(last.get("permits_granted", 0)),
        permits_denied=int(last.get("permits_denied", 0)),
        adopted_buildings=int(last.get("adopted_buildings", 0)),
        ghg_reduction_t=saved,
        ghg_reduction_pct=num(last.get("ghg_reduction_pct")),
        mean_efficiency=num(eff),
        max_simulated_disturbance_k=max(sims, default=None),
        subsurface_use_fraction=num(last.get("subsurface_use_fraction")),
        permitted_wells=len(wells),
        allocated_subsurface_m3=allocated,
        design_thermal_subsurface_m3=design_thermal,
        disturbed_subsurface_m3=disturbed,
        disturbed_subsurface_season_end_m3={str(k): v for k, v in ends.items()},
        specific_ghg_saved_t_per_m3_allocated=per_m3(allocated),
        specific_ghg_saved_t_per_m3_design_thermal=per_m3(design_thermal),
        specific_ghg_saved_t_per_m3_disturbed=per_m3(disturbed),
        total_cost=outcome.get("total_cost"),
        interaction_violation_k=outcome.get("max_interaction_violation_k"),
        balance_violation_gj=outcome.get("max_balance_violation_gj"),
    )


@dataclass(frozen=True)
class WellVolume:
    """One well's yearly volumes against its permit (summary.json ``well_volumes``)."""

    well_id: str
    kind: str
    design_volume_m3: float
    design_radius_m: float
    #: injected volume per storage year (the year's number as a string key) [m³]
    year_volumes_m3: dict[str, float]
    max_year_volume_m3: float
    #: R_th of the largest storage year's volume [m]
    realised_radius_m: float
    #: the largest R_th the aquifer reported for the well (of its net stored volume) [m]
    aquifer_radius_max_m: float | None
    #: storage years over design_volume_m3 x (1 + tolerance), and over design_volume_m3 itself
    years_over_volume: int
    years_over_design_volume: int


def well_volume_figures(trace: Trace, scenario: Scenario, wells: list[dict[str, Any]]) -> dict[str, Any]:
    """Each well's yearly volume against its permit, and the run's figures of them.

    A well's volume of a storage year (the 52-period years from period 0) is
    what it was injected, sum of flow x period_h over the periods it injects
    (the volume that makes its thermal radius). Its permit's volume comes from
    ``wells`` (the coordinator's placed wells, ``volume_m3``), else from its
    grant, else ``buildings.design_volume_m3``; its design R_th is that
    volume's, the realised R_th the largest storage year's. A well-year over
    its volume is one with more than volume x (1 + ``design_volume_tolerance``)
    (target 0: the MPC plans within it, the plant clamps at it).

    Returns ``{"wells": [one dict per well], "city": {figures for summary.json's city}}``.
    """
    b, aq = scenario.buildings, scenario.aquifer
    ppy = periods_per_year(scenario.period_h)
    permit: dict[str, float] = {}
    for reps in trace.replies.values():
        for rep in reps:
            if rep.granted and rep.design_volume_m3 > 0:
                for wid in (rep.warm_well_id, rep.cold_well_id):
                    if wid:
                        permit[wid] = rep.design_volume_m3
    for w in wells:
        if float(w.get("volume_m3") or 0.0) > 0:
            permit[str(w["well_id"])] = float(w["volume_m3"])
    kinds: dict[str, str] = {str(w["well_id"]): str(w.get("kind", "")) for w in wells}
    by_year: dict[str, dict[int, float]] = collections.defaultdict(lambda: collections.defaultdict(float))
    clamped_m3 = chiller_gj = heat_gj = hp_gj = 0.0
    for k, aps in trace.applied.items():
        year = storage_year(k, ppy)
        for a in aps:
            clamped_m3 += a.clamped_volume_m3
            chiller_gj += a.backup_electricity_gj
            if a.cop is not None and a.cop > 0 and a.delivered_heat_gj > 0:
                heat_gj += a.delivered_heat_gj
                hp_gj += a.delivered_heat_gj / a.cop
            for wf in a.wells:
                kinds.setdefault(wf.well_id, wf.kind)
                if wf.flow_m3_per_h > 0:
                    by_year[wf.well_id][year] += wf.flow_m3_per_h * scenario.period_h
    aquifer_radius: dict[str, float] = {}
    for st in trace.states.values():
        for ws in st.wells:
            aquifer_radius[ws.well_id] = max(aquifer_radius.get(ws.well_id, 0.0), ws.thermal_radius_m)
    rows: list[WellVolume] = []
    for wid in sorted(set(by_year) | set(permit)):
        volume = permit.get(wid, b.design_volume_m3)
        limit = yearly_volume_limit_m3(volume, b.design_volume_tolerance)
        years = {y: v for y, v in by_year.get(wid, {}).items() if v > 0}
        largest = max(years.values(), default=0.0)
        rows.append(
            WellVolume(
                well_id=wid,
                kind=kinds.get(wid, ""),
                design_volume_m3=volume,
                design_radius_m=thermal_radius_m(volume, aq.thickness_m, aq.heat_capacity_j_per_m3_k),
                year_volumes_m3={str(y): round(v, 3) for y, v in sorted(years.items())},
                max_year_volume_m3=largest,
                realised_radius_m=thermal_radius_m(largest, aq.thickness_m, aq.heat_capacity_j_per_m3_k),
                aquifer_radius_max_m=aquifer_radius.get(wid),
                years_over_volume=sum(1 for v in years.values() if v > limit * (1 + 1e-9)),
                years_over_design_volume=sum(1 for v in years.values() if v > volume * (1 + 1e-9)),
            )
        )
    used = [r for r in rows if r.max_year_volume_m3 > 0]
    realised = [r.realised_radius_m for r in used]

    def median_volume(kind: str) -> float | None:
        vols = [v for r in used if r.kind == kind for v in r.year_volumes_m3.values()]
        return statistics.median(vols) if vols else None

    city = dict(
        design_thermal_radius_m=scenario.design_radius_m,
        realised_thermal_radius_m_median=statistics.median(realised) if realised else None,
        realised_thermal_radius_m_max=max(realised, default=None),
        realised_over_design_radius_max=max((r.realised_radius_m / r.design_radius_m for r in used), default=None),
        year_volume_m3_median_warm=median_volume("warm"),
        year_volume_m3_median_cold=median_volume("cold"),
        well_years=sum(len(r.year_volumes_m3) for r in used),
        well_years_over_volume=sum(r.years_over_volume for r in rows),
        well_years_over_design_volume=sum(r.years_over_design_volume for r in rows),
        clamped_volume_m3=clamped_m3,
        backup_chiller_electricity_gj=chiller_gj,
        heat_pump_cop_mean=heat_gj / hp_gj if hp_gj > 0 and math.isfinite(hp_gj) else None,
    )
    return {"wells": [dataclasses.asdict(r) for r in rows], "city": city}


@dataclass(frozen=True)
class SystemBalance:
    """One system's (building's) energy balance over the 5 years from its first injection.

    The net energy is the sum of the building's applied ``energy_in_gj`` over
    the window (heat stored in the warm wells, > 0, less heat extracted from
    them); the tolerance is ``tolerance_frac`` times the larger of the heat
    stored and the heat extracted over the window. ``partial``: the run ended
    before the window did (the figures are those of the periods it has).
    """

    building_id: str
    first_injection_period: int | None
    window_periods: int
    periods_covered: int
    partial: bool
    heat_stored_gj: float
    heat_extracted_gj: float
    net_energy_gj: float
    tolerance_gj: float
    #: |net| <= tolerance (None: the system never injected)
    within_tolerance: bool | None


def system_balance(
    building_id: str,
    energy_in_gj: Mapping[int, float],
    first_injection_period: int | None,
    last_period: int,
    window_periods: int,
    tolerance_frac: float,
) -> SystemBalance:
    """The energy balance of one system from its per-period energies (pure; docs/city.md).

    ``energy_in_gj``: period -> applied energy into the ground (> 0 heat
    stored); the window is ``window_periods`` periods from
    ``first_injection_period``, cut at ``last_period`` (the run's last).
    """
    if first_injection_period is None:
        return SystemBalance(building_id, None, window_periods, 0, True, 0.0, 0.0, 0.0, 0.0, None)
    end = min(first_injection_period + window_periods - 1, last_period)
    inside = [e for p, e in energy_in_gj.items() if first_injection_period <= p <= end]
    stored = float(sum(e for e in inside if e > 0))
    extracted = float(-sum(e for e in inside if e < 0))
    net = stored - extracted
    tol = tolerance_frac * max(stored, extracted)
    covered = max(0, end - first_injection_period + 1)
    return SystemBalance(
        building_id=building_id,
        first_injection_period=first_injection_period,
        window_periods=window_periods,
        periods_covered=covered,
        partial=covered < window_periods,
        heat_stored_gj=stored,
        heat_extracted_gj=extracted,
        net_energy_gj=net,
        tolerance_gj=tol,
        within_tolerance=abs(net) <= tol + 1e-9,
    )


def rules_figures(trace: Trace, scenario: Scenario, volume_violations: int) -> dict[str, Any]:
    """The Dutch ATES rules checked on a run (summary.json ``rules``; docs/city.md).

    * ``injection_temp_violations``: well-periods that injected (flow > 0)
      above ``aquifer.max_injection_temp_c``, from the ``Applied`` messages'
      well flows;
    * ``volume_violations``: well-years over their permit's yearly volume
      (``city.well_years_over_volume``, given);
    * ``systems``: each building's :class:`SystemBalance` over the 5 years
      (:data:`grid.physics.LEGAL_BALANCE_YEARS`) from its first injection;
      ``balance_violations`` the systems whose complete window is out of
      tolerance, ``balance_violations_partial`` those whose window so far is
      (runs shorter than the window);
    * ``area_yearly_balance_gj``: the area's net energy per storage year.
    """
    ppy = periods_per_year(scenario.period_h)
    window = LEGAL_BALANCE_YEARS * ppy
    frac = scenario.buildings.system_balance_tolerance_frac
    limit_c = scenario.aquifer.max_injection_temp_c
    energies: dict[str, dict[int, float]] = collections.defaultdict(dict)
    first: dict[str, int] = {}
    yearly: dict[int, float] = collections.defaultdict(float)
    too_warm = 0
    last = max(trace.applied, default=-1)
    for k in sorted(trace.applied):
        for a in trace.applied[k]:
            energies[a.agent_id][k] = energies[a.agent_id].get(k, 0.0) + a.energy_in_gj
            yearly[storage_year(k, ppy)] += a.energy_in_gj
            injects = [w for w in a.wells if w.flow_m3_per_h > 0]
            if injects and a.agent_id not in first:
                first[a.agent_id] = k
            too_warm += sum(1 for w in injects if w.inj_temp_c > limit_c + 1e-9)
    systems = [system_balance(b, energies[b], first.get(b), last, window, frac) for b in sorted(energies)]
    out_of = [s for s in systems if s.within_tolerance is False]
    return dict(
        max_injection_temp_c=limit_c,
        injection_temp_violations=too_warm,
        volume_violations=int(volume_violations),
        balance_window_periods=window,
        balance_tolerance_frac=frac,
        balance_violations=sum(1 for s in out_of if not s.partial),
        balance_violations_partial=sum(1 for s in out_of if s.partial),
        balance_partial_systems=sum(1 for s in systems if s.partial and s.first_injection_period is not None),
        systems=[dataclasses.asdict(s) for s in systems],
        area_yearly_balance_gj={str(y): v for y, v in sorted(yearly.items())},
    )


def write_kpis(
    mcap_path: str | Path | Trace,
    scenario: Scenario,
    out_dir: str | Path,
    coordinator_periods: list[dict] | None = None,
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
