"""The Zenoh transport: the only module outside the service adapters that imports zenoh.

One Zenoh session per process. Publishers use reliable delivery with congestion control BLOCK (the
default DROP loses messages under load). Subscribers use a Python callback that puts an
:class:`~railvbi.distributed.transport.Event` into the node's queue, so a node waits with a timeout (the
default FIFO handler's ``recv()`` has none). :meth:`ZenohTransport.close` undeclares every
subscriber and token before closing the session: a session with live callback subscribers hangs at
interpreter exit otherwise.
"""

from __future__ import annotations

import json
import queue
import re
import socket
import sys
import threading
import time
from dataclasses import dataclass

import zenoh

from railvbi.distributed.transport import Event

_RUST_SOURCE = re.compile(r"\s+at /\S+\.rs:\d+(?::\d+)?\.?")


def zenoh_message(exc: BaseException) -> str:
    """A Zenoh error as a user reads it: without the Rust source locations it carries
    ("... at /root/.cargo/git/checkouts/zenoh-.../lib.rs:62.")."""
    return _RUST_SOURCE.sub("", str(exc)).strip()


class TransportError(RuntimeError):
    """A Zenoh configuration or session problem, with a message for people."""


RESOLVE_TIMEOUT = 10.0  # [s] longest wait for the name of a --connect endpoint to resolve
_HOST_PORT = re.compile(r"^(tcp|tls|udp|quic)/(\[[^\]]+\]|[^:/\[\]]+):(\d+)(?:[?#].*)?$")


def endpoint_host(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a ``tcp/``, ``tls/``, ``udp/`` or ``quic/`` endpoint, else None."""
    m = _HOST_PORT.match(endpoint)
    if not m:
        return None
    return m.group(2).strip("[]"), int(m.group(3))


def check_resolvable(endpoints, timeout: float = RESOLVE_TIMEOUT) -> None:
    """Refuse (TransportError) an endpoint whose host name does not resolve, at once: Zenoh
    would retry it until its connect timeout and then only say "Timeout!"."""
    for endpoint in endpoints:
        hp = endpoint_host(endpoint)
        if hp is None:
            continue
        host, port = hp
        try:
            socket.inet_pton(socket.AF_INET6 if ":" in host else socket.AF_INET, host)
            continue  # an address: nothing to resolve
        except OSError:
            pass
        found: list = []
        problem: list[str] = []
        t = threading.Thread(target=_resolve, args=(host, port, found, problem), daemon=True)
        t.start()
        t.join(timeout)
        if t.is_alive():
            raise TransportError(
                f"endpoint {endpoint}: the host name {host!r} did not resolve within {timeout:g} s"
            )
        if not found:
            why = problem[0] if problem else "no address"
            raise TransportError(f"endpoint {endpoint}: the host name {host!r} does not resolve ({why})")


def _resolve(host: str, port: int, found: list, problem: list[str]) -> None:
    try:
        found.extend(socket.getaddrinfo(host, port, type=socket.SOCK_STREAM))
    except OSError as exc:
        problem.append(exc.strerror or str(exc))


def _probe(endpoint: str) -> str:
    """Why nothing answers at a TCP-based endpoint, for the message of a failed connect."""
    hp = endpoint_host(endpoint)
    if hp is None or endpoint.startswith(("udp/", "quic/")):
        return ""
    try:
        socket.create_connection(hp, timeout=2.0).close()
    except ConnectionRefusedError:
        return "connection refused: nothing listens there"
    except TimeoutError:
        return "no answer: a host that is not there, or a firewall"
    except OSError as exc:
        return exc.strerror or str(exc)
    return "a TCP connection opens there, but no Zenoh router answered (a wrong port or protocol?)"


def make_config(
    mode: str | None = "peer",
    connect=(),
    listen=(),
    config_file: str | None = None,
    scouting: bool = False,
    settings: dict | None = None,
    max_message_size: int | None = None,
    lease: float | None = None,
) -> zenoh.Config:
    """A Zenoh config from a file (JSON5) or defaults, then the explicit options on top.

    Multicast scouting and gossip are off unless ``scouting`` is true, so processes only find the
    endpoints they are told about (and tests on fixed loopback ports never meet by accident).
    ``mode`` None keeps the file's mode (peer without a file). A client keeps retrying to reach
    its router for 30 s before it fails (unless the file says otherwise).

    A session listens only where ``listen`` (or the file) says: Zenoh's own default for a peer
    is ``tcp/[::]:0``, every interface, which this replaces with none. ``settings`` (config
    path -> value, e.g. the TLS files and access control of :meth:`railvbi.distributed.certs.Identity.
    zenoh_settings`) and ``max_message_size`` [bytes] (``transport/link/rx/max_message_size``:
    larger messages are dropped by Zenoh before any callback) go on top, and so does ``lease``
    [s] (``transport/link/tx/lease``, :func:`railvbi.distributed.protocol.session_lease`: how
    long the other end of a link waits for this session while it is silent).
    """
    if config_file:
        from railvbi.errors import MiB, input_file_problem

        problem = input_file_problem(config_file, 16 * MiB)
        if problem is not None:
            raise TransportError(f"{config_file}: cannot read Zenoh config: {problem}")
    try:
        cfg = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    except Exception as exc:  # zenoh raises its own error types with a message
        raise TransportError(f"{config_file}: cannot read Zenoh config: {zenoh_message(exc)}") from None
    if mode is None:
        mode = "peer" if not config_file else None
    try:
        if mode is not None:
            cfg.insert_json5("mode", json.dumps(mode))
        if mode == "client" and not config_file:
            cfg.insert_json5("connect/timeout_ms", '{"router": -1, "peer": -1, "client": 30000}')
            cfg.insert_json5(
                "connect/exit_on_failure", '{"router": false, "peer": false, "client": true}'
            )
        if connect:
            cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
        elif not (config_file and _file_listens(cfg)):
            cfg.insert_json5("listen/endpoints", "[]")
        for path, value in (settings or {}).items():
            cfg.insert_json5(path, json.dumps(value))
        if max_message_size:
            cfg.insert_json5("transport/link/rx/max_message_size", json.dumps(int(max_message_size)))
        if lease:
            cfg.insert_json5("transport/link/tx/lease", json.dumps(int(round(lease * 1000))))
        if not scouting:
            cfg.insert_json5("scouting/multicast/enabled", "false")
            cfg.insert_json5("scouting/gossip/enabled", "false")
    except Exception as exc:
        raise TransportError(f"invalid Zenoh option: {zenoh_message(exc)}") from None
    return cfg


def _file_listens(cfg: zenoh.Config) -> bool:
    """True if a config file gave listen endpoints of its own (a list, not the mode defaults)."""
    try:
        return isinstance(json.loads(cfg.get_json("listen/endpoints")), list)
    except Exception:
        return False


class _Pub:
    def __init__(self, pub):
        self._pub = pub
        self._lock = threading.Lock()
        self._done = False

    def put(self, payload: bytes) -> None:
        self._pub.put(payload)

    def matching(self) -> bool:
        """True if some subscriber matches this publisher's key (True if zenoh cannot tell)."""
        try:
            return bool(self._pub.matching_status.matching)
        except Exception:  # an older zenoh without matching status: do not wait
            return True

    def undeclare(self) -> None:
        if not self._done:
            self._done = True
            self._pub.undeclare()


class _Handle:
    def __init__(self, obj):
        self._obj = obj
        self._done = False

    def undeclare(self) -> None:
        if not self._done:
            self._done = True
            try:
                self._obj.undeclare()
            except Exception:  # the session may already be closing; nothing left to release
                pass


@dataclass(frozen=True)
class TlsProbe:
    """The TLS identity of a client session (PEM files), for :func:`tls_refusal`."""

    ca: str
    cert: str
    key: str
    run_id: str = ""


def _issuer_run(der: bytes) -> str:
    """The run of a railvbi certificate's CA ("railvbi run R CA"), else its issuer's name."""
    try:
        from cryptography import x509

        issuer = x509.load_der_x509_certificate(der).issuer.rfc4514_string()
    except Exception:  # not a certificate we can read: say nothing of it
        return ""
    m = re.search(r"CN=railvbi run (\S+) CA", issuer)
    return f"run {m.group(1)}" if m else issuer


def tls_refusal(endpoint: str, probe: TlsProbe, timeout: float = 2.0) -> str | None:
    """Why the router at ``endpoint`` refuses (or is refused by) this TLS identity, from one
    handshake of the standard library's ``ssl`` with the same files; None if the handshake
    goes through, or nothing answers (Zenoh's own connect error says that).

    Zenoh only retries a refused TLS handshake until its connect timeout and then says
    "Timeout!", as for a router that is not there."""
    import ssl

    hp = endpoint_host(endpoint)
    if hp is None or not endpoint.startswith("tls/"):
        return None
    mine = f"this identity is of run {probe.run_id}" if probe.run_id else "this identity"
    try:
        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        ctx.check_hostname = False  # the CA is the question here (Zenoh checks the name)
        ctx.load_verify_locations(probe.ca)
        ctx.load_cert_chain(probe.cert, probe.key)
    except (OSError, ssl.SSLError) as exc:
        return f"cannot use this identity's TLS files: {exc}"
    try:
        raw = socket.create_connection(hp, timeout=timeout)
    except OSError:
        return None
    try:
        with ctx.wrap_socket(raw, server_hostname=hp[0]) as tls:
            # TLS 1.3: the server checks the client's certificate after the client's side of
            # the handshake is done, and a refusal comes as an alert on the first read
            try:
                tls.settimeout(min(timeout, 1.0))
                data = tls.recv(1)
            except TimeoutError:
                return None  # accepted: the router waits for Zenoh's hello
            except ssl.SSLError as exc:
                why = exc.reason or str(exc)
                return (
                    "the router refused this participant's certificate: issued by another CA "
                    f"({mine}; TLS alert: {why.lower().replace('_', ' ')})"
                )
            except OSError:
                data = b""
            if not data:
                return (
                    "the router closed the connection after the TLS handshake: it refused this "
                    f"participant's certificate (issued by another CA? {mine})"
                )
            return None
    except ssl.SSLCertVerificationError:
        theirs = _router_certificate(hp, timeout)
        of = f" ({_issuer_run(theirs)})" if theirs else ""
        return (
            f"the router's certificate is issued by another CA{of} than this participant's "
            f"({mine}): the router serves another run, and refuses this participant's "
            "certificate too"
        )
    except ssl.SSLError as exc:
        why = (exc.reason or str(exc)).lower().replace("_", " ")
        return f"the router refused this participant's certificate: issued by another CA ({mine}; {why})"
    except OSError:
        return None


def _router_certificate(hp: tuple[str, int], timeout: float) -> bytes:
    """The certificate a TLS server presents (DER), not verified; b"" if none came."""
    import ssl

    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.check_hostname = False
    ctx.verify_mode = ssl.CERT_NONE
    try:
        with (
            socket.create_connection(hp, timeout=timeout) as raw,
            ctx.wrap_socket(raw, server_hostname=hp[0]) as tls,
        ):
            return tls.getpeercert(binary_form=True) or b""
    except (OSError, ssl.SSLError):
        return b""


class ZenohTransport:
    """A :class:`~railvbi.distributed.transport.Transport` over one Zenoh session.

    ``probe`` (a client's TLS identity): while the session is still opening after
    ``PROBE_AFTER`` s, :func:`tls_refusal` asks the router why, every ``PROBE_EVERY`` s, and a
    refusal fails the open at once with its reason (TransportError with ``abandoned`` set: the
    open goes on in a daemon thread, and the process must end with ``os._exit``)."""

    CLOSE_TIMEOUT = 5.0  # [s] longest wait for the session to close (a link may be stuck)
    ROUTER_SETTLE = 0.2  # [s] for the router list to catch up with a closed connection
    PROBE_AFTER = 1.0  # [s] a genuine open on a LAN takes milliseconds
    PROBE_EVERY = 2.0  # [s] while nothing answers (a router still starting)

    def __init__(self, config: zenoh.Config, probe: TlsProbe | None = None):
        try:
            self.client = json.loads(config.get_json("mode")) == "client"
        except Exception:  # an unreadable mode: a session that cannot open below
            self.client = False
        try:
            connect = json.loads(config.get_json("connect/endpoints"))
        except Exception:
            connect = []
        connect = [e for e in connect if isinstance(e, str)] if isinstance(connect, list) else []
        check_resolvable(connect)
        try:
            self.session = (
                self._open_probed(config, connect, probe) if probe and connect else zenoh.open(config)
            )
        except TransportError:
            raise
        except Exception as exc:
            message = zenoh_message(exc)
            if message.startswith("Unable to connect to any of") and connect:
                why = "; ".join(f"{e}: {r}" for e in connect if (r := _probe(e)))
                raise TransportError(
                    f"cannot reach the Zenoh router at {', '.join(connect)} within the connect "
                    f"timeout" + (f" ({why})" if why else "")
                ) from None
            raise TransportError(f"cannot open Zenoh session: {message}") from None
        self._handles: list = []
        self._closed = False
        self._close_done: threading.Event | None = None

    def _open_probed(self, config: zenoh.Config, connect: list[str], probe: TlsProbe):
        """``zenoh.open`` in a helper thread, the router asked why while it has not returned."""
        result: list = []
        done = threading.Event()

        def opener():
            try:
                result.append(zenoh.open(config))
            except BaseException as exc:  # re-raised in the caller's thread
                result.append(exc)
            done.set()

        threading.Thread(target=opener, name="zenoh-open", daemon=True).start()
        wait = self.PROBE_AFTER
        while not done.wait(wait):
            for endpoint in connect:
                why = tls_refusal(endpoint, probe)
                if why is not None and not done.is_set():
                    err = TransportError(f"{endpoint}: {why}")
                    err.abandoned = True  # type: ignore[attr-defined]
                    raise err
            wait = self.PROBE_EVERY
        if isinstance(result[0], BaseException):
            raise result[0]
        return result[0]

    def router_lost(self) -> bool:
        """True if this is a client and its router connection is gone.

        The loss of the router removes every remote liveliness token, sometimes a moment
        before the session's router list is updated: the list is read for up to
        ``ROUTER_SETTLE`` s."""
        if not self.client or self._closed:
            return False
        deadline = time.monotonic() + self.ROUTER_SETTLE
        while True:
            try:
                if not list(self.session.info.routers_zid()):
                    return True
            except Exception:  # a closed session has no router either
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)

    def publisher(self, key: str) -> _Pub:
        """A reliable, blocking publisher on ``key``."""
        pub = _Pub(self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK))
        self._handles.append(pub)
        return pub

    def subscribe(self, key_expr: str, sink: queue.SimpleQueue, tag: str) -> _Handle:
        """Samples matching ``key_expr`` go into ``sink`` as ``Event(tag, key, payload)``.

        A key expression without wildcards matches only that key: its samples get the key as
        given, without making a string of each sample's key."""
        put = sink.put
        if "*" in key_expr or "$" in key_expr:

            def callback(sample):
                put(Event(tag, str(sample.key_expr), sample.payload.to_bytes()))
        else:

            def callback(sample):
                put(Event(tag, key_expr, sample.payload.to_bytes()))

        h = _Handle(self.session.declare_subscriber(key_expr, callback))
        self._handles.append(h)
        return h

    def declare_token(self, key: str) -> _Handle:
        """A liveliness token on ``key`` (it vanishes when the process dies or closes)."""
        h = _Handle(self.session.liveliness().declare_token(key))
        self._handles.append(h)
        return h

    def watch_tokens(self, key_expr: str, sink: queue.SimpleQueue, tag: str) -> _Handle:
        """Liveliness changes of tokens matching ``key_expr``, present tokens first."""

        def callback(sample):
            alive = sample.kind == zenoh.SampleKind.PUT
            sink.put(Event(tag, str(sample.key_expr), alive=alive))

        h = _Handle(self.session.liveliness().declare_subscriber(key_expr, callback, history=True))
        self._handles.append(h)
        return h

    def close(self, timeout: float | None = None) -> bool:
        """Undeclare subscribers, tokens and publishers, then close the session, waiting for it
        at most ``timeout`` s (default ``CLOSE_TIMEOUT``); idempotent.

        Returns False if the session did not close in time. Its close then goes on in a daemon
        thread, and the process must end with ``os._exit``: finalizing the interpreter under a
        thread inside Zenoh aborts it."""
        timeout = self.CLOSE_TIMEOUT if timeout is None else timeout
        if self._closed:
            return self._close_done is None or self._close_done.is_set()
        self._closed = True
        for h in reversed(self._handles):
            h.undeclare()
        self._handles.clear()
        # A link that is cut without a reset (a network partition) can hold close() until TCP
        # gives up, many minutes later: close in a helper thread and wait for it boundedly.
        done = self._close_done = threading.Event()

        def close_session():
            try:
                self.session.close()
            except Exception:  # closing twice or after a failed link is harmless
                pass
            done.set()

        threading.Thread(target=close_session, name="zenoh-close", daemon=True).start()
        if done.wait(timeout):
            return True
        print(
            f"railvbi: the Zenoh session did not close within {timeout:g} s; not waiting for it",
            file=sys.stderr,
            flush=True,
        )
        return False


def open_router(listen, config_file: str | None = None, settings: dict | None = None) -> zenoh.Session:
    """Open a Python-hosted Zenoh router session listening on ``listen`` endpoints (``settings``:
    config entries on top, e.g. TLS and access control)."""
    cfg = make_config("router", (), listen, config_file, scouting=False, settings=settings)
    try:
        return zenoh.open(cfg)
    except Exception as exc:
        raise TransportError(
            f"cannot start Zenoh router on {list(listen)}: {zenoh_message(exc)}"
        ) from None
