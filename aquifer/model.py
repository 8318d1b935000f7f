"""One backend-neutral description of the aquifer model.

Everything here is a frozen dataclass with the unit in each field name; the
embedded solver (:mod:`aquifer.embedded`) and the MODFLOW 6 writer
(:mod:`aquifer.flopy_backend`) read the same :class:`AquiferSpec`.

Conventions (see ``docs/aquifer.md``):

* x to the east, y to the north, in metres; the domain is
  ``[x_min_m, x_min_m + nx*cell_size_m] x [y_min_m, y_min_m + ny*cell_size_m]``.
* Elevations in metres; the aquifer top is ``GridSpec.top_m`` and layers are
  listed top to bottom. Optional confining beds (aquitards) sit above and
  below the aquifer: heat conducts through them, water (almost) does not.
* Well flow sign: > 0 injection into the aquifer, < 0 extraction; flows in
  m³/h at the interface, converted to m³/d inside the solvers (model time
  unit: day, as in the MODFLOW 6 files).
* Temperatures in °C; the thermal state is solved as ΔT = T − T_ambient.

Parameter values of :func:`paper_aquifer` come from the source paper
(Rostampour et al. 2016, Section 3: 1000 m x 1000 m x 20 m confined aquifer)
and the open SEAWAT-based ATES parameter set (PySeawATES, TU Delft/KWR)
(Kh 35 m/d, Kv 7 m/d, n 0.3, rho_s 2640 kg/m³, c_s 710 J/(kg K), k_sand 2.0,
k_water 0.58 W/(m K), alpha_L 0.5 m, ambient 12 °C).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

from grid import physics
from grid.errors import ConfigError, require_finite, require_range
from grid.physics import PERIOD_H

__all__ = [
    "GridSpec",
    "AquiferProperties",
    "ConfiningBeds",
    "BoundarySpec",
    "Well",
    "Schedule",
    "AquiferSpec",
    "paper_aquifer",
    "box_aquifer",
    "seasonal_schedule",
    "WELL_KINDS",
    "SECONDS_PER_DAY",
]

SECONDS_PER_DAY = 86_400.0
HOURS_PER_DAY = 24.0
#: Allowed well kinds.
WELL_KINDS = ("warm", "cold")
#: Injection temperatures outside liquid water at shallow depth are rejected.
TEMP_RANGE_C = (0.0, 100.0)

WellKind = Literal["warm", "cold"]


def _positive(name: str, value: float) -> float:
    return require_range(name, value, 0.0, None, low_open=True)


def _non_negative(name: str, value: float) -> float:
    return require_range(name, value, 0.0, None)


def _positive_int(name: str, value: Any, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(name, value, f"an integer >= {low}")
    return value


@dataclass(frozen=True)
class GridSpec:
    """Structured grid: square cells in plan, aquifer layers top to bottom.

    ``layer_thickness_m`` splits the aquifer (total thickness = its sum);
    ``confining_above_m`` / ``confining_below_m`` list confining-bed layers
    ordered away from the aquifer (first entry touches the aquifer).
    """

    nx: int = 100
    ny: int = 100
    cell_size_m: float = 10.0
    x_min_m: float = 0.0
    y_min_m: float = 0.0
    top_m: float = 0.0
    layer_thickness_m: tuple[float, ...] = (20.0,)
    confining_above_m: tuple[float, ...] = ()
    confining_below_m: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        _positive_int("grid.nx", self.nx, 3)
        _positive_int("grid.ny", self.ny, 3)
        _positive("grid.cell_size_m", self.cell_size_m)
        require_finite("grid.x_min_m", self.x_min_m)
        require_finite("grid.y_min_m", self.y_min_m)
        require_finite("grid.top_m", self.top_m)
        for name in ("layer_thickness_m", "confining_above_m", "confining_below_m"):
            values = tuple(float(v) for v in getattr(self, name))
            object.__setattr__(self, name, values)
            for k, v in enumerate(values):
                _positive(f"grid.{name}[{k}]", v)
        if not self.layer_thickness_m:
            raise ConfigError("grid.layer_thickness_m", (), "at least one aquifer layer of thickness > 0")

    # -- derived geometry -------------------------------------------------
    @property
    def thickness_m(self) -> float:
        """Aquifer thickness (sum of the aquifer layers) [m]."""
        return float(sum(self.layer_thickness_m))

    @property
    def bottom_m(self) -> float:
        """Elevation of the aquifer bottom [m]."""
        return self.top_m - self.thickness_m

    @property
    def x_max_m(self) -> float:
        return self.x_min_m + self.nx * self.cell_size_m

    @property
    def y_max_m(self) -> float:
        return self.y_min_m + self.ny * self.cell_size_m

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the domain [m]."""
        return (self.x_min_m, self.x_max_m, self.y_min_m, self.y_max_m)

    @property
    def n_above(self) -> int:
        return len(self.confining_above_m)

    @property
    def nlay(self) -> int:
        """All model layers: confining beds above, aquifer, confining beds below."""
        return len(self.confining_above_m) + len(self.layer_thickness_m) + len(self.confining_below_m)

    @property
    def aquifer_layers(self) -> range:
        """Indices (0 = top model layer) of the aquifer layers."""
        return range(self.n_above, self.n_above + len(self.layer_thickness_m))

    def layer_thicknesses_m(self) -> tuple[float, ...]:
        """Thickness of every model layer, top to bottom [m]."""
        return tuple(reversed(self.confining_above_m)) + self.layer_thickness_m + self.confining_below_m

    def layer_tops_m(self) -> tuple[float, ...]:
        """Top elevation of every model layer, top to bottom [m]."""
        top = self.top_m + sum(self.confining_above_m)
        tops = []
        for dz in self.layer_thicknesses_m():
            tops.append(top)
            top -= dz
        return tuple(tops)

    def column_of(self, x_m: float, y_m: float) -> tuple[int, int]:
        """(row i along y from the south, column j along x from the west) of a point."""
        j = min(int((x_m - self.x_min_m) // self.cell_size_m), self.nx - 1)
        i = min(int((y_m - self.y_min_m) // self.cell_size_m), self.ny - 1)
        return i, j


@dataclass(frozen=True)
class AquiferProperties:
    """Hydraulic and thermal properties of the aquifer (uniform)."""

    hydraulic_conductivity_m_per_d: float = 35.0
    vertical_conductivity_m_per_d: float = 7.0
    porosity: float = physics.SAND_POROSITY
    specific_storage_per_m: float = 1.0e-5
    solid_density_kg_per_m3: float = physics.SAND_SOLID_DENSITY_KG_PER_M3
    solid_heat_capacity_j_per_kg_k: float = physics.SAND_SOLID_HEAT_CAPACITY_J_PER_KG_K
    water_density_kg_per_m3: float = physics.WATER_DENSITY_KG_PER_M3
    water_heat_capacity_j_per_kg_k: float = physics.WATER_SPECIFIC_HEAT_J_PER_KG_K
    thermal_conductivity_solid_w_per_m_k: float = 2.0
    thermal_conductivity_water_w_per_m_k: float = 0.58
    dispersivity_long_m: float = 0.5
    dispersivity_trans_m: float = 0.05
    ambient_temp_c: float = 12.0

    def __post_init__(self) -> None:
        p = "properties."
        _non_negative(p + "hydraulic_conductivity_m_per_d", self.hydraulic_conductivity_m_per_d)
        _non_negative(p + "vertical_conductivity_m_per_d", self.vertical_conductivity_m_per_d)
        require_range(p + "porosity", self.porosity, 0.0, 1.0, low_open=True, high_open=True)
        _non_negative(p + "specific_storage_per_m", self.specific_storage_per_m)
        _positive(p + "solid_density_kg_per_m3", self.solid_density_kg_per_m3)
        _positive(p + "solid_heat_capacity_j_per_kg_k", self.solid_heat_capacity_j_per_kg_k)
        _positive(p + "water_density_kg_per_m3", self.water_density_kg_per_m3)
        _positive(p + "water_heat_capacity_j_per_kg_k", self.water_heat_capacity_j_per_kg_k)
        _non_negative(p + "thermal_conductivity_solid_w_per_m_k", self.thermal_conductivity_solid_w_per_m_k)
        _non_negative(p + "thermal_conductivity_water_w_per_m_k", self.thermal_conductivity_water_w_per_m_k)
        _non_negative(p + "dispersivity_long_m", self.dispersivity_long_m)
        _non_negative(p + "dispersivity_trans_m", self.dispersivity_trans_m)
        require_range(p + "ambient_temp_c", self.ambient_temp_c, *TEMP_RANGE_C)

    @property
    def water_heat_capacity_j_per_m3_k(self) -> float:
        """c_w = rho_w * c_w, volumetric [J/(m³ K)]."""
        return self.water_density_kg_per_m3 * self.water_heat_capacity_j_per_kg_k

    @property
    def aquifer_heat_capacity_j_per_m3_k(self) -> float:
        """c_aq = n c_w + (1 - n) rho_s c_s [J/(m³ K)] (Bloemendal et al.)."""
        return physics.aquifer_heat_capacity_j_per_m3_k(
            self.porosity,
            self.solid_density_kg_per_m3,
            self.solid_heat_capacity_j_per_kg_k,
            self.water_heat_capacity_j_per_m3_k,
        )

    @property
    def bulk_thermal_conductivity_w_per_m_k(self) -> float:
        """lambda = n k_w + (1 - n) k_s (the MODFLOW 6 GWE CND mixing rule)."""
        n = self.porosity
        return n * self.thermal_conductivity_water_w_per_m_k + (1.0 - n) * self.thermal_conductivity_solid_w_per_m_k

    @property
    def retardation(self) -> float:
        """Thermal retardation R = c_aq / (n c_w) [-]."""
        return self.aquifer_heat_capacity_j_per_m3_k / (self.porosity * self.water_heat_capacity_j_per_m3_k)


@dataclass(frozen=True)
class ConfiningBeds:
    """Properties of the confining beds (clay) above and below the aquifer.

    Used only when the grid has confining layers. Heat conducts and is stored
    in them; the embedded solver treats them as impermeable, MODFLOW 6 gets
    ``hydraulic_conductivity_m_per_d`` (default: practically impermeable).
    """

    hydraulic_conductivity_m_per_d: float = 1.0e-5
    porosity: float = 0.4
    solid_density_kg_per_m3: float = 2650.0
    solid_heat_capacity_j_per_kg_k: float = 800.0
    thermal_conductivity_solid_w_per_m_k: float = 1.7

    def __post_init__(self) -> None:
        p = "confining."
        _non_negative(p + "hydraulic_conductivity_m_per_d", self.hydraulic_conductivity_m_per_d)
        require_range(p + "porosity", self.porosity, 0.0, 1.0, low_open=True, high_open=True)
        _positive(p + "solid_density_kg_per_m3", self.solid_density_kg_per_m3)
        _positive(p + "solid_heat_capacity_j_per_kg_k", self.solid_heat_capacity_j_per_kg_k)
        _non_negative(p + "thermal_conductivity_solid_w_per_m_k", self.thermal_conductivity_solid_w_per_m_k)


@dataclass(frozen=True)
class BoundarySpec:
    """Constant heads on the lateral edge cells, with an optional regional gradient.

    head(x, y) = head_m - regional_gradient * ((x - xc) cos a + (y - yc) sin a),
    with a = ``flow_direction_deg`` (direction the groundwater flows to,
    counter-clockwise from east) and (xc, yc) the domain centre.
    """

    head_m: float = 0.0
    regional_gradient: float = 0.0
    flow_direction_deg: float = 0.0

    def __post_init__(self) -> None:
        require_finite("boundary.head_m", self.head_m)
        require_range("boundary.regional_gradient", self.regional_gradient, 0.0, 0.1)
        require_finite("boundary.flow_direction_deg", self.flow_direction_deg)


@dataclass(frozen=True)
class Well:
    """One ATES well. Screen elevations default to the whole aquifer."""

    well_id: str
    building_id: str
    x_m: float
    y_m: float
    screen_top_m: float | None = None
    screen_bottom_m: float | None = None
    kind: WellKind = "warm"

    def __post_init__(self) -> None:
        if not isinstance(self.well_id, str) or not self.well_id:
            raise ConfigError("well.well_id", self.well_id, "a non-empty string")
        if not isinstance(self.building_id, str) or not self.building_id:
            raise ConfigError(f"wells[{self.well_id}].building_id", self.building_id, "a non-empty string")
        require_finite(f"wells[{self.well_id}].x_m", self.x_m)
        require_finite(f"wells[{self.well_id}].y_m", self.y_m)
        for name in ("screen_top_m", "screen_bottom_m"):
            value = getattr(self, name)
            if value is not None:
                require_finite(f"wells[{self.well_id}].{name}", value)
        if self.kind not in WELL_KINDS:
            raise ConfigError(f"wells[{self.well_id}].kind", self.kind, f"one of {', '.join(WELL_KINDS)}")
        if (
            self.screen_top_m is not None
            and self.screen_bottom_m is not None
            and not self.screen_top_m > self.screen_bottom_m
        ):
            raise ConfigError(
                f"wells[{self.well_id}].screen_bottom_m",
                self.screen_bottom_m,
                f"allowed range (-inf, {self.screen_top_m:g}) (below screen_top_m)",
            )

    @property
    def sign(self) -> int:
        """+1 for a warm well, -1 for a cold well (the sign of its stored ΔT)."""
        return 1 if self.kind == "warm" else -1

    def screen_m(self, grid: GridSpec) -> tuple[float, float]:
        """(top, bottom) of the screen clipped to the aquifer [m]."""
        top = grid.top_m if self.screen_top_m is None else min(self.screen_top_m, grid.top_m)
        bottom = grid.bottom_m if self.screen_bottom_m is None else max(self.screen_bottom_m, grid.bottom_m)
        return top, bottom

    def screen_length_m(self, grid: GridSpec) -> float:
        top, bottom = self.screen_m(grid)
        return max(top - bottom, 0.0)


def validate_well(grid: GridSpec, well: Well) -> Well:
    """Check that a well lies inside the active domain and screens the aquifer.

    The outermost ring of cells holds the constant heads, so wells must lie
    at least one cell inside the domain edge.
    """
    d = grid.cell_size_m
    lo_x, hi_x = grid.x_min_m + d, grid.x_max_m - d
    lo_y, hi_y = grid.y_min_m + d, grid.y_max_m - d
    require_range(f"wells[{well.well_id}].x_m", well.x_m, lo_x, hi_x)
    require_range(f"wells[{well.well_id}].y_m", well.y_m, lo_y, hi_y)
    top, bottom = well.screen_m(grid)
    if not top > bottom:
        raise ConfigError(
            f"wells[{well.well_id}].screen_top_m",
            well.screen_top_m,
            f"a screen overlapping the aquifer ({grid.bottom_m:g}, {grid.top_m:g}] m",
        )
    return well


def _freeze_series(field_name: str, mapping: Mapping[str, Iterable[float]]) -> Mapping[str, tuple[float, ...]]:
    out: dict[str, tuple[float, ...]] = {}
    for key, values in mapping.items():
        series = tuple(float(v) for v in values)
        for k, v in enumerate(series):
            require_finite(f"{field_name}[{key}][{k}]", v)
        out[str(key)] = series
    return MappingProxyType(out)


@dataclass(frozen=True)
class Schedule:
    """Per-period well flows [m³/h] and injection temperatures [°C].

    ``flows_m3_per_h[well_id][k]`` is the flow of period k (> 0 injection);
    ``inj_temp_c[well_id][k]`` its injection temperature (used when
    injecting). A well missing from ``flows_m3_per_h`` is idle.
    """

    flows_m3_per_h: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    inj_temp_c: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    period_h: float = PERIOD_H

    def __post_init__(self) -> None:
        require_range("schedule.period_h", self.period_h, 0.0, 8760.0, low_open=True)
        object.__setattr__(self, "flows_m3_per_h", _freeze_series("schedule.flows_m3_per_h", self.flows_m3_per_h))
        object.__setattr__(self, "inj_temp_c", _freeze_series("schedule.inj_temp_c", self.inj_temp_c))
        lengths = {len(v) for v in self.flows_m3_per_h.values()} | {len(v) for v in self.inj_temp_c.values()}
        if len(lengths) > 1:
            raise ConfigError("schedule", sorted(lengths), "the same number of periods for every well")
        for key, temps in self.inj_temp_c.items():
            for k, t in enumerate(temps):
                require_range(f"schedule.inj_temp_c[{key}][{k}]", t, *TEMP_RANGE_C)

    @property
    def n_periods(self) -> int:
        for series in self.flows_m3_per_h.values():
            return len(series)
        return 0

    def period(self, k: int) -> tuple[dict[str, float], dict[str, float]]:
        """(flows_m3_per_h, inj_temp_c) of period k, as dicts by well id."""
        flows = {w: q[k] for w, q in self.flows_m3_per_h.items()}
        temps = {w: t[k] for w, t in self.inj_temp_c.items()}
        return flows, temps


@dataclass(frozen=True)
class AquiferSpec:
    """The complete model description shared by both backends."""

    grid: GridSpec = field(default_factory=GridSpec)
    properties: AquiferProperties = field(default_factory=AquiferProperties)
    boundary: BoundarySpec = field(default_factory=BoundarySpec)
    confining: ConfiningBeds = field(default_factory=ConfiningBeds)
    wells: tuple[Well, ...] = ()
    schedule: Schedule | None = None
    name: str = "ates"

    def __post_init__(self) -> None:
        for name, cls in (
            ("grid", GridSpec),
            ("properties", AquiferProperties),
            ("boundary", BoundarySpec),
            ("confining", ConfiningBeds),
        ):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(name, getattr(self, name), f"a {cls.__name__}")
        wells = tuple(self.wells)
        object.__setattr__(self, "wells", wells)
        seen: set[str] = set()
        for w in wells:
            if not isinstance(w, Well):
                raise ConfigError("wells", w, "Well instances")
            if w.well_id in seen:
                raise ConfigError("wells.well_id", w.well_id, "unique well ids")
            seen.add(w.well_id)
            validate_well(self.grid, w)
        if self.schedule is not None:
            unknown = (set(self.schedule.flows_m3_per_h) | set(self.schedule.inj_temp_c)) - seen
            if unknown:
                raise ConfigError(
                    "schedule.flows_m3_per_h", sorted(unknown)[0], f"a well id of the spec ({', '.join(sorted(seen))})"
                )
        if not self.name.isidentifier():
            raise ConfigError("name", self.name, "an identifier (letters, digits, underscore)")

    def well(self, well_id: str) -> Well:
        for w in self.wells:
            if w.well_id == well_id:
                return w
        raise ConfigError("well_id", well_id, f"one of {', '.join(w.well_id for w in self.wells) or '(no wells)'}")

    def with_wells(self, wells: Iterable[Well], schedule: Schedule | None = None) -> AquiferSpec:
        return dataclasses.replace(self, wells=tuple(wells), schedule=schedule)


def box_aquifer(size_m: float = 1000.0, cell_size_m: float = 10.0, **overrides: Any) -> AquiferSpec:
    """A square confined aquifer of ``size_m`` x ``size_m`` with the paper's properties.

    ``cell_size_m`` must divide ``size_m`` into at least 3 cells. ``overrides``
    may name any field of :class:`AquiferSpec` (``wells=...``,
    ``boundary=...``), of :class:`GridSpec` (``layer_thickness_m=(10.0, 10.0)``)
    or of :class:`AquiferProperties` (``porosity=0.25``); an unknown name is a
    :class:`ConfigError`.
    """
    size = _positive("size_m", size_m)
    cell = _positive("cell_size_m", cell_size_m)
    n = round(size / cell)
    if n < 3 or abs(n * cell - size) > 1e-6 * size:
        raise ConfigError("cell_size_m", cell_size_m, f"a divisor of {size:g} m giving at least 3 cells")
    grid_kw: dict[str, Any] = {"nx": n, "ny": n, "cell_size_m": cell, "layer_thickness_m": (20.0,)}
    n_base = len(grid_kw)
    prop_kw: dict[str, Any] = {}
    spec_kw: dict[str, Any] = {}
    grid_fields = {f.name for f in dataclasses.fields(GridSpec)}
    prop_fields = {f.name for f in dataclasses.fields(AquiferProperties)}
    spec_fields = {f.name for f in dataclasses.fields(AquiferSpec)}
    for key, value in overrides.items():
        if key in spec_fields:
            spec_kw[key] = value
        elif key in grid_fields:
            grid_kw[key] = value
        elif key in prop_fields:
            prop_kw[key] = value
        else:
            allowed = sorted(spec_fields | grid_fields | prop_fields)
            raise ConfigError(
                key, value, "a field of AquiferSpec, GridSpec or AquiferProperties: " + ", ".join(allowed)
            )
    if "grid" not in spec_kw:
        spec_kw["grid"] = GridSpec(**grid_kw)
    elif len(grid_kw) > n_base:
        raise ConfigError("grid", spec_kw["grid"], "either grid=... or grid fields, not both")
    if "properties" not in spec_kw:
        spec_kw["properties"] = AquiferProperties(**prop_kw)
    elif prop_kw:
        raise ConfigError("properties", spec_kw["properties"], "either properties=... or property fields, not both")
    return AquiferSpec(**spec_kw)


def paper_aquifer(cell_size_m: float = 10.0, **overrides: Any) -> AquiferSpec:
    """The paper's idealised confined aquifer: 1000 m x 1000 m x 20 m, one layer.

    Rostampour et al. 2016, Section 3; properties from PySeawATES (see the
    module docstring). ``cell_size_m`` sets the plan resolution (the domain
    stays 1000 m wide); ``overrides`` as in :func:`box_aquifer`.
    """
    overrides.setdefault("name", "paper2016")
    return box_aquifer(1000.0, cell_size_m, **overrides)


def seasonal_schedule(
    wells: Iterable[Well],
    *,
    n_periods: int,
    flow_m3_per_h: float | Mapping[str, float],
    warm_temp_c: float = 16.0,
    cold_temp_c: float = 8.0,
    period_h: float = PERIOD_H,
    periods_per_year: int = 52,
    shape: Literal["block", "sine"] = "block",
) -> Schedule:
    """A store-in-summer, recover-in-winter schedule for doublets.

    The year starts with the storage season: warm wells inject at
    ``warm_temp_c`` (and cold wells extract) for the first half of each year,
    then the flows reverse and cold wells inject at ``cold_temp_c``. ``shape``
    "block" keeps the flow constant within a season, "sine" follows
    ``sin(2 pi t / year)`` (same seasonal volume scaled by pi/2 peak).
    """
    _positive_int("n_periods", n_periods)
    _positive_int("periods_per_year", periods_per_year, 2)
    wells = tuple(wells)
    flows: dict[str, list[float]] = {w.well_id: [] for w in wells}
    temps: dict[str, list[float]] = {w.well_id: [] for w in wells}
    for k in range(n_periods):
        phase = (k % periods_per_year + 0.5) / periods_per_year
        if shape == "block":
            s = 1.0 if phase < 0.5 else -1.0
        elif shape == "sine":
            s = math.pi / 2.0 * math.sin(2.0 * math.pi * phase)
        else:
            raise ConfigError("shape", shape, "one of block, sine")
        for w in wells:
            q = flow_m3_per_h[w.well_id] if isinstance(flow_m3_per_h, Mapping) else flow_m3_per_h
            flows[w.well_id].append(s * q * w.sign)
            temps[w.well_id].append(warm_temp_c if w.kind == "warm" else cold_temp_c)
    return Schedule(
        flows_m3_per_h={w: tuple(q) for w, q in flows.items()},
        inj_temp_c={w: tuple(t) for w, t in temps.items()},
        period_h=period_h,
    )
