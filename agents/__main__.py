"""``python -m agents --id b03 --connect tcp/127.0.0.1:7447 --run-id RUN --scenario smoke``

One building agent per process (see :mod:`agents.process`). ``--id auto``
claims the first free building id of the scenario (for scaled compose
replicas).
"""

from __future__ import annotations

import argparse
import logging
import sys

from grid.runtime.proc import add_common_args, run_scenario_process

log = logging.getLogger("agents")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agents", description="One building agent (MPC) on the bus.")
    p.add_argument("--id", required=True, help="building id of the scenario (e.g. b03), or 'auto'")
    p.add_argument("--scenario", default="default", help="shipped scenario name or TOML path")
    add_common_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def serve(bus, sc, stop) -> int:
        from agents.process import BuildingAgent, claim_building_id
        from grid.protocol import messages as m

        bid = args.id
        if bid == "auto":
            bid = claim_building_id(bus, m.Keys(args.run_id), sc.building_ids)
        elif bid not in sc.building_ids:
            print(f"agent: error: --id = {bid!r}: one of {', '.join(sc.building_ids)} or auto", file=sys.stderr)
            return 2
        stats_file = args.stats_file.replace("{id}", bid) if args.stats_file else None
        agent = BuildingAgent(bus, sc, bid, args.run_id, stats_file=stats_file)
        agent.attach()
        log.info("agent %s ready (scenario %s, run %s)", bid, sc.name, args.run_id)
        agent.run(stop)
        return 0

    return run_scenario_process(f"agent-{args.id}", args, serve)


if __name__ == "__main__":
    sys.exit(main())
