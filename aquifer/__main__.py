"""``python -m aquifer --connect tcp/127.0.0.1:7447 --run-id RUN --scenario smoke``

The aquifer process (see :mod:`aquifer.service`).
"""

from __future__ import annotations

import argparse
import logging
import sys

from grid.errors import GridError
from grid.logsetup import configure_logging
from grid.proc import StopFlag, add_common_args, connect_endpoints, watch_parent

log = logging.getLogger("aquifer")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m aquifer", description="The aquifer model on the bus.")
    p.add_argument("--scenario", default="default", help="shipped scenario name or TOML path")
    add_common_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args.log_level, process_name="aquifer")
    stop = StopFlag().install()
    if args.parent_pid:
        watch_parent(stop, args.parent_pid)
    from grid.bus import open_bus
    from grid.scenario import load_scenario

    from aquifer.service import AquiferService

    try:
        sc = load_scenario(args.scenario)
        service = AquiferService(None, sc, args.run_id, stats_file=args.stats_file)  # type: ignore[arg-type]
        bus = open_bus(connect_endpoints(args), "aquifer", args.zenoh_config)
    except GridError as exc:
        print(f"aquifer: error: {exc}", file=sys.stderr)
        return 2
    try:
        service.bus = bus
        service.attach()
        log.info("aquifer ready: %d wells, %s backend (built in %.2f s)", 2 * len(sc.sites),
                 sc.aquifer.backend, service.build_s)
        service.run(stop)
    except GridError as exc:
        print(f"aquifer: error: {exc}", file=sys.stderr)
        return 2
    finally:
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
