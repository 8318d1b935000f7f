"""What the map draws from the run's scenario besides the messages: plots, spacing rings, labels.

Read from the ``scenario.json`` the launcher writes beside a run's files;
a missing or unreadable file leaves the map without plots and rings.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from grid import physics

log = logging.getLogger(__name__)


def _scenario_json(folder: Any) -> dict[str, Any] | None:
    """``folder/scenario.json`` (written by the launcher) as a dict, or None when missing or unreadable."""
    path = Path(folder) / "scenario.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        log.warning("cannot read %s (%s): no building plots or spacing rings on the map", path, exc)
        return None
    return data if isinstance(data, dict) else None


@dataclass(frozen=True)
class RunLayout:
    """What the map draws from the run's scenario besides the messages.

    ``spacing_factor`` (d) and ``same_kind_factor`` (d_same) are the permit
    authority's spacing policy (``buildings`` section): a new well must be at
    least d·R_th from every well of the opposite kind and d_same·R_th from
    every well of its own kind of another doublet. ``design_radius_m`` is the
    R_th of ``buildings.design_volume_m3``, the radius of wells whose permit
    reply was not seen (pre-placed doublets). ``plots_m`` are the buildings'
    plots (``sites[].plot_m``, layout "plots"). Unknown values (no
    ``scenario.json``) leave the map without rings and plots.
    """

    spacing_factor: float | None = None
    same_kind_factor: float | None = None
    design_radius_m: float | None = None
    plots_m: tuple[tuple[str, tuple[float, float, float, float]], ...] = ()
    #: a GeoJSON area's plot polygons (``sites[].plot_ring_m``), drawn instead of their boxes
    plot_rings_m: tuple[tuple[str, tuple[tuple[float, float], ...]], ...] = ()

    @classmethod
    def from_scenario(cls, scenario: dict[str, Any]) -> RunLayout:
        """From a scenario as ``Scenario.to_dict()`` writes it; missing or bad parts are left unknown."""

        def num(section: Any, name: str) -> float | None:
            try:
                value = float(section[name])
            except (KeyError, TypeError, ValueError):
                return None
            return value if np.isfinite(value) else None

        b = scenario.get("buildings") if isinstance(scenario.get("buildings"), dict) else {}
        a = scenario.get("aquifer") if isinstance(scenario.get("aquifer"), dict) else {}
        d, d_same = num(b, "spacing_factor"), num(b, "same_kind_factor")
        radius = None
        volume, thickness = num(b, "design_volume_m3"), num(a, "thickness_m")
        porosity, rho_s, c_s = (
            num(a, k) for k in ("porosity", "solid_density_kg_per_m3", "solid_heat_capacity_j_per_kg_k")
        )
        if (
            volume is not None
            and thickness is not None
            and porosity is not None
            and rho_s is not None
            and c_s is not None
            and thickness > 0
        ):
            c_aq = physics.aquifer_heat_capacity_j_per_m3_k(porosity, rho_s, c_s)
            if c_aq > 0:
                radius = physics.thermal_radius_m(volume, thickness, c_aq)
        plots, rings = [], []
        for site in scenario.get("sites") or []:
            box = site.get("plot_m") if isinstance(site, dict) else None
            if box is None:
                continue
            try:
                x0, x1, y0, y1 = (float(v) for v in box)
            except (TypeError, ValueError):
                continue
            plots.append((str(site.get("building_id", "")), (x0, x1, y0, y1)))
            try:
                ring = tuple((float(x), float(y)) for x, y in site.get("plot_ring_m") or ())
            except (TypeError, ValueError):
                ring = ()
            if len(ring) >= 3:
                rings.append((str(site.get("building_id", "")), ring))
        return cls(
            spacing_factor=d if d is not None and d > 0 else None,
            same_kind_factor=d_same if d_same is not None and d_same > 0 else None,
            design_radius_m=radius or None,
            plots_m=tuple(plots),
            plot_rings_m=tuple(rings),
        )

    @classmethod
    def from_run_dir(cls, folder: Any) -> RunLayout:
        """From ``folder/scenario.json`` if present and readable, else unknown (no rings, no plots)."""
        data = _scenario_json(folder)
        return cls() if data is None else cls.from_scenario(data)


def building_mode(s_h: int, s_n: int) -> str:
    """The ATES mode name of the binaries (docs/coordination.md): heating, cooling or storing."""
    if s_h:
        return "heating"
    if s_n:
        return "cooling"
    return "storing"


def well_label(building_id: str, well_id: str) -> str:
    return well_id if well_id.startswith(building_id) else f"{building_id} {well_id}"
