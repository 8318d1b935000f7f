"""Small run and study folders for the ``grid report`` tests, written from real objects without running grid.

:func:`area_run_dir`: the example area's scenario (``scenario.json`` as the
launcher writes it), a ``summary.json`` with its two existing doublets and
one granted by the permit authority, a KPI table and figure, and a
``traffic.mcap`` holding one disturbance field. :func:`fig5_study_dir`: a
``study.csv`` and ``summary.json`` of a two-seed Fig. 5 study.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from grid.protocol import messages as m

ROOT = Path(__file__).resolve().parents[1]
AREA_SCENARIO = ROOT / "examples" / "areas" / "city-block.toml"


def area_run_dir(folder: Path) -> Path:
    from coordinator.permits import PermitAuthority
    from grid.protocol.scenario import load_scenario
    from tests.mcap_fixtures import write_mcap

    folder.mkdir(parents=True, exist_ok=True)
    sc = load_scenario(AREA_SCENARIO)
    (folder / "scenario.json").write_text(json.dumps(sc.to_dict(), indent=1))
    pa = PermitAuthority(sc)
    env = dict(sender="coordinator", run_id="report-test", period=0, sim_time_h=0.0)
    req = m.PermitRequest(**{**env, "sender": "B01"}, agent_id="B01", request_no=0, design_volume_m3=1e5)
    assert pa.decide(req, env).granted
    wells = [
        dict(
            well_id=w.well_id,
            building_id=w.building_id,
            kind=w.kind,
            x_m=w.x_m,
            y_m=w.y_m,
            radius_m=w.radius_m,
            active_from=w.active_from,
            volume_m3=w.volume_m3,
        )
        for w in pa.wells
    ]
    summary = {
        "run_id": "report-test",
        "periods_completed": 4,
        "permits": {"requested": 1, "granted": 1, "denied": 0},
        "wells": wells,
        "well_volumes": [{"well_id": w["well_id"], "realised_radius_m": 0.8 * w["radius_m"]} for w in wells],
        "city": {"active_wells": 6, "permitted_wells": 6, "adopted_buildings": 3, "ghg_reduction_pct": 4.2},
        "outcome": {"max_simulated_disturbance_k": 0.31, "cumulative_net_energy_gj": -12.0},
        "kpi_totals": {"demand_gj": 5000.0, "ates_delivered_gj": 800.0, "ates_share": 0.16, "unmet_gj": 0.0},
        "rules": {"systems": [{"building_id": "B07", "heat_stored_gj": 300.0, "heat_extracted_gj": 280.0}]},
    }
    (folder / "summary.json").write_text(json.dumps(summary))
    # the KPI figure: a small PNG stands in for kpis.png
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 2))
    ax.plot([0, 1, 2, 3], [2, 4, 4, 6], label="active wells")
    fig.savefig(folder / "kpis.png", dpi=60)
    plt.close(fig)
    size = sc.aquifer.size_m
    ny = nx = int(size / sc.aquifer.cell_size_m)
    yy, xx = np.mgrid[0:ny, 0:nx]
    field = np.zeros((ny, nx), dtype=np.float32)
    cell = sc.aquifer.cell_size_m
    for w in wells:
        sign = 1.0 if w["kind"] == "warm" else -1.0
        cx, cy = w["x_m"] / cell, w["y_m"] / cell
        field += sign * 3.0 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 8.0)
    msg = m.AquiferField.from_array(
        field,
        (0.0, size, 0.0, size),
        sender="aquifer",
        run_id="report-test",
        period=3,
        sim_time_h=504.0,
        wall_time_ns=1_767_225_600_000_000_000,
    )
    write_mcap(folder / "traffic.mcap", [(m.Keys("report-test").aquifer_field, msg)])
    return folder


def fig5_study_dir(folder: Path) -> Path:
    from grid.study.fig5_checks import fig5_checks

    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed, base in (("s1", 10), ("s2", 12)):
        for d, wells in ((2.25, base), (3.0, base - 4)):
            for mode, extra in (("off", 0), ("admm", 1)):
                rows.append(
                    {
                        "experiment": f"{d:g}-{mode}-{seed}",
                        "policy": f"{d:g}-{mode}",
                        "scenario": seed,
                        "spacing_factor": d,
                        "coordination": mode,
                        "active_wells": wells + extra,
                        "ghg_reduction_pct": 20.0 + wells,
                        "mean_efficiency": 0.6,
                        "max_simulated_disturbance_k": 0.3 if mode == "admm" else 0.9,
                        "total_cost": 1.0,
                        "specific_ghg_saved_t_per_m3_allocated": 1e-5 * wells,
                        "status": "ok",
                        "reason": "",
                    }
                )
    with open(folder / "study.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary = {
        "study": "fig5-test",
        "description": "two seeds, two spacings, with and without ADMM",
        "base": "default",
        "seeds": 2,
        "levers": ["spacing_factor", "coordination"],
        "experiments": len(rows),
        "checks": fig5_checks(rows, ["spacing_factor", "coordination"]),
    }
    (folder / "summary.json").write_text(json.dumps(summary))
    return folder
