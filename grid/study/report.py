"""The study's tables, checks and figures (``study.csv``, ``summary.json``, ``fig5.png``, ``tradeoff.png``).

Everything here is computed from the experiments' own records
(``experiments/*/experiment.json``) and the workbench results; nothing is
asserted. The Fig. 5 checks (Rostampour et al. 2016, Section 3) need the
levers ``spacing_factor`` and ``coordination`` (with the value ``off``); the
dense-city checks (:func:`dense_checks`) the levers ``permit_policy`` and
``coordination``; other studies get the per-policy statistics only.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from grid.study.design import (
    COORDINATION_LEVER,
    EXPERIMENT_JSON,
    EXPERIMENTS_DIR,
    POLICY_LEVER,
    SPACING_LEVER,
    UNCOORDINATED,
    Study,
)
from grid.study.outcomes import SCALAR_OUTCOMES, SERIES_COLUMNS

log = logging.getLogger(__name__)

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
#: fig5.png panels: (time-series outcome, axis label)
FIG5_PANELS = (
    ("series_active_wells", "active wells"),
    ("series_ghg_reduction_pct", "cumulative GHG reduction [%]"),
    ("series_mean_efficiency", "mean individual efficiency [-]"),
)


# --------------------------------------------------------------------------- rows


def _nan(v: Any) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x


def collect_rows(out: Path, design: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per experiment of the design, from its experiment.json (status ``not run`` without one)."""
    rows = []
    for exp in design["experiments"]:
        try:
            rec = json.loads((Path(out) / EXPERIMENTS_DIR / exp["folder"] / EXPERIMENT_JSON).read_text())
        except (OSError, ValueError):
            rec = None
        if not isinstance(rec, dict) or rec.get("status") not in ("ok", "failed"):
            rec = {"status": "not run", "reason": "", "scalars": {}, "sources": {}}
        row: dict[str, Any] = {"experiment": exp["folder"], "policy": exp["policy"], "scenario": exp["scenario"]}
        row.update(exp["levers"])
        row.update(exp["uncertainties"])
        for name in SCALAR_OUTCOMES:
            row[name] = _nan(rec["scalars"].get(name))
        row["periods_completed"] = _nan(rec["scalars"].get("periods_completed"))
        row["status"] = rec["status"]
        row["reason"] = rec.get("reason", "")
        row["wall_s"] = _nan(rec.get("wall_s"))
        row["run_wall_s"] = _nan(rec["scalars"].get("run_wall_s"))
        row["_sources"] = rec.get("sources", {})
        rows.append(row)
    return rows


def csv_columns(design: dict[str, Any]) -> list[str]:
    return (
        ["experiment", "policy", "scenario"]
        + design["lever_names"]
        + design["uncertainty_names"]
        + list(SCALAR_OUTCOMES)
        + ["periods_completed", "status", "reason", "wall_s", "run_wall_s"]
    )


def write_csv(rows: list[dict[str, Any]], design: dict[str, Any], path: Path) -> None:
    cols = csv_columns(design)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(r.get(k), float) and math.isnan(r[k]) else r.get(k)) for k in cols})


# --------------------------------------------------------------------------- statistics


def stats(values: list[float]) -> dict[str, Any]:
    """Median and 10-90 % range over the finite values (None when there are none)."""
    x = np.asarray([v for v in values if isinstance(v, (int, float)) and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"median": None, "p10": None, "p90": None, "n": 0}
    p10, med, p90 = np.percentile(x, [10, 50, 90])
    return {"median": float(med), "p10": float(p10), "p90": float(p90), "n": int(x.size)}


def _pair_key(row: dict[str, Any], lever_names: list[str]) -> tuple:
    others = tuple((n, row[n]) for n in lever_names if n not in (SPACING_LEVER, COORDINATION_LEVER))
    return (row["scenario"],) + others


def fig5_checks(rows: list[dict[str, Any]], lever_names: list[str]) -> dict[str, Any]:
    """The paper's ordering and coordination's effect, over the seeds (ok experiments only)."""
    if SPACING_LEVER not in lever_names or COORDINATION_LEVER not in lever_names:
        return {"skipped": f"needs the levers {SPACING_LEVER} and {COORDINATION_LEVER}"}
    ok = [r for r in rows if r["status"] == "ok"]
    ds = sorted({float(r[SPACING_LEVER]) for r in rows})
    modes = sorted({str(r[COORDINATION_LEVER]) for r in rows})
    cell: dict[tuple, dict[str, Any]] = {}
    for r in ok:
        cell[(_pair_key(r, lever_names), float(r[SPACING_LEVER]), str(r[COORDINATION_LEVER]))] = r
    keys = sorted({_pair_key(r, lever_names) for r in rows}, key=str)
    out: dict[str, Any] = {"spacing_levels": ds, "modes": modes}

    def fin(r: dict[str, Any] | None, name: str) -> float | None:
        if r is None:
            return None
        v = r.get(name)
        return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None

    def frac(holds: int, n: int, **extra: Any) -> dict[str, Any]:
        return {"holds": holds, "n": n, "fraction": (holds / n) if n else None, **extra}

    if UNCOORDINATED in modes and len(ds) >= 2:
        dmin, dmax = ds[0], ds[-1]
        w_h = w_n = g_h = g_n = e_h = e_n = 0
        for k in keys:
            maybe_wells = [fin(cell.get((k, d, UNCOORDINATED)), "active_wells") for d in ds]
            wells = [w for w in maybe_wells if w is not None]
            if len(wells) == len(maybe_wells):
                w_n += 1
                w_h += all(wells[i] >= wells[i + 1] for i in range(len(wells) - 1))
            g0, g1 = (fin(cell.get((k, d, UNCOORDINATED)), "ghg_reduction_pct") for d in (dmin, dmax))
            if g0 is not None and g1 is not None:
                g_n += 1
                g_h += g0 > g1
            e0, e1 = (fin(cell.get((k, d, UNCOORDINATED)), "mean_efficiency") for d in (dmin, dmax))
            if e0 is not None and e1 is not None:
                e_n += 1
                e_h += e1 > e0
        levels = " >= ".join(f"{d:g}" for d in ds)
        out["paper_ordering_uncoordinated"] = {
            "active_wells": frac(w_h, w_n, claim=f"wells(d={levels}) non-increasing in d"),
            "ghg_reduction_pct": frac(g_h, g_n, claim=f"GHG reduction at d={dmin:g} > at d={dmax:g}"),
            "mean_efficiency": frac(e_h, e_n, claim=f"mean efficiency at d={dmax:g} > at d={dmin:g}"),
        }
    else:
        out["paper_ordering_uncoordinated"] = {
            "skipped": f"needs {COORDINATION_LEVER} = {UNCOORDINATED!r} and at least two spacing levels"
        }
    effects: dict[str, Any] = {}
    if UNCOORDINATED in modes:
        for mode in (m for m in modes if m != UNCOORDINATED):
            per_d: dict[str, Any] = {}
            for d in ds:
                per_out: dict[str, Any] = {}
                for name in EFFECT_OUTCOMES:
                    diffs, rel = [], []
                    for k in keys:
                        a, b = fin(cell.get((k, d, mode)), name), fin(cell.get((k, d, UNCOORDINATED)), name)
                        if a is not None and b is not None:
                            diffs.append(a - b)
                            if b != 0:
                                rel.append(100.0 * (a - b) / abs(b))
                    s = stats(diffs)
                    s["fraction_positive"] = (sum(x > 0 for x in diffs) / len(diffs)) if diffs else None
                    s["relative_median_pct"] = stats(rel)["median"]
                    per_out[name] = s
                per_d[f"{d:g}"] = per_out
            effects[mode] = per_d
    out["coordination_effect"] = {
        "definition": f"paired differences <mode> - {UNCOORDINATED} over the same seeds",
        **effects,
    }
    spec: dict[str, Any] = {}
    if UNCOORDINATED in modes and ds:
        dmin, dmax = ds[0], ds[-1]
        for mode in (m for m in modes if m != UNCOORDINATED):
            pct, a_all, b_all = [], [], []
            for k in keys:
                a = fin(cell.get((k, dmin, mode)), SPECIFIC_SAVINGS)
                b = fin(cell.get((k, dmax, UNCOORDINATED)), SPECIFIC_SAVINGS)
                if a is not None:
                    a_all.append(a)
                if b is not None:
                    b_all.append(b)
                if a is not None and b is not None and b > 0:
                    pct.append(100.0 * (a / b - 1.0))
            s = stats(pct)
            ma, mb = stats(a_all)["median"], stats(b_all)["median"]
            spec[mode] = {
                "coordinated_d": dmin,
                "uncoordinated_d": dmax,
                "gain_pct": s,
                "fraction_higher": (sum(x > 0 for x in pct) / len(pct)) if pct else None,
                "median_coordinated_t_per_m3": ma,
                "median_uncoordinated_t_per_m3": mb,
                "ratio_of_medians": (ma / mb) if (ma is not None and mb) else None,
            }
    out["specific_ghg_savings"] = {
        "definition": "GHG saved [t] per m3 of allocated subsurface (what the spacing rule reserves, "
        "sum pi (d R_th / 2)^2 H); gain_pct = paired "
        "100 * (coordinated at the smallest d / uncoordinated at the "
        "largest d - 1)",
        **spec,
    }
    return out


def _fin(r: dict[str, Any] | None, name: str) -> float | None:
    if r is None:
        return None
    v = r.get(name)
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def dense_checks(rows: list[dict[str, Any]], lever_names: list[str]) -> dict[str, Any]:
    """The dense-city checks: each coordinated permit policy against uncoordinated d = 3 R_th.

    Needs the levers ``permit_policy`` and ``coordination`` (with the value ``off``). Paired over
    the same seeds (and the same values of any other lever); ok experiments only, except
    that the limit check also counts the coordinated experiments that failed.
    """
    if POLICY_LEVER not in lever_names or COORDINATION_LEVER not in lever_names:
        return {"skipped": f"needs the levers {POLICY_LEVER} and {COORDINATION_LEVER}"}
    ref_pol, ref_mode = DENSE_REFERENCE_POLICY, UNCOORDINATED

    def pair_key(r: dict[str, Any]) -> tuple:
        return (r["scenario"],) + tuple((n, r[n]) for n in lever_names if n not in (POLICY_LEVER, COORDINATION_LEVER))

    ok = [r for r in rows if r["status"] == "ok"]
    cell = {(pair_key(r), str(r[POLICY_LEVER]), str(r[COORDINATION_LEVER])): r for r in ok}
    keys = sorted({pair_key(r) for r in rows}, key=str)
    pols = sorted({str(r[POLICY_LEVER]) for r in rows})
    modes = sorted({str(r[COORDINATION_LEVER]) for r in rows})
    coordinated = [(p, m) for m in modes if m != UNCOORDINATED for p in pols]
    out: dict[str, Any] = {
        "reference": {POLICY_LEVER: ref_pol, COORDINATION_LEVER: ref_mode},
        "policies": pols,
        "modes": modes,
    }

    # the limit in the field, per coordinated experiment
    per_exp, failed = [], []
    for r in rows:
        if str(r[COORDINATION_LEVER]) == UNCOORDINATED:
            continue
        if r["status"] != "ok":
            failed.append(r["experiment"])
            continue
        sim, lim, over = (
            _fin(r, n) for n in ("max_simulated_disturbance_k", "interaction_limit_k", "well_weeks_over_limit")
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
    out["limit_held_coordinated"] = {
        "claim": f"every coordinated experiment: largest simulated disturbance <= limit + {LIMIT_TOLERANCE_K:g} K "
        "and well_weeks_over_limit = 0",
        "tolerance_k": LIMIT_TOLERANCE_K,
        "holds": n_hold,
        "n": len(per_exp),
        "failed_experiments": failed,
        "passed": bool(per_exp) and n_hold == len(per_exp) and not failed,
        "experiments": per_exp,
    }

    # mean efficiency of each coordinated dense policy against the reference
    ref_eff = [_fin(cell.get((k, ref_pol, ref_mode)), "mean_efficiency") for k in keys]
    ref_med = stats([x for x in ref_eff if x is not None])["median"]
    eff: dict[str, Any] = {}
    for pol, mode in coordinated:
        if pol == ref_pol:
            continue
        vals, diffs = [], []
        for k, b in zip(keys, ref_eff):
            a = _fin(cell.get((k, pol, mode)), "mean_efficiency")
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
    out["efficiency_vs_uncoordinated_d3"] = {
        "claim": f"median mean efficiency of each coordinated dense policy >= that of {ref_pol} {ref_mode} "
        f"minus {EFFICIENCY_TOLERANCE:g}",
        "tolerance": EFFICIENCY_TOLERANCE,
        **eff,
    }

    # GHG saved per m³ allocated and per m³ disturbed, paired per seed against the reference
    spec: dict[str, Any] = {}
    for name, goal in DENSE_SPECIFIC:
        per_pol: dict[str, Any] = {}
        ref = [_fin(cell.get((k, ref_pol, ref_mode)), name) for k in keys]
        for pol, mode in coordinated:
            pct, a_all = [], []
            for k, b in zip(keys, ref):
                a = _fin(cell.get((k, pol, mode)), name)
                if a is not None:
                    a_all.append(a)
                    if b is not None and b > 0:
                        pct.append(100.0 * (a / b - 1.0))
            g = stats(pct)
            ma, mb = stats(a_all)["median"], stats([x for x in ref if x is not None])["median"]
            # the goal is on the dense policies; coordinated d = 3 is reported (coordination alone)
            goal_here = goal if pol != ref_pol else None
            per_pol[f"{pol}-{mode}"] = {
                POLICY_LEVER: pol,
                COORDINATION_LEVER: mode,
                "gain_pct": g,
                "goal_gain_pct": goal_here,
                "seeds_at_goal": None if goal_here is None else sum(x >= goal_here for x in pct),
                "median_t_per_m3": ma,
                "reference_median_t_per_m3": mb,
                "ratio_of_medians": (ma / mb) if (ma is not None and mb) else None,
                "passed": None if goal_here is None or g["median"] is None else bool(g["median"] >= goal_here),
            }
        spec[name] = {"goal_gain_pct": goal, **per_pol}
    out["specific_savings_vs_uncoordinated_d3"] = {
        "definition": f"gain_pct = paired 100 * (coordinated policy / {ref_pol} {ref_mode} - 1) per seed; "
        f"the goal is on the median gain per m3 allocated (+{SPECIFIC_GAIN_GOAL_PCT:g} %) of each coordinated "
        f"dense policy (not {ref_pol} itself: coordination alone)",
        **spec,
    }

    # the table: per policy and mode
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
    out["table"] = table
    return out


def summarize(
    rows: list[dict[str, Any]], design: dict[str, Any], study: Study, *, wall_s: float, evaluator: str, jobs: int
) -> dict[str, Any]:
    lever_names = design["lever_names"]
    by_policy: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        by_policy[r["policy"]].append(r)
    policies = []
    for pol in design["policies"]:
        rs = by_policy[pol["name"]]
        ok = [r for r in rs if r["status"] == "ok"]
        policies.append(
            {
                "policy": pol["name"],
                "levers": pol["levers"],
                "experiments": len(rs),
                "ok": len(ok),
                "outcomes": {n: stats([r[n] for r in ok]) for n in SCALAR_OUTCOMES},
            }
        )
    sources: dict[str, dict[str, int]] = {n: defaultdict(int) for n in list(SCALAR_OUTCOMES) + list(SERIES_COLUMNS)}
    for r in rows:
        if r["status"] == "ok":
            for n in sources:
                sources[n][r["_sources"].get(n, "missing")] += 1
    failed = [{"experiment": r["experiment"], "reason": r["reason"]} for r in rows if r["status"] == "failed"]
    run_walls = [r["wall_s"] for r in rows if math.isfinite(r["wall_s"])]
    return {
        "study": study.name,
        "description": study.spec.description,
        "base": study.base_name,
        "buildings": study.buildings,
        "periods": study.periods,
        "seeds": study.seeds,
        "seed": study.spec.seed,
        "levers": lever_names,
        "uncertainties": design["uncertainty_names"],
        "experiments": len(rows),
        "ok": sum(r["status"] == "ok" for r in rows),
        "failed": failed,
        "wall_s": round(wall_s, 3),
        "evaluator": evaluator,
        "jobs": jobs,
        "experiment_wall_s": stats(run_walls),
        "policies": policies,
        "checks": dense_checks(rows, lever_names) if POLICY_LEVER in lever_names else fig5_checks(rows, lever_names),
        "outcome_sources": {n: dict(v) for n, v in sources.items()},
    }


def _fmt(x: Any, spec: str = ".3g") -> str:
    return "n/a" if x is None else format(x, spec)


def _verdict(passed: bool | None) -> str:
    return "no data" if passed is None else ("goal met" if passed else "goal NOT met")


def summary_lines(summary: dict[str, Any]) -> list[str]:
    """A few lines for the terminal."""
    lines = []
    checks = summary.get("checks", {})
    order = checks.get("paper_ordering_uncoordinated", {})
    for name, c in order.items():
        if isinstance(c, dict) and "fraction" in c:
            held = (
                f"holds in {c['holds']} of {c['n']} seeds" if c["n"] else f"no data ({name} not in the runs' outputs)"
            )
            lines.append(f"paper ordering ({c['claim']}): {held}")
    for mode, s in checks.get("specific_ghg_savings", {}).items():
        if isinstance(s, dict) and "gain_pct" in s:
            g = s["gain_pct"]
            lines.append(
                f"specific GHG savings, {mode} at d={s['coordinated_d']:g} against off at "
                f"d={s['uncoordinated_d']:g}: median {_fmt(g['median'], '+.1f')} % "
                f"(10-90 %: {_fmt(g['p10'], '+.1f')} .. {_fmt(g['p90'], '+.1f')}, {g['n']} seeds)"
            )
    lim = checks.get("limit_held_coordinated")
    if isinstance(lim, dict) and "n" in lim:
        n_failed = len(lim["failed_experiments"])
        lines.append(
            f"limit held in the field (coordinated): {lim['holds']} of {lim['n']} experiments"
            + (f", {n_failed} failed" if n_failed else "")
            + f": {_verdict(lim['passed'])}"
        )
    for label, e in checks.get("efficiency_vs_uncoordinated_d3", {}).items():
        if isinstance(e, dict) and "median" in e:
            lines.append(
                f"mean efficiency, {label}: median {_fmt(e['median'])} against {_fmt(e['reference_median'])} "
                f"(goal >= {_fmt(e['goal'])}): {_verdict(e['passed'])}"
            )
    for name, per in checks.get("specific_savings_vs_uncoordinated_d3", {}).items():
        if not isinstance(per, dict):
            continue
        for label, s in per.items():
            if isinstance(s, dict) and "gain_pct" in s:
                g = s["gain_pct"]
                lines.append(
                    f"{name}, {label} against {DENSE_REFERENCE_POLICY} {UNCOORDINATED}: paired gain median "
                    f"{_fmt(g['median'], '+.1f')} % (10-90 %: {_fmt(g['p10'], '+.1f')} .. "
                    f"{_fmt(g['p90'], '+.1f')}, {g['n']} seeds)"
                    + ("" if s["passed"] is None else f": {_verdict(s['passed'])}")
                )
    missing = [n for n, src in summary.get("outcome_sources", {}).items() if set(src) == {"missing"}]
    if missing:
        lines.append("not in these runs' outputs (NaN): " + ", ".join(missing))
    return lines


# --------------------------------------------------------------------------- figures


def _style_keys(design: dict[str, Any]) -> tuple[str | None, str | None]:
    names = design["lever_names"]
    colour = SPACING_LEVER if SPACING_LEVER in names else (names[0] if names else None)
    style = COORDINATION_LEVER if COORDINATION_LEVER in names else None
    return colour, style


def _groups(rows: list[dict[str, Any]], design: dict[str, Any]):
    colour, style = _style_keys(design)
    cvals = sorted({r[colour] for r in rows}, key=str) if colour else [None]
    svals = sorted({str(r[style]) for r in rows}, key=lambda v: (v != UNCOORDINATED, v)) if style else [None]
    return colour, style, cvals, svals


def _label(colour: str | None, c: Any, style: str | None, s: Any) -> str:
    parts = []
    if colour == SPACING_LEVER:
        parts.append(f"d = {c:g} R_th")
    elif colour:
        parts.append(f"{colour} = {c}")
    if style:
        parts.append("uncoordinated" if s == UNCOORDINATED else f"coordinated ({s})")
    return ", ".join(parts)


def plot_fig5(out: Path, design: dict[str, Any], rows: list[dict[str, Any]], results: Any, path: Path) -> None:
    """The paper's Fig. 5 panels over time: median and 10-90 % band over the seeds per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    experiments, outcomes = results
    colour, style, cvals, svals = _groups(rows, design)
    cmap = plt.get_cmap("tab10")
    linestyles = ["-", "--", ":", "-."]
    index = {(str(p), str(s)): i for i, (p, s) in enumerate(zip(experiments["policy"], experiments["scenario"]))}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    weeks = np.arange(int(design["periods"]))
    for ax, (name, ylabel) in zip(axes, FIG5_PANELS):
        data = np.asarray(outcomes[name], dtype=float)
        drawn = False
        for ci, c in enumerate(cvals):
            for si, s in enumerate(svals):
                idx = [
                    index[(r["policy"], r["scenario"])]
                    for r in rows
                    if r["status"] == "ok"
                    and (r["policy"], r["scenario"]) in index
                    and (not colour or _same(r[colour], c))
                    and (not style or str(r[style]) == s)
                ]
                sel = np.zeros(len(data), dtype=bool)
                sel[idx] = True
                block = data[sel]
                if block.size == 0 or not np.isfinite(block).any():
                    continue
                with np.errstate(all="ignore"), _quiet():
                    med = np.nanmedian(block, axis=0)
                    lo = np.nanpercentile(block, 10, axis=0)
                    hi = np.nanpercentile(block, 90, axis=0)
                ax.plot(
                    weeks, med, color=cmap(ci % 10), linestyle=linestyles[si % 4], label=_label(colour, c, style, s)
                )
                ax.fill_between(weeks, lo, hi, color=cmap(ci % 10), alpha=0.12, linewidth=0)
                drawn = True
        if not drawn:
            ax.text(
                0.5,
                0.5,
                f"no data: kpis.csv column '{SERIES_COLUMNS[name]}'\nis missing or empty in every run",
                ha="center",
                va="center",
                transform=ax.transAxes,
                fontsize=9,
                color="0.4",
            )
        ax.set_xlabel("week")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    handles: list[Any] = []
    labels: list[str] = []
    for ax in axes:
        h, lab = ax.get_legend_handles_labels()
        if len(h) > len(handles):
            handles, labels = h, lab
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=min(6, len(handles)), fontsize=8, frameon=False)
    n_seeds = len(design["scenarios"])
    fig.suptitle(
        f"{design['study']}: median and 10-90 % over {n_seeds} seed(s); solid uncoordinated, dashed coordinated"
    )
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)


class _quiet:
    def __enter__(self):
        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        self._w.__exit__(*exc)


def _same(a: Any, b: Any) -> bool:
    try:
        return float(a) == float(b)
    except (TypeError, ValueError):
        return str(a) == str(b)


def plot_tradeoff(rows: list[dict[str, Any]], design: dict[str, Any], path: Path) -> None:
    """Final GHG reduction against mean efficiency, one point per experiment."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colour, style, cvals, svals = _groups(rows, design)
    cmap = plt.get_cmap("tab10")
    markers = ["o", "^", "s", "D"]
    fig, ax = plt.subplots(figsize=(6.5, 5))
    drawn = 0
    for ci, c in enumerate(cvals):
        for si, s in enumerate(svals):
            pts = [
                (r["mean_efficiency"], r["ghg_reduction_pct"])
                for r in rows
                if r["status"] == "ok"
                and (not colour or _same(r[colour], c))
                and (not style or str(r[style]) == s)
                and math.isfinite(r["mean_efficiency"])
                and math.isfinite(r["ghg_reduction_pct"])
            ]
            if not pts:
                continue
            x, y = zip(*pts)
            ax.scatter(
                x,
                y,
                color=cmap(ci % 10),
                marker=markers[si % 4],
                label=_label(colour, c, style, s),
                alpha=0.8,
                edgecolor="k",
                linewidth=0.4,
            )
            drawn += len(pts)
    if not drawn:
        ax.text(
            0.5,
            0.5,
            "no data: these runs report no\nmean efficiency and GHG reduction",
            ha="center",
            va="center",
            transform=ax.transAxes,
            fontsize=9,
            color="0.4",
        )
    else:
        ax.legend(fontsize=8)
    ax.set_xlabel("mean individual efficiency at the end [-]")
    ax.set_ylabel("cumulative GHG reduction at the end [%]")
    ax.set_title(f"{design['study']}: one point per experiment ({drawn})")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
