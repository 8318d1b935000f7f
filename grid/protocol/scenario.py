"""Scenario files (TOML): what a run simulates.

A scenario is one TOML file (shipped ones live in ``grid/protocol/scenarios/`` and are
addressed by name, e.g. ``default`` or ``smoke``). It is validated by the pydantic
models below: :class:`ScenarioFile` (the whole file) with one model per section
(:class:`MpcSection`, :class:`DemandSection`, ...). Loading it

* rejects every unknown key (a typo is an error naming the key),
* range-checks every value; every error is a :class:`grid.errors.ConfigError`
  of the form ``section.key = value: allowed range [lo, hi]``
  (pydantic's errors are translated in one place, :func:`_config_error`),
* derives everything random from the one ``seed``: the doublet positions
  (``layout = "random"``), each building's demand scale, the weather series
  and the demand noise. The same file gives the same run.

:func:`scenario_json_schema` is the JSON Schema of a file (``grid scenario schema``),
for editors. Every process of a run loads the same scenario (by name, or by path
on one host), so they agree on the buildings, wells and timing without
exchanging them. See ``docs/scenarios.md`` for the sections and keys with units.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import logging
import math
import tomllib
import typing
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator, model_validator
from pydantic.fields import FieldInfo
from pydantic_core import PydanticCustomError

from grid import physics, siting
from grid.errors import ConfigError, require_range
from grid.ghg import GhgFactors
from grid.weather import read_weather_csv

if typing.TYPE_CHECKING:
    from grid.protocol.area import Area

log = logging.getLogger(__name__)

#: MPC presets the agents know (validated again by the agent against agents.ates_model).
MPC_PRESETS = ("paper2016", "physical")
#: what the MPC plans on: the actual demand, its climatology, or climatology blended with persistence
#: (agents.forecast.FORECAST_KINDS; a test keeps the two equal)
FORECAST_KINDS = ("perfect", "climatology", "blend")
#: how each building's MPC plans: on the forecast alone, or on S demand scenarios drawn from the
#: forecast's error model with a shared first stage (agents.scenario_mpc; docs/mpc.md)
MPC_MODES = ("deterministic", "scenario")
DEMAND_MODELS = ("degree_day", "paper", "standard_profiles")
#: building types of the standard-profile model (agents.demand.BUILDING_TYPES; a test keeps the two equal)
BUILDING_TYPES = ("office", "retail", "hotel", "apartments", "services")
#: where measured weather comes from: the DWD's TRY2010 (shipped in demandlib) or a user's CSV (grid.weather)
WEATHER_SOURCES = ("try2010", "csv")
AQUIFER_BACKENDS = ("embedded", "mf6")
ALGORITHMS = ("accept", "admm", "centralized")
#: balancing windows: "custom" = balance_window_periods; "year"; "legal" = 5 years (Dutch law)
BALANCE_WINDOWS = ("custom", "year", "legal")
BALANCE_SCOPES = ("area", "building")
#: "random" / "explicit": doublets placed before the run; "plots": every building owns a plot
#: and starts conventional; doublets come from permits during the run ([adoption])
LAYOUTS = ("random", "explicit", "plots")
#: how the permit authority judges a site: "spacing" (every well d R_th from the opposite wells) or
#: "predicted" (the aquifer's 5-year forecast keeps every well under the interaction limit)
PERMIT_RULES = ("spacing", "predicted")

AQUIFER_SIZE_M = 1000.0  # the paper's 1000 m x 1000 m domain (Section 3)
HOURS_PER_YEAR = physics.HOURS_PER_YEAR
#: the longest string value (name, description, ids, folders)
MAX_TEXT_CHARS = 200

# Literal types built from the tuples above, so the names stay the one list of choices.
MpcPreset = Literal[MPC_PRESETS]  # type: ignore[valid-type]
ForecastKind = Literal[FORECAST_KINDS]  # type: ignore[valid-type]
MpcMode = Literal[MPC_MODES]  # type: ignore[valid-type]
DemandModel = Literal[DEMAND_MODELS]  # type: ignore[valid-type]
BuildingTypeName = Literal[BUILDING_TYPES]  # type: ignore[valid-type]
WeatherSource = Literal[WEATHER_SOURCES]  # type: ignore[valid-type]
AquiferBackend = Literal[AQUIFER_BACKENDS]  # type: ignore[valid-type]
Algorithm = Literal[ALGORITHMS]  # type: ignore[valid-type]
BalanceWindow = Literal[BALANCE_WINDOWS]  # type: ignore[valid-type]
BalanceScope = Literal[BALANCE_SCOPES]  # type: ignore[valid-type]
Layout = Literal[LAYOUTS]  # type: ignore[valid-type]
PermitRule = Literal[PERMIT_RULES]  # type: ignore[valid-type]

_GHG = GhgFactors()


# --------------------------------------------------------------------------- field helpers


def _fmt(x: float | None) -> str:
    return "-inf" if x is None else f"{x:g}"


def _interval(low: float | None, high: float | None, low_open: bool = False) -> str:
    """``[lo, hi]`` / ``(lo, hi]`` as the error texts spell a range."""
    left = "(" if low_open or low is None else "["
    return f"{left}{_fmt(low)}, {_fmt(high) if high is not None else 'inf'}]"


def _describe(text: str, unit: str, low: float, high: float, low_open: bool, default: Any) -> str:
    """A key's schema description: what it is, its unit, range and default (integers written out in full)."""
    unit_txt = f" [{unit}]" if unit else ""
    num = str if isinstance(default, int) else "{:g}".format
    rng = f"{'(' if low_open else '['}{num(low)}, {num(high)}]"
    return f"{text}{unit_txt}. Range {rng}, default {num(default)}."


def _num(default: float, low: float, high: float, text: str, unit: str = "", *, low_open: bool = False) -> Any:
    """A float key in [low, high] (``(low, high]`` if low_open); ints are accepted and stored as floats."""
    bound: dict[str, Any] = {"gt": low} if low_open else {"ge": low}
    return Field(default, **bound, le=high, description=_describe(text, unit, low, high, low_open, default))


def _int(default: int, low: int, high: int, text: str, unit: str = "") -> Any:
    return Field(default, ge=low, le=high, description=_describe(text, unit, low, high, False, default))


def _pick(default: str, text: str) -> Any:
    """A key with fixed choices (its Literal type carries them into the schema's enum)."""
    return Field(default, description=f"{text}. Default {default!r}.")


def _list(default: list[str], max_items: int, text: str) -> Any:
    """A list of choices (its Literal item type carries them into the schema), 1 to ``max_items`` long."""
    return Field(default, min_length=1, max_length=max_items, description=text)


def _flag(default: bool, text: str) -> Any:
    return Field(default, description=f"{text}. Default {str(default).lower()}.")


def _text(default: str, text: str) -> Any:
    return Field(
        default,
        max_length=MAX_TEXT_CHARS,
        description=f"{text}. At most {MAX_TEXT_CHARS} characters, default {default!r}.",
    )


def _invalid(field: str, value: Any, allowed: str) -> PydanticCustomError:
    """A check pydantic cannot state as a constraint, in ConfigError terms (see :func:`_config_error`).

    ``field`` is relative to the model that raises it (``scale_max`` in ``[demand]``).
    """
    return PydanticCustomError(
        "scenario", "{field} = {value}: {allowed}", {"field": field, "value": value, "allowed": allowed}
    )


class _Table(BaseModel):
    """A TOML table: unknown keys rejected, no type coercion (3.0 is not an integer, 1 not true), finite numbers."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)

    #: how the error of a non-table value names what is expected ({key}: its dotted key)
    TABLE_TEXT: ClassVar[str] = "a table [{key}]"
    #: unknown-key errors list the allowed keys sorted (the site table lists them in file order)
    SORTED_KEYS: ClassVar[bool] = True


# --------------------------------------------------------------------------- sections


class MpcSection(_Table):
    """[mpc]: each building's model-predictive controller."""

    preset: MpcPreset = _pick("physical", "Parameter set of the ATES model (agents.ates_model)")
    time_limit_s: float = _num(10.0, 0.0, 600.0, "Solver time limit per MPC solve", "s", low_open=True)
    mip_gap: float = _num(1e-3, 0.0, 1.0, "Relative MIP gap of the MPC solve")
    forecast: ForecastKind = _pick(
        "perfect",
        "Demand forecast the MPC plans on: the actual demand (perfect foresight, the paper's), the demand "
        "model's climatology, or climatology plus the last periods' anomaly fading with the lead (docs/demand.md)",
    )
    forecast_tau_periods: float = _num(
        2.0,
        0.0,
        520.0,
        'Blend forecast: the persistence anomaly weighs exp(-h / tau) at lead h (mpc.forecast = "blend")',
        "periods",
        low_open=True,
    )
    forecast_memory_periods: int = _int(
        1, 1, 52, "Blend forecast: the anomaly is the mean of the last this many periods' (actual - climatology)"
    )
    mode: MpcMode = _pick(
        "deterministic",
        "How the MPC plans: on the forecast alone, or on mpc.scenarios demand scenarios drawn from the "
        "forecast's error model, the first period's decisions shared by all (docs/mpc.md)",
    )
    scenarios: int = _int(10, 1, 100, 'Scenario MPC: demand scenarios S per solve (mpc.mode = "scenario")')
    epsilon: float = _num(
        0.25, 0.0, 0.5, "Scenario MPC: violation level of the first period's demand-dependent bounds", low_open=True
    )
    beta: float = _num(
        0.1,
        0.0,
        0.5,
        "Scenario MPC: confidence parameter; S must reach the scenario approach's sample size for "
        "epsilon and beta, ceil(ln beta / ln(1 - epsilon)) (docs/mpc.md)",
        low_open=True,
    )

    @model_validator(mode="after")
    def _enough_scenarios(self) -> MpcSection:
        # Campi & Garatti (2008) with one support constraint: (1 - epsilon)^S <= beta (agents.scenario_mpc)
        need = math.ceil(math.log(self.beta) / math.log(1.0 - self.epsilon) - 1e-9)
        if self.mode == "scenario" and self.preset == "paper2016":
            raise _invalid(
                "mode",
                self.mode,
                "'deterministic' with mpc.preset = 'paper2016' (its mode rule forces the modes from each "
                "scenario's demand sign: a shared first stage is infeasible when they disagree)",
            )
        if self.mode == "scenario" and self.scenarios < need:
            raise _invalid(
                "scenarios",
                self.scenarios,
                f"allowed range [{need}, 100] (the scenario approach's sample size for mpc.epsilon = "
                f"{self.epsilon:g} and mpc.beta = {self.beta:g})",
            )
        return self


class DemandSection(_Table):
    """[demand]: the buildings' heat and cold demand and the weather that drives it."""

    model: DemandModel = _pick(
        "degree_day",
        "Demand model: degree days of a synthetic weather, the paper's profile, or the BDEW standard load "
        "profiles and a cooling model on measured weather ([weather]; docs/demand.md)",
    )
    # standard profiles (model = "standard_profiles")
    building_types: list[BuildingTypeName] = _list(
        ["office"],
        200,
        (
            "Standard profiles: building types, assigned to the buildings in turn (building i gets entry i mod "
            "length): " + ", ".join(BUILDING_TYPES) + ' (docs/demand.md). Default ["office"].'
        ),
    )
    annual_heat_gj: float = _num(
        13_000.0,
        0.0,
        1e7,
        "Standard profiles: space-heating demand of a building of scale 1 in the weather's reference year "
        "(times its demand scale)",
        "GJ",
    )
    # degree-day model; each building draws a scale in [scale_min, scale_max]
    heat_gj_per_kd: float = _num(2.5, 0.0, 1000.0, "Heat demand per heating degree-day", "GJ/(K day)")
    cool_gj_per_kd: float = _num(6.0, 0.0, 1000.0, "Cold demand per cooling degree-day", "GJ/(K day)")
    heating_base_c: float = _num(14.0, -30.0, 40.0, "Heating base temperature", "°C")
    cooling_base_c: float = _num(16.0, -30.0, 40.0, "Cooling base temperature (>= heating_base_c)", "°C")
    # paper profile
    heat_peak_gj: float = _num(200.0, 0.0, 1e5, "Paper profile: weekly heat demand peak", "GJ")
    surplus_peak_gj: float = _num(150.0, 0.0, 1e5, "Paper profile: weekly heat surplus peak", "GJ")
    scale_min: float = _num(0.7, 0.0, 100.0, "Smallest building demand scale (drawn per building from the seed)")
    scale_max: float = _num(1.3, 0.0, 100.0, "Largest building demand scale (>= scale_min)")
    noise_rel: float = _num(0.05, 0.0, 1.0, "Relative demand noise (per building, from its seed)")
    weather_mean_c: float = _num(10.5, -30.0, 40.0, "Mean outdoor temperature", "°C")
    weather_amplitude_k: float = _num(7.5, 0.0, 40.0, "Seasonal amplitude of the outdoor temperature", "K")
    weather_noise_k: float = _num(1.5, 0.0, 20.0, "Noise of the outdoor temperature per period", "K")
    start_week: int = _int(0, 0, 51, "Week of the year of period 0")

    @model_validator(mode="after")
    def _ordered(self) -> DemandSection:
        if self.scale_max < self.scale_min:
            raise _invalid(
                "scale_max", self.scale_max, f"allowed range [{self.scale_min:g}, 100] (>= demand.scale_min)"
            )
        if self.cooling_base_c < self.heating_base_c:
            raise _invalid(
                "cooling_base_c",
                self.cooling_base_c,
                f"allowed range [{self.heating_base_c:g}, 40] (>= demand.heating_base_c)",
            )
        return self


class WeatherSection(_Table):
    """[weather]: measured hourly weather of the standard-profile demand model (docs/demand.md)."""

    source: WeatherSource = _pick(
        "try2010", 'The DWD test reference year TRY2010 of weather.region ("try2010") or weather.csv_file ("csv")'
    )
    region: int = _int(
        1, 1, 15, "TRY2010 climate region (1 = North Sea coast, Bremerhaven: the nearest to the Dutch ATES cities)"
    )
    csv_file: str = _text(
        "", 'source = "csv": hourly temp_c and radiation_w_per_m2, whole years (relative to the scenario file)'
    )
    block_days: int = _int(14, 1, 365, "Years after the measured ones: days per resampled block", "days")
    shift_days: int = _int(
        30, 0, 182, "Years after the measured ones: largest shift of a block within the year", "days"
    )


class BuildingsSection(_Table):
    """[buildings]: how many buildings and where their doublets or plots are."""

    count: int = _int(10, 1, 200, "Number of buildings")
    layout: Layout = _pick(
        "random",
        'Doublets placed at random, listed in [[buildings.site]] ("explicit"), '
        'or one plot per building with doublets from permits ("plots")',
    )
    spacing_factor: float = _num(
        3.0,
        0.5,
        10.0,
        "Minimum distance between wells of opposite type (paper: 2.25, 2.75, 3)",
        "design thermal radii R_th",
    )
    same_kind_factor: float = _num(
        1.0,
        0.0,
        10.0,
        "Minimum distance between wells of the same type of different buildings",
        "design thermal radii R_th",
    )
    permit_rule: PermitRule = _pick(
        "spacing",
        'How the permit authority judges a site: "spacing" (every opposite-kind well spacing_factor R_th away, '
        'same-kind wells same_kind_factor R_th) or "predicted" (the aquifer\'s forecast of the field over 5 years '
        "with every doublet on its design schedule keeps every well's disturbance within "
        "coordination.interaction_limit_k; docs/city.md)",
    )
    design_volume_m3: float = _num(
        100_000.0, 1.0, 1e8, "Stored volume per well and season of the design thermal radius", "m³"
    )
    margin_m: float = _num(
        60.0, 0.0, 400.0, "No well closer than this to the aquifer's boundary (>= aquifer.cell_size_m)", "m"
    )
    plot_columns: int = _int(0, 0, 200, 'Layout "plots": columns of the plot grid (0 = ceil(sqrt(count)))')
    area: str = _text(
        "",
        "A GeoJSON area (relative to the scenario file): its buildings, plots, existing wells and aquifer replace "
        "the plot grid; the sections not in the scenario take the default city's values (docs/planning.md)",
    )
    area_epsg: int = _int(
        0,
        0,
        999_999,
        "EPSG code of the area's projected CRS in metres when the file has no crs member (0 = the file's)",
    )
    per_host: int = _int(
        1,
        1,
        200,
        "grid run: buildings per agent host process (each building still its own forked process with its own "
        "Zenoh session; 1 = one python -m agents per building)",
    )
    backup_capacity_gj: float = _num(
        1e6,
        0.0,
        1e9,
        "Heat or cold the backup boiler / chiller of a building can supply per period (the rest is unmet)",
        "GJ",
    )
    design_volume_tolerance: float = _num(
        0.1,
        0.0,
        1.0,
        "Share above a permit's yearly volume a well may take in one storage year (the MPC plans within "
        "design_volume_m3 x (1 + this), the plant clamps at it)",
    )
    heating_supply_temp_c: float = _num(
        physics.NOMINAL_HEATING_SUPPLY_TEMP_C,
        20.0,
        90.0,
        "Supply temperature of the buildings' heat pumps; their COP follows from it and the warm well's "
        "temperature (> aquifer.warm_injection_temp_c + 1 K)",
        "°C",
    )
    free_cooling_limit_c: float = _num(
        physics.FREE_COOLING_LIMIT_C,
        0.0,
        40.0,
        "A cold well cools the building directly only while the water it draws is below this; above it the "
        "chiller takes over (> aquifer.cold_injection_temp_c)",
        "°C",
    )
    system_balance_tolerance_frac: float = _num(
        physics.SYSTEM_BALANCE_TOLERANCE_FRAC,
        0.0,
        1.0,
        "Energy-balance rule: a system (building) is balanced when its net energy over the 5 years from its "
        "first injection is at most this share of the larger of the heat it stored and extracted "
        "(summary.json rules; reported, not enforced)",
    )


class SiteSpec(_Table):
    """[[buildings.site]]: one building's pre-placed doublet (layout "explicit")."""

    TABLE_TEXT: ClassVar[str] = "a table with id, warm_xy_m, cold_xy_m"
    SORTED_KEYS: ClassVar[bool] = False

    id: str = Field(
        "",
        max_length=MAX_TEXT_CHARS,
        description="Building id: 1-40 letters, digits, '_', '.', '-'. Default b01, b02, ... by position.",
    )
    # float | int, not float: an integer coordinate stays an int, so an error shows it as written
    warm_xy_m: list[float | int] = Field(
        min_length=2,
        max_length=2,
        description=("Warm well [x, y] [m], inside the margin: [buildings.margin_m, 1000 - buildings.margin_m]."),
    )
    cold_xy_m: list[float | int] = Field(
        min_length=2,
        max_length=2,
        description=("Cold well [x, y] [m], inside the margin: [buildings.margin_m, 1000 - buildings.margin_m]."),
    )
    demand_scale: float = _num(1.0, 0.0, 100.0, "This building's demand scale")

    @field_validator("id")
    @classmethod
    def _id_chars(cls, value: str) -> str:
        # by hand, not a regex pattern: str.isalnum() takes any Unicode letter or digit, as before
        if not value or len(value) > 40 or not all(c.isalnum() or c in "_.-" for c in value):
            raise _invalid("", value, "1-40 letters, digits, '_', '.', '-'")
        return value


class BuildingsTable(BuildingsSection):
    """[buildings] as written: the section's keys and the [[buildings.site]] list (layout "explicit")."""

    site: list[SiteSpec] = Field(
        default_factory=list,
        description=('Pre-placed doublets, exactly buildings.count of them; only with layout = "explicit".'),
    )


class AdoptionSection(_Table):
    """[adoption]: buildings adopt ATES (and add doublets) during the run; needs buildings.layout = "plots"."""

    enabled: bool = _flag(False, 'Buildings adopt ATES during the run (needs buildings.layout = "plots")')
    hazard_per_period: float = _num(
        0.05, 0.0, 1.0, "Per-period probability that a building whose payback rule says yes asks for a permit"
    )
    first_period: int = _int(0, 0, 5000, "No decisions before this period")
    capex_eur_per_doublet: float = _num(400_000.0, 0.0, 1e9, "Investment per doublet of the payback rule", "EUR")
    gas_price_eur_per_gj: float = _num(30.0, 0.0, 1e4, "Gas price of the payback rule", "EUR/GJ")
    electricity_price_eur_per_gj: float = _num(60.0, 0.0, 1e4, "Electricity price of the payback rule", "EUR/GJ")
    max_payback_years: float = _num(15.0, 0.0, 200.0, "Longest acceptable payback time", "years")
    construction_delay_periods: int = _int(4, 0, 520, "Periods from the grant until the doublet pumps")
    max_doublets: int = _int(3, 1, 20, "Doublets one building may own")
    expand_backup_share: float = _num(
        0.3,
        0.0,
        1.0,
        "A building with this share of its demand (last expand_window_periods) on backup asks for another doublet",
    )
    expand_window_periods: int = _int(26, 1, 520, "Window of expand_backup_share", "periods")
    max_denials: int = _int(3, 0, 100, "Denials a building accepts before it gives up")
    retry_after_periods: int = _int(8, 1, 520, "Wait after a denial before asking again", "periods")
    site_tries: int = _int(40, 1, 10_000, "Random sites the permit authority tries inside the plot (K)")


class AquiferSection(_Table):
    """[aquifer]: the confined aquifer model (the paper's 1000 m x 1000 m unless ``size_m`` says otherwise)."""

    backend: AquiferBackend = _pick("embedded", "Aquifer model: the embedded solver or MODFLOW 6 (flopy)")
    cell_size_m: float = _num(10.0, 2.0, 250.0, "Grid cell size, a divisor of size_m", "m")
    size_m: float = _num(
        AQUIFER_SIZE_M, 100.0, 20_000.0, "Side of the square aquifer (sized to the city; the paper's 1000 m)", "m"
    )
    interaction_reach_factor: float = _num(
        0.0,
        0.0,
        100.0,
        "Interaction coefficients: thermal reach in design thermal radii R_th, beyond which a well's "
        "coefficient is exactly zero and each unit response is computed on a window of that half-width "
        "(0 = the whole aquifer, dense)",
        "design thermal radii R_th",
    )
    field_every: int = _int(4, 1, 10_000, "Publish the temperature field every this many periods")
    forecast_substeps: int = _int(
        1, 1, 16, "Implicit transport steps per period in the field's forecast (the model itself takes 4)"
    )
    forecast_tvd: bool = _flag(True, "TVD-limited advection in the field's forecast (as the model), else upstream")
    forecast_reach_factor: float = _num(
        4.0,
        0.0,
        100.0,
        "The field's forecast carries each source group's part only within this many design thermal radii "
        "of the group's wells (0 = on the whole aquifer)",
        "design thermal radii R_th",
    )
    warm_injection_temp_c: float = _num(
        16.0, 0.0, 100.0, "Injection temperature of the warm wells (> ambient_temp_c)", "°C"
    )
    cold_injection_temp_c: float = _num(
        8.0, 0.0, 100.0, "Injection temperature of the cold wells (< ambient_temp_c)", "°C"
    )
    ambient_temp_c: float = _num(12.0, 0.0, 100.0, "Undisturbed aquifer temperature", "°C")
    max_injection_temp_c: float = _num(
        physics.MAX_INJECTION_TEMP_C,
        0.0,
        100.0,
        "Highest temperature a well may inject (Besluit bodemenergiesystemen: 25 °C); the injection "
        "temperatures must keep to it and the plant counts any injection above it",
        "°C",
    )
    regional_gradient: float = _num(0.0, 0.0, 0.1, "Regional hydraulic gradient", "m/m")
    thickness_m: float = _num(
        physics.REFERENCE_AQUIFER_THICKNESS_M, 1.0, 500.0, "Aquifer thickness (= well screen length)", "m"
    )
    porosity: float = _num(physics.SAND_POROSITY, 0.01, 0.9, "Porosity n")
    hydraulic_conductivity_m_per_d: float = _num(
        35.0, 0.0, 1e4, "Horizontal hydraulic conductivity of the aquifer", "m/d", low_open=True
    )
    solid_density_kg_per_m3: float = _num(
        physics.SAND_SOLID_DENSITY_KG_PER_M3, 500.0, 5000.0, "Density of the solid rho_s", "kg/m³"
    )
    solid_heat_capacity_j_per_kg_k: float = _num(
        physics.SAND_SOLID_HEAT_CAPACITY_J_PER_KG_K, 100.0, 5000.0, "Specific heat of the solid c_s", "J/(kg K)"
    )

    @model_validator(mode="after")
    def _consistent(self) -> AquiferSection:
        n = self.size_m / self.cell_size_m
        if abs(n - round(n)) > 1e-9 or round(n) < 3:
            raise _invalid(
                "cell_size_m", self.cell_size_m, f"a divisor of {self.size_m:g} m (aquifer.size_m; e.g. 5, 10, 20, 25)"
            )
        if self.warm_injection_temp_c <= self.ambient_temp_c:
            raise _invalid(
                "warm_injection_temp_c",
                self.warm_injection_temp_c,
                f"allowed range ({self.ambient_temp_c:g}, 100] (above aquifer.ambient_temp_c)",
            )
        if self.cold_injection_temp_c >= self.ambient_temp_c:
            raise _invalid(
                "cold_injection_temp_c",
                self.cold_injection_temp_c,
                f"allowed range [0, {self.ambient_temp_c:g}) (below aquifer.ambient_temp_c)",
            )
        if self.warm_injection_temp_c > self.max_injection_temp_c:
            raise _invalid(
                "warm_injection_temp_c",
                self.warm_injection_temp_c,
                f"allowed range ({self.ambient_temp_c:g}, {self.max_injection_temp_c:g}] (at most "
                "aquifer.max_injection_temp_c, the injection limit of the Besluit bodemenergiesystemen)",
            )
        return self

    @property
    def heat_capacity_j_per_m3_k(self) -> float:
        """c_aq of the saturated aquifer (:func:`grid.physics.aquifer_heat_capacity_j_per_m3_k`)."""
        return physics.aquifer_heat_capacity_j_per_m3_k(
            self.porosity, self.solid_density_kg_per_m3, self.solid_heat_capacity_j_per_kg_k
        )


class CoordinationSection(_Table):
    """[coordination]: the coordinator's algorithm, deadlines and coupling limits (docs/coordination.md)."""

    algorithm: Algorithm = _pick("accept", "Coordination algorithm (accept = off)")
    max_rounds: int = _int(10, 0, 1000, "Negotiation rounds per period")
    round_deadline_ms: float = _num(20_000.0, 10.0, 600_000.0, "Deadline of one round's plans", "ms")
    applied_deadline_ms: float = _num(5_000.0, 10.0, 600_000.0, "Deadline of the applied moves", "ms")
    aquifer_deadline_ms: float = _num(60_000.0, 10.0, 3_600_000.0, "Deadline of the aquifer's step", "ms")
    startup_timeout_s: float = _num(120.0, 0.1, 3600.0, "Wait for every process at the start", "s")
    coordinator_timeout_s: float = _num(
        60.0,
        0.1,
        3600.0,
        "Agents switch to local control after this long without the coordinator (>= round + applied deadline)",
        "s",
    )
    interaction_limit_k: float = _num(
        0.5, 0.0, 100.0, "dT_max at every well from other buildings' opposite wells", "K", low_open=True
    )
    balance_window: BalanceWindow = _pick(
        "custom", 'Balancing window: balance_window_periods ("custom"), one year, or five years ("legal", Dutch law)'
    )
    balance_window_periods: int = _int(52, 1, 5000, 'Balancing window when balance_window = "custom"', "periods")
    balance_tolerance_gj: float = _num(100.0, 0.0, 1e9, "Allowed net energy over each balancing window", "GJ")
    balance_scope: BalanceScope = _pick("area", "Net-zero balance of the whole area or of each building")
    forecast_periods: int = _int(
        26,
        0,
        260,
        "Interaction limit from the field's own forecast: the aquifer carries its heat field this many periods "
        "forward under the latest plans before each period's rounds, and the limit binds on those steps "
        "(0 = the static unit-response coefficients on every step of the horizon)",
        "periods",
    )
    sensitivity_refresh_periods: int = _int(
        4,
        1,
        520,
        "Recompute the forecast's sensitivities from the field's state at least this often (and whenever "
        "wells join); the free response is new every period",
        "periods",
    )
    held_from_measurements: bool = _flag(
        True,
        "Held energy of the coupling constraints from the wells' measured flows and temperatures "
        "(else the nominal split of the injection temperatures)",
    )
    enforce_interaction: bool = _flag(True, "Enforce the interaction limit")
    enforce_balance: bool = _flag(True, "Enforce the net-zero balance")
    rho: float = _num(0.02, 0.0, 1e6, "ADMM: initial penalty", "cost units per GJ²", low_open=True)
    fix_binaries_after: int = _int(8, 1, 1000, "ADMM: rounds with the MIQP before the binaries are fixed")
    central_mip_gap: float = _num(1e-3, 0.0, 1.0, "Centralized mode: relative gap of the joint MIQP")
    central_time_limit_s: float = _num(
        20.0,
        0.0,
        3600.0,
        "Centralized mode: time limit of the joint MIQP per "
        "period, at most coordinator_timeout_s / 3 (default: "
        "min(20, coordinator_timeout_s / 3))",
        "s",
        low_open=True,
    )
    compare_centralized: bool = _flag(False, "ADMM also solves each period's centralized MIQP (the optimality gap)")
    finish_greedy_max_agents: int = _int(
        12, 0, 1000, "The ADMM finish tries agents' other binaries one by one only up to this many agents"
    )
    neighbourhood_buildings: int = _int(
        0,
        0,
        100_000,
        "ADMM: split the projection into neighbourhoods of at most this many buildings (0: one projection)",
    )

    @model_validator(mode="after")
    def _timeouts(self) -> CoordinationSection:
        need_s = (self.round_deadline_ms + self.applied_deadline_ms) / 1000.0
        if self.coordinator_timeout_s < need_s:
            raise _invalid(
                "coordinator_timeout_s",
                self.coordinator_timeout_s,
                f"allowed range [{need_s:g}, 3600] (at least round + applied deadline, or agents "
                "would give up on a coordinator that is only waiting for a slow agent)",
            )
        # a joint MIQP (centralized mode, and its least-violating stages) must end well before the
        # agents give up on a silent coordinator; an unset limit is derived to fit (resolve_coordination)
        limit_s = self.central_time_limit_s
        if "central_time_limit_s" in self.model_fields_set and 3 * limit_s > self.coordinator_timeout_s:
            raise _invalid(
                "central_time_limit_s",
                limit_s,
                f"allowed range (0, {self.coordinator_timeout_s / 3:g}] (a third of "
                "coordination.coordinator_timeout_s: the agents would go local during a long solve)",
            )
        return self


class SecuritySection(_Table):
    """[security]: TLS, per-role credentials and default-deny access control (docs/security.md)."""

    enabled: bool = _flag(False, "Secure every link (TLS, user/password per role, access control)")
    tls: bool = _flag(True, "TLS on every link (mutual where the role has a certificate)")
    auth: bool = _flag(True, "User/password per role")
    access_control: bool = _flag(True, "A default-deny access-control policy generated from the roles")
    certs_dir: str = _text(
        "", 'An existing folder made by `grid certs`; "" = `grid run` makes a fresh set in the run folder'
    )
    per_building_keys: bool = _flag(
        True,
        "Each building receives only its own round, decision and wells (coord/round/<id>, coord/decision/<id>, "
        "aquifer/wells/<id>) and the public summaries; false = every building receives the broadcast "
        "coord/round, coord/decision and aquifer/state (security on or off; the policy follows)",
    )


class GhgSection(_Table):
    """[ghg]: emission factors of the GHG accounting (defaults: grid.ghg.GhgFactors)."""

    gas_kg_co2_per_kwh: float = _num(
        _GHG.gas_kg_co2_per_kwh, 0.0, 2.0, "Natural gas emission factor (0.18-0.20)", "kg CO2/kWh"
    )
    electricity_kg_co2_per_kwh: float = _num(
        _GHG.electricity_kg_co2_per_kwh,
        0.0,
        2.0,
        "Electricity grid emission factor (Dutch grid 0.3-0.45)",
        "kg CO2/kWh",
    )
    boiler_efficiency: float = _num(_GHG.boiler_efficiency, 0.0, 1.0, "Efficiency of the gas boiler", low_open=True)
    chiller_eer: float = _num(
        _GHG.chiller_eer, 0.0, 50.0, "Energy efficiency ratio of the electric chiller", low_open=True
    )


# --------------------------------------------------------------------------- the file


class ScenarioFile(_Table):
    """A scenario file of the ATES smart thermal grid (grid run SCENARIO).

    Top-level keys and one table per section; every key is optional (docs/scenarios.md).
    """

    model_config = ConfigDict(title="grid scenario")

    name: str = _text("unnamed", "Scenario name")
    description: str = _text("", "One-line description")
    seed: int = _int(0, 0, 2**32 - 1, "The one seed of every random draw (layout, demand scales, weather, noise)")
    periods: int = _int(180, 1, 5000, "Periods to simulate")
    period_h: float = _num(physics.PERIOD_H, 0.0, HOURS_PER_YEAR, "Length of a period", "h", low_open=True)
    horizon: int = _int(45, 1, 260, "MPC prediction horizon", "periods")
    mpc: MpcSection = Field(default_factory=MpcSection, description="Each building's MPC controller.")
    demand: DemandSection = Field(default_factory=DemandSection, description="Demand and weather.")
    weather: WeatherSection = Field(
        default_factory=WeatherSection, description='Measured weather (demand.model = "standard_profiles").'
    )
    buildings: BuildingsTable = Field(
        default_factory=BuildingsTable, description="The buildings, their layout and doublet spacing."
    )
    adoption: AdoptionSection = Field(
        default_factory=AdoptionSection, description='ATES adoption during the run (layout "plots").'
    )
    aquifer: AquiferSection = Field(default_factory=AquiferSection, description="The aquifer model.")
    coordination: CoordinationSection = Field(
        default_factory=CoordinationSection, description="The coordinator: algorithm, deadlines, limits."
    )
    security: SecuritySection = Field(default_factory=SecuritySection, description="TLS, credentials, ACL.")
    ghg: GhgSection = Field(default_factory=GhgSection, description="Emission factors of the GHG KPI.")

    @model_validator(mode="after")
    def _across_sections(self) -> ScenarioFile:
        b, a = self.buildings, self.aquifer
        if b.margin_m < a.cell_size_m:
            raise _invalid(
                "buildings.margin_m",
                b.margin_m,
                f"allowed range [{a.cell_size_m:g}, 400] (at least one cell: wells may not sit on the boundary)",
            )
        lift = physics.MIN_HEAT_PUMP_LIFT_K
        if b.heating_supply_temp_c < a.warm_injection_temp_c + lift:
            raise _invalid(
                "buildings.heating_supply_temp_c",
                b.heating_supply_temp_c,
                f"allowed range [{a.warm_injection_temp_c + lift:g}, 90] (at least {lift:g} K above "
                "aquifer.warm_injection_temp_c: the heat pump lifts the warm well's water)",
            )
        if b.free_cooling_limit_c <= a.cold_injection_temp_c:
            raise _invalid(
                "buildings.free_cooling_limit_c",
                b.free_cooling_limit_c,
                f"allowed range ({a.cold_injection_temp_c:g}, 40] (above aquifer.cold_injection_temp_c: "
                "a cold well at its injection temperature must be able to cool)",
            )
        if self.demand.model == "standard_profiles" and self.period_h != round(self.period_h):
            raise _invalid(
                "period_h",
                self.period_h,
                'a whole number of hours with demand.model = "standard_profiles" (hourly series are summed per period)',
            )
        if self.demand.model != "standard_profiles" and self.weather.model_fields_set:
            key = sorted(self.weather.model_fields_set)[0]
            raise _invalid(
                f"weather.{key}",
                getattr(self.weather, key),
                'only with demand.model = "standard_profiles" (the other models draw their own weather)',
            )
        if self.weather.source == "csv" and not self.weather.csv_file:
            raise _invalid("weather.csv_file", "", 'a CSV file with weather.source = "csv"')
        if b.area and b.layout != "plots":
            raise _invalid(
                "buildings.layout", b.layout, '"plots" with buildings.area (the area gives each building its plot)'
            )
        if self.adoption.enabled and b.layout != "plots":
            raise _invalid(
                "adoption.enabled",
                True,
                'false unless buildings.layout = "plots" (pre-placed doublets exist from the start)',
            )
        if b.layout == "plots" and not self.adoption.enabled and not b.area:
            raise _invalid(
                "buildings.layout",
                "plots",
                '"random" or "explicit" unless adoption.enabled = true '
                "(buildings on plots get their wells only through permits)",
            )
        return self


#: the value sections of a resolved scenario, in file (and ``to_dict``) order
SECTION_MODELS: dict[str, type[_Table]] = {
    "mpc": MpcSection,
    "demand": DemandSection,
    "weather": WeatherSection,
    "buildings": BuildingsSection,
    "adoption": AdoptionSection,
    "aquifer": AquiferSection,
    "coordination": CoordinationSection,
    "security": SecuritySection,
    "ghg": GhgSection,
}
TOP_KEYS: tuple[str, ...] = tuple(k for k in ScenarioFile.model_fields if k not in SECTION_MODELS)


def scenario_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a scenario file, with units and ranges in the descriptions."""
    schema = ScenarioFile.model_json_schema()
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}


# --------------------------------------------------------------------------- pydantic errors -> ConfigError


def _config_error(exc: ValidationError, at: tuple[str | int, ...] = ()) -> ConfigError:
    """The one place a pydantic ``ValidationError`` becomes a :class:`ConfigError`.

    Pydantic reports every error with its own wording; a scenario error names one
    key, its value and the allowed range or choices. So this picks the error the
    checks used to meet first (unknown top-level keys, then each value in file
    order, then the cross-field checks, then [[buildings.site]]) and spells
    it from the field's constraints. ``at`` is the location of a single value
    validated on its own (:meth:`FieldSpec.check`).
    """
    errors = exc.errors()
    err = min(errors, key=lambda e: _rank(at + tuple(e["loc"]), e["type"]))
    loc = at + tuple(err["loc"])
    if err["type"] == "scenario":
        ctx = err["ctx"]
        field = ".".join(p for p in (_key(loc), ctx["field"]) if p)
        return ConfigError(field, ctx["value"], ctx["allowed"])
    model, name, rest = _resolve(loc)
    value = None if err["type"] == "missing" else err.get("input")
    if name is None:
        return _table_error(err["type"], loc, model, value, err.get("msg", ""))
    if rest:  # inside a point [x, y]: keep the index, drop pydantic's union-member tag ("float", "int")
        loc = loc[: len(loc) - len(rest)] + tuple(p for p in rest if isinstance(p, int))
    allowed = _allowed(err["type"], model.model_fields[name], rest, value)
    if allowed is None:
        log.debug("untranslated validation error %s at %s", err["type"], loc)
        allowed = err.get("msg", "")
    if err["type"] == "string_too_long" and isinstance(value, str):
        value = value[:40] + "..."
    return ConfigError(_key(loc), value, allowed)


def _rank(loc: tuple[str | int, ...], kind: str) -> tuple[int, int, int]:
    """Sort key of an error: phase, then top-level position, unknown keys before values."""
    top = list(ScenarioFile.model_fields)
    if kind == "extra_forbidden" and len(loc) == 1:
        return (0, 0, 0)
    if loc[:2] == ("buildings", "site"):
        phase = 3
    else:
        phase = 2 if kind == "scenario" else 1
    position = top.index(loc[0]) if loc and loc[0] in top else len(top)
    return (phase, position, 0 if kind in ("extra_forbidden", "model_type") else 1)


def _key(loc: tuple[str | int, ...]) -> str:
    """``("buildings", "site", 1, "cold_xy_m", 0)`` -> ``buildings.site[1].cold_xy_m[0]``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def _resolve(loc: tuple[str | int, ...]) -> tuple[type[BaseModel], str | None, tuple[str | int, ...]]:
    """(model, field name, location inside the field) of an error; name None: the model itself or an unknown key."""
    model: type[BaseModel] = ScenarioFile
    parts = list(loc)
    while parts:
        part = parts.pop(0)
        if isinstance(part, int):  # an entry of a list of tables ([[buildings.site]])
            continue
        field = model.model_fields.get(part)
        if field is None:
            return model, None, ()
        inner = _table_model(field.annotation)
        if inner is None:
            return model, part, tuple(parts)
        if not parts:
            return inner, None, ()
        model = inner
    return model, None, ()


def _table_model(annotation: Any) -> type[BaseModel] | None:
    """The model of a table field (``SomeSection`` or ``list[SiteSpec]``), else None."""
    candidates = typing.get_args(annotation) if typing.get_origin(annotation) is list else (annotation,)
    for candidate in candidates:
        if isinstance(candidate, type) and issubclass(candidate, BaseModel):
            return candidate
    return None


def _table_error(kind: str, loc: tuple[str | int, ...], model: type[BaseModel], value: Any, msg: str) -> ConfigError:
    key = _key(loc)
    if kind == "extra_forbidden":
        names = list(model.model_fields)
        if getattr(model, "SORTED_KEYS", True):
            names.sort()
        return ConfigError(key, value, "unknown key; allowed: " + ", ".join(names))
    if kind == "model_type":
        return ConfigError(key, value, getattr(model, "TABLE_TEXT", "a table").format(key=key))
    if kind == "list_type":
        return ConfigError(key, value, f"a list of [[{key}]] tables")
    return ConfigError(key or "scenario", value, msg)


def _allowed(kind: str, field: FieldInfo, rest: tuple[str | int, ...], value: Any) -> str | None:
    """The allowed-values text of a failed scalar value (None: no translation known)."""
    if typing.get_origin(field.annotation) is list:
        (item,) = typing.get_args(field.annotation)
        if typing.get_origin(item) is Literal:  # a list of choices (demand.building_types)
            names = ", ".join(typing.get_args(item))
            return f"one of {names}" if rest else f"a list of 1 to 200 of {names}"
        # a point [x, y]
        return "a finite number" if rest else "a list [x, y] in metres"
    low, high, low_open = _bounds(field)
    choices = typing.get_args(field.annotation) if typing.get_origin(field.annotation) is Literal else ()
    texts = {
        "bool_type": "true or false",
        "string_type": "a string",
        "literal_error": ("one of " + ", ".join(choices)) if isinstance(value, str) else "a string",
        "string_too_long": f"at most {MAX_TEXT_CHARS} characters",
        "int_type": f"an integer in [{_fmt(low)}, {_fmt(high)}]",
        "float_type": f"a number in {_interval(low, high, low_open)}",
        "finite_number": "a finite number",
    }
    if kind in texts:
        return texts[kind]
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        return "allowed range " + _interval(low, high, low_open)
    return None


def _bounds(field: FieldInfo) -> tuple[float | None, float | None, bool]:
    low = high = None
    low_open = False
    for m in field.metadata:  # pydantic keeps ge= / gt= / le= as annotated-types objects
        if getattr(m, "ge", None) is not None:
            low = m.ge
        elif getattr(m, "gt", None) is not None:
            low, low_open = m.gt, True
        elif getattr(m, "le", None) is not None:
            high = m.le
    return low, high, low_open


# --------------------------------------------------------------------------- keys as grid.study sees them


@dataclass(frozen=True)
class FieldSpec:
    """One scenario key (top-level or ``section.key``): its type, default and a check of one value.

    Derived from the models; :mod:`grid.study.design` reads ``TOP`` / ``SECTIONS``
    to check study overrides and lever values key by key.
    """

    model: type[BaseModel]
    name: str
    loc: tuple[str, ...]

    @property
    def info(self) -> FieldInfo:
        return self.model.model_fields[self.name]

    @property
    def kind(self) -> type:
        """int, float, str or bool (a key with choices is a str)."""
        ann = self.info.annotation
        if typing.get_origin(ann) is Literal or not isinstance(ann, type):
            return str
        return ann

    @property
    def default(self) -> Any:
        return self.info.get_default(call_default_factory=True)

    def check(self, key: str, value: Any) -> Any:
        """The validated value, or the :class:`ConfigError` a scenario file with this value gets (named ``key``)."""
        try:
            return _value_adapter(self.model, self.name).validate_python(value)
        except ValidationError as exc:
            err = _config_error(exc, at=self.loc)
            raise ConfigError(key, err.value, err.allowed) from None


@functools.cache
def _value_adapter(model: type[BaseModel], name: str) -> TypeAdapter[Any]:
    field = model.model_fields[name]
    annotated: Any = Annotated[field.annotation, field]  # a type built at run time
    return TypeAdapter(annotated, config=ConfigDict(strict=True, allow_inf_nan=False))


TOP: dict[str, FieldSpec] = {k: FieldSpec(ScenarioFile, k, (k,)) for k in TOP_KEYS}
SECTIONS: dict[str, dict[str, FieldSpec]] = {
    sec: {k: FieldSpec(model, k, (sec, k)) for k in model.model_fields} for sec, model in SECTION_MODELS.items()
}


# --------------------------------------------------------------------------- result types


@dataclass(frozen=True)
class BuildingSite:
    """One building: its pre-placed doublet or its plot (positions in the aquifer's coordinates).

    ``warm_xy_m`` / ``cold_xy_m`` are set for the pre-placed layouts
    ("random", "explicit"; the doublet exists from period 0) and None for
    "plots", where the building starts conventional and ``plot_m``
    (x_min, x_max, y_min, y_max) is where its permitted wells may go.
    """

    building_id: str
    index: int
    warm_xy_m: tuple[float, float] | None
    cold_xy_m: tuple[float, float] | None
    demand_scale: float
    seed: int
    plot_m: tuple[float, float, float, float] | None = None
    #: a GeoJSON area's plot: its ring (``plot_m`` is the ring's bounding box); permits stay inside it
    plot_ring_m: tuple[tuple[float, float], ...] | None = None
    #: a GeoJSON area's building type ("" = demand.building_types in turn)
    building_type: str = ""
    #: a GeoJSON area's existing doublet: the permitted volume of its (warm, cold) well [m³] (0 = design volume)
    existing_volume_m3: tuple[float, float] = (0.0, 0.0)
    #: a GeoJSON area's yearly cooling [GJ] (None: the building type's cooling_ratio x its heat)
    annual_cool_gj: float | None = None

    @property
    def preplaced(self) -> bool:
        return self.warm_xy_m is not None and self.cold_xy_m is not None

    def in_plot(self, xy: tuple[float, float]) -> bool:
        """Whether ``xy`` is inside the building's plot polygon (True without one: the box decides)."""
        if self.plot_ring_m is None:
            return True
        from grid.protocol.area import point_in_ring

        return point_in_ring(xy, self.plot_ring_m)

    @property
    def warm_well_id(self) -> str:
        return f"{self.building_id}-warm"

    @property
    def cold_well_id(self) -> str:
        return f"{self.building_id}-cold"


@dataclass(frozen=True)
class Scenario:
    """A validated, resolved scenario: the sections' values, derived defaults filled in, the sites placed."""

    name: str
    description: str
    seed: int
    periods: int
    period_h: float
    horizon: int
    mpc: MpcSection
    demand: DemandSection
    buildings: BuildingsSection
    aquifer: AquiferSection
    coordination: CoordinationSection
    ghg: GhgSection
    adoption: AdoptionSection
    security: SecuritySection
    sites: tuple[BuildingSite, ...]
    weather: WeatherSection = WeatherSection()
    source: str = ""
    sha256: str = ""
    #: the GeoJSON area of ``buildings.area`` (None: the plot grid or placed doublets)
    area: Area | None = None

    def building_type(self, site: BuildingSite) -> str:
        """The building type of ``site`` in the standard-profile model (``demand.building_types`` in turn)."""
        if site.building_type:
            return site.building_type
        types = self.demand.building_types
        kind: str = types[site.index % len(types)]
        return kind

    @property
    def building_ids(self) -> list[str]:
        return [s.building_id for s in self.sites]

    def site(self, building_id: str) -> BuildingSite:
        for s in self.sites:
            if s.building_id == building_id:
                return s
        raise ConfigError("building id", building_id, "one of " + ", ".join(self.building_ids))

    @property
    def aquifer_heat_capacity_j_per_m3_k(self) -> float:
        return self.aquifer.heat_capacity_j_per_m3_k

    @property
    def design_radius_m(self) -> float:
        """R_th of ``buildings.design_volume_m3``, the radius the spacing policy is stated in
        (:func:`grid.physics.thermal_radius_m` in this scenario's aquifer)."""
        a = self.aquifer
        return physics.thermal_radius_m(self.buildings.design_volume_m3, a.thickness_m, a.heat_capacity_j_per_m3_k)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in TOP_KEYS}
        for sec in SECTION_MODELS:
            out[sec] = getattr(self, sec).model_dump()
        out["sites"] = [dataclasses.asdict(s) for s in self.sites]
        out["source"] = self.source
        out["sha256"] = self.sha256
        if self.area is not None:
            out["area"] = self.area.to_dict()
        return out


def building_id(index: int, count: int) -> str:
    width = max(2, len(str(count)))
    return f"b{index + 1:0{width}d}"


# --------------------------------------------------------------------------- loading


def scenario_path(name_or_path: str | Path) -> Path:
    """A shipped scenario's file (by name) or the given file path."""
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or Path(text).exists():
        p = Path(text)
        if not p.is_file():
            raise ConfigError(
                "scenario", text, "an existing .toml file or a shipped scenario name: " + ", ".join(shipped_scenarios())
            )
        return p
    p = Path(str(resources.files("grid.protocol") / "scenarios" / f"{text}.toml"))
    if not p.is_file():
        raise ConfigError(
            "scenario",
            text,
            "a shipped scenario name (" + ", ".join(shipped_scenarios()) + ") or a path to a .toml file",
        )
    return p


def shipped_scenarios() -> list[str]:
    folder = Path(str(resources.files("grid.protocol") / "scenarios"))
    return sorted(p.stem for p in folder.glob("*.toml"))


def load_scenario(name_or_path: str | Path = "default") -> Scenario:
    """Read, validate and expand a scenario (see module doc)."""
    path = scenario_path(name_or_path)
    raw_bytes = path.read_bytes()
    try:
        data = tomllib.loads(raw_bytes.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError("scenario", str(path), f"valid TOML ({exc})") from None
    sc = parse_scenario(data, base=path.parent)
    sc = _with_weather_file(sc, path)
    log.debug("scenario %s: %d buildings, %d periods", name_or_path, len(sc.sites), sc.periods)
    return dataclasses.replace(sc, source=str(name_or_path), sha256=hashlib.sha256(raw_bytes).hexdigest())


def _with_weather_file(sc: Scenario, path: Path) -> Scenario:
    """``weather.csv_file`` resolved against the scenario file's folder, and the file read once (its errors now)."""
    w = sc.weather
    if sc.demand.model != "standard_profiles" or w.source != "csv":
        return sc
    csv_path = Path(w.csv_file)
    if not csv_path.is_absolute():
        csv_path = (path.parent / csv_path).resolve()

    read_weather_csv(csv_path)
    return dataclasses.replace(sc, weather=w.model_copy(update={"csv_file": str(csv_path)}))


def validate_scenario(data: Any) -> ScenarioFile:
    """Validate a parsed TOML document against :class:`ScenarioFile` (every error a :class:`ConfigError`)."""
    if not isinstance(data, dict):
        raise ConfigError("scenario", type(data).__name__, "a TOML table")
    from grid.protocol.area_scenario import with_default_city

    data = with_default_city(data)
    try:
        return ScenarioFile.model_validate(data)
    except ValidationError as exc:
        raise _config_error(exc) from None


def parse_scenario(data: dict[str, Any], base: Path | None = None) -> Scenario:
    """Validate a parsed TOML document (a dict) into a :class:`Scenario`.

    ``base``: the folder ``buildings.area`` is relative to (default: the working directory).
    """
    file = validate_scenario(data)
    coordination = resolve_coordination(file.coordination, file.period_h)
    buildings = BuildingsSection(**file.buildings.model_dump(exclude={"site"}))
    area = None
    if buildings.area:
        from grid.protocol.area_scenario import area_layout

        lay = area_layout(data, file.seed, file.demand, file.aquifer, buildings, base or Path.cwd(), BUILDING_TYPES)
        area = lay.area
        buildings = buildings.model_copy(update={"count": lay.count})
        file = file.model_copy(update={"aquifer": file.aquifer.model_copy(update=lay.aquifer_update)})
        sites = [BuildingSite(index=i, seed=_building_seed(file.seed, i), **s) for i, s in enumerate(lay.sites)]
        _check_spacing(sites, file.aquifer.cell_size_m)
    else:
        sites = _sites(file.seed, buildings, file.demand, file.aquifer, file.buildings.site)
    return Scenario(
        **{k: getattr(file, k) for k in TOP_KEYS},
        mpc=file.mpc,
        demand=file.demand,
        buildings=buildings,
        aquifer=file.aquifer,
        coordination=coordination,
        ghg=file.ghg,
        adoption=file.adoption,
        security=file.security,
        sites=tuple(sites),
        weather=file.weather,
        area=area,
    )


def periods_per_year(period_h: float) -> int:
    """Whole periods in a year of 8760 h (52 for weeks)."""
    return max(1, int(HOURS_PER_YEAR // period_h))


def resolve_coordination(c: CoordinationSection, period_h: float) -> CoordinationSection:
    """The derived values: an unset ``central_time_limit_s``, and the window of ``balance_window``.

    * ``central_time_limit_s`` not given: 20 s, at most a third of the agents'
      patience with a silent coordinator;
    * ``balance_window = "year" | "legal"`` sets ``balance_window_periods`` (1 or 5 years).
    """
    update: dict[str, Any] = {}
    if "central_time_limit_s" not in c.model_fields_set:
        update["central_time_limit_s"] = min(c.central_time_limit_s, c.coordinator_timeout_s / 3)
    years = {"year": 1, "legal": 5}.get(c.balance_window)
    if years is not None:
        update["balance_window_periods"] = years * periods_per_year(period_h)
    return c.model_copy(update=update) if update else c


# --------------------------------------------------------------------------- sites


def _sites(
    seed: int, b: BuildingsSection, d: DemandSection, a: AquiferSection, specs: list[SiteSpec]
) -> list[BuildingSite]:
    count = b.count
    if b.layout == "explicit":
        if len(specs) != count:
            raise ConfigError(
                "buildings.site",
                f"{len(specs)} entries",
                f"exactly buildings.count = {count} [[buildings.site]] tables",
            )
        sites = [_explicit_site(i, spec, count, seed, b, a.size_m) for i, spec in enumerate(specs)]
        ids = [x.building_id for x in sites]
        if len(set(ids)) != len(ids):
            raise ConfigError("buildings.site.id", ids, "unique ids")
    else:
        if specs:
            raise ConfigError("buildings.site", f"{len(specs)} entries", 'only with buildings.layout = "explicit"')
        sites = _plot_sites(count, seed, b, d, a) if b.layout == "plots" else _random_sites(count, seed, b, d, a)
    _check_spacing(sites, a.cell_size_m)
    return sites


def _plot_sites(count: int, seed: int, b: BuildingsSection, d: DemandSection, a: AquiferSection) -> list[BuildingSite]:
    """Buildings on a regular grid of plots over the aquifer (inside the margin), no wells yet.

    ``plot_columns`` columns (0: ceil(sqrt(count))), as many rows as needed;
    plots are filled row by row from the south-west; each building's demand
    scale is drawn from the scenario seed.
    """
    cols = b.plot_columns or math.ceil(math.sqrt(count))
    rows = math.ceil(count / cols)
    lo, hi = b.margin_m, a.size_m - b.margin_m
    w, h = (hi - lo) / cols, (hi - lo) / rows
    r_th = physics.thermal_radius_m(b.design_volume_m3, a.thickness_m, a.heat_capacity_j_per_m3_k)
    need = siting.required_distance_m(False, r_th, r_th, b.spacing_factor, b.same_kind_factor)
    if min(w, h) < need:
        raise ConfigError(
            "buildings.plot_columns",
            b.plot_columns,
            f"plots of {w:.0f} m x {h:.0f} m: a doublet needs {need:.0f} m "
            f"(spacing_factor x R_th) along a side; use fewer columns or buildings",
        )
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xB10C]))
    sites = []
    for i in range(count):
        r, c = divmod(i, cols)
        plot = (round(lo + c * w, 3), round(lo + (c + 1) * w, 3), round(lo + r * h, 3), round(lo + (r + 1) * h, 3))
        scale = float(rng.uniform(d.scale_min, d.scale_max))
        sites.append(
            BuildingSite(
                building_id=building_id(i, count),
                index=i,
                warm_xy_m=None,
                cold_xy_m=None,
                demand_scale=round(scale, 4),
                seed=_building_seed(seed, i),
                plot_m=plot,
            )
        )
    return sites


def _building_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def _point(key: str, value: list[float | int], lo: float, hi: float) -> tuple[float, float]:
    # by hand, not a Field constraint: the range depends on buildings.margin_m
    x = require_range(key + "[0]", value[0], lo, hi)
    y = require_range(key + "[1]", value[1], lo, hi)
    return (x, y)


def _explicit_site(
    i: int, spec: SiteSpec, count: int, seed: int, b: BuildingsSection, size_m: float = AQUIFER_SIZE_M
) -> BuildingSite:
    key = f"buildings.site[{i}]"
    lo = b.margin_m
    hi = size_m - lo
    return BuildingSite(
        building_id=spec.id if "id" in spec.model_fields_set else building_id(i, count),
        index=i,
        warm_xy_m=_point(f"{key}.warm_xy_m", spec.warm_xy_m, lo, hi),
        cold_xy_m=_point(f"{key}.cold_xy_m", spec.cold_xy_m, lo, hi),
        demand_scale=spec.demand_scale,
        seed=_building_seed(seed, i),
    )


def _random_sites(
    count: int, seed: int, b: BuildingsSection, d: DemandSection, a: AquiferSection
) -> list[BuildingSite]:
    """Place doublets uniformly at random under the spacing policy (:mod:`grid.siting`, seeded).

    Each doublet's warm and cold wells are ``d * R_th`` to ``1.5 d * R_th``
    apart; every pair of opposite wells (any buildings) is at least
    ``d * R_th`` apart and same-kind wells of different buildings at least
    ``same_kind_factor * R_th``, every well on the design radius. Rejection
    sampling with a bounded number of tries; a policy that does not fit is a
    ConfigError.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xA7E5]))
    r_th = physics.thermal_radius_m(b.design_volume_m3, a.thickness_m, a.heat_capacity_j_per_m3_k)
    opp = siting.required_distance_m(False, r_th, r_th, b.spacing_factor, b.same_kind_factor)
    same = siting.required_distance_m(True, r_th, r_th, b.spacing_factor, b.same_kind_factor)
    lo, hi = b.margin_m, a.size_m - b.margin_m
    warm: list[np.ndarray] = []
    cold: list[np.ndarray] = []
    sites = []
    for i in range(count):
        found = None
        for _batch in range(10):  # up to 10 x 2000 candidate doublets per building
            w = rng.uniform(lo, hi, size=(2000, 2))
            ang = rng.uniform(0.0, 2 * math.pi, size=2000)
            dist = rng.uniform(opp, siting.PAIR_SPREAD * opp, size=2000)
            c = siting.cold_wells_xy(w, ang, dist)
            ok = np.all((c >= lo) & (c <= hi), axis=1)
            for own, others, limit in ((w, cold, opp), (c, warm, opp), (w, warm, same), (c, cold, same)):
                ok &= siting.clear_of(own, others, limit)
            idx = np.flatnonzero(ok)
            if idx.size:
                found = (w[idx[0]], c[idx[0]])
                break
        if found is None:
            raise ConfigError(
                "buildings.count",
                count,
                f"at most {i} doublets fit with spacing_factor {b.spacing_factor:g} "
                f"(R_th = {r_th:.1f} m) in this seed's random placement",
            )
        w, c = found
        warm.append(w)
        cold.append(c)
        scale = float(rng.uniform(d.scale_min, d.scale_max))
        sites.append(
            BuildingSite(
                building_id=building_id(i, count),
                index=i,
                warm_xy_m=(round(float(w[0]), 2), round(float(w[1]), 2)),
                cold_xy_m=(round(float(c[0]), 2), round(float(c[1]), 2)),
                demand_scale=round(scale, 4),
                seed=_building_seed(seed, i),
            )
        )
    return sites


def _check_spacing(sites: list[BuildingSite], cell: float) -> None:
    """Explicit layouts must also respect the minimum cell distance between wells."""
    pts = [
        (x.building_id, kind, xy)
        for x in sites
        if x.preplaced
        for kind, xy in (("warm", x.warm_xy_m), ("cold", x.cold_xy_m))
        if xy is not None
    ]
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            dist = math.dist(pts[i][2], pts[j][2])
            if dist < 2 * cell:
                raise ConfigError(
                    f"buildings.site[{pts[j][0]}].{pts[j][1]}_xy_m",
                    list(pts[j][2]),
                    f"at least {2 * cell:g} m (two cells) from well {pts[i][0]}-{pts[i][1]}",
                )
