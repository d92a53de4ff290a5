"""``kind = "external"`` vehicles (a process railvbi does not build, docs/protocol.md): the
scenario keys, what refuses them, and the in-memory protocol with one played back from a
recording (no network)."""

from __future__ import annotations

import pytest
from conftest import SCENARIOS
from external_scenario import NAMES, mixed_text

from railvbi.analysis.run import check_models, run_scenario
from railvbi.distributed.inproc import run_in_memory
from railvbi.errors import InputError
from railvbi.scenario.load import load_scenario
from railvbi.scenario.schema import ScenarioError

TRAIN = SCENARIOS / "ice3-train-two-span-psd.toml"


@pytest.fixture
def mixed(tmp_path):
    path = tmp_path / "mixed.toml"
    path.write_text(mixed_text())
    return path


def test_the_layout_equals_the_builtin_coach(mixed):
    """The scenario's external vehicle has the contact layout and static loads of the built-in
    car2d it stands for (so that the two runs are comparable column by column)."""
    ext = load_scenario(mixed).build_train()
    ref = load_scenario(TRAIN).build_train()
    a, b = ext.vehicles[0].model, ref.vehicles[0].model
    assert a.kind == "external" and a.n_dof == b.n_dof and a.dof_names == b.dof_names
    assert (a.contact_offsets == b.contact_offsets).all()  # exact: the same literals
    assert a.static_contact_forces.tolist() == pytest.approx(b.static_contact_forces.tolist(), rel=1e-10)
    assert ext.slices == ref.slices
    assert load_scenario(mixed).external_slots == (0,)


@pytest.mark.parametrize(
    "extra,key,words",
    [
        ("n_dof = 3", "n_dof", "3 DOFs cannot follow 4 contacts"),
        ("", "static_loads", "3 values for 4 contacts"),
        ("", "contact_offsets", "must start at 0"),
        ("", "dof_names", "2 names for n_dof = 10"),
    ],
)
def test_a_layout_that_does_not_hold_together_is_refused(tmp_path, extra, key, words):
    text = mixed_text()
    if key == "n_dof":
        text = text.replace("n_dof = 10", "n_dof = 3").replace(
            NAMES,
            "",
        )
    elif key == "static_loads":
        loads = "static_loads = [152055.0, 152055.0, 152055.0, 152055.0]"
        text = text.replace(loads, "static_loads = [1.0, 1.0, 1.0]")
    elif key == "contact_offsets":
        text = text.replace("[0.0, 2.5, 17.375, 19.875]", "[2.5, 0.0, 17.375, 19.875]")
    else:
        text = text.replace(
            NAMES,
            'dof_names = ["a", "b"]',
        )
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert f"vehicles[0].{key}" in str(info.value) and words in str(info.value)


def test_external_vehicles_need_rigid_contact(tmp_path):
    path = tmp_path / "hertz.toml"
    path.write_text(mixed_text() + '\n[contact]\nvertical = "hertz-linear"\ntrack_stiffness = 1e9\n')
    with pytest.raises(ScenarioError, match="contact.vertical.*external vehicles need rigid contact"):
        load_scenario(path)


def test_an_in_process_run_refuses_an_external_vehicle_by_name(mixed):
    sc = load_scenario(mixed)
    with pytest.raises(InputError, match=r"vehicle 0 is external .* --transport zenoh"):
        run_scenario(sc)
    with pytest.raises(InputError, match="vehicle 0 is external"):
        run_in_memory(sc)
    check_models(sc)  # what can be checked of it (the bridge, the rail) builds


def test_a_recorded_external_vehicle_played_back_gives_the_builtin_run(mixed):
    """The protocol around an external vehicle, in memory: the front coach's messages of an
    all-built-in run, played back as the external vehicle0 of the mixed scenario, give the same
    histories bit for bit (what `replay --verify` of a mixed run does)."""

    class Keep:
        def __init__(self):
            self.messages = []

        def record(self, key, payload, step):
            self.messages.append((key, payload, step))

        def flush(self):
            pass

    ref_sc = load_scenario(TRAIN, ["run.duration=0.1"])
    keep = Keep()
    ref = run_in_memory(ref_sc, run_id="r1", recorder=keep)
    front: dict[int, bytes] = {}
    for key, payload, step in keep.messages:
        if key == "railvbi/r1/vehicle/0/data":
            front.setdefault(step, payload)
    assert sorted(front) == list(range(ref_sc.n_steps() + 2))
    mixed_run = run_in_memory(load_scenario(mixed), run_id="r1", recorded={0: front})
    assert mixed_run.columns == ref.columns
    assert mixed_run.data.tobytes() == ref.data.tobytes()


def test_compose_and_the_launcher_leave_the_external_slot_to_its_own_process(mixed, tmp_path):
    """Compose starts the three built-in coaches only (VEHICLES = 3), a secure stack has a
    service per built-in slot and an identity for the external one too."""
    from railvbi.distributed.compose import RunSettings, compose_env, vehicle_slots

    sc = load_scenario(mixed)
    assert vehicle_slots(sc) == [1, 2, 3]
    env = compose_env(RunSettings(mixed, tmp_path / "out", secure=False))
    assert env["VEHICLES"] == "3"


def test_a_vehicle_asking_for_any_slot_never_gets_the_external_one(mixed):
    """Three built-in vehicles asking for any slot take 1, 2, 3 (not 0, the external one's);
    with the recorded front coach the run completes."""
    ref_sc = load_scenario(TRAIN, ["run.duration=0.1"])

    class Keep:
        messages: list = []

        def record(self, key, payload, step):
            self.messages.append((key, payload, step))

        def flush(self):
            pass

    keep = Keep()
    run_in_memory(ref_sc, run_id="r1", recorder=keep)
    front = {}
    for key, payload, step in keep.messages:
        if key == "railvbi/r1/vehicle/0/data":
            front.setdefault(step, payload)
    nodes = []
    run_in_memory(
        load_scenario(mixed),
        run_id="r1",
        recorded={0: front},
        requested_slots=[-1, -1, -1],
        participants_hook=nodes.extend,
    )
    slots = sorted(n.slot for n in nodes if n.role == "vehicle" and type(n).__name__ == "VehicleNode")
    assert slots == [1, 2, 3]
