"""Secure grids: certificates, user/password credentials and the router's access-control policy.

Everything here is plain Zenoh configuration (docs/security.md):

* :func:`make_certs` — a CA and one key pair + certificate per role (common
  name = the role: ``router``, ``coordinator``, ``aquifer``, ``recorder``,
  ``live_view``, ``launcher``, each building id), private keys mode 0600, and
  ``credentials.txt`` (``user:password`` lines, random passwords, mode 0600)
  — the router's ``dictionary_file``;
* :func:`acl_policy` — the access-control section, generated from the roles,
  default deny: every role may put, subscribe, declare tokens and query only
  on the keys its process uses (:func:`role_permissions`);
* :func:`write_configs` — ``router.json5`` (TLS listener, mutual TLS, the
  credentials dictionary, the policy) and one ``<role>.json5`` per client
  (the CA, its own key and certificate, its user and password).

Files holding a secret (keys, passwords, client configs) are written 0600.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import json
import os
import secrets
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from grid.errors import ConfigError

if TYPE_CHECKING:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric.ec import EllipticCurvePrivateKey

#: one Zenoh configuration file's content (JSON5 written as JSON)
ZenohConfig = dict[str, Any]

#: the platform's service roles (each building id is a role of its own too)
SERVICE_ROLES = ("router", "coordinator", "aquifer", "recorder", "live_view", "launcher")
#: observers: subscribe to everything, put nothing
OBSERVERS = ("recorder", "live_view", "launcher")
CA_NAME = "ca"
CREDENTIALS = "credentials.txt"


def _write_secret(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(path, 0o600)


def _names(hosts: Iterable[str]) -> list[x509.GeneralName]:
    from cryptography import x509

    out: list[x509.GeneralName] = []
    for h in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            out.append(x509.DNSName(h))
    return out


def _key() -> EllipticCurvePrivateKey:
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key: EllipticCurvePrivateKey) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _cert(
    subject_cn: str,
    key: EllipticCurvePrivateKey,
    issuer_cn: str,
    issuer_key: EllipticCurvePrivateKey,
    *,
    ca: bool,
    hosts: Iterable[str] = (),
    days: int = 365,
) -> x509.Certificate:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = _dt.datetime.now(_dt.UTC)
    b = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject_cn)]))
        .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer_cn)]))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _dt.timedelta(minutes=5))
        .not_valid_after(now + _dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
    )
    if ca:
        b = b.add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
    else:
        b = b.add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False
        )
        names = _names(hosts)
        if names:
            b = b.add_extension(x509.SubjectAlternativeName(names), critical=False)
    return b.sign(issuer_key, hashes.SHA256())


@dataclass(frozen=True)
class CertSet:
    """Where :func:`make_certs` put everything (paths inside ``folder``)."""

    folder: Path
    roles: tuple[str, ...]

    @property
    def ca_cert(self) -> Path:
        return self.folder / f"{CA_NAME}.pem"

    def cert(self, role: str) -> Path:
        return self.folder / f"{role}.pem"

    def key(self, role: str) -> Path:
        return self.folder / f"{role}.key"

    @property
    def credentials(self) -> Path:
        return self.folder / CREDENTIALS

    def passwords(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for line in self.credentials.read_text().splitlines():
            user, _, pwd = line.partition(":")
            if user:
                out[user] = pwd
        return out


def check_cert_folder(folder: str | os.PathLike[str], roles: Iterable[str]) -> CertSet:
    """A folder made by ``grid certs`` holding every role's key and certificate, or a ConfigError."""
    certs = CertSet(Path(folder), tuple(dict.fromkeys(("router", *roles))))
    need = [certs.ca_cert, certs.credentials] + [p for r in certs.roles for p in (certs.cert(r), certs.key(r))]
    missing = [p.name for p in need if not p.exists()]
    if missing:
        raise ConfigError(
            "security.certs_dir",
            str(folder),
            "a folder made by `grid certs` for the scenario's "
            "roles (missing: " + ", ".join(missing[:5]) + ("…" if len(missing) > 5 else "") + ")",
        )
    return certs


def check_role(role: str) -> str:
    if not role or len(role) > 64 or not all(c.isalnum() or c in "_.-" for c in role):
        raise ConfigError("role", role, "1-64 characters of A-Z a-z 0-9 _ . -")
    return role


def make_certs(
    folder: str | os.PathLike[str],
    roles: Iterable[str],
    hosts: Iterable[str] = ("127.0.0.1", "localhost"),
    days: int = 365,
    ca_name: str = "ates-grid CA",
    keep_ca_key: bool = True,
) -> CertSet:
    """A CA and one certificate per role (common name = role); ``router``'s names ``hosts``.

    Without ``keep_ca_key`` the CA's private key is never written (a throw-away CA
    for one run: nobody can issue another certificate it trusts).
    """
    from cryptography.hazmat.primitives import serialization

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    roles = tuple(dict.fromkeys(check_role(r) for r in ("router", *roles)))
    ca_key = _key()
    ca = _cert(ca_name, ca_key, ca_name, ca_key, ca=True, days=days)
    (folder / f"{CA_NAME}.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    if keep_ca_key:
        _write_secret(folder / f"{CA_NAME}.key", _pem_key(ca_key))
    lines = []
    for role in roles:
        key = _key()
        cert = _cert(role, key, ca_name, ca_key, ca=False, hosts=tuple(hosts) if role == "router" else ())
        (folder / f"{role}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_secret(folder / f"{role}.key", _pem_key(key))
        if role != "router":
            lines.append(f"{role}:{secrets.token_urlsafe(24)}")
    _write_secret(folder / CREDENTIALS, ("\n".join(lines) + "\n").encode())
    return CertSet(folder, roles)


# --------------------------------------------------------------------------- the policy


@dataclass(frozen=True)
class Permissions:
    """What one role may do, as key expressions under ``ates/<run>/`` (``ates/_flush/**`` added by the policy)."""

    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    watch: tuple[str, ...] = ()  # liveliness subscriber and liveliness query
    query: tuple[str, ...] = ()
    queryable: tuple[str, ...] = ()


def role_permissions(role: str, *, per_building_keys: bool = True) -> Permissions:
    """The keys each process of the platform uses (grid.protocol.messages.Keys and the process modules).

    With ``per_building_keys`` (``security.per_building_keys``, the default) a building may receive
    only its own ``coord/round/<id>``, ``coord/decision/<id>`` and ``aquifer/wells/<id>`` and the public
    ``clock``, ``coord/summary``, ``aquifer/summary`` and ``coord/end``: the full ``coord/round``,
    ``coord/decision`` and ``aquifer/state`` (every building's figures) go only to the roles that need
    them (docs/security.md, "Who learns what"). Without, every building receives the broadcast forms.
    """
    if role == "coordinator":
        return Permissions(
            put=("clock", "coord/**", "notice/coordinator", "permits/*/reply"),
            subscribe=("agents/*/plan", "agents/*/applied", "aquifer/state", "aquifer/forecast", "permits/*/request"),
            tokens=("coord/alive",),
            watch=("agents/*/alive", "*/alive"),
            query=("aquifer/interaction", "aquifer/permit_check"),
        )
    if role == "aquifer":
        return Permissions(
            put=("aquifer/**", "notice/aquifer"),
            subscribe=("agents/*/applied", "coord/decision", "clock", "coord/end", "permits/*/reply"),
            tokens=("aquifer/alive",),
            watch=("coord/alive",),
            queryable=("aquifer/interaction", "aquifer/permit_check"),
        )
    if role in OBSERVERS:
        return Permissions(subscribe=("**",), tokens=(f"{role}/alive",), watch=("**",))
    if role == "router":
        return Permissions()
    # a building
    b = role
    own: tuple[str, ...]
    if per_building_keys:
        own = (f"coord/round/{b}", f"coord/decision/{b}", f"aquifer/wells/{b}", "coord/summary", "aquifer/summary")
    else:
        own = ("coord/round", "coord/decision", "aquifer/state")
    return Permissions(
        put=(f"agents/{b}/**", f"permits/{b}/request", f"notice/{b}"),
        subscribe=("clock", *own, "coord/end", f"permits/{b}/reply"),
        tokens=(f"agents/{b}/alive", f"claims/{b}/*"),
        watch=("coord/alive", f"agents/{b}/alive", f"claims/{b}/*"),
    )


def _keys(root: str, rel: Iterable[str]) -> list[str]:
    return [f"{root}/{r}" for r in rel]


def acl_policy(
    roles: Iterable[str], run_id: str | None = None, *, mtls: bool = True, per_building_keys: bool = True
) -> ZenohConfig:
    """The router's ``access_control`` section: default deny, one subject and policy per role.

    Ingress (client -> router) limits what a role may send or declare; egress
    (router -> client) limits what it may receive. With ``mtls`` a subject
    needs both the user name and the certificate's common name.
    """
    root = f"ates/{run_id or '*'}"
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role in roles:
        if role == "router":
            continue
        p = role_permissions(role, per_building_keys=per_building_keys)
        ids: list[str] = []

        # called only inside this iteration, so binding role and ids late is correct
        def rule(name: str, flow: str, messages: list[str], keys: list[str]) -> None:
            if keys:
                rules.append(
                    {
                        "id": f"{role}:{name}",  # noqa: B023
                        "permission": "allow",
                        "flows": [flow],
                        "messages": messages,
                        "key_exprs": keys,
                    }
                )
                ids.append(f"{role}:{name}")  # noqa: B023

        flush = ["ates/_flush/**"]
        rule("put", "ingress", ["put", "delete"], _keys(root, p.put))
        # a publisher learns its subscribers from the router (writer-side filtering): without
        # these declarations it stops sending after its first sample
        rule("subscribers", "egress", ["declare_subscriber"], [f"{root}/**"] if p.put else [])
        rule("subscribe", "ingress", ["declare_subscriber"], _keys(root, p.subscribe))
        rule("receive", "egress", ["put", "delete"], _keys(root, p.subscribe))
        rule("tokens", "ingress", ["liveliness_token"], _keys(root, p.tokens))
        rule("watch", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], _keys(root, p.watch))
        rule("watch-in", "egress", ["liveliness_token", "reply"], _keys(root, p.watch))
        rule("query", "ingress", ["query"], _keys(root, p.query) + flush)
        rule("query-replies", "egress", ["reply", "declare_queryable"], _keys(root, p.query) + flush)
        rule("queryable", "ingress", ["declare_queryable", "reply"], _keys(root, p.queryable))
        rule("queries-in", "egress", ["query"], _keys(root, p.queryable))
        # Zenoh's advanced publishers and subscribers (the publisher cache that bridges a
        # restarted recorder, grid.runtime.bus) talk under ``<key>/@adv/...``, which no
        # wildcard of the rules above matches (a chunk starting with "@" is verbatim).
        # A publisher serves the cache of its own keys only: it declares the cache's
        # queryable and its detection token there and answers the queries that reach it.
        # A subscriber with history (the observers) queries the caches of what it may receive.
        own_adv = [f"{k}/@adv/**" for k in _keys(root, p.put)]
        heard_adv = [f"{k}/@adv/**" for k in _keys(root, p.subscribe)]
        rule("cache", "ingress", ["declare_queryable", "reply", "liveliness_token"], own_adv)
        rule("cache-in", "egress", ["query", "liveliness_token", "reply"], own_adv)
        # the cache's replies carry the samples under their own keys
        rule("cache-replies", "ingress", ["reply"], _keys(root, p.put))
        # a subscriber's history query is one wildcard (``<its key expr>/@adv/**``): the rule
        # must include it; what is answered is still limited to the own keys' caches above
        rule("cache-queries", "egress", ["query"], [f"{root}/**/@adv/**"] if p.put else [])
        rule("cache-watch", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], own_adv)
        rule("history", "ingress", ["query", "liveliness_token"], heard_adv)
        rule("history-watch", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], heard_adv)
        rule("history-in", "egress", ["reply", "liveliness_token", "declare_queryable"], heard_adv)
        rule("history-replies", "egress", ["reply"], _keys(root, p.subscribe))
        subj: dict[str, Any] = {"id": f"subject:{role}", "usernames": [role]}
        if mtls:
            subj["cert_common_names"] = [role]
        subjects.append(subj)
        policies.append({"id": f"policy:{role}", "rules": ids, "subjects": [subj["id"]]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


# --------------------------------------------------------------------------- zenoh configuration files


def _path_writer(path_root: str | None) -> Callable[[Path], str]:
    """How a configuration names a file: under ``path_root`` (another machine's folder) or absolute here."""
    if path_root:
        return lambda p: f"{path_root}/{p.name}"
    return lambda p: str(p.resolve())


def router_config(
    certs: CertSet,
    roles: Iterable[str],
    run_id: str | None,
    *,
    tls: bool = True,
    auth: bool = True,
    access_control: bool = True,
    path_root: str | None = None,
    mtls: bool = True,
    per_building_keys: bool = True,
) -> ZenohConfig:
    """The router's Zenoh configuration (endpoints are given on its command line)."""
    at = _path_writer(path_root)
    conf: ZenohConfig = {"transport": {}}
    if tls:
        conf["transport"]["link"] = {
            "tls": {
                "listen_private_key": at(certs.key("router")),
                "listen_certificate": at(certs.cert("router")),
                "root_ca_certificate": at(certs.ca_cert),
                "enable_mtls": bool(mtls),
            }
        }
    if auth:
        conf["transport"]["auth"] = {"usrpwd": {"dictionary_file": at(certs.credentials)}}
    if access_control:
        conf["access_control"] = acl_policy(roles, run_id, mtls=tls and mtls, per_building_keys=per_building_keys)
    return conf


def client_config(
    certs: CertSet,
    role: str,
    *,
    tls: bool = True,
    auth: bool = True,
    path_root: str | None = None,
    password: str | None = None,
    mtls: bool = True,
) -> ZenohConfig:
    at = _path_writer(path_root)
    conf: ZenohConfig = {"transport": {}}
    if tls:
        tls_conf: dict[str, str | bool] = {"root_ca_certificate": at(certs.ca_cert)}
        if mtls and certs.cert(role).exists():
            tls_conf.update(
                connect_private_key=at(certs.key(role)), connect_certificate=at(certs.cert(role)), enable_mtls=True
            )
        conf["transport"]["link"] = {"tls": tls_conf}
    if auth:
        pwd = password if password is not None else certs.passwords()[role]
        conf["transport"]["auth"] = {"usrpwd": {"user": role, "password": pwd}}
    return conf


def write_configs(
    certs: CertSet,
    run_id: str | None,
    out: str | os.PathLike[str] | None = None,
    *,
    tls: bool = True,
    auth: bool = True,
    access_control: bool = True,
    path_root: str | None = None,
    mtls: bool = True,
    per_building_keys: bool = True,
) -> dict[str, Path]:
    """``router.json5`` and ``<role>.json5`` for every other role into ``out`` (default: the cert folder)."""
    out = Path(out) if out else certs.folder
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    rc = router_config(
        certs,
        certs.roles,
        run_id,
        tls=tls,
        auth=auth,
        access_control=access_control,
        path_root=path_root,
        mtls=mtls,
        per_building_keys=per_building_keys,
    )
    files["router"] = out / "router.json5"
    _write_secret(files["router"], json.dumps(rc, indent=1).encode())
    for role in certs.roles:
        if role == "router":
            continue
        files[role] = out / f"{role}.json5"
        _write_secret(
            files[role],
            json.dumps(
                client_config(certs, role, tls=tls, auth=auth, path_root=path_root, mtls=mtls), indent=1
            ).encode(),
        )
    return files


def scenario_roles(building_ids: Iterable[str]) -> list[str]:
    return [*SERVICE_ROLES, *building_ids]
