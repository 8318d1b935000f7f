"""The study's tables, checks and figures (``study.csv``, ``summary.json``, ``fig5.png``, ``tradeoff.png``).

Everything here is computed from the experiments' own records
(``experiments/*/experiment.json``) and the workbench results; nothing is
asserted. The Fig. 5 checks (:mod:`grid.study.fig5_checks`; Rostampour et al.
2016, Section 3) need the levers ``spacing_factor`` and ``coordination`` (with
the value ``off``); the dense-city checks (:mod:`grid.study.dense_checks`) the
levers ``permit_policy`` and ``coordination``; other studies get the
per-policy statistics only.
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
import warnings
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from grid.study.dense_checks import DENSE_REFERENCE_POLICY, dense_checks
from grid.study.design import (
    COORDINATION_LEVER,
    EXPERIMENT_JSON,
    EXPERIMENTS_DIR,
    POLICY_LEVER,
    SPACING_LEVER,
    UNCOORDINATED,
    Study,
)
from grid.study.fig5_checks import fig5_checks
from grid.study.outcomes import SCALAR_OUTCOMES, SERIES_COLUMNS
from grid.study.seed_stats import stats

log = logging.getLogger(__name__)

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
    """study.csv's columns: the experiment, its levers and uncertainties, the outcomes and its status."""
    columns: list[str] = (
        ["experiment", "policy", "scenario"]
        + design["lever_names"]
        + design["uncertainty_names"]
        + list(SCALAR_OUTCOMES)
        + ["periods_completed", "status", "reason", "wall_s", "run_wall_s"]
    )
    return columns


def write_csv(rows: list[dict[str, Any]], design: dict[str, Any], path: Path) -> None:
    cols = csv_columns(design)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(r.get(k), float) and math.isnan(r[k]) else r.get(k)) for k in cols})


# --------------------------------------------------------------------------- statistics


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


def _groups(
    rows: list[dict[str, Any]], design: dict[str, Any]
) -> tuple[str | None, str | None, list[Any], list[str | None]]:
    """The figures' grouping: (colour lever, line-style lever, the colour values, the style values)."""
    colour, style = _style_keys(design)
    cvals: list[Any] = sorted({r[colour] for r in rows}, key=str) if colour else [None]
    svals: list[str | None] = (
        list(sorted({str(r[style]) for r in rows}, key=lambda v: (v != UNCOORDINATED, v))) if style else [None]
    )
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


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """No RuntimeWarnings (the medians of all-NaN columns) inside."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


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
