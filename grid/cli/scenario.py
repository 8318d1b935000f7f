"""``grid scenario schema [--out FILE]`` / ``grid scenario check SCENARIO`` — scenario files for editors and people.

``schema`` writes the JSON Schema of a scenario file (the pydantic models of
:mod:`grid.protocol.scenario`; every key with its unit, range and default), for
editors that complete and check TOML against a schema (taplo / Even Better TOML:
a ``#:schema FILE`` first line, or a schema association). ``check`` loads a
scenario exactly as ``grid run`` does and prints OK, or the error (exit status 2).
See docs/scenarios.md.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "scenario",
        help="scenario files: their JSON Schema, or check one",
        description=__doc__.splitlines()[0].replace("``", ""),
    )
    sub = parser.add_subparsers(dest="scenario_command", metavar="SUBCOMMAND")
    sub.required = True
    schema = sub.add_parser(
        "schema",
        help="write the JSON Schema of a scenario file",
        description="Write the JSON Schema (draft 2020-12) of a scenario file to stdout or FILE.",
    )
    schema.add_argument("--out", type=Path, default=None, metavar="FILE", help="write here instead of stdout")
    schema.set_defaults(func=_schema)
    check = sub.add_parser(
        "check",
        help="validate a scenario (name or .toml path) as grid run would",
        description="Load and validate a scenario; print OK or the error (exit status 2).",
    )
    check.add_argument("scenario", help="shipped scenario name or .toml path")
    check.set_defaults(func=_check)


def schema_text() -> str:
    from grid.protocol.scenario import scenario_json_schema

    return json.dumps(scenario_json_schema(), indent=2, ensure_ascii=False) + "\n"


def _schema(args: argparse.Namespace) -> int:
    text = schema_text()
    if args.out is None:
        print(text, end="")
        return 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    log.info("scenario schema written to %s", args.out)
    return 0


def _check(args: argparse.Namespace) -> int:
    from grid.protocol.scenario import load_scenario

    sc = load_scenario(args.scenario)  # a ConfigError ends the command with its text, exit status 2
    print(
        f"OK {args.scenario}: {sc.name!r}, {len(sc.sites)} buildings ({sc.buildings.layout}), "
        f"{sc.periods} periods of {sc.period_h:g} h, sha256 {sc.sha256[:12]}"
    )
    return 0
