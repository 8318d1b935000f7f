"""The ``grid`` command.

Sub-commands are registered by the packages that own them through the
``grid.commands`` entry-point group (see ``pyproject.toml``): each entry
point names a ``register(subparsers)`` function that adds one sub-parser and
sets ``func`` on it. This keeps the dependency rule (README, Layout): ``grid``
never imports ``agents``, ``coordinator`` or ``aquifer`` by name.

Sub-commands of the ``grid`` package itself are listed in
:data:`BUILTIN_COMMANDS` the same way.

Errors: a :class:`grid.errors.GridError` ends the command with its message on
one line and exit status 2; nothing else is caught.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points

from grid.errors import GridError
from grid.runtime.logsetup import configure_logging

#: ``module:function`` of the register functions of grid's own sub-commands.
BUILTIN_COMMANDS: tuple[str, ...] = (
    "grid.cli.run:register",
    "grid.cli.replay:register",
    "grid.cli.study:register",
    "grid.cli.certs:register",
    "grid.cli.scenario:register",
    "grid.cli.report:register",
    "grid.cli.view:register",
)


def _load(target: str) -> Callable[[argparse._SubParsersAction[argparse.ArgumentParser]], None]:
    module_name, _, attr = target.partition(":")
    module = importlib.import_module(module_name)
    register: Callable[[argparse._SubParsersAction[argparse.ArgumentParser]], None] = getattr(
        module, attr or "register"
    )
    return register


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="grid",
        description="Smart thermal grid with aquifer thermal energy storage (ATES).",
    )
    parser.add_argument("--log-level", default=None, help="DEBUG, INFO, WARNING, ERROR")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    targets = list(BUILTIN_COMMANDS)
    targets += [ep.value for ep in entry_points(group="grid.commands")]
    for target in sorted(set(targets)):
        _load(target)(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.log_level, process_name="grid")
    try:
        return int(args.func(args) or 0)
    except GridError as exc:
        print(f"grid {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
