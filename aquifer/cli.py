"""``grid aquifer …`` sub-commands (registered through the ``grid.commands`` entry point)."""

from __future__ import annotations

import argparse
import json
import logging

__all__ = ["register"]

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``aquifer`` command with its ``demo`` sub-command."""
    parser = subparsers.add_parser("aquifer", help="aquifer model: demo run, MODFLOW 6 files", description=__doc__)
    sub = parser.add_subparsers(dest="aquifer_command", metavar="SUBCOMMAND")
    sub.required = True
    demo = sub.add_parser(
        "demo",
        help="two doublets, two years of weekly seasonal operation",
        description="Two ATES doublets of different buildings, two years of weekly seasonal operation; "
        "writes field.png, wells.csv, summary.json and the MODFLOW 6 input (mf6/) into --out.",
    )
    demo.add_argument("--out", required=True, help="output folder (created)")
    demo.add_argument("--cell-size", type=float, default=10.0, help="cell size [m], a divisor of 1000 (default 10)")
    demo.add_argument("--weeks", type=int, default=104, help="weekly periods (default 104 = two years)")
    demo.add_argument("--no-mf6", action="store_true", help="do not write the MODFLOW 6 files")
    demo.add_argument(
        "--no-mf6-run", action="store_true", help="write the MODFLOW 6 files but do not run them (when mf6 is found)"
    )
    demo.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    from aquifer.demo import DemoConfig, run_demo

    config = DemoConfig(
        cell_size_m=args.cell_size, weeks=args.weeks, write_mf6=not args.no_mf6, run_mf6=not args.no_mf6_run
    )
    summary = run_demo(args.out, config)
    for wid, w in summary["wells"].items():
        log.info(
            "%s (%s, %s): yearly recovery efficiency %s, largest R_th %.1f m (volume) / %.1f m (field)",
            wid,
            w["building"],
            w["kind"],
            w["recovery_efficiency"],
            w["max_thermal_radius_volume_m"],
            w["max_thermal_radius_field_m"],
        )
    log.info("largest energy-balance error %.2e; files in %s", summary["max_energy_balance_error"], args.out)
    print(
        json.dumps(
            {
                "out": str(args.out),
                "backend": summary["backend"],
                "max_energy_balance_error": summary["max_energy_balance_error"],
            }
        )
    )
    return 0
