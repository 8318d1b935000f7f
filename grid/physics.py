"""Physical constants and the thermal radius: one source for every process.

Placement, permits, the coordinator, the agents and the aquifer's reports
all compute the thermal radius of a well with :func:`thermal_radius_m` and
the heat a volume of water carries with :data:`WATER_HEAT_CAPACITY_J_PER_M3_K`.

* Water: rho_w = 1000 kg/m³, c_w = 4180 J/(kg K), so the volumetric heat
  capacity is 4.18 MJ/(m³ K).
* Aquifer (saturated sand): c_aq = n c_w + (1 - n) rho_s c_s
  (Bloemendal et al., "Methods for planning of ATES systems", Applied
  Energy 216, 2018); with n = 0.3, rho_s = 2640 kg/m³, c_s = 710 J/(kg K)
  (the open SEAWAT-based ATES parameter set of TU Delft/KWR) it is
  2.566 MJ/(m³ K).
* Thermal radius of a stored volume V over a screen (aquifer) length L:
  R_th = sqrt(c_w V / (c_aq pi L)) (Bloemendal et al.); V = 100 000 m³ over
  20 m gives 50.9 m.
* Subsurface of a well: its design thermal volume pi R_th² L, and the
  volume its spacing rule reserves, pi (d R_th / 2)² L — wells of opposite
  temperature at least d R_th apart (Rostampour et al., Energy Procedia 97,
  2016, Section 3) leave each well the circle of radius d R_th / 2 to itself.
  A permit's yearly volume per well is the V of its design
  radius (:func:`storage_year`: the 52-period years from the run's start).
* Heat pump: a Carnot-fraction model, COP = eta_c T_supply / (T_supply -
  T_source) with temperatures in K (:func:`carnot_fraction_cop`); eta_c is
  fixed by one nominal point (:func:`carnot_efficiency`).

Pure functions of floats or numpy arrays; no state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import overload

import numpy as np
from numpy.typing import ArrayLike

from grid.errors import ConfigError

__all__ = [
    "WATER_DENSITY_KG_PER_M3",
    "WATER_SPECIFIC_HEAT_J_PER_KG_K",
    "WATER_HEAT_CAPACITY_J_PER_M3_K",
    "J_PER_GJ",
    "J_PER_KWH",
    "KWH_PER_GJ",
    "SAND_POROSITY",
    "SAND_SOLID_DENSITY_KG_PER_M3",
    "SAND_SOLID_HEAT_CAPACITY_J_PER_KG_K",
    "SAND_AQUIFER_HEAT_CAPACITY_J_PER_M3_K",
    "REFERENCE_AQUIFER_THICKNESS_M",
    "HOURS_PER_YEAR",
    "HOURS_PER_WEEK",
    "PERIOD_H",
    "aquifer_heat_capacity_j_per_m3_k",
    "thermal_radius_m",
    "thermal_volume_m3",
    "design_thermal_volume_m3",
    "spacing_volume_m3",
    "kept_distance_volume_m3",
    "water_energy_gj",
    "KELVIN_OFFSET_K",
    "NOMINAL_HEATING_SUPPLY_TEMP_C",
    "MIN_HEAT_PUMP_LIFT_K",
    "FREE_COOLING_LIMIT_C",
    "MAX_INJECTION_TEMP_C",
    "LEGAL_BALANCE_YEARS",
    "SYSTEM_BALANCE_TOLERANCE_FRAC",
    "carnot_efficiency",
    "carnot_fraction_cop",
    "storage_year",
    "yearly_volume_limit_m3",
]

#: rho_w [kg/m³].
WATER_DENSITY_KG_PER_M3 = 1000.0
#: c_w [J/(kg K)].
WATER_SPECIFIC_HEAT_J_PER_KG_K = 4180.0
#: rho_w c_w [J/(m³ K)].
WATER_HEAT_CAPACITY_J_PER_M3_K = WATER_DENSITY_KG_PER_M3 * WATER_SPECIFIC_HEAT_J_PER_KG_K
J_PER_GJ = 1e9
#: A calendar year of 365 days [h] (the periods of a year: 52 weeks of 168 h).
HOURS_PER_YEAR = 8760.0
#: A week [h]: the period of the paper's model and of every shipped scenario.
HOURS_PER_WEEK = 168
#: The default period length [h]: one week. The scenario's ``period_h`` and every model that
#: steps in periods (the agents' ATES model, the aquifer back-ends, the coordinator's arrays)
#: default to it.
PERIOD_H = float(HOURS_PER_WEEK)
#: 1 kWh = 3.6 MJ.
J_PER_KWH = 3.6e6
KWH_PER_GJ = J_PER_GJ / J_PER_KWH


def aquifer_heat_capacity_j_per_m3_k(
    porosity: float,
    solid_density_kg_per_m3: float,
    solid_heat_capacity_j_per_kg_k: float,
    water_heat_capacity_j_per_m3_k: float = WATER_HEAT_CAPACITY_J_PER_M3_K,
) -> float:
    """c_aq = n c_w + (1 - n) rho_s c_s [J/(m³ K)]."""
    n = porosity
    return n * water_heat_capacity_j_per_m3_k + (1.0 - n) * solid_density_kg_per_m3 * solid_heat_capacity_j_per_kg_k


#: The reference aquifer (saturated sand, see the module doc): porosity n [-].
SAND_POROSITY = 0.3
#: rho_s of the sand grains [kg/m³].
SAND_SOLID_DENSITY_KG_PER_M3 = 2640.0
#: c_s of the sand grains [J/(kg K)].
SAND_SOLID_HEAT_CAPACITY_J_PER_KG_K = 710.0
#: Thickness (screen length) of the reference aquifer [m] (the paper's Section 3 aquifer).
REFERENCE_AQUIFER_THICKNESS_M = 20.0
#: c_aq of the reference aquifer, 2.566 MJ/(m³ K).
SAND_AQUIFER_HEAT_CAPACITY_J_PER_M3_K = aquifer_heat_capacity_j_per_m3_k(
    SAND_POROSITY, SAND_SOLID_DENSITY_KG_PER_M3, SAND_SOLID_HEAT_CAPACITY_J_PER_KG_K
)


@overload
def thermal_radius_m(
    volume_m3: float, length_m: float, aquifer_heat_capacity: float, water_heat_capacity: float = ...
) -> float: ...


@overload
def thermal_radius_m(
    volume_m3: np.ndarray, length_m: float, aquifer_heat_capacity: float, water_heat_capacity: float = ...
) -> np.ndarray: ...


def thermal_radius_m(
    volume_m3: float | np.ndarray,
    length_m: float,
    aquifer_heat_capacity: float,
    water_heat_capacity: float = WATER_HEAT_CAPACITY_J_PER_M3_K,
) -> float | np.ndarray:
    """R_th = sqrt(c_w V / (c_aq pi L)) [m]; negative volumes count as zero.

    Heat capacities in J/(m³ K); a float for a float, an array for an array.
    """
    v = np.maximum(np.asarray(volume_m3, dtype=float), 0.0)
    r = np.sqrt(water_heat_capacity * v / (aquifer_heat_capacity * math.pi * length_m))
    return float(r) if r.ndim == 0 else r


@overload
def thermal_volume_m3(radius_m: float, length_m: float) -> float: ...


@overload
def thermal_volume_m3(radius_m: np.ndarray, length_m: float) -> np.ndarray: ...


def thermal_volume_m3(radius_m: float | np.ndarray, length_m: float) -> float | np.ndarray:
    """pi R² L [m³]: the aquifer volume within ``radius_m`` of a well screened over ``length_m``
    (the thermal volume of a well of thermal radius R; the one home of pi R² H, which the
    volumes below sum). A float for a float, an array for an array."""
    v = math.pi * radius_m * radius_m * length_m
    return v


def design_thermal_volume_m3(radius_m: ArrayLike, length_m: float) -> float:
    """Σ pi R_th² L over the wells' design thermal radii ``radius_m`` [m³]."""
    r = np.asarray(radius_m, dtype=float)
    return float(np.sum(thermal_volume_m3(r, length_m)))


def spacing_volume_m3(radius_m: ArrayLike, spacing_factor: float, length_m: float) -> float:
    """Σ pi (d R_th / 2)² L over the wells' design thermal radii ``radius_m`` [m³]: the subsurface
    a spacing rule of d R_th between wells of opposite temperature reserves for each well, its
    share (the circle of radius d R_th / 2) of the distance it must keep."""
    r = 0.5 * spacing_factor * np.asarray(radius_m, dtype=float)
    return float(np.sum(thermal_volume_m3(r, length_m)))


def kept_distance_volume_m3(
    radius_m: ArrayLike,
    xy_m: ArrayLike,
    kinds: Sequence[str],
    owners: Sequence[str],
    spacing_factor: float,
    length_m: float,
) -> float:
    """Σ pi (s / 2)² L with s per well the distance to the nearest well of the opposite kind of
    another owner, at most d R_th [m³]: the subsurface a permit rule without a fixed spacing
    (``permit_rule = "predicted"``) leaves each well, its share of the distance it actually
    keeps. With every well d R_th or more from the others it is :func:`spacing_volume_m3`."""
    r = np.asarray(radius_m, dtype=float)
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    kind = np.asarray(kinds)
    owner = np.asarray(owners)
    if not (r.size == xy.shape[0] == kind.size == owner.size):
        raise ConfigError(
            "wells", (r.size, xy.shape[0], kind.size, owner.size), "one radius, position, kind and owner a well"
        )
    dist = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    other = (kind[:, None] != kind[None, :]) & (owner[:, None] != owner[None, :])
    nearest = np.where(other, dist, np.inf).min(axis=1, initial=np.inf)
    s = np.minimum(nearest, spacing_factor * r)
    return float(np.sum(thermal_volume_m3(0.5 * s, length_m)))


def water_energy_gj(volume_m3: ArrayLike, delta_t_k: ArrayLike) -> np.ndarray | float:
    """Heat a volume of water carries over a temperature difference, c_w V dT [GJ]."""
    energy_gj: np.ndarray | float = (
        WATER_HEAT_CAPACITY_J_PER_M3_K
        * np.asarray(volume_m3, dtype=float)
        * np.asarray(delta_t_k, dtype=float)
        / J_PER_GJ
    )
    return energy_gj


#: 0 °C in K.
KELVIN_OFFSET_K = 273.15
#: Supply temperature of a building's low-temperature heating [°C]: the W10/W45 rating point of
#: water-to-water heat pumps in EN 14511-2 (docs/city.md); the default of
#: ``buildings.heating_supply_temp_c`` and the nominal point of the presets' heat pump.
NOMINAL_HEATING_SUPPLY_TEMP_C = 45.0

#: Highest temperature an open ground-energy system may inject [°C]: the Dutch Besluit
#: bodemenergiesystemen (2013); the default of ``aquifer.max_injection_temp_c`` (docs/city.md).
MAX_INJECTION_TEMP_C = 25.0
#: Years over which a system's energy balance is judged, from its first injection [years]: the
#: Dutch practice of the energy-balance requirement (docs/city.md); the "legal" balancing window.
LEGAL_BALANCE_YEARS = 5
#: Share of the energy a system moves (the larger of heat stored and heat extracted over the
#: window) its net energy may reach and still count as balanced [-]: an assumption, the default
#: of ``buildings.system_balance_tolerance_frac`` (docs/city.md).
SYSTEM_BALANCE_TOLERANCE_FRAC = 0.1
#: Direct (free) cooling from a cold well only while the water it draws is below this [°C]: a
#: building's chilled water for chilled beams / cooled ceilings runs at 14-16 °C, at least 1 K
#: above the room's dew point (12.9 °C at 24 °C, 50 % RH); docs/city.md. The default of
#: ``buildings.free_cooling_limit_c``.
FREE_COOLING_LIMIT_C = 14.0
#: Smallest lift T_supply - T_source the heat-pump model takes [K] (a guard: no COP blows up).
MIN_HEAT_PUMP_LIFT_K = 1.0


def carnot_efficiency(cop: float, source_temp_c: float, supply_temp_c: float) -> float:
    """eta_c such that eta_c T_supply / (T_supply - T_source) equals ``cop`` at that nominal point."""
    t_sup = supply_temp_c + KELVIN_OFFSET_K
    lift = max(supply_temp_c - source_temp_c, MIN_HEAT_PUMP_LIFT_K)
    return cop * lift / t_sup


def carnot_fraction_cop(source_temp_c: float, supply_temp_c: float, efficiency: float) -> float:
    """COP_heat = eta_c T_supply / (T_supply - T_source) (temperatures in K), at least 1 K of lift.

    A water-to-water heat pump reaches a fraction eta_c of the Carnot COP; the
    colder the source water, the larger the lift and the more electricity per
    GJ of heat.
    """
    t_sup = supply_temp_c + KELVIN_OFFSET_K
    lift = max(supply_temp_c - source_temp_c, MIN_HEAT_PUMP_LIFT_K)
    return efficiency * t_sup / lift


def storage_year(period: int, periods_per_year: int) -> int:
    """The storage year of a period: the ``periods_per_year``-period years counted from the run's period 0."""
    return max(int(period), 0) // max(int(periods_per_year), 1)


def yearly_volume_limit_m3(design_volume_m3: float, tolerance: float) -> float:
    """What a well may take in one storage year: its permit's design volume plus the tolerance [m³]."""
    return design_volume_m3 * (1.0 + tolerance)
