"""Bad network input is one line naming the endpoint, exit status 2, and nothing left running: an
endpoint whose host does not resolve (refused at once, not after Zenoh's connect timeout), a
router that is not there, a port already in use."""

from __future__ import annotations

import socket
import time

import pytest
from conftest import SCENARIOS, railvbi

YANG = SCENARIOS / "yang-yau-sprung-mass.toml"


def _one_line(proc) -> str:
    """The one error line (the interface's checks may warn first: the example's dt of 1 ms is
    coarser than the time step rule)."""
    lines = [x for x in proc.stderr.strip().splitlines() if not x.startswith("railvbi: warning: ")]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize("role", ["vehicle", "bridge", "interface"])
def test_an_endpoint_that_does_not_resolve_is_refused_at_once_naming_it(role, tmp_path):
    """`--connect tcp/nonexistent.invalid:7447`: refused before any wait (Zenoh alone retried
    it for its 30 s connect timeout and then said "Timeout!")."""
    t0 = time.monotonic()
    out = ["--out", tmp_path / "o"] if role == "interface" else []
    p = railvbi("service", role, "--scenario", YANG, "--mode", "client", *out,
                "--connect", "tcp/nonexistent.invalid:7447", timeout=120)  # fmt: skip
    line = _one_line(p)
    assert "tcp/nonexistent.invalid:7447" in line and "does not resolve" in line, line
    assert time.monotonic() - t0 < 25  # well before the 30 s connect timeout (a loose bound)


def test_a_router_that_is_not_there_is_named_with_the_reason(tmp_path):
    """Nothing listens at the endpoint: after the connect timeout (here 1 s, from a Zenoh config
    file) one line names the endpoint and says that nothing listens there."""
    with socket.socket() as s:  # a port that is free now: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = tmp_path / "client.json5"
    cfg.write_text('{mode: "client", connect: {timeout_ms: {client: 1000}, exit_on_failure: true}}')
    p = railvbi("service", "vehicle", "--scenario", YANG, "--config", cfg,
                "--connect", f"tcp/127.0.0.1:{port}", timeout=120)  # fmt: skip
    line = _one_line(p)
    assert f"tcp/127.0.0.1:{port}" in line and "nothing listens there" in line, line


@pytest.mark.parametrize("role", ["router", "interface"])
def test_a_port_already_in_use_is_named(role, tmp_path):
    """`--listen` on a port another process holds: one line naming the endpoint, exit 2."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        extra = [] if role == "router" else ["--scenario", YANG, "--out", tmp_path / "o"]
        p = railvbi("service", role, "--listen", endpoint, *extra, timeout=120)
        line = _one_line(p)
    assert endpoint in line and "Address already in use" in line, line
