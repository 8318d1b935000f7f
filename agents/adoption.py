"""When a building adopts ATES, and when it asks for another doublet (the agent-based part).

The rule (all parameters in the scenario's ``[adoption]`` section; the
exact rules of the agent-based model behind the paper are not published, so
these are stated here and chosen to be simple and economic):

* **Payback.** Over the next year of its own demand forecast the building
  prices its conventional supply (gas boiler for heat: heat / boiler
  efficiency x gas price; electric chiller for cold: cold / EER x
  electricity price) against what ``n`` doublets would cost: each doublet
  serves at most its design volume per season (c_w V dT_nominal of ground
  energy, times alpha = COP / (COP - 1) for heat) and at most its peak flow
  per week; served heat costs the heat-pump electricity, served cold only
  the groundwater pump; the rest stays conventional. The payback of the
  n-th doublet is its investment (``capex_eur_per_doublet``) over the
  yearly saving it adds to n - 1 doublets. A building is *willing* when
  that payback is at most ``max_payback_years``.
* **Adoption.** A conventional building that is willing asks for its first
  permit with probability ``hazard_per_period`` in each period (a seeded
  hazard rate: buildings adopt one by one, in a random order).
* **Expansion.** A building whose doublets have all run for at least
  ``expand_window_periods`` and that still left at least
  ``expand_backup_share`` of its demand to the backup over that window asks
  for another doublet (same hazard), if the next doublet is also willing
  and it has fewer than ``max_doublets``.
* **Denials.** After a denial it waits ``retry_after_periods``; after
  ``max_denials`` denials it gives up for the rest of the run.

Pure functions; the random draws come from the agent's seeded generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from agents.ates_model import AtesParams
from grid import physics

__all__ = ["PayBackInputs", "expected_season_volumes_m3", "yearly_saving_eur", "payback_years", "wants_doublet"]


@dataclass(frozen=True)
class PayBackInputs:
    capex_eur_per_doublet: float
    gas_price_eur_per_gj: float
    electricity_price_eur_per_gj: float
    boiler_efficiency: float
    chiller_eer: float
    design_volume_m3: float
    max_payback_years: float


def _served_gj(
    demand_year_gj: ArrayLike, doublets: int, params: AtesParams, season_volume_m3: float, nominal_delta_t_k: float
) -> tuple[float, float, float]:
    """(heat served, cold served [GJ], ground energy per m³ [GJ/m³]) of ``doublets`` doublets over the
    year: each week at most the doublets' peak flow, each season at most ``season_volume_m3`` per
    doublet (c_w V dT_nominal of ground energy, times alpha for heat)."""
    d = np.asarray(demand_year_gj, dtype=float)
    heat, cold = np.maximum(d, 0.0), np.maximum(-d, 0.0)
    ground_per_m3 = physics.WATER_HEAT_CAPACITY_J_PER_M3_K * nominal_delta_t_k / physics.J_PER_GJ
    season_gj = doublets * season_volume_m3 * ground_per_m3
    week_gj = doublets * params.u_max_m3_per_h * params.tau_h * ground_per_m3
    alpha = params.alpha
    heat_served = min(float(np.minimum(heat, alpha * week_gj).sum()), alpha * season_gj)
    cold_served = min(float(np.minimum(cold, week_gj).sum()), season_gj)
    return heat_served, cold_served, ground_per_m3


def yearly_saving_eur(
    demand_year_gj: ArrayLike, doublets: int, params: AtesParams, x: PayBackInputs, nominal_delta_t_k: float
) -> float:
    """Yearly cost saving of ``doublets`` doublets against the conventional system [EUR]."""
    if doublets <= 0:
        return 0.0
    heat_served, cold_served, ground_per_m3 = _served_gj(
        demand_year_gj, doublets, params, x.design_volume_m3, nominal_delta_t_k
    )
    alpha = params.alpha
    conventional = (
        heat_served / x.boiler_efficiency * x.gas_price_eur_per_gj
        + cold_served / x.chiller_eer * x.electricity_price_eur_per_gj
    )
    pumped_m3 = (heat_served / alpha + cold_served) / ground_per_m3
    pump_gj = params.eta_p_kwh_per_m3_m * params.screen_length_m * pumped_m3 / physics.KWH_PER_GJ
    ates = (heat_served / alpha / (params.cop - 1.0) + pump_gj) * x.electricity_price_eur_per_gj
    return conventional - ates


def expected_season_volumes_m3(
    demand_year_gj: ArrayLike,
    doublets: int,
    params: AtesParams,
    year_limit_m3: float,
    nominal_delta_t_k: float,
) -> tuple[float, float]:
    """What each of ``doublets`` doublets is expected to move in a year: (storage season, cold -> warm
    for the cold served; recovery season, warm -> cold for the heat served) [m³].

    The served energies of :func:`yearly_saving_eur` (:func:`_served_gj`: each week at most the doublets' peak
    flow, the year at most ``year_limit_m3`` per doublet and season), turned into volumes at the
    nominal temperature difference: the heat pump takes 1 / alpha of the heat from the ground.
    A heat-dominated building's recovery volume exceeds its storage volume; the permit check
    (rule "predicted") carries the field forward with these instead of the symmetric design volume.
    """
    if doublets <= 0 or np.asarray(demand_year_gj).size == 0:
        return 0.0, 0.0
    heat_served, cold_served, ground_per_m3 = _served_gj(
        demand_year_gj, doublets, params, year_limit_m3, nominal_delta_t_k
    )
    per = doublets * ground_per_m3
    return cold_served / per, heat_served / params.alpha / per


def payback_years(
    demand_year_gj: ArrayLike, doublets: int, params: AtesParams, x: PayBackInputs, nominal_delta_t_k: float
) -> float:
    """Payback of the ``doublets``-th doublet [years] (inf when it saves nothing)."""
    gain = yearly_saving_eur(demand_year_gj, doublets, params, x, nominal_delta_t_k) - yearly_saving_eur(
        demand_year_gj, doublets - 1, params, x, nominal_delta_t_k
    )
    return x.capex_eur_per_doublet / gain if gain > 0 else float("inf")


def wants_doublet(
    *,
    draw: float,
    hazard: float,
    payback: float,
    max_payback_years: float,
    backup_share: float | None,
    expand_backup_share: float,
    has_doublets: bool,
) -> bool:
    """The period's decision: willing (payback), in need (no system yet, or too much backup), and
    this period's hazard draw below the hazard rate."""
    if payback > max_payback_years:
        return False
    if has_doublets and (backup_share is None or backup_share < expand_backup_share):
        return False
    return draw < hazard
