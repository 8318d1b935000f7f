"""Weekly building thermal-energy demand profiles [GJ per week].

Sign convention (paper Section 2.3, Table 1): positive = heat demand (cold
season), negative = surplus heat the building wants to store (warm season),
zero = storing mode.

* :func:`paper_profile` — an artificial periodic profile in the spirit of the
  paper's Fig. 3 (the paper does not print its profile; the shape chosen here
  is documented in docs/mpc.md).
* :func:`synthetic_outdoor_temperature_c` — a seeded weekly outdoor
  temperature series for a Dutch climate.
* :func:`degree_day_demand` — demand from any weekly outdoor temperature
  series through heating and cooling degree days, with seeded noise.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from agents.ates_model import require_int
from grid.errors import ConfigError, require_finite_array, require_range

WEEKS_PER_YEAR = 52
DAYS_PER_WEEK = 7.0


def paper_year_gj(
    *,
    heat_peak_gj: float = 60.0,
    surplus_peak_gj: float = 45.0,
    warm_weeks: int = 22,
    storing_weeks: int = 2,
) -> np.ndarray:
    """One 52-week year of the artificial profile [GJ/week].

    Week 0 is the first week of a spring storing period (early April):
    ``storing_weeks`` of zero demand, ``warm_weeks`` of surplus shaped as a
    half sine with peak ``-surplus_peak_gj``, another storing period, then
    the cold season (the remaining weeks) as a half sine with peak
    ``+heat_peak_gj``.
    """
    require_range("heat_peak_gj", heat_peak_gj, 0.0, None)
    require_range("surplus_peak_gj", surplus_peak_gj, 0.0, None)
    cold_weeks = WEEKS_PER_YEAR - warm_weeks - 2 * storing_weeks
    if storing_weeks < 0 or warm_weeks < 1 or cold_weeks < 1:
        raise ConfigError(
            "warm_weeks",
            warm_weeks,
            f"an integer in [1, {WEEKS_PER_YEAR - 1 - 2 * max(storing_weeks, 0)}]",
            f"with storing_weeks = {storing_weeks}",
        )

    def half_sine(n: int) -> np.ndarray:
        return np.sin(np.pi * (np.arange(n) + 0.5) / n)

    zero = np.zeros(storing_weeks)
    return np.concatenate([zero, -surplus_peak_gj * half_sine(warm_weeks), zero, heat_peak_gj * half_sine(cold_weeks)])


def paper_profile(weeks: int, *, start_week: int = 0, **year_kwargs: Any) -> np.ndarray:
    """The artificial profile repeated year after year, ``weeks`` values [GJ/week]."""
    weeks = require_int("weeks", weeks, 1)
    year = paper_year_gj(**year_kwargs)
    idx = (np.arange(weeks) + int(start_week)) % year.size
    return year[idx]


def synthetic_outdoor_temperature_c(
    weeks: int,
    *,
    mean_c: float = 10.5,
    amplitude_k: float = 7.5,
    coldest_week: int = 43,
    noise_k: float = 1.5,
    seed: int | None = 0,
) -> np.ndarray:
    """Weekly mean outdoor temperature [deg C]: an annual cosine plus AR(1) noise.

    Defaults approximate De Bilt (NL): annual mean ~10.5 C, January ~3 C, July
    ~18 C. ``coldest_week`` is counted from week 0 of :func:`paper_profile`
    (early April), so 43 is late January. ``noise_k`` is the stationary
    standard deviation of week-to-week weather noise (lag-1 correlation 0.6).
    Same seed, same series.
    """
    weeks = require_int("weeks", weeks, 1)
    require_range("amplitude_k", amplitude_k, 0.0, None)
    require_range("noise_k", noise_k, 0.0, None)
    require_range("mean_c", mean_c, -60.0, 60.0)
    rng = np.random.default_rng(seed)
    w = np.arange(weeks)
    base = mean_c - amplitude_k * np.cos(2 * np.pi * (w - coldest_week) / WEEKS_PER_YEAR)
    phi = 0.6
    eps = rng.normal(0.0, noise_k * np.sqrt(1 - phi**2), size=weeks)
    noise = np.empty(weeks)
    noise[0] = rng.normal(0.0, noise_k)
    for k in range(1, weeks):
        noise[k] = phi * noise[k - 1] + eps[k]
    return base + noise


def degree_days(
    temp_c: ArrayLike, heating_base_c: float = 14.0, cooling_base_c: float = 16.0
) -> tuple[np.ndarray, np.ndarray]:
    """(HDD, CDD) per week [K*day] from weekly mean temperatures [deg C].

    HDD = 7 * max(0, T_heat_base - T), CDD = 7 * max(0, T - T_cool_base).
    Weeks with the temperature between the two bases have neither (storing).
    """
    t = require_finite_array("temp_c", temp_c)
    require_range("cooling_base_c", cooling_base_c, heating_base_c, None)
    hdd = DAYS_PER_WEEK * np.maximum(0.0, heating_base_c - t)
    cdd = DAYS_PER_WEEK * np.maximum(0.0, t - cooling_base_c)
    return hdd, cdd


def degree_day_demand(
    temp_c: ArrayLike,
    *,
    heat_gj_per_kd: float = 0.8,
    cool_gj_per_kd: float = 2.0,
    heating_base_c: float = 14.0,
    cooling_base_c: float = 16.0,
    noise_rel: float = 0.05,
    seed: int | None = 0,
) -> np.ndarray:
    """Weekly demand [GJ/week] = heat_gj_per_kd * HDD - cool_gj_per_kd * CDD, with noise.

    ``noise_rel`` is the standard deviation of a multiplicative lognormal
    factor per week (so zero-demand weeks stay exactly zero and no week
    changes sign). Office-style base temperatures (heating below 14 C, cooling
    above 16 C, internal gains in between) are defaults, not data. The
    defaults size the profile for the ``paper2016`` preset (peak ~60 GJ/week);
    scale both coefficients for larger buildings.
    """
    require_range("heat_gj_per_kd", heat_gj_per_kd, 0.0, None)
    require_range("cool_gj_per_kd", cool_gj_per_kd, 0.0, None)
    require_range("noise_rel", noise_rel, 0.0, 1.0)
    hdd, cdd = degree_days(temp_c, heating_base_c, cooling_base_c)
    rng = np.random.default_rng(seed)
    factor = np.exp(rng.normal(-0.5 * noise_rel**2, noise_rel, size=hdd.size))
    demand_gj: np.ndarray = (heat_gj_per_kd * hdd - cool_gj_per_kd * cdd) * factor
    return demand_gj


__all__ = [
    "paper_year_gj",
    "paper_profile",
    "synthetic_outdoor_temperature_c",
    "degree_days",
    "degree_day_demand",
]
