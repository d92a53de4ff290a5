"""Coordinated checkpoints of a distributed run on the in-memory bus (the node code that runs over
Zenoh): the interface asks, every participant saves its own part and acknowledges, the set is
complete when all have and is recorded; a run whose interface stopped resumes from it with the
histories and summary (timings aside) of an uninterrupted run, and the messages recorded after the
checkpoint are the uninterrupted run's bytes."""

from __future__ import annotations

import json

import pytest
from conftest import SCENARIOS

from railvbi.analysis import checkpoint
from railvbi.analysis.checkpoint import CheckpointError, Options, Policy
from railvbi.analysis.results import format_csv
from railvbi.distributed.inproc import run_in_memory
from railvbi.distributed.messages import Checkpoint, CheckpointAck, decode, schema_name_for_key
from railvbi.distributed.participant import Timeouts
from railvbi.distributed.replay.verify import CaptureRecorder
from railvbi.scenario.load import load_scenario

TIMINGS = ("wall_time_s", "setup_time_s", "time_per_step_us")
TIMEOUTS = Timeouts(join=20.0, step=10.0)
CHECKPOINT_TYPES = (Checkpoint.SCHEMA_NAME, CheckpointAck.SCHEMA_NAME)


class Stop(Exception):
    """The interface stops (as far as the others and the folder can tell, it is lost)."""


def _stop_at(at: int):
    def hook(node):
        def progress(step, n):
            if step == at:
                raise Stop

        node.progress = progress

    return hook


def _summary(s: dict) -> str:
    return json.dumps({k: v for k, v in s.items() if k not in TIMINGS})


def _data_records(cap: CaptureRecorder, after: int) -> dict[str, list[bytes]]:
    """Per channel (the order across channels is the order of arrival), the recorded messages
    of steps after ``after`` other than the checkpoints' own."""
    out: dict[str, list[bytes]] = {}
    for k, p, s in cap.messages:
        if s > after and schema_name_for_key(k) not in CHECKPOINT_TYPES:
            out.setdefault(k, []).append(p)
    return out


@pytest.mark.parametrize(
    "name,at",
    [
        ("yang-yau-sprung-mass.toml", 130),
        ("ice3-train-two-span-psd.toml", 100),
        # Hertz contact, saturating creep with flanges (the creep forces, the Newton's start
        # from the step before and the per-wheel rows are the interface's state too)
        pytest.param("arch-bridge-8-cars.toml", 100, marks=pytest.mark.slow),
    ],
)
def test_resume_after_the_interface_stopped_is_bitwise_the_uninterrupted_run(tmp_path, name, at):
    """Checkpoints every 37 steps; the interface stops at step ``at``; the resumed run (the
    participants restore their parts, the interface its own) gives the uninterrupted run's
    histories and summary, and records the uninterrupted run's messages after the checkpoint."""
    sc = load_scenario(SCENARIOS / name, ["run.duration=0.3"])
    ref_cap = CaptureRecorder()
    ref = run_in_memory(sc, timeouts=TIMEOUTS, recorder=ref_cap)
    policy = Policy(every=37, seconds=0)
    with pytest.raises(Stop):
        run_in_memory(
            sc,
            timeouts=TIMEOUTS,
            interface_hook=_stop_at(at),
            checkpoints=Options(tmp_path, policy=policy, durable=False),
        )
    n = at // 37 * 37
    assert [s for s, _ in checkpoint.step_folders(tmp_path)] == [n]
    cap = CaptureRecorder()
    opts = Options(tmp_path, resume=True, policy=policy, durable=False)
    res = run_in_memory(sc, timeouts=TIMEOUTS, recorder=cap, checkpoints=opts)
    assert format_csv(res.columns, res.data) == format_csv(ref.columns, ref.data)
    assert _summary(res.summary) == _summary(ref.summary)
    assert _data_records(cap, n) == _data_records(ref_cap, n)
    # nothing of the resumed session before its RESTORE is recorded
    first = decode(schema_name_for_key(cap.messages[0][0]), cap.messages[0][1])
    assert isinstance(first, Checkpoint) and first.kind == Checkpoint.Kind.RESTORE and first.step == n


def test_every_checkpoint_set_is_recorded(tmp_path):
    """Per checkpoint step: the SAVE, one SAVED acknowledgement per participant (file, size,
    SHA-256 of its part) and the COMPLETE naming every part with the SHA-256 of the manifest."""
    sc = load_scenario(SCENARIOS / "ice3-train-two-span-psd.toml", ["run.duration=0.2"])
    cap = CaptureRecorder()
    run_in_memory(
        sc,
        timeouts=TIMEOUTS,
        recorder=cap,
        checkpoints=Options(tmp_path, policy=Policy(every=50, seconds=0), durable=False),
    )
    msgs = [
        decode(schema_name_for_key(k), p)
        for k, p, _ in cap.messages
        if schema_name_for_key(k) in CHECKPOINT_TYPES
    ]
    names = {f"vehicle{k}" for k in range(4)} | {"bridge"}
    for step in (50, 100, 150):
        at = [m for m in msgs if m.step == step]
        kinds = [(type(m).__name__, int(m.kind)) for m in at]
        assert kinds[0] == ("Checkpoint", int(Checkpoint.Kind.SAVE))
        assert kinds[-1] == ("Checkpoint", int(Checkpoint.Kind.COMPLETE))
        acks = [m for m in at if isinstance(m, CheckpointAck)]
        assert {a.sender for a in acks} == names and all(len(a.sha256) == 64 for a in acks)
        complete = at[-1]
        assert set(complete.participants) == names | {"interface"}
        assert len(complete.manifest_sha256) == 64
    assert not (tmp_path / checkpoint.CHECKPOINT_DIR).exists()  # the run finished: removed


def test_a_participants_changed_part_is_refused_before_anyone_steps(tmp_path):
    """One byte of vehicle1's part changed: the resumed run is refused, naming the file."""
    sc = load_scenario(SCENARIOS / "ice3-train-two-span-psd.toml", ["run.duration=0.2"])
    with pytest.raises(Stop):
        run_in_memory(
            sc,
            timeouts=TIMEOUTS,
            interface_hook=_stop_at(90),
            checkpoints=Options(tmp_path, policy=Policy(every=40, seconds=0), durable=False),
        )
    part = next((tmp_path / "checkpoints" / "parts").glob("vehicle1-*.npz"))
    b = bytearray(part.read_bytes())
    b[100] ^= 1
    part.write_bytes(bytes(b))
    with pytest.raises(CheckpointError, match="vehicle1-000000080.npz: changed since it was written"):
        run_in_memory(
            sc, timeouts=Timeouts(join=2.0, step=2.0), checkpoints=Options(tmp_path, resume=True)
        )


def _interrupted_distributed(tmp_path, at=90, every=40):
    sc = load_scenario(SCENARIOS / "ice3-train-two-span-psd.toml", ["run.duration=0.2"])
    with pytest.raises(Stop):
        run_in_memory(
            sc,
            timeouts=TIMEOUTS,
            interface_hook=_stop_at(at),
            checkpoints=Options(tmp_path, policy=Policy(every=every, seconds=0), durable=False),
        )


def _folder_bytes(out) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(
    "spoil,words",
    [
        ("tamper", ["bridge-000000080.npz", "changed since it was written"]),
        ("delete", ["vehicle2-000000080.npz", "missing", "participant vehicle2"]),
        ("run-id", ["--run-id other", "is of run inmemory"]),
    ],
)
def test_zenoh_resume_of_a_bad_checkpoint_is_refused_before_any_process_starts(
    tmp_path, capsys, spoil, words
):
    """`railvbi run --transport zenoh --resume`: a participant's part changed or missing, or
    another run id asked for: exit 2, one line naming it, the folder as it was (the launcher
    verifies the checkpoint before it starts anything)."""
    from railvbi.cli import main

    _interrupted_distributed(tmp_path)
    parts = tmp_path / "checkpoints" / "parts"
    extra = []
    if spoil == "tamper":
        p = parts / "bridge-000000080.npz"
        b = bytearray(p.read_bytes())
        b[-10] ^= 1
        p.write_bytes(bytes(b))
    elif spoil == "delete":
        (parts / "vehicle2-000000080.npz").unlink()
    else:
        extra = ["--run-id", "other"]
    before = _folder_bytes(tmp_path)
    capsys.readouterr()
    scenario = str(SCENARIOS / "ice3-train-two-span-psd.toml")
    code = main(
        ["run", scenario, "--out", str(tmp_path), "--set", "run.duration=0.2"]
        + ["--transport", "zenoh", "--resume", *extra]
    )
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and all(w in lines[0] for w in words), err
    assert _folder_bytes(tmp_path) == before


@pytest.mark.parametrize(
    "extra,words",
    [
        (["--recover", "1"], "--recover applies only with --transport zenoh"),
        (["--transport", "zenoh", "--recover", "-1"], "--recover -1: at least 0"),
    ],
)
def test_recover_usage_errors(tmp_path, capsys, extra, words):
    """--recover: zenoh only, N >= 0 (exit 2, one line, nothing started)."""
    from railvbi.cli import main

    scenario = str(SCENARIOS / "yang-yau-sprung-mass.toml")
    code = main(["run", scenario, "--out", str(tmp_path / "o"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err
