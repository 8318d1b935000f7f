"""The dense-city checks of a study: each coordinated permit policy against uncoordinated d = 3 R_th.

Needs the levers ``permit_policy`` and ``coordination`` (with the value
``off``). Paired over the same seeds (and the same values of any other
lever); ok experiments only, except that the limit check also counts the
coordinated experiments that failed. Pure functions of study.csv's rows.
"""

from __future__ import annotations

from typing import Any

from grid.study.design import COORDINATION_LEVER, POLICY_LEVER, UNCOORDINATED
from grid.study.seed_stats import Row, finite_or_none, ratio_of_medians, stats

#: the dense-city checks (``permit_policy`` lever): the reference is this policy without coordination
DENSE_REFERENCE_POLICY = "d3"
#: the field's largest simulated disturbance may exceed the limit by this much [K]
LIMIT_TOLERANCE_K = 0.02
#: a coordinated dense policy's mean efficiency may be this much below the reference's [-]
EFFICIENCY_TOLERANCE = 0.02
#: the goal of the paired gain in GHG saved per m³ allocated against the reference [%]
SPECIFIC_GAIN_GOAL_PCT = 40.0
#: (outcome, goal of its paired gain [%] or None) of the dense-city specific-savings check
DENSE_SPECIFIC = (
    ("specific_ghg_saved_t_per_m3_allocated", SPECIFIC_GAIN_GOAL_PCT),
    ("specific_ghg_saved_t_per_m3_disturbed", None),
)
#: the dense-city table: outcomes per policy (median and 10-90 %)
DENSE_TABLE = (
    "adopted_buildings",
    "active_wells",
    "ghg_reduction_pct",
    "mean_efficiency",
    "max_simulated_disturbance_k",
    "specific_ghg_saved_t_per_m3_allocated",
    "specific_ghg_saved_t_per_m3_disturbed",
)

#: what pairs experiments over the levers: the scenario (seed) and the values of the other levers
PairKey = tuple[Any, ...]
#: (pair key, permit policy, coordination mode) -> the ok experiment's row
Cells = dict[tuple[PairKey, str, str], Row]


def dense_checks(rows: list[Row], lever_names: list[str]) -> dict[str, Any]:
    """The dense-city checks: each coordinated permit policy against uncoordinated d = 3 R_th.

    Needs the levers ``permit_policy`` and ``coordination`` (with the value ``off``). Paired over
    the same seeds (and the same values of any other lever); ok experiments only, except
    that the limit check also counts the coordinated experiments that failed.
    """
    if POLICY_LEVER not in lever_names or COORDINATION_LEVER not in lever_names:
        return {"skipped": f"needs the levers {POLICY_LEVER} and {COORDINATION_LEVER}"}

    def pair_key(r: Row) -> PairKey:
        return (r["scenario"],) + tuple((n, r[n]) for n in lever_names if n not in (POLICY_LEVER, COORDINATION_LEVER))

    ok = [r for r in rows if r["status"] == "ok"]
    cell: Cells = {(pair_key(r), str(r[POLICY_LEVER]), str(r[COORDINATION_LEVER])): r for r in ok}
    keys = sorted({pair_key(r) for r in rows}, key=str)
    pols = sorted({str(r[POLICY_LEVER]) for r in rows})
    modes = sorted({str(r[COORDINATION_LEVER]) for r in rows})
    coordinated = [(p, m) for m in modes if m != UNCOORDINATED for p in pols]
    return {
        "reference": {POLICY_LEVER: DENSE_REFERENCE_POLICY, COORDINATION_LEVER: UNCOORDINATED},
        "policies": pols,
        "modes": modes,
        "limit_held_coordinated": limit_held(rows),
        "efficiency_vs_uncoordinated_d3": efficiency_vs_reference(cell, keys, coordinated),
        "specific_savings_vs_uncoordinated_d3": specific_savings_vs_reference(cell, keys, coordinated),
        "table": dense_table(ok, pols, modes),
    }


def limit_held(rows: list[Row]) -> dict[str, Any]:
    """The limit in the field, per coordinated experiment (the failed ones count against it)."""
    per_exp, failed = [], []
    for r in rows:
        if str(r[COORDINATION_LEVER]) == UNCOORDINATED:
            continue
        if r["status"] != "ok":
            failed.append(r["experiment"])
            continue
        sim, lim, over = (
            finite_or_none(r, n)
            for n in ("max_simulated_disturbance_k", "interaction_limit_k", "well_weeks_over_limit")
        )
        holds = sim is not None and lim is not None and sim <= lim + LIMIT_TOLERANCE_K and over == 0
        per_exp.append(
            {
                "experiment": r["experiment"],
                POLICY_LEVER: str(r[POLICY_LEVER]),
                COORDINATION_LEVER: str(r[COORDINATION_LEVER]),
                "max_simulated_disturbance_k": sim,
                "interaction_limit_k": lim,
                "well_weeks_over_limit": over,
                "holds": bool(holds),
            }
        )
    n_hold = sum(e["holds"] for e in per_exp)
    return {
        "claim": f"every coordinated experiment: largest simulated disturbance <= limit + {LIMIT_TOLERANCE_K:g} K "
        "and well_weeks_over_limit = 0",
        "tolerance_k": LIMIT_TOLERANCE_K,
        "holds": n_hold,
        "n": len(per_exp),
        "failed_experiments": failed,
        "passed": bool(per_exp) and n_hold == len(per_exp) and not failed,
        "experiments": per_exp,
    }


def efficiency_vs_reference(cell: Cells, keys: list[PairKey], coordinated: list[tuple[str, str]]) -> dict[str, Any]:
    """The mean efficiency of each coordinated dense policy against the reference's."""
    ref_pol, ref_mode = DENSE_REFERENCE_POLICY, UNCOORDINATED
    ref_eff = [finite_or_none(cell.get((k, ref_pol, ref_mode)), "mean_efficiency") for k in keys]
    ref_med = stats([x for x in ref_eff if x is not None])["median"]
    eff: dict[str, Any] = {}
    for pol, mode in coordinated:
        if pol == ref_pol:
            continue
        vals, diffs = [], []
        for k, b in zip(keys, ref_eff):
            a = finite_or_none(cell.get((k, pol, mode)), "mean_efficiency")
            if a is not None:
                vals.append(a)
                if b is not None:
                    diffs.append(a - b)
        med = stats(vals)["median"]
        eff[f"{pol}-{mode}"] = {
            POLICY_LEVER: pol,
            COORDINATION_LEVER: mode,
            "median": med,
            "reference_median": ref_med,
            "goal": None if ref_med is None else ref_med - EFFICIENCY_TOLERANCE,
            "paired_difference": stats(diffs),
            "seeds_within_tolerance": sum(d >= -EFFICIENCY_TOLERANCE for d in diffs),
            "passed": None if med is None or ref_med is None else bool(med >= ref_med - EFFICIENCY_TOLERANCE),
        }
    return {
        "claim": f"median mean efficiency of each coordinated dense policy >= that of {ref_pol} {ref_mode} "
        f"minus {EFFICIENCY_TOLERANCE:g}",
        "tolerance": EFFICIENCY_TOLERANCE,
        **eff,
    }


def specific_savings_vs_reference(
    cell: Cells, keys: list[PairKey], coordinated: list[tuple[str, str]]
) -> dict[str, Any]:
    """GHG saved per m³ allocated and per m³ disturbed, paired per seed against the reference."""
    ref_pol, ref_mode = DENSE_REFERENCE_POLICY, UNCOORDINATED
    spec: dict[str, Any] = {}
    for name, goal in DENSE_SPECIFIC:
        ref = [finite_or_none(cell.get((k, ref_pol, ref_mode)), name) for k in keys]
        per_pol = {f"{pol}-{mode}": _specific_gain(cell, keys, ref, pol, mode, name, goal) for pol, mode in coordinated}
        spec[name] = {"goal_gain_pct": goal, **per_pol}
    return {
        "definition": f"gain_pct = paired 100 * (coordinated policy / {ref_pol} {ref_mode} - 1) per seed; "
        f"the goal is on the median gain per m3 allocated (+{SPECIFIC_GAIN_GOAL_PCT:g} %) of each coordinated "
        f"dense policy (not {ref_pol} itself: coordination alone)",
        **spec,
    }


def _specific_gain(
    cell: Cells,
    keys: list[PairKey],
    ref: list[float | None],
    pol: str,
    mode: str,
    name: str,
    goal: float | None,
) -> dict[str, Any]:
    """One coordinated policy's paired gain in ``name`` against the reference's values ``ref`` (per key)."""
    pct, a_all = [], []
    for k, b in zip(keys, ref):
        a = finite_or_none(cell.get((k, pol, mode)), name)
        if a is not None:
            a_all.append(a)
            if b is not None and b > 0:
                pct.append(100.0 * (a / b - 1.0))
    g = stats(pct)
    ma, mb = stats(a_all)["median"], stats([x for x in ref if x is not None])["median"]
    # the goal is on the dense policies; coordinated d = 3 is reported (coordination alone)
    goal_here = goal if pol != DENSE_REFERENCE_POLICY else None
    return {
        POLICY_LEVER: pol,
        COORDINATION_LEVER: mode,
        "gain_pct": g,
        "goal_gain_pct": goal_here,
        "seeds_at_goal": None if goal_here is None else sum(x >= goal_here for x in pct),
        "median_t_per_m3": ma,
        "reference_median_t_per_m3": mb,
        "ratio_of_medians": ratio_of_medians(ma, mb),
        "passed": None if goal_here is None or g["median"] is None else bool(g["median"] >= goal_here),
    }


def dense_table(ok: list[Row], pols: list[str], modes: list[str]) -> list[dict[str, Any]]:
    """Per policy and mode: the ok experiments and each :data:`DENSE_TABLE` outcome's statistics."""
    table = []
    for mode in modes:
        for pol in pols:
            rs = [r for r in ok if str(r[POLICY_LEVER]) == pol and str(r[COORDINATION_LEVER]) == mode]
            table.append(
                {
                    POLICY_LEVER: pol,
                    COORDINATION_LEVER: mode,
                    "ok": len(rs),
                    **{n: stats([r[n] for r in rs]) for n in DENSE_TABLE},
                }
            )
    return table
