"""A Zenoh router in a Python process: ``python -m grid.runtime.router --listen tcp/127.0.0.1:7447``.

The platform's processes are Zenoh clients that reach each other through
this router (or through the official ``eclipse/zenoh`` router image in
``compose.yaml``). Multicast scouting is off; routers of several hosts can
be chained with ``--connect``.

Prints one line ``router listening on ENDPOINT`` when it is up, then runs
until SIGINT/SIGTERM (or until ``--parent-pid`` is gone).
"""

from __future__ import annotations

import argparse
import logging
import sys

from grid.errors import BusError
from grid.runtime.bus import BusConfig, ZenohBus
from grid.runtime.logsetup import configure_logging
from grid.runtime.proc import StopFlag, watch_parent

log = logging.getLogger("grid.runtime.router")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m grid.runtime.router", description=__doc__.splitlines()[0])
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable); default tcp/127.0.0.1:7447",
    )
    p.add_argument(
        "--connect", action="append", default=[], metavar="ENDPOINT", help="another router to connect to (multi-host)"
    )
    p.add_argument("--zenoh-config", default=None, metavar="FILE")
    p.add_argument("--parent-pid", type=int, default=None)
    p.add_argument("--log-level", default=None)
    return p


def run(listen: list[str], connect: list[str], config_file: str | None, stop: StopFlag) -> int:
    cfg = BusConfig(listen=tuple(listen), connect=tuple(connect), mode="router", config_file=config_file)
    bus = ZenohBus(cfg, name="router")
    try:
        print(f"router listening on {', '.join(listen)}", flush=True)
        log.info("router %s listening on %s", bus.session.zid(), listen)
        while not stop.wait(0.5):
            pass
    finally:
        bus.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging(args.log_level, process_name="router")
    stop = StopFlag().install()
    if args.parent_pid:
        watch_parent(stop, args.parent_pid)
    try:
        return run(args.listen or ["tcp/127.0.0.1:7447"], args.connect, args.zenoh_config, stop)
    except BusError as exc:
        print(f"router: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
