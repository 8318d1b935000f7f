"""``python -m agents --id b03 --connect tcp/127.0.0.1:7447 --run-id RUN --scenario smoke``

One building agent per process (see :mod:`agents.process`). ``--id auto``
claims the first free building id of the scenario (for scaled compose
replicas). ``--ids b001-b050`` (or a list, ``b01,b02``) starts an agent host
instead (:mod:`agents.host`): the heavy modules are imported once and one
process per building is forked, each with its own Zenoh session.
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

log = logging.getLogger("agents")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agents", description="One building agent (MPC) on the bus.")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", help="building id of the scenario (e.g. b03), or 'auto'")
    who.add_argument(
        "--ids",
        help="an agent host: these buildings (b001-b050, or b01,b02), one forked process each (agents.host)",
    )
    p.add_argument("--name", default=None, help="agent host: its name in log lines (default agent-host-<pid>)")
    p.add_argument(
        "--agent-stats-file",
        default=None,
        metavar="PATH",
        help="agent host: each building's statistics file, {id} replaced (default agent-{id}.json beside --stats-file)",
    )
    p.add_argument(
        "--agent-log-dir", default=None, metavar="DIR", help="agent host: each building logs to DIR/agent-<id>.log"
    )
    p.add_argument("--scenario", default="default", help="shipped scenario name or TOML path")
    add_common_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from grid.lazy import import_cvxpy

    import_cvxpy()  # before agents.mpc imports it: cvxpy without scipy.stats (0.7 s of CPU less per process)
    if args.ids is not None:
        from agents.host import run_host

        return run_host(args)

    def serve(bus: Bus, sc: Scenario, stop: StopFlag) -> int:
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
