"""A participant that does not import railvbi (examples/foreign_car2d): it is built from the
shipped schema file and docs/protocol.md only, joins a normal run and a secure run launched with
the built-in interface, bridge and vehicles, and gives the built-in car2d's histories.

Every process a test starts is ended by PID in a ``finally`` block; every wait is bounded;
loopback only.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import railvbi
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
