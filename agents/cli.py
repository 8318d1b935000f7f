"""``grid mpc``: the single-building MPC reproduction (paper Section 2.3, Fig. 3).

Registered through the ``grid.commands`` entry point; ``grid.cli.main`` turns a
:class:`grid.errors.ConfigError` into a one-line message and exit status 2.

Writes into ``--out``: ``trajectory.csv`` (one row per week), ``summary.json``
(the reproduction figures) and ``fig3.png`` (the paper's Fig. 3 panels).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from grid.errors import ConfigError, require_finite, require_range

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from agents.ates_model import AtesParams

log = logging.getLogger(__name__)

DEMAND_MODELS = ("paper", "degree-days")

#: Demand scale per preset: the artificial profile / degree-day coefficients
#: are sized for paper2016 (peak heat ~60 GJ/week); the physical doublet
#: (up to ~750 GJ/week of heat at 100 m3/h) serves a building 8x larger.
DEFAULT_DEMAND_SCALE = {"paper2016": 1.0, "physical": 8.0}


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``mpc`` sub-command."""
    p = subparsers.add_parser(
        "mpc",
        help="run the single-building MIQP MPC in closed loop (paper Fig. 3)",
        description="Closed-loop MPC of one ATES doublet (Rostampour et al. 2016, Algorithm 1). "
        "Energies in GJ per week, pump flow in m3/h.",
    )
    p.add_argument("--preset", default="paper2016", help="parameter preset: paper2016 (default) or physical")
    p.add_argument("--weeks", type=int, default=104, help="closed-loop periods to simulate (default 104)")
    p.add_argument("--out", default="logs/mpc", help="output directory (created if missing)")
    p.add_argument("--horizon", type=int, default=None, help="prediction horizon N (default: the preset's, 45)")
    p.add_argument("--q0", type=float, default=0.0, help="initial stored energy Q_s,0 [GJ] (default 0)")
    p.add_argument("--demand", default="paper", help="demand model: paper (default) or degree-days")
    p.add_argument("--demand-scale", type=float, default=None, help="multiply the demand (default: per preset)")
    p.add_argument("--seed", type=int, default=0, help="seed of the degree-day weather and noise (default 0)")
    p.add_argument("--mip-gap", type=float, default=1e-3, help="SCIP limits/gap (default 1e-3)")
    p.add_argument("--time-limit", type=float, default=10.0, help="SCIP limits/time per step [s] (default 10)")
    p.set_defaults(func=run_mpc_command)


def _demand(args: argparse.Namespace, params: AtesParams, n: int) -> np.ndarray:
    from agents import demand as dm

    scale = args.demand_scale
    if scale is None:
        scale = DEFAULT_DEMAND_SCALE.get(params.name, 1.0)
    scale = require_range("demand_scale", scale, 0.0, None, low_open=True)
    if args.demand == "paper":
        return dm.paper_profile(n, heat_peak_gj=60.0 * scale, surplus_peak_gj=45.0 * scale)
    if args.demand == "degree-days":
        temp = dm.synthetic_outdoor_temperature_c(n, seed=args.seed)
        return dm.degree_day_demand(temp, heat_gj_per_kd=0.8 * scale, cool_gj_per_kd=2.0 * scale, seed=args.seed + 1)
    raise ConfigError("demand", args.demand, "one of " + ", ".join(DEMAND_MODELS))


def run_mpc_command(args: argparse.Namespace) -> int:
    """Run the closed loop and write trajectory.csv, summary.json, fig3.png."""
    from agents.ates_model import get_preset, require_int
    from agents.closed_loop import run_closed_loop
    from agents.mpc import MpcController
    from agents.plots import plot_fig3

    params = get_preset(args.preset)
    require_int("weeks", args.weeks, 1)
    require_finite("q0", args.q0)
    # validate everything before any work (and before creating the output dir)
    if args.demand not in DEMAND_MODELS:
        raise ConfigError("demand", args.demand, "one of " + ", ".join(DEMAND_MODELS))
    controller = MpcController(params, horizon=args.horizon, mip_gap=args.mip_gap, time_limit_s=args.time_limit)
    demand = _demand(args, params, args.weeks + controller.horizon - 1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    log.info("mpc: preset %s, %d weeks, N = %d", params.name, args.weeks, controller.horizon)
    result = run_closed_loop(params, demand, args.weeks, q_s0_gj=args.q0, controller=controller)
    result.write_csv(out / "trajectory.csv")
    summary = result.summary()
    summary["demand_model"] = args.demand
    summary["findings"] = {
        "warm_season_met_by_ates": _le(summary["warm_season_rel_gap"], 0.01),
        "heat_pump_closes_cold_gap": _lt(summary["cold_season_rel_gap_qth"], summary["cold_season_rel_gap_qs"]),
    }
    text = json.dumps(_finite_or_null(summary), indent=2, default=_json_default, allow_nan=False)
    (out / "summary.json").write_text(text + "\n")
    plot_fig3(result, out / "fig3.png")

    print(
        f"mpc {params.name}: {args.weeks} weeks -> {out}/ "
        f"warm_season_rel_gap={summary['warm_season_rel_gap']:.4g} "
        f"cold_season_rel_gap_qth={summary['cold_season_rel_gap_qth']:.4g} "
        f"cold_season_rel_gap_qs={summary['cold_season_rel_gap_qs']:.4g} "
        f"solve_ms_median={summary['solve_ms_median']:.1f} "
        f"status_counts={summary['status_counts']}"
    )
    return 0


def _le(a: float, b: float) -> bool | None:
    return None if math.isnan(a) else bool(a <= b)


def _lt(a: float, b: float) -> bool | None:
    return None if (math.isnan(a) or math.isnan(b)) else bool(a < b)


def _finite_or_null(obj: Any) -> Any:
    """NaN/inf -> None (null in JSON), recursively."""
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_null(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _json_default(obj: Any) -> float | str:
    try:
        return float(obj)
    except (TypeError, ValueError):
        return str(obj)


__all__ = ["register", "run_mpc_command"]
