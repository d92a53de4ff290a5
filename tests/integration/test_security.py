"""Issue 9 over real Zenoh on loopback: who may connect, who may publish what, and what injected
messages do to a live run, in a secure deployment (router with TLS and access control) and in
the open default (peer star around the interface).

Every process a test starts is ended by PID in a ``finally`` block; every wait is bounded.
"""

from __future__ import annotations

import json
import os
import queue
import re
import sys
import time
from pathlib import Path

import pytest
from attacks import INJECTIONS, Attacker
from conftest import railvbi
from test_distributed import Procs, start_run, wait_for_steps

from railvbi.analysis.history import read_histories
from railvbi.analysis.run import run_scenario
from railvbi.distributed.certs import issue, load_identity, participant_names
from railvbi.distributed.launch import free_port, router_command, service_command
from railvbi.distributed.messages import Keys
from railvbi.distributed.recording.reader import read_run
from railvbi.distributed.zenoh_transport import TransportError, ZenohTransport, make_config
from railvbi.scenario.load import load_scenario

pytestmark = pytest.mark.slow  # minutes: part of CI, not of the quick loop (pytest -m "not slow")

ROOT = Path(__file__).resolve().parents[2]
TRAIN = str(ROOT / "scenarios" / "ice3-train-two-span-psd.toml")
# long enough that an attacker reading every message of the run (its subscription's backlog grows
# with the run's speed) reaches the "mid" trigger step while the run still listens
OVER = ["run.duration=0.8"]
N_VEHICLES = 4
QUICK_CONNECT = {"connect/timeout_ms": {"router": -1, "peer": -1, "client": 3000}}
# a session that must connect: a wide timeout for a loaded machine (the refusals keep QUICK_CONNECT)
PATIENT_CONNECT = {"connect/timeout_ms": {"router": -1, "peer": -1, "client": 60000}}


@pytest.fixture
def procs():
    group = Procs()
    try:
        yield group
    finally:
        group.end()


@pytest.fixture(scope="module")
def clean():
    """The in-process histories of the case."""
    return run_scenario(load_scenario(TRAIN, OVER)).data


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    """The identities of a secure run of the case (with an observer)."""
    sc = load_scenario(TRAIN, OVER)
    out = tmp_path_factory.mktemp("certs") / "run"
    return issue(out, "secure-t1", participant_names(sc), observer=True, scenario_sha256=sc.digest())


def client(folder: Path, endpoint: str, **extra) -> ZenohTransport:
    """A Zenoh client session of the identity in ``folder`` (giving up after 3 s)."""
    settings = {**load_identity(folder).zenoh_settings(), **QUICK_CONNECT, **extra}
    return ZenohTransport(make_config("client", [endpoint], (), None, settings=settings))


def wait_run(procs: Procs, timeout: float) -> dict[str, tuple[int, str]]:
    """Wait for every process but the router (which runs until it is stopped)."""
    import subprocess

    deadline = time.monotonic() + timeout
    out = {}
    for name, p in procs.items:
        if name == "router":
            continue
        try:
            _, err = p.communicate(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate(timeout=10)
            err = "TIMEOUT\n" + err
        out[name] = (p.returncode, err)
    return out


def start_router(procs: Procs, folder: Path) -> str:
    """A secure router process on a free loopback port; returns its endpoint once it listens."""
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    procs.start("router", router_command(endpoint, folder))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if port in listening_ports(procs.items[-1][1].pid):
            return endpoint
        time.sleep(0.1)
    raise AssertionError("the router did not listen within 120 s")


def start_secure_run(procs: Procs, certs: Path, out: Path, endpoint: str, order=None) -> None:
    """The interface, the bridge and every vehicle of the case, each with its own identity."""
    t = ["--join-timeout", "120", "--step-timeout", "10"]  # joins: all start-ups, under load
    names = order or participant_names(load_scenario(TRAIN, OVER))
    for name in names:
        role = "vehicle" if name.startswith("vehicle") else name
        extra = [*t, "--out", str(out), "--quiet"] if role == "interface" else t
        procs.start(name, service_command(role, TRAIN, OVER, "secure-t1", endpoint, extra, certs / name))


# -- which sockets a process listens on ------------------------------------------------------------


def listening_ports(pid: int) -> set[int]:
    return {port for _, port in listening_sockets(pid)}


def listening_sockets(pid: int) -> set[tuple[str, int]]:
    """(address, port) of every TCP socket in LISTEN state held by process ``pid`` (Linux /proc)."""
    inodes = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            m = re.fullmatch(r"socket:\[(\d+)\]", link)
            if m:
                inodes.add(m[1])
    except OSError:
        return set()
    out = set()
    for table, width in (("tcp", 8), ("tcp6", 32)):
        try:
            lines = Path(f"/proc/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if state == "0A" and inode in inodes:  # TCP_LISTEN
                addr, port = local.split(":")
                out.add((_address(addr, width), int(port, 16)))
    return out


def _address(hexaddr: str, width: int) -> str:
    raw = bytes.fromhex(hexaddr)
    if width == 8:
        return ".".join(str(b) for b in raw[::-1])
    words = [raw[i : i + 4][::-1] for i in range(0, 16, 4)]
    full = b"".join(words)
    return ":".join(full[i : i + 2].hex() for i in range(0, 16, 2))


# -- authentication ------------------------------------------------------------------------------


def test_a_client_without_a_certificate_of_the_runs_ca_cannot_connect(procs, certs, tmp_path):
    """The secure router (mutual TLS) refuses a client with no certificate, one whose certificate
    another CA signed (even with a participant's name), and plain TCP; the run's observer
    identity connects (the positive control)."""
    endpoint = start_router(procs, certs / "router")
    other = issue(tmp_path / "other", "secure-t1", ["interface", "bridge", "vehicle0"])
    port = endpoint.rsplit(":", 1)[1]
    no_cert = {"transport/link/tls/root_ca_certificate": str(certs / "ca.pem"), **QUICK_CONNECT}
    attempts = {
        "no client certificate": lambda: ZenohTransport(
            make_config("client", [endpoint], (), None, settings=no_cert)
        ),
        "certificate of another CA": lambda: client(
            other / "vehicle0",
            endpoint,
            **{"transport/link/tls/root_ca_certificate": str(certs / "ca.pem")},
        ),
        "plain TCP": lambda: ZenohTransport(
            make_config("client", [f"tcp/127.0.0.1:{port}"], (), None, settings=QUICK_CONNECT)
        ),
    }
    for what, attempt in attempts.items():
        with pytest.raises(TransportError):
            t = attempt()
            t.close()
            pytest.fail(f"{what}: connected")
    ok = client(certs / "observer", endpoint, **PATIENT_CONNECT)
    try:
        assert list(ok.session.info.routers_zid()), "the observer is not connected"
    finally:
        ok.close()


def test_a_wrong_identity_is_refused_fast_and_by_name(procs, certs, tmp_path):
    """A participant with another run's identity (another CA: it refuses the router's
    certificate) or with a certificate of another CA next to the run's ca.pem (the router
    refuses it) exits 2 within seconds, saying so, instead of Zenoh's "Timeout!" after its
    30 s connect timeout; the run's own identity still joins (the positive control: it waits
    for the interface, here absent, and is stopped)."""
    import shutil
    import subprocess

    endpoint = start_router(procs, certs / "router")
    other = issue(tmp_path / "other", "other-run", ["interface", "bridge", "vehicle0"])
    mixed = tmp_path / "mixed"
    shutil.copytree(other / "vehicle0", mixed)
    shutil.copy(certs / "vehicle0" / "ca.pem", mixed / "ca.pem")  # the run's CA, a foreign cert
    cases = {
        other / "vehicle0": "the router's certificate is issued by another CA (run secure-t1)",
        mixed: "the router refused this participant's certificate: issued by another CA",
    }
    for folder, expected in cases.items():
        run_id = load_identity(folder).run_id
        cmd = service_command("vehicle", TRAIN, OVER, run_id, endpoint, [], folder)
        t0 = time.monotonic()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        seconds = time.monotonic() - t0
        assert proc.returncode == 2, (folder, proc.stderr)
        assert expected in proc.stderr, proc.stderr
        assert "run other-run" in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert seconds < 25.0, seconds  # loose: the 30 s connect timeout did not run out
    good = procs.start(
        "vehicle0",
        service_command("vehicle", TRAIN, OVER, "secure-t1", endpoint, [], certs / "vehicle0"),
    )
    time.sleep(4.0)
    assert good.poll() is None, good.communicate(timeout=30)[1]


def test_router_options_that_would_weaken_it_are_refused(certs):
    """A router with a mutual-TLS identity refuses to listen on plain TCP; a participant with an
    identity refuses peer mode and a slot other than its certificate's: exit 2, one line."""
    import subprocess

    cases = [
        router_command("tcp/127.0.0.1:1", certs / "router"),
        [
            *service_command(
                "vehicle",
                TRAIN,
                OVER,
                "secure-t1",
                "tls/127.0.0.1:1",
                ["--mode", "peer"],
                certs / "vehicle0",
            )
        ],
        [
            *service_command(
                "vehicle",
                TRAIN,
                OVER,
                "secure-t1",
                "tls/127.0.0.1:1",
                ["--slot", "2"],
                certs / "vehicle0",
            )
        ],
        [
            *service_command(
                "vehicle", TRAIN, OVER, "other-run", "tls/127.0.0.1:1", [], certs / "vehicle0"
            )
        ],
        [
            *service_command(
                "bridge", TRAIN, OVER, "secure-t1", "tls/127.0.0.1:1", [], certs / "vehicle0"
            )
        ],
    ]
    for cmd in cases:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, (cmd, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in p.stderr, p.stderr


# -- the secure deployment under attack ------------------------------------------------------------


def test_secure_run_refuses_every_injection_and_equals_a_clean_run(procs, certs, clean, tmp_path):
    """Every injection of issue 9, from a client holding vehicle3's certificate (on every key but
    its own) and from one holding the observer's (which may publish nothing), including early
    Joins for slot 0 and spoofed JoinReplies before the participants start: the router refuses
    them all, so the run finishes with histories.csv byte-identical to a clean run and the
    interface saw nothing to drop. A Join with vehicle3's own identity after the start reaches
    the interface and is refused (slot taken). An observer session sees the genuine traffic and
    none of the injected payloads."""
    endpoint = start_router(procs, certs / "router")
    sc = load_scenario(TRAIN, OVER)
    k = Keys("secure-t1")
    sessions = []
    try:
        watcher = client(certs / "observer", endpoint, **PATIENT_CONNECT)
        sessions.append(watcher)
        seen: queue.SimpleQueue = queue.SimpleQueue()
        watcher.subscribe(k.everything, seen, "all")
        attackers = []
        for who, watch in (
            ("vehicle3", [k.join_reply, k.start, k.solution, k.control]),
            ("observer", None),
        ):
            t = client(certs / who, endpoint, **PATIENT_CONNECT)
            sessions.append(t)
            attackers.append(
                Attacker(t, t.session.put, "secure-t1", sc, INJECTIONS, watch=watch).start()
            )
        time.sleep(1.0)  # the early injections start before anyone joins
        out = tmp_path / "out"
        start_secure_run(procs, certs, out, endpoint)
        deadline = time.monotonic() + 120
        while attackers[0].ctx.step < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        own = attackers[0].ctx.join(3, sc.digest(), "vehicle3again0001")
        sessions[1].session.put(k.join("vehicle3"), own.to_bytes())  # its own join key
        res = wait_run(procs, 300)
        for a in attackers:
            a.stop()
    finally:
        for t in sessions:
            t.close()
    assert all(code == 0 for code, _ in res.values()), res
    _, data = read_histories(out / "histories.csv")
    assert data.tobytes() == clean.tobytes()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dropped"] == {}
    sent = {name for a in attackers for name in a.sent}
    assert len(sent) >= 20, sent
    injected = {
        p
        for a in attackers
        for name, ps in a.payloads.items()
        if not name.startswith("replay")  # genuine bytes, sent again
        for p in ps
    }
    payloads = []
    while not seen.empty():
        payloads.append(seen.get_nowait().payload)
    assert sum(1 for p in payloads if p) > 1000  # the genuine traffic of 300 steps
    assert not injected & set(payloads), "an injected message got through the router"
    log = read_run(out / "run.mcap")
    assert log.metadata["security"] == "tls"
    from railvbi.distributed.messages import JoinReply

    refused = [
        JoinReply.from_bytes(m.payload)
        for m in log.messages
        if m.schema_name == JoinReply.SCHEMA_NAME
        and JoinReply.from_bytes(m.payload).instance_id == "vehicle3again0001"
    ]
    assert refused and not refused[0].accepted and "already taken" in refused[0].reason


class Flood:
    """Credential-less connections to a router port that send nothing: ``idle`` held open at
    once, and ``rate`` a second opened (and left stalled) by a thread; all closed by stop()."""

    def __init__(self, endpoint: str, idle: int, rate: int):
        import socket
        import threading

        host, port = endpoint.rsplit("/", 1)[1].rsplit(":", 1)
        self.addr = (host, int(port))
        self.socks = [socket.create_connection(self.addr, timeout=10) for _ in range(idle)]
        self.rate = rate
        self.opened = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._stall, daemon=True)
        self._thread.start()

    def _stall(self) -> None:
        import socket

        while not self._stop.is_set():
            t0 = time.monotonic()
            for _ in range(self.rate // 10):
                try:
                    self.socks.append(socket.create_connection(self.addr, timeout=2))
                    self.opened += 1
                except OSError:
                    pass
            # the oldest stalled ones are closed by the router; keep our side bounded too
            if len(self.socks) > 5000:
                for s in self.socks[:1000]:
                    s.close()
                del self.socks[:1000]
            self._stop.wait(max(0.0, 0.1 - (time.monotonic() - t0)))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)
        for s in self.socks:
            s.close()


def test_a_flood_of_silent_connections_starves_no_one(procs, certs, clean, tmp_path):
    """1,000 idle TCP connections to the secure router's port plus 100 a second that open and
    stall (no TLS, no byte) while a run starts: the observer's session still opens with a 3 s
    connect timeout (a genuine participant joins in < 3 s; Zenoh alone: none after 10 s), the
    run finishes with histories.csv byte-identical to the in-process run, and the router logs
    the refusals in a few summed lines (rate-limited), not one per connection."""
    endpoint = start_router(procs, certs / "router")
    router = procs.items[-1][1]
    flood = Flood(endpoint, idle=1000, rate=100)
    try:
        time.sleep(12.0)  # past Zenoh's own 10 s handshake timeout: the state it starved in
        for _ in range(3):
            ok = client(certs / "observer", endpoint)  # QUICK_CONNECT: 3 s
            assert list(ok.session.info.routers_zid())
            ok.close()
        out = tmp_path / "out"
        start_secure_run(procs, certs, out, endpoint)
        res = wait_run(procs, 300)
        opened = flood.opened
    finally:
        flood.stop()
    assert all(code == 0 for code, _ in res.values()), res
    _, data = read_histories(out / "histories.csv")
    assert data.tobytes() == clean.tobytes()
    assert opened >= 500, opened  # the stalling kept on during the run
    router.terminate()
    _, err = router.communicate(timeout=60)
    refusals = [line for line in err.splitlines() if "refused" in line]
    assert refusals and "stalled" in refusals[0], err
    assert len(refusals) < 20, err  # summed every 10 s, not one line per connection
    counted = sum(int(m) for m in re.findall(r"refused (\d+) connection", err))
    assert counted >= 1000, err


def test_secure_run_with_passwords_over_tcp(procs, tmp_path, clean):
    """``railvbi certs --auth password``: Zenoh user/password instead of client certificates,
    here over plain TCP. A wrong password cannot connect; the run is the clean one."""
    sc = load_scenario(TRAIN, OVER)
    certs = issue(tmp_path / "pw", "secure-t1", participant_names(sc), auth="password", observer=True)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs.start("router", router_command(endpoint, certs / "router"))
    deadline = time.monotonic() + 120
    while port not in listening_ports(procs.items[-1][1].pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    with pytest.raises(TransportError):
        client(certs / "observer", endpoint, **{"transport/auth/usrpwd/password": "wrong"}).close()
    out = tmp_path / "out"
    start_secure_run(procs, certs, out, endpoint)
    res = wait_run(procs, 300)
    assert all(code == 0 for code, _ in res.values()), res
    _, data = read_histories(out / "histories.csv")
    assert data.tobytes() == clean.tobytes()
    assert read_run(out / "run.mcap").metadata["security"] == "password"


def test_embedded_secure_run_equals_inproc(certs, clean, tmp_path):
    """``railvbi run --transport zenoh --secure DIR``: a router with the folder's access control
    and every participant with its identity, all on loopback; byte-identical results, and
    ``replay --verify`` passes on its log."""
    out = tmp_path / "out"
    overrides = sum((["--set", o] for o in OVER), [])
    p = railvbi("run", TRAIN, "--out", out, "--transport", "zenoh", "--secure", certs, *overrides,
                timeout=240)  # fmt: skip
    assert p.returncode == 0, p.stderr
    _, data = read_histories(out / "histories.csv")
    assert data.tobytes() == clean.tobytes()
    assert json.loads((out / "summary.json").read_text())["run_id"] == "secure-t1"
    # the log verifies: the re-run asks for the slots the certificates named
    v = railvbi("replay", out / "run.mcap", "--verify", timeout=120)
    assert v.returncode == 0 and v.stdout.startswith("verified "), v.stdout + v.stderr


# -- the open default -----------------------------------------------------------------------------


def test_open_run_listens_on_loopback_only_and_participants_nowhere(procs, tmp_path):
    """In the open default the interface listens on its loopback endpoint only and no
    participant listens at all (Zenoh's own default for a peer is tcp/[::]:0)."""
    out = tmp_path / "out"
    endpoint = start_run(procs, out, [], run_id="open-t0", vehicles=N_VEHICLES)
    port = int(endpoint.rsplit(":", 1)[1])
    wait_for_steps(out / "run.mcap", 200, 120)  # every session is open and stepping
    socks = {name: listening_sockets(p.pid) for name, p in procs.items}
    assert all(p.poll() is None for _, p in procs.items)
    assert socks["interface"] == {("127.0.0.1", port)}, socks
    assert all(not s for n, s in socks.items() if n != "interface"), socks
    res = procs.wait_all(180)
    assert all(code == 0 for code, _ in res.values()), res


def test_open_run_under_attack_drops_what_is_invalid_and_equals_a_clean_run(procs, clean, tmp_path):
    """A local process that finds the interface's loopback port connects as a peer and injects
    every invalid message of issue 9 (and spoofed ABORT, STOP, Start, JoinReply). The interface
    drops and counts what reaches it (summary.json and run.mcap say which kinds; a payload above
    the session's max_message_size is dropped by Zenoh before any callback); the interface
    forwards nothing, so nothing reaches the participants; the run is byte-identical to a clean
    run and ``replay`` reports the dropped messages."""
    out = tmp_path / "out"
    sc = load_scenario(TRAIN, OVER)
    harmless = [
        i for i in INJECTIONS if i.outcome == "identical" or i.name.startswith(("a second", "JoinReply"))
    ]
    # the attacker connects once the interface listens, before the participants start: a later
    # connect may retry after the (fast) run is already over
    peers: list = []
    connect = lambda ep: peers.append(ZenohTransport(make_config("peer", [ep])))  # noqa: E731
    start_run(procs, out, OVER, run_id="open-t1", after_interface=connect)
    t = peers[0]
    try:
        attacker = Attacker(t, t.session.put, "open-t1", sc, harmless).start()
        res = procs.wait_all(300)
        attacker.stop()
    finally:
        t.close()
    assert all(code == 0 for code, _ in res.values()), res
    _, data = read_histories(out / "histories.csv")
    assert data.tobytes() == clean.tobytes()
    summary = json.loads((out / "summary.json").read_text())
    expected = {i.dropped for i in harmless if i.where == "interface" and i.dropped}
    # the 3 MiB payload never reaches a callback: the session's max_message_size drops it
    expected.discard("oversized")
    assert expected <= set(summary["dropped"]), summary["dropped"]
    assert "oversized" not in summary["dropped"]
    for name, (_, err) in res.items():
        if name != "interface":
            assert "dropped" not in err, (name, err)  # the interface forwards nothing to them
    import subprocess

    r = subprocess.run(
        [sys.executable, "-m", "railvbi.cli", "replay", str(out / "run.mcap"), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    dropped = json.loads(r.stdout)["dropped"]
    assert dropped["by_kind"] == summary["dropped"] and dropped["count"] == sum(
        summary["dropped"].values()
    )
    v = subprocess.run(
        [sys.executable, "-m", "railvbi.cli", "replay", str(out / "run.mcap"), "--verify"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert v.returncode == 0 and "Dropped records" in v.stdout, v.stdout + v.stderr


def test_open_run_with_spoofed_valid_data_fails_rather_than_changing_results(procs, tmp_path):
    """Plausible VehicleData for the next step from a local process: two different valid messages
    of vehicle0 for one step reach the interface, which aborts the run naming the conflict; no
    results are written."""
    out = tmp_path / "out"
    sc = load_scenario(TRAIN, OVER)
    spoof = [i for i in INJECTIONS if i.name == "plausible VehicleData for the next step"]
    peers: list = []
    connect = lambda ep: peers.append(ZenohTransport(make_config("peer", [ep])))  # noqa: E731
    start_run(procs, out, OVER, run_id="open-t2", after_interface=connect)
    t = peers[0]
    try:
        attacker = Attacker(t, t.session.put, "open-t2", sc, spoof).start()
        res = procs.wait_all(300)
        attacker.stop()
    finally:
        t.close()
    code, err = res["interface"]
    assert code == 1 and "conflicting data from vehicle0" in err, err
    assert not (out / "histories.csv").exists()


def test_embedded_run_ids_are_random(tmp_path):
    """Two embedded runs of one scenario get different run ids that do not contain its hash."""
    import subprocess

    ids = []
    for i in range(2):
        out = tmp_path / f"o{i}"
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "railvbi.cli",
                "run",
                TRAIN,
                "--out",
                str(out),
                "--transport",
                "zenoh",
                "--set",
                "run.duration=0.01",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert p.returncode == 0, p.stderr
        ids.append(json.loads((out / "summary.json").read_text())["run_id"])
    digest = load_scenario(TRAIN, ["run.duration=0.01"]).digest()
    assert ids[0] != ids[1] and all(digest[:8] not in i for i in ids), ids
    assert all(re.fullmatch(r"run-[0-9a-f]{16}", i) for i in ids), ids
