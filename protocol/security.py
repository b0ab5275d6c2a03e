"""Secured swarms: key material (``cslam certs``) and the Zenoh config that uses it.

One directory (made by :func:`make_material`) holds everything a swarm needs::

    ca.pem, ca-key.pem          the swarm's certificate authority (self-signed)
    <node>.pem, <node>-key.pem  one certificate + key per node: every robot, ``world``, ``cli``
                                (common name = node name; SANs localhost and 127.0.0.1 plus --host)
    <node>.cred                 that node's user/password (JSON {"user", "password"})
    users.txt                   the user/password dictionary every node checks peers against
    acl.json                    the access-control policy (Zenoh's ``access_control`` object)
    manifest.json               swarm, robots, nodes, file names

Every private file (keys, credentials, dictionary) is mode 0600.

:func:`secure_config` turns the directory into Zenoh config insertions for one node
(``build_config`` applies them when ``--secure DIR`` is given):

- TLS with mutual authentication on both sides: every node listens and connects with
  its own certificate and checks the peer's against ``ca.pem``. Endpoints must be
  ``tls/host:port`` (``tcp/`` endpoints are refused; ``transport/link/protocols`` is
  ``["tls"]``, so nothing else is accepted either);
- user/password authentication: the node's own credentials plus the dictionary;
- access control, deny by default. Each node checks every message it *receives*
  (ingress) against what the sending node may emit (:func:`node_rights`); the sender
  is identified by its certificate's common name. Outgoing traffic (egress) to any
  known node is allowed within the swarm's keys: since every node runs the same
  policy, every message is checked once, at the node that receives it.

Zenoh applies the policy per hop: a client session (``cslam status`` / ``cslam up``
connected to the world) has its queries forwarded by the world, so the robots see
them as the world's. The world therefore holds the CLI's query rights as well.
"""
from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol import keys
from protocol.results import result as result_key, truth_log

WORLD = "world"
CLI = "cli"
RESERVED = (WORLD, CLI)
MANIFEST = "manifest.json"
DICTIONARY = "users.txt"
ACL_FILE = "acl.json"
CA_CERT, CA_KEY = "ca.pem", "ca-key.pem"
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
VALID_DAYS = 3650
_PRIVATE = 0o600
_ALL_MESSAGES = ("put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")


class SecurityError(Exception):
    """Key material is missing, malformed, or would be overwritten."""


@dataclass(frozen=True)
class NodeFiles:
    """Paths of one node's certificate, key and credentials inside a material directory."""

    cert: Path
    key: Path
    cred: Path


def node_files(directory: str | os.PathLike, node: str) -> NodeFiles:
    """Where ``node``'s files live in ``directory`` (they need not exist)."""
    d = Path(directory)
    keys.check_name(node, "node")
    return NodeFiles(d / f"{node}.pem", d / f"{node}-key.pem", d / f"{node}.cred")


# --------------------------------------------------------------------------- material


def make_material(directory: str | os.PathLike, robots: Iterable[str], swarm: str = "cslam",
                  hosts: Iterable[str] = (), force: bool = False) -> dict:
    """Write a CA, one cert/key/credential per node, the dictionary and the ACL; return the manifest.

    robots : robot ids (not ``world`` or ``cli``, which are always added).
    hosts : extra subject alternative names (DNS names or IP addresses) for every node.
    force : overwrite existing material; without it an existing file raises SecurityError.
    """
    robots = [keys.check_name(r, "robot") for r in robots]
    keys.check_name(swarm, "swarm")
    if not robots:
        raise SecurityError("need at least one robot")
    if len(set(robots)) != len(robots):
        raise SecurityError(f"duplicate robot ids in {robots}")
    clash = sorted(set(robots) & set(RESERVED))
    if clash:
        raise SecurityError(f"robot ids {clash} clash with the reserved node names {list(RESERVED)}")
    sans = list(dict.fromkeys([*DEFAULT_HOSTS, *hosts]))
    nodes = [*robots, WORLD, CLI]
    d = Path(directory)
    targets = [d / n for n in (CA_CERT, CA_KEY, DICTIONARY, ACL_FILE, MANIFEST)]
    for n in nodes:
        f = node_files(d, n)
        targets += [f.cert, f.key, f.cred]
    existing = [p.name for p in targets if p.exists()]
    if existing and not force:
        raise SecurityError(f"{d} already holds key material ({', '.join(existing[:4])}"
                            f"{' ...' if len(existing) > 4 else ''}); use --force to overwrite")
    d.mkdir(parents=True, exist_ok=True)

    ca_key = _new_key()
    ca_cert = _ca_certificate(ca_key, swarm)
    _write(d / CA_KEY, _key_pem(ca_key), private=True)
    _write(d / CA_CERT, _cert_pem(ca_cert))
    lines = []
    for n in nodes:
        f = node_files(d, n)
        key = _new_key()
        _write(f.key, _key_pem(key), private=True)
        _write(f.cert, _cert_pem(_node_certificate(key, n, sans, ca_key, ca_cert)))
        password = secrets.token_urlsafe(24)
        _write(f.cred, json.dumps({"user": n, "password": password}) + "\n", private=True)
        lines.append(f"{n}:{password}\n")
    _write(d / DICTIONARY, "".join(lines), private=True)
    _write(d / ACL_FILE, json.dumps(policy_description(swarm, robots), indent=2) + "\n")
    manifest = {"swarm": swarm, "robots": robots, "nodes": nodes, "hosts": sans,
                "ca": CA_CERT, "dictionary": DICTIONARY, "acl": ACL_FILE,
                "node_files": {n: {"cert": f"{n}.pem", "key": f"{n}-key.pem", "cred": f"{n}.cred"}
                               for n in nodes}}
    _write(d / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    return manifest


def load_manifest(directory: str | os.PathLike) -> dict:
    """The manifest of a material directory; SecurityError if absent or malformed."""
    path = Path(directory) / MANIFEST
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SecurityError(f"no key material at {directory} (cannot read {path}: {exc.strerror});"
                            f" make it with `cslam certs {directory}`") from None
    except ValueError as exc:
        raise SecurityError(f"bad {path}: {exc}") from None
    if not isinstance(m, dict) or not isinstance(m.get("robots"), list) or not m["robots"]:
        raise SecurityError(f"bad {path}: no robot list")
    return m


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _name(common_name: str, swarm: str | None = None):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    attrs = [x509.NameAttribute(NameOID.COMMON_NAME, common_name)]
    if swarm is not None:
        attrs.append(x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"cslam swarm {swarm}"))
    return x509.Name(attrs)


def _validity(builder):
    now = datetime.datetime.now(datetime.timezone.utc)
    return builder.not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(
        now + datetime.timedelta(days=VALID_DAYS))


def _ca_certificate(key, swarm: str):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    name = _name(f"cslam-{swarm}-ca", swarm)
    builder = _validity(x509.CertificateBuilder().subject_name(name).issuer_name(name)
                        .public_key(key.public_key()).serial_number(x509.random_serial_number()))
    builder = (builder.add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                            content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False,
                                            encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False))
    return builder.sign(key, hashes.SHA256())


def _node_certificate(key, node: str, sans: list[str], ca_key, ca_cert):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    alt = []
    for host in sans:
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            alt.append(x509.DNSName(host))
    builder = _validity(x509.CertificateBuilder().subject_name(_name(node)).issuer_name(ca_cert.subject)
                        .public_key(key.public_key()).serial_number(x509.random_serial_number()))
    builder = (builder.add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                            content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False,
                                            encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                     ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
               .add_extension(x509.SubjectAlternativeName(alt), critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                              critical=False))
    return builder.sign(ca_key, hashes.SHA256())


def _key_pem(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _cert_pem(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _write(path: Path, data: bytes | str, private: bool = False) -> None:
    """Write atomically; private files are created 0600 (never briefly world-readable)."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, _PRIVATE if private else 0o644)
    try:
        os.fchmod(fd, _PRIVATE if private else 0o644)
        os.write(fd, raw)
    finally:
        os.close(fd)
    os.replace(tmp, path)


# --------------------------------------------------------------------------- policy


def node_rights(swarm: str, node: str) -> dict[str, list[str]]:
    """What ``node`` may emit, by ACL message type -> key expressions (ingress at its peers).

    A key expression in a rule covers a message only if it *includes* the message's key
    (a subscriber on ``map/*`` needs a rule on ``map/*`` or wider, not ``map/r1``).
    """
    k = lambda suffix: f"{keys.ROOT}/{keys.check_name(swarm, 'swarm')}/{suffix}"  # noqa: E731
    cli_queries = [keys.status_all(swarm), k("result/**"), truth_log(swarm), keys.truth(swarm)]
    alive_any = [k("alive/**")]
    if node == WORLD:
        served = [k("archive/*"), keys.truth(swarm), keys.world_status(swarm), truth_log(swarm)]
        return {
            "put": [keys.frames_all(swarm), keys.comm_graph(swarm), keys.truth(swarm)],
            "declare_subscriber": [keys.step_done_all(swarm)],
            "declare_queryable": served,
            "reply": served + [keys.status_all(swarm), k("result/*")],  # relayed for its clients
            "query": cli_queries,  # relayed for its clients (cslam up / status in client mode)
            "liveliness_token": [keys.world_alive(swarm)],
            "declare_liveliness_subscriber": alive_any,
            "liveliness_query": alive_any,
        }
    if node == CLI:
        return {
            "query": cli_queries,
            "declare_liveliness_subscriber": alive_any,
            "liveliness_query": alive_any,
        }
    r = keys.check_name(node, "robot")
    served = [keys.status(swarm, r), result_key(swarm, r)]
    return {
        "put": [keys.map_summary(swarm, r), keys.fused(swarm, r), keys.step_done(swarm, r)],
        "declare_subscriber": [keys.frames(swarm, r), keys.map_all(swarm), keys.truth(swarm),
                               keys.comm_graph(swarm)],
        "declare_queryable": served,
        "reply": served,
        "query": [keys.frame_archive(swarm, r), keys.truth(swarm)],
        "liveliness_token": [keys.alive(swarm, r)],
        "declare_liveliness_subscriber": [keys.alive_all(swarm), keys.world_alive(swarm), *alive_any],
        "liveliness_query": [keys.alive_all(swarm), keys.world_alive(swarm), *alive_any],
    }


def cli_reads(swarm: str) -> list[str]:
    """Keys whose replies and liveliness a ``cli`` node reads (status, results, truth, alive)."""
    k = lambda suffix: f"{keys.ROOT}/{keys.check_name(swarm, 'swarm')}/{suffix}"  # noqa: E731
    return [keys.status_all(swarm), k("result/**"), truth_log(swarm), keys.truth(swarm), k("alive/**")]


def acl_config(swarm: str, robots: Iterable[str], node: str | None = None) -> dict[str, Any]:
    """Zenoh's ``access_control`` object for a swarm of ``robots`` plus ``world`` and ``cli``.

    Deny by default. Ingress: each subject (a node, by certificate common name) may send
    only what :func:`node_rights` lists. Egress: anything under ``cslam/<swarm>/**`` may
    go to a known node. For ``node == "cli"`` one more ingress rule lets any known node
    deliver replies and liveliness on :func:`cli_reads` keys: a client session gets them
    *relayed* by the node it is connected to (Zenoh checks ACL per hop; the relay has
    already checked the true origin on its own ingress).
    """
    robots = list(robots)
    nodes = [*robots, WORLD, CLI]
    rules, subjects, policies = [], [], []
    everyone = [f"node {n}" for n in nodes]
    for n in nodes:
        subjects.append({"id": f"node {n}", "cert_common_names": [n]})
        rights = node_rights(swarm, n)
        for msg, exprs in rights.items():
            rules.append({"id": f"{n} {msg}", "permission": "allow", "flows": ["ingress"],
                          "messages": [msg], "key_exprs": exprs})
        policies.append({"id": f"{n} may emit", "subjects": [f"node {n}"],
                         "rules": [f"{n} {msg}" for msg in rights]})
    rules.append({"id": "send within swarm", "permission": "allow", "flows": ["egress"],
                  "messages": list(_ALL_MESSAGES), "key_exprs": [f"{keys.ROOT}/{swarm}/**"]})
    policies.append({"id": "nodes may receive", "subjects": everyone, "rules": ["send within swarm"]})
    if node == CLI:
        rules.append({"id": "relayed to cli", "permission": "allow", "flows": ["ingress"],
                      "messages": ["reply", "liveliness_token", "declare_queryable"],
                      "key_exprs": cli_reads(swarm)})
        policies.append({"id": "cli reads relayed", "subjects": everyone, "rules": ["relayed to cli"]})
    return {"enabled": True, "default_permission": "deny",
            "rules": rules, "subjects": subjects, "policies": policies}


def policy_description(swarm: str, robots: Iterable[str]) -> dict[str, Any]:
    """What ``acl.json`` holds: every node's rights and the exact Zenoh objects used."""
    robots = list(robots)
    return {
        "swarm": swarm,
        "default_permission": "deny",
        "subjects": "certificate common name = node name (mutual TLS)",
        "ingress": "a node accepts from subject N only the messages listed under rights[N]",
        "egress": f"any message under {keys.ROOT}/{swarm}/** may be sent to a known node",
        "rights": {n: node_rights(swarm, n) for n in [*robots, WORLD, CLI]},
        "cli_accepts_relayed": {"messages": ["reply", "liveliness_token", "declare_queryable"],
                                "key_exprs": cli_reads(swarm)},
        "access_control": {"robots and world": acl_config(swarm, robots),
                           "cli": acl_config(swarm, robots, CLI)},
    }


# --------------------------------------------------------------------------- config


def secure_config(opts_dir: str | os.PathLike, node_name: str, swarm: str) -> dict[str, Any]:
    """Zenoh config insertions (key -> JSON value) that secure node ``node_name`` of ``swarm``.

    ``opts_dir`` is a directory made by ``cslam certs``; ``node_name`` is a robot id,
    ``world`` or ``cli``. Raises SecurityError if the node has no material there.
    """
    d = Path(opts_dir).resolve()
    manifest = load_manifest(d)
    robots = [keys.check_name(r, "robot") for r in manifest["robots"]]
    if node_name not in (*robots, *RESERVED):
        raise SecurityError(f"node {node_name!r} has no key material in {d} "
                            f"(nodes there: {', '.join([*robots, *RESERVED])})")
    f = node_files(d, node_name)
    for p in (d / CA_CERT, d / DICTIONARY, f.cert, f.key, f.cred):
        if not p.is_file():
            raise SecurityError(f"missing {p} (remake the material with `cslam certs {d} --force`)")
    try:
        cred = json.loads(f.cred.read_text(encoding="utf-8"))
        user, password = str(cred["user"]), str(cred["password"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SecurityError(f"bad credential file {f.cred}: {exc!r}") from None
    tls = "transport/link/tls"
    return {
        "transport/link/protocols": ["tls"],
        f"{tls}/root_ca_certificate": str(d / CA_CERT),
        f"{tls}/listen_certificate": str(f.cert),
        f"{tls}/listen_private_key": str(f.key),
        f"{tls}/connect_certificate": str(f.cert),
        f"{tls}/connect_private_key": str(f.key),
        f"{tls}/enable_mtls": True,
        f"{tls}/verify_name_on_connect": True,
        "transport/auth/usrpwd/user": user,
        "transport/auth/usrpwd/password": password,
        "transport/auth/usrpwd/dictionary_file": str(d / DICTIONARY),
        "access_control": acl_config(swarm, robots, node_name),
    }


#: listen endpoints of a secured peer given no ``--listen`` (Zenoh's default is tcp/[::]:0)
DEFAULT_PEER_LISTEN = ("tls/[::]:0",)


def check_endpoints(endpoints: Iterable[str]) -> None:
    """A secured node speaks TLS only: every endpoint must be ``tls/...``."""
    bad = [e for e in endpoints if not str(e).startswith("tls/")]
    if bad:
        raise SecurityError(f"--secure needs tls/ endpoints (e.g. tls/127.0.0.1:7447), not {bad}")


def tls_endpoint(port: int, host: str = "127.0.0.1") -> str:
    """The Zenoh TLS endpoint string ``tls/<host>:<port>``."""
    return f"tls/{host}:{port}"
