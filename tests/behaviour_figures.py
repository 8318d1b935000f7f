"""The figures that must not change when the code is reorganised (issue: one shape a newcomer can read).

``figures_of_mpc``, ``figures_of_aquifer_demo`` and ``figures_of_smoke_run`` take
the output folder of ``grid mpc --preset paper2016 --weeks 104``, ``grid
aquifer demo`` and ``grid run smoke`` and keep every number that describes
the result (no timings, pids, run ids or paths). ``tests/data/behaviour_baseline.json``
holds them as recorded before the move; ``python -m tests.behaviour_figures
MPC_DIR AQ_DIR SMOKE_DIR`` prints them in the same form to record a new
baseline deliberately.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

BASELINE = Path(__file__).parent / "data" / "behaviour_baseline.json"

_MPC_KEYS = (
    "A",
    "B",
    "alpha",
    "cop",
    "warm_season_rel_gap",
    "cold_season_rel_gap_qth",
    "cold_season_rel_gap_qs",
    "warm_weeks",
    "cold_weeks",
    "storing_weeks",
    "both_modes_weeks",
    "backup_total_gj",
    "electricity_total_gj",
    "status_counts",
    "q_s_final_gj",
)
_WELL_KEYS = (
    "recovery_efficiency",
    "max_thermal_radius_volume_m",
    "max_thermal_radius_field_m",
    "injected_energy_gj",
    "extracted_energy_gj",
)
_OUTCOME_KEYS = (
    "cumulative_net_energy_gj",
    "max_planned_disturbance_k",
    "periods",
    "rounds_median",
    "total_cost",
    "periods_fallback",
    "max_interaction_violation_k",
)
_CITY_KEYS = (
    "active_wells",
    "adopted_buildings",
    "ghg_reduction_t",
    "ghg_reduction_pct",
    "allocated_subsurface_m3",
    "subsurface_use_fraction",
    "permitted_wells",
)


def _read(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def figures_of_mpc(out: Path) -> dict[str, Any]:
    s = _read(out / "summary.json")
    return {k: s[k] for k in _MPC_KEYS}


def figures_of_aquifer_demo(out: Path) -> dict[str, Any]:
    s = _read(out / "summary.json")
    return {
        "wells": {w: {k: v[k] for k in _WELL_KEYS} for w, v in s["wells"].items()},
        "max_subsurface_use_fraction": s["max_subsurface_use_fraction"],
        "G": s["interaction"]["G"],
    }


def figures_of_smoke_run(out: Path) -> dict[str, Any]:
    s = _read(out / "summary.json")
    return {
        "periods_completed": s["periods_completed"],
        "outcome": {k: s["outcome"][k] for k in _OUTCOME_KEYS},
        "kpi_totals": s["kpi_totals"],
        "city": {k: s["city"][k] for k in _CITY_KEYS},
        "wells": [{k: w[k] for k in ("well_id", "x_m", "y_m", "radius_m", "active_from")} for w in s["wells"]],
        "published": {k.replace(s["run_id"], "RUN"): n for k, n in sorted(s["published"].items())},
    }


def main(argv: list[str]) -> int:
    mpc, aq, smoke = (Path(a) for a in argv)
    print(
        json.dumps(
            {
                "mpc": figures_of_mpc(mpc),
                "aquifer_demo": figures_of_aquifer_demo(aq),
                "smoke_run": figures_of_smoke_run(smoke),
            },
            indent=1,
            sort_keys=True,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
