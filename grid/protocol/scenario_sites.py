"""Where a scenario's buildings stand: :class:`BuildingSite`, and the placement of their doublets
or plots from the scenario's seed (random under the spacing policy, explicit, or a grid of plots).
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass

import numpy as np

from grid import physics, siting
from grid.errors import ConfigError, require_range
from grid.protocol.area import point_in_ring

if typing.TYPE_CHECKING:
    pass
from grid.protocol.scenario_sections import (
    AQUIFER_SIZE_M,
    AquiferSection,
    BuildingsSection,
    DemandSection,
    SiteSpec,
)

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
        return point_in_ring(xy, self.plot_ring_m)

    @property
    def warm_well_id(self) -> str:
        return f"{self.building_id}-warm"

    @property
    def cold_well_id(self) -> str:
        return f"{self.building_id}-cold"


def building_id(index: int, count: int) -> str:
    width = max(2, len(str(count)))
    return f"b{index + 1:0{width}d}"


# --------------------------------------------------------------------------- sites


def place_sites(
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
    check_spacing(sites, a.cell_size_m)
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
                seed=building_seed(seed, i),
                plot_m=plot,
            )
        )
    return sites


def building_seed(seed: int, index: int) -> int:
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
        seed=building_seed(seed, i),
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
                seed=building_seed(seed, i),
            )
        )
    return sites


def check_spacing(sites: list[BuildingSite], cell: float) -> None:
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
