"""The scenario file as a whole: its model (:class:`ScenarioFile`), its JSON Schema, pydantic's
errors turned into :class:`grid.errors.ConfigError`, and the keys as :mod:`grid.study` sees them
(:data:`TOP`, :data:`SECTIONS`). Imported through :mod:`grid.protocol.scenario`.
"""

from __future__ import annotations

import functools
import logging
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator
from pydantic.fields import FieldInfo

from grid import physics
from grid.errors import ConfigError

if typing.TYPE_CHECKING:
    pass
from grid.protocol.scenario_sections import (
    HOURS_PER_YEAR,
    MAX_TEXT_CHARS,
    AdoptionSection,
    AquiferSection,
    BuildingsSection,
    BuildingsTable,
    CoordinationSection,
    DemandSection,
    GhgSection,
    MpcSection,
    SecuritySection,
    Table,
    WeatherSection,
    fmt_bound,
    int_field,
    interval_text,
    invalid_value,
    num_field,
    text_field,
)

# --------------------------------------------------------------------------- the file
#: the scenario's logger (its untranslated validation errors)
log = logging.getLogger("grid.protocol.scenario")


class ScenarioFile(Table):
    """A scenario file of the ATES smart thermal grid (grid run SCENARIO).

    Top-level keys and one table per section; every key is optional (docs/scenarios.md).
    """

    model_config = ConfigDict(title="grid scenario")

    name: str = text_field("unnamed", "Scenario name")
    description: str = text_field("", "One-line description")
    seed: int = int_field(0, 0, 2**32 - 1, "The one seed of every random draw (layout, demand scales, weather, noise)")
    periods: int = int_field(180, 1, 5000, "Periods to simulate")
    period_h: float = num_field(physics.PERIOD_H, 0.0, HOURS_PER_YEAR, "Length of a period", "h", low_open=True)
    horizon: int = int_field(45, 1, 260, "MPC prediction horizon", "periods")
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
            raise invalid_value(
                "buildings.margin_m",
                b.margin_m,
                f"allowed range [{a.cell_size_m:g}, 400] (at least one cell: wells may not sit on the boundary)",
            )
        lift = physics.MIN_HEAT_PUMP_LIFT_K
        if b.heating_supply_temp_c < a.warm_injection_temp_c + lift:
            raise invalid_value(
                "buildings.heating_supply_temp_c",
                b.heating_supply_temp_c,
                f"allowed range [{a.warm_injection_temp_c + lift:g}, 90] (at least {lift:g} K above "
                "aquifer.warm_injection_temp_c: the heat pump lifts the warm well's water)",
            )
        if b.free_cooling_limit_c <= a.cold_injection_temp_c:
            raise invalid_value(
                "buildings.free_cooling_limit_c",
                b.free_cooling_limit_c,
                f"allowed range ({a.cold_injection_temp_c:g}, 40] (above aquifer.cold_injection_temp_c: "
                "a cold well at its injection temperature must be able to cool)",
            )
        if self.demand.model == "standard_profiles" and self.period_h != round(self.period_h):
            raise invalid_value(
                "period_h",
                self.period_h,
                'a whole number of hours with demand.model = "standard_profiles" (hourly series are summed per period)',
            )
        if self.demand.model != "standard_profiles" and self.weather.model_fields_set:
            key = sorted(self.weather.model_fields_set)[0]
            raise invalid_value(
                f"weather.{key}",
                getattr(self.weather, key),
                'only with demand.model = "standard_profiles" (the other models draw their own weather)',
            )
        if self.weather.source == "csv" and not self.weather.csv_file:
            raise invalid_value("weather.csv_file", "", 'a CSV file with weather.source = "csv"')
        if b.area and b.layout != "plots":
            raise invalid_value(
                "buildings.layout", b.layout, '"plots" with buildings.area (the area gives each building its plot)'
            )
        if self.adoption.enabled and b.layout != "plots":
            raise invalid_value(
                "adoption.enabled",
                True,
                'false unless buildings.layout = "plots" (pre-placed doublets exist from the start)',
            )
        if b.layout == "plots" and not self.adoption.enabled and not b.area:
            raise invalid_value(
                "buildings.layout",
                "plots",
                '"random" or "explicit" unless adoption.enabled = true '
                "(buildings on plots get their wells only through permits)",
            )
        return self


#: the value sections of a resolved scenario, in file (and ``to_dict``) order
SECTION_MODELS: dict[str, type[Table]] = {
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


def config_error(exc: ValidationError, at: tuple[str | int, ...] = ()) -> ConfigError:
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
        "int_type": f"an integer in [{fmt_bound(low)}, {fmt_bound(high)}]",
        "float_type": f"a number in {interval_text(low, high, low_open)}",
        "finite_number": "a finite number",
    }
    if kind in texts:
        return texts[kind]
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        return "allowed range " + interval_text(low, high, low_open)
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
            err = config_error(exc, at=self.loc)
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
