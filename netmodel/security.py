"""Who may speak in a run: zenoh user/password authentication and an access-control list.

Without it any process that reaches the router can publish poses or commands into a run. With
it (``swarm router --secure-dir DIR``, ``swarm run --secure``) the router admits only the users
in its password file, and lets each say only what its part of the run needs:

* ``robot-<i>`` may put its own pose and truth, hold its own liveliness token, and subscribe to
  the poses and to its own and the broadcast commands;
* ``supervisor`` may put commands, hold its token, and subscribe to truth, to the robots'
  liveliness and to the relays' reports;
* ``relay-<k>`` (``netmodel.relay``, one per router) may subscribe to the poses and the
  broadcast commands (its heartbeat), put what it delivers to the robots it serves (``id %
  relays == k``) and its report, and hold its own token; a robot may subscribe to what is
  delivered to it.

Everything else is denied, in both directions (zenoh's ``default_permission = "deny"``): a
robot's put on another robot's pose key or on a command key is dropped by the router and never
reaches a subscriber. The rules are written from :class:`session.Keys`, so they follow its key
space; a robot's pose rule is ``.../pose/**/<id>``, which covers its pose whatever
partitioning sits between ``pose`` and the id (robot ids end every per-robot key, see
``session.key_id``).

Routers mesh over ``tls/`` links with mutual TLS: both ends show the run's router certificate
and accept only one signed by the run's CA, whose key is dropped once it has signed, so a router
of another run, or one holding only stolen passwords, cannot join. The ACL names that link by
the certificate it proved (``cert_common_names`` on ``tls``) and lets it carry all the run's
keys; the dialling router also logs in as the user ``router``, as every link to a router with
a password file must.

A run's secret directory holds ``passwords`` (the router's ``user:password`` lines), ``acl.json``
(the ``access_control`` section), one ``<user>.cred`` per process (its own single
``user:password`` line, ``router.cred`` for a router that dials another) and ``ca.pem``,
``router.pem`` and ``router.key``, all mode 0600 in a 0700 directory: hand each robot,
relay or supervisor host only its own ``.cred`` file, and each router host ``passwords``,
``acl.json``, ``router.cred``, ``ca.pem``, ``router.pem`` and ``router.key`` (a router that only
dials others needs only its own clients' lines of ``passwords``: :func:`host_secrets`, what
``swarm run --cluster --secure`` sends each worker). docs/middleware.md says how the zenoh
behaviour this relies on was measured.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from swarm_emulator.netmodel.session import Keys

PASSWORDS = "passwords"
ACL = "acl.json"
SUPERVISOR = "supervisor"
ROUTER = "router"  # the user a router logs in as when it joins another's mesh
CA_CERT, ROUTER_CERT, ROUTER_KEY = "ca.pem", "router.pem", "router.key"
ROUTER_CN = "swarm-router"  # the routers' certificate's common name, which the ACL names
CERT_DAYS = 30


class SecurityError(ValueError):
    """A secret file is missing, malformed or readable by others; the message names it."""


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str

    def __repr__(self) -> str:  # never print a password into a log
        return f"Credentials(user={self.user!r})"


def robot_user(i: int) -> str:
    return f"robot-{i}"


def relay_user(k: int) -> str:
    return f"relay-{k}"


def cred_path(secret_dir: Path, user: str) -> Path:
    return Path(secret_dir) / f"{user}.cred"


def _chunks_before_wildcard(key_expr: str) -> list[str]:
    chunks = key_expr.split("/")
    n = next((k for k, c in enumerate(chunks) if "*" in c or "$" in c), len(chunks))
    return chunks[:n]


def subtree(key_expr: str) -> str:
    """Everything under the fixed part of ``key_expr``: ``a/b/*`` -> ``a/b/**``."""
    return "/".join(_chunks_before_wildcard(key_expr) + ["**"])


def own(key_expr_all: str, i: int) -> str:
    """The keys of robot ``i`` in the family ``key_expr_all`` (e.g. ``Keys.pose_all``), with any
    chunks between the fixed part and the id: ``a/pose/*`` -> ``a/pose/**/3``."""
    return "/".join(_chunks_before_wildcard(key_expr_all) + ["**", str(i)])


def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> dict:
    return {"id": rule_id, "messages": messages, "flows": [flow], "permission": "allow",
            "key_exprs": sorted(set(key_exprs))}


def acl(run: str, n_robots: int, relays: int = 1) -> dict:
    """The ``access_control`` section for run ``run`` with robots 0 .. n_robots - 1 and relays
    0 .. relays - 1.

    Ingress is what a process sends to the router, egress what the router forwards to it."""
    keys = Keys(run)
    cmds = [keys.cmd_all] + [keys.cmd(i) for i in range(n_robots)]
    rules, subjects, policies = [], [], []

    def grant(user: str, own_rules: list[dict]) -> None:
        rules.extend(own_rules)
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"rules": [r["id"] for r in own_rules], "subjects": [user]})

    for i in range(n_robots):
        u = robot_user(i)
        grant(u, [
            _rule(f"{u}-says", ["put"], "ingress", [own(keys.pose_all, i), keys.truth(i)]),
            _rule(f"{u}-alive", ["liveliness_token"], "ingress", [keys.robot_alive(i)]),
            _rule(f"{u}-listens", ["declare_subscriber"], "ingress",
                  [subtree(keys.pose_all), keys.relayed(i), keys.cmd(i), keys.cmd_all]),
            _rule(f"{u}-hears", ["put"], "egress",
                  [subtree(keys.pose_all), keys.relayed(i), keys.cmd(i), keys.cmd_all]),
            # a client sends a put only where it knows of a subscriber: it must learn of those
            # on the keys it publishes (the declarations say only who listens where)
            _rule(f"{u}-is-heard", ["declare_subscriber"], "egress",
                  [subtree(keys.pose_all), subtree(keys.truth_all)]),
        ])
    u = SUPERVISOR
    grant(u, [
        _rule(f"{u}-says", ["put"], "ingress", cmds),
        _rule(f"{u}-alive", ["liveliness_token"], "ingress", [keys.supervisor_alive]),
        _rule(f"{u}-listens", ["declare_subscriber"], "ingress",
              [subtree(keys.truth_all), subtree(keys.relay_report_all)]),
        _rule(f"{u}-watches", ["declare_liveliness_subscriber"], "ingress",
              [subtree(keys.robot_alive_all)]),
        _rule(f"{u}-hears", ["put"], "egress", [subtree(keys.truth_all), subtree(keys.relay_report_all)]),
        _rule(f"{u}-sees", ["liveliness_token"], "egress", [subtree(keys.robot_alive_all)]),
        _rule(f"{u}-is-heard", ["declare_subscriber"], "egress", cmds),
    ])
    for k in range(relays):
        u = relay_user(k)
        served = [keys.relayed(i) for i in range(k, n_robots, relays)]  # netmodel.relay's share
        grant(u, [
            _rule(f"{u}-says", ["put"], "ingress", [*served, keys.relay_report(k)]),
            _rule(f"{u}-alive", ["liveliness_token"], "ingress", [keys.relay_alive(k)]),
            _rule(f"{u}-listens", ["declare_subscriber"], "ingress", [subtree(keys.pose_all), keys.cmd_all]),
            _rule(f"{u}-hears", ["put"], "egress", [subtree(keys.pose_all), keys.cmd_all]),
            _rule(f"{u}-is-heard", ["declare_subscriber"], "egress", [*served, keys.relay_report(k)]),
        ])
    # Routers of a mesh forward whatever their clients may say and hear, so the link between two
    # of them carries the run's every key both ways. That link is named by the certificate it
    # proved (mutual TLS with the run's CA), not by a user: the login is one-way, the router that
    # dialled sees no user on it (docs/middleware.md), and a client could claim any zid.
    rules.append({"id": "routers-relay", "messages": MESH_MESSAGES, "flows": ["ingress", "egress"],
                  "permission": "allow", "key_exprs": [keys.everything]})
    subjects.append({"id": "routers", "cert_common_names": [ROUTER_CN], "link_protocols": ["tls"]})
    policies.append({"rules": ["routers-relay"], "subjects": ["routers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


MESH_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


def _write_secret(path: Path, text: str | bytes) -> None:
    """Create ``path`` readable by its owner only, from the first byte (no window at 0644)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(text.encode() if isinstance(text, str) else text)


def write_router_certificates(secret_dir: Path, hosts: list[str] | tuple[str, ...] = ()) -> None:
    """Write a fresh CA's certificate ``ca.pem`` and a certificate ``router.pem`` with its key
    ``router.key`` signed by it into ``secret_dir`` (files 0600). Every router of the run gets
    all three: it shows ``router.pem`` on either end of a mesh link and accepts only a peer whose
    certificate ``ca.pem`` signed. The CA's own key is never written: no further certificate can
    be made for this run, so a router of another run (another CA) cannot join. The certificate
    names 127.0.0.1, localhost and ``hosts`` (names or addresses the other routers dial)."""
    secret_dir = Path(secret_dir)
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=CERT_DAYS)  # hosts' clocks differ
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "swarm-run-ca")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                                       key_cert_sign=True, crl_sign=True, encipher_only=False,
                                       decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    names: list[x509.GeneralName] = []
    for host in dict.fromkeys(["127.0.0.1", "localhost", *hosts]):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ROUTER_CN)]))
            .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            # a router is the TLS server of the links it accepts and the client of those it opens
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    pem = serialization.Encoding.PEM
    _write_secret(secret_dir / CA_CERT, ca.public_bytes(pem))
    _write_secret(secret_dir / ROUTER_CERT, cert.public_bytes(pem))
    _write_secret(secret_dir / ROUTER_KEY, key.private_bytes(pem, serialization.PrivateFormat.PKCS8,
                                                            serialization.NoEncryption()))


def write_run_secrets(secret_dir: Path, run: str, n_robots: int, relays: int = 1,
                      tls_hosts: list[str] | tuple[str, ...] = ()) -> list[str]:
    """Write fresh random credentials, the ACL and the routers' certificates
    (:func:`write_router_certificates`, naming ``tls_hosts`` too) for a run into the new or
    empty directory ``secret_dir`` (mode 0700, files 0600); returns the users."""
    secret_dir = _new_secret_dir(secret_dir)
    users = [robot_user(i) for i in range(n_robots)] + [SUPERVISOR] + [relay_user(k) for k in range(relays)] \
        + [ROUTER]
    creds = {u: Credentials(u, secrets.token_urlsafe(24)) for u in users}  # no ':' in urlsafe
    _write_secret(secret_dir / PASSWORDS, "".join(f"{c.user}:{c.password}\n" for c in creds.values()))
    _write_secret(secret_dir / ACL, json.dumps(acl(run, n_robots, relays), indent=1) + "\n")
    for c in creds.values():
        _write_secret(cred_path(secret_dir, c.user), f"{c.user}:{c.password}\n")
    write_router_certificates(secret_dir, tls_hosts)
    return users


def _new_secret_dir(secret_dir: Path) -> Path:
    """``secret_dir`` made (mode 0700) if new, refused if it holds anything."""
    secret_dir = Path(secret_dir)
    if secret_dir.exists() and any(secret_dir.iterdir()):
        raise SecurityError(f"{secret_dir}: exists and is not empty; not overwriting secrets")
    secret_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(secret_dir, 0o700)
    return secret_dir


def host_secrets(secret_dir: Path, users: list[str] | tuple[str, ...]) -> dict[str, str]:
    """What a host whose router joins the run's mesh needs to carry the processes of ``users``
    (its robots and relay), by file name: the router's files, its ``passwords`` holding only
    ``users``' lines (nobody else logs in to that router: it dials the others), and the
    ``.cred`` file of each of ``users``; not the supervisor's password, nor another host's
    robots'. :func:`write_secrets` writes them there."""
    secret_dir = Path(secret_dir)
    lines = _private_text(secret_dir / PASSWORDS).splitlines(keepends=True)
    files = {PASSWORDS: "".join(x for x in lines if x.partition(":")[0] in users)}
    for name in (ACL, CA_CERT, ROUTER_CERT, ROUTER_KEY, *(cred_path(secret_dir, u).name for u in (ROUTER, *users))):
        files[name] = _private_text(secret_dir / name)
    return files


def write_secrets(secret_dir: Path, files: dict[str, str]) -> None:
    """Write ``files`` (:func:`host_secrets`) into the new or empty ``secret_dir`` (mode 0700,
    files 0600)."""
    secret_dir = _new_secret_dir(secret_dir)
    for name, data in files.items():
        _write_secret(secret_dir / Path(name).name, data)


def _private_text(path: Path) -> str:
    path = Path(path)
    try:
        st = path.stat()
        text = path.read_text()
    except OSError as exc:
        raise SecurityError(f"{path}: cannot read ({exc.strerror})") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SecurityError(f"{path}: readable by others (mode {stat.S_IMODE(st.st_mode):04o}); "
                            f"chmod 600 {path}")
    return text


def _parse_line(line: str, path: Path, lineno: int) -> Credentials:
    user, colon, password = line.strip().partition(":")
    if not colon or not user or not password:
        raise SecurityError(f"{path}:{lineno}: expected user:password")
    return Credentials(user, password)


def read_credentials(path: Path) -> Credentials:
    """One process's credentials: a file holding the single line ``user:password``."""
    lines = [x for x in _private_text(path).splitlines() if x.strip()]
    if len(lines) != 1:
        raise SecurityError(f"{path}: expected one line user:password, found {len(lines)}")
    return _parse_line(lines[0], Path(path), 1)


@dataclass(frozen=True)
class TlsFiles:
    """What a router shows and trusts on ``tls/`` links (``session.config(tls=...)``)."""
    ca: Path
    cert: Path
    key: Path


def read_tls_files(secret_dir: Path) -> TlsFiles:
    """``ca.pem``, ``router.pem`` and ``router.key`` of ``secret_dir``, checked before zenoh
    sees them (zenoh's own errors do not name the file): private, PEM, the certificate signed by
    the CA and matching the key."""
    secret_dir = Path(secret_dir)
    files = TlsFiles(*(secret_dir / name for name in (CA_CERT, ROUTER_CERT, ROUTER_KEY)))
    certs = {}
    for path in (files.ca, files.cert):
        text = _private_text(path).encode()
        try:
            certs[path] = x509.load_pem_x509_certificate(text)
        except ValueError:
            raise SecurityError(f"{path}: not a PEM certificate") from None
    text = _private_text(files.key).encode()
    try:
        key = serialization.load_pem_private_key(text, password=None)
    except (ValueError, TypeError):
        raise SecurityError(f"{files.key}: not an unencrypted PEM private key") from None
    try:
        certs[files.cert].verify_directly_issued_by(certs[files.ca])
    except (ValueError, TypeError, InvalidSignature):
        raise SecurityError(f"{files.cert}: not signed by {files.ca} (files of different runs?)") from None
    if key.public_key() != certs[files.cert].public_key():
        raise SecurityError(f"{files.key}: not the key of {files.cert}")
    return TlsFiles(files.ca.resolve(), files.cert.resolve(), files.key.resolve())


@dataclass(frozen=True)
class RouterSecrets:
    passwords: Path  # zenoh reads it itself (``dictionary_file``)
    acl: dict
    tls: TlsFiles | None = None  # for a router with tls/ endpoints (its mesh links)
    login: Credentials | None = None  # for a router that joins another's mesh


def read_router_secrets(secret_dir: Path, tls: bool = False, joins: bool = False) -> RouterSecrets:
    """The password file and ACL of ``secret_dir``, checked before zenoh sees them; with
    ``tls`` its certificates (:func:`read_tls_files`), with ``joins`` (the router connects to
    another) the router user's ``router.cred``, which the other router's password file asks."""
    secret_dir = Path(secret_dir)
    passwords = secret_dir / PASSWORDS
    for k, line in enumerate(_private_text(passwords).splitlines(), 1):
        if line.strip():
            _parse_line(line, passwords, k)
    try:
        rules = json.loads(_private_text(secret_dir / ACL))
    except json.JSONDecodeError as exc:
        raise SecurityError(f"{secret_dir / ACL}: not JSON ({exc})") from None
    if not isinstance(rules, dict) or rules.get("enabled") is not True:
        raise SecurityError(f"{secret_dir / ACL}: expected an access_control object with enabled = true")
    login = read_credentials(cred_path(secret_dir, ROUTER)) if joins else None
    if login is not None and login.user != ROUTER:
        raise SecurityError(f"{cred_path(secret_dir, ROUTER)}: user {login.user!r}, expected {ROUTER!r}")
    return RouterSecrets(passwords.resolve(), rules, read_tls_files(secret_dir) if tls else None, login)
