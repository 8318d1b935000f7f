"""Areas as GeoJSON: a planner's own layout of buildings, plots, existing wells and the aquifer.

``buildings.area = "PATH.geojson"`` in a scenario reads a GeoJSON
FeatureCollection in a projected CRS in metres (the EPSG code in the file's
``crs`` member, or ``buildings.area_epsg``). Features are told apart by
``properties.role``:

* ``"building"``: Polygon (its footprint) or Point. Required ``id``;
  optional ``type`` (a standard-profile building type), ``annual_heat_gj``,
  ``annual_cool_gj``, ``name``;
* ``"plot"``: Polygon with ``building_id``: where that building may drill
  (permit sites are drawn inside the polygon);
* ``"well"``: Point with ``id``, ``building_id``, ``kind`` (``"warm"`` or
  ``"cold"``) and ``volume_m3``: an existing well, pumping from period 0
  (a building has at most one existing doublet: one warm and one cold well);
* ``"aquifer"``: Polygon, exactly one: the model's extent, with
  ``thickness_m`` and optionally ``porosity``, ``conductivity_m_per_d`` and
  ``regional_gradient``.

The model's square grid covers the aquifer polygon with ``margin_m`` on each
side; model coordinates are the area's coordinates minus :attr:`Area.origin`
(``to_area`` goes back). Every error is a :class:`grid.errors.ConfigError`
naming the feature's index and id and the property (``features[3] (id
"b07").properties.annual_heat_gj``).

Geometry is checked with shapely (imported only when an area is loaded); the
plot test the permit authority makes during a run (:func:`point_in_ring`) is
plain Python.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from grid.errors import ConfigError

ROLES = ("building", "plot", "well", "aquifer")
WELL_KINDS = ("warm", "cold")
#: EPSG codes of common geographic (degree) CRSs, refused: the model needs metres
GEOGRAPHIC_EPSG = frozenset({4326, 4258, 4269, 4230, 4289, 4171, 4617, 4283, 4167, 4979, 4937, 4312, 4314})
#: the id rule of scenario building ids (letters, digits, '_', '.', '-'; 1-40 characters)
_ID = re.compile(r"^[\w.\-]{1,40}$")

Ring = tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class AreaBuilding:
    id: str
    name: str
    type: str
    annual_heat_gj: float | None
    annual_cool_gj: float | None
    #: a point inside the footprint (model coordinates) and the footprint's ring (empty for a Point)
    xy_m: tuple[float, float]
    footprint_m: Ring


@dataclass(frozen=True)
class AreaWell:
    id: str
    building_id: str
    kind: str
    xy_m: tuple[float, float]
    volume_m3: float


@dataclass(frozen=True)
class Area:
    """A loaded, validated area in model coordinates (``origin`` is the model's (0, 0) in the area's CRS)."""

    path: str
    epsg: int
    origin: tuple[float, float]
    size_m: float
    aquifer_m: Ring
    thickness_m: float
    porosity: float | None
    conductivity_m_per_d: float | None
    regional_gradient: float | None
    buildings: tuple[AreaBuilding, ...]
    #: building id -> its plot's ring
    plots: dict[str, Ring]
    wells: tuple[AreaWell, ...]

    def to_area(self, xy: tuple[float, float] | list[float]) -> tuple[float, float]:
        """A model point in the area's own coordinates."""
        return (float(xy[0]) + self.origin[0], float(xy[1]) + self.origin[1])

    def to_dict(self) -> dict[str, Any]:
        """The area as the run's ``scenario.json`` holds it (model coordinates; ``origin`` converts)."""
        return {
            "path": self.path,
            "epsg": self.epsg,
            "origin": list(self.origin),
            "size_m": self.size_m,
            "aquifer_m": [list(p) for p in self.aquifer_m],
            "thickness_m": self.thickness_m,
            "porosity": self.porosity,
            "conductivity_m_per_d": self.conductivity_m_per_d,
            "regional_gradient": self.regional_gradient,
            "buildings": [
                {
                    "id": b.id,
                    "name": b.name,
                    "type": b.type,
                    "annual_heat_gj": b.annual_heat_gj,
                    "annual_cool_gj": b.annual_cool_gj,
                    "xy_m": list(b.xy_m),
                    "footprint_m": [list(p) for p in b.footprint_m],
                }
                for b in self.buildings
            ],
            "plots": {k: [list(p) for p in v] for k, v in self.plots.items()},
            "wells": [
                {
                    "id": w.id,
                    "building_id": w.building_id,
                    "kind": w.kind,
                    "xy_m": list(w.xy_m),
                    "volume_m3": w.volume_m3,
                }
                for w in self.wells
            ],
        }


def point_in_ring(xy: tuple[float, float], ring: Ring) -> bool:
    """Whether ``xy`` lies inside the closed ring (even-odd rule; a point on an edge counts as inside)."""
    x, y = xy
    inside = False
    n = len(ring)
    for i in range(n):
        (x1, y1), (x2, y2) = ring[i], ring[(i + 1) % n]
        # on the edge
        cross = (x2 - x1) * (y - y1) - (y2 - y1) * (x - x1)
        if abs(cross) <= 1e-9 * max(1.0, abs(x2 - x1) + abs(y2 - y1)) and (
            min(x1, x2) - 1e-9 <= x <= max(x1, x2) + 1e-9 and min(y1, y2) - 1e-9 <= y <= max(y1, y2) + 1e-9
        ):
            return True
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


# --------------------------------------------------------------------------- reading


def _epsg_of(doc: dict[str, Any], key: str, epsg_key: int) -> int:
    """The EPSG code of the file's ``crs`` member, else of the scenario key; a geographic CRS is an error."""
    crs = doc.get("crs")
    code: int | None = None
    if crs is not None:
        name = crs.get("properties", {}).get("name") if isinstance(crs, dict) else None
        match = re.search(r"EPSG:{1,2}(\d+)$", str(name or ""))
        if not match:
            raise ConfigError(
                f"{key}: crs", crs, 'a named CRS, e.g. {"type": "name", "properties": {"name": "EPSG:28992"}}'
            )
        code = int(match.group(1))
        if epsg_key and epsg_key != code:
            raise ConfigError("buildings.area_epsg", epsg_key, f"the file's crs EPSG:{code}, or unset")
    elif epsg_key:
        code = epsg_key
    if code is None:
        raise ConfigError(
            f"{key}: crs",
            None,
            "a projected CRS in metres: the file's crs member or buildings.area_epsg (e.g. 28992, the Dutch RD New)",
        )
    if code in GEOGRAPHIC_EPSG:
        raise ConfigError(
            f"{key}: crs",
            f"EPSG:{code}",
            "a projected CRS in metres (EPSG:4326 and other geographic CRSs are in degrees; reproject the file, "
            "e.g. to EPSG:28992 in the Netherlands)",
        )
    return code


class _Feature:
    """One feature's key for errors and typed access to its properties."""

    def __init__(self, key: str, index: int, feature: Any) -> None:
        self.index = index
        if not isinstance(feature, dict):
            raise ConfigError(f"{key}: features[{index}]", type(feature).__name__, "a GeoJSON Feature object")
        props = feature.get("properties")
        self.props: dict[str, Any] = props if isinstance(props, dict) else {}
        fid = self.props.get("id")
        self.label = f"{key}: features[{index}]" + (f" (id {fid!r})" if fid is not None else "")
        geometry = feature.get("geometry")
        if not isinstance(geometry, dict):
            raise ConfigError(f"{self.label}.geometry", geometry, "a GeoJSON geometry object")
        self.geometry: dict[str, Any] = geometry

    def err(self, prop: str, value: Any, allowed: str) -> ConfigError:
        return ConfigError(f"{self.label}.{prop}", value, allowed)

    def text(self, prop: str, required: bool = False, ident: bool = False) -> str:
        value = self.props.get(prop)
        if value is None:
            if required:
                raise self.err(f"properties.{prop}", None, "required" + (" (an id)" if ident else " (a string)"))
            return ""
        if not isinstance(value, str):
            raise self.err(f"properties.{prop}", value, "a string")
        if ident and not _ID.match(value):
            raise self.err(f"properties.{prop}", value, "1-40 letters, digits, '_', '.', '-'")
        return value

    def number(
        self, prop: str, low: float, high: float, required: bool = False, low_open: bool = False
    ) -> float | None:
        value = self.props.get(prop)
        if value is None:
            if required:
                raise self.err(f"properties.{prop}", None, f"required, a number in [{low:g}, {high:g}]")
            return None
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        if not ok or not ((low < value) if low_open else (low <= value)) or value > high:
            left = "(" if low_open else "["
            raise self.err(f"properties.{prop}", value, f"allowed range {left}{low:g}, {high:g}]")
        return float(value)

    def shape(self, kinds: tuple[str, ...]) -> Any:
        import shapely.geometry

        gtype = self.geometry.get("type")
        if gtype not in kinds:
            raise self.err("geometry.type", gtype, " or ".join(kinds))
        try:
            geom = shapely.geometry.shape(self.geometry)
        except Exception as exc:  # noqa: BLE001 - shapely raises several types for a malformed geometry
            raise self.err("geometry.coordinates", "malformed", f"valid {gtype} coordinates ({exc})") from None
        if geom.is_empty:
            raise self.err("geometry.coordinates", "empty", f"a non-empty {gtype}")
        if gtype == "Polygon" and (not geom.is_valid or geom.area <= 0.0):
            from shapely.validation import explain_validity

            raise self.err("geometry.coordinates", "invalid polygon", f"a simple polygon ({explain_validity(geom)})")
        return geom


def _ring(geom: Any, origin: tuple[float, float]) -> Ring:
    coords = list(geom.exterior.coords)[:-1]
    return tuple((round(x - origin[0], 3), round(y - origin[1], 3)) for x, y in coords)


#: the geometry types each role's features may have
_ROLE_SHAPES = {
    "building": ("Polygon", "Point"),
    "plot": ("Polygon",),
    "well": ("Point",),
    "aquifer": ("Polygon",),
}


def _features_by_role(path: Path, key: str, epsg: int) -> tuple[int, dict[str, list[tuple[_Feature, Any]]]]:
    """The file's EPSG code and its features, with their shapes, by role."""
    if not path.is_file():
        raise ConfigError(key, str(path), "an existing GeoJSON file (relative to the scenario file's folder)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(key, str(path), f"valid JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise ConfigError(f"{key}: type", doc.get("type") if isinstance(doc, dict) else doc, "FeatureCollection")
    code = _epsg_of(doc, key, epsg)
    features = doc.get("features")
    if not isinstance(features, list) or not features:
        raise ConfigError(f"{key}: features", features, "a non-empty list of Features")
    by_role: dict[str, list[tuple[_Feature, Any]]] = {r: [] for r in ROLES}
    for i, raw in enumerate(features):
        f = _Feature(key, i, raw)
        role = f.props.get("role")
        if role not in ROLES:
            raise f.err("properties.role", role, "one of " + ", ".join(f'"{r}"' for r in ROLES))
        by_role[role].append((f, f.shape(_ROLE_SHAPES[role])))
    if len(by_role["aquifer"]) != 1:
        raise ConfigError(
            f"{key}: aquifer", f"{len(by_role['aquifer'])} features", 'exactly one feature with role "aquifer"'
        )
    return code, by_role


def _extent(
    fa: _Feature, aquifer: Any, code: int, margin_m: float, cell_size_m: float
) -> tuple[tuple[int, int], float]:
    """The model's origin (the aquifer's south-west corner less the margin) and its size [m]."""
    x0, y0, x1, y1 = aquifer.bounds
    if max(x1 - x0, y1 - y0) < 10.0 and -180 <= x0 and x1 <= 180 and -90 <= y0 and y1 <= 90:
        raise fa.err(
            "geometry.coordinates",
            [round(v, 6) for v in aquifer.bounds],
            f"metres of a projected CRS (the extent looks like degrees although the crs says EPSG:{code})",
        )
    origin = (math.floor(x0 - margin_m), math.floor(y0 - margin_m))
    span = max(x1 - origin[0], y1 - origin[1]) + margin_m
    size = max(100.0, math.ceil(span / cell_size_m) * cell_size_m)
    if size > 20_000.0:
        raise fa.err("geometry.coordinates", f"{span:.0f} m across", "at most 20000 m across (aquifer.size_m)")
    return origin, size


def _inside_aquifer(aquifer: Any, f: _Feature, geom: Any, what: str) -> None:
    if not aquifer.covers(geom):
        raise f.err("geometry", what, 'inside the aquifer polygon (the feature with role "aquifer")')


def _buildings(
    key: str, features: list[tuple[_Feature, Any]], origin: tuple[int, int], building_types: tuple[str, ...]
) -> tuple[list[AreaBuilding], dict[str, int]]:
    """The buildings, and each id's feature index."""
    buildings: list[AreaBuilding] = []
    seen: dict[str, int] = {}
    for f, geom in features:
        bid = f.text("id", required=True, ident=True)
        if bid in seen:
            raise f.err("properties.id", bid, f"unique (features[{seen[bid]}] has it too)")
        seen[bid] = f.index
        btype = f.text("type")
        if btype and building_types and btype not in building_types:
            raise f.err("properties.type", btype, "one of " + ", ".join(building_types))
        heat = f.number("annual_heat_gj", 0.0, 1e7)
        cool = f.number("annual_cool_gj", 0.0, 1e7)
        pt = geom if geom.geom_type == "Point" else geom.representative_point()
        footprint = _ring(geom, origin) if geom.geom_type == "Polygon" else ()
        buildings.append(
            AreaBuilding(
                bid,
                f.text("name"),
                btype,
                heat,
                cool,
                (round(pt.x - origin[0], 3), round(pt.y - origin[1], 3)),
                footprint,
            )
        )
    if not buildings:
        raise ConfigError(f"{key}: buildings", "0 features", 'at least one feature with role "building"')
    if len(buildings) > 200:
        raise ConfigError(f"{key}: buildings", f"{len(buildings)} features", "at most 200 (buildings.count)")
    return buildings, seen


def _plots(
    features: list[tuple[_Feature, Any]], seen: dict[str, int], aquifer: Any, origin: tuple[int, int]
) -> dict[str, Ring]:
    """Each building's plot (at most one)."""
    plots: dict[str, Ring] = {}
    for f, geom in features:
        bid = f.text("building_id", required=True)
        if bid not in seen:
            raise f.err("properties.building_id", bid, 'the id of a feature with role "building"')
        if bid in plots:
            raise f.err("properties.building_id", bid, "one plot per building (this building has one already)")
        _inside_aquifer(aquifer, f, geom, "the plot")
        plots[bid] = _ring(geom, origin)
    return plots


def _wells(
    features: list[tuple[_Feature, Any]], seen: dict[str, int], aquifer: Any, origin: tuple[int, int]
) -> list[AreaWell]:
    """The existing wells, a warm and a cold one per building that has any."""
    wells: list[AreaWell] = []
    well_ids: set[str] = set()
    per_building: dict[str, dict[str, _Feature]] = {}
    for f, geom in features:
        wid = f.text("id", required=True, ident=True)
        if wid in well_ids:
            raise f.err("properties.id", wid, "unique among the wells")
        well_ids.add(wid)
        bid = f.text("building_id", required=True)
        if bid not in seen:
            raise f.err("properties.building_id", bid, 'the id of a feature with role "building"')
        kind = f.text("kind", required=True)
        if kind not in WELL_KINDS:
            raise f.err("properties.kind", kind, '"warm" or "cold"')
        volume = f.number("volume_m3", 0.0, 1e8, required=True, low_open=True)
        assert volume is not None
        _inside_aquifer(aquifer, f, geom, f"({geom.x:.1f}, {geom.y:.1f})")
        own = per_building.setdefault(bid, {})
        if kind in own:
            raise f.err(
                "properties.kind",
                kind,
                f"one {kind} well per building (features[{own[kind].index}] is {bid}'s {kind} well already)",
            )
        own[kind] = f
        wells.append(AreaWell(wid, bid, kind, (round(geom.x - origin[0], 3), round(geom.y - origin[1], 3)), volume))
    for bid, own in per_building.items():
        if len(own) != 2:
            (f,) = own.values()
            missing = "cold" if "warm" in own else "warm"
            raise f.err("properties.building_id", bid, f"a doublet: building {bid} also needs a {missing} well")
    return wells


def load_area(
    path: Path,
    *,
    key: str = "buildings.area",
    epsg: int = 0,
    margin_m: float,
    cell_size_m: float,
    building_types: tuple[str, ...] = (),
) -> Area:
    """Read and validate the GeoJSON area at ``path`` (see the module doc)."""
    code, by_role = _features_by_role(path, key, epsg)
    fa, aquifer = by_role["aquifer"][0]
    thickness = fa.number("thickness_m", 1.0, 500.0, required=True)
    porosity = fa.number("porosity", 0.01, 0.9)
    conductivity = fa.number("conductivity_m_per_d", 0.0, 1e4, low_open=True)
    gradient = fa.number("regional_gradient", 0.0, 0.1)
    origin, size = _extent(fa, aquifer, code, margin_m, cell_size_m)
    buildings, seen = _buildings(key, by_role["building"], origin, building_types)
    plots = _plots(by_role["plot"], seen, aquifer, origin)
    wells = _wells(by_role["well"], seen, aquifer, origin)
    return Area(
        path=str(path),
        epsg=code,
        origin=(float(origin[0]), float(origin[1])),
        size_m=float(size),
        aquifer_m=_ring(aquifer, origin),
        thickness_m=float(thickness) if thickness is not None else 0.0,
        porosity=porosity,
        conductivity_m_per_d=conductivity,
        regional_gradient=gradient,
        buildings=tuple(buildings),
        plots=plots,
        wells=tuple(wells),
    )
