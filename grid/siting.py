"""The spacing rule for ATES wells, in one place: the scenario's random well placement
(:func:`grid.protocol.scenario.parse_scenario`, ``buildings.layout = "random"``) and the permit
authority (:mod:`coordinator.permits`) both judge sites with it.

The rule (the Dutch guideline, the paper's Section 3 policy; ``d = buildings.spacing_factor``,
``d_same = buildings.same_kind_factor``):

* two wells of opposite temperature are at least ``d R̄`` apart, two of the same temperature at
  least ``d_same R̄``, R̄ being the mean of the two wells' design thermal radii
  (:func:`required_distance_m`); a doublet's own warm and cold wells count as opposite;
* a site is drawn as a warm well and its cold well ``d R`` to :data:`PAIR_SPREAD` ``d R`` from it
  in a random direction (:func:`cold_wells_xy`), so the own pair keeps the rule by construction
  before the coordinates are rounded; :func:`check_site` checks it again after rounding.

Where the two users differ, and why it does not change what either decides:

* placement states every radius as the design radius, the permits the radius of each well's own
  design volume: with equal radii R̄ = R exactly (``0.5 * (R + R)``);
* placement checks same-kind wells of *other* buildings only, the permits every other well: a
  placed building has one doublet, so the other wells are other buildings';
* placement draws its candidates in batches of (x, y) pairs, the permits K sites inside a plot,
  each seeded its own way: the draws stay where they are (another order of draws is another
  city), only the rule moved here.

Pure functions on coordinates [m]; no state, nothing above :mod:`numpy` imported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: the cold well of a drawn doublet is spacing_factor R to this many times spacing_factor R from its warm well
PAIR_SPREAD = 1.5


@dataclass(frozen=True)
class PlacedWell:
    """A permitted (or pre-placed) well: the wells :func:`check_site` judges a new doublet against."""

    well_id: str
    building_id: str
    kind: str
    x_m: float
    y_m: float
    #: design thermal radius [m]
    radius_m: float = 0.0
    #: first period the well pumps
    active_from: int = 0
    #: the yearly volume its permit grants [m³ per storage year] (the volume of ``radius_m``)
    volume_m3: float = 0.0
    #: what its doublet is expected to move in the storage / recovery season [m³]; None: ``volume_m3``
    storage_volume_m3: float | None = None
    recovery_volume_m3: float | None = None


def required_distance_m(
    same_kind: bool, radius_a_m: float, radius_b_m: float, spacing_factor: float, same_kind_factor: float
) -> float:
    """The least distance between two wells [m]: ``d R̄`` (opposite kinds) or ``d_same R̄`` (same
    kind), R̄ = the mean of their design thermal radii."""
    factor = same_kind_factor if same_kind else spacing_factor
    return factor * (0.5 * (radius_a_m + radius_b_m))


def cold_wells_xy(warm_xy_m: np.ndarray, angle_rad: np.ndarray, distance_m: np.ndarray) -> np.ndarray:
    """(n, 2) cold wells ``distance_m`` from the (n, 2) warm wells in the directions ``angle_rad``."""
    w = np.asarray(warm_xy_m, dtype=float)
    cold: np.ndarray = w + np.asarray(distance_m, dtype=float)[:, None] * np.stack(
        [np.cos(angle_rad), np.sin(angle_rad)], axis=1
    )
    return cold


def clear_of(xy_m: np.ndarray, others_xy_m: Sequence[np.ndarray] | np.ndarray, need_m: float) -> np.ndarray:
    """(n,) True where a candidate well of ``xy_m`` (n, 2) is at least ``need_m`` from every well of
    ``others_xy_m`` (m, 2) (all True without others): the rule for one kind of pair and one radius."""
    own = np.asarray(xy_m, dtype=float)
    if len(others_xy_m) == 0:
        return np.ones(own.shape[0], dtype=bool)
    o = np.asarray(others_xy_m, dtype=float)
    dmin = np.min(np.hypot(own[:, None, 0] - o[None, :, 0], own[:, None, 1] - o[None, :, 1]), axis=1)
    ok: np.ndarray = dmin >= need_m
    return ok


def check_site(
    existing: Sequence[PlacedWell],
    warm_xy_m: tuple[float, float],
    cold_xy_m: tuple[float, float],
    radius_m: float,
    spacing_factor: float,
    same_kind_factor: float,
) -> tuple[bool, str]:
    """(ok, reason) for a new doublet of design radius ``radius_m`` among ``existing`` wells.

    The doublet's own warm-cold pair counts as opposite (R̄ = ``radius_m``); the reason names the
    first pair found too close (the own pair first, then the wells in order, warm before cold).
    """
    own = math.dist(warm_xy_m, cold_xy_m)
    need_own = required_distance_m(False, radius_m, radius_m, spacing_factor, same_kind_factor)
    if own < need_own:
        return False, (
            f"own warm and cold wells {own:.0f} m apart, policy needs {need_own:.0f} m ({spacing_factor:g} R_th)"
        )
    for w in existing:
        for kind, xy in (("warm", warm_xy_m), ("cold", cold_xy_m)):
            same = kind == w.kind
            need = required_distance_m(same, radius_m, w.radius_m, spacing_factor, same_kind_factor)
            dist = math.dist(xy, (w.x_m, w.y_m))
            if dist < need:
                factor = same_kind_factor if same else spacing_factor
                return False, (
                    f"{kind} well {dist:.0f} m from {w.kind} well {w.well_id}, policy needs "
                    f"{need:.0f} m ({factor:g} R_th)"
                )
    return True, ""


def inside(xy_m: tuple[float, float], box_m: tuple[float, float, float, float]) -> bool:
    """Is a point inside (or on the edge of) the box (x0, x1, y0, y1)?"""
    return box_m[0] <= xy_m[0] <= box_m[1] and box_m[2] <= xy_m[1] <= box_m[3]


__all__ = ["PAIR_SPREAD", "PlacedWell", "required_distance_m", "cold_wells_xy", "clear_of", "check_site", "inside"]
