"""Kill -9 of a real `railvbi run` at a seeded random step, then `--resume`: the output folder holds
the bytes of the uninterrupted run (histories.csv; summary.json timings aside)."""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import time

import pytest
from conftest import CLI, SCENARIOS, railvbi

from railvbi.analysis import checkpoint

ARCH = SCENARIOS / "arch-bridge-8-cars.toml"
SET = ["--set", "run.duration=1.5", "--set", "run.checkpoint_every=50"]  # 1500 steps
TIMINGS = ("wall_time_s", "setup_time_s", "time_per_step_us")


def _summary(out) -> dict:
    s = json.loads((out / "summary.json").read_text())
    return {k: v for k, v in s.items() if k not in TIMINGS}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run's output folder."""
    ref = tmp_path_factory.mktemp("ref")
    done = railvbi("run", ARCH, "--out", ref, *SET, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return ref


def _started(out, proc, first: int) -> None:
    """Wait until the run in ``out`` has a checkpoint at step ``first`` or later."""
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        steps = [s for s, _ in checkpoint.step_folders(out)]
        if steps and steps[-1] >= first:
            return
        time.sleep(0.002)
    raise AssertionError("the run ended (or never reached the step) before it was interrupted")


def _resume_matches(out, ref, at_least: int) -> int:
    resumed = railvbi("run", ARCH, "--out", out, *SET, "--resume", timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    m = re.search(r"resumed from the checkpoint of step (\d+)", resumed.stderr)
    assert m is not None and at_least <= int(m.group(1)) < 1500, resumed.stderr
    assert (out / "histories.csv").read_bytes() == (ref / "histories.csv").read_bytes()
    assert _summary(out) == _summary(ref)
    assert json.dumps(_summary(out)) == json.dumps(_summary(ref))
    assert not (out / checkpoint.CHECKPOINT_DIR).exists()
    return int(m.group(1))


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_or_ctrl_c_writes_a_checkpoint_of_the_step_and_resume_is_byte_identical(
    tmp_path, reference, sig
):
    """SIGTERM (a scheduler's time limit) or SIGINT (Ctrl-C) in the time loop: the step under way
    ends, its checkpoint is written (between the every-50 ones), exit 130 with a line naming it;
    `--resume` continues from exactly that step, with the uninterrupted run's bytes."""
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [*CLI, "run", str(ARCH), "--out", str(out), *SET],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _started(out, proc, 100)
        os.kill(proc.pid, sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=60)
    assert proc.returncode == 130, err
    m = re.search(r"checkpoint of step (\d+) in", err)
    assert m is not None, err
    assert _resume_matches(out, reference, 100) == int(m.group(1))


@pytest.mark.slow
def test_kill_9_at_a_seeded_random_step_then_resume_is_byte_identical(tmp_path, reference):
    """The arch example (8 car3d coaches, Hertz contact, creep; 1500 steps, a checkpoint every 50)
    is killed with SIGKILL as soon as its checkpoints pass a step drawn from a seeded generator;
    `--resume` continues from the last complete checkpoint (at or after that step) and writes
    histories.csv and summary.json (timings aside) byte-identical to an uninterrupted run."""
    target = random.Random(22).randrange(50, 1000)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [*CLI, "run", str(ARCH), "--out", str(out), *SET],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            steps = [s for s, _ in checkpoint.step_folders(out)]
            if steps and steps[-1] >= target:
                os.kill(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.002)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, "the run ended before it was killed"
    assert not (out / "summary.json").exists()
    _resume_matches(out, reference, target)
