"""A secure run's certificates and Zenoh configuration files (docs/security.md)."""

from __future__ import annotations

from pathlib import Path

from grid.protocol.scenario import Scenario
from grid.runtime import security


def write_run_configs(scenario: Scenario, run_id: str, out: Path) -> dict[str, Path]:
    """Role -> its Zenoh configuration file in ``out/security/zenoh`` (empty with security off).

    The certificates are those of ``security.certs_dir``, else fresh ones in
    ``out/security`` from a throw-away CA whose private key is never written.
    """
    sec = scenario.security
    if not sec.enabled:
        return {}
    roles = security.scenario_roles(scenario.building_ids)
    folder = out / "security"
    if sec.certs_dir:
        certs = security.check_cert_folder(sec.certs_dir, roles)
    else:  # a throw-away CA for this run: its private key is never written
        certs = security.make_certs(folder, roles, keep_ca_key=False)
    return security.write_configs(
        certs,
        run_id,
        folder / "zenoh",
        tls=sec.tls,
        auth=sec.auth,
        access_control=sec.access_control,
        per_building_keys=sec.per_building_keys,
    )
