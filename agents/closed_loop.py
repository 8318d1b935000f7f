"""Algorithm 1 of the paper: the MPC in closed loop, one row per period.

1. start from the measured state Q_s,0 = x0;
2. solve (4) over the next N periods of the demand forecast;
3. apply the first move u_0 (with its modes) to the plant, eq. (3);
4. measure the new state and the next forecast window; go to 2.

The plan step is :func:`agents.step.solve_plan` and the plant step
:func:`agents.plant.apply_flow` -- the same two functions the building
process uses -- with the control model itself as the plant and, by
default, a perfect forecast, as in the paper's Section 2.3. With another
``forecast`` (:class:`agents.forecast.ForecastSpec` and a climatology) the
MPC plans on :func:`agents.forecast.forecast_window` while the plant serves
the actual demand; the backup meets what the forecast missed
(``unplanned_backup_gj``). When a solve fails
(:class:`grid.errors.SolverError`, including infeasibility) the loop applies
the safe fallback move -- storing mode, u = 0, the backup covers the week's
demand -- and the row's ``status`` reads ``fallback:<solver status>``.
"""

from __future__ import annotations

import csv
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from agents import ates_model as am
from agents.ates_model import AtesParams
from agents.forecast import PERFECT, ForecastSpec, forecast_window, unforeseen_gj
from agents.mpc import CostWeights, MpcController
from agents.plant import PlantOutcome, apply_flow
from agents.scenario_mpc import ScenarioMpcController
from agents.step import PlanResult, solve_plan
from grid.errors import ConfigError, require_finite_array

log = logging.getLogger(__name__)

#: trajectory.csv columns, in order. Energies in GJ per period, u in m3/h,
#: q_s at the start of the period, u / q_th / backup during it.
CSV_COLUMNS = (
    "week",
    "demand",
    "q_s",
    "q_th",
    "u",
    "s_h",
    "s_n",
    "status",
    "solve_ms",
    "solver_ms",
    "energy_in",
    "backup",
    "electricity",
    "cost",
)


@dataclass
class ClosedLoopResult:
    """Per-period arrays of one closed-loop run (length = weeks)."""

    params: AtesParams
    weights: CostWeights
    horizon: int
    demand_gj: np.ndarray
    q_s_gj: np.ndarray  # at the start of each period
    q_th_gj: np.ndarray
    u_m3_per_h: np.ndarray
    s_h: np.ndarray
    s_n: np.ndarray
    energy_in_gj: np.ndarray
    backup_gj: np.ndarray
    electricity_gj: np.ndarray
    cost: np.ndarray
    solve_ms: np.ndarray
    solver_ms: np.ndarray
    status: list[str]
    q_s_final_gj: float
    #: what the MPC forecast for each period's demand (the first step of its window) [GJ]
    forecast_gj: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: heat + cold the ATES delivered to the building [GJ, >= 0]
    delivered_gj: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: backup that met demand the forecast did not foresee [GJ, >= 0] (agents.forecast.unforeseen_gj)
    unplanned_backup_gj: np.ndarray = field(default_factory=lambda: np.zeros(0))
    forecast: str = "perfect"

    @property
    def weeks(self) -> int:
        return int(self.demand_gj.size)

    def rows(self) -> list[dict[str, Any]]:
        """One dict per period with the :data:`CSV_COLUMNS` keys (plus well volumes
        when the preset models them)."""
        out = []
        vols = None
        if self.params.well_volume_m3 is not None:
            vols = am.well_volumes_m3(self.q_s_gj, self.params)
        for k in range(self.weeks):
            row = {
                "week": k,
                "demand": float(self.demand_gj[k]),
                "q_s": float(self.q_s_gj[k]),
                "q_th": float(self.q_th_gj[k]),
                "u": float(self.u_m3_per_h[k]),
                "s_h": int(round(self.s_h[k])),
                "s_n": int(round(self.s_n[k])),
                "status": self.status[k],
                "solve_ms": float(self.solve_ms[k]),
                "solver_ms": float(self.solver_ms[k]),
                "energy_in": float(self.energy_in_gj[k]),
                "backup": float(self.backup_gj[k]),
                "electricity": float(self.electricity_gj[k]),
                "cost": float(self.cost[k]),
            }
            if self.forecast_gj.size:
                row["forecast"] = float(self.forecast_gj[k])
                row["unplanned_backup"] = float(self.unplanned_backup_gj[k])
            if vols is not None:
                row["v_warm_m3"] = float(vols[0][k])
                row["v_cold_m3"] = float(vols[1][k])
            out.append(row)
        return out

    def write_csv(self, path: str | Path) -> Path:
        path = Path(path)
        rows = self.rows()
        columns = list(rows[0].keys()) if rows else list(CSV_COLUMNS)
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns)
            writer.writeheader()
            for row in rows:
                writer.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in row.items()})
        return path

    def summary(self) -> dict[str, Any]:
        """The reproduction figures (paper Section 2.3) and run statistics."""
        p = self.params
        statuses: dict[str, int] = {}
        for s in self.status:
            statuses[s] = statuses.get(s, 0) + 1
        ok = np.array([not s.startswith("fallback") for s in self.status])
        return {
            "preset": p.name,
            "energy_unit": "GJ",
            "flow_unit": "m3/h",
            "period_h": p.tau_h,
            "weeks": self.weeks,
            "horizon": self.horizon,
            "A": p.loss_a,
            "B": p.b_gj_h_per_m3,
            "B_unit": "GJ*h/m3 (GJ per period per m3/h)",
            "alpha": p.alpha,
            "cop": p.cop,
            "q_bounds_gj": [p.q_min_gj, p.q_max_gj],
            "u_bounds_m3_per_h": [p.u_min_m3_per_h, p.u_max_m3_per_h],
            "weights": self.weights.as_dict(),
            "warm_season_rel_gap": rel_gap(self.demand_gj, self.q_th_gj, self.demand_gj < 0),
            "cold_season_rel_gap_qth": rel_gap(self.demand_gj, self.q_th_gj, self.demand_gj > 0),
            "cold_season_rel_gap_qs": rel_gap(self.demand_gj, self.q_s_gj, self.demand_gj > 0),
            "warm_weeks": int(np.sum(self.demand_gj < 0)),
            "cold_weeks": int(np.sum(self.demand_gj > 0)),
            "storing_weeks": int(np.sum(self.demand_gj == 0)),
            "both_modes_weeks": int(np.sum((self.s_h > 0.5) & (self.s_n > 0.5))),
            "backup_total_gj": float(np.sum(np.abs(self.backup_gj))),
            "electricity_total_gj": float(np.sum(self.electricity_gj)),
            "solve_ms_median": float(np.median(self.solve_ms[ok])) if ok.any() else float("nan"),
            "solver_ms_median": float(np.median(self.solver_ms[ok])) if ok.any() else float("nan"),
            "solve_ms_max": float(np.max(self.solve_ms)) if self.weeks else float("nan"),
            "status_counts": statuses,
            "q_s_final_gj": self.q_s_final_gj,
            "forecast": self.forecast,
            "forecast_error_gj": float(np.sum(np.abs(self.demand_gj - self.forecast_gj)))
            if self.forecast_gj.size
            else 0.0,
            "unplanned_backup_gj": float(np.sum(self.unplanned_backup_gj)),
        }


def rel_gap(demand_gj: ArrayLike, supplied_gj: ArrayLike, mask: np.ndarray) -> float:
    """mean |demand + supplied| / mean |demand| over the masked periods (NaN if none)."""
    d = np.asarray(demand_gj, dtype=float)[mask]
    if d.size == 0 or not np.any(d):
        return float("nan")
    x = np.asarray(supplied_gj, dtype=float)[mask]
    return float(np.mean(np.abs(d + x)) / np.mean(np.abs(d)))


#: the closed loop's per-period columns (names of :func:`_record` and :func:`_result`)
_COLUMNS = ("q_s", "q_th", "u", "s_h", "s_n", "e_in", "backup", "elec", "cost", "ms", "sms", "fc", "dlv", "unp")


def _checked_inputs(
    demand_gj: ArrayLike,
    q_s0_gj: float,
    need: int,
    forecast: ForecastSpec,
    climatology_gj: ArrayLike | None,
) -> tuple[np.ndarray, float, np.ndarray | None]:
    """The demand, the initial state and the climatology, checked (``need`` periods of each)."""
    d_all = require_finite_array("demand_gj", demand_gj)
    if d_all.size < need:
        raise ConfigError("len(demand_gj)", d_all.size, f">= weeks + horizon - 1 = {need}")
    q = require_finite_array("q_s0_gj", [q_s0_gj], 1)[0]
    clim = None
    if not forecast.perfect:
        if climatology_gj is None:
            raise ConfigError("climatology_gj", None, f"a climatology for forecast {forecast.kind!r}")
        clim = require_finite_array("climatology_gj", climatology_gj)
        if clim.size < need:
            raise ConfigError("len(climatology_gj)", clim.size, f">= weeks + horizon - 1 = {need}")
    return d_all, float(q), clim


def _record(
    cols: dict[str, np.ndarray], t: int, q: float, d_t: float, window: np.ndarray, plan: PlanResult, out: PlantOutcome
) -> None:
    """Period t's row: the measured state, the plan's solve and what the plant did."""
    cols["cost"][t] = math.nan if plan.failed else plan.cost
    cols["ms"][t] = plan.solve_ms  # for a failed solve: the time spent failing
    cols["sms"][t] = plan.solver_ms
    cols["q_s"][t] = q
    cols["q_th"][t] = out.thermal_output_gj
    cols["u"][t], cols["s_h"][t], cols["s_n"][t] = out.u_m3_per_h, out.s_h, out.s_n
    cols["e_in"][t] = out.energy_in_gj
    # the paper's mismatch Q_b = d + Q_th (signed like the demand; < 0 is an oversupply)
    cols["backup"][t] = d_t + out.thermal_output_gj
    cols["elec"][t] = out.electricity_gj
    cols["fc"][t] = window[0]
    cols["dlv"][t] = out.delivered_heat_gj + out.delivered_cold_gj
    cols["unp"][t] = min(out.backup_gj, unforeseen_gj(d_t, window[0]))


def run_closed_loop(
    params: AtesParams,
    demand_gj: ArrayLike,
    weeks: int,
    *,
    q_s0_gj: float = 0.0,
    horizon: int | None = None,
    weights: CostWeights | None = None,
    controller: MpcController | ScenarioMpcController | None = None,
    forecast: ForecastSpec = PERFECT,
    climatology_gj: ArrayLike | None = None,
    **controller_kwargs: Any,
) -> ClosedLoopResult:
    """Run Algorithm 1 for ``weeks`` periods.

    ``demand_gj`` (the actual demand the plant serves) must cover ``weeks +
    N - 1`` periods (the last forecast window), and so must
    ``climatology_gj`` for a ``forecast`` other than perfect. A
    ``controller`` may be passed in (its params and horizon are then used);
    otherwise one is built once here and re-solved each period.
    """
    weeks = am.require_int("weeks", weeks, 1)
    if controller is None:
        controller = MpcController(params, horizon=horizon, weights=weights, **controller_kwargs)
    p, N = controller.params, controller.horizon
    d_all, q, clim = _checked_inputs(demand_gj, q_s0_gj, weeks + N - 1, forecast, climatology_gj)
    cols = {k: np.zeros(weeks) for k in _COLUMNS}
    status: list[str] = []
    for t in range(weeks):
        window = forecast_window(forecast, t, N, actual_gj=d_all, climatology_gj=clim)
        d_t = float(d_all[t])  # the plant serves the actual demand
        new_period = getattr(controller, "new_period", None)
        if new_period is not None:  # the scenario MPC draws this period's scenarios (agents.scenario_mpc)
            new_period(t)
        plan = solve_plan(controller, q, window, label=f"week {t}")
        status.append(plan.status)
        out = apply_flow(p, q, float(plan.u_m3_per_h[0]), d_t, modes=(plan.s_h[0], plan.s_n[0]))
        _record(cols, t, q, d_t, window, plan, out)
        q = out.q_next_gj
    return ClosedLoopResult(
        params=p,
        weights=controller.weights,
        horizon=N,
        demand_gj=d_all[:weeks].copy(),
        q_s_gj=cols["q_s"],
        q_th_gj=cols["q_th"],
        u_m3_per_h=cols["u"],
        s_h=cols["s_h"],
        s_n=cols["s_n"],
        energy_in_gj=cols["e_in"],
        backup_gj=cols["backup"],
        electricity_gj=cols["elec"],
        cost=cols["cost"],
        solve_ms=cols["ms"],
        solver_ms=cols["sms"],
        status=status,
        q_s_final_gj=q,
        forecast_gj=cols["fc"],
        delivered_gj=cols["dlv"],
        unplanned_backup_gj=cols["unp"],
        forecast=forecast.kind,
    )


__all__ = ["ClosedLoopResult", "run_closed_loop", "rel_gap", "CSV_COLUMNS"]
