"""``railvbi certs``: the identity folder of a secure run (CA, certificates, passwords, access
control), checked with the ``cryptography`` library and against the keys of the protocol."""

from __future__ import annotations

import json
import stat

import pytest
from conftest import SCENARIOS
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from railvbi.cli import main
from railvbi.distributed.certs import (
    CertsError,
    access_control,
    issue,
    load_identity,
    participant_names,
)
from railvbi.distributed.messages import Keys
from railvbi.distributed.transport import key_matches
from railvbi.scenario.load import load_scenario

TRAIN = SCENARIOS / "ice3-train-two-span-psd.toml"
NAMES = ["interface", "bridge", "vehicle0", "vehicle1", "vehicle2", "vehicle3"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return issue(tmp_path_factory.mktemp("c") / "run", "r1", NAMES, observer=True)


def _cert(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_participant_names_are_the_vehicle_slots_of_the_scenario(tmp_path):
    """Vehicles with DOFs get a slot; a moving force rides on the bridge and gets none."""
    assert participant_names(load_scenario(TRAIN)) == NAMES
    text = (SCENARIOS / "yang-yau-sprung-mass.toml").read_text()
    text = text.replace(
        "[irregularity]",
        '[[vehicles]]\nkind = "moving_force"\nposition = -5.0\nload = 1e5\n\n[irregularity]',
    )
    (tmp_path / "mixed.toml").write_text(text)
    assert participant_names(load_scenario(tmp_path / "mixed.toml")) == [
        "interface",
        "bridge",
        "vehicle0",
    ]


def test_every_certificate_is_signed_by_the_run_ca_and_names_its_participant(folder):
    """Each participant's certificate verifies against the run's CA (ECDSA P-256), is not a CA,
    is for client authentication and has the participant name as common name; the router's is
    also for server authentication with the router hosts as subject alternative names."""
    ca = _cert(folder / "ca.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for name in [*NAMES, "observer", "router"]:
        cert = _cert(folder / name / "cert.pem")
        ca.public_key().verify(
            cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm)
        )
        assert cert.issuer == ca.subject
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == name
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        usages = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in usages
        assert (ExtendedKeyUsageOID.SERVER_AUTH in usages) == (name == "router")
        assert (folder / name / "ca.pem").read_bytes() == (folder / "ca.pem").read_bytes()
    sans = _cert(folder / "router" / "cert.pem").extensions.get_extension_for_class(
        x509.SubjectAlternativeName
    )
    assert sans.value.get_values_for_type(x509.DNSName) == ["localhost"]
    assert [str(a) for a in sans.value.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]


def test_private_keys_are_readable_by_the_owner_only(folder):
    for path in [folder / "ca-key.pem", *folder.glob("*/key.pem")]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    for d in [folder, *[p for p in folder.iterdir() if p.is_dir()]]:
        assert stat.S_IMODE(d.stat().st_mode) == 0o700, d


def test_identities_name_their_run_role_and_slot(folder):
    ident = load_identity(folder / "vehicle2")
    assert (ident.name, ident.role, ident.run_id, ident.slot, ident.auth) == (
        "vehicle2",
        "vehicle",
        "r1",
        2,
        "tls",
    )
    settings = ident.zenoh_settings()
    assert settings["transport/link/tls/enable_mtls"] is True
    assert settings["transport/link/tls/connect_certificate"].endswith("vehicle2/cert.pem")
    router = load_identity(folder / "router").zenoh_settings()
    assert router["access_control"]["default_permission"] == "deny"
    assert router["transport/link/tls/listen_certificate"].endswith("router/cert.pem")


def _allowed(acl: dict, name: str, message: str, key: str, flow: str = "ingress") -> bool:
    """Whether the router lets subject ``name`` send ``message`` on concrete ``key``."""
    policy = next(p for p in acl["policies"] if name in p["subjects"])
    rules = {r["id"]: r for r in acl["rules"]}
    for rid in policy["rules"]:
        r = rules[rid]
        if message in r["messages"] and flow in r["flows"] and r["permission"] == "allow":
            if any(key_matches(expr, key) for expr in r["key_exprs"]):
                return True
    return False


def test_access_control_lets_each_role_publish_only_its_own_keys():
    """Vehicle k: its data, its join key and its token; never another vehicle's data,
    bridge/data, interface/solution or interface/control; the interface alone publishes under
    interface/; the observer publishes nothing."""
    acl = access_control("r1", [*NAMES, "observer"])
    k = Keys("r1")
    protected = [k.bridge_data, k.solution, k.control, k.start, k.join_reply]
    for name in NAMES[2:]:
        slot = int(name[len("vehicle") :])
        assert _allowed(acl, name, "put", k.vehicle_data(slot))
        assert _allowed(acl, name, "put", k.vehicle_checkpoint(slot))
        assert _allowed(acl, name, "put", k.join(name))
        assert _allowed(acl, name, "liveliness_token", k.alive(name))
        others = [k.vehicle_data(s) for s in range(4) if s != slot]
        others += [k.vehicle_checkpoint(s) for s in range(4) if s != slot] + [k.bridge_checkpoint]
        others += [k.join("vehicle"), k.join("bridge"), k.join(f"vehicle{(slot + 1) % 4}")]
        for key in protected + others:
            assert not _allowed(acl, name, "put", key), (name, key)
        assert not _allowed(acl, name, "liveliness_token", k.alive("interface"))
        assert not _allowed(acl, name, "liveliness_token", k.alive("vehicle9"))
    assert _allowed(acl, "bridge", "put", k.bridge_data)
    assert _allowed(acl, "bridge", "put", k.bridge_checkpoint)
    assert not _allowed(acl, "bridge", "put", k.checkpoint)  # the interface's orders
    assert not _allowed(acl, "bridge", "put", k.solution)
    for key in (k.solution, k.control, k.start, k.join_reply):
        assert _allowed(acl, "interface", "put", key)
    assert not _allowed(acl, "interface", "put", k.bridge_data)
    assert not any(_allowed(acl, "observer", "put", key) for key in protected + [k.vehicle_data(0)])
    # nothing of another run
    assert not _allowed(acl, "interface", "put", Keys("r2").solution)
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["vehicle1"] == {"id": "vehicle1", "cert_common_names": ["vehicle1"]}
    both = {s["id"]: s for s in access_control("r1", NAMES, "both")["subjects"]}
    assert both["bridge"] == {"id": "bridge", "cert_common_names": ["bridge"], "usernames": ["bridge"]}


def test_password_identities(tmp_path):
    """--auth password: no client certificates; one password per participant, the router's user
    dictionary holds them all."""
    out = issue(tmp_path / "pw", "r1", NAMES, auth="password")
    users = dict(line.split(":", 1) for line in (out / "router" / "users.txt").read_text().splitlines())
    assert sorted(users) == sorted(NAMES)
    for name in NAMES:
        assert not (out / name / "cert.pem").exists()
        pw = (out / name / "password").read_text().strip()
        assert users[name] == pw and len(pw) >= 32
        assert stat.S_IMODE((out / name / "password").stat().st_mode) == 0o600
        s = load_identity(out / name).zenoh_settings()
        assert s["transport/auth/usrpwd/user"] == name and s["transport/auth/usrpwd/password"] == pw
    assert len({(out / n / "password").read_text() for n in NAMES}) == len(NAMES)


@pytest.mark.parametrize(
    "kwargs, problem",
    [
        (dict(run_id="a/b"), "--run-id"),
        (dict(auth="kerberos"), "--auth"),
        (dict(days=0), "--days"),
        (dict(router_hosts=["bad host"]), "--router-host"),
        # no DNS name: a 64-letter label, 304 characters, empty labels, edge hyphens (accepted
        # into the certificate before: no client could ever have matched it)
        (dict(router_hosts=["a" * 64]), "not a host name"),
        (dict(router_hosts=[".".join(["a" * 60] * 5)]), "not a host name"),
        (dict(router_hosts=["a..b"]), "not a host name"),
        (dict(router_hosts=["x.-y"]), "not a host name"),
    ],
)
def test_bad_options_are_refused(tmp_path, kwargs, problem):
    args = {"run_id": "r1", **kwargs}
    with pytest.raises(CertsError, match=problem):
        issue(tmp_path / "x", args.pop("run_id"), NAMES, **args)
    assert not (tmp_path / "x").exists()


def test_an_existing_folder_is_kept_unless_forced(tmp_path):
    out = issue(tmp_path / "c", "r1", NAMES)
    before = (out / "ca.pem").read_bytes()
    with pytest.raises(CertsError, match="not empty"):
        issue(out, "r2", NAMES)
    assert (out / "ca.pem").read_bytes() == before
    issue(out, "r2", NAMES, force=True)
    assert (out / "ca.pem").read_bytes() != before
    assert json.loads((out / "run.json").read_text())["run_id"] == "r2"
    assert [p.name for p in tmp_path.iterdir()] == ["c"]  # no temporary folder left


@pytest.mark.parametrize(
    "folder_of, problem",
    [
        (lambda f: f / "nope", "not found"),
        (lambda f: f, "identity.json: missing"),
    ],
)
def test_a_folder_that_is_no_identity_is_refused(folder, folder_of, problem):
    with pytest.raises(CertsError, match=problem):
        load_identity(folder_of(folder))


def test_cli_writes_the_folder_and_refuses_bad_input(tmp_path, capsys):
    """`railvbi certs OUT --scenario S`: exit 0 and a summary; a non-empty OUT or a bad scenario
    exit 2 with one line."""
    out = tmp_path / "certs"
    assert main(["certs", str(out), "--scenario", str(TRAIN), "--run-id", "demo"]) == 0
    assert "run demo" in capsys.readouterr().out
    assert load_identity(out / "vehicle3").slot == 3
    assert main(["certs", str(out), "--scenario", str(TRAIN)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not empty" in err[0]
    assert main(["certs", str(tmp_path / "c2"), "--scenario", str(tmp_path / "missing.toml")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_run_secure_needs_the_zenoh_transport(tmp_path, capsys):
    assert main(["run", str(TRAIN), "--out", str(tmp_path / "o"), "--secure", str(tmp_path)]) == 2
    assert "--secure applies only with --transport zenoh" in capsys.readouterr().err


@pytest.mark.parametrize("secret", ["key.pem", "password"])
def test_a_secret_that_others_can_read_is_refused(tmp_path, secret):
    """A participant's key or password readable by others (0644 after a careless copy) was used
    as it was: like ssh with a private key, the identity is refused, naming the file, its mode
    and the fix; 0600, as `railvbi certs` writes them, loads."""
    out = tmp_path / "c"
    issue(out, "r1", NAMES, auth="both")
    load_identity(out / "vehicle0")
    (out / "vehicle0" / secret).chmod(0o644)
    with pytest.raises(
        CertsError, match=rf"{secret}: readable or writable by others \(mode 0644\).*chmod 600"
    ):
        load_identity(out / "vehicle0")


def test_an_identity_outside_its_validity_is_refused_naming_the_date(tmp_path):
    """An expired certificate (or one not valid yet: a host's clock behind) failed only in the
    TLS handshake, and the participant saw no answer until its join timeout: the identity is
    refused when it is loaded, naming the certificate and the date."""
    import datetime

    out = tmp_path / "c"
    issue(out, "r1", NAMES, days=1)
    now = datetime.datetime.now(datetime.UTC)
    load_identity(out / "vehicle0", now=now)
    with pytest.raises(CertsError, match=r"ca\.pem: expired on .* UTC; make the run's identities anew"):
        load_identity(out / "vehicle0", now=now + datetime.timedelta(days=2))
    with pytest.raises(CertsError, match=r"ca\.pem: not valid before .*check this host's clock"):
        load_identity(out / "router", now=now - datetime.timedelta(hours=1))
    (out / "vehicle0" / "cert.pem").write_text("not a certificate\n")
    with pytest.raises(CertsError, match=r"cert\.pem: not a PEM certificate"):
        load_identity(out / "vehicle0", now=now)
