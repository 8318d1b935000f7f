"""``kpis.png``: the KPI panels of a run (matplotlib, Agg), drawn from the rows of :mod:`grid.record.kpis`.

The top row is the paper's Fig. 5 (active wells, GHG reduction, individual
efficiency over time); below it the demand met, the energies and GHG, the
coordination's disturbances and rounds, and the weather and demand the
buildings planned on. Each row of panels is one function of the rows.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:  # matplotlib is imported when a plot is drawn
    from matplotlib.axes import Axes

Series = npt.NDArray[np.float64]


class Columns:
    """The KPI rows' columns as float arrays over the periods (``k``)."""

    def __init__(self, rows: list[dict[str, Any]]) -> None:
        self.rows = rows
        self.k = np.array([r["period"] for r in rows])

    def col(self, name: str) -> Series:
        """The column ``name`` (every row has it)."""
        return np.array([float(r[name]) for r in self.rows])

    def opt(self, name: str) -> Series:
        """The column ``name``, all NaN when the rows do not carry it (rows of older runs)."""
        return self.col(name) if name in self.rows[0] else np.full(len(self.rows), np.nan)


def plot(
    rows: list[dict[str, Any]], path: str | Path, title: str = "", interaction_limit_k: float | None = None
) -> None:
    """One PNG with the KPI panels (matplotlib, Agg); the top row is the paper's Fig. 5
    (active wells, GHG reduction, individual efficiency over time)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = Columns(rows)
    # fixed margins instead of constrained_layout: its layout solver was most of the
    # figure's 1.4-1.7 s (0.7-0.9 s so), and every run writes this figure at its end
    fig, ax = plt.subplots(4, 3, figsize=(16, 14.5))
    fig.subplots_adjust(left=0.05, right=0.96, bottom=0.04, top=0.93, wspace=0.28, hspace=0.32)
    fig5_panels(ax[0, 0], ax[0, 1], ax[0, 2], c)
    energy_panels(ax[1, 0], ax[1, 1], ax[1, 2], c)
    coordination_panels(ax[2, 0], ax[2, 1], ax[2, 2], c, interaction_limit_k)
    demand_model_panels(ax[3, 0], ax[3, 1], ax[3, 2], c)
    for a in ax.ravel():
        a.set_xlabel("period")
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def fig5_panels(wells: Axes, ghg: Axes, efficiency: Axes, c: Columns) -> None:
    """The paper's Fig. 5: active wells and permits, GHG reduction, individual efficiency."""
    k = c.k
    wells.plot(k, c.col("active_wells"), color="tab:blue", label="active wells")
    wells.plot(k, c.col("permits_granted") * 2, color="tab:blue", ls=":", label="permitted wells")
    wells.plot(k, c.col("permits_denied"), color="tab:red", ls="--", label="permits denied")
    wells.set_ylabel("wells / permits")
    wells.set_title("active wells (Fig. 5a)")
    wells.legend()
    ghg.plot(k, c.col("ghg_reduction_pct"), color="tab:green")
    ghg.set_ylabel("% of the conventional reference (cumulative)")
    ghg.set_title("GHG reduction (Fig. 5b)")
    tonnes = ghg.twinx()
    tonnes.plot(k, c.col("ghg_reduction_t"), color="tab:gray", ls=":")
    tonnes.set_ylabel("t CO2 saved (dotted)")
    efficiency.plot(k, c.col("mean_efficiency"), color="tab:purple", label="recovery efficiency, last full year")
    efficiency.plot(
        k, c.col("ground_per_nominal"), color="tab:orange", alpha=0.6, label="ground energy per m³ / nominal"
    )
    efficiency.set_ylim(-0.2, 1.2)
    efficiency.set_title("individual efficiency (Fig. 5c)")
    efficiency.legend()


def energy_panels(demand: Axes, electricity: Axes, ghg: Axes, c: Columns) -> None:
    """The demand met, the electricity and the GHG emitted against the conventional system."""
    k = c.k
    demand.plot(k, c.col("demand_gj"), label="|demand|")
    demand.plot(k, c.col("ates_delivered_gj"), label="ATES delivered")
    demand.plot(k, c.col("backup_gj"), label="backup")
    if c.col("unmet_gj").any():
        demand.plot(k, c.col("unmet_gj"), label="unmet", color="tab:red")
    demand.set_ylabel("GJ per period")
    demand.set_title("demand met")
    demand.legend()
    electricity.plot(k, c.col("electricity_gj"), color="tab:purple")
    electricity.set_ylabel("GJ per period")
    electricity.set_title("electricity (heat pumps + pumps)")
    ghg.plot(k, np.cumsum(c.col("ghg_emitted_t")), label="ATES grid")
    ghg.plot(k, np.cumsum(c.col("ghg_reference_t")), label="conventional")
    ghg.set_ylabel("t CO2 (cumulative)")
    ghg.set_title("GHG emitted")
    ghg.legend()


def coordination_panels(
    disturbance: Axes, net: Axes, rounds: Axes, c: Columns, interaction_limit_k: float | None
) -> None:
    """The largest interaction disturbance (planned, predicted, simulated), the net energy, the rounds."""
    k = c.k
    disturbance.plot(k, c.col("planned_disturbance_k"), label="planned, over the horizon")
    disturbance.plot(k, c.col("predicted_disturbance_k"), label="predicted one period ahead")
    disturbance.plot(k, c.col("simulated_disturbance_k"), label="simulated (aquifer field)", ls=":")
    if interaction_limit_k is not None:
        disturbance.axhline(interaction_limit_k, color="tab:red", ls="--", label="limit")
    disturbance.set_ylabel("K")
    disturbance.set_title("largest interaction disturbance")
    disturbance.legend()
    net.plot(k, c.col("net_energy_gj"), color="tab:gray")
    net.set_ylabel("GJ")
    net.set_title("cumulative net energy of the area")
    rounds.step(k, c.col("rounds"), where="mid")
    rounds.set_title("coordination rounds")
    rounds.set_ylabel("rounds")


def demand_model_panels(weather: Axes, forecast: Axes, peaks: Axes, c: Columns) -> None:
    """The weather and the demand the buildings planned on (docs/demand.md)."""
    k = c.k
    weather.plot(k, c.opt("outdoor_temp_c"), color="tab:red")
    weather.set_ylabel("°C")
    weather.set_title("outdoor temperature (period mean)")
    if np.isnan(c.opt("outdoor_temp_c")).all():
        weather.text(0.5, 0.5, "no weather in this demand model", ha="center", va="center", transform=weather.transAxes)
    forecast.plot(k, c.col("demand_gj"), label="|demand|, actual")
    forecast.plot(k, c.opt("forecast_gj"), label="|demand|, forecast (lead 1)", ls="--")
    forecast.set_ylabel("GJ per period")
    forecast.set_title("demand: actual and forecast")
    forecast.legend()
    peaks.plot(k, c.opt("heat_peak_gj_per_h"), color="tab:red", label="heating")
    peaks.plot(k, c.opt("cool_peak_gj_per_h"), color="tab:blue", label="cooling")
    peaks.set_ylabel("GJ/h (sum of the buildings' peak hours)")
    peaks.set_title("peak hour of the period")
    if np.isnan(c.opt("heat_peak_gj_per_h")).all() and np.isnan(c.opt("cool_peak_gj_per_h")).all():
        peaks.text(
            0.5, 0.5, "no hourly demand in this demand model", ha="center", va="center", transform=peaks.transAxes
        )
        peaks.set_xlim(forecast.get_xlim())
    else:
        peaks.legend()
