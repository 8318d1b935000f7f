"""The aquifer demo: two doublets of different buildings, two years of weekly
seasonal operation (store heat in summer, recover it in winter).

Writes into the output folder:

* ``field.png`` — ΔT maps (end of the last storage summer and end of the
  run) in metres, wells drawn and labelled;
* ``wells.csv`` — one row per well and week;
* ``summary.json`` — per-well yearly recovery efficiency (and per season),
  the largest energy-balance error, the interaction matrix with well ids,
  the backend used;
* ``mf6/`` — the same model as MODFLOW 6 GWF + GWE input (``mfsim.nam``),
  run and compared with the embedded backend when ``mf6`` is on PATH.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aquifer.embedded import EmbeddedAquifer
from aquifer.interaction import interaction_matrix
from aquifer.model import AquiferSpec, Schedule, Well, paper_aquifer, seasonal_schedule
from grid.errors import ConfigError
from grid.physics import PERIOD_H

__all__ = ["demo_spec", "run_demo", "DemoConfig", "CSV_COLUMNS"]

log = logging.getLogger(__name__)

CSV_COLUMNS = (
    "week",
    "well",
    "building",
    "kind",
    "flow_m3_per_h",
    "temp_c",
    "stored_volume_m3",
    "thermal_radius_volume_m",
    "thermal_radius_field_m",
)


@dataclass(frozen=True)
class DemoConfig:
    """Demo settings: grid resolution, length, seasonal volumes per well."""

    cell_size_m: float = 10.0
    weeks: int = 104
    volume_b01_m3: float = 100_000.0
    volume_b02_m3: float = 150_000.0
    warm_temp_c: float = 16.0
    cold_temp_c: float = 8.0
    write_mf6: bool = True
    #: run the written MODFLOW 6 model and compare it with the embedded one (when mf6 is found)
    run_mf6: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.weeks, bool) or not isinstance(self.weeks, int) or not 1 <= self.weeks <= 520:
            raise ConfigError("weeks", self.weeks, "an integer in [1, 520]")


def demo_wells() -> tuple[Well, ...]:
    """Two doublets; warm-cold spacing 160 m within a building (about 3 R_th
    for 100 000 m³), 120 m between opposite wells of different buildings."""
    return (
        Well("b01_w", "b01", 350.0, 420.0, kind="warm"),
        Well("b01_c", "b01", 350.0, 580.0, kind="cold"),
        Well("b02_w", "b02", 470.0, 580.0, kind="warm"),
        Well("b02_c", "b02", 470.0, 420.0, kind="cold"),
    )


def demo_spec(config: DemoConfig = DemoConfig()) -> AquiferSpec:
    wells = demo_wells()
    season_h = 26 * PERIOD_H
    q = {
        w.well_id: (config.volume_b01_m3 if w.building_id == "b01" else config.volume_b02_m3) / season_h for w in wells
    }
    schedule = seasonal_schedule(
        wells,
        n_periods=config.weeks,
        flow_m3_per_h=q,
        warm_temp_c=config.warm_temp_c,
        cold_temp_c=config.cold_temp_c,
        shape="sine",
    )
    return paper_aquifer(config.cell_size_m, wells=wells, schedule=schedule, name="demo")


def _plot(path: Path, panels: list[tuple[str, np.ndarray]], aq: EmbeddedAquifer) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x0, x1, y0, y1 = aq.extent_m
    vmax = max(max(float(np.abs(f).max()) for _, f in panels), 0.5)
    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 5.4), constrained_layout=True)
    axes = np.atleast_1d(axes)
    for ax, (title, field2d) in zip(axes, panels):
        im = ax.imshow(field2d, origin="lower", extent=(x0, x1, y0, y1), cmap="RdBu_r", vmin=-vmax, vmax=vmax)
        ax.contour(
            *aq.cell_centres_m(), field2d, levels=[-0.5, 0.5], colors="0.35", linewidths=0.6, linestyles="dashed"
        )
        for w in aq.wells:
            ax.plot(
                w.x_m,
                w.y_m,
                marker="^" if w.kind == "warm" else "v",
                color="darkred" if w.kind == "warm" else "navy",
                markersize=7,
                markeredgecolor="white",
            )
            ax.annotate(w.well_id, (w.x_m, w.y_m), xytext=(5, 5), textcoords="offset points", fontsize=8)
        ax.set_title(title)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        # zoom on the wells, keep metres
        xs = [w.x_m for w in aq.wells]
        ys = [w.y_m for w in aq.wells]
        pad = 250.0
        ax.set_xlim(max(x0, min(xs) - pad), min(x1, max(xs) + pad))
        ax.set_ylim(max(y0, min(ys) - pad), min(y1, max(ys) + pad))
        ax.set_aspect("equal")
    fig.colorbar(im, ax=list(axes), label="ΔT = T − T_ambient [K]   (dashed: |ΔT| = 0.5 K)", shrink=0.85)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _finite(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 6)


def _simulate(
    aq: EmbeddedAquifer, schedule: Schedule
) -> tuple[list[tuple[Any, ...]], float, dict[str, list[float]], tuple[int, np.ndarray] | None]:
    """The schedule stepped on ``aq``: the CSV rows, the largest subsurface use, each well's
    temperature after every period [°C] and (week, ΔT field) at the end of the last storage summer."""
    spec = aq.spec
    rows = []
    max_use = 0.0
    last_store: tuple[int, np.ndarray] | None = None
    end_temps: dict[str, list[float]] = {w.well_id: [] for w in spec.wells}
    for k in range(schedule.n_periods):
        flows, temps = schedule.period(k)
        res = aq.step(flows, temps, schedule.period_h)
        m = aq.metrics()
        max_use = max(max_use, m.subsurface_use_fraction)
        for wid, series in end_temps.items():
            series.append(res.well_temp_c[wid])
        for wid, wm in m.wells.items():
            rows.append(
                (
                    k + 1,
                    wid,
                    wm.building_id,
                    wm.kind,
                    round(res.well_flow_m3_per_h[wid], 4),
                    round(res.well_temp_c[wid], 4),
                    round(wm.stored_volume_m3, 1),
                    round(wm.thermal_radius_volume_m, 2),
                    round(wm.thermal_radius_field_m, 2),
                )
            )
        # the last week of a storage summer: warm wells injecting now, extracting next week
        warm = [w.well_id for w in aq.wells if w.kind == "warm"]
        nxt = schedule.period(k + 1)[0] if k + 1 < schedule.n_periods else None
        if nxt is not None and any(flows.get(w, 0) > 0 for w in warm) and all(nxt.get(w, 0) <= 0 for w in warm):
            last_store = (k + 1, aq.delta_t_field_k().copy())
    return rows, max_use, end_temps, last_store


def _wells_summary(m: Any, rows: list[tuple[Any, ...]]) -> dict[str, dict[str, Any]]:
    """Per well: its recovery efficiencies, largest thermal radii and energies (``m``: the metrics at the end)."""
    wells_summary = {}
    for wid, wm in m.wells.items():
        hist_r = [r[7] for r in rows if r[1] == wid]
        wells_summary[wid] = {
            "building": wm.building_id,
            "kind": wm.kind,
            "recovery_efficiency": [_finite(x) for x in wm.recovery_efficiency_by_year],
            "recovery_efficiency_by_season": [_finite(x) for x in wm.recovery_efficiency_by_season],
            "recovery_efficiency_so_far": _finite(wm.recovery_efficiency),
            "max_thermal_radius_volume_m": round(max(hist_r), 2),
            "max_thermal_radius_field_m": round(max(r[8] for r in rows if r[1] == wid), 2),
            "injected_energy_gj": round(wm.injected_energy_gj, 3),
            "extracted_energy_gj": round(wm.extracted_energy_gj, 3),
        }
    return wells_summary


def run_demo(out_dir: str | Path, config: DemoConfig = DemoConfig()) -> dict[str, Any]:
    """Run the demo and write its files into ``out_dir``; returns the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    spec = demo_spec(config)
    schedule: Schedule = spec.schedule  # type: ignore[assignment]
    aq = EmbeddedAquifer(spec)
    rows, max_use, end_temps, last_store = _simulate(aq, schedule)
    with open(out / "wells.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(CSV_COLUMNS)
        writer.writerows(rows)

    panels = []
    if last_store is not None:
        panels.append((f"end of storage summer, week {last_store[0]}", last_store[1]))
    panels.append((f"end of run, week {schedule.n_periods}", aq.delta_t_field_k()))
    _plot(out / "field.png", panels, aq)

    t_int = time.perf_counter()
    ids, g = interaction_matrix(spec)
    t_int = time.perf_counter() - t_int

    wells_summary = _wells_summary(aq.metrics(), rows)
    summary: dict[str, Any] = {
        "backend": "embedded",
        "weeks": schedule.n_periods,
        "period_h": schedule.period_h,
        "cell_size_m": spec.grid.cell_size_m,
        "grid_cells": [spec.grid.nlay, spec.grid.ny, spec.grid.nx],
        "substeps_per_period": aq.substeps,
        "advection": aq.advection,
        "ambient_temp_c": spec.properties.ambient_temp_c,
        "wells": wells_summary,
        "max_energy_balance_error": aq.max_energy_balance_error,
        "max_subsurface_use_fraction": round(max_use, 5),
        "interaction": {
            "well_ids": ids,
            "units": "K per GJ stored",
            "G": [[float(f"{v:.6g}") for v in row] for row in g],
            "compute_time_s": round(t_int, 3),
        },
        "mf6": None,
    }
    if config.write_mf6:
        summary["mf6"] = _mf6_part(spec, out / "mf6", aq, end_temps, run=config.run_mf6)
    summary["wall_time_s"] = round(time.perf_counter() - t0, 2)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    log.info("demo written to %s in %.1f s", out, summary["wall_time_s"])
    return summary


def _mf6_part(
    spec: AquiferSpec, ws: Path, aq: EmbeddedAquifer, end_temps: dict[str, list[float]], *, run: bool = True
) -> dict[str, Any]:
    from aquifer import flopy_backend

    if not run or flopy_backend.mf6_available() is None:
        flopy_backend.to_flopy(spec, ws, substeps=aq.substeps)
        reason = "not asked to run (--no-mf6-run)" if not run else "mf6 executable not on PATH"
        return {"input": "mf6/mfsim.nam", "ran": False, "reason": reason}
    res = flopy_backend.run_mf6(spec, ws, substeps=aq.substeps)
    diffs = {
        wid: round(float(np.max(np.abs(res.well_temp_c[wid] - np.asarray(series)))), 4)
        for wid, series in end_temps.items()
    }
    return {"input": "mf6/mfsim.nam", "ran": True, "max_well_temp_abs_diff_k": diffs}
