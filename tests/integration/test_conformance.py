"""``railvbi conformance vehicle -- COMMAND``: the example participant passes every case, and
deliberately broken variants of it are caught by the rule they break (docs/protocol.md).

The broken variants are the example with one method replaced (wrong step, wrong lengths, a stale
run id, never answering). Every process is ended by PID by the kit; every wait is bounded.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from conftest import railvbi

pytestmark = pytest.mark.slow  # a few runs of the kit: tens of seconds

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "foreign_car2d" / "car2d_participant.py"
ARGS = [
    "--scenario", "{scenario}", "--run-id", "{run_id}", "--slot", "{slot}", "--connect",
    "{endpoint}", "--step-timeout", "{step_timeout}", "--join-timeout", "{join_timeout}",
]  # fmt: skip

BREAKS = {
    # every VehicleData from step 2 on claims the next step
    "wrong_step": """
orig = ns["Participant"].data
ns["Participant"].data = lambda self, step, *a: orig(self, step + (step >= 2), *a)
""",
    # one DOF short
    "wrong_lengths": """
orig = ns["Vehicle"].u_and_a
ns["Vehicle"].u_and_a = lambda self: tuple(x[:-1] for x in orig(self))
""",
    # its data carry the run id of another (an earlier) run
    "stale_run_id": """
orig = ns["Schema"].make
def make(self, name, run_id, *a, **k):
    return orig(self, name, "conf-stale-run" if name == "VehicleData" else run_id, *a, **k)
ns["Schema"].make = make
""",
    # joins, then never answers the Start
    "never_answers": """
import time
ns["Participant"].wait_start = lambda self: time.sleep(600)
""",
}


def command(patch: str = "") -> list[str]:
    """The example (railvbi unimportable) with ``patch`` applied to its namespace."""
    boot = (
        "import runpy, sys; sys.modules['railvbi'] = None; "
        f"ns = runpy.run_path({str(EXAMPLE)!r}, run_name='candidate'); "
        f"exec({patch!r}, {{'ns': ns}}); sys.exit(ns['main'](sys.argv[1:]))"
    )
    return [sys.executable, "-c", boot, *ARGS]


def kit(*options, patch: str = ""):
    return railvbi("conformance", "vehicle", *options, "--", *command(patch), timeout=600)


@pytest.fixture(autouse=True)
def _logs_in_tmp(tmp_path, monkeypatch):
    """The kit's default log folder (a new temporary one) under this test's tmp_path."""
    monkeypatch.setenv("TMPDIR", str(tmp_path))


def lines(stdout: str) -> dict[str, str]:
    return {line.split()[0]: line for line in stdout.splitlines() if line.split()}


def test_the_example_passes_every_case():
    p = kit()
    assert p.returncode == 0, p.stdout + p.stderr
    table = lines(p.stdout)
    for case in ("join", "run", "malformed", "abort", "timeout", "lost"):
        assert " pass " in table[case], table[case]
    assert "M1: identical to railvbi's car2d" in table["run"]
    assert "6 of 6 cases passed" in p.stdout


@pytest.mark.parametrize(
    "name,rule,words",
    [
        ("wrong_step", "V2", "wrong_step"),
        ("wrong_lengths", "V3", "u has 9 values, expected 10"),
        ("stale_run_id", "V1", "conf-stale-run"),
        ("never_answers", "S0", "no data of step 0"),
    ],
)
def test_a_broken_participant_is_caught_by_the_rule_it_breaks(name, rule, words):
    p = kit("--cases", "join,run", "--join-timeout", "8", patch=BREAKS[name])
    assert p.returncode == 1, p.stdout + p.stderr
    table = lines(p.stdout)
    assert " pass " in table["join"]
    assert " FAIL " in table["run"] and f" {rule} " in table["run"], table["run"]
    assert words in table["run"], table["run"]


def test_a_join_of_another_protocol_version_is_caught():
    patch = """
orig = ns["Schema"].__init__
def init(self, path):
    orig(self, path)
    self.protocol_version = 9
ns["Schema"].__init__ = init
"""
    p = kit("--cases", "join", patch=patch)
    assert p.returncode == 1
    assert " J3 " in lines(p.stdout)["join"] and "protocol_version 9" in p.stdout


@pytest.mark.parametrize("role", ["vehicle", "bridge"])
def test_railvbis_own_services_pass_the_kit(role):
    """The reference implementation follows the rules the kit checks (and the bridge kit runs:
    the candidate as the bridge, every vehicle railvbi's)."""
    service = [sys.executable, "-m", "railvbi.cli", "service", role, "--scenario", "{scenario}"]
    service += ["--run-id", "{run_id}", "--connect", "{endpoint}", "--quiet"]
    service += ["--step-timeout", "{step_timeout}", "--join-timeout", "{join_timeout}"]
    if role == "vehicle":
        service += ["--slot", "{slot}"]
    p = railvbi("conformance", role, "--", *service, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    kind = "car2d" if role == "vehicle" else "beam"
    assert f"M1: identical to railvbi's {kind}" in p.stdout and "6 of 6 cases passed" in p.stdout
