"""The cost of imperfect foresight: the same city and seed with perfect foresight and with each forecast.

Runs a shipped city scenario (default ``city-smoke``: 3 buildings on plots,
16 weekly periods, horizon 12) with real processes (``grid run``) once per
``mpc.forecast`` -- "perfect", "climatology", "blend" -- everything else the
scenario's (same seed: same weather, demand, layout and adoption draws), and
compares:

* ``forecast_cost_ratio``: the closed-loop cost with the forecast over that
  with perfect foresight, the cost being the applied periods' stage costs
  (the agents' MPC objective on what the plant did) summed over buildings;
* ``ghg_reduction_pct``: the CO2 saved against the conventional reference,
  % of the reference (``summary.json`` ``kpi_totals``);
* ``unplanned_backup_gj``: backup that met demand the forecast did not foresee;
* ``stored_end_gj``: the buildings' stored energy at the end (the stage costs do not price it:
  a run that spent more of its store looks cheaper over a short run) and ``wells`` built
  (the adoption rule's expansion follows the backup share, so it may differ between forecasts);
* the forecast's weekly ``mae_gj`` and ``bias_gj`` (forecast - actual) against
  the actual demand, per building-week: at lead 1 (the week being planned,
  from the ``Applied`` messages) and over the whole horizon (``mae_horizon_gj``,
  every round-0 ``Plan``'s ``forecast_gj`` against the actual demand of the
  weeks it covers inside the run).

    python benchmarks/forecast.py [--scenario city-smoke] [--periods N] [--out DIR]

The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
from pathlib import Path
from typing import Any

from grid.launch.launcher import RunOptions, run
from grid.protocol import messages as m
from grid.protocol.scenario import scenario_path
from grid.record.mcap_reader import iter_messages

KINDS = ("perfect", "climatology", "blend")


def scenario_file(name: str, kind: str, periods: int | None, folder: Path) -> str:
    """The scenario with ``mpc.forecast = kind`` (and ``periods`` replaced), written into ``folder``."""
    path = scenario_path(name)
    text = re.sub(r"(?m)^forecast\s*=.*$\n?", "", path.read_text())
    text, n = re.subn(r"(?m)^\[mpc\]\s*$", f'[mpc]\nforecast = "{kind}"', text)
    if n != 1:
        raise SystemExit(f"{path}: no [mpc] section")
    if periods is not None:
        text, n = re.subn(r"(?m)^periods\s*=\s*\d+", f"periods = {periods}", text)
        if n != 1:
            raise SystemExit(f"{path}: no top-level 'periods = N' line to replace")
    out = folder / f"{path.stem}-{kind}.toml"
    out.write_text(text)
    return str(out)


def trace_figures(run_dir: Path) -> dict[str, Any]:
    """Stage cost, forecast errors at lead 1 and over the horizon, from the run's MCAP."""
    applied: dict[tuple[str, int], m.Applied] = {}
    plans: list[m.Plan] = []
    for _topic, schema, _lt, _pt, data in iter_messages(run_dir):
        if schema not in ("Applied", "Plan"):
            continue
        msg = m.decode(data)
        if isinstance(msg, m.Applied):
            applied[(msg.agent_id, msg.period)] = msg
        elif isinstance(msg, m.Plan) and msg.round == 0 and not msg.local_only and msg.forecast_gj is not None:
            plans.append(msg)
    cost = sum(a.stage_cost or 0.0 for a in applied.values())
    last: dict[str, m.Applied] = {}
    for (agent, _k), a in sorted(applied.items()):
        last[agent] = a
    lead1 = [a.forecast_gj - a.demand_gj for a in applied.values() if a.forecast_gj is not None]
    horizon = []
    for p in plans:
        for h, f in enumerate(p.forecast_gj or []):
            a = applied.get((p.agent_id, p.period + h))
            if a is not None:
                horizon.append(f - a.demand_gj)
    mean = lambda xs: sum(xs) / len(xs) if xs else None  # noqa: E731
    return dict(
        closed_loop_cost=cost,
        building_weeks=len(lead1),
        mae_gj=mean([abs(e) for e in lead1]),
        bias_gj=mean(lead1),
        mae_horizon_gj=mean([abs(e) for e in horizon]),
        bias_horizon_gj=mean(horizon),
        unplanned_backup_gj=sum(a.unplanned_backup_gj for a in applied.values()),
        backup_gj=sum(a.backup_gj + a.unmet_gj for a in applied.values()),
        demand_gj=sum(abs(a.demand_gj) for a in applied.values()),
        # the stage costs do not price what is left in the ground: the stored energy at the end
        # (the last period's start plus its energy in, summed over buildings) tells whether a run spent it
        stored_end_gj=sum(a.q_s_gj + a.energy_in_gj for a in last.values()),
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="city-smoke", help="a shipped city scenario or a path")
    ap.add_argument("--periods", type=int, default=None, help="periods to run (default: the scenario's)")
    ap.add_argument("--out", default=None, help="folder for the runs (default: a temporary one)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="forecast-bench-") as tmp:
        folder = Path(args.out) if args.out else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        results: dict[str, dict[str, Any]] = {}
        for kind in KINDS:
            sc_file = scenario_file(args.scenario, kind, args.periods, folder)
            out = folder / kind
            summ = run(RunOptions(scenario=sc_file, out=out, live_view=False, log_level="WARNING", progress=None))
            tot = summ.get("kpi_totals", {})
            fig = trace_figures(out)
            ref = float(tot.get("ghg_reference_t", 0.0))
            fig["ghg_reduction_pct"] = 100.0 * float(tot.get("ghg_saved_t", 0.0)) / ref if ref > 0 else None
            fig["periods_completed"] = summ.get("periods_completed")
            fig["wall_s"] = summ.get("wall_s")
            fig["wells"] = len(summ.get("wells", []))
            results[kind] = fig
            print(
                f"{kind:12s} cost {fig['closed_loop_cost']:.6g}  GHG reduction {fig['ghg_reduction_pct']}%  "
                f"MAE {fig['mae_gj']} GJ  bias {fig['bias_gj']} GJ  MAE over the horizon {fig['mae_horizon_gj']} GJ  "
                f"unplanned backup {fig['unplanned_backup_gj']:.1f} GJ  stored at the end {fig['stored_end_gj']:.1f} GJ  "
                f"{fig['wells']} wells  ({fig['periods_completed']} periods, {fig['wall_s']} s)",
                flush=True,
            )
    base = results["perfect"]["closed_loop_cost"]
    line = dict(
        scenario=args.scenario,
        periods=args.periods,
        forecast_cost_ratio={k: (r["closed_loop_cost"] / base if base else None) for k, r in results.items()},
        ghg_reduction_pct={k: r["ghg_reduction_pct"] for k, r in results.items()},
        mae_gj={k: r["mae_gj"] for k, r in results.items()},
        bias_gj={k: r["bias_gj"] for k, r in results.items()},
        mae_horizon_gj={k: r["mae_horizon_gj"] for k, r in results.items()},
        unplanned_backup_gj={k: r["unplanned_backup_gj"] for k, r in results.items()},
        closed_loop_cost={k: r["closed_loop_cost"] for k, r in results.items()},
        stored_end_gj={k: r["stored_end_gj"] for k, r in results.items()},
        wells={k: r["wells"] for k, r in results.items()},
    )
    print(json.dumps(line))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
