"""The sections of a scenario file: one pydantic model per table, the choices of its keys.

Each key carries its default, range, unit and text (:func:`num_field`, :func:`int_field`,
...), which the JSON Schema and the error messages show. Imported through
:mod:`grid.protocol.scenario` (docs/scenarios.md).
"""

from __future__ import annotations

import math
import typing
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from grid import physics
from grid.ghg import GhgFactors

if typing.TYPE_CHECKING:
    pass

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


def fmt_bound(x: float | None) -> str:
    return "-inf" if x is None else f"{x:g}"


def interval_text(low: float | None, high: float | None, low_open: bool = False) -> str:
    """``[lo, hi]`` / ``(lo, hi]`` as the error texts spell a range."""
    left = "(" if low_open or low is None else "["
    return f"{left}{fmt_bound(low)}, {fmt_bound(high) if high is not None else 'inf'}]"


def describe_field(text: str, unit: str, low: float, high: float, low_open: bool, default: Any) -> str:
    """A key's schema description: what it is, its unit, range and default (integers written out in full)."""
    unit_txt = f" [{unit}]" if unit else ""
    num = str if isinstance(default, int) else "{:g}".format
    rng = f"{'(' if low_open else '['}{num(low)}, {num(high)}]"
    return f"{text}{unit_txt}. Range {rng}, default {num(default)}."


def num_field(default: float, low: float, high: float, text: str, unit: str = "", *, low_open: bool = False) -> Any:
    """A float key in [low, high] (``(low, high]`` if low_open); ints are accepted and stored as floats."""
    bound: dict[str, Any] = {"gt": low} if low_open else {"ge": low}
    return Field(default, **bound, le=high, description=describe_field(text, unit, low, high, low_open, default))


def int_field(default: int, low: int, high: int, text: str, unit: str = "") -> Any:
    return Field(default, ge=low, le=high, description=describe_field(text, unit, low, high, False, default))


def pick_field(default: str, text: str) -> Any:
    """A key with fixed choices (its Literal type carries them into the schema's enum)."""
    return Field(default, description=f"{text}. Default {default!r}.")


def list_field(default: list[str], max_items: int, text: str) -> Any:
    """A list of choices (its Literal item type carries them into the schema), 1 to ``max_items`` long."""
    return Field(default, min_length=1, max_length=max_items, description=text)


def flag_field(default: bool, text: str) -> Any:
    return Field(default, description=f"{text}. Default {str(default).lower()}.")


def text_field(default: str, text: str) -> Any:
    return Field(
        default,
        max_length=MAX_TEXT_CHARS,
        description=f"{text}. At most {MAX_TEXT_CHARS} characters, default {default!r}.",
    )


def invalid_value(field: str, value: Any, allowed: str) -> PydanticCustomError:
    """A check pydantic cannot state as a constraint, in ConfigError terms (see :func:`config_error`).

    ``field`` is relative to the model that raises it (``scale_max`` in ``[demand]``).
    """
    return PydanticCustomError(
        "scenario", "{field} = {value}: {allowed}", {"field": field, "value": value, "allowed": allowed}
    )


class Table(BaseModel):
    """A TOML table: unknown keys rejected, no type coercion (3.0 is not an integer, 1 not true), finite numbers."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)

    #: how the error of a non-table value names what is expected ({key}: its dotted key)
    TABLE_TEXT: ClassVar[str] = "a table [{key}]"
    #: unknown-key errors list the allowed keys sorted (the site table lists them in file order)
    SORTED_KEYS: ClassVar[bool] = True


# --------------------------------------------------------------------------- sections


class MpcSection(Table):
    """[mpc]: each building's model-predictive controller."""

    preset: MpcPreset = pick_field("physical", "Parameter set of the ATES model (agents.ates_model)")
    time_limit_s: float = num_field(10.0, 0.0, 600.0, "Solver time limit per MPC solve", "s", low_open=True)
    mip_gap: float = num_field(1e-3, 0.0, 1.0, "Relative MIP gap of the MPC solve")
    forecast: ForecastKind = pick_field(
        "perfect",
        "Demand forecast the MPC plans on: the actual demand (perfect foresight, the paper's), the demand "
        "model's climatology, or climatology plus the last periods' anomaly fading with the lead (docs/demand.md)",
    )
    forecast_tau_periods: float = num_field(
        2.0,
        0.0,
        520.0,
        'Blend forecast: the persistence anomaly weighs exp(-h / tau) at lead h (mpc.forecast = "blend")',
        "periods",
        low_open=True,
    )
    forecast_memory_periods: int = int_field(
        1, 1, 52, "Blend forecast: the anomaly is the mean of the last this many periods' (actual - climatology)"
    )
    mode: MpcMode = pick_field(
        "deterministic",
        "How the MPC plans: on the forecast alone, or on mpc.scenarios demand scenarios drawn from the "
        "forecast's error model, the first period's decisions shared by all (docs/mpc.md)",
    )
    scenarios: int = int_field(10, 1, 100, 'Scenario MPC: demand scenarios S per solve (mpc.mode = "scenario")')
    epsilon: float = num_field(
        0.25, 0.0, 0.5, "Scenario MPC: violation level of the first period's demand-dependent bounds", low_open=True
    )
    beta: float = num_field(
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
            raise invalid_value(
                "mode",
                self.mode,
                "'deterministic' with mpc.preset = 'paper2016' (its mode rule forces the modes from each "
                "scenario's demand sign: a shared first stage is infeasible when they disagree)",
            )
        if self.mode == "scenario" and self.scenarios < need:
            raise invalid_value(
                "scenarios",
                self.scenarios,
                f"allowed range [{need}, 100] (the scenario approach's sample size for mpc.epsilon = "
                f"{self.epsilon:g} and mpc.beta = {self.beta:g})",
            )
        return self


class DemandSection(Table):
    """[demand]: the buildings' heat and cold demand and the weather that drives it."""

    model: DemandModel = pick_field(
        "degree_day",
        "Demand model: degree days of a synthetic weather, the paper's profile, or the BDEW standard load "
        "profiles and a cooling model on measured weather ([weather]; docs/demand.md)",
    )
    # standard profiles (model = "standard_profiles")
    building_types: list[BuildingTypeName] = list_field(
        ["office"],
        200,
        (
            "Standard profiles: building types, assigned to the buildings in turn (building i gets entry i mod "
            "length): " + ", ".join(BUILDING_TYPES) + ' (docs/demand.md). Default ["office"].'
        ),
    )
    annual_heat_gj: float = num_field(
        13_000.0,
        0.0,
        1e7,
        "Standard profiles: space-heating demand of a building of scale 1 in the weather's reference year "
        "(times its demand scale)",
        "GJ",
    )
    # degree-day model; each building draws a scale in [scale_min, scale_max]
    heat_gj_per_kd: float = num_field(2.5, 0.0, 1000.0, "Heat demand per heating degree-day", "GJ/(K day)")
    cool_gj_per_kd: float = num_field(6.0, 0.0, 1000.0, "Cold demand per cooling degree-day", "GJ/(K day)")
    heating_base_c: float = num_field(14.0, -30.0, 40.0, "Heating base temperature", "°C")
    cooling_base_c: float = num_field(16.0, -30.0, 40.0, "Cooling base temperature (>= heating_base_c)", "°C")
    # paper profile
    heat_peak_gj: float = num_field(200.0, 0.0, 1e5, "Paper profile: weekly heat demand peak", "GJ")
    surplus_peak_gj: float = num_field(150.0, 0.0, 1e5, "Paper profile: weekly heat surplus peak", "GJ")
    scale_min: float = num_field(0.7, 0.0, 100.0, "Smallest building demand scale (drawn per building from the seed)")
    scale_max: float = num_field(1.3, 0.0, 100.0, "Largest building demand scale (>= scale_min)")
    noise_rel: float = num_field(0.05, 0.0, 1.0, "Relative demand noise (per building, from its seed)")
    weather_mean_c: float = num_field(10.5, -30.0, 40.0, "Mean outdoor temperature", "°C")
    weather_amplitude_k: float = num_field(7.5, 0.0, 40.0, "Seasonal amplitude of the outdoor temperature", "K")
    weather_noise_k: float = num_field(1.5, 0.0, 20.0, "Noise of the outdoor temperature per period", "K")
    start_week: int = int_field(0, 0, 51, "Week of the year of period 0")

    @model_validator(mode="after")
    def _ordered(self) -> DemandSection:
        if self.scale_max < self.scale_min:
            raise invalid_value(
                "scale_max", self.scale_max, f"allowed range [{self.scale_min:g}, 100] (>= demand.scale_min)"
            )
        if self.cooling_base_c < self.heating_base_c:
            raise invalid_value(
                "cooling_base_c",
                self.cooling_base_c,
                f"allowed range [{self.heating_base_c:g}, 40] (>= demand.heating_base_c)",
            )
        return self


class WeatherSection(Table):
    """[weather]: measured hourly weather of the standard-profile demand model (docs/demand.md)."""

    source: WeatherSource = pick_field(
        "try2010", 'The DWD test reference year TRY2010 of weather.region ("try2010") or weather.csv_file ("csv")'
    )
    region: int = int_field(
        1, 1, 15, "TRY2010 climate region (1 = North Sea coast, Bremerhaven: the nearest to the Dutch ATES cities)"
    )
    csv_file: str = text_field(
        "", 'source = "csv": hourly temp_c and radiation_w_per_m2, whole years (relative to the scenario file)'
    )
    block_days: int = int_field(14, 1, 365, "Years after the measured ones: days per resampled block", "days")
    shift_days: int = int_field(
        30, 0, 182, "Years after the measured ones: largest shift of a block within the year", "days"
    )


class BuildingsSection(Table):
    """[buildings]: how many buildings and where their doublets or plots are."""

    count: int = int_field(10, 1, 200, "Number of buildings")
    layout: Layout = pick_field(
        "random",
        'Doublets placed at random, listed in [[buildings.site]] ("explicit"), '
        'or one plot per building with doublets from permits ("plots")',
    )
    spacing_factor: float = num_field(
        3.0,
        0.5,
        10.0,
        "Minimum distance between wells of opposite type (paper: 2.25, 2.75, 3)",
        "design thermal radii R_th",
    )
    same_kind_factor: float = num_field(
        1.0,
        0.0,
        10.0,
        "Minimum distance between wells of the same type of different buildings",
        "design thermal radii R_th",
    )
    permit_rule: PermitRule = pick_field(
        "spacing",
        'How the permit authority judges a site: "spacing" (every opposite-kind well spacing_factor R_th away, '
        'same-kind wells same_kind_factor R_th) or "predicted" (the aquifer\'s forecast of the field over 5 years '
        "with every doublet on its design schedule keeps every well's disturbance within "
        "coordination.interaction_limit_k; docs/city.md)",
    )
    design_volume_m3: float = num_field(
        100_000.0, 1.0, 1e8, "Stored volume per well and season of the design thermal radius", "m³"
    )
    margin_m: float = num_field(
        60.0, 0.0, 400.0, "No well closer than this to the aquifer's boundary (>= aquifer.cell_size_m)", "m"
    )
    plot_columns: int = int_field(0, 0, 200, 'Layout "plots": columns of the plot grid (0 = ceil(sqrt(count)))')
    area: str = text_field(
        "",
        "A GeoJSON area (relative to the scenario file): its buildings, plots, existing wells and aquifer replace "
        "the plot grid; the sections not in the scenario take the default city's values (docs/planning.md)",
    )
    area_epsg: int = int_field(
        0,
        0,
        999_999,
        "EPSG code of the area's projected CRS in metres when the file has no crs member (0 = the file's)",
    )
    per_host: int = int_field(
        25,
        1,
        200,
        "grid run: buildings per agent host process (each building still its own forked process with its own "
        "Zenoh session; the host imports once for all of them; 1 = one python -m agents per building)",
    )
    backup_capacity_gj: float = num_field(
        1e6,
        0.0,
        1e9,
        "Heat or cold the backup boiler / chiller of a building can supply per period (the rest is unmet)",
        "GJ",
    )
    design_volume_tolerance: float = num_field(
        0.1,
        0.0,
        1.0,
        "Share above a permit's yearly volume a well may take in one storage year (the MPC plans within "
        "design_volume_m3 x (1 + this), the plant clamps at it)",
    )
    heating_supply_temp_c: float = num_field(
        physics.NOMINAL_HEATING_SUPPLY_TEMP_C,
        20.0,
        90.0,
        "Supply temperature of the buildings' heat pumps; their COP follows from it and the warm well's "
        "temperature (> aquifer.warm_injection_temp_c + 1 K)",
        "°C",
    )
    free_cooling_limit_c: float = num_field(
        physics.FREE_COOLING_LIMIT_C,
        0.0,
        40.0,
        "A cold well cools the building directly only while the water it draws is below this; above it the "
        "chiller takes over (> aquifer.cold_injection_temp_c)",
        "°C",
    )
    system_balance_tolerance_frac: float = num_field(
        physics.SYSTEM_BALANCE_TOLERANCE_FRAC,
        0.0,
        1.0,
        "Energy-balance rule: a system (building) is balanced when its net energy over the 5 years from its "
        "first injection is at most this share of the larger of the heat it stored and extracted "
        "(summary.json rules; reported, not enforced)",
    )


class SiteSpec(Table):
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
    demand_scale: float = num_field(1.0, 0.0, 100.0, "This building's demand scale")

    @field_validator("id")
    @classmethod
    def _id_chars(cls, value: str) -> str:
        # by hand, not a regex pattern: str.isalnum() takes any Unicode letter or digit, as before
        if not value or len(value) > 40 or not all(c.isalnum() or c in "_.-" for c in value):
            raise invalid_value("", value, "1-40 letters, digits, '_', '.', '-'")
        return value


class BuildingsTable(BuildingsSection):
    """[buildings] as written: the section's keys and the [[buildings.site]] list (layout "explicit")."""

    site: list[SiteSpec] = Field(
        default_factory=list,
        description=('Pre-placed doublets, exactly buildings.count of them; only with layout = "explicit".'),
    )


class AdoptionSection(Table):
    """[adoption]: buildings adopt ATES (and add doublets) during the run; needs buildings.layout = "plots"."""

    enabled: bool = flag_field(False, 'Buildings adopt ATES during the run (needs buildings.layout = "plots")')
    hazard_per_period: float = num_field(
        0.05, 0.0, 1.0, "Per-period probability that a building whose payback rule says yes asks for a permit"
    )
    first_period: int = int_field(0, 0, 5000, "No decisions before this period")
    capex_eur_per_doublet: float = num_field(400_000.0, 0.0, 1e9, "Investment per doublet of the payback rule", "EUR")
    gas_price_eur_per_gj: float = num_field(30.0, 0.0, 1e4, "Gas price of the payback rule", "EUR/GJ")
    electricity_price_eur_per_gj: float = num_field(60.0, 0.0, 1e4, "Electricity price of the payback rule", "EUR/GJ")
    max_payback_years: float = num_field(15.0, 0.0, 200.0, "Longest acceptable payback time", "years")
    construction_delay_periods: int = int_field(4, 0, 520, "Periods from the grant until the doublet pumps")
    max_doublets: int = int_field(3, 1, 20, "Doublets one building may own")
    expand_backup_share: float = num_field(
        0.3,
        0.0,
        1.0,
        "A building with this share of its demand (last expand_window_periods) on backup asks for another doublet",
    )
    expand_window_periods: int = int_field(26, 1, 520, "Window of expand_backup_share", "periods")
    max_denials: int = int_field(3, 0, 100, "Denials a building accepts before it gives up")
    retry_after_periods: int = int_field(8, 1, 520, "Wait after a denial before asking again", "periods")
    site_tries: int = int_field(40, 1, 10_000, "Random sites the permit authority tries inside the plot (K)")


class AquiferSection(Table):
    """[aquifer]: the confined aquifer model (the paper's 1000 m x 1000 m unless ``size_m`` says otherwise)."""

    backend: AquiferBackend = pick_field("embedded", "Aquifer model: the embedded solver or MODFLOW 6 (flopy)")
    cell_size_m: float = num_field(10.0, 2.0, 250.0, "Grid cell size, a divisor of size_m", "m")
    size_m: float = num_field(
        AQUIFER_SIZE_M, 100.0, 20_000.0, "Side of the square aquifer (sized to the city; the paper's 1000 m)", "m"
    )
    interaction_reach_factor: float = num_field(
        0.0,
        0.0,
        100.0,
        "Interaction coefficients: thermal reach in design thermal radii R_th, beyond which a well's "
        "coefficient is exactly zero and each unit response is computed on a window of that half-width "
        "(0 = the whole aquifer, dense)",
        "design thermal radii R_th",
    )
    field_every: int = int_field(4, 1, 10_000, "Publish the temperature field every this many periods")
    forecast_substeps: int = int_field(
        1, 1, 16, "Implicit transport steps per period in the field's forecast (the model itself takes 4)"
    )
    forecast_tvd: bool = flag_field(True, "TVD-limited advection in the field's forecast (as the model), else upstream")
    forecast_reach_factor: float = num_field(
        4.0,
        0.0,
        100.0,
        "The field's forecast carries each source group's part only within this many design thermal radii "
        "of the group's wells (0 = on the whole aquifer)",
        "design thermal radii R_th",
    )
    warm_injection_temp_c: float = num_field(
        16.0, 0.0, 100.0, "Injection temperature of the warm wells (> ambient_temp_c)", "°C"
    )
    cold_injection_temp_c: float = num_field(
        8.0, 0.0, 100.0, "Injection temperature of the cold wells (< ambient_temp_c)", "°C"
    )
    ambient_temp_c: float = num_field(12.0, 0.0, 100.0, "Undisturbed aquifer temperature", "°C")
    max_injection_temp_c: float = num_field(
        physics.MAX_INJECTION_TEMP_C,
        0.0,
        100.0,
        "Highest temperature a well may inject (Besluit bodemenergiesystemen: 25 °C); the injection "
        "temperatures must keep to it and the plant counts any injection above it",
        "°C",
    )
    regional_gradient: float = num_field(0.0, 0.0, 0.1, "Regional hydraulic gradient", "m/m")
    thickness_m: float = num_field(
        physics.REFERENCE_AQUIFER_THICKNESS_M, 1.0, 500.0, "Aquifer thickness (= well screen length)", "m"
    )
    porosity: float = num_field(physics.SAND_POROSITY, 0.01, 0.9, "Porosity n")
    hydraulic_conductivity_m_per_d: float = num_field(
        35.0, 0.0, 1e4, "Horizontal hydraulic conductivity of the aquifer", "m/d", low_open=True
    )
    solid_density_kg_per_m3: float = num_field(
        physics.SAND_SOLID_DENSITY_KG_PER_M3, 500.0, 5000.0, "Density of the solid rho_s", "kg/m³"
    )
    solid_heat_capacity_j_per_kg_k: float = num_field(
        physics.SAND_SOLID_HEAT_CAPACITY_J_PER_KG_K, 100.0, 5000.0, "Specific heat of the solid c_s", "J/(kg K)"
    )

    @model_validator(mode="after")
    def _consistent(self) -> AquiferSection:
        n = self.size_m / self.cell_size_m
        if abs(n - round(n)) > 1e-9 or round(n) < 3:
            raise invalid_value(
                "cell_size_m", self.cell_size_m, f"a divisor of {self.size_m:g} m (aquifer.size_m; e.g. 5, 10, 20, 25)"
            )
        if self.warm_injection_temp_c <= self.ambient_temp_c:
            raise invalid_value(
                "warm_injection_temp_c",
                self.warm_injection_temp_c,
                f"allowed range ({self.ambient_temp_c:g}, 100] (above aquifer.ambient_temp_c)",
            )
        if self.cold_injection_temp_c >= self.ambient_temp_c:
            raise invalid_value(
                "cold_injection_temp_c",
                self.cold_injection_temp_c,
                f"allowed range [0, {self.ambient_temp_c:g}) (below aquifer.ambient_temp_c)",
            )
        if self.warm_injection_temp_c > self.max_injection_temp_c:
            raise invalid_value(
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


class CoordinationSection(Table):
    """[coordination]: the coordinator's algorithm, deadlines and coupling limits (docs/coordination.md)."""

    algorithm: Algorithm = pick_field("accept", "Coordination algorithm (accept = off)")
    max_rounds: int = int_field(10, 0, 1000, "Negotiation rounds per period")
    round_deadline_ms: float = num_field(20_000.0, 10.0, 600_000.0, "Deadline of one round's plans", "ms")
    applied_deadline_ms: float = num_field(5_000.0, 10.0, 600_000.0, "Deadline of the applied moves", "ms")
    aquifer_deadline_ms: float = num_field(60_000.0, 10.0, 3_600_000.0, "Deadline of the aquifer's step", "ms")
    startup_timeout_s: float = num_field(120.0, 0.1, 3600.0, "Wait for every process at the start", "s")
    coordinator_timeout_s: float = num_field(
        60.0,
        0.1,
        3600.0,
        "Agents switch to local control after this long without the coordinator (>= round + applied deadline)",
        "s",
    )
    interaction_limit_k: float = num_field(
        0.5, 0.0, 100.0, "dT_max at every well from other buildings' opposite wells", "K", low_open=True
    )
    balance_window: BalanceWindow = pick_field(
        "custom", 'Balancing window: balance_window_periods ("custom"), one year, or five years ("legal", Dutch law)'
    )
    balance_window_periods: int = int_field(52, 1, 5000, 'Balancing window when balance_window = "custom"', "periods")
    balance_tolerance_gj: float = num_field(100.0, 0.0, 1e9, "Allowed net energy over each balancing window", "GJ")
    balance_scope: BalanceScope = pick_field("area", "Net-zero balance of the whole area or of each building")
    forecast_periods: int = int_field(
        26,
        0,
        260,
        "Interaction limit from the field's own forecast: the aquifer carries its heat field this many periods "
        "forward under the latest plans before each period's rounds, and the limit binds on those steps "
        "(0 = the static unit-response coefficients on every step of the horizon)",
        "periods",
    )
    sensitivity_refresh_periods: int = int_field(
        4,
        1,
        520,
        "Recompute the forecast's sensitivities from the field's state at least this often (and whenever "
        "wells join); the free response is new every period",
        "periods",
    )
    held_from_measurements: bool = flag_field(
        True,
        "Held energy of the coupling constraints from the wells' measured flows and temperatures "
        "(else the nominal split of the injection temperatures)",
    )
    enforce_interaction: bool = flag_field(True, "Enforce the interaction limit")
    enforce_balance: bool = flag_field(True, "Enforce the net-zero balance")
    rho: float = num_field(0.02, 0.0, 1e6, "ADMM: initial penalty", "cost units per GJ²", low_open=True)
    fix_binaries_after: int = int_field(8, 1, 1000, "ADMM: rounds with the MIQP before the binaries are fixed")
    central_mip_gap: float = num_field(1e-3, 0.0, 1.0, "Centralized mode: relative gap of the joint MIQP")
    central_time_limit_s: float = num_field(
        20.0,
        0.0,
        3600.0,
        "Centralized mode: time limit of the joint MIQP per "
        "period, at most coordinator_timeout_s / 3 (default: "
        "min(20, coordinator_timeout_s / 3))",
        "s",
        low_open=True,
    )
    compare_centralized: bool = flag_field(
        False, "ADMM also solves each period's centralized MIQP (the optimality gap)"
    )
    finish_greedy_max_agents: int = int_field(
        12, 0, 1000, "The ADMM finish tries agents' other binaries one by one only up to this many agents"
    )
    neighbourhood_buildings: int = int_field(
        0,
        0,
        100_000,
        "ADMM: split the projection into neighbourhoods of at most this many buildings (0: one projection)",
    )

    @model_validator(mode="after")
    def _timeouts(self) -> CoordinationSection:
        need_s = (self.round_deadline_ms + self.applied_deadline_ms) / 1000.0
        if self.coordinator_timeout_s < need_s:
            raise invalid_value(
                "coordinator_timeout_s",
                self.coordinator_timeout_s,
                f"allowed range [{need_s:g}, 3600] (at least round + applied deadline, or agents "
                "would give up on a coordinator that is only waiting for a slow agent)",
            )
        # a joint MIQP (centralized mode, and its least-violating stages) must end well before the
        # agents give up on a silent coordinator; an unset limit is derived to fit (resolve_coordination)
        limit_s = self.central_time_limit_s
        if "central_time_limit_s" in self.model_fields_set and 3 * limit_s > self.coordinator_timeout_s:
            raise invalid_value(
                "central_time_limit_s",
                limit_s,
                f"allowed range (0, {self.coordinator_timeout_s / 3:g}] (a third of "
                "coordination.coordinator_timeout_s: the agents would go local during a long solve)",
            )
        return self


class SecuritySection(Table):
    """[security]: TLS, per-role credentials and default-deny access control (docs/security.md)."""

    enabled: bool = flag_field(False, "Secure every link (TLS, user/password per role, access control)")
    tls: bool = flag_field(True, "TLS on every link (mutual where the role has a certificate)")
    auth: bool = flag_field(True, "User/password per role")
    access_control: bool = flag_field(True, "A default-deny access-control policy generated from the roles")
    certs_dir: str = text_field(
        "", 'An existing folder made by `grid certs`; "" = `grid run` makes a fresh set in the run folder'
    )
    per_building_keys: bool = flag_field(
        True,
        "Each building receives only its own round, decision and wells (coord/round/<id>, coord/decision/<id>, "
        "aquifer/wells/<id>) and the public summaries; false = every building receives the broadcast "
        "coord/round, coord/decision and aquifer/state (security on or off; the policy follows)",
    )


class GhgSection(Table):
    """[ghg]: emission factors of the GHG accounting (defaults: grid.ghg.GhgFactors)."""

    gas_kg_co2_per_kwh: float = num_field(
        _GHG.gas_kg_co2_per_kwh, 0.0, 2.0, "Natural gas emission factor (0.18-0.20)", "kg CO2/kWh"
    )
    electricity_kg_co2_per_kwh: float = num_field(
        _GHG.electricity_kg_co2_per_kwh,
        0.0,
        2.0,
        "Electricity grid emission factor (Dutch grid 0.3-0.45)",
        "kg CO2/kWh",
    )
    boiler_efficiency: float = num_field(
        _GHG.boiler_efficiency, 0.0, 1.0, "Efficiency of the gas boiler", low_open=True
    )
    chiller_eer: float = num_field(
        _GHG.chiller_eer, 0.0, 50.0, "Energy efficiency ratio of the electric chiller", low_open=True
    )
