"""The router's gate (railvbi.distributed.router_gate) on loopback, with an echo server in
place of Zenoh: what it relays, what it refuses, and what its healthcheck says."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from railvbi.distributed.launch import free_port
from railvbi.distributed.router_gate import Gate, check_health


class Echo:
    """A TCP server that sends back what it receives (Zenoh behind the gate)."""

    def __init__(self):
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.accepted = 0
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:
                return
            self.accepted += 1
            threading.Thread(target=self._echo, args=(conn,), daemon=True).start()

    @staticmethod
    def _echo(conn):
        with conn:
            while data := conn.recv(65536):
                conn.sendall(data)


@pytest.fixture
def gate():
    made = []

    def make(tls: bool = True, **kw):
        echo = Echo()
        lines: list[str] = []
        g = Gate(("127.0.0.1", free_port()), ("127.0.0.1", echo.port), tls, lines.append, **kw)
        made.append((g, echo))
        return g.start(), echo, lines

    try:
        yield make
    finally:
        for g, echo in made:
            g.stop()
            echo.server.close()


def _connect(g: Gate) -> socket.socket:
    return socket.create_connection(g.address, timeout=5)


def _closed(s: socket.socket) -> bool:
    """True if the other end closed ``s`` (an end of file, or a reset when bytes were unread)."""
    s.settimeout(5)
    try:
        return s.recv(10) == b""
    except ConnectionResetError:
        return True


def test_a_tls_client_is_relayed_both_ways_unchanged(gate):
    g, echo, _ = gate(tls=True)
    payload = bytes([0x16, 0x03, 0x01]) + bytes(range(256)) * 2000  # a "ClientHello", then bulk
    with _connect(g) as s:
        s.sendall(payload)
        got = bytearray()
        while len(got) < len(payload):
            chunk = s.recv(65536)
            assert chunk, "closed before everything came back"
            got += chunk
    assert bytes(got) == payload
    assert echo.accepted == 1 and g.relayed_total == 1


def test_silence_and_non_tls_are_refused_before_zenoh_and_logged_once(gate):
    g, echo, lines = gate(tls=True, first_bytes=0.3)
    quiet = [_connect(g) for _ in range(20)]
    with _connect(g) as s:
        s.sendall(b"GET / HTTP/1.0\r\n\r\n")
        assert _closed(s)  # not a TLS handshake
    deadline = time.monotonic() + 10
    while g.refused_total < 21 and time.monotonic() < deadline:
        time.sleep(0.05)
    for s in quiet:
        assert _closed(s)  # by the gate, after 0.3 s without a byte
        s.close()
    assert g.refused_total == 21 and echo.accepted == 0
    assert len(lines) == 1 and "refused a connection" in lines[0], lines  # the rest: summed later


def test_the_healthcheck_says_ok_and_notices_a_full_accept_queue(gate, capsys):
    g, _, _ = gate(tls=False, first_bytes=1.5, max_pending=30)
    port = g.address[1]
    assert check_health(port) == 0
    assert capsys.readouterr().out.startswith("ok ")
    held = [_connect(g) for _ in range(30)]
    try:
        time.sleep(0.3)
        assert check_health(port) == 1  # the waiting room is full: refused, or "saturated"
    finally:
        for s in held:
            s.close()
    time.sleep(0.5)
    assert check_health(port) == 0


def test_the_healthcheck_fails_where_nothing_listens():
    assert check_health(free_port(), timeout=1.0) == 1
