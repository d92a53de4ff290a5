"""A participant that does not import railvbi (examples/foreign_car2d): it is built from the
shipped schema file and docs/protocol.md only, joins a normal run and a secure run launched with
the built-in interface, bridge and vehicles, and gives the built-in car2d's histories.

Every process a test starts is ended by PID in a ``finally`` block; every wait is bounded;
loopback only.
"""

from __future__ import annotations

import ast
import json
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CLI, railvbi
from external_scenario import mixed_text
from test_distributed import Procs
from test_security import start_router, wait_run

from railvbi.analysis.history import read_histories
from railvbi.analysis.run import run_scenario
from railvbi.distributed.certs import issue, participant_names
from railvbi.distributed.launch import free_port, service_command
from railvbi.scenario.load import load_scenario

pytestmark = pytest.mark.slow  # each run starts six processes: tens of seconds

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "foreign_car2d" / "car2d_participant.py"
TRAIN = ROOT / "scenarios" / "ice3-train-two-span-psd.toml"
TIMEOUTS = ["--join-timeout", "120", "--step-timeout", "10"]


def foreign_command(*args) -> list[str]:
    """The example with railvbi unimportable (``sys.modules["railvbi"] = None``: any import of
    it, direct or indirect, raises ImportError)."""
    boot = (
        "import runpy, sys; sys.modules['railvbi'] = None; "
        f"sys.argv = [{str(EXAMPLE)!r}] + sys.argv[1:]; "
        f"runpy.run_path({str(EXAMPLE)!r}, run_name='__main__')"
    )
    return [sys.executable, "-c", boot, *map(str, args)]


@pytest.fixture
def procs():
    group = Procs()
    try:
        yield group
    finally:
        group.end()


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    """The ICE3 example, 0.3 s, as a file of its own (the participant reads no --set)."""
    path = tmp_path_factory.mktemp("foreign") / "ice3.toml"
    text = TRAIN.read_text().replace("# duration: default", "duration = 0.3  # default")
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def builtin(scenario):
    """The in-process histories (every vehicle built in)."""
    r = run_scenario(load_scenario(scenario))
    return r.columns, r.data


def _compare(out: Path, builtin) -> float:
    cols, data = read_histories(out / "histories.csv")
    assert list(cols) == list(builtin[0])
    ref = builtin[1]
    scale = np.abs(ref).max(axis=0)
    scale[scale == 0] = 1.0
    return float((np.abs(np.asarray(data) - ref).max(axis=0) / scale).max())


def test_the_example_imports_only_zenoh_protobuf_numpy_and_the_standard_library():
    tree = ast.parse(EXAMPLE.read_text())
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            roots.add(node.module.split(".")[0])
    third_party = roots - set(sys.stdlib_module_names)
    assert third_party == {"zenoh", "google", "numpy"}, third_party


def test_the_example_refuses_bad_input_in_one_line(tmp_path):
    p = subprocess.run(
        foreign_command("--scenario", tmp_path / "none.toml", "--run-id", "x", "--slot", "0",
                        "--connect", "tcp/127.0.0.1:1"),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "none.toml" in p.stderr


def test_foreign_car2d_joins_a_normal_run_with_the_builtin_histories(procs, scenario, builtin, tmp_path):
    """Slot 0 is the example, slots 1-3, the bridge and the interface are railvbi's: the
    histories equal the all-built-in in-process run byte for byte (measured: histories.csv
    values identical; the check allows 1e-12 relative per column against its maximum)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "out"
    sc = str(scenario)
    procs.start(
        "interface",
        service_command("interface", sc, (), "f1", endpoint, ["--out", str(out), "--quiet", *TIMEOUTS]),
    )
    procs.start("bridge", service_command("bridge", sc, (), "f1", endpoint, TIMEOUTS))
    for k in (1, 2, 3):
        procs.start(
            f"v{k}", service_command("vehicle", sc, (), "f1", endpoint, [*TIMEOUTS, "--slot", str(k)])
        )
    procs.start(
        "foreign",
        foreign_command("--scenario", sc, "--run-id", "f1", "--slot", 0, "--connect", endpoint,
                        "--join-timeout", 120),
    )  # fmt: skip
    res = procs.wait_all(240)
    assert all(rc == 0 for rc, _ in res.values()), res
    assert "[vehicle0] run finished" in res["foreign"][1]
    rel = _compare(out, builtin)
    assert rel <= 1e-12, rel
    ref = builtin[1]
    cols, data = read_histories(out / "histories.csv")
    # exact: measured byte-identical (the same operations in the same order as the built-in car2d)
    assert np.asarray(data).tobytes() == ref.tobytes()
    # its messages are recorded and replay like any other participant's
    v = railvbi("replay", out / "run.mcap", "--verify", timeout=240)
    assert v.returncode == 0, v.stderr


def test_foreign_car2d_joins_a_secure_run(procs, scenario, builtin, tmp_path):
    """The same with a router with TLS and access control: the example connects with the
    identity folder of `railvbi certs` for vehicle0."""
    sc = load_scenario(scenario)
    certs = issue(tmp_path / "certs", "secure-f1", participant_names(sc), scenario_sha256=sc.digest())
    endpoint = start_router(procs, certs / "router")
    out = tmp_path / "out"
    for name in participant_names(sc):
        if name == "vehicle0":
            procs.start(
                name,
                foreign_command("--scenario", scenario, "--secure", certs / name, "--connect", endpoint,
                                "--join-timeout", 120),
            )  # fmt: skip
            continue
        role = "vehicle" if name.startswith("vehicle") else name
        extra = [*TIMEOUTS, "--out", str(out), "--quiet"] if role == "interface" else TIMEOUTS
        procs.start(
            name, service_command(role, str(scenario), (), "secure-f1", endpoint, extra, certs / name)
        )
    res = wait_run(procs, 240)
    assert all(rc == 0 for rc, _ in res.values()), res
    assert json.loads((out / "summary.json").read_text())["run_id"] == "secure-f1"
    assert _compare(out, builtin) <= 1e-12


# -- mixed runs: `railvbi run --transport zenoh` starts the rest and waits for the external one ----


class Launcher:
    """``railvbi run ... --transport zenoh`` with its stderr read line by line (bounded waits)."""

    def __init__(self, procs: Procs, *args):
        self.p = procs.start("launcher", [*CLI, "run", *map(str, args), "--transport", "zenoh"])
        self.lines: queue.SimpleQueue = queue.SimpleQueue()
        self.err: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stderr:
            self.err.append(line)
            self.lines.put(line)

    def waiting_line(self, timeout: float = 120.0) -> tuple[str, str]:
        """(run id, endpoint) of the launcher's line for the external vehicle."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                continue
            m = re.search(
                r"external vehicle0: start it with run id (\S+), slot 0, connecting to ([^,\s]+)", line
            )
            if m:
                return m[1], m[2]
        raise AssertionError(f"no line for the external vehicle within {timeout} s: {self.err}")

    def wait(self, timeout: float) -> int:
        rc = self.p.wait(timeout=timeout)
        time.sleep(0.2)  # the reader thread takes the last lines
        return rc


def mixed_scenario(tmp_path: Path, n_dof: int = 10) -> Path:
    """The ICE3 example of ``scenario`` with its front coach external (of ``n_dof`` DOFs)."""
    text = mixed_text(duration=0.3)
    if n_dof != 10:
        extra = ", ".join(f'"extra{i}"' for i in range(n_dof - 10))
        text = text.replace("n_dof = 10", f"n_dof = {n_dof}")
        text = text.replace('"wheelset4.z"]', f'"wheelset4.z", {extra}]')
    path = tmp_path / "mixed.toml"
    path.write_text(text)
    return path


def children_alive(pid: int) -> list[int]:
    """PIDs whose parent is ``pid`` (read-only: /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def test_a_mixed_run_is_the_all_builtin_run(procs, builtin, tmp_path):
    """The ICE3 example with its front coach ``kind = "external"``: the launcher starts the
    interface, the bridge and the three built-in coaches and waits; the example joins as
    vehicle0. Measured: histories byte-identical to the all-built-in in-process run; the log
    verifies (the external vehicle's messages played back, everything else regenerated)."""
    sc = mixed_scenario(tmp_path)
    out = tmp_path / "out"
    launcher = Launcher(procs, sc, "--out", out, "--join-timeout", 120)
    run_id, endpoint = launcher.waiting_line()
    procs.start(
        "foreign",
        foreign_command("--scenario", sc, "--run-id", run_id, "--slot", 0, "--connect", endpoint,
                        "--preset", "ice3", "--join-timeout", 120),
    )  # fmt: skip
    assert launcher.wait(240) == 0, "".join(launcher.err)
    cols, data = read_histories(out / "histories.csv")
    assert list(cols) == list(builtin[0])
    # exact: measured byte-identical (the example repeats the built-in car2d's operations)
    assert np.asarray(data).tobytes() == builtin[1].tobytes()
    v = railvbi("replay", out / "run.mcap", "--verify", timeout=240)
    assert v.returncode == 0, v.stdout + v.stderr
    assert "vehicle0 is external" in v.stdout


def test_an_external_vehicle_that_never_joins_is_named(procs, tmp_path):
    sc = mixed_scenario(tmp_path)
    launcher = Launcher(procs, sc, "--out", tmp_path / "out", "--join-timeout", 3)
    rc = launcher.wait(120)
    text = "".join(launcher.err)
    assert rc == 1, text
    assert "missing vehicle0 (external)" in text
    assert not children_alive(launcher.p.pid)
    assert not (tmp_path / "out" / "histories.csv").exists()


def test_an_external_vehicle_of_other_dof_counts_is_refused_by_name(procs, tmp_path):
    """The scenario says 12 DOFs, the example has 10: the interface aborts at its first message,
    naming it and both counts; everyone exits non-zero."""
    sc = mixed_scenario(tmp_path, 12)
    launcher = Launcher(procs, sc, "--out", tmp_path / "out", "--join-timeout", 120)
    run_id, endpoint = launcher.waiting_line()
    foreign = procs.start(
        "foreign",
        foreign_command("--scenario", sc, "--run-id", run_id, "--slot", 0, "--connect", endpoint,
                        "--preset", "ice3", "--join-timeout", 120),
    )  # fmt: skip
    rc = launcher.wait(120)
    text = "".join(launcher.err)
    assert rc == 1, text
    assert "the external vehicle0 does not fit the scenario" in text
    assert "u has 10 values, expected 12" in text and "n_dof = 12" in text
    assert foreign.wait(60) == 1
    assert not children_alive(launcher.p.pid)


def test_a_protocol_version_mismatch_is_refused_in_one_line(procs, scenario, tmp_path):
    """The example given a schema file of protocol version 2 (only the file changes): the
    interface refuses it, the example exits 2 with one line naming both versions."""
    from google.protobuf import descriptor_pb2

    from railvbi.distributed.messages import PROTOCOL_VERSION, proto_files

    fds = descriptor_pb2.FileDescriptorSet.FromString(Path(proto_files()["descriptor_set"]).read_bytes())
    enum = next(e for e in fds.file[0].enum_type if e.name == "ProtocolVersion")
    enum.value[1].number = PROTOCOL_VERSION + 1
    schema = tmp_path / "messages.binpb"
    schema.write_bytes(fds.SerializeToString())
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    extra = ["--out", str(tmp_path / "o"), "--join-timeout", "20"]
    procs.start("interface", service_command("interface", str(scenario), (), "pv", endpoint, extra))
    foreign = procs.start(
        "foreign",
        foreign_command("--scenario", scenario, "--run-id", "pv", "--slot", 0, "--connect", endpoint,
                        "--schema", schema, "--join-timeout", 60),
    )  # fmt: skip
    _, err = foreign.communicate(timeout=90)
    assert foreign.returncode == 2, err
    assert err.count("\n") == 1
    assert f"protocol version {PROTOCOL_VERSION + 1} of vehicle" in err
    assert f"speaks protocol version {PROTOCOL_VERSION}" in err


def test_a_secure_mixed_run_gives_the_external_vehicle_its_identity(procs, builtin, tmp_path):
    """``railvbi run --transport zenoh --secure DIR``: the launcher starts the router, the
    interface, the bridge and the built-in coaches with their identities and names the external
    vehicle's identity folder; the example joins through the router with it."""
    sc_path = mixed_scenario(tmp_path)
    sc = load_scenario(sc_path)
    certs = issue(tmp_path / "certs", "secure-m1", participant_names(sc), scenario_sha256=sc.digest())
    out = tmp_path / "out"
    launcher = Launcher(procs, sc_path, "--out", out, "--join-timeout", 20, "--secure", certs)
    run_id, endpoint = launcher.waiting_line()
    assert run_id == "secure-m1" and endpoint.startswith("tls/127.0.0.1:")
    assert f"its identity {certs / 'vehicle0'}" in "".join(launcher.err)
    foreign = procs.start(
        "foreign",
        foreign_command("--scenario", sc_path, "--secure", certs / "vehicle0", "--connect", endpoint,
                        "--preset", "ice3", "--join-timeout", 120),
    )  # fmt: skip
    rc = launcher.wait(240)
    _, ferr = foreign.communicate(timeout=60)
    assert rc == 0, "".join(launcher.err) + ferr
    cols, data = read_histories(out / "histories.csv")
    # exact: measured byte-identical (as the open mixed run)
    assert np.asarray(data).tobytes() == builtin[1].tobytes()
