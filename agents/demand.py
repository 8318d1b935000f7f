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
* :func:`standard_profile_demand` — hourly heat from the BDEW standard load
  profiles (``demandlib.bdew``) and hourly cooling from a degree-hour, solar
  and internal-gain model, both on measured weather (:mod:`grid.weather`),
  summed per period with each period's peak hour kept (:class:`PeriodDemand`;
  docs/demand.md).
"""

from __future__ import annotations

import datetime as _dt
import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from agents.ates_model import require_int
from grid.errors import ConfigError, require_finite_array, require_range
from grid.physics import HOURS_PER_WEEK

if TYPE_CHECKING:  # pragma: no cover
    from grid.weather import HourlyWeather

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
    base = seasonal_mean_temperature_c(weeks, mean_c=mean_c, amplitude_k=amplitude_k, coldest_week=coldest_week)
    phi = 0.6
    eps = rng.normal(0.0, noise_k * np.sqrt(1 - phi**2), size=weeks)
    noise = np.empty(weeks)
    noise[0] = rng.normal(0.0, noise_k)
    for k in range(1, weeks):
        noise[k] = phi * noise[k - 1] + eps[k]
    return base + noise


def seasonal_mean_temperature_c(
    weeks: int, *, mean_c: float = 10.5, amplitude_k: float = 7.5, coldest_week: int = 43
) -> np.ndarray:
    """The synthetic weather's mean seasonal cycle [deg C]: the annual cosine of
    :func:`synthetic_outdoor_temperature_c` without its noise (week 0 as there)."""
    w = np.arange(weeks)
    base: np.ndarray = mean_c - amplitude_k * np.cos(2 * np.pi * (w - coldest_week) / WEEKS_PER_YEAR)
    return base


def expected_degree_days(
    mean_temp_c: ArrayLike, sd_k: float, heating_base_c: float = 14.0, cooling_base_c: float = 16.0
) -> tuple[np.ndarray, np.ndarray]:
    """(E[HDD], E[CDD]) per week [K*day] of a weekly mean temperature T ~ Normal(mean_temp_c, sd_k^2).

    E[max(0, X)] = m Phi(m / s) + s phi(m / s) for X ~ N(m, s^2): the expected
    degree days, not the degree days of the expected temperature (which miss
    the weeks the noise pushes across a base temperature). ``sd_k`` = 0 gives
    :func:`degree_days` of the mean.
    """
    t = require_finite_array("mean_temp_c", mean_temp_c)
    sd = require_range("sd_k", sd_k, 0.0, None)
    require_range("cooling_base_c", cooling_base_c, heating_base_c, None)

    def e_pos(m: np.ndarray) -> np.ndarray:
        if sd == 0.0:
            plain: np.ndarray = np.maximum(0.0, m)
            return plain
        from scipy.special import ndtr

        z = m / sd
        cdf = ndtr(z)
        pdf = np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
        out: np.ndarray = m * cdf + sd * pdf
        return out

    return DAYS_PER_WEEK * e_pos(heating_base_c - t), DAYS_PER_WEEK * e_pos(t - cooling_base_c)


def expected_degree_day_demand(
    weeks: int,
    *,
    start_week: int = 0,
    mean_c: float = 10.5,
    amplitude_k: float = 7.5,
    coldest_week: int = 43,
    noise_k: float = 1.5,
    heat_gj_per_kd: float = 0.8,
    cool_gj_per_kd: float = 2.0,
    heating_base_c: float = 14.0,
    cooling_base_c: float = 16.0,
) -> np.ndarray:
    """The degree-day model's expected demand per week [GJ/week], its climatology.

    What :func:`degree_day_demand` on :func:`synthetic_outdoor_temperature_c`
    gives on average over the weather and the demand noise, for weeks
    ``start_week .. start_week + weeks - 1`` of the synthetic year: the
    expected degree days (:func:`expected_degree_days`) of the mean seasonal
    cycle with the weather's stationary noise ``noise_k``, times the
    coefficients (the lognormal demand factor has mean 1).
    """
    weeks = require_int("weeks", weeks, 1)
    base = seasonal_mean_temperature_c(
        weeks + int(start_week), mean_c=mean_c, amplitude_k=amplitude_k, coldest_week=coldest_week
    )[int(start_week) :]
    hdd, cdd = expected_degree_days(base, noise_k, heating_base_c, cooling_base_c)
    clim: np.ndarray = heat_gj_per_kd * hdd - cool_gj_per_kd * cdd
    return clim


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


# --------------------------------------------------------------------------- standard load profiles on measured weather

GJ_PER_KWH = 0.0036
HOURS_PER_YEAR = 8760
#: period 0 of a run starts on 1 April 00:00 of the weather's first year plus ``start_week`` weeks: the
#: paper's week 0 (early April, the start of the charging season and of each storage year)
PERIOD0_DAY_OF_YEAR = 90
#: the BDEW's temperature intervals cover [-20, 40] C (demandlib raises outside them)
BDEW_TEMP_RANGE_C = (-20.0, 40.0)
#: wind class of the BDEW profiles (0: not a windy location; an assumption, docs/demand.md)
BDEW_WIND_CLASS = 0


@dataclass(frozen=True)
class BuildingType:
    """One building type of the standard-profile model (docs/demand.md has the sources).

    Heat: the BDEW standard load profile ``slp_type`` (``building_class`` 0
    for non-residential, 1-11 for EFH / MFH), space heating only.
    Cooling: per hour ``max(0, T + solar_k_per_w_m2 G - (cooling_balance_c -
    internal_gain_k occupied))``, scaled so that the reference year's cooling
    is ``cooling_ratio`` times its heat.
    """

    name: str
    slp_type: str
    building_class: int
    cooling_ratio: float
    cooling_balance_c: float
    internal_gain_k: float
    solar_k_per_w_m2: float
    open_days: tuple[int, ...]
    open_hours: tuple[int, int]


_WEEKDAYS = (0, 1, 2, 3, 4)
_ALL_DAYS = (0, 1, 2, 3, 4, 5, 6)
#: the built-in types (scenario key ``demand.building_types``)
BUILDING_TYPES: dict[str, BuildingType] = {
    t.name: t
    for t in (
        BuildingType("office", "GKO", 0, 0.8, 22.0, 8.0, 0.010, _WEEKDAYS, (7, 19)),
        BuildingType("retail", "GHA", 0, 1.0, 20.0, 10.0, 0.006, (0, 1, 2, 3, 4, 5), (8, 20)),
        BuildingType("hotel", "GBH", 0, 0.5, 22.0, 4.0, 0.008, _ALL_DAYS, (0, 24)),
        BuildingType("apartments", "MFH", 5, 0.2, 24.0, 2.0, 0.008, _ALL_DAYS, (0, 24)),
        BuildingType("services", "GHD", 0, 0.6, 22.0, 6.0, 0.010, _WEEKDAYS, (7, 19)),
    )
}


def building_type(name: str) -> BuildingType:
    try:
        return BUILDING_TYPES[name]
    except KeyError:
        raise ConfigError("demand.building_types", name, "one of " + ", ".join(BUILDING_TYPES)) from None


def calendar_year(year_index: int) -> int:
    """The calendar (weekdays) of the weather's year ``year_index``: a non-leap year whose 1 January
    follows on from the year before (year 0 is 2010, the TRY2010's)."""
    weekday = (_dt.date(2010, 1, 1).weekday() + int(year_index)) % 7
    for year in range(2010, 2040):
        leap = year % 4 == 0 and (year % 100 != 0 or year % 400 == 0)
        if not leap and _dt.date(year, 1, 1).weekday() == weekday:
            return year
    raise AssertionError("no non-leap year for weekday")  # pragma: no cover


# five types over 10-15 weather years each (a run's and its climatology's): about 70 kB an entry
@functools.lru_cache(maxsize=256)
def _bdew_year(slp_type: str, building_class: int, year: int, temp_bytes: bytes) -> tuple[np.ndarray, float]:
    """demandlib's normalised BDEW heat profile of one year (sums to 1) and the year's sum of daily
    factors: kept in memory, and on disk between runs (:mod:`agents.profile_cache`)."""
    import hashlib
    from importlib.metadata import version

    from agents.profile_cache import cached_call

    digest = hashlib.sha256(temp_bytes).hexdigest()
    args = (slp_type, building_class, year, temp_bytes, digest, version("demandlib"))
    return cached_call(bdew_year_profile, *args, ignore=("temp_bytes",))


def bdew_year_profile(
    slp_type: str, building_class: int, year: int, temp_bytes: bytes, temp_sha256: str, demandlib_version: str
) -> tuple[np.ndarray, float]:
    """What :func:`_bdew_year` keeps, computed by demandlib. ``temp_sha256`` (the temperatures'
    digest) and ``demandlib_version`` are the disk cache's key only."""
    import pandas as pd
    from demandlib import bdew

    temp_c = np.clip(np.frombuffer(temp_bytes, dtype=float), *BDEW_TEMP_RANGE_C)
    index = pd.date_range(f"{year}-01-01", periods=HOURS_PER_YEAR, freq="h")
    hb = bdew.HeatBuilding(
        index,
        temperature=pd.Series(temp_c, index=index),
        shlp_type=slp_type,
        building_class=building_class,
        wind_class=BDEW_WIND_CLASS,
        annual_heat_demand=1.0,
        ww_incl=False,
    )
    profile = np.asarray(hb.get_normalized_bdew_profile(), dtype=float)
    # the year's own normalisation, 1 / kw = sum(h f) / 24 (HeatBuilding.get_normalized_bdew_profile)
    a, b, c, d = hb.get_sigmoid_parameters()
    f = hb.get_weekday_parameters()
    t_geo = np.asarray(hb.df["temperature_geo"], dtype=float)
    daily_sum = float(np.sum((a / (1 + (b / (t_geo - 40)) ** c) + d) * f) / 24.0)
    total = float(profile.sum())
    if not (np.all(np.isfinite(profile)) and total > 0 and daily_sum > 0):
        raise ConfigError("demand.building_types", slp_type, "a BDEW profile demandlib can compute for this weather")
    return profile / total, daily_sum


def bdew_heat_hourly_gj(weather: HourlyWeather, kind: BuildingType, annual_heat_gj: float) -> np.ndarray:
    """Hourly space-heating demand [GJ/h] of every year of ``weather`` from the BDEW profile ``kind.slp_type``.

    Year 0 (the reference year) sums to ``annual_heat_gj`` exactly (demandlib's
    profile, renormalised for the residential hour factors, which miss 1 by
    up to 1e-4); a later year's sum is ``annual_heat_gj`` times the ratio of
    its BDEW daily factors to the reference year's (a colder year needs more).
    """
    require_range("annual_heat_gj", annual_heat_gj, 0.0, None)
    out = []
    ref_sum = None
    for y in range(weather.years):
        temp = np.ascontiguousarray(weather.year(y).temp_c, dtype=float)
        profile, daily_sum = _bdew_year(kind.slp_type, kind.building_class, calendar_year(y), temp.tobytes())
        if ref_sum is None:
            ref_sum = daily_sum
        out.append(profile * annual_heat_gj * daily_sum / ref_sum)
    return np.concatenate(out)


def occupancy(kind: BuildingType, years: int) -> np.ndarray:
    """1 in the hours ``kind`` is occupied, else 0, for ``years`` weather years (calendar of :func:`calendar_year`)."""
    out = []
    hour_of_day = np.tile(np.arange(24), 365)
    for y in range(years):
        first = _dt.date(calendar_year(y), 1, 1).weekday()
        weekday = np.repeat((first + np.arange(365)) % 7, 24)
        lo, hi = kind.open_hours
        out.append((np.isin(weekday, kind.open_days) & (hour_of_day >= lo) & (hour_of_day < hi)).astype(float))
    return np.concatenate(out)


def cooling_driver_k(weather: HourlyWeather, kind: BuildingType) -> np.ndarray:
    """Hourly cooling degree-hours [K h per h]: outdoor temperature plus solar gains above the balance temperature.

    ``max(0, T + k_sol G - (T_bal - dT_int occ))``: ``T_bal`` is where the
    unoccupied building needs cooling without sun; occupants, lights and
    equipment lower it by ``dT_int`` while occupied; the sun raises the
    effective outdoor temperature by ``k_sol`` K per W/m² of global horizontal
    radiation.
    """
    occ = occupancy(kind, weather.years)
    balance = kind.cooling_balance_c - kind.internal_gain_k * occ
    driver: np.ndarray = np.maximum(0.0, weather.temp_c + kind.solar_k_per_w_m2 * weather.radiation_w_per_m2 - balance)
    return driver


def cooling_hourly_gj(
    weather: HourlyWeather, kind: BuildingType, annual_heat_gj: float, annual_cool_gj: float | None = None
) -> np.ndarray:
    """Hourly cooling demand [GJ/h]: the driver scaled so the reference year's cooling is
    ``annual_cool_gj`` (a building's own figure, e.g. from a GeoJSON area), else ``cooling_ratio`` x heat."""
    driver = cooling_driver_k(weather, kind)
    ref = float(driver[:HOURS_PER_YEAR].sum())
    if ref <= 0.0:
        return np.zeros_like(driver)
    target = kind.cooling_ratio * annual_heat_gj if annual_cool_gj is None else annual_cool_gj
    require_range("annual_cool_gj", target, 0.0, None)
    cool: np.ndarray = driver * (target / ref)
    return cool


@dataclass(frozen=True)
class PeriodDemand:
    """A building's demand per period from hourly series (all arrays one entry per period).

    ``heat_gj`` / ``cool_gj`` the period's sums, ``*_peak_gj_per_h`` its
    largest hour, ``net_gj = heat_gj - cool_gj`` the signed demand the MPC
    and the plant see (> 0 heat), ``hourly_net_gj`` (periods x period_h) the
    hours, from which the plant takes the share above the doublets' peak
    capacity (:func:`peak_excess_gj`).
    """

    heat_gj: np.ndarray
    cool_gj: np.ndarray
    heat_peak_gj_per_h: np.ndarray
    cool_peak_gj_per_h: np.ndarray
    hourly_net_gj: np.ndarray

    @property
    def net_gj(self) -> np.ndarray:
        net: np.ndarray = self.heat_gj - self.cool_gj
        return net


def period_demand(heat_h_gj: np.ndarray, cool_h_gj: np.ndarray, period_h: int) -> PeriodDemand:
    """Hourly heat and cooling [GJ/h] summed to periods of ``period_h`` hours (whole periods only)."""
    n = heat_h_gj.size // period_h
    heat = heat_h_gj[: n * period_h].reshape(n, period_h)
    cool = cool_h_gj[: n * period_h].reshape(n, period_h)
    return PeriodDemand(
        heat_gj=heat.sum(axis=1),
        cool_gj=cool.sum(axis=1),
        heat_peak_gj_per_h=heat.max(axis=1),
        cool_peak_gj_per_h=cool.max(axis=1),
        hourly_net_gj=heat - cool,
    )


def standard_profile_demand(
    weather: HourlyWeather,
    kind: BuildingType | str,
    annual_heat_gj: float,
    *,
    periods: int,
    period_h: int = HOURS_PER_WEEK,
    start_week: int = 0,
    noise_rel: float = 0.0,
    seed: int | None = 0,
    annual_cool_gj: float | None = None,
) -> PeriodDemand:
    """A building's demand per period on measured weather (docs/demand.md).

    Period 0 starts on 1 April of the weather's first year plus
    ``start_week`` weeks; ``weather`` must cover ``periods`` periods from
    there (:func:`grid.weather.extend_years`). ``noise_rel`` multiplies each
    period's hours by one lognormal factor (as :func:`degree_day_demand`),
    seeded by the building's ``seed``. ``annual_cool_gj``: the reference year's
    cooling (None: the type's ``cooling_ratio`` x ``annual_heat_gj``).
    """
    kind = building_type(kind) if isinstance(kind, str) else kind
    periods = require_int("periods", periods, 1)
    period_h = require_int("period_h", period_h, 1)
    require_range("noise_rel", noise_rel, 0.0, 1.0)
    start = 24 * PERIOD0_DAY_OF_YEAR + HOURS_PER_WEEK * int(start_week)
    end = start + periods * period_h
    if end > weather.temp_c.size:
        raise ConfigError("weather years", weather.years, f"at least {-(-end // HOURS_PER_YEAR)} for {periods} periods")
    heat = bdew_heat_hourly_gj(weather, kind, annual_heat_gj)[start:end]
    cool = cooling_hourly_gj(weather, kind, annual_heat_gj, annual_cool_gj)[start:end]
    rng = np.random.default_rng(seed)
    factor = np.repeat(np.exp(rng.normal(-0.5 * noise_rel**2, noise_rel, size=periods)), period_h)
    return period_demand(heat * factor, cool * factor, period_h)


def period_outdoor_temp_c(
    weather: HourlyWeather, *, periods: int, period_h: int = HOURS_PER_WEEK, start_week: int = 0
) -> np.ndarray:
    """The mean outdoor temperature of each period [°C] of the hourly ``weather``, the periods
    starting where :func:`standard_profile_demand` starts them (the views' and kpis' outdoor
    temperature of a standard-profile run)."""
    periods = require_int("periods", periods, 1)
    period_h = require_int("period_h", period_h, 1)
    start = 24 * PERIOD0_DAY_OF_YEAR + HOURS_PER_WEEK * int(start_week)
    end = start + periods * period_h
    if end > weather.temp_c.size:
        raise ConfigError("weather years", weather.years, f"at least {-(-end // HOURS_PER_YEAR)} for {periods} periods")
    mean: np.ndarray = np.asarray(weather.temp_c[start:end], dtype=float).reshape(periods, period_h).mean(axis=1)
    return mean


def standard_profile_climatology(
    weather: HourlyWeather,
    kind: BuildingType | str,
    annual_heat_gj: float,
    *,
    periods: int,
    period_h: int = HOURS_PER_WEEK,
    start_week: int = 0,
    annual_cool_gj: float | None = None,
) -> np.ndarray:
    """The standard-profile model's expected net demand per period [GJ], its climatology.

    The noise-free hourly net demand (heat - cooling, :func:`bdew_heat_hourly_gj`
    and :func:`cooling_hourly_gj`) of every year of ``weather`` averaged hour
    by hour into one mean year of 8760 hours, then summed over each period's
    hours of the year (period 0 starting where :func:`standard_profile_demand`
    starts it, periods wrapping round the year). ``weather`` is the set of
    years to average: the climatology is as good as it is long.
    """
    kind = building_type(kind) if isinstance(kind, str) else kind
    periods = require_int("periods", periods, 1)
    period_h = require_int("period_h", period_h, 1)
    net = bdew_heat_hourly_gj(weather, kind, annual_heat_gj) - cooling_hourly_gj(
        weather, kind, annual_heat_gj, annual_cool_gj
    )
    mean_year = net.reshape(weather.years, HOURS_PER_YEAR).mean(axis=0)
    start = 24 * PERIOD0_DAY_OF_YEAR + HOURS_PER_WEEK * int(start_week)
    hours = (start + np.arange(periods * period_h)) % HOURS_PER_YEAR
    clim: np.ndarray = mean_year[hours].reshape(periods, period_h).sum(axis=1)
    return clim


def peak_excess_gj(hourly_net_gj: ArrayLike, cap_gj_per_h: float, heating: bool) -> float:
    """The period's demand above an hourly capacity [GJ]: sum over its hours of max(0, s d_h - cap).

    ``s`` = +1 for a heating period (heat above the cap), -1 for a cooling
    period. What the doublets cannot deliver in their peak hours goes to the
    backup, however large their weekly energy would be.
    """
    d = require_finite_array("hourly_net_gj", hourly_net_gj)
    s = 1.0 if heating else -1.0
    return float(np.maximum(0.0, s * d - max(float(cap_gj_per_h), 0.0)).sum())


__all__ = [
    "paper_year_gj",
    "paper_profile",
    "synthetic_outdoor_temperature_c",
    "seasonal_mean_temperature_c",
    "degree_days",
    "degree_day_demand",
    "expected_degree_days",
    "expected_degree_day_demand",
    "BuildingType",
    "BUILDING_TYPES",
    "building_type",
    "bdew_heat_hourly_gj",
    "cooling_hourly_gj",
    "PeriodDemand",
    "period_demand",
    "standard_profile_demand",
    "standard_profile_climatology",
    "peak_excess_gj",
]
