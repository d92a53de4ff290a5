"""Distributed runs over real Zenoh on loopback: one process per vehicle, the bridge, the interface.

Every process a test starts is ended by PID in a ``finally`` block; every wait is bounded.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import run_both_transports

from railvbi.analysis.history import read_histories
from railvbi.analysis.run import run_scenario
from railvbi.distributed.launch import free_port, service_command
from railvbi.distributed.recording.reader import is_finalized, read_run
from railvbi.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[2]
TRAIN = str(ROOT / "scenarios" / "ice3-train-two-span-psd.toml")
N_VEHICLES = 4  # the ICE3 example has four coaches
# [s] a loose bound on stopping after a fault: seconds in practice (README), but a loaded 2-core
# machine may take several; the messages, not the time, say how the loss was seen
STOP_BOUND = 30.0


class Procs:
    """Processes started by a test, ended by PID however the test ends."""

    def __init__(self):
        self.items: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        p = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.items.append((name, p))
        return p

    def wait_all(self, timeout: float) -> dict[str, tuple[int, str]]:
        deadline = time.monotonic() + timeout
        out = {}
        for name, p in self.items:
            try:
                _, err = p.communicate(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                p.kill()
                _, err = p.communicate(timeout=10)
                err = "TIMEOUT\n" + err
            out[name] = (p.returncode, err)
        return out

    def end(self) -> None:
        for _, p in self.items:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGKILL)
            try:
                p.communicate(timeout=10)
            except (subprocess.TimeoutExpired, ValueError):
                pass


@pytest.fixture
def procs():
    """A process group for one test, ended by PID afterwards."""
    group = Procs()
    try:
        yield group
    finally:
        group.end()


def start_run(
    procs: Procs,
    out: Path,
    overrides=(),
    run_id="t1",
    endpoint=None,
    order_seed=None,
    vehicles=N_VEHICLES,
    extra=(),
    mode_args=None,
    delays=False,
    after_interface=None,
):
    """Start interface, bridge and vehicles as separate processes (optionally shuffled).

    ``after_interface(endpoint)``: called once the interface (started first; not with
    ``order_seed``) accepts connections, before the others start (e.g. an observer connecting)."""
    endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
    t = ["--join-timeout", "120", "--step-timeout", "10", *extra]  # joins: all start-ups, under load
    cmds = [
        (
            "interface",
            service_command(
                "interface", TRAIN, overrides, run_id, endpoint, ["--out", str(out), "--quiet", *t]
            ),
        )
    ]
    cmds.append(("bridge", service_command("bridge", TRAIN, overrides, run_id, endpoint, t)))
    for i in range(vehicles):
        cmds.append((f"v{i}", service_command("vehicle", TRAIN, overrides, run_id, endpoint, t)))
    if mode_args is not None:  # client mode through a router: every process connects
        cmds = [
            (
                n,
                [
                    *c[: c.index("--listen")],
                    "--connect",
                    endpoint,
                    *c[c.index("--listen") + 2 :],
                    *mode_args,
                ]
                if "--listen" in c
                else [*c, *mode_args],
            )
            for n, c in cmds
        ]
    rng = random.Random(order_seed)
    if order_seed is not None:
        rng.shuffle(cmds)
    for name, cmd in cmds:
        procs.start(name, cmd)
        if name == "interface" and after_interface is not None:
            wait_listening(endpoint)
            after_interface(endpoint)
        if delays:
            time.sleep(rng.uniform(0.0, 0.6))
    return endpoint


def wait_listening(endpoint: str, timeout: float = 60.0) -> None:
    """Wait until ``tcp/HOST:PORT`` accepts a TCP connection."""
    import socket

    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection((host, int(port)), timeout=1).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise AssertionError(f"nothing listens on {endpoint} after {timeout} s") from None
            time.sleep(0.05)


def test_zenoh_results_equal_inproc_bitwise(tmp_path):
    """`railvbi run --transport zenoh` on four car2d coaches with PSD irregularity writes the same
    histories.csv, byte for byte, as the in-process run, plus run.mcap."""
    outs = run_both_transports(tmp_path, TRAIN, "--set", "run.duration=0.4", timeout=180)
    zo, io_ = outs["zenoh"], outs["inproc"]
    assert (zo / "histories.csv").read_bytes() == (io_ / "histories.csv").read_bytes()
    sz, si = (json.loads((d / "summary.json").read_text()) for d in (zo, io_))
    assert sz["max_abs"] == si["max_abs"] and sz["steps"] == si["steps"] == 400
    assert sz["transport"] == "zenoh" and len(sz["participants"]) == N_VEHICLES + 1
    assert is_finalized(zo / "run.mcap")
    # the same record: the effective scenario and the overrides
    assert (zo / "scenario.toml").read_bytes() == (io_ / "scenario.toml").read_bytes()
    assert sz["overrides"] == si["overrides"] == ["run.duration=0.4"]


LIFTOFF = """
[run]
dt = 0.0005
speed = 50.0
duration = 0.3

[bridge]
kind = "beam"
spans = [25.0]
EI = 8.323e9
mass = 2303.0

[[vehicles]]
kind = "sprung_mass"
position = -5.0
mass = 5750.0
stiffness = 1.595e6
damping = 1.0e4
wheel_mass = 1800.0

[irregularity]
kind = "sine"
amplitude = 0.002
wavelength = 1.0

[contact]
vertical = "hertz"
"""


@pytest.mark.parametrize(
    "case", ["ice3-hertz-linear", "sprung-mass-hertz-liftoff", "sprung-mass-hertz-pads"]
)
def test_zenoh_equals_inproc_bitwise_with_compliant_contact(tmp_path, case):
    """Compliant contact over Zenoh: four car2d coaches with ``hertz-linear`` contact and a track
    spring (0.3 s), and a sprung mass whose wheel lifts off and lands on the beam (``hertz``, the
    nonlinear interface solve; also on a track spring with a rail-pad dashpot, whose state the
    interface keeps): histories.csv byte for byte as in process, the contact columns included;
    ``replay --export`` rebuilds it byte for byte from run.mcap."""
    if case == "ice3-hertz-linear":
        scenario = TRAIN
        over = [
            "--set",
            "run.duration=0.3",
            "--set",
            'contact.vertical="hertz-linear"',
            "--set",
            "contact.track_stiffness=5e8",
        ]
    else:
        scenario = str(tmp_path / "liftoff.toml")
        (tmp_path / "liftoff.toml").write_text(LIFTOFF)
        over = []
        if case == "sprung-mass-hertz-pads":
            over = ["--set", "contact.track_stiffness=5e8", "--set", "contact.track_damping=5e4"]
    folders = run_both_transports(tmp_path, scenario, *over, timeout=180)
    outs = {tr: (out / "histories.csv").read_bytes() for tr, out in folders.items()}
    assert outs["zenoh"] == outs["inproc"]
    header = outs["inproc"].split(b"\n", 1)[0].decode()
    assert "vehicle0.contact0.state" in header and "vehicle0.contact0.delta" in header
    cols, data = read_histories(tmp_path / "inproc" / "histories.csv")
    if case != "ice3-hertz-linear":
        assert (data[:, cols.index("vehicle0.contact0.state")] == 0.0).any()  # it lifts off
    proc = subprocess.run(
        [sys.executable, "-m", "railvbi.cli", "replay", str(tmp_path / "zenoh" / "run.mcap")]
        + ["--export", str(tmp_path / "export")],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "export" / "histories.csv").read_bytes() == outs["inproc"]


def test_a_distributed_run_that_blows_up_stops_with_exit_1_and_writes_no_results(tmp_path):
    """The ICE3 train with Newmark (unstable with wheelset masses) over Zenoh: the interface's
    state guard aborts the run when a contact force passes 100 x its static value; the launcher
    exits 1 naming the force and the cause; no histories.csv or summary.json is written."""
    out = tmp_path / "zenoh"
    proc = subprocess.run(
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
            "run.integrator=newmark",
            "--set",
            "run.duration=0.4",
            "--force",  # Newmark with wheel masses is refused before it runs, unless forced
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 1, proc.stderr
    assert "blew up" in proc.stderr and "newmark" in proc.stderr and ".force" in proc.stderr
    assert not (out / "histories.csv").exists() and not (out / "summary.json").exists()


def test_participants_started_in_random_order_join_and_finish(tmp_path, procs):
    """Interface, bridge and vehicles started in a shuffled order with random delays all join;
    the run completes with the in-process numbers."""
    out = tmp_path / "out"
    start_run(procs, out, ["run.duration=0.2"], order_seed=7, delays=True)
    res = procs.wait_all(300)
    assert all(code == 0 for code, _ in res.values()), res
    cols, data = read_histories(out / "histories.csv")
    ref = run_scenario(load_scenario(TRAIN, ["run.duration=0.2"]))
    assert cols == ref.columns and data.tobytes() == ref.data.tobytes()


def test_mismatched_scenario_is_refused_with_reason(tmp_path, procs):
    """A vehicle started with a different scenario (another speed) is refused: exit 2 and a
    message saying the scenario differs; the interface then times out naming the missing slot."""
    out = tmp_path / "out"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # the refused vehicle starts first and asks until it is answered (its own join timeout is
    # long), so that it reaches the interface within the interface's short join window however
    # slow the start-ups are
    bad = procs.start(
        "bad",
        service_command(
            "vehicle",
            TRAIN,
            ["run.duration=0.2", "run.speed=50"],
            "t1",
            endpoint,
            ["--join-timeout", "120"],
        ),
    )
    start_run(
        procs,
        out,
        ["run.duration=0.2"],
        endpoint=endpoint,
        vehicles=N_VEHICLES - 1,
        extra=["--join-timeout", "6"],
    )
    _, err = bad.communicate(timeout=180)
    assert bad.returncode == 2, err
    assert "refused" in err and "scenario differs" in err
    res = procs.wait_all(180)
    code, err = res["interface"]
    assert code == 1 and "timeout" in err and "missing vehicle" in err
    assert not (out / "histories.csv").exists()


def test_claiming_a_taken_slot_is_refused(tmp_path, procs):
    """Two vehicles asking for slot 0: the second is refused with 'already taken'."""
    out = tmp_path / "out"
    # join timeouts far above the start-ups: the test ends (and its processes) once the second
    # vehicle is refused
    endpoint = start_run(procs, out, ["run.duration=0.2"], vehicles=0, extra=["--join-timeout", "120"])
    first = procs.start(
        "s0",
        service_command(
            "vehicle",
            TRAIN,
            ["run.duration=0.2"],
            "t1",
            endpoint,
            ["--slot", "0", "--join-timeout", "120"],
        ),
    )
    joined = wait_for_line(first, "joined run", 180)  # the first has slot 0 before the second asks
    assert "as vehicle0" in joined, joined
    second = procs.start(
        "s0b",
        service_command(
            "vehicle",
            TRAIN,
            ["run.duration=0.2"],
            "t1",
            endpoint,
            ["--slot", "0", "--join-timeout", "120"],
        ),
    )
    _, err = second.communicate(timeout=180)
    assert second.returncode == 2 and "slot 0 is already taken" in err, err
    assert first.poll() is None or first.returncode != 2


def wait_for_line(p: subprocess.Popen, text: str, timeout: float) -> str:
    """The first line of ``p``'s stderr containing ``text`` (read on a thread: bounded wait)."""
    import threading

    found: list[str] = []

    def read():
        for line in p.stderr:
            if text in line:
                found.append(line)
                return

    th = threading.Thread(target=read, daemon=True)
    th.start()
    th.join(timeout)
    if not found:
        raise AssertionError(f"no line with {text!r} on stderr within {timeout} s")
    return found[0]


def test_two_run_ids_on_one_router_do_not_interfere(tmp_path, procs):
    """Two runs (different run ids and speeds) as clients of one Python-hosted router at the same
    time: both finish, each with its own in-process numbers."""
    port = free_port()
    router = procs.start(
        "router",
        [sys.executable, "-m", "railvbi.cli", "service", "router", "--listen", f"tcp/127.0.0.1:{port}"],
    )
    endpoint = f"tcp/127.0.0.1:{port}"
    wait_listening(endpoint)
    assert router.poll() is None
    runs = {"runA": ["run.duration=0.2"], "runB": ["run.duration=0.2", "run.speed=60"]}
    for run_id, over in runs.items():
        start_run(
            procs,
            tmp_path / run_id,
            over,
            run_id=run_id,
            endpoint=endpoint,
            mode_args=["--mode", "client"],
        )
    deadline = time.monotonic() + 300
    for name, p in procs.items[1:]:
        p.wait(timeout=max(deadline - time.monotonic(), 1))
        assert p.returncode == 0, (name, p.stderr.read())
    for run_id, over in runs.items():
        _, data = read_histories(tmp_path / run_id / "histories.csv")
        ref = run_scenario(load_scenario(TRAIN, over))
        assert data.tobytes() == ref.data.tobytes(), run_id


def wait_for_steps(mcap: Path, n_messages: int, timeout: float) -> None:
    """Wait until the recording holds at least ``n_messages`` messages."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if mcap.exists():
            try:
                if len(read_run(mcap).messages) >= n_messages:
                    return
            except Exception:  # the file may be mid-write; try again
                pass
        time.sleep(0.2)
    raise AssertionError(f"{mcap} did not reach {n_messages} messages in {timeout} s")


def steps_complete(log) -> int:
    """Last step s such that the log holds the Solution of s and all data of steps 1..s."""
    by_step: dict[int, set] = {}
    from railvbi.distributed.messages import decode

    for m in log.messages:
        if m.schema_name.endswith(("VehicleData", "BridgeData", "Solution")):
            msg = decode(m.schema_name, m.payload)
            by_step.setdefault(msg.step, set()).add(m.topic)
    s = 0
    while len(by_step.get(s + 1, ())) == N_VEHICLES + 2:  # 4 vehicles + bridge + solution
        s += 1
    return s


def test_kill_9_of_a_vehicle_stops_everyone_naming_it(tmp_path, procs):
    """SIGKILL of one vehicle mid-run: every other process exits non-zero (within seconds; bounded
    here by STOP_BOUND) and says which participant was lost at which step; run.mcap is finalized,
    reads with the standard reader and holds every message up to the failure."""
    out = tmp_path / "out"
    start_run(procs, out, [])  # the full crossing: ~2000 steps
    wait_for_steps(out / "run.mcap", 400, 120)
    victim = next(p for n, p in procs.items if n == "v2")
    os.kill(victim.pid, signal.SIGKILL)
    t_kill = time.monotonic()
    others = [(n, p) for n, p in procs.items if p is not victim]
    for _name, p in others:
        p.wait(timeout=max(STOP_BOUND - (time.monotonic() - t_kill), 0.1))
    elapsed = time.monotonic() - t_kill
    assert elapsed < STOP_BOUND
    errs = {n: p.stderr.read() for n, p in others}
    assert all(p.returncode not in (0, None) for _, p in others), errs
    lost = [line for line in errs["interface"].splitlines() if "lost participant vehicle" in line]
    assert lost, errs["interface"]
    name = lost[0].split("lost participant ")[1].split()[0]
    for n, err in errs.items():
        assert name in err and "step" in err, (n, err)
    assert is_finalized(out / "run.mcap")
    from mcap.reader import make_reader

    with open(out / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    log = read_run(out / "run.mcap")
    assert summary.statistics.message_count == len(log.messages)
    done = steps_complete(log)
    assert done >= 50
    last = log.messages[-1]
    assert last.schema_name == "railvbi.v1.Control"
    assert not (out / "histories.csv").exists()


def test_kill_9_of_the_interface_stops_the_participants_and_the_log_recovers(tmp_path, procs):
    """SIGKILL of the interface: every participant exits non-zero (within seconds; bounded here by
    STOP_BOUND) naming the interface; the unfinished run.mcap is recovered on reading and loses at
    most the last step."""
    out = tmp_path / "out"
    start_run(procs, out, [])
    wait_for_steps(out / "run.mcap", 400, 120)
    iface = next(p for n, p in procs.items if n == "interface")
    os.kill(iface.pid, signal.SIGKILL)
    t_kill = time.monotonic()
    others = [(n, p) for n, p in procs.items if p is not iface]
    for _, p in others:
        p.wait(timeout=max(STOP_BOUND - (time.monotonic() - t_kill), 0.1))
    assert time.monotonic() - t_kill < STOP_BOUND
    for n, p in others:
        err = p.stderr.read()
        assert p.returncode not in (0, None) and "interface" in err, (n, err)
    assert not is_finalized(out / "run.mcap")
    log = read_run(out / "run.mcap")
    assert log.recovered
    done = steps_complete(log)
    sol = [m for m in log.messages if m.schema_name == "railvbi.v1.Solution"]
    assert done >= len(sol) - 1  # at most the last step is incomplete


def test_kill_9_of_the_router_stops_every_client_naming_the_router(tmp_path, procs):
    """Every process a client of one router; SIGKILL of the router mid-run: each exits 1 (within
    seconds; bounded here by STOP_BOUND) saying that the Zenoh router was lost, and at which step
    (not a lost interface or vehicle, which is what the vanishing liveliness tokens alone would
    suggest)."""
    port = free_port()
    router = procs.start(
        "router",
        [sys.executable, "-m", "railvbi.cli", "service", "router", "--listen", f"tcp/127.0.0.1:{port}"],
    )
    out = tmp_path / "out"
    start_run(procs, out, [], endpoint=f"tcp/127.0.0.1:{port}", mode_args=["--mode", "client"])
    wait_for_steps(out / "run.mcap", 400, 120)
    os.kill(router.pid, signal.SIGKILL)
    t_kill = time.monotonic()
    others = [(n, p) for n, p in procs.items if p is not router]
    for _, p in others:
        p.wait(timeout=max(STOP_BOUND - (time.monotonic() - t_kill), 0.1))
    assert time.monotonic() - t_kill < STOP_BOUND
    for n, p in others:
        err = p.stderr.read()
        assert p.returncode == 1, (n, p.returncode, err)
        assert re.search(r"lost the Zenoh router at step \d+", err), (n, err)
        assert "lost participant" not in err, (n, err)
    log = read_run(out / "run.mcap")
    assert steps_complete(log) >= 50


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_of_the_interface_finalizes_the_log(tmp_path, procs, sig):
    """SIGTERM (or SIGHUP: its terminal closed) of the interface mid-run: it aborts the run
    (participants exit non-zero) and finalizes run.mcap (summary and index)."""
    out = tmp_path / "out"
    start_run(procs, out, [])
    wait_for_steps(out / "run.mcap", 300, 120)
    iface = next(p for n, p in procs.items if n == "interface")
    os.kill(iface.pid, sig)
    res = procs.wait_all(120)
    assert res["interface"][0] == 130, res["interface"]
    assert all(code not in (0, None) for n, (code, _) in res.items() if n != "interface")
    assert is_finalized(out / "run.mcap")
    log = read_run(out / "run.mcap")
    assert log.messages[-1].schema_name == "railvbi.v1.Control"


def test_sighup_of_a_participant_is_an_interruption(tmp_path, procs):
    """SIGHUP of the bridge (its terminal closed) is handled as SIGTERM: it closes its session
    and exits 130 (not killed by the signal), and the run fails naming it."""
    out = tmp_path / "out"
    start_run(procs, out, [])
    wait_for_steps(out / "run.mcap", 300, 120)
    bridge = next(p for n, p in procs.items if n == "bridge")
    os.kill(bridge.pid, signal.SIGHUP)
    res = procs.wait_all(120)
    assert res["bridge"][0] == 130, res["bridge"]
    assert res["interface"][0] == 1 and "bridge" in res["interface"][1], res["interface"]
    assert is_finalized(out / "run.mcap")


def test_recorded_schemas_decode_with_the_standard_reader_only(tmp_path):
    """run.mcap decodes with mcap's reader and mcap_protobuf's DecoderFactory in a Python process
    that never imports railvbi."""
    out = tmp_path / "o"
    proc = subprocess.run(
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
            "run.duration=0.05",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    script = (
        "import sys, json\n"
        "from mcap.reader import make_reader\n"
        "from mcap_protobuf.decoder import DecoderFactory\n"
        "counts = {}\n"
        "with open(sys.argv[1], 'rb') as f:\n"
        "    r = make_reader(f, decoder_factories=[DecoderFactory()])\n"
        "    for schema, channel, message, decoded in r.iter_decoded_messages():\n"
        "        counts[schema.name] = counts.get(schema.name, 0) + 1\n"
        "        if schema.name == 'railvbi.v1.Solution':\n"
        "            assert len(decoded.lam) == 16 and decoded.header.step >= 1\n"
        "        if schema.name == 'railvbi.v1.VehicleData':\n"
        "            assert len(decoded.u) == 10\n"
        "assert 'railvbi' not in sys.modules\n"
        "print(json.dumps(counts))\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", script, str(out / "run.mcap")], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0, res.stderr
    counts = json.loads(res.stdout)
    assert counts["railvbi.v1.Solution"] == 50
    assert counts["railvbi.v1.VehicleData"] == N_VEHICLES * 52  # steps 0..51 (51: final state)
    assert counts["railvbi.v1.Join"] >= N_VEHICLES + 1 and counts["railvbi.v1.Control"] == 1


def test_bad_service_options_exit_2(tmp_path):
    """A service without --scenario, or an interface without --out, exits 2 with a message."""
    for args in (["service", "vehicle"], ["service", "interface", "--scenario", TRAIN]):
        p = subprocess.run(
            [sys.executable, "-m", "railvbi.cli", *args], capture_output=True, text=True, timeout=60
        )
        assert p.returncode == 2 and "error" in p.stderr, p.stderr


@pytest.mark.parametrize("modes", [0, 60], ids=["full", "modal"])
def test_arch_example_zenoh_equals_inproc(tmp_path, modes):
    """The arch scenario (eight car3d coaches, 3D FE tied arch, three irregularities) over Zenoh
    (ten processes) writes the same histories.csv, byte for byte, as in process, and
    ``railvbi replay --verify`` passes on its run.mcap. 0.2 s: past step 121, where the first
    wheel enters the deck and where runs used to diverge (a random ARPACK start vector). Full FE
    and reduced to 60 modes (the monitors dense products: in process with the deck points as a
    group of their own, over Zenoh the bridge's per-step product of the monitors alone)."""
    arch = str(ROOT / "scenarios" / "arch-bridge-8-cars.toml")
    over = ["--set", "run.duration=0.2", "--set", f"bridge.modal_modes={modes}"]
    folders = run_both_transports(tmp_path, arch, *over)
    outs = {tr: (out / "histories.csv").read_bytes() for tr, out in folders.items()}
    assert outs["zenoh"] == outs["inproc"]
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "railvbi.cli",
            "replay",
            str(tmp_path / "zenoh" / "run.mcap"),
            "--verify",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "verified" in proc.stdout
