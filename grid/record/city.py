"""The run's end figures of the city (summary.json ``city`` and ``well_volumes``).

:func:`city_figures`: the last KPI row's figures, the subsurface of the
permitted wells three ways and the GHG saved per m³ of each;
:func:`well_volume_figures`: each well's yearly injected volume against its
permit. Both are pure functions of the KPI rows or the :class:`Trace`.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import statistics
from dataclasses import dataclass
from typing import Any

from grid.physics import (
    design_thermal_volume_m3,
    kept_distance_volume_m3,
    spacing_volume_m3,
    storage_year,
    thermal_radius_m,
    yearly_volume_limit_m3,
)
from grid.protocol.scenario import Scenario, periods_per_year
from grid.record.trace import Trace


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
    ppy = periods_per_year(scenario.period_h)
    permit = permit_volumes_m3(trace, wells)
    kinds: dict[str, str] = {str(w["well_id"]): str(w.get("kind", "")) for w in wells}
    by_year = injected_by_year(trace, scenario.period_h, ppy, kinds)
    aquifer_radius = aquifer_radius_max_m(trace)
    rows = [
        well_volume(
            wid,
            permit.get(wid, scenario.buildings.design_volume_m3),
            by_year.get(wid, {}),
            kinds,
            aquifer_radius,
            scenario,
        )
        for wid in sorted(set(by_year) | set(permit))
    ]
    return {"wells": [dataclasses.asdict(r) for r in rows], "city": volume_city_figures(rows, trace, scenario)}


def permit_volumes_m3(trace: Trace, wells: list[dict[str, Any]]) -> dict[str, float]:
    """Well id -> its permit's volume [m³]: the placed wells' ``volume_m3``, else the grant's."""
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
    return permit


def injected_by_year(trace: Trace, period_h: float, ppy: int, kinds: dict[str, str]) -> dict[str, dict[int, float]]:
    """Well id -> storage year -> the volume injected [m³] (flow > 0 x period_h); adds the kinds of
    the wells the ``Applied`` messages name to ``kinds``."""
    by_year: dict[str, dict[int, float]] = collections.defaultdict(lambda: collections.defaultdict(float))
    for k, aps in trace.applied.items():
        year = storage_year(k, ppy)
        for a in aps:
            for wf in a.wells:
                kinds.setdefault(wf.well_id, wf.kind)
                if wf.flow_m3_per_h > 0:
                    by_year[wf.well_id][year] += wf.flow_m3_per_h * period_h
    return by_year


def aquifer_radius_max_m(trace: Trace) -> dict[str, float]:
    """Well id -> the largest thermal radius the aquifer reported for it [m]."""
    radius: dict[str, float] = {}
    for st in trace.states.values():
        for ws in st.wells:
            radius[ws.well_id] = max(radius.get(ws.well_id, 0.0), ws.thermal_radius_m)
    return radius


def well_volume(
    wid: str,
    volume_m3: float,
    year_volumes_m3: dict[int, float],
    kinds: dict[str, str],
    aquifer_radius: dict[str, float],
    scenario: Scenario,
) -> WellVolume:
    """One well's :class:`WellVolume` from its permit's volume and its injected volume per storage year."""
    aq = scenario.aquifer
    limit = yearly_volume_limit_m3(volume_m3, scenario.buildings.design_volume_tolerance)
    years = {y: v for y, v in year_volumes_m3.items() if v > 0}
    largest = max(years.values(), default=0.0)
    return WellVolume(
        well_id=wid,
        kind=kinds.get(wid, ""),
        design_volume_m3=volume_m3,
        design_radius_m=thermal_radius_m(volume_m3, aq.thickness_m, aq.heat_capacity_j_per_m3_k),
        year_volumes_m3={str(y): round(v, 3) for y, v in sorted(years.items())},
        max_year_volume_m3=largest,
        realised_radius_m=thermal_radius_m(largest, aq.thickness_m, aq.heat_capacity_j_per_m3_k),
        aquifer_radius_max_m=aquifer_radius.get(wid),
        years_over_volume=sum(1 for v in years.values() if v > limit * (1 + 1e-9)),
        years_over_design_volume=sum(1 for v in years.values() if v > volume_m3 * (1 + 1e-9)),
    )


def volume_city_figures(rows: list[WellVolume], trace: Trace, scenario: Scenario) -> dict[str, Any]:
    """The run's figures of the wells' volumes (summary.json ``city``): radii, yearly volumes, the
    well-years over their volume, and the plants' clamped volume, chiller electricity and mean COP."""
    used = [r for r in rows if r.max_year_volume_m3 > 0]
    realised = [r.realised_radius_m for r in used]

    def median_volume(kind: str) -> float | None:
        vols = [v for r in used if r.kind == kind for v in r.year_volumes_m3.values()]
        return statistics.median(vols) if vols else None

    clamped_m3 = chiller_gj = heat_gj = hp_gj = 0.0
    for aps in trace.applied.values():
        for a in aps:
            clamped_m3 += a.clamped_volume_m3
            chiller_gj += a.backup_electricity_gj
            if a.cop is not None and a.cop > 0 and a.delivered_heat_gj > 0:
                heat_gj += a.delivered_heat_gj
                hp_gj += a.delivered_heat_gj / a.cop
    return dict(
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
