"""The Fig. 5 checks of a study (Rostampour et al. 2016, Section 3), from its rows.

The paper's ordering of the uncoordinated runs over the spacing levels,
coordination's paired effect on the outcomes, and the specific GHG savings
of coordination at the smallest spacing against no coordination at the
largest. Needs the levers ``spacing_factor`` and ``coordination`` (with the
value ``off``); pure functions of study.csv's rows (ok experiments only).
"""

from __future__ import annotations

from typing import Any

from grid.study.design import COORDINATION_LEVER, SPACING_LEVER, UNCOORDINATED
from grid.study.seed_stats import Row, finite_or_none, fraction_positive, ratio_of_medians, stats

#: outcomes compared with and without coordination (paired over the same seeds)
EFFECT_OUTCOMES = (
    "mean_efficiency",
    "ghg_reduction_pct",
    "max_simulated_disturbance_k",
    "total_cost",
    "specific_ghg_saved_t_per_m3_allocated",
)
#: the specific GHG savings the Fig. 5 check compares (per m³ the spacing rule allocates)
SPECIFIC_SAVINGS = "specific_ghg_saved_t_per_m3_allocated"

#: what pairs experiments over the levers: the scenario (seed) and the values of the other levers
PairKey = tuple[Any, ...]
#: (pair key, spacing factor, coordination mode) -> the ok experiment's row
Cells = dict[tuple[PairKey, float, str], Row]


def _pair_key(row: Row, lever_names: list[str]) -> PairKey:
    others = tuple((n, row[n]) for n in lever_names if n not in (SPACING_LEVER, COORDINATION_LEVER))
    return (row["scenario"],) + others


def fig5_checks(rows: list[Row], lever_names: list[str]) -> dict[str, Any]:
    """The paper's ordering and coordination's effect, over the seeds (ok experiments only)."""
    if SPACING_LEVER not in lever_names or COORDINATION_LEVER not in lever_names:
        return {"skipped": f"needs the levers {SPACING_LEVER} and {COORDINATION_LEVER}"}
    ok = [r for r in rows if r["status"] == "ok"]
    ds = sorted({float(r[SPACING_LEVER]) for r in rows})
    modes = sorted({str(r[COORDINATION_LEVER]) for r in rows})
    cell: Cells = {}
    for r in ok:
        cell[(_pair_key(r, lever_names), float(r[SPACING_LEVER]), str(r[COORDINATION_LEVER]))] = r
    keys = sorted({_pair_key(r, lever_names) for r in rows}, key=str)
    out: dict[str, Any] = {"spacing_levels": ds, "modes": modes}
    out["paper_ordering_uncoordinated"] = paper_ordering(cell, keys, ds, modes)
    out["coordination_effect"] = {
        "definition": f"paired differences <mode> - {UNCOORDINATED} over the same seeds",
        **coordination_effects(cell, keys, ds, modes),
    }
    out["specific_ghg_savings"] = {
        "definition": "GHG saved [t] per m3 of allocated subsurface (what the spacing rule reserves, "
        "sum pi (d R_th / 2)^2 H); gain_pct = paired "
        "100 * (coordinated at the smallest d / uncoordinated at the "
        "largest d - 1)",
        **specific_savings(cell, keys, ds, modes),
    }
    return out


def _fraction(holds: int, n: int, **extra: Any) -> dict[str, Any]:
    return {"holds": holds, "n": n, "fraction": (holds / n) if n else None, **extra}


def paper_ordering(cell: Cells, keys: list[PairKey], ds: list[float], modes: list[str]) -> dict[str, Any]:
    """The paper's ordering of the uncoordinated runs: wells non-increasing in d, more GHG reduction at
    the smallest d, higher efficiency at the largest; per outcome the seeds where it holds."""
    if UNCOORDINATED not in modes or len(ds) < 2:
        return {"skipped": f"needs {COORDINATION_LEVER} = {UNCOORDINATED!r} and at least two spacing levels"}
    dmin, dmax = ds[0], ds[-1]
    w_h = w_n = g_h = g_n = e_h = e_n = 0
    for k in keys:
        maybe_wells = [finite_or_none(cell.get((k, d, UNCOORDINATED)), "active_wells") for d in ds]
        wells = [w for w in maybe_wells if w is not None]
        if len(wells) == len(maybe_wells):
            w_n += 1
            w_h += all(wells[i] >= wells[i + 1] for i in range(len(wells) - 1))
        g0, g1 = (finite_or_none(cell.get((k, d, UNCOORDINATED)), "ghg_reduction_pct") for d in (dmin, dmax))
        if g0 is not None and g1 is not None:
            g_n += 1
            g_h += g0 > g1
        e0, e1 = (finite_or_none(cell.get((k, d, UNCOORDINATED)), "mean_efficiency") for d in (dmin, dmax))
        if e0 is not None and e1 is not None:
            e_n += 1
            e_h += e1 > e0
    levels = " >= ".join(f"{d:g}" for d in ds)
    return {
        "active_wells": _fraction(w_h, w_n, claim=f"wells(d={levels}) non-increasing in d"),
        "ghg_reduction_pct": _fraction(g_h, g_n, claim=f"GHG reduction at d={dmin:g} > at d={dmax:g}"),
        "mean_efficiency": _fraction(e_h, e_n, claim=f"mean efficiency at d={dmax:g} > at d={dmin:g}"),
    }


def coordination_effects(cell: Cells, keys: list[PairKey], ds: list[float], modes: list[str]) -> dict[str, Any]:
    """Mode -> spacing level -> outcome -> the paired differences against no coordination."""
    effects: dict[str, Any] = {}
    if UNCOORDINATED not in modes:
        return effects
    for mode in (m for m in modes if m != UNCOORDINATED):
        per_d: dict[str, Any] = {}
        for d in ds:
            per_d[f"{d:g}"] = {name: paired_effect(cell, keys, d, mode, name) for name in EFFECT_OUTCOMES}
        effects[mode] = per_d
    return effects


def paired_effect(cell: Cells, keys: list[PairKey], d: float, mode: str, name: str) -> dict[str, Any]:
    """The statistics of ``name`` of ``mode`` less that of no coordination at spacing ``d``, per seed."""
    diffs, rel = [], []
    for k in keys:
        a = finite_or_none(cell.get((k, d, mode)), name)
        b = finite_or_none(cell.get((k, d, UNCOORDINATED)), name)
        if a is not None and b is not None:
            diffs.append(a - b)
            if b != 0:
                rel.append(100.0 * (a - b) / abs(b))
    s = stats(diffs)
    s["fraction_positive"] = fraction_positive(diffs)
    s["relative_median_pct"] = stats(rel)["median"]
    return s


def specific_savings(cell: Cells, keys: list[PairKey], ds: list[float], modes: list[str]) -> dict[str, Any]:
    """Mode -> the paired gain in GHG saved per m³ allocated, coordinated at the smallest spacing
    against no coordination at the largest."""
    spec: dict[str, Any] = {}
    if UNCOORDINATED not in modes or not ds:
        return spec
    dmin, dmax = ds[0], ds[-1]
    for mode in (m for m in modes if m != UNCOORDINATED):
        pct, a_all, b_all = [], [], []
        for k in keys:
            a = finite_or_none(cell.get((k, dmin, mode)), SPECIFIC_SAVINGS)
            b = finite_or_none(cell.get((k, dmax, UNCOORDINATED)), SPECIFIC_SAVINGS)
            if a is not None:
                a_all.append(a)
            if b is not None:
                b_all.append(b)
            if a is not None and b is not None and b > 0:
                pct.append(100.0 * (a / b - 1.0))
        ma, mb = stats(a_all)["median"], stats(b_all)["median"]
        spec[mode] = {
            "coordinated_d": dmin,
            "uncoordinated_d": dmax,
            "gain_pct": stats(pct),
            "fraction_higher": fraction_positive(pct),
            "median_coordinated_t_per_m3": ma,
            "median_uncoordinated_t_per_m3": mb,
            "ratio_of_medians": ratio_of_medians(ma, mb),
        }
    return spec
