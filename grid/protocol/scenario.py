"""Scenario files (TOML): what a run simulates.

A scenario is one TOML file (shipped ones live in ``grid/protocol/scenarios/`` and are
addressed by name, e.g. ``default`` or ``smoke``). It is validated by the pydantic
models below: :class:`ScenarioFile` (the whole file) with one model per section
(:class:`MpcSection`, :class:`DemandSection`, ...). Loading it

* rejects every unknown key (a typo is an error naming the key),
* range-checks every value; every error is a :class:`grid.errors.ConfigError`
  of the form ``section.key = value: allowed range [lo, hi]``
  (pydantic's errors are translated in one place,
  :func:`grid.protocol.scenario_schema.config_error`),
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
import hashlib
import logging
import tomllib
import typing
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from grid import physics
from grid.errors import ConfigError
from grid.weather import read_weather_csv

if typing.TYPE_CHECKING:
    from grid.protocol.area import Area
from grid.protocol.area_scenario import area_layout, with_default_city
from grid.protocol.scenario_schema import (
    SECTION_MODELS,
    SECTIONS,
    TOP,
    TOP_KEYS,
    FieldSpec,
    ScenarioFile,
    config_error,
    scenario_json_schema,
)
from grid.protocol.scenario_sections import (
    ALGORITHMS,
    AQUIFER_BACKENDS,
    AQUIFER_SIZE_M,
    BALANCE_SCOPES,
    BALANCE_WINDOWS,
    BUILDING_TYPES,
    DEMAND_MODELS,
    FORECAST_KINDS,
    HOURS_PER_YEAR,
    LAYOUTS,
    MAX_TEXT_CHARS,
    MPC_MODES,
    MPC_PRESETS,
    PERMIT_RULES,
    WEATHER_SOURCES,
    AdoptionSection,
    Algorithm,
    AquiferBackend,
    AquiferSection,
    BalanceScope,
    BalanceWindow,
    BuildingsSection,
    BuildingsTable,
    BuildingTypeName,
    CoordinationSection,
    DemandModel,
    DemandSection,
    ForecastKind,
    GhgSection,
    Layout,
    MpcMode,
    MpcPreset,
    MpcSection,
    PermitRule,
    SecuritySection,
    SiteSpec,
    WeatherSection,
    WeatherSource,
)
from grid.protocol.scenario_sites import (
    BuildingSite,
    building_id,
    building_seed,
    check_spacing,
    place_sites,
)

__all__ = [
    "ALGORITHMS",
    "AQUIFER_BACKENDS",
    "AQUIFER_SIZE_M",
    "AdoptionSection",
    "Algorithm",
    "AquiferBackend",
    "AquiferSection",
    "BALANCE_SCOPES",
    "BALANCE_WINDOWS",
    "BUILDING_TYPES",
    "BalanceScope",
    "BalanceWindow",
    "BuildingSite",
    "BuildingTypeName",
    "BuildingsSection",
    "BuildingsTable",
    "CoordinationSection",
    "DEMAND_MODELS",
    "DemandModel",
    "DemandSection",
    "FORECAST_KINDS",
    "FieldSpec",
    "ForecastKind",
    "GhgSection",
    "HOURS_PER_YEAR",
    "LAYOUTS",
    "Layout",
    "MAX_TEXT_CHARS",
    "MPC_MODES",
    "MPC_PRESETS",
    "MpcMode",
    "MpcPreset",
    "MpcSection",
    "PERMIT_RULES",
    "PermitRule",
    "SECTIONS",
    "SECTION_MODELS",
    "Scenario",
    "ScenarioFile",
    "SecuritySection",
    "SiteSpec",
    "TOP",
    "TOP_KEYS",
    "WEATHER_SOURCES",
    "WeatherSection",
    "WeatherSource",
    "building_id",
    "load_scenario",
    "parse_scenario",
    "periods_per_year",
    "resolve_coordination",
    "scenario_json_schema",
    "scenario_path",
    "shipped_scenarios",
    "validate_scenario",
]

log = logging.getLogger(__name__)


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
    data = with_default_city(data)
    try:
        return ScenarioFile.model_validate(data)
    except ValidationError as exc:
        raise config_error(exc) from None


def parse_scenario(data: dict[str, Any], base: Path | None = None) -> Scenario:
    """Validate a parsed TOML document (a dict) into a :class:`Scenario`.

    ``base``: the folder ``buildings.area`` is relative to (default: the working directory).
    """
    file = validate_scenario(data)
    coordination = resolve_coordination(file.coordination, file.period_h)
    buildings = BuildingsSection(**file.buildings.model_dump(exclude={"site"}))
    area = None
    if buildings.area:
        lay = area_layout(data, file.seed, file.demand, file.aquifer, buildings, base or Path.cwd(), BUILDING_TYPES)
        area = lay.area
        buildings = buildings.model_copy(update={"count": lay.count})
        file = file.model_copy(update={"aquifer": file.aquifer.model_copy(update=lay.aquifer_update)})
        sites = [BuildingSite(index=i, seed=building_seed(file.seed, i), **s) for i, s in enumerate(lay.sites)]
        check_spacing(sites, file.aquifer.cell_size_m)
    else:
        sites = place_sites(file.seed, buildings, file.demand, file.aquifer, file.buildings.site)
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
