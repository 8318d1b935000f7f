"""What a study reads from each run's output folder (``grid run --out DIR``).

Every column and key name the study reads is in this module (the tables
below), so a change of the run-output contract is one edit here.

The reader is tolerant: a missing file, column or key gives NaN and is
recorded in ``sources`` (``"missing"``), never an exception. Where today's
outputs hold the same quantity under an older name, the older name is the
fallback (e.g. ``outcome.total_cost`` for ``city.total_cost``); a value
computed from other outputs says ``"derived: ..."`` in ``sources``.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from grid import physics

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------- the contract

#: Time-series outcomes: outcome name -> column of ``kpis.csv`` (one row per period).
SERIES_COLUMNS: dict[str, str] = {
    "series_active_wells": "active_wells",
    "series_ghg_reduction_pct": "ghg_reduction_pct",
    "series_mean_efficiency": "mean_efficiency",
    "series_simulated_disturbance_k": "simulated_disturbance_k",
}

#: Columns of today's ``kpis.csv`` used to derive the cumulative GHG reduction when
#: ``ghg_reduction_pct`` is absent: 100 * cumsum(reference - emitted) / cumsum(reference).
KPI_GHG_EMITTED = "ghg_emitted_t"
KPI_GHG_REFERENCE = "ghg_reference_t"
KPI_PERIOD = "period"

#: Scalar outcomes at the end of the run: outcome name -> candidate sources, first found wins.
#: A source is (file, dotted key): file is ``summary`` (summary.json) or ``totals``
#: (kpis_totals.json).
SCALAR_SOURCES: dict[str, list[tuple[str, str]]] = {
    "active_wells": [("summary", "city.active_wells")],
    "permits_requested": [("summary", "city.permits_requested")],
    "permits_granted": [("summary", "city.permits_granted")],
    "permits_denied": [("summary", "city.permits_denied")],
    "adopted_buildings": [("summary", "city.adopted_buildings")],
    "ghg_reduction_t": [("summary", "city.ghg_reduction_t"), ("totals", "ghg_saved_t")],
    "ghg_reduction_pct": [("summary", "city.ghg_reduction_pct")],
    "mean_efficiency": [("summary", "city.mean_efficiency")],
    "max_simulated_disturbance_k": [
        ("summary", "city.max_simulated_disturbance_k"),
        ("summary", "outcome.max_simulated_disturbance_k"),
    ],
    # the coordinator's count of well-periods over the limit in the simulated field, and the limit [K]
    "well_weeks_over_limit": [("summary", "outcome.well_weeks_over_limit")],
    "interaction_limit_k": [("summary", "outcome.interaction_limit_k")],
    "subsurface_use_fraction": [("summary", "city.subsurface_use_fraction")],
    "allocated_subsurface_m3": [("summary", "city.allocated_subsurface_m3")],
    "design_thermal_subsurface_m3": [("summary", "city.design_thermal_subsurface_m3")],
    "disturbed_subsurface_m3": [("summary", "city.disturbed_subsurface_m3")],
    "specific_ghg_saved_t_per_m3_allocated": [("summary", "city.specific_ghg_saved_t_per_m3_allocated")],
    "specific_ghg_saved_t_per_m3_design_thermal": [
        ("summary", "city.specific_ghg_saved_t_per_m3_design_thermal"),
        # older runs: the only specific figure, per m³ of design thermal volume
        ("summary", "city.specific_ghg_saved_t_per_m3"),
    ],
    "specific_ghg_saved_t_per_m3_disturbed": [("summary", "city.specific_ghg_saved_t_per_m3_disturbed")],
    "total_cost": [("summary", "city.total_cost"), ("summary", "outcome.total_cost")],
    "interaction_violation_k": [
        ("summary", "city.interaction_violation_k"),
        ("summary", "outcome.max_interaction_violation_k"),
    ],
    "balance_violation_gj": [("summary", "city.balance_violation_gj"), ("summary", "outcome.max_balance_violation_gj")],
}

#: Scalars that fall back to the last finite value of a time series.
SCALAR_FROM_SERIES: dict[str, str] = {
    "active_wells": "series_active_wells",
    "ghg_reduction_pct": "series_ghg_reduction_pct",
    "mean_efficiency": "series_mean_efficiency",
}

#: The city object of summary.json (its presence means permits exist in the run).
SUMMARY_CITY = "city"
SUMMARY_PERIODS_COMPLETED = "periods_completed"
SUMMARY_WALL_S = "wall_s"
TOTALS_SAVED = "ghg_saved_t"
TOTALS_REFERENCE = "ghg_reference_t"
#: scenario.json (the expanded scenario): used for the subsurface of runs without a ``city``
#: and of older runs
SCENARIO_BUILDINGS = "buildings"
SCENARIO_COUNT = "count"
SCENARIO_DESIGN_VOLUME = "design_volume_m3"
SCENARIO_SPACING_FACTOR = "spacing_factor"
#: summary.json ``city`` key that only runs with the spacing-rule allocated volume have
CITY_DESIGN_THERMAL = "design_thermal_subsurface_m3"
#: (specific outcome, the volume outcome it divides the GHG reduction by)
SPECIFIC_OUTCOMES = (
    ("specific_ghg_saved_t_per_m3_allocated", "allocated_subsurface_m3"),
    ("specific_ghg_saved_t_per_m3_design_thermal", "design_thermal_subsurface_m3"),
    ("specific_ghg_saved_t_per_m3_disturbed", "disturbed_subsurface_m3"),
)

#: Status outcomes every experiment reports (1 = ok; the run's own figures).
STATUS_OUTCOMES = ("ok", "periods_completed", "run_wall_s")

SCALAR_OUTCOMES: tuple[str, ...] = tuple(SCALAR_SOURCES)
SERIES_OUTCOMES: tuple[str, ...] = tuple(SERIES_COLUMNS)


# --------------------------------------------------------------------------- reading


def _load_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _dig(data: dict[str, Any] | None, dotted: str) -> Any:
    cur: Any = data
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            return None
        cur = cur[part]
    return cur


def _num(value: Any) -> float:
    if isinstance(value, bool) or value is None:
        return math.nan
    try:
        x = float(value)
    except (TypeError, ValueError):
        return math.nan
    return x


def _read_kpis(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            return list(reader.fieldnames or []), rows
    except OSError:
        return [], []


def _series(rows: list[dict[str, str]], column: str, periods: int) -> np.ndarray:
    """One value per period 0..periods-1 (by the ``period`` column when there is one)."""
    out = np.full(periods, np.nan)
    for i, row in enumerate(rows):
        k = int(_num(row.get(KPI_PERIOD))) if math.isfinite(_num(row.get(KPI_PERIOD))) else i
        if 0 <= k < periods:
            out[k] = _num(row.get(column))
    return out


def read_outcomes(folder: str | Path, periods: int) -> tuple[dict[str, Any], dict[str, str]]:
    """Scalar and time-series outcomes of one run folder, and where each came from.

    Returns ``(outcomes, sources)``: ``outcomes`` has every name of
    :data:`SCALAR_OUTCOMES` (float, NaN when missing), :data:`SERIES_OUTCOMES`
    (float arrays of length ``periods``) and ``periods_completed``,
    ``run_wall_s`` from summary.json.
    """
    folder = Path(folder)
    summary = _load_json(folder / "summary.json")
    totals = _load_json(folder / "kpis_totals.json")
    out: dict[str, Any] = {}
    src: dict[str, str] = {}
    _read_series(folder / "kpis.csv", periods, out, src)
    _read_scalars({"summary": summary, "totals": totals}, out, src)
    _scalars_derived(totals, out, src)
    _subsurface_derived(folder, summary, out, src)
    _specific_derived(out, src)
    out["periods_completed"] = _num(_dig(summary, SUMMARY_PERIODS_COMPLETED))
    out["run_wall_s"] = _num(_dig(summary, SUMMARY_WALL_S))
    return out, src


# Each step below fills ``out`` (outcome name -> value) and ``src`` (outcome name -> where it came
# from) for its outcomes; a later step derives what an earlier one left "missing".


def _read_series(kpis_csv: Path, periods: int, out: dict[str, Any], src: dict[str, str]) -> None:
    """The time series of kpis.csv; the GHG reduction derived from the emitted and reference columns
    when the csv has no ``ghg_reduction_pct``."""
    columns, rows = _read_kpis(kpis_csv)
    for name, column in SERIES_COLUMNS.items():
        if column in columns:
            out[name] = _series(rows, column, periods)
            src[name] = f"kpis.csv:{column}"
        else:
            out[name] = np.full(periods, np.nan)
            src[name] = "missing"
    if src["series_ghg_reduction_pct"] == "missing" and {KPI_GHG_EMITTED, KPI_GHG_REFERENCE} <= set(columns):
        emitted = np.nan_to_num(_series(rows, KPI_GHG_EMITTED, periods))
        ref = np.nan_to_num(_series(rows, KPI_GHG_REFERENCE, periods))
        present = ~np.isnan(_series(rows, KPI_GHG_REFERENCE, periods))
        cum_ref = np.cumsum(ref)
        with np.errstate(invalid="ignore", divide="ignore"):
            pct = np.where(cum_ref > 0, 100.0 * np.cumsum(ref - emitted) / cum_ref, np.nan)
        out["series_ghg_reduction_pct"] = np.where(present, pct, np.nan)
        src["series_ghg_reduction_pct"] = (
            f"derived: 100*cumsum({KPI_GHG_REFERENCE}-{KPI_GHG_EMITTED})/cumsum({KPI_GHG_REFERENCE}) of kpis.csv"
        )


def _read_scalars(files: dict[str, dict[str, Any] | None], out: dict[str, Any], src: dict[str, str]) -> None:
    """Each scalar from the first of its :data:`SCALAR_SOURCES` that holds a finite value."""
    for name, candidates in SCALAR_SOURCES.items():
        value, where = math.nan, "missing"
        for file, key in candidates:
            v = _num(_dig(files[file], key))
            if math.isfinite(v):
                value, where = v, f"{'summary.json' if file == 'summary' else 'kpis_totals.json'}:{key}"
                break
        out[name], src[name] = value, where


def _scalars_derived(totals: dict[str, Any] | None, out: dict[str, Any], src: dict[str, str]) -> None:
    """Missing scalars from the last finite value of their series, the GHG reduction [%] from the totals."""
    for name, series in SCALAR_FROM_SERIES.items():
        if src[name] == "missing" and src[series] != "missing":
            finite = out[series][np.isfinite(out[series])]
            if finite.size:
                out[name], src[name] = float(finite[-1]), f"derived: last value of {src[series]}"
    if src["ghg_reduction_pct"] == "missing":
        saved, ref = _num(_dig(totals, TOTALS_SAVED)), _num(_dig(totals, TOTALS_REFERENCE))
        if math.isfinite(saved) and math.isfinite(ref) and ref > 0:
            out["ghg_reduction_pct"] = 100.0 * saved / ref
            src["ghg_reduction_pct"] = f"derived: 100*{TOTALS_SAVED}/{TOTALS_REFERENCE} of kpis_totals.json"


def _subsurface_derived(folder: Path, summary: dict[str, Any] | None, out: dict[str, Any], src: dict[str, str]) -> None:
    """The design thermal and allocated subsurface of runs without permits (every building's doublet
    from the start, from scenario.json) and of older runs (whose allocated volume was the design one)."""
    sc: dict[str, Any] | None = None
    if summary is not None and (SUMMARY_CITY not in summary or src["design_thermal_subsurface_m3"] == "missing"):
        sc = _load_json(folder / "scenario.json")
    d = _num(_dig(sc, f"{SCENARIO_BUILDINGS}.{SCENARIO_SPACING_FACTOR}"))
    share = (0.5 * d) ** 2 if math.isfinite(d) else math.nan  # allocated / design thermal volume
    if summary is not None and SUMMARY_CITY not in summary and src["allocated_subsurface_m3"] == "missing":
        # runs without permits: every building's doublet holds its subsurface from the start
        count = _num(_dig(sc, f"{SCENARIO_BUILDINGS}.{SCENARIO_COUNT}"))
        vol = _num(_dig(sc, f"{SCENARIO_BUILDINGS}.{SCENARIO_DESIGN_VOLUME}"))
        if math.isfinite(count) and math.isfinite(vol):
            # the default aquifer's thickness and heat capacity: scenario.json of such runs has no more
            length_m = physics.REFERENCE_AQUIFER_THICKNESS_M
            r = physics.thermal_radius_m(vol, length_m, physics.SAND_AQUIFER_HEAT_CAPACITY_J_PER_M3_K)
            out["design_thermal_subsurface_m3"] = 2 * count * physics.thermal_volume_m3(r, length_m)
            src["design_thermal_subsurface_m3"] = (
                "derived: no permits in this run, every building's two wells (pi R_th^2 H each, scenario.json)"
            )
            if math.isfinite(share):
                out["allocated_subsurface_m3"] = share * out["design_thermal_subsurface_m3"]
                src["allocated_subsurface_m3"] = (
                    "derived: no permits in this run, every building's two wells (pi (d R_th / 2)^2 H each, "
                    "scenario.json)"
                )
    elif src["design_thermal_subsurface_m3"] == "missing" and src["allocated_subsurface_m3"] != "missing":
        # an older run: its city.allocated_subsurface_m3 was the design thermal volume
        out["design_thermal_subsurface_m3"] = out["allocated_subsurface_m3"]
        src["design_thermal_subsurface_m3"] = f"derived: {src['allocated_subsurface_m3']} of an older run"
        out["allocated_subsurface_m3"] = share * out["design_thermal_subsurface_m3"]
        src["allocated_subsurface_m3"] = (
            "derived: (d / 2)^2 x the design thermal volume of an older run (d from scenario.json)"
            if math.isfinite(share)
            else "missing"
        )


def _specific_derived(out: dict[str, Any], src: dict[str, str]) -> None:
    """The GHG saved per m³ of each volume, where summary.json does not give it."""
    for name, volume in SPECIFIC_OUTCOMES:
        if src[name] == "missing":
            saved, vol = out["ghg_reduction_t"], out[volume]
            if math.isfinite(saved) and math.isfinite(vol) and vol > 0:
                out[name] = saved / vol
                src[name] = f"derived: ghg_reduction_t / {volume}"


def empty_outcomes(periods: int) -> dict[str, Any]:
    """Every outcome NaN (an experiment that produced nothing)."""
    out: dict[str, Any] = {name: math.nan for name in SCALAR_OUTCOMES}
    out.update({name: np.full(periods, np.nan) for name in SERIES_OUTCOMES})
    out.update({"ok": 0.0, "periods_completed": math.nan, "run_wall_s": math.nan})
    return out
