"""The coordinator as permit authority for new wells (paper Section 3 spacing policy).

A building asks for a doublet (``PermitRequest`` on ``permits/<id>/request``)
with its warm and cold positions and the thermal radius it expects; the
coordinator grants it (``PermitReply`` on ``permits/<id>/reply``) only if

* both wells lie inside the aquifer with the scenario's margin,
* its own warm and cold wells are at least ``d * R_th`` apart, and
* every well of the opposite temperature of *other* buildings is at least
  ``d * R_th`` away, where ``d`` is the scenario's ``buildings.spacing_factor``
  and ``R_th`` the larger of the requested radius and the scenario's design
  radius (the policy is stated in multiples of the wells' thermal radius).

Granted wells join the set the next requests are checked against. The
scenario's pre-placed doublets are in the set from the start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from grid import messages as m
from grid.scenario import AQUIFER_SIZE_M, Scenario


@dataclass(frozen=True)
class PlacedWell:
    well_id: str
    building_id: str
    kind: str
    x_m: float
    y_m: float


def check_permit(existing: list[PlacedWell], building_id: str, warm_xy_m: tuple[float, float],
                 cold_xy_m: tuple[float, float], radius_m: float, spacing_factor: float,
                 margin_m: float) -> tuple[bool, str]:
    """(granted, reason) for a doublet under the spacing policy (pure function)."""
    lo, hi = margin_m, AQUIFER_SIZE_M - margin_m
    for kind, (x, y) in (("warm", warm_xy_m), ("cold", cold_xy_m)):
        if not (lo <= x <= hi and lo <= y <= hi):
            return False, f"{kind} well ({x:.0f}, {y:.0f}) m is outside [{lo:g}, {hi:g}] m"
    need = spacing_factor * radius_m
    own = math.dist(warm_xy_m, cold_xy_m)
    if own < need:
        return False, f"own warm and cold wells {own:.0f} m apart, policy needs {need:.0f} m"
    for w in existing:
        if w.building_id == building_id:
            continue
        mine = cold_xy_m if w.kind == "warm" else warm_xy_m
        dist = math.dist(mine, (w.x_m, w.y_m))
        if dist < need:
            other = "cold" if w.kind == "warm" else "warm"
            return False, (f"{other} well {dist:.0f} m from {w.kind} well {w.well_id}, "
                           f"policy needs {need:.0f} m ({spacing_factor:g} R_th)")
    return True, ""


@dataclass
class PermitAuthority:
    scenario: Scenario
    wells: list[PlacedWell] = field(default_factory=list)
    granted: int = 0
    refused: int = 0

    def __post_init__(self) -> None:
        if not self.wells:
            for s in self.scenario.sites:
                self.wells.append(PlacedWell(s.warm_well_id, s.building_id, "warm", *s.warm_xy_m))
                self.wells.append(PlacedWell(s.cold_well_id, s.building_id, "cold", *s.cold_xy_m))

    def decide(self, req: m.PermitRequest, envelope: dict) -> m.PermitReply:
        b = self.scenario.buildings
        radius = max(req.thermal_radius_m, self.scenario.design_radius_m)
        ok, reason = check_permit(self.wells, req.agent_id, req.warm_xy_m, req.cold_xy_m, radius,
                                  b.spacing_factor, b.margin_m)
        if ok:
            n = sum(1 for w in self.wells if w.building_id == req.agent_id) // 2
            suffix = "" if n == 0 else f"-{n + 1}"
            self.wells.append(PlacedWell(f"{req.agent_id}{suffix}-warm", req.agent_id, "warm", *req.warm_xy_m))
            self.wells.append(PlacedWell(f"{req.agent_id}{suffix}-cold", req.agent_id, "cold", *req.cold_xy_m))
            self.granted += 1
        else:
            self.refused += 1
        return m.PermitReply(**envelope, agent_id=req.agent_id, granted=ok, reason=reason[:256])
