"""A building's demand for the run: the series its plant serves and the climatology its forecasts use.

Seeded and pure: the weather from the scenario seed (one climate for the
area), the building's noise from its own seed, its size from its
``demand_scale`` (docs/demand.md). Three models: the paper's profile, degree
days on a synthetic weather series, and the standard load profiles on the
measured (TRY2010 or CSV) weather extended by generated years.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agents import demand as dm
from agents.demand import HOURS_PER_YEAR, PERIOD0_DAY_OF_YEAR
from grid import physics
from grid import weather as wx
from grid.protocol.scenario import BuildingSite, Scenario

if TYPE_CHECKING:  # pragma: no cover
    from grid.weather import HourlyWeather

__all__ = [
    "BuildingDemand",
    "building_demand",
    "building_demand_detail",
    "building_climatology",
    "demand_series_gj",
    "measured_weather",
    "scenario_weather",
    "CLIMATOLOGY_YEARS",
]


def demand_series_gj(sc: Scenario, site: BuildingSite, weeks: int | None = None) -> np.ndarray:
    """The building's weekly demand for the run plus one horizon [GJ/week].

    Seeded: the weather series from the scenario seed (one climate for the
    area), the building's noise from its own seed, its size from its
    ``demand_scale``. This is the actual demand the plant serves; the MPC
    plans on it only with ``mpc.forecast = "perfect"`` (as the paper assumes
    the demand known a priori), else on a forecast (:mod:`agents.forecast`).
    """
    return building_demand(sc, site, weeks)[0]


@dataclass(frozen=True)
class BuildingDemand:
    """A building's demand series for the run (one entry per period unless said).

    ``net_gj`` the signed demand the plant serves (> 0 heat); ``hourly_net_gj``
    (periods x period_h) its hours with the standard-profile model, else None;
    ``outdoor_temp_c`` the period's mean outdoor temperature of the weather the
    model runs on (the degree-day model's synthetic weekly series, the measured
    weather's period means; None for the paper's profile, which has no weather);
    ``heat_peak_gj_per_h`` / ``cool_peak_gj_per_h`` the period's peak hour of
    heating / cooling (standard profiles only, else None).
    """

    net_gj: np.ndarray
    hourly_net_gj: np.ndarray | None = None
    outdoor_temp_c: np.ndarray | None = None
    heat_peak_gj_per_h: np.ndarray | None = None
    cool_peak_gj_per_h: np.ndarray | None = None


def building_demand(sc: Scenario, site: BuildingSite, weeks: int | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """The building's demand per period [GJ] and, for the standard-profile model, its hours [GJ/h].

    The second item is None for the degree-day and paper models (no hourly
    series); with ``demand.model = "standard_profiles"`` it is the
    (periods x period_h) hourly net demand the plant takes the peak share
    from (docs/demand.md).
    """
    out = building_demand_detail(sc, site, weeks)
    return out.net_gj, out.hourly_net_gj


def building_demand_detail(sc: Scenario, site: BuildingSite, weeks: int | None = None) -> BuildingDemand:
    """The building's demand with its outdoor temperature and peak hours (:class:`BuildingDemand`)."""
    d = sc.demand
    n = weeks if weeks is not None else sc.periods + sc.horizon + 1
    s = site.demand_scale
    if d.model == "paper":
        return BuildingDemand(
            dm.paper_profile(
                n, start_week=d.start_week, heat_peak_gj=d.heat_peak_gj * s, surplus_peak_gj=d.surplus_peak_gj * s
            )
        )
    if d.model == "standard_profiles":
        period_h = int(round(sc.period_h))
        weather = scenario_weather(sc, n)
        out = dm.standard_profile_demand(
            weather,
            sc.building_type(site),
            d.annual_heat_gj * s,
            periods=n,
            period_h=period_h,
            start_week=d.start_week,
            noise_rel=d.noise_rel,
            seed=site.seed,
            annual_cool_gj=site.annual_cool_gj,
        )
        return BuildingDemand(
            out.net_gj,
            out.hourly_net_gj,
            dm.period_outdoor_temp_c(weather, periods=n, period_h=period_h, start_week=d.start_week),
            out.heat_peak_gj_per_h,
            out.cool_peak_gj_per_h,
        )
    temp = dm.synthetic_outdoor_temperature_c(
        n + d.start_week,
        mean_c=d.weather_mean_c,
        amplitude_k=d.weather_amplitude_k,
        noise_k=d.weather_noise_k,
        seed=sc.seed,
    )[d.start_week :]
    return BuildingDemand(
        dm.degree_day_demand(
            temp,
            heat_gj_per_kd=d.heat_gj_per_kd * s,
            cool_gj_per_kd=d.cool_gj_per_kd * s,
            heating_base_c=d.heating_base_c,
            cooling_base_c=d.cooling_base_c,
            noise_rel=d.noise_rel,
            seed=site.seed,
        ),
        outdoor_temp_c=np.asarray(temp, dtype=float),
    )


#: generated weather years the standard-profile climatology averages besides the measured ones (docs/demand.md)
CLIMATOLOGY_YEARS = 8
#: the climatology's weather years come from their own stream of the scenario seed (never the run's weather)
_CLIMATOLOGY_STREAM = 0xC11A


def building_climatology(sc: Scenario, site: BuildingSite, weeks: int | None = None) -> np.ndarray:
    """The building's expected demand per period [GJ], what ``mpc.forecast`` = "climatology" / "blend" plan on.

    Degree days: the expected degree days of the synthetic weather's mean
    seasonal cycle with its noise (:func:`agents.demand.expected_degree_day_demand`).
    Standard profiles: the noise-free demand averaged over the measured
    weather years and :data:`CLIMATOLOGY_YEARS` generated ones drawn from
    their own stream of the seed (:func:`agents.demand.standard_profile_climatology`).
    The paper's profile has no weather: its climatology is the profile.
    Scaled by the building's ``demand_scale``, as its demand.
    """
    d = sc.demand
    n = weeks if weeks is not None else sc.periods + sc.horizon + 1
    s = site.demand_scale
    if d.model == "paper":
        return building_demand(sc, site, n)[0]
    if d.model == "standard_profiles":
        w = sc.weather
        measured = measured_weather(sc)
        seed = int(np.random.SeedSequence([sc.seed, _CLIMATOLOGY_STREAM]).generate_state(1)[0])
        years = wx.extend_years(
            measured, measured.years + CLIMATOLOGY_YEARS, seed, block_days=w.block_days, shift_days=w.shift_days
        )
        return dm.standard_profile_climatology(
            years,
            sc.building_type(site),
            d.annual_heat_gj * s,
            periods=n,
            period_h=int(round(sc.period_h)),
            start_week=d.start_week,
            annual_cool_gj=site.annual_cool_gj,
        )
    return dm.expected_degree_day_demand(
        n,
        start_week=d.start_week,
        mean_c=d.weather_mean_c,
        amplitude_k=d.weather_amplitude_k,
        noise_k=d.weather_noise_k,
        heat_gj_per_kd=d.heat_gj_per_kd * s,
        cool_gj_per_kd=d.cool_gj_per_kd * s,
        heating_base_c=d.heating_base_c,
        cooling_base_c=d.cooling_base_c,
    )


def measured_weather(sc: Scenario) -> HourlyWeather:
    """The scenario's measured hourly weather: the TRY2010 of ``weather.region`` or the CSV file."""
    w = sc.weather
    return wx.read_try2010(w.region) if w.source == "try2010" else wx.read_weather_csv(w.csv_file)


def scenario_weather(sc: Scenario, periods: int) -> HourlyWeather:
    """The area's hourly weather for ``periods`` periods: the measured years, then generated ones (seeded)."""
    w = sc.weather
    measured = measured_weather(sc)
    end_h = 24 * PERIOD0_DAY_OF_YEAR + physics.HOURS_PER_WEEK * sc.demand.start_week + periods * int(round(sc.period_h))
    years = max(measured.years, -(-end_h // HOURS_PER_YEAR))
    return wx.extend_years(measured, years, sc.seed, block_days=w.block_days, shift_days=w.shift_days)
