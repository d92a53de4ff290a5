"""railvbi.distributed.compose without a Docker engine: the variables derived from a scenario, the
vehicle count the interface is told, the refusal of surplus vehicles, and the run status of a stack.

The stack itself on the real engine: tests/system/test_containers.py.
"""

import subprocess
import sys
import threading

import pytest
from conftest import ROOT, SCENARIOS

from railvbi.distributed.bridge_node import BridgeNode
from railvbi.distributed.compose import (
    ComposeError,
    ContainerState,
    RunSettings,
    VehicleCountError,
    check_vehicle_count,
    compose_env,
    env_file_text,
    prepare_run,
    run_status,
    vehicle_count,
)
from railvbi.distributed.interface_node.loop import InterfaceNode
from railvbi.distributed.participant import Refused, Timeouts
from railvbi.distributed.transport import InMemoryBus
from railvbi.distributed.vehicle_node import VehicleNode
from railvbi.scenario.load import load_scenario

TRAIN = SCENARIOS / "ice3-train-two-span-psd.toml"
YY = SCENARIOS / "yang-yau-sprung-mass.toml"


def test_vehicle_count_is_the_vehicles_with_dofs(tmp_path):
    """Four ICE3 coaches: 4; the Yang-Yau sprung mass: 1; a moving force added to it rides on
    the bridge and needs no container: still 1."""
    assert vehicle_count(load_scenario(TRAIN)) == 4
    assert vehicle_count(load_scenario(YY)) == 1
    text = YY.read_text().replace(
        "[irregularity]",
        '[[vehicles]]\nkind = "moving_force"\nposition = -5.0\nload = 1e5\n\n[irregularity]',
    )
    mixed = tmp_path / "mixed.toml"
    mixed.write_text(text)
    assert vehicle_count(load_scenario(mixed)) == 1


def test_compose_env_follows_from_the_scenario(tmp_path):
    """VEHICLES from the scenario, its folder mounted at /app/scenarios, absolute OUT_DIR."""
    env = compose_env(RunSettings(TRAIN, tmp_path / "out", run_id="r1", step_timeout=2.5))
    assert env["VEHICLES"] == "4"
    assert env["SCENARIO"] == "scenarios/ice3-train-two-span-psd.toml"
    assert env["SCENARIOS_DIR"] == str(SCENARIOS.resolve())
    assert env["OUT_DIR"] == str((tmp_path / "out").resolve())
    assert (env["RUN_ID"], env["STEP_TIMEOUT"], env["JOIN_TIMEOUT"]) == ("r1", "2.5", "60")
    text = env_file_text(env, TRAIN)
    assert "VEHICLES=4\n" in text and f"SCENARIOS_DIR={SCENARIOS.resolve()}\n" in text
    yy = compose_env(RunSettings(YY, tmp_path))
    assert yy["VEHICLES"] == "1"


@pytest.mark.parametrize(
    "settings,problem",
    [
        (RunSettings(SCENARIOS / "nope.toml", ROOT / "out"), "no such scenario file"),
        (RunSettings(TRAIN, ROOT / "out", run_id="a b"), "--run-id"),
        (RunSettings(TRAIN, ROOT / "out", step_timeout=0), "--step-timeout must be > 0"),
        # an empty or uppercase image went as far as "image  not found: build it first
        # (`docker build -t  .`)"
        (RunSettings(TRAIN, ROOT / "out", image=""), "--image '': not an image reference"),
        (RunSettings(TRAIN, ROOT / "out", image="Railvbi:latest"), "not an image reference"),
        (RunSettings(TRAIN, ROOT / "out", image="railvbi:"), "not an image reference"),
    ],
)
def test_compose_env_rejects_bad_settings(settings, problem):
    with pytest.raises(ComposeError, match=problem):
        compose_env(settings)


@pytest.mark.parametrize(
    "image", ["railvbi:latest", "railvbi-base:bookworm", "localhost:5000/team/railvbi:0.2.0", "a__b.c"]
)
def test_compose_env_takes_image_references(tmp_path, image):
    assert compose_env(RunSettings(TRAIN, tmp_path, image=image))["IMAGE"] == image


def test_prepare_run_secure_by_default_and_insecure_only_when_asked(tmp_path):
    """RunSettings are secure unless told: without a run folder a secure run is refused; with
    one, the identities of the Yang-Yau run (router, interface, bridge, vehicle0) and its
    compose.yml are written, keys 0600 in a 0700 folder, no CA key. ``secure=False``: no folder,
    docker-compose.yml plus deploy/compose.insecure.yml, SECURE empty and LINK=tcp. A run folder
    that is a file, or a missing compose file, is refused with one line naming it."""
    compose = ROOT / "docker-compose.yml"
    settings = RunSettings(YY, tmp_path / "out")
    assert settings.secure
    with pytest.raises(ComposeError, match="needs a run folder"):
        prepare_run(settings, None, compose)
    env, files = prepare_run(settings, tmp_path / "run", compose)
    run = tmp_path / "run"
    assert files == [compose, run / "compose.yml"]
    assert env["COMPOSE_FILE"] == f"{compose}:{run / 'compose.yml'}"
    assert (env["SECURE"], env["LINK"]) == ("/run/railvbi/identity", "tls")
    names = {"router", "interface", "bridge", "vehicle0"}
    assert {p.name for p in (run / "certs").iterdir() if p.is_dir()} == names
    assert not (run / "certs" / "ca-key.pem").exists()
    assert (run / "certs" / "vehicle0" / "key.pem").stat().st_mode & 0o777 == 0o600
    assert run.stat().st_mode & 0o777 == 0o700
    # nothing else written beside it but the output folder (made for the containers' user)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "run"]
    open_env, open_files = prepare_run(
        RunSettings(YY, tmp_path / "out", secure=False), tmp_path / "unused", compose
    )
    assert open_files == [compose, ROOT / "deploy" / "compose.insecure.yml"]
    assert (open_env["SECURE"], open_env["LINK"]) == ("", "tcp")
    assert not (tmp_path / "unused").exists()
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ComposeError, match="is not the run folder"):
        prepare_run(settings, tmp_path / "afile", compose)
    with pytest.raises(ComposeError, match="no such compose file"):
        prepare_run(settings, tmp_path / "run2", tmp_path / "nope.yml")
    assert not (tmp_path / "run2").exists()


def test_a_wrong_expected_count_is_refused_naming_both_counts():
    """--expect-vehicles 3 for the four-coach train: the message names the scenario, 3, 4 and
    the fix; the right count passes."""
    sc = load_scenario(TRAIN)
    check_vehicle_count(sc, 4)
    with pytest.raises(VehicleCountError) as info:
        check_vehicle_count(sc, 3)
    text = str(info.value)
    assert "--expect-vehicles 3" in text and "has 4 vehicles with DOFs" in text
    assert "VEHICLES=4" in text and "ice3-train-two-span-psd.toml" in text


def test_interface_service_with_a_wrong_count_exits_2_at_once():
    """`railvbi service interface --expect-vehicles 5` for a four-vehicle scenario: exit 2 with
    one line, before any Zenoh session (nothing listens on the endpoint)."""
    cmd = [sys.executable, "-m", "railvbi.cli", "service", "interface", "--scenario", str(TRAIN)]
    cmd += ["--out", "/nonexistent/never-written", "--connect", "tcp/127.0.0.1:9", "--mode"]
    cmd += ["client", "--expect-vehicles", "5"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "has 4 vehicles with DOFs" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_surplus_vehicle_is_refused_at_join_and_the_run_finishes():
    """Two vehicle processes for the one slot of the Yang-Yau scenario: the second to join is
    refused ("all 1 vehicle slots are taken"), the other runs to the end."""
    sc = load_scenario(YY, ["run.duration=0.05"])
    bus = InMemoryBus()
    timeouts = Timeouts(join=10.0, step=10.0)
    outcomes = []

    def participant(node):
        try:
            node.run()
            outcomes.append("ran")
        except Refused as exc:
            outcomes.append(str(exc))
        finally:
            node.transport.close()

    nodes = [BridgeNode(bus.session(), sc, "r1", timeouts=timeouts)]
    nodes += [VehicleNode(bus.session(), sc, "r1", timeouts=timeouts) for _ in range(2)]
    threads = [threading.Thread(target=participant, args=(n,), daemon=True) for n in nodes]
    for th in threads:
        th.start()
    result = InterfaceNode(bus.session(), sc, "r1", timeouts=timeouts).run()
    for th in threads:
        th.join(timeout=10)
    assert result.summary["steps"] == 50
    assert sorted(outcomes) == [
        "ran",
        "ran",
        "vehicle: refused by the interface of run 'r1': all 1 vehicle slots are taken",
    ]


def _state(service, code, status="exited", number=1):
    return ContainerState("id", f"p_{service}_{number}", service, number, status, code, "", "")


@pytest.mark.parametrize(
    "states,status",
    [
        ([_state("interface", 0), _state("vehicle", 0), _state("router", 0, "running")], 0),
        ([_state("interface", 1), _state("vehicle", 1)], 1),
        ([_state("interface", 2), _state("vehicle", 143)], 2),
        ([_state("interface", 130), _state("vehicle", 1)], 130),
        ([_state("interface", 137), _state("vehicle", 1)], 1),  # the interface was killed
        ([_state("interface", 0), _state("vehicle", 1)], 1),  # a participant failed after
        ([_state("interface", 0, "running")], 1),
        ([_state("vehicle", 0)], 1),
    ],
)
def test_the_stack_status_is_the_runs(states, status):
    """0, 1, 2 or 130 from the interface; anything else (a killed interface, a failed
    participant after a finished run, no interface) is a failed run: 1."""
    assert run_status(states)[0] == status
