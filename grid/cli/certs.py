"""``grid certs DIR`` — a CA, one certificate per role, user/password credentials and the Zenoh configurations.

Writes into ``DIR``: ``ca.pem`` / ``ca.key``, ``<role>.pem`` / ``<role>.key`` for the router
and every role (common name = the role), ``credentials.txt`` (``user:password``, random
passwords), and under ``DIR/zenoh/`` ``router.json5`` (TLS listener, mutual TLS, the credentials
dictionary, a default-deny access-control policy for the run) and ``<role>.json5`` for each
client. Private keys, credentials and client configurations are mode 0600. See docs/security.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "certs",
        help="make a CA, per-role certificates, credentials and Zenoh configs for a secure grid",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("dir", type=Path, help="output folder (created)")
    p.add_argument(
        "--run-id", default=None, help="the run the access-control policy is for (default: any run, ates/*/...)"
    )
    p.add_argument(
        "--roles",
        default=None,
        help="comma-separated roles (default: router, coordinator, aquifer, recorder, live_view, "
        "launcher and the building ids of --scenario)",
    )
    p.add_argument(
        "--scenario",
        default="default",
        help="scenario whose building ids become roles and whose security.per_building_keys the policy follows (default: default)",
    )
    p.add_argument(
        "--host",
        action="append",
        default=None,
        metavar="NAME_OR_IP",
        help="a name or address clients use to reach the router (repeatable; default 127.0.0.1, localhost)",
    )
    p.add_argument(
        "--path-root",
        default=None,
        metavar="DIR",
        help="where the files will be on the hosts (paths written into the configs; default: DIR itself)",
    )
    p.add_argument("--days", type=int, default=365, help="certificate validity (default 365 days)")
    p.add_argument("--no-mtls", action="store_true", help="server-side TLS only (no client certificates checked)")
    p.set_defaults(func=_certs)


def _certs(args: argparse.Namespace) -> int:
    from grid.errors import ConfigError
    from grid.protocol.scenario import load_scenario
    from grid.runtime import security

    sc = load_scenario(args.scenario)
    if args.roles:
        roles = [r.strip() for r in args.roles.split(",") if r.strip()]
    else:
        roles = security.scenario_roles(sc.building_ids)
    if args.days < 1:
        raise ConfigError("--days", args.days, "at least 1")
    certs = security.make_certs(args.dir, roles, hosts=args.host or ("127.0.0.1", "localhost"), days=args.days)
    files = security.write_configs(
        certs,
        args.run_id,
        args.dir / "zenoh",
        path_root=args.path_root,
        mtls=not args.no_mtls,
        per_building_keys=sc.security.per_building_keys,
    )
    print(f"CA and {len(certs.roles)} certificates ({', '.join(certs.roles)}) in {args.dir}")
    print(
        f"credentials: {certs.credentials} (mode 0600); Zenoh configs: {args.dir / 'zenoh'} "
        f"({len(files)} files, policy for run {args.run_id or '*'})"
    )
    return 0
