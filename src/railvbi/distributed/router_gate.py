"""The router's front door: connections that say nothing are dropped before Zenoh sees them.

Zenoh's listener is easy to starve. Measured with eclipse-zenoh 1.10.2 (docs/guide/security.md):

- plain TCP: ``transport/unicast/accept_pending`` (100) connections that never send their
  hello block every new session for ``accept_timeout`` (10 s), and expiring them costs the
  router ~5 ms each on one thread;
- TLS: the listener waits ``tls_handshake_timeout_ms`` (10 s) for a handshake, and after
  *each* failed one (a timeout, garbage, a wrong certificate) it sleeps 100 ms (a constant
  compiled into Zenoh), so 1,000 idle connections lock it for ~100 s and ten stalled
  connections a second lock it for good.

So the router process (:func:`railvbi.distributed.launch.run_service`, role router) lets Zenoh
listen on a private loopback port, and this gate listens where the router should be reached.
It accepts every connection at once (up to ``max_pending`` waiting at a time), waits at most
``first_bytes`` s for the client's first bytes, checks that a ``tls/`` client starts a TLS
handshake (record type 22), and only then connects it to Zenoh and relays bytes both ways,
unchanged (TLS is end to end between the participant and Zenoh). What is refused is counted
by reason and logged once at once, then summed every ``LOG_EVERY`` s. :meth:`Gate.health`
says whether connections are still being taken: a loopback client that sends ``HEALTH``
gets it as its answer (:func:`check_health`, the container healthcheck).

One thread, ``selectors``, non-blocking sockets, buffered writes: a relay hop costs tens of
microseconds, far below a step's round trip.
"""

from __future__ import annotations

import collections
import errno
import selectors
import socket
import threading
import time
from collections.abc import Callable

LOG_EVERY = 10.0  # [s] between two summaries of refused connections
FIRST_BYTES = 2.0  # [s] a genuine client sends its TLS ClientHello or Zenoh hello at once
MAX_PENDING = 4096  # connections waiting for their first bytes at a time
CHUNK = 1 << 16
TLS_HANDSHAKE = 0x16  # TLS record content type "handshake"
HEALTH = b"railvbi-health?\n"  # the healthcheck's question, answered to loopback clients only


class _Pair:
    """One relayed connection: ``a`` the client, ``b`` the connection to Zenoh."""

    def __init__(self, a: socket.socket, b: socket.socket):
        self.a, self.b = a, b
        self.out = {a: bytearray(), b: bytearray()}  # bytes waiting to be written to the key
        self.eof = {a: False, b: False}  # the key has ended its side

    def other(self, s: socket.socket) -> socket.socket:
        return self.b if s is self.a else self.a


class Gate:
    """The front door of a router: see the module docstring.

    Parameters
    ----------
    listen : (host, port) where participants connect
    target : (host, port) of Zenoh's own (loopback) listener
    tls : the clients speak TLS (their first record must be a handshake)
    log : prints one line for people
    """

    def __init__(
        self,
        listen: tuple[str, int],
        target: tuple[str, int],
        tls: bool,
        log: Callable[[str], None],
        first_bytes: float = FIRST_BYTES,
        max_pending: int = MAX_PENDING,
    ):
        self.target = target
        self.tls = tls
        self.log = log
        self.first_bytes = first_bytes
        self.max_pending = max_pending
        family = socket.AF_INET6 if ":" in listen[0] else socket.AF_INET
        self.server = socket.create_server(listen, family=family, backlog=4096, reuse_port=False)
        self.server.setblocking(False)
        self.address = self.server.getsockname()[:2]
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.server, selectors.EVENT_READ, "accept")
        self.pending: collections.OrderedDict[socket.socket, float] = collections.OrderedDict()
        self.pairs: dict[socket.socket, _Pair] = {}
        self.refused: collections.Counter[str] = collections.Counter()
        self.refused_total = 0
        self.relayed_total = 0
        self._logged_first = False
        self._next_log = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_loop = time.monotonic()

    # -- running ---------------------------------------------------------------------------------
    def start(self) -> Gate:
        self._thread = threading.Thread(target=self._serve, name="router-gate", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        for s in [*self.pending, *self.pairs]:
            _close(s)
        self.pending.clear()
        self.pairs.clear()
        _close(self.server)
        self.sel.close()

    def health(self) -> tuple[bool, str]:
        """(healthy, a line saying so): the gate's loop turns and its waiting room is not full."""
        age = time.monotonic() - self.last_loop
        waiting = len(self.pending)
        text = (
            f"{waiting} connection(s) waiting for their first bytes (at most {self.max_pending}), "
            f"{len(self.pairs) // 2} relayed, {self.refused_total} refused"
        )
        if age > 5.0:
            return False, f"the router's gate has not run for {age:.0f} s; {text}"
        if waiting >= self.max_pending:
            return False, f"accept queue saturated: {text}"
        return True, text

    def _serve(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            self.last_loop = now
            timeout = 0.25
            if self.pending:
                first = next(iter(self.pending.values()))
                timeout = max(0.0, min(timeout, first - now))
            for key, mask in self.sel.select(timeout):
                try:
                    self._event(key, mask)
                except OSError:  # a connection that failed under us: closed below
                    self._drop(key.fileobj)
            now = time.monotonic()
            while self.pending:
                s, deadline = next(iter(self.pending.items()))
                if deadline > now:
                    break
                self._refuse(s, "stalled")
            self._report(now)

    def _event(self, key, mask) -> None:
        s = key.fileobj
        if key.data == "accept":
            self._accept()
        elif key.data == "pending":
            self._first_bytes(s)
        else:
            pair = self.pairs.get(s)
            if pair is None:
                return
            if mask & selectors.EVENT_WRITE:
                self._flush(pair, s)
            if mask & selectors.EVENT_READ and s in self.pairs:
                self._read(pair, s)

    def _accept(self) -> None:
        for _ in range(256):  # a burst at a time: the relays keep turning under a flood
            try:
                conn, _ = self.server.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # out of file descriptors: refuse by not accepting for now
                if exc.errno in (errno.EMFILE, errno.ENFILE):
                    self.refused["no file descriptor"] += 1
                    self.refused_total += 1
                    time.sleep(0.01)
                return
            if len(self.pending) >= self.max_pending:
                self.refused["waiting room full"] += 1
                self.refused_total += 1
                _close(conn)
                continue
            conn.setblocking(False)
            self.pending[conn] = time.monotonic() + self.first_bytes
            self.sel.register(conn, selectors.EVENT_READ, "pending")

    def _first_bytes(self, s: socket.socket) -> None:
        try:
            head = s.recv(len(HEALTH), socket.MSG_PEEK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            head = b""
        if not head:
            self._refuse(s, "closed before any byte")
            return
        if head.startswith(HEALTH[: len(head)]) and _loopback(s):
            if len(head) < len(HEALTH):
                return  # the rest of the question is on its way
            self._answer_health(s)
            return
        if self.tls and head[0] != TLS_HANDSHAKE:
            self._refuse(s, "not TLS")
            return
        self.pending.pop(s, None)
        self.sel.unregister(s)
        try:
            z = socket.create_connection(self.target, timeout=2.0)
        except OSError:
            self._refuse(s, "Zenoh's listener did not answer")
            return
        z.setblocking(False)
        for sock in (s, z):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        pair = _Pair(s, z)
        self.pairs[s] = pair
        self.pairs[z] = pair
        self.sel.register(s, selectors.EVENT_READ, "relay")
        self.sel.register(z, selectors.EVENT_READ, "relay")
        self.relayed_total += 1

    def _answer_health(self, s: socket.socket) -> None:
        self.pending.pop(s, None)
        _unregister(self.sel, s)
        ok, text = self.health()
        try:
            s.setblocking(True)
            s.settimeout(1.0)
            s.sendall((("ok " if ok else "unhealthy ") + text + "\n").encode())
        except OSError:
            pass
        _close(s)

    def _read(self, pair: _Pair, s: socket.socket) -> None:
        dst = pair.other(s)
        if len(pair.out[dst]) > 8 * CHUNK:  # back-pressure: let the other side drain first
            self._watch(pair, s)
            return
        try:
            data = s.recv(CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            pair.eof[s] = True
            if not pair.out[dst]:
                self._drop(s)
            else:
                self._watch(pair, s)
            return
        buf = pair.out[dst]
        if not buf:
            try:
                sent = dst.send(data)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError:
                self._drop(s)
                return
            data = data[sent:]
        if data:
            buf.extend(data)
        self._watch(pair, dst)
        self._watch(pair, s)

    def _flush(self, pair: _Pair, s: socket.socket) -> None:
        buf = pair.out[s]
        if buf:
            try:
                sent = s.send(buf)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError:
                self._drop(s)
                return
            del buf[:sent]
        if not buf and pair.eof[pair.other(s)]:
            self._drop(s)
            return
        self._watch(pair, s)
        self._watch(pair, pair.other(s))

    def _watch(self, pair: _Pair, s: socket.socket) -> None:
        """Read from ``s`` unless its output waits; write to ``s`` while bytes wait for it."""
        if s not in self.pairs:
            return
        events = 0
        if not pair.eof[s] and len(pair.out[pair.other(s)]) <= 8 * CHUNK:
            events |= selectors.EVENT_READ
        if pair.out[s]:
            events |= selectors.EVENT_WRITE
        try:
            registered = self.sel.get_key(s).events
        except (KeyError, ValueError):
            registered = 0
        if events == registered:
            return
        if not events:
            _unregister(self.sel, s)
        elif registered:
            self.sel.modify(s, events, "relay")
        else:
            self.sel.register(s, events, "relay")

    def _drop(self, s) -> None:
        pair = self.pairs.get(s)
        if pair is None:
            if s in self.pending:
                self.pending.pop(s, None)
                _unregister(self.sel, s)
                _close(s)
            return
        for sock in (pair.a, pair.b):
            self.pairs.pop(sock, None)
            _unregister(self.sel, sock)
            _close(sock)

    def _refuse(self, s: socket.socket, why: str) -> None:
        self.pending.pop(s, None)
        _unregister(self.sel, s)
        _close(s)
        self.refused[why] += 1
        self.refused_total += 1

    def _report(self, now: float) -> None:
        if not self.refused:
            return
        if not self._logged_first:
            self._logged_first = True
            why, _ = next(iter(self.refused.items()))
            self.log(
                f"refused a connection ({why}; a genuine client sends its first bytes within "
                f"{self.first_bytes:g} s); further refusals are summed every {LOG_EVERY:g} s"
            )
            self.refused.clear()
            self._next_log = now + LOG_EVERY
            return
        if now < self._next_log:
            return
        n = sum(self.refused.values())
        kinds = ", ".join(f"{k} {v}" for k, v in self.refused.most_common())
        self.log(f"refused {n} connection(s) in the last {LOG_EVERY:g} s ({kinds})")
        self.refused.clear()
        self._next_log = now + LOG_EVERY


def _unregister(sel: selectors.BaseSelector, s) -> None:
    try:
        sel.unregister(s)
    except (KeyError, ValueError):
        pass


def _close(s) -> None:
    try:
        s.close()
    except OSError:
        pass


def _loopback(s: socket.socket) -> bool:
    try:
        host = s.getpeername()[0]
    except OSError:
        return False
    return host.startswith("127.") or host in ("::1", "::ffff:127.0.0.1")


def check_health(port: int = 7447, host: str = "127.0.0.1", timeout: float = 2.0) -> int:
    """The container healthcheck (``python -m railvbi.distributed.router_gate``): ask the gate
    on ``port`` how it is; 0 if it answers "ok" within ``timeout`` s, else 1 (a saturated
    accept queue, a gate that does not turn, nothing listening). Prints the answer."""
    try:
        with socket.create_connection((host, port), timeout=timeout) as s:
            s.sendall(HEALTH)
            s.settimeout(timeout)
            answer = s.recv(1024).decode(errors="replace").strip()
    except OSError as exc:
        print(f"no answer from the router on {host}:{port}: {exc.strerror or exc}")
        return 1
    print(answer or "the router closed the connection without an answer (saturated?)")
    return 0 if answer.startswith("ok ") else 1


if __name__ == "__main__":
    import sys

    sys.exit(check_health(int(sys.argv[1]) if len(sys.argv) > 1 else 7447))
