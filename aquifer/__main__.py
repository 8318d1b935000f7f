"""``python -m aquifer --connect tcp/127.0.0.1:7447 --run-id RUN --scenario smoke``

The aquifer process (see :mod:`aquifer.service`).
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

log = logging.getLogger("aquifer")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m aquifer", description="The aquifer model on the bus.")
    p.add_argument("--scenario", default="default", help="shipped scenario name or TOML path")
    p.add_argument(
        "--checkpoint",
        default=None,
        metavar="PATH",
        help="write the aquifer's state here after every period; resume from it when it exists",
    )
    add_common_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def serve(bus: Bus, sc: Scenario, stop: StopFlag) -> None:
        from aquifer.service import AquiferService

        service = AquiferService(bus, sc, args.run_id, stats_file=args.stats_file, checkpoint=args.checkpoint)
        service.attach()
        log.info(
            "aquifer ready: %d wells, %s backend (built in %.2f s)%s",
            2 * len(sc.sites),
            sc.aquifer.backend,
            service.build_s,
            "" if service.restored_from_period is None else f", resumed after period {service.restored_from_period}",
        )
        service.run(stop)

    return run_scenario_process("aquifer", args, serve)


if __name__ == "__main__":
    sys.exit(main())
