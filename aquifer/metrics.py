"""Thermal metrics of ATES wells: pure functions on arrays.

* R_th from a stored volume, sqrt(c_w V / (c_aq pi L)) (Bloemendal et al.), is
  :func:`grid.physics.thermal_radius_m`.
* :func:`thermal_radius_from_field` — radius of the area around a well whose
  ΔT reaches half the well's mean injection ΔT, R = sqrt(A / pi).
* :func:`recovery_efficiency` — eta = sum (T_out - T_amb) V_out /
  sum (T_in - T_amb) V_in, signed (Bloemendal & Hartog, Geothermics 71, 2018), and
  its split per storage season and per year of a well's operation.
* :func:`subsurface_use_fraction` — share of aquifer cells with |ΔT| > 0.5 K.
* :func:`disturbed_volume_m3` — volume of the aquifer cells with |ΔT| > 0.5 K.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from grid.physics import SAND_AQUIFER_HEAT_CAPACITY_J_PER_M3_K, WATER_HEAT_CAPACITY_J_PER_M3_K

__all__ = [
    "thermal_radius_from_field",
    "thermal_radii_from_field",
    "thermal_energy_gj",
    "stored_volume_m3",
    "recovery_efficiency",
    "efficiency_by_season",
    "efficiency_so_far",
    "storage_cycles",
    "efficiency_by_year",
    "subsurface_use_fraction",
    "disturbed_volume_m3",
    "signed_energy_ranges",
    "system_efficiency",
    "USE_THRESHOLD_K",
]

#: |ΔT| above which a cell counts as used subsurface [K] (issue #3).
USE_THRESHOLD_K = 0.5
#: Aquifer volumetric heat capacity of the reference sand (grid.physics) [J/(m³ K)].
AQUIFER_HEAT_CAPACITY_J_PER_M3_K = SAND_AQUIFER_HEAT_CAPACITY_J_PER_M3_K


def thermal_radius_from_field(
    delta_t_k: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    well_xy: tuple[float, float],
    *,
    sign: int,
    threshold_k: float,
    others_xy: Iterable[tuple[float, float]] = (),
) -> float:
    """Radius of the thermal zone around a well measured on a ΔT map [m].

    ``delta_t_k`` is (ny, nx) on cell centres ``x_m`` (nx,), ``y_m`` (ny,).
    The zone is every cell whose ΔT has the well's sign (+1 warm, -1 cold)
    and magnitude >= ``threshold_k``, and which is closer to this well than to
    any well in ``others_xy`` (the other wells of the same kind). Returns
    sqrt(A / pi) with A the zone's area; 0 when ``threshold_k`` <= 0.
    """
    if not threshold_k > 0:
        return 0.0
    dx = float(x_m[1] - x_m[0]) if len(x_m) > 1 else 1.0
    dy = float(y_m[1] - y_m[0]) if len(y_m) > 1 else 1.0
    xx, yy = np.meshgrid(x_m, y_m)
    hot = sign * np.asarray(delta_t_k) >= threshold_k
    d2 = (xx - well_xy[0]) ** 2 + (yy - well_xy[1]) ** 2
    for ox, oy in others_xy:
        hot &= d2 <= (xx - ox) ** 2 + (yy - oy) ** 2
    return math.sqrt(float(hot.sum()) * dx * dy / math.pi)


def thermal_radii_from_field(
    delta_t_k: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    wells_xy: Sequence[tuple[float, float]],
    *,
    signs: Sequence[int],
    thresholds_k: Sequence[float],
) -> np.ndarray:
    """:func:`thermal_radius_from_field` of many wells at once [m], equal to it well by well.

    Each well's zone is taken against every other well of the same sign
    (its ``others_xy``). Only the cells that pass some well's threshold are
    looked at, and a cell is closer to well k than to every other well of its
    sign when its distance to k is at most the smallest distance to the
    others, so the cost is wells x (cells within a zone), not wells² x cells.
    """
    m = len(wells_xy)
    out = np.zeros(m)
    if m == 0:
        return out
    dx = float(x_m[1] - x_m[0]) if len(x_m) > 1 else 1.0
    dy = float(y_m[1] - y_m[0]) if len(y_m) > 1 else 1.0
    xx, yy = np.meshgrid(x_m, y_m)
    field = np.asarray(delta_t_k)
    xy = np.asarray(wells_xy, dtype=float).reshape(m, 2)
    sg = np.asarray(signs, dtype=int)
    thr = np.asarray(thresholds_k, dtype=float)
    for sign in np.unique(sg):
        kind = np.flatnonzero(sg == sign)
        live = kind[thr[kind] > 0]  # NaN thresholds compare false: radius 0, as the single-well form
        if live.size == 0:
            continue
        signed = sign * field
        cand = signed >= thr[live].min()
        cx, cy, cval = xx[cand], yy[cand], signed[cand]
        if cval.size == 0:
            continue
        # the same expression as the single-well form, so the comparisons are bit for bit its own
        d2 = (cx[None, :] - xy[kind, 0][:, None]) ** 2 + (cy[None, :] - xy[kind, 1][:, None]) ** 2
        if kind.size > 1:
            first = d2.argmin(axis=0)
            low = np.partition(d2, 1, axis=0)
            min1, min2 = low[0], low[1]
        for k in live:
            row = int(np.searchsorted(kind, k))
            hot = cval >= thr[k]
            if kind.size > 1:
                hot &= d2[row] <= np.where(first == row, min2, min1)
            out[k] = math.sqrt(float(hot.sum()) * dx * dy / math.pi)
    return out


def thermal_energy_gj(
    volume_m3: ArrayLike,
    temp_c: ArrayLike,
    ambient_temp_c: float,
    water_heat_capacity_j_per_m3_k: float = WATER_HEAT_CAPACITY_J_PER_M3_K,
) -> np.ndarray:
    """c_w V |T - T_amb| in GJ, element-wise."""
    v = np.asarray(volume_m3, dtype=float)
    t = np.asarray(temp_c, dtype=float)
    energy_gj: np.ndarray = water_heat_capacity_j_per_m3_k * v * np.abs(t - ambient_temp_c) / 1e9
    return energy_gj


def stored_volume_m3(volumes_m3: Sequence[float]) -> float:
    """Volume held by a well after a series of signed period volumes [m³].

    Injection (> 0) adds, extraction removes, and extraction from an empty
    well (for example a cold well pumping ambient water before its first
    winter) does not make the store negative.
    """
    s = 0.0
    for v in volumes_m3:
        s = max(0.0, s + float(v))
    return s


def recovery_efficiency(
    temp_out_c: ArrayLike, vol_out_m3: ArrayLike, temp_in_c: ArrayLike, vol_in_m3: ArrayLike, ambient_temp_c: float
) -> float:
    """eta = sum (T_out - T_amb) V_out / sum (T_in - T_amb) V_in, signed; nan if nothing was injected.

    Signed relative to ambient (Bloemendal & Hartog, Geothermics 71, 2018):
    for a warm well both sums are positive in normal operation; water given
    back on the wrong side of ambient (a neighbour's cold plume drawn from a
    warm well) counts negative, so interference can make eta < 0. For a cold
    well both sums are negative and eta is again positive when it works.
    """
    e_in = float(np.sum((np.asarray(temp_in_c, float) - ambient_temp_c) * np.asarray(vol_in_m3, float)))
    e_out = float(np.sum((np.asarray(temp_out_c, float) - ambient_temp_c) * np.asarray(vol_out_m3, float)))
    return e_out / e_in if abs(e_in) > 0 else math.nan


def _first_injection(vol_in_m3: np.ndarray) -> int | None:
    idx = np.flatnonzero(np.asarray(vol_in_m3) > 0)
    return int(idx[0]) if idx.size else None


def storage_cycles(vol_out_m3: ArrayLike, vol_in_m3: ArrayLike) -> list[tuple[int, int]]:
    """Period ranges [a, b) of a well's storage cycles: an injection season,
    then the extraction season after it.

    A cycle starts at the first injecting period after an extraction (idle
    periods belong to the running season); extraction before the first
    injection belongs to no cycle. Cycles without extraction yet are left
    out; the last cycle may still be being recovered.
    """
    v_out, v_in = np.asarray(vol_out_m3, float), np.asarray(vol_in_m3, float)
    start = _first_injection(v_in)
    if start is None:
        return []
    cycles: list[tuple[int, int]] = []
    k0, extracting = start, False
    for k in range(start, len(v_in)):
        if v_in[k] > 0 and extracting:
            cycles.append((k0, k))
            k0, extracting = k, False
        elif v_out[k] > 0:
            extracting = True
    if extracting:
        cycles.append((k0, len(v_in)))
    return cycles


def efficiency_by_season(
    temp_out_c: ArrayLike, vol_out_m3: ArrayLike, temp_in_c: ArrayLike, vol_in_m3: ArrayLike, ambient_temp_c: float
) -> tuple[float, ...]:
    """Recovery efficiency of each storage cycle (see :func:`storage_cycles`)."""
    t_out, v_out = np.asarray(temp_out_c, float), np.asarray(vol_out_m3, float)
    t_in, v_in = np.asarray(temp_in_c, float), np.asarray(vol_in_m3, float)
    return tuple(
        recovery_efficiency(t_out[a:b], v_out[a:b], t_in[a:b], v_in[a:b], ambient_temp_c)
        for a, b in storage_cycles(v_out, v_in)
    )


def efficiency_so_far(
    temp_out_c: ArrayLike, vol_out_m3: ArrayLike, temp_in_c: ArrayLike, vol_in_m3: ArrayLike, ambient_temp_c: float
) -> float:
    """Recovery efficiency over all storage cycles whose extraction has begun.

    An injection season not yet followed by extraction is left out, so the
    figure does not drop every time a well starts storing again; nan before
    the first extraction after an injection.
    """
    cycles = storage_cycles(vol_out_m3, vol_in_m3)
    if not cycles:
        return math.nan
    a, b = cycles[0][0], cycles[-1][1]
    return recovery_efficiency(
        np.asarray(temp_out_c, float)[a:b],
        np.asarray(vol_out_m3, float)[a:b],
        np.asarray(temp_in_c, float)[a:b],
        np.asarray(vol_in_m3, float)[a:b],
        ambient_temp_c,
    )


def efficiency_by_year(
    temp_out_c: ArrayLike,
    vol_out_m3: ArrayLike,
    temp_in_c: ArrayLike,
    vol_in_m3: ArrayLike,
    ambient_temp_c: float,
    periods_per_year: int = 52,
) -> tuple[float, ...]:
    """Efficiency of each complete year of a well's operation.

    Year n of a well covers periods [k0 + n P, k0 + (n+1) P) with k0 its first
    injecting period and P = ``periods_per_year``, so a cold well that first
    injects in winter has years running winter to winter. Incomplete years
    are left out.
    """
    t_out, v_out = np.asarray(temp_out_c, float), np.asarray(vol_out_m3, float)
    t_in, v_in = np.asarray(temp_in_c, float), np.asarray(vol_in_m3, float)
    start = _first_injection(v_in)
    if start is None:
        return ()
    out = []
    for a in range(start, len(v_in) - periods_per_year + 1, periods_per_year):
        b = a + periods_per_year
        out.append(recovery_efficiency(t_out[a:b], v_out[a:b], t_in[a:b], v_in[a:b], ambient_temp_c))
    return tuple(out)


def subsurface_use_fraction(delta_t_k: ArrayLike, threshold_k: float = USE_THRESHOLD_K) -> float:
    """Share of cells with |ΔT| > ``threshold_k`` (default 0.5 K)."""
    a = np.asarray(delta_t_k, dtype=float)
    return float(np.count_nonzero(np.abs(a) > threshold_k)) / a.size if a.size else 0.0


def disturbed_volume_m3(delta_t_k: ArrayLike, cell_volume_m3: ArrayLike, threshold_k: float = USE_THRESHOLD_K) -> float:
    """Volume of the cells with |ΔT| > ``threshold_k`` (default 0.5 K) [m³].

    ``delta_t_k``: ΔT relative to ambient of each aquifer cell (any shape);
    ``cell_volume_m3``: each cell's volume, of the same shape or one value
    for every cell (broadcast).
    """
    a = np.asarray(delta_t_k, dtype=float)
    v = np.broadcast_to(np.asarray(cell_volume_m3, dtype=float), a.shape)
    return float(v[np.abs(a) > threshold_k].sum())


def signed_energy_ranges(
    vol_out_m3: Sequence[float] | np.ndarray, vol_in_m3: Sequence[float] | np.ndarray, periods_per_year: int = 52
) -> tuple[tuple[int, int] | None, tuple[int, int] | None]:
    """Period ranges [a, b) of a well's efficiency so far (its storage cycles whose recovery
    has begun, as :func:`efficiency_so_far`) and of its last complete year (as :func:`efficiency_by_year`)."""
    cycles = storage_cycles(vol_out_m3, vol_in_m3)
    so_far = (cycles[0][0], cycles[-1][1]) if cycles else None
    start = _first_injection(np.asarray(vol_in_m3, float))
    year = None
    if start is not None:
        n_years = (len(vol_in_m3) - start) // periods_per_year
        if n_years >= 1:
            a = start + (n_years - 1) * periods_per_year
            year = (a, a + periods_per_year)
    return so_far, year


def system_efficiency(
    wells: Sequence[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    ambient_temp_c: float,
    which: str = "so_far",
    periods_per_year: int = 52,
) -> float:
    """Signed recovery efficiency of one building's ATES system (all its wells).

    ``wells``: per well ``(sign, temp_out_c, vol_out_m3, temp_in_c, vol_in_m3)``,
    sign +1 warm, -1 cold. eta = sum_i sign_i E_out,i / sum_i sign_i E_in,i
    with E = sum (T - T_amb) V over each well's own range (``which``:
    "so_far" or "year", see :func:`signed_energy_ranges`): the heat and cold
    the system gave back over what it stored, each relative to ambient, so a
    cold plume drawn from a warm well lowers it. nan when no well has a range.
    """
    e_out = e_in = 0.0
    found = False
    for sign, t_out, v_out, t_in, v_in in wells:
        so_far, year = signed_energy_ranges(v_out, v_in, periods_per_year)
        rng = so_far if which == "so_far" else year
        if rng is None:
            continue
        a, b = rng
        found = True
        e_out += sign * float(np.sum((np.asarray(t_out, float)[a:b] - ambient_temp_c) * np.asarray(v_out, float)[a:b]))
        e_in += sign * float(np.sum((np.asarray(t_in, float)[a:b] - ambient_temp_c) * np.asarray(v_in, float)[a:b]))
    return e_out / e_in if found and abs(e_in) > 0 else math.nan
