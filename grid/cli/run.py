"""``grid run [SCENARIO] [--out DIR] [--viewer]`` — launch a multi-process grid run."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from grid.protocol.algorithms import ALGORITHM_NAMES


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "run",
        help="run a grid scenario: router, recorder, aquifer, coordinator and agents as processes",
        description="Run a scenario (shipped name or TOML path) as separate OS processes over Zenoh on "
        "loopback; writes traffic.mcap, summary.json, kpis.csv and KPI plots into DIR.",
    )
    p.add_argument(
        "scenario", nargs="?", default="default", help="shipped scenario name or .toml path (default: default)"
    )
    p.add_argument("--out", type=Path, default=None, help="output folder (default logs/<run_id>/)")
    p.add_argument("--viewer", action="store_true", help="also open the Rerun viewer (live view --spawn)")
    p.add_argument("--run-id", default=None, help="run identifier (default <scenario>-<time>-<random>)")
    p.add_argument("--port", type=int, default=None, help="router port on 127.0.0.1 (default: a free one)")
    p.add_argument("--no-live-view", action="store_true", help="do not start the Rerun live view process")
    p.add_argument(
        "--per-host",
        type=int,
        default=None,
        metavar="N",
        help="buildings per agent host process instead of the scenario's buildings.per_host (1 = one process "
        "per building; more: each host imports once and forks one process per building)",
    )
    alg = p.add_mutually_exclusive_group()
    alg.add_argument(
        "--centralized",
        action="store_true",
        help="solve all buildings and the coupling constraints as one MIQP in the coordinator each "
        "period (same as --algorithm centralized)",
    )
    alg.add_argument(
        "--algorithm",
        default=None,
        choices=ALGORITHM_NAMES,
        help="coordination algorithm instead of the scenario's (accept = coordination off)",
    )
    p.set_defaults(func=_run)


def _counts(loss: dict[str, Any], most: int = 4) -> str:
    """``key published P, recorded R`` for the first few keys of a count loss (the run root left out)."""
    pairs = loss.get("published_recorded") or {}
    shown = [f"{k.split('/', 2)[-1]} published {p}, recorded {r}" for k, (p, r) in sorted(pairs.items())[:most]]
    more = len(pairs) - len(shown)
    return "; ".join(shown) + (f"; {more} more keys in summary.json" if more > 0 else "")


def describe_losses(losses: dict[str, Any]) -> str:
    """One line per kind of loss (empty when nothing was lost)."""
    parts = []
    if "ended_early" in losses:
        x = losses["ended_early"]
        parts.append(f"ended early after {x['periods_completed']} of {x['periods']} periods")
    if "periods_without_physics" in losses:
        x = losses["periods_without_physics"]
        parts.append(f"{x['count']} periods without an aquifer step (first {x['periods'][0]})")
    if "messages_lost" in losses:
        x = losses["messages_lost"]
        parts.append(f"{x['count']} messages published but not recorded on {len(x['by_key'])} keys ({_counts(x)})")
    if "messages_unaccounted" in losses:
        x = losses["messages_unaccounted"]
        parts.append(f"{x['count']} messages recorded but not published on {len(x['by_key'])} keys ({_counts(x)})")
    if "periods_uncoordinated" in losses:
        x = losses["periods_uncoordinated"]
        parts.append(f"{x['count']} agent-periods not coordinated ({', '.join(sorted(x['by_agent']))})")
    return "; ".join(parts)


def _run(args: argparse.Namespace) -> int:
    from grid.launch.launcher import RunOptions, run, safe_print

    print = safe_print  # noqa: A001 - a closed stdout must not end the command

    opts = RunOptions(
        scenario=args.scenario,
        out=args.out,
        viewer=args.viewer,
        run_id=args.run_id,
        port=args.port,
        log_level=args.log_level or "INFO",
        live_view=False if args.no_live_view else None,
        algorithm="centralized" if args.centralized else args.algorithm,
        buildings_per_host=args.per_host,
    )
    summ = run(opts)
    out = Path(opts.out) if opts.out else Path("logs") / summ["run_id"]
    pub = sum(summ["published"].values())
    rec = sum(summ["recorded"].values())
    lost = ", ".join(f"{x['agent']}@{x['period']}" for x in summ["lost_agents"]) or "none"
    print(
        f"done: {summ['periods_completed']}/{summ['scenario']['periods']} periods in {summ['wall_s']:.1f} s; "
        f"published {pub}, recorded {rec} ({'equal' if summ['published_equals_recorded'] else 'MISMATCH'}); "
        f"dropped invalid {summ['dropped_invalid']}; lost agents {lost}; peak RSS {summ['peak_rss_mb']:.0f} MB"
    )
    oc = summ.get("outcome") or {}
    if oc:
        sim = oc.get("max_simulated_disturbance_k")
        print(
            f"coordination ({summ.get('algorithm')}): rounds median {oc['rounds_median']:g}; largest planned "
            f"disturbance {oc['max_planned_disturbance_k']:.3f} K, simulated "
            f"{'n/a' if sim is None else f'{sim:.3f} K'} (limit {oc['interaction_limit_k']:g} K); violations "
            f"{oc['max_interaction_violation_k']:.3g} K, {oc['max_balance_violation_gj']:.3g} GJ; "
            f"net energy {oc['cumulative_net_energy_gj']:.1f} GJ; cost {oc['total_cost']:.1f}"
        )
    city = summ.get("city") or {}
    if city:
        eff = city.get("mean_efficiency")
        pct = city.get("ghg_reduction_pct")
        print(
            f"city: {city['active_wells'] or 0:.0f} active wells of {city['permitted_wells']} permitted, "
            f"{city['adopted_buildings']} buildings with ATES; permits {city['permits_granted']} granted / "
            f"{city['permits_denied']} denied; GHG reduction {city['ghg_reduction_t']:.0f} t "
            f"({'n/a' if pct is None else f'{pct:.1f} %'}); mean efficiency "
            f"{'n/a' if eff is None else f'{eff:.3f}'}"
        )
    print(f"outputs: {out}/summary.json, traffic.mcap, kpis.csv, kpis.png")
    lost_text = describe_losses(summ["losses"])
    print(
        f"{summ['end_reason']}: exit status {summ['exit_status']}"
        + (f"; LOST: {lost_text}" if lost_text else "; nothing lost")
    )
    return int(summ["exit_status"])
