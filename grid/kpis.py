"""Key performance indicators of a run, computed from its MCAP trace.

One row per period (``kpis.csv``):

=========================  =====================================================
``period``                 period index k
``agents_applied``         agents whose ``Applied`` of k is in the trace
``demand_gj``              sum of |demand| of those agents [GJ]
``ates_delivered_gj``      heat + cold delivered by the ATES systems [GJ]
``backup_gj``              demand left to backup boilers / chillers [GJ]
``demand_met_frac``        (ATES + backup) / demand (1 = every demand met)
``ates_share``             ATES / demand
``electricity_gj``         heat-pump + groundwater-pump electricity [GJ]
``ghg_emitted_t``          CO2 of electricity, backup boiler gas and backup
                           chiller electricity [t]
``ghg_reference_t``        CO2 of the conventional system (gas boiler for heat,
                           electric chiller for cold) for the same demand [t]
``max_coupling_residual_k`` largest planned interaction disturbance above the
                           limit, max(0, dT - dT_max) [K], from the Decision
``net_energy_gj``          cumulative applied net energy B*u of the area [GJ]
``rounds``                 coordination rounds after the first plans
``missing_agents``         agents without a plan by the deadline
``local_only``             agents that applied without a coordinator decision
``wall_ms``                wall time of the period (coordinator's figure, else
                           clock to clock)
=========================  =====================================================

Emission factors and efficiencies come from the scenario's ``[ghg]`` section.
"""

from __future__ import annotations

import collections
import csv
import json
import logging
from pathlib import Path
from typing import Any

from grid import messages as m
from grid.recorder import iter_messages
from grid.scenario import Scenario

log = logging.getLogger(__name__)

KWH_PER_GJ = 1e9 / 3.6e6

COLUMNS = [
    "period", "agents_applied", "demand_gj", "ates_delivered_gj", "backup_gj", "demand_met_frac", "ates_share",
    "electricity_gj", "ghg_emitted_t", "ghg_reference_t", "max_coupling_residual_k", "net_energy_gj", "rounds",
    "missing_agents", "local_only", "wall_ms",
]


def ghg_t(demand_gj: float, backup_gj: float, electricity_gj: float, ghg) -> tuple[float, float]:
    """(emitted, reference) tonnes CO2 of one agent-period."""
    el = ghg.electricity_kg_co2_per_kwh
    gas = ghg.gas_kg_co2_per_kwh
    if demand_gj > 0:  # heat: backup from a gas boiler
        backup_kg = backup_gj * KWH_PER_GJ / ghg.boiler_efficiency * gas
        ref_kg = demand_gj * KWH_PER_GJ / ghg.boiler_efficiency * gas
    else:  # surplus heat / cooling: backup from an electric chiller
        backup_kg = backup_gj * KWH_PER_GJ / ghg.chiller_eer * el
        ref_kg = -demand_gj * KWH_PER_GJ / ghg.chiller_eer * el
    emitted = electricity_gj * KWH_PER_GJ * el + backup_kg
    return emitted / 1000.0, ref_kg / 1000.0


def kpi_rows(mcap_path: str | Path, scenario: Scenario, coordinator_periods: list[dict] | None = None) -> list[dict[str, Any]]:
    applied: dict[int, list[m.Applied]] = collections.defaultdict(list)
    decisions: dict[int, m.Decision] = {}
    clocks: dict[int, int] = {}
    end_ns = None
    for topic, schema, log_time, publish_time, data in iter_messages(mcap_path):
        if schema not in ("Applied", "Decision", "Clock", "RunEnd"):
            continue
        try:
            msg = m.decode(data)
        except Exception:
            continue
        if isinstance(msg, m.Applied):
            applied[msg.period].append(msg)
        elif isinstance(msg, m.Decision):
            decisions[msg.period] = msg
        elif isinstance(msg, m.Clock):
            clocks[msg.period] = msg.wall_time_ns
        elif isinstance(msg, m.RunEnd):
            end_ns = msg.wall_time_ns
    wall_by_period = {int(p["period"]): float(p["wall_ms"]) for p in (coordinator_periods or [])}
    limit = scenario.coordination.interaction_limit_k
    rows = []
    net = 0.0
    for k in sorted(set(applied) | set(decisions)):
        aps = applied.get(k, [])
        demand = sum(abs(a.demand_gj) for a in aps)
        delivered = sum(a.delivered_heat_gj + a.delivered_cold_gj for a in aps)
        backup = sum(a.backup_gj for a in aps)
        elec = sum(a.electricity_gj for a in aps)
        emitted = ref = 0.0
        for a in aps:
            e, r = ghg_t(a.demand_gj, a.backup_gj, a.electricity_gj, scenario.ghg)
            emitted += e
            ref += r
        net += sum(a.energy_in_gj for a in aps)
        dec = decisions.get(k)
        wall = wall_by_period.get(k)
        if wall is None and k in clocks:
            nxt = clocks.get(k + 1, end_ns)
            wall = (nxt - clocks[k]) / 1e6 if nxt else float("nan")
        rows.append(dict(
            period=k, agents_applied=len(aps), demand_gj=demand, ates_delivered_gj=delivered, backup_gj=backup,
            demand_met_frac=(delivered + backup) / demand if demand > 0 else 1.0,
            ates_share=delivered / demand if demand > 0 else 0.0,
            electricity_gj=elec, ghg_emitted_t=emitted, ghg_reference_t=ref,
            max_coupling_residual_k=max(0.0, dec.max_planned_disturbance_k - limit) if dec else 0.0,
            net_energy_gj=net, rounds=dec.rounds_used if dec else 0,
            missing_agents=" ".join(dec.missing_agents) if dec else "",
            local_only=sum(1 for a in aps if a.local_only),
            wall_ms=wall if wall is not None else float("nan"),
        ))
    return rows


def write_csv(rows: list[dict[str, Any]], path: str | Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def plot(rows: list[dict[str, Any]], path: str | Path, title: str = "") -> None:
    """One PNG with the KPI panels (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    k = np.array([r["period"] for r in rows])
    col = lambda name: np.array([float(r[name]) for r in rows])  # noqa: E731
    fig, ax = plt.subplots(2, 3, figsize=(15, 8), constrained_layout=True)
    a = ax[0, 0]
    a.plot(k, col("demand_gj"), label="|demand|")
    a.plot(k, col("ates_delivered_gj"), label="ATES delivered")
    a.plot(k, col("backup_gj"), label="backup")
    a.set_ylabel("GJ per period"); a.set_title("demand met"); a.legend()
    a = ax[0, 1]
    a.plot(k, col("electricity_gj"), color="tab:purple")
    a.set_ylabel("GJ per period"); a.set_title("electricity (heat pumps + pumps)")
    a = ax[0, 2]
    a.plot(k, np.cumsum(col("ghg_emitted_t")), label="ATES grid")
    a.plot(k, np.cumsum(col("ghg_reference_t")), label="conventional")
    a.set_ylabel("t CO2 (cumulative)"); a.set_title("GHG emitted"); a.legend()
    a = ax[1, 0]
    a.plot(k, col("max_coupling_residual_k"), color="tab:red", label="interaction residual [K]")
    a2 = a.twinx()
    a2.plot(k, col("net_energy_gj"), color="tab:gray", label="net energy [GJ]")
    a.set_title("coupling"); a.set_ylabel("K"); a2.set_ylabel("GJ")
    a = ax[1, 1]
    a.step(k, col("rounds"), where="mid")
    a.set_title("coordination rounds"); a.set_ylabel("rounds")
    a = ax[1, 2]
    a.plot(k, col("wall_ms"))
    a.set_title("wall time per period"); a.set_ylabel("ms")
    for a in ax.ravel():
        a.set_xlabel("period")
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def totals(rows: list[dict[str, Any]]) -> dict[str, float]:
    s = lambda name: float(sum(r[name] for r in rows))  # noqa: E731
    demand = s("demand_gj")
    return dict(
        demand_gj=demand, ates_delivered_gj=s("ates_delivered_gj"), backup_gj=s("backup_gj"),
        electricity_gj=s("electricity_gj"), ghg_emitted_t=s("ghg_emitted_t"), ghg_reference_t=s("ghg_reference_t"),
        ghg_saved_t=s("ghg_reference_t") - s("ghg_emitted_t"),
        ates_share=s("ates_delivered_gj") / demand if demand else 0.0,
    )


def write_kpis(mcap_path: str | Path, scenario: Scenario, out_dir: str | Path,
               coordinator_periods: list[dict] | None = None, title: str = "") -> dict[str, Any]:
    """kpis.csv + kpis.png into ``out_dir``; returns the totals."""
    out = Path(out_dir)
    rows = kpi_rows(mcap_path, scenario, coordinator_periods)
    write_csv(rows, out / "kpis.csv")
    if rows:
        try:
            plot(rows, out / "kpis.png", title)
        except Exception:  # plotting must never lose a run's other outputs
            log.exception("KPI plot failed")
    tot = totals(rows)
    (out / "kpis_totals.json").write_text(json.dumps(tot, indent=1))
    return tot
