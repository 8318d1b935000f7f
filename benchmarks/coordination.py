"""Coordination on the binding scenario: distributed (ADMM) against centralized and uncoordinated.

Runs the shipped ``binding`` scenario three times with real processes
(``grid run``): coordination off (``accept``), ADMM (``admm``) and the
centralized joint MIQP (``centralized``), and compares their outcome figures
(``summary.json`` → ``outcome``, docs/coordination.md):

* ``gap_vs_centralized``: the optimality gap of the distributed answer over
  the run: in the ADMM run the coordinator also solves every period's
  centralized MIQP from the same state (``coordination.compare_centralized``);
  gap = (sum of the accepted plans' costs - sum of the centralized optima) /
  sum of the centralized optima ("measured, not assumed");
* ``closed_loop_cost_gap``: (run cost ADMM - run cost centralized) / run
  cost centralized between the separate ADMM and centralized runs, the run
  cost being the applied weeks' stage costs (the agents' MPC objective)
  summed over buildings. The two closed loops leave the same state at the
  first near-tie of the MIQPs, so this mixes the algorithm's optimality with
  the MPC's path dependence; it is reported, not the target figure;
* ``max_coupling_violation``: after coordination, the largest violation of
  either constraint in its own unit (K for interaction, GJ for the balance),
  planned (accepted plans, every period) or realized (applied flows, the
  completed balancing windows); per constraint in
  ``max_coupling_violation_by_constraint``;
* ``uncoordinated_violation``: the same with coordination off;
* ``rounds_median``: coordination rounds per period (ADMM run);
* ``wall_s_distributed``, ``wall_s_centralized``: wall time of the runs (the
  distributed one without the time of its reference solves, which the
  agents sit out; ``wall_s_distributed_with_reference`` is the raw figure).

Also printed: the largest planned interaction disturbance next to the largest
*simulated* one (the aquifer's source-attributed field) and the planned
model applied to the realized flows.

    python benchmarks/coordination.py [--periods 52] [--scenario binding] [--out DIR]

Targets (issue #5): gap <= 0.005, violation <= 1e-6, uncoordinated > 0,
rounds median <= 20. The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import tempfile
from pathlib import Path

from grid.launch.launcher import RunOptions, run
from grid.protocol.scenario import scenario_path


def scenario_file(name: str, periods: int | None, folder: Path, compare: bool = False) -> str:
    """The scenario (shipped name or path) with ``periods`` replaced and, with
    ``compare``, ``coordination.compare_centralized = true``."""
    path = scenario_path(name)
    text = path.read_text()
    if periods is not None:
        text, n = re.subn(r"(?m)^periods\s*=\s*\d+", f"periods = {periods}", text)
        if n != 1:
            raise SystemExit(f"{path}: no top-level 'periods = N' line to replace")
    if compare:
        text, n = re.subn(r"(?m)^\[coordination\]\s*$", "[coordination]\ncompare_centralized = true", text)
        if n != 1:
            raise SystemExit(f"{path}: no [coordination] section")
    out = folder / (path.stem + ("_compare" if compare else "") + ".toml")
    out.write_text(text)
    return str(out)


def violations(outcome: dict) -> dict[str, float]:
    return {
        "interaction_k": max(outcome["max_interaction_violation_k"], 0.0),
        "balance_gj": max(outcome["max_balance_violation_gj"], outcome["max_realized_balance_violation_gj"], 0.0),
    }


def finish_choices(periods: list[dict]) -> dict[str, int]:
    """How often each binary proposal won the ADMM finish (from the decisions' notes)."""
    out: dict[str, int] = {}
    for p in periods:
        hit = re.search(r"binaries of (.+?) fixed", p.get("note", ""))
        label = hit.group(1) if hit else ("no rounds" if p.get("rounds", 0) == 0 else "other")
        out[label] = out.get(label, 0) + 1
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="binding")
    ap.add_argument("--periods", type=int, default=None, help="periods to run (default: the scenario's)")
    ap.add_argument("--out", type=Path, default=None, help="keep the runs' folders here (default: a temp dir)")
    args = ap.parse_args(argv)
    tmp = tempfile.TemporaryDirectory(prefix="coordination-bench-")
    base = args.out or Path(tmp.name)
    base.mkdir(parents=True, exist_ok=True)
    scen = scenario_file(args.scenario, args.periods, base)
    scen_compare = scenario_file(args.scenario, args.periods, base, compare=True)
    runs = {}
    for alg in ("accept", "admm", "centralized"):
        summ = run(
            RunOptions(
                scenario=scen_compare if alg == "admm" else scen,
                out=base / alg,
                algorithm=alg,
                live_view=False,
                progress=None,
                log_level="WARNING",
            )
        )
        if summ["periods_completed"] != summ["scenario"]["periods"]:
            raise SystemExit(f"{alg} run ended after {summ['periods_completed']} periods ({summ['end_reason']})")
        runs[alg] = summ
        oc = summ["outcome"]
        print(
            f"{alg:>12}: {summ['wall_s']:7.1f} s, cost {oc['total_cost']:10.2f}, rounds median "
            f"{oc['rounds_median']:g} (max {oc['rounds_max']}), violations {violations(oc)}, "
            f"net energy {oc['cumulative_net_energy_gj']:.1f} GJ, fallbacks {oc['periods_fallback']}, "
            f"least-violating {oc['periods_least_violating']}",
            flush=True,
        )
        print(
            f"{'':>12}  disturbance: planned {oc['max_planned_disturbance_k']:.4f} K, planned model on the "
            f"applied flows {oc['max_realized_model_disturbance_k']:.4f} K, simulated field "
            f"{oc['max_simulated_disturbance_k'] if oc['max_simulated_disturbance_k'] is not None else 'n/a'} K "
            f"(limit {oc['interaction_limit_k']:g} K)",
            flush=True,
        )
    dist, cen, unc = (runs[a]["outcome"] for a in ("admm", "centralized", "accept"))
    v_dist, v_cen, v_unc = violations(dist), violations(cen), violations(unc)
    planned = {a: [p.get("planned_cost") for p in runs[a]["coordination"]] for a in ("admm", "centralized")}
    first_gap = None
    if planned["admm"] and planned["centralized"] and planned["admm"][0] and planned["centralized"][0]:
        first_gap = (planned["admm"][0] - planned["centralized"][0]) / abs(planned["centralized"][0])
    result = {
        "gap_vs_centralized": dist.get("optimality_gap"),
        "max_coupling_violation": max(v_dist.values()),
        "uncoordinated_violation": max(v_unc.values()),
        "rounds_median": dist["rounds_median"],
        "wall_s_distributed": round(runs["admm"]["wall_s"] - dist.get("reference_s", 0.0), 3),
        "wall_s_centralized": runs["centralized"]["wall_s"],
        "wall_s_distributed_with_reference": runs["admm"]["wall_s"],
        "optimality_gap_worst_period": dist.get("optimality_gap_worst_period"),
        "reference_periods": dist.get("reference_periods"),
        "closed_loop_cost_gap": (dist["total_cost"] - cen["total_cost"]) / abs(cen["total_cost"]),
        "max_coupling_violation_by_constraint": v_dist,
        "uncoordinated_violation_by_constraint": v_unc,
        "centralized_violation_by_constraint": v_cen,
        "first_period_planned_gap": first_gap,
        "total_cost": {a: runs[a]["outcome"]["total_cost"] for a in runs},
        "planned_disturbance_k": dist["max_planned_disturbance_k"],
        "realized_model_disturbance_k": dist["max_realized_model_disturbance_k"],
        "simulated_disturbance_k": dist["max_simulated_disturbance_k"],
        "uncoordinated_planned_disturbance_k": unc["max_planned_disturbance_k"],
        "uncoordinated_realized_model_disturbance_k": unc["max_realized_model_disturbance_k"],
        "uncoordinated_simulated_disturbance_k": unc["max_simulated_disturbance_k"],
        "finish_binaries": finish_choices(runs["admm"]["coordination"]),
        "periods": dist["periods"],
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(result))
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
