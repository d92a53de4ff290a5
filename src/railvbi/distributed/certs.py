"""Identities of a secure distributed run: a CA, one certificate (and/or password) per
participant, and the router's access control, written by ``railvbi certs`` and read by
``railvbi service ... --secure DIR``.

What a run's folder holds (``issue``)::

    OUT/ca.pem            the run's CA certificate (public: every participant has a copy)
    OUT/ca-key.pem        the CA's private key: keep it offline (only needed to issue more)
    OUT/run.json          run id, participants, router host names, the hash of the scenario it
                          was made for (for the record: the identities fit any scenario with
                          the same vehicle slots)
    OUT/router/           identity.json, ca.pem, cert.pem, key.pem, access.json [, users.txt]
    OUT/interface/        identity.json, ca.pem, cert.pem, key.pem [, password]
    OUT/bridge/           ...
    OUT/vehicle<k>/       one per vehicle slot k of the scenario
    OUT/observer/         (``observer=True``) may read everything of the run, publish nothing

Each participant folder is self-contained: copy it (and nothing else) to the host that runs
that participant. Private keys and passwords are written with mode 0600, folders 0700.

Authentication (``auth``):

- ``"tls"`` (default): mutual TLS. The router presents ``router/cert.pem`` (its subject
  alternative names are the ``router_hosts``) and accepts only clients whose certificate the
  run's CA signed; the certificate's common name is the participant name.
- ``"password"``: Zenoh user/password authentication (one random password per participant, the
  user name is the participant name); no client certificates. Links may be ``tls/`` (encrypted;
  the clients verify the router with ``ca.pem``) or ``tcp/`` (not encrypted).
- ``"both"``: both; the access control then requires both to name the participant.

Access control (``router/access.json``, Zenoh's ``access_control``; default deny): each
participant may publish only its own keys (:class:`railvbi.distributed.messages.Keys`): the
interface everything under ``interface/``; the bridge ``bridge/data``, ``bridge/checkpoint`` and
``join/bridge``; vehicle k ``vehicle/k/data``, ``vehicle/k/checkpoint`` and ``join/vehicle<k>``;
each its own liveliness token ``alive/<name>``; and subscribe only to what it needs (a publisher
is also told which subscriptions of the run exist: Zenoh publishers send only when they know of
one). Nobody may publish ``bridge/data``, ``interface/solution`` or ``interface/control`` but
their owner. The router refuses anything else without telling the sender.

The certificates are ECDSA P-256 / SHA-256, made with the ``cryptography`` library; a CA with
``pathLenConstraint = 0``, end-entity certificates with ``clientAuth`` (the router's also
``serverAuth``) and a validity of ``days`` days.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
import secrets
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from railvbi.distributed.messages import Keys
from railvbi.errors import InputError

AUTH_MODES = ("tls", "password", "both")
FORMAT = "railvbi-identity/1"
OBSERVER = "observer"
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1")


class CertsError(InputError):
    """A bad option of ``railvbi certs`` or an unusable identity folder (exit status 2)."""


# ---------------------------------------------------------------------------------------------
# issuing


def participant_names(scenario) -> list[str]:
    """The participant names of ``scenario``'s distributed run: "interface", "bridge" and
    "vehicle<k>" for every vehicle slot k (vehicles with DOFs; moving forces ride on the bridge)."""
    train = scenario.build_train()
    slots = [k for k, v in enumerate(train.vehicles) if v.model.is_constrained]
    return ["interface", "bridge", *(f"vehicle{k}" for k in slots)]


def issue(
    out,
    run_id: str,
    participants: list[str],
    *,
    router_hosts=DEFAULT_ROUTER_HOSTS,
    auth: str = "tls",
    days: int = 30,
    observer: bool = False,
    scenario_sha256: str = "",
    max_message_size: int | None = None,
    force: bool = False,
) -> Path:
    """Write the identity folder of a run (module docstring) into ``out``; returns its path.

    ``participants``: "interface", "bridge", "vehicle<k>" names (:func:`participant_names`).
    ``out`` must not exist or be empty (``force``: replaced). Written into a temporary folder
    beside it and moved into place, so a failure leaves nothing half written.
    """
    from cryptography.hazmat.primitives import serialization  # noqa: F401  (fail early if absent)

    out = Path(out)
    try:
        Keys(run_id)
    except ValueError as exc:
        raise CertsError(f"--run-id: {exc}") from None
    if auth not in AUTH_MODES:
        raise CertsError(f"--auth must be one of {', '.join(AUTH_MODES)} (got {auth!r})")
    if not 1 <= days <= 3650:
        raise CertsError(f"--days must be between 1 and 3650 (got {days})")
    hosts = list(dict.fromkeys(router_hosts))
    if not hosts:
        raise CertsError("--router-host: at least one host name or address")
    for h in hosts:
        if not (_is_ip(h) or _is_host_name(h)):
            raise CertsError(f"--router-host {h!r}: not a host name or IP address")
    names = list(participants) + ([OBSERVER] if observer else [])
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not force:
            raise CertsError(f"{out}: exists and is not empty (use --force to replace it)")
        if not out.is_dir():
            raise CertsError(f"{out}: is not a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        _write(tmp, run_id, names, hosts, auth, days, scenario_sha256, max_message_size)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


_LABEL = re.compile(r"(?!-)[A-Za-z0-9_-]{1,63}(?<!-)")  # (an underscore: compose service names)


def _is_host_name(h: str) -> bool:
    """A DNS name (RFC 1123: labels of 1-63 letters, digits and inner hyphens, 253 in all; a
    trailing dot allowed)."""
    labels = h[:-1].split(".") if h.endswith(".") else h.split(".")
    return 0 < len(h) <= 253 and all(_LABEL.fullmatch(label) for label in labels)


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


def _write(tmp: Path, run_id, names, hosts, auth, days, sha, max_message_size) -> None:
    now = datetime.datetime.now(datetime.UTC)
    os.chmod(tmp, 0o700)
    tls = auth in ("tls", "both")
    passwords = {n: secrets.token_urlsafe(24) for n in names} if auth != "tls" else {}
    ca_key, ca_cert = _ca(f"railvbi run {run_id} CA", now, days)
    _pem(tmp / "ca.pem", ca_cert)
    _key(tmp / "ca-key.pem", ca_key)
    identities = [("router", "router")] + [(n, _role(n)) for n in names]
    for name, role in identities:
        d = tmp / name
        d.mkdir(mode=0o700)
        shutil.copyfile(tmp / "ca.pem", d / "ca.pem")
        if tls or name == "router":
            key, cert = _leaf(name, ca_key, ca_cert, now, days, hosts if name == "router" else ())
            _pem(d / "cert.pem", cert)
            _key(d / "key.pem", key)
        ident = {
            "format": FORMAT,
            "name": name,
            "role": role,
            "run_id": run_id,
            "auth": auth,
            "scenario_sha256": sha,
        }
        if role == "vehicle":
            ident["slot"] = int(name[len("vehicle") :])
        if name == "router":
            ident["hosts"] = hosts
            if max_message_size:
                ident["max_message_size"] = int(max_message_size)
            (d / "access.json").write_text(
                json.dumps(access_control(run_id, names, auth), indent=2) + "\n"
            )
            if passwords:
                _secret(d / "users.txt", "".join(f"{n}:{p}\n" for n, p in passwords.items()))
        elif passwords:
            _secret(d / "password", passwords[name] + "\n")
        (d / "identity.json").write_text(json.dumps(ident, indent=2) + "\n")
    manifest = {
        "format": FORMAT,
        "run_id": run_id,
        "participants": [n for n in names if n != OBSERVER],
        "observer": OBSERVER in names,
        "router_hosts": hosts,
        "auth": auth,
        "scenario_sha256": sha,
        "not_after": (now + datetime.timedelta(days=days)).isoformat(timespec="seconds"),
    }
    (tmp / "run.json").write_text(json.dumps(manifest, indent=2) + "\n")


def _role(name: str) -> str:
    if name.startswith("vehicle"):
        return "vehicle"
    return name  # interface, bridge, observer


def _ca(cn: str, now, days):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return key, cert


def _key_usage(ca: bool):
    from cryptography import x509

    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _leaf(cn: str, ca_key, ca_cert, now, days, hosts):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    usages = [ExtendedKeyUsageOID.CLIENT_AUTH]
    if hosts:
        usages.insert(0, ExtendedKeyUsageOID.SERVER_AUTH)
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    if hosts:
        sans = [x509.IPAddress(ipaddress.ip_address(h)) if _is_ip(h) else x509.DNSName(h) for h in hosts]
        builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    return key, builder.sign(ca_key, hashes.SHA256())


def _pem(path: Path, cert) -> None:
    from cryptography.hazmat.primitives import serialization

    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _key(path: Path, key) -> None:
    from cryptography.hazmat.primitives import serialization

    data = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    _secret(path, data)


def _secret(path: Path, data: str | bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)


# ---------------------------------------------------------------------------------------------
# the access control


def _rule(rule_id: str, messages: list[str], keys: list[str], flow: str) -> dict:
    return {
        "id": rule_id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": keys,
    }


def access_control(run_id: str, names: list[str], auth: str = "tls") -> dict:
    """Zenoh's ``access_control`` for the router of a run (default deny; module docstring)."""
    k = Keys(run_id)
    to_participants = [k.join_reply, k.start, k.solution, k.control, k.checkpoint]
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    for name in names:
        role = _role(name)
        if role == "interface":
            put = [f"railvbi/{run_id}/interface/**"]
            sub = [k.join_all, k.vehicle_data_all, k.bridge_data]
            sub += [k.vehicle_checkpoint_all, k.bridge_checkpoint]  # CheckpointAck
            watch = [k.alive_all]
            token = [k.alive("interface")]
        elif role == OBSERVER:
            put, sub, watch, token = [], [k.everything], [k.alive_all], []
        else:
            if role == "bridge":
                own = [k.bridge_data, k.bridge_checkpoint]
            else:
                slot = int(name[len("vehicle") :])
                own = [k.vehicle_data(slot), k.vehicle_checkpoint(slot)]
            put = [*own, k.join(name)]
            sub, watch, token = to_participants, [k.alive("interface")], [k.alive(name)]
        ids: list[str] = []

        def add(suffix, messages, keys, flow, name=name, ids=ids):
            if keys:
                rules.append(_rule(f"{name}-{suffix}", messages, keys, flow))
                ids.append(f"{name}-{suffix}")

        add("publish", ["put"], put, "ingress")
        add("subscribe", ["declare_subscriber"], sub, "ingress")
        add("watch", ["declare_liveliness_subscriber", "liveliness_query"], watch, "ingress")
        add("token", ["liveliness_token"], token, "ingress")
        add("receive", ["put"], sub, "egress")
        add("receive-tokens", ["liveliness_token", "reply"], watch, "egress")
        # the router tells a publisher which subscriptions exist (Zenoh publishers send only
        # when they know of one): the key expressions of the run, no data
        add("announce", ["declare_subscriber"], [k.everything] if put else [], "egress")
        subject: dict = {"id": name}
        if auth in ("tls", "both"):
            subject["cert_common_names"] = [name]
        if auth in ("password", "both"):
            subject["usernames"] = [name]
        subjects.append(subject)
        policies.append({"id": name, "rules": ids, "subjects": [name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# ---------------------------------------------------------------------------------------------
# reading an identity folder


@dataclass(frozen=True)
class Identity:
    """One participant's (or the router's) folder of ``issue``."""

    folder: Path
    name: str
    role: str
    run_id: str
    auth: str
    slot: int = -1
    scenario_sha256: str = ""
    max_message_size: int | None = None

    @property
    def tls(self) -> bool:
        """Mutual TLS (client certificates)."""
        return self.auth in ("tls", "both")

    @property
    def password(self) -> bool:
        """User/password authentication."""
        return self.auth in ("password", "both")

    def zenoh_settings(self) -> dict[str, object]:
        """Zenoh config entries (path -> value) for this identity's session."""
        f = self.folder
        out: dict[str, object] = {"transport/link/tls/root_ca_certificate": str(f / "ca.pem")}
        if self.role == "router":
            out["transport/link/tls/listen_certificate"] = str(f / "cert.pem")
            out["transport/link/tls/listen_private_key"] = str(f / "key.pem")
            out["transport/link/tls/enable_mtls"] = self.tls
            out["access_control"] = json.loads((f / "access.json").read_text())
            if self.password:
                out["transport/auth/usrpwd/dictionary_file"] = str(f / "users.txt")
            if self.max_message_size:
                out["transport/link/rx/max_message_size"] = self.max_message_size
            return out
        if self.tls:
            out["transport/link/tls/connect_certificate"] = str(f / "cert.pem")
            out["transport/link/tls/connect_private_key"] = str(f / "key.pem")
            out["transport/link/tls/enable_mtls"] = True
        if self.password:
            out["transport/auth/usrpwd/user"] = self.name
            out["transport/auth/usrpwd/password"] = (f / "password").read_text().strip()
        return out


def _check_validity(path: Path, now: datetime.datetime | None) -> None:
    """CertsError if the certificate in ``path`` is unreadable, expired or not yet valid (a TLS
    handshake with it fails, and the participant would only see no answer until its join
    timeout)."""
    from cryptography import x509

    try:
        cert = x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise CertsError(f"{path}: not a PEM certificate ({exc})") from None
    now = now or datetime.datetime.now(datetime.UTC)
    after, before = cert.not_valid_after_utc, cert.not_valid_before_utc
    if now > after:
        raise CertsError(
            f"{path}: expired on {after:%Y-%m-%d %H:%M} UTC; make the run's identities anew "
            "(`railvbi certs ... --days N`)"
        )
    if now < before:
        raise CertsError(
            f"{path}: not valid before {before:%Y-%m-%d %H:%M} UTC (it is {now:%Y-%m-%d %H:%M} "
            "UTC here): check this host's clock"
        )


SECRETS = ("key.pem", "password", "users.txt")  # files of an identity no one else may read


def load_identity(folder, now: datetime.datetime | None = None) -> Identity:
    """Read the identity folder ``folder`` (a participant's or the router's); CertsError naming
    the file and the problem if it is not one (also a certificate outside its validity at
    ``now``, default the current time)."""
    f = Path(folder)
    path = f / "identity.json"
    if not f.is_dir():
        raise CertsError(f"{f}: --secure needs an identity folder of `railvbi certs` (not found)")
    try:
        ident = json.loads(path.read_text())
    except FileNotFoundError:
        raise CertsError(
            f"{path}: missing (--secure takes one participant's folder, e.g. certs/vehicle0)"
        ) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise CertsError(f"{path}: unreadable: {exc}") from None
    if not isinstance(ident, dict) or ident.get("format") != FORMAT:
        raise CertsError(f"{path}: not an identity of `railvbi certs` (format {FORMAT})")
    try:
        identity = Identity(
            folder=f.resolve(),
            name=str(ident["name"]),
            role=str(ident["role"]),
            run_id=str(ident["run_id"]),
            auth=str(ident["auth"]),
            slot=int(ident.get("slot", -1)),
            scenario_sha256=str(ident.get("scenario_sha256", "")),
            max_message_size=ident.get("max_message_size"),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise CertsError(f"{path}: bad or missing key: {exc}") from None
    if identity.auth not in AUTH_MODES:
        raise CertsError(f"{path}: auth: must be one of {', '.join(AUTH_MODES)}")
    needed = ["ca.pem"]
    if identity.tls or identity.role == "router":
        needed += ["cert.pem", "key.pem"]
    if identity.role == "router":
        needed.append("access.json")
        if identity.password:
            needed.append("users.txt")
    elif identity.password:
        needed.append("password")
    for name in needed:
        if not (f / name).is_file():
            raise CertsError(f"{f / name}: missing from the identity folder")
    for name in ("ca.pem", "cert.pem"):
        if name in needed:
            _check_validity(f / name, now)
    for name in SECRETS:  # as ssh does with a private key: a secret others can read is refused
        path = f / name
        if name in needed and path.stat().st_mode & 0o077:
            mode = path.stat().st_mode & 0o777
            raise CertsError(
                f"{path}: readable or writable by others (mode {mode:04o}); it is this "
                f"participant's secret: `chmod 600 {path}` (railvbi certs writes it so)"
            )
    return identity
