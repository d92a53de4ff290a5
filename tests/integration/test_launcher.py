"""Process control of ``railvbi run --transport zenoh``: signals to the launcher reach every child,
no child outlives the launcher, and the exit status is always a documented one (0, 1, 2, 130).

Each test starts the launcher, finds its children through /proc and ends every process it saw by
PID however the test ends; every wait is bounded.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from railvbi.distributed.recording.reader import read_run

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = str(ROOT / "scenarios" / "yang-yau-sprung-mass.toml")
LONG = "run.duration=60"  # far longer than any test waits: the run is always mid-way

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")


def children(pid: int) -> list[int]:
    """PIDs of the processes whose parent is ``pid``."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.append(int(entry))
    return out


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


class Launch:
    """A ``railvbi run --transport zenoh`` process and every child it started, ended by PID."""

    def __init__(self, out: Path, step_timeout: float = 3.0):
        self.out = out
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "railvbi.cli",
                "run",
                SCENARIO,
                "--out",
                str(out),
                "--transport",
                "zenoh",
                "--set",
                LONG,
                "--step-timeout",
                f"{step_timeout:g}",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.seen: set[int] = set()

    def wait_running(self, timeout: float = 180.0) -> dict[str, int]:
        """Wait until the interface, the bridge and the vehicle process exist and the run is
        stepping (run.mcap growing); returns role -> pid."""
        deadline = time.monotonic() + timeout
        roles: dict[str, int] = {}
        size = -1
        while time.monotonic() < deadline:
            for pid in children(self.proc.pid):
                self.seen.add(pid)
                line = cmdline(pid)
                for role in ("interface", "bridge", "vehicle"):
                    if f" service {role} " in line:
                        roles[role] = pid
            mcap = self.out / "run.mcap"
            if len(roles) == 3 and mcap.exists():
                now = mcap.stat().st_size
                if size >= 0 and now > size + 100_000:
                    return roles
                size = now if size < 0 else size
            time.sleep(0.2)
        raise AssertionError(f"the run did not start stepping within {timeout} s: {roles}")

    def end(self) -> None:
        for pid in [self.proc.pid, *self.seen]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        try:
            self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            pass


@pytest.fixture
def launch(tmp_path):
    items: list[Launch] = []

    def start(step_timeout: float = 3.0) -> Launch:
        item = Launch(tmp_path / "out", step_timeout)
        items.append(item)
        return item

    try:
        yield start
    finally:
        for item in items:
            item.end()


def wait_gone(pids, timeout: float) -> list[int]:
    """The PIDs still alive after ``timeout`` seconds (empty: all gone)."""
    deadline = time.monotonic() + timeout
    left = list(pids)
    while left and time.monotonic() < deadline:
        left = [p for p in left if alive(p)]
        time.sleep(0.05)
    return left


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_to_the_launcher_stops_every_child_and_exits_130(launch, sig):
    """SIGTERM (or SIGHUP: the terminal closed) to the launcher reaches its children: the
    interface aborts and finalizes run.mcap, every child is gone within seconds, no results are
    written, and the status is 130."""
    run = launch()
    roles = run.wait_running()
    run.proc.send_signal(sig)
    _, err = run.proc.communicate(timeout=120)
    assert run.proc.returncode == 130, err
    assert wait_gone(roles.values(), 60.0) == []
    assert not (run.out / "histories.csv").exists() and not (run.out / "summary.json").exists()
    log = read_run(run.out / "run.mcap")
    assert not log.recovered  # finalized by the interface on the forwarded signal
    assert log.messages[-1].schema_name == "railvbi.v1.Control"


def test_sigkill_of_the_interface_child_exits_1_naming_the_signal(launch):
    """A child killed by SIGKILL makes the run fail with status 1 (not 247 or -9), the launcher
    says which process died of which signal, and the other children stop."""
    run = launch()
    roles = run.wait_running()
    os.kill(roles["interface"], signal.SIGKILL)
    _, err = run.proc.communicate(timeout=120)
    assert run.proc.returncode == 1, err
    assert "interface process" in err and "SIGKILL" in err, err
    assert wait_gone(roles.values(), 60.0) == []


def test_no_child_outlives_a_killed_launcher(launch):
    """SIGKILL of the launcher (it cannot forward anything): the children get SIGTERM from the
    kernel (parent-death signal) and are gone within seconds."""
    run = launch()
    roles = run.wait_running()
    os.kill(run.proc.pid, signal.SIGKILL)
    run.proc.communicate(timeout=60)  # the children hold its pipes until they are gone
    assert wait_gone(roles.values(), 60.0) == []


@pytest.mark.slow
def test_a_vehicle_stopped_longer_than_zenohs_lease_goes_on_within_the_step_timeout(launch):
    """SIGSTOP of the vehicle process for 13 s, longer than Zenoh's default 10 s session lease,
    with --step-timeout 20: the sessions' lease follows the timeouts (step timeout + 5 s), so
    the router keeps the vehicle, and the run steps on after SIGCONT."""
    run = launch(step_timeout=20.0)
    roles = run.wait_running()
    os.kill(roles["vehicle"], signal.SIGSTOP)
    try:
        time.sleep(13.0)
        assert run.proc.poll() is None, run.proc.communicate(timeout=30)[1]
    finally:
        os.kill(roles["vehicle"], signal.SIGCONT)
    size = (run.out / "run.mcap").stat().st_size
    deadline = time.monotonic() + 30.0
    while (run.out / "run.mcap").stat().st_size < size + 100_000 and time.monotonic() < deadline:
        assert run.proc.poll() is None, run.proc.communicate(timeout=30)[1]
        time.sleep(0.2)
    assert (run.out / "run.mcap").stat().st_size >= size + 100_000  # stepping again
    assert all(alive(pid) for pid in roles.values())


def test_a_stopped_vehicle_is_named_frozen(launch):
    """A vehicle process stopped (SIGSTOP) for good: the run fails at the step timeout (3 s),
    naming the vehicle as frozen (still connected, silent), not as lost or the router."""
    run = launch()
    roles = run.wait_running()
    os.kill(roles["vehicle"], signal.SIGSTOP)
    try:
        _, err = run.proc.communicate(timeout=120)
    finally:
        if alive(roles["vehicle"]):
            os.kill(roles["vehicle"], signal.SIGCONT)
    assert run.proc.returncode == 1, err
    assert "vehicle0 frozen: it is still connected" in err, err
    assert "lost the Zenoh router" not in err, err
