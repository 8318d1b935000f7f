"""A scenario on a GeoJSON area (``buildings.area``): the default city's values, the area's sites.

A scenario with ``buildings.area`` needs no more than ``name``, ``seed``,
``periods`` and the area: :func:`with_default_city` lays the file over the
shipped ``default`` scenario (section by section, the file's keys win), and
:func:`area_sites` turns the area's buildings into the scenario's sites:

* one building per ``"building"`` feature, in file order, with its id; its
  plot (``plot_ring_m``, ``plot_m`` its bounding box) when a ``"plot"``
  feature names it (none: the permit authority may site it anywhere in the
  aquifer);
* an existing doublet (``warm_xy_m``, ``cold_xy_m``) from its two ``"well"``
  features, pumping from period 0, with their permitted volumes;
* its demand scale ``annual_heat_gj / demand.annual_heat_gj`` when the
  feature gives ``annual_heat_gj`` (the standard-profile model), else drawn
  from the seed as on the plot grid; its reference year's cooling when it
  gives ``annual_cool_gj`` (the standard-profile model; else the building
  type's ``cooling_ratio`` times its heat);
* the aquifer's size from the area (its polygon with ``buildings.margin_m``
  around it), its thickness and, when given, porosity, hydraulic
  conductivity and regional gradient from the ``"aquifer"`` feature; setting
  one of these in ``[aquifer]`` too is an error.
"""

from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from grid.errors import ConfigError
from grid.protocol.area import Area, load_area

#: the shipped scenario whose values a scenario on an area starts from
DEFAULT_CITY = "default"
#: [aquifer] keys the area's "aquifer" feature gives (scenario key -> feature property)
AREA_AQUIFER_KEYS = {
    "size_m": "",
    "thickness_m": "thickness_m",
    "porosity": "porosity",
    "hydraulic_conductivity_m_per_d": "conductivity_m_per_d",
    "regional_gradient": "regional_gradient",
}


@functools.cache
def _default_city() -> dict[str, Any]:
    text = (resources.files("grid.protocol") / "scenarios" / f"{DEFAULT_CITY}.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def with_default_city(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` laid over the default city when it names an area (sections merged key by key), else ``data``."""
    b = data.get("buildings")
    if not isinstance(b, dict) or not b.get("area"):
        return data
    base = _default_city()
    out: dict[str, Any] = {k: v for k, v in base.items() if not isinstance(v, dict)}
    out.pop("description", None)
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            out[key] = {**base[key], **value}
        else:
            out[key] = value
    for key, value in base.items():
        if isinstance(value, dict) and key not in out:
            out[key] = dict(value)
    # the area gives the buildings and their plots: the grid's own keys do not apply
    out["buildings"] = {k: v for k, v in out["buildings"].items() if k not in ("count", "plot_columns") or k in b}
    return out


def _require_standard_profiles(d: Any, key: str, value: float) -> None:
    """A building's own yearly figure is a size of the standard-profile model only."""
    if d.model != "standard_profiles":
        raise ConfigError(key, value, 'only with demand.model = "standard_profiles" (the default)')


def _scale(rng: np.random.Generator, heat: float | None, d: Any, label: str) -> float:
    drawn = float(rng.uniform(d.scale_min, d.scale_max))  # drawn always: one stream whatever the file gives
    if heat is None:
        return round(drawn, 4)
    _require_standard_profiles(d, f"{label}.properties.annual_heat_gj", heat)
    scale = heat / d.annual_heat_gj if d.annual_heat_gj > 0 else 0.0
    if scale > 100.0:
        raise ConfigError(
            f"{label}.properties.annual_heat_gj",
            heat,
            f"allowed range [0, {100 * d.annual_heat_gj:g}] (at most 100 x demand.annual_heat_gj)",
        )
    return round(scale, 4)


def _cooling(cool: float | None, d: Any, label: str) -> float | None:
    """A building's own yearly cooling [GJ], checked as its heat is (:func:`_scale`)."""
    if cool is None:
        return None
    _require_standard_profiles(d, f"{label}.properties.annual_cool_gj", cool)
    if not 0.0 <= cool <= 100 * d.annual_heat_gj:
        raise ConfigError(
            f"{label}.properties.annual_cool_gj",
            cool,
            f"allowed range [0, {100 * d.annual_heat_gj:g}] (at most 100 x demand.annual_heat_gj)",
        )
    return float(cool)


@dataclass(frozen=True)
class AreaLayout:
    """What a scenario takes from its area: the buildings' count, the [aquifer] values, one site per building.

    ``sites`` are the keyword arguments of :class:`grid.protocol.scenario.BuildingSite` but ``index``
    and ``seed`` (this module does not import the scenario module: it is imported by it).
    """

    area: Area
    count: int
    aquifer_update: dict[str, float]
    sites: list[dict[str, Any]]


def area_layout(
    data: dict[str, Any],
    seed: int,
    demand: Any,
    aquifer: Any,
    buildings: Any,
    base: Path,
    building_types: tuple[str, ...],
) -> AreaLayout:
    """The area of ``buildings.area`` (relative to ``base``) as the scenario's sites, count and aquifer.

    ``data``: the scenario file as written (a key it sets that the area gives too is an error);
    ``demand``, ``aquifer``, ``buildings``: its validated sections.
    """
    path = Path(buildings.area)
    if not path.is_absolute():
        path = (base / path).resolve()
    area = load_area(
        path,
        epsg=buildings.area_epsg,
        margin_m=buildings.margin_m,
        cell_size_m=aquifer.cell_size_m,
        building_types=building_types,
    )
    raw_b = data.get("buildings", {})
    count = len(area.buildings)
    if "count" in raw_b and raw_b["count"] != count:
        raise ConfigError("buildings.count", raw_b["count"], f"{count} (the area's buildings) or unset")
    raw_a = data.get("aquifer", {}) if isinstance(data.get("aquifer"), dict) else {}
    values = {
        "size_m": area.size_m,
        "thickness_m": area.thickness_m,
        "porosity": area.porosity,
        "hydraulic_conductivity_m_per_d": area.conductivity_m_per_d,
        "regional_gradient": area.regional_gradient,
    }
    update = {k: v for k, v in values.items() if v is not None}
    for k in update:
        if k in raw_a:
            what = "its extent" if k == "size_m" else f"the aquifer feature's {AREA_AQUIFER_KEYS[k]}"
            raise ConfigError(f"aquifer.{k}", raw_a[k], f"unset with buildings.area (the area gives {what})")
    wells: dict[str, dict[str, Any]] = {}
    for w in area.wells:
        wells.setdefault(w.building_id, {})[w.kind] = w
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xB10C]))
    sites = []
    for ab in area.buildings:
        ring = area.plots.get(ab.id)
        box = None
        if ring is not None:
            xs, ys = [p[0] for p in ring], [p[1] for p in ring]
            box = (min(xs), max(xs), min(ys), max(ys))
        own = wells.get(ab.id, {})
        warm, cold = own.get("warm"), own.get("cold")
        sites.append(
            dict(
                building_id=ab.id,
                warm_xy_m=warm.xy_m if warm else None,
                cold_xy_m=cold.xy_m if cold else None,
                demand_scale=_scale(rng, ab.annual_heat_gj, demand, f"buildings.area: building {ab.id!r}"),
                plot_m=box,
                plot_ring_m=ring,
                building_type=ab.type,
                existing_volume_m3=(warm.volume_m3, cold.volume_m3) if warm and cold else (0.0, 0.0),
                annual_cool_gj=_cooling(ab.annual_cool_gj, demand, f"buildings.area: building {ab.id!r}"),
            )
        )
    return AreaLayout(area, count, update, sites)
