"""A Zenoh router in a Python process: ``python -m grid.runtime.router --listen tcp/127.0.0.1:7447``.

The platform's processes are Zenoh clients that reach each other through
this router (or through the official ``eclipse/zenoh`` router image in
``compose.yaml``). Multicast scouting is off; routers of several hosts can
be chained with ``--connect``.

Prints one line ``router listening on ENDPOINT`` when it is up, then runs
until SIGINT/SIGTERM (or until ``--parent-pid`` is gone). A listen endpoint
with port 0 makes the operating system pick a free port (no race between
choosing a port and binding it); ``--ready-file PATH`` then receives, once
the session is open, ``{"pid": ..., "endpoints": [...]}`` with the ports
actually bound (the launcher of ``grid run`` reads it). A port that is
already taken ends the router with exit status 3 before any ready file is
written.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import sys
import time
from pathlib import Path

import psutil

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
    p.add_argument(
        "--ready-file",
        default=None,
        metavar="PATH",
        help="once listening, write {pid, endpoints} here (the bound ports, also for a port 0 endpoint)",
    )
    return p


#: exit status of a router whose listen port is already taken
EXIT_PORT_TAKEN = 3


def _listening_ports(timeout_s: float = 5.0) -> set[int]:
    """The TCP ports this process listens on (psutil); waits a little for the listeners to appear."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            ports = {
                c.laddr.port
                for c in psutil.Process(os.getpid()).net_connections(kind="inet")
                if c.status == psutil.CONN_LISTEN and c.laddr
            }
        except psutil.Error:
            ports = set()
        if ports or time.monotonic() > deadline:
            return ports
        time.sleep(0.05)


def bound_endpoints(listen: list[str]) -> list[str]:
    """The listen endpoints with a port 0 replaced by the port the OS gave (one listener per endpoint)."""
    ports = sorted(_listening_ports())
    fixed = {int(m.group(1)) for ep in listen if (m := re.search(r":(\d+)$", ep)) and int(m.group(1)) != 0}
    spare = [p for p in ports if p not in fixed]
    out = []
    for ep in listen:
        if re.search(r":0$", ep) and spare:
            out.append(ep[: -len("0")] + str(spare.pop(0)))
        else:
            out.append(ep)
    return out


def write_ready(path: str, listen: list[str]) -> list[str]:
    eps = bound_endpoints(listen)
    p = Path(path)
    tmp = p.with_name(p.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps({"pid": os.getpid(), "endpoints": eps}))
    os.replace(tmp, p)
    return eps


def run(
    listen: list[str], connect: list[str], config_file: str | None, stop: StopFlag, ready_file: str | None = None
) -> int:
    cfg = BusConfig(listen=tuple(listen), connect=tuple(connect), mode="router", config_file=config_file)
    bus = ZenohBus(cfg, name="router")
    try:
        if ready_file:
            listen = write_ready(ready_file, listen)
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
        return run(args.listen or ["tcp/127.0.0.1:7447"], args.connect, args.zenoh_config, stop, args.ready_file)
    except BusError as exc:
        print(f"router: error: {exc}", file=sys.stderr)
        text = str(exc).lower()
        return EXIT_PORT_TAKEN if "address already in use" in text or "addrinuse" in text else 2


if __name__ == "__main__":
    sys.exit(main())
