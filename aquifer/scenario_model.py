"""The scenario's stepping model: its aquifer, its wells and the split of its field by source.

:func:`make_model` builds the model the aquifer service steps (the embedded
backend, or MODFLOW 6 through FloPy when ``aquifer.backend = "mf6"``; flopy is
imported only then), with every pre-placed well of the scenario. The field is
carried split by source group (:func:`source_group`: a building and the kind of
its injecting well), which :func:`field_disturbance_k` reads back as the
simulated disturbance at each well from other buildings' opposite wells.
"""

from __future__ import annotations

import inspect
from typing import Any

from aquifer.embedded import EmbeddedAquifer
from aquifer.model import AquiferSpec, BoundarySpec, Well, box_aquifer
from grid.protocol.scenario import Scenario


def scenario_wells(sc: Scenario) -> list[Well]:
    """The warm and cold well of every pre-placed doublet (a building on a plot has none yet)."""
    wells = []
    for s in sc.sites:
        if s.warm_xy_m is None or s.cold_xy_m is None:  # not pre-placed
            continue
        wells.append(Well(s.warm_well_id, s.building_id, s.warm_xy_m[0], s.warm_xy_m[1], kind="warm"))
        wells.append(Well(s.cold_well_id, s.building_id, s.cold_xy_m[0], s.cold_xy_m[1], kind="cold"))
    return wells


def scenario_spec(sc: Scenario) -> AquiferSpec:
    """The scenario's :class:`aquifer.model.AquiferSpec` (wells included)."""
    a = sc.aquifer
    return box_aquifer(
        a.size_m,  # sized to the city (the paper's 1000 m by default)
        a.cell_size_m,
        name="paper2016" if a.size_m == 1000.0 else f"city_{a.size_m:.0f}m",
        wells=tuple(scenario_wells(sc)),
        ambient_temp_c=a.ambient_temp_c,
        layer_thickness_m=(a.thickness_m,),
        porosity=a.porosity,
        hydraulic_conductivity_m_per_d=a.hydraulic_conductivity_m_per_d,
        solid_density_kg_per_m3=a.solid_density_kg_per_m3,
        solid_heat_capacity_j_per_kg_k=a.solid_heat_capacity_j_per_kg_k,
        boundary=BoundarySpec(regional_gradient=a.regional_gradient),
    )


def make_model(sc: Scenario) -> Any:
    """The stepping model of the scenario's backend (an :class:`EmbeddedAquifer` or an ``Mf6Aquifer``)."""
    spec = scenario_spec(sc)
    # the field split by source (building and kind of the injecting well): the simulated
    # disturbance at a well from other buildings' opposite wells and the field's forecast
    # (docs/coordination.md)
    groups = {w.well_id: source_group(w.building_id, w.kind) for w in spec.wells}
    if sc.aquifer.backend == "mf6":
        from aquifer.mf6_live import Mf6Aquifer  # lazy: flopy and libmf6 only here

        # MODFLOW 6 TDIS needs the number and length of the periods up front; the split by
        # source is carried by a shadow embedded model on the whole grid (aquifer.shadow)
        return Mf6Aquifer(spec, sc.periods, period_h=sc.period_h, attribution=groups)

    # with a thermal reach each group's part is carried only on a window around its wells
    reach = sc.aquifer.interaction_reach_factor * sc.design_radius_m
    return EmbeddedAquifer(spec, attribution=groups, attribution_reach_m=reach if reach > 0 else None)


def source_group(building_id: str, kind: str) -> str:
    """The attribution group of a building's wells of one kind (``<building>:<kind>``)."""
    return f"{building_id}:{kind}"


def field_disturbance_k(model: Any) -> dict[str, float] | None:
    """Simulated |ΔT| at each well from other buildings' wells of the opposite kind [K].

    From the model's source-attributed field (:meth:`EmbeddedAquifer.attributed_delta_t_k`);
    None for a model without attribution.
    """
    if not hasattr(model, "attributed_delta_t_k"):
        return None
    out = {}
    for w in model.wells:
        parts = model.attributed_delta_t_k(w.well_id)
        if not parts:
            return None
        opposite = "cold" if w.kind == "warm" else "warm"
        out[w.well_id] = abs(
            sum(
                v for g, v in parts.items() if g.endswith(":" + opposite) and g != source_group(w.building_id, opposite)
            )
        )
    return out


def takes_group(model: Any) -> bool:
    """Does the model's add_well take an attribution group (both stepping backends do)?"""
    return "group" in inspect.signature(model.add_well).parameters
