"""``grid replay`` and ``grid inspect``: the command-line face of :mod:`grid.viewer.replay`, :mod:`grid.record.republish` and :mod:`grid.record.inspect`.

Nothing heavy is imported at registration: ``rerun``, ``mcap`` and ``zenoh``
load only when a command runs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from grid.errors import ConfigError
from grid.runtime.proc import connect_endpoints


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "replay",
        help="replay an MCAP log into a Rerun recording / viewer, or back onto Zenoh",
        description="Build a Rerun recording from an MCAP log alone (--rrd, --spawn), and/or put its messages "
        "back on Zenoh under a new run id (--republish), in the recorded order and timing scaled "
        "by --speed. With none of --rrd/--spawn/--republish, writes FILE with the suffix .rrd.",
    )
    p.add_argument(
        "file", type=Path, metavar="FILE.mcap|RUN_DIR", help="an MCAP file, or a run folder (its segments read as one)"
    )
    p.add_argument("--rrd", type=Path, default=None, metavar="OUT.rrd", help="save the Rerun recording here")
    p.add_argument("--spawn", action="store_true", help="start a Rerun viewer and stream the recording to it")
    p.add_argument(
        "--strict",
        action="store_true",
        help="validate Plan, Round and Decision messages whole, not only the fields the views show",
    )
    p.add_argument(
        "--field-scale-k", type=float, default=None, help="half-width of the ΔT colour scale [K] (default 6)"
    )
    p.add_argument("--republish", action="store_true", help="publish the messages on Zenoh under a new run id")
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="with --republish: time scale, 2 = twice as fast, 0 = as fast as possible (default 1)",
    )
    p.add_argument("--run-id", default=None, help="with --republish: the new run id (default <old>-replay-<time>)")
    p.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="with --republish: router endpoint (repeatable; default $GRID_CONNECT or tcp/127.0.0.1:7447)",
    )
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="with --republish: a Zenoh JSON5 config file")
    p.set_defaults(func=_replay)

    q = subparsers.add_parser(
        "inspect",
        help="list an MCAP log's channels, counts, time span and dropped messages",
        description="Channels with schema, message counts and time span; the run's dropped/invalid counts "
        "from summary.json when it is beside the file.",
    )
    q.add_argument(
        "file", type=Path, metavar="FILE.mcap|RUN_DIR", help="an MCAP file, or a run folder (its segments read as one)"
    )
    q.add_argument("--validate", action="store_true", help="also decode every message and count invalid ones")
    q.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    q.set_defaults(func=_inspect)


def _replay(args: argparse.Namespace) -> int:
    from grid.record import mcap_reader, republish
    from grid.viewer import replay

    if not args.speed >= 0:
        raise ConfigError("--speed", args.speed, "a number >= 0 (0 = as fast as possible)")
    if args.field_scale_k is not None and not args.field_scale_k > 0:
        raise ConfigError("--field-scale-k", args.field_scale_k, "a number > 0")
    mcap_reader.run_segments(args.file)  # LogFileError before anything starts
    rrd = args.rrd
    if rrd is None and not args.spawn and not args.republish:
        rrd = args.file / "replay.rrd" if args.file.is_dir() else args.file.with_suffix(".rrd")
    if rrd is not None or args.spawn:
        played = replay.replay_to_rerun(
            args.file, rrd, spawn=args.spawn, field_scale_k=args.field_scale_k, strict=args.strict
        )
        where = " and ".join(x for x in (str(rrd) if rrd else "", "a viewer" if played.viewer else "") if x)
        rate = played.messages / played.seconds if played.seconds > 0 else 0.0
        status = played.status
        print(
            f"replayed {played.messages} messages of run {played.run_id or '?'} into {where} in {played.seconds:.2f} s "
            f"({rate:.0f} msg/s; {played.setup_s:.2f} s before that to open the recording); "
            f"{played.invalid} invalid skipped"
            + ("" if status is None or status.complete else f"; file truncated, {status.messages} messages recovered")
        )
    if args.republish:
        sent = republish.republish(
            args.file,
            connect=connect_endpoints(args),
            run_id=args.run_id,
            speed=args.speed,
            zenoh_config=args.zenoh_config,
        )
        print(
            f"republished {sent.messages} messages of run {sent.source_run_id} as run {sent.run_id} "
            f"in {sent.seconds:.2f} s (speed {args.speed:g})"
            + (f"; {sent.invalid_unchanged} invalid sent unchanged" if sent.invalid_unchanged else "")
            + ("" if sent.status is None or sent.status.complete else "; file truncated")
        )
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from grid.record.inspect import format_report, inspect_mcap

    report = inspect_mcap(args.file, validate=args.validate)
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        print(format_report(report))
    return 0
