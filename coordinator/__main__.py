"""``python -m coordinator --connect tcp/127.0.0.1:7447 --run-id RUN --scenario smoke``

The coordinator process: drives the period cycle (:mod:`coordinator.cycle`)
with the scenario's coordination algorithm.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import TYPE_CHECKING

from grid.runtime.proc import add_common_args, run_scenario_process

if TYPE_CHECKING:
    from grid.protocol.scenario import Scenario
    from grid.runtime.bus import Bus
    from grid.runtime.proc import StopFlag

log = logging.getLogger("coordinator")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m coordinator", description="The grid coordinator (period cycle).")
    p.add_argument("--scenario", default="default", help="shipped scenario name or TOML path")
    p.add_argument(
        "--wait-for",
        action="append",
        default=None,
        metavar="SERVICE",
        help="wait for this service's liveliness token (ates/<run>/SERVICE/alive) before "
        "the first period (repeatable; default: aquifer and recorder)",
    )
    p.add_argument("--no-interaction", action="store_true", help="do not query the aquifer's interaction coefficients")
    p.add_argument(
        "--algorithm",
        default=None,
        help="coordination algorithm instead of the scenario's coordination.algorithm (accept, admm, centralized)",
    )
    add_common_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from grid.lazy import import_cvxpy

    import_cvxpy()  # before the algorithms import it: cvxpy without scipy.stats (0.7 s of CPU less)

    def serve(bus: Bus, sc: Scenario, stop: StopFlag) -> None:
        from coordinator.cycle import Coordinator
        from coordinator.registry import make_algorithm

        algorithm = make_algorithm(args.algorithm, sc.coordination) if args.algorithm else None
        coord = Coordinator(
            bus,
            sc,
            args.run_id,
            algorithm,
            wait_for=tuple(args.wait_for or ("aquifer", "recorder")),
            query_interaction=not args.no_interaction,
            stats_file=args.stats_file,
        )
        coord.attach()
        coord.run(stop)

    return run_scenario_process("coordinator", args, serve)


if __name__ == "__main__":
    sys.exit(main())
