"""The conformance kit: a candidate participant process run through scripted cases on loopback.

``railvbi conformance vehicle [--scenario S.toml] [--slot K] -- COMMAND ARGS...`` starts, in this
process, the reference interface and the other participants of the scenario (the bridge, the
other vehicles) over Zenoh on a free 127.0.0.1 port, and runs COMMAND once per case as vehicle
K; ``railvbi conformance bridge`` the same with the candidate as the bridge (every vehicle
railvbi's, ``{slot}`` = -1). In COMMAND's arguments ``{endpoint}``, ``{run_id}``, ``{slot}``,
``{scenario}``, ``{step_timeout}`` and ``{join_timeout}`` are replaced by the case's values
(also given as the environment variables ``RAILVBI_ENDPOINT``, ``RAILVBI_RUN_ID``, ...). The
candidate connects as a Zenoh peer to the endpoint.

The cases (docs/protocol.md is the rule book; each rule has a name the table prints):

- ``join``: a scripted interface checks the candidate's ``Join`` (J1-J6), refuses it and
  expects it to exit with status 2 (J7);
- ``run``: a normal run with the reference interface, strict (a bad message on the candidate's
  key aborts the run at once, as in a secure run): every message valid (V1-V8), every answer in
  time (S0, T0), status 0 after the STOP (E1); where the scenario's vehicle K is one of railvbi's
  own models, its data equal to railvbi's within 1e-12 relative per field (M1);
- ``malformed``: the same run with undecodable, wrong-run, wrong-step, wrong-length and
  wrong-sender Solutions before every genuine one and every genuine one sent twice: the
  candidate's data must equal those of ``run`` byte for byte (I1);
- ``abort``: the interface sends ABORT at step 5 and exits: status 1 within 10 s (A1);
- ``timeout``: no Solution from step 5 on, the interface alive: status 1 within the step timeout
  + 10 s (T1);
- ``lost``: the interface vanishes at step 5 without a word: status 1 within 10 s (L1).

Every process the kit starts is ended by PID; every wait is bounded.
"""

from __future__ import annotations

import dataclasses
import os
import queue
import shlex
import signal
import subprocess
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from railvbi.distributed.bridge_node import BridgeNode
from railvbi.distributed.interface_node.loop import InterfaceNode
from railvbi.distributed.messages import (
    PROTOCOL_VERSION,
    SCHEMA_VERSION,
    BridgeData,
    Control,
    Dropped,
    Join,
    JoinReply,
    Keys,
    MessageError,
    Solution,
    VehicleData,
    handshake_versions,
)
from railvbi.distributed.participant import Participant, Timeouts
from railvbi.distributed.vehicle_node import VehicleNode
from railvbi.errors import InputError
from railvbi.scenario.model import Scenario

CASES = ("join", "run", "malformed", "abort", "timeout", "lost")

RULES = {
    "J1": "a Join on join/vehicle<K> within the join timeout",
    "J2": f"the Join decodes as railvbi.v1.Join of schema version {SCHEMA_VERSION}",
    "J3": f"Join.protocol_version is {PROTOCOL_VERSION}",
    "J4": "Join.header.run_id is the run's",
    "J5": "role and requested_slot agree with the claim (vehicle<K>: K; bridge: -1), "
    "sender = instance_id",
    "J6": "scenario_sha256 is the scenario's",
    "J7": "a refused participant exits with status 2 within 10 s",
    "S0": "after Start, its data of steps 0 and 1 within the join timeout",
    "V1": "every message of the run's run id",
    "V2": "every message of the step it is for",
    "V3": "the lengths the scenario gives (u, a: n_dof; d, F, lam by step)",
    "V4": "finite values",
    "V5": f"messages that decode as schema version {SCHEMA_VERSION}",
    "V6": "sender = its participant name, slot = K",
    "V7": "messages within the size bound",
    "V8": "one message per step (no second, different one)",
    "T0": "its data of every step within the step timeout",
    "E1": "status 0 after the STOP",
    "M1": "its data equal to railvbi's own model within 1e-12 relative per field",
    "I1": "ignores malformed and repeated Solutions (data as in the normal run)",
    "A1": "status 1 within 10 s of an ABORT and the interface's exit",
    "T1": "status 1 within its step timeout + 10 s when no Solution comes",
    "L1": "status 1 within 10 s when the interface's liveliness token vanishes",
}
_DROP_RULE = {
    "wrong_run": "V1",
    "wrong_step": "V2",
    "stale": "V2",
    "wrong_length": "V3",
    "non_finite": "V4",
    "undecodable": "V5",
    "wrong_sender": "V6",
    "wrong_claim": "J5",
    "oversized": "V7",
    "conflict": "V8",
    "unexpected": "V6",
    "not_joined": "J1",
}
EXIT_BOUND = 10.0  # [s] to exit after an ABORT, a lost interface, or a refusal
FAULT_STEP = 5  # the step of the abort, timeout and lost cases

KIT_SCENARIO = """# The conformance kit's scenario: one ICE3 coach (car2d) over a 30 m simply supported
# beam with a sine irregularity, 0.2 s.
[run]
dt = 0.001
speed = 50.0
integrator = "generalized-alpha"
duration = 0.2

[bridge]
kind = "beam"
spans = [30.0]
EI = 1.0e11
mass = 12000.0
elements_per_span = 10
damping_ratio = 0.01

[[vehicles]]
kind = "car2d"
preset = "ice3"
position = -2.0

[irregularity]
kind = "sine"
amplitude = 0.001
wavelength = 8.0

[output]
monitors = [15.0]
"""


class ConformanceError(InputError):
    """The kit cannot run (bad options, the scenario has no such vehicle slot): exit 2."""


@dataclass
class Outcome:
    """The result of one case: ``rule`` is the first violated rule ("" when it passed)."""

    case: str
    passed: bool
    rule: str = ""
    detail: str = ""
    seconds: float = 0.0


@dataclass
class Candidate:
    """The command of the candidate, with its placeholders."""

    command: list[str]
    step_timeout: float = 3.0
    join_timeout: float = 30.0
    workdir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="railvbi-conf-")))
    """Where the candidate's output of each case goes (``<case>.log``)."""

    def start(self, endpoint: str, run_id: str, slot: int, scenario: str, case: str):
        values = {
            "endpoint": endpoint,
            "run_id": run_id,
            "slot": str(slot),
            "scenario": scenario,
            "step_timeout": f"{self.step_timeout:g}",
            "join_timeout": f"{self.join_timeout:g}",
        }
        argv = [_fill(a, values) for a in self.command]
        env = dict(os.environ, **{f"RAILVBI_{k.upper()}": v for k, v in values.items()})
        out = open(self.workdir / f"{case}.log", "w", encoding="utf-8")  # noqa: SIM115
        try:
            p = subprocess.Popen(
                argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, env=env
            )
        except OSError as exc:
            out.close()
            raise ConformanceError(f"cannot start {shlex.join(argv)}: {exc}") from None
        return _Process(p, out, self.workdir / f"{case}.log")


def _fill(arg: str, values: dict[str, str]) -> str:
    for k, v in values.items():
        arg = arg.replace("{" + k + "}", v)
    return arg


class _Process:
    def __init__(self, p: subprocess.Popen, out, log: Path):
        self.p, self._out, self.log = p, out, log

    def wait(self, timeout: float) -> int | None:
        try:
            return self.p.wait(timeout=max(timeout, 0.01))
        except subprocess.TimeoutExpired:
            return None

    def end(self) -> None:
        """End it by PID (SIGKILL if SIGTERM does not within 3 s)."""
        if self.p.poll() is None:
            try:
                os.kill(self.p.pid, signal.SIGTERM)
                self.p.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                os.kill(self.p.pid, signal.SIGKILL)
                self.p.wait(timeout=5.0)
            except ProcessLookupError:
                pass
        self._out.close()

    def tail(self) -> str:
        try:
            lines = self.log.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1][:300] if lines else ""


class _Capture:
    """A recorder that keeps what the interface records (the candidate's data, Dropped records)."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, bytes, int]] = []
        self._lock = threading.Lock()

    def record(self, key: str, payload: bytes, step: int) -> None:
        with self._lock:
            self.messages.append((key, bytes(payload), int(step)))

    def flush(self) -> None:
        """Nothing to write."""

    def data(self, key: str) -> dict[int, bytes]:
        """The first data message of each step recorded on ``key`` (its bytes)."""
        cls = _data_class(key)
        out: dict[int, bytes] = {}
        for k, payload, _ in self.messages:
            if k == key:
                out.setdefault(cls.from_bytes(payload).step, payload)
        return out

    def same_run_data(self, key: str) -> dict[int, bytes]:
        """``data`` with the run id of every message replaced by one of its own (so that two
        runs' data can be compared byte for byte)."""
        cls = _data_class(key)
        return {
            s: dataclasses.replace(cls.from_bytes(p), run_id="x").to_bytes()
            for s, p in self.data(key).items()
        }

    def drops(self, key: str) -> list[Dropped]:
        out = []
        for k, payload, _ in self.messages:
            if k.endswith("/interface/dropped"):
                d = Dropped.from_bytes(payload)
                if d.key == key:
                    out.append(d)
        return out


def _data_class(key: str):
    return BridgeData if key.endswith("/bridge/data") else VehicleData


class _Stop(Exception):
    """The kit ends the interface (abort and lost cases)."""


class _ScriptedTransport:
    """The interface's transport with its Solution publisher replaced (the scripted cases)."""

    def __init__(self, transport, case: str, keys: Keys, n_c: int):
        self._t, self.case, self.keys, self.n_c = transport, case, keys, n_c

    def __getattr__(self, name):
        return getattr(self._t, name)

    def publisher(self, key: str):
        pub = self._t.publisher(key)
        return _ScriptedSolutions(self, pub) if key == self.keys.solution else pub


class _ScriptedSolutions:
    def __init__(self, owner: _ScriptedTransport, pub):
        self.o, self.pub = owner, pub
        self.control = owner._t.publisher(owner.keys.control)

    def put(self, payload: bytes) -> None:
        o = self.o
        sol = Solution.from_bytes(payload)
        step = sol.step
        if o.case == "malformed":
            for bad in _malformed(sol, o.keys.run_id, o.n_c):
                self.pub.put(bad)
            self.pub.put(payload)
            self.pub.put(payload)  # the same Solution again
            return
        if step >= FAULT_STEP and o.case == "timeout":
            return  # the interface stays, silent
        if step == FAULT_STEP and o.case == "abort":
            self.control.put(
                Control(
                    run_id=o.keys.run_id,
                    step=step,
                    sender="interface",
                    sim_time=0.0,
                    kind=Control.Kind.ABORT,
                    reason="conformance kit: abort at step 5",
                    lost_participant="",
                ).to_bytes()
            )
            raise _Stop
        if step == FAULT_STEP and o.case == "lost":
            raise _Stop
        self.pub.put(payload)

    def undeclare(self) -> None:
        self.pub.undeclare()
        self.control.undeclare()


def _malformed(sol: Solution, run_id: str, n_c: int) -> list[bytes]:
    """Solutions a participant must ignore, for the step of ``sol``."""
    head = dict(step=sol.step, sim_time=sol.sim_time)
    lam, uf = np.asarray(sol.lam), np.asarray(sol.uf)
    return [
        b"\x0a\xff\xff\xff\x0f",  # not a message
        Solution.encode(run_id="other-run", sender="interface", lam=lam, uf=uf, **head),
        Solution.encode(
            run_id=run_id, step=sol.step + 5, sim_time=0.0, sender="interface", lam=lam, uf=uf
        ),
        Solution.encode(run_id=run_id, sender="interface", lam=lam[: n_c - 1], uf=uf, **head),
        Solution.encode(run_id=run_id, sender="mallory", lam=lam * 2.0, uf=uf, **head),
    ]


class Kit:
    """The reference side of the cases for vehicle ``slot`` of ``scenario`` (``role``
    "vehicle") or for its bridge (``role`` "bridge", ``slot`` -1)."""

    def __init__(
        self,
        scenario: Scenario,
        scenario_path: str,
        slot: int,
        candidate: Candidate,
        role: str = "vehicle",
    ):
        self.sc, self.path, self.cand, self.role = scenario, scenario_path, candidate, role
        train = scenario.build_train()
        slots = [k for k, v in enumerate(train.vehicles) if v.model.is_constrained]
        if role == "bridge":
            slot = -1
            self.kind = scenario.bridge["kind"]
        elif slot not in slots:
            raise ConformanceError(
                f"{scenario_path}: vehicle slot {slot} is not a vehicle with DOFs "
                f"(slots: {', '.join(map(str, slots))})"
            )
        else:
            self.kind = train.vehicles[slot].model.kind
        self.slot = slot
        self.others = [k for k in slots if k != slot]
        self.claim = "bridge" if role == "bridge" else f"vehicle{slot}"
        self.n_c = train.n_constraints
        self.clean: dict[int, bytes] | None = None  # the candidate's data of the run case

    # -- the cases ---------------------------------------------------------------------------
    def run_case(self, case: str) -> Outcome:
        t0 = time.monotonic()
        try:
            if case == "malformed" and self.clean is None:  # its reference: the normal run
                first = self._run("run")
                if not first.passed:
                    return Outcome(case, False, first.rule, f"(the normal run) {first.detail}")
            out = self._join_case() if case == "join" else self._run(case)
        except _Fail as f:
            out = Outcome(case, False, f.rule, f.detail)
        out.case = case
        out.seconds = time.monotonic() - t0
        return out

    def _session(self, endpoint: str, listen: bool):
        from railvbi.distributed.protocol import session_limit
        from railvbi.distributed.zenoh_transport import ZenohTransport, make_config

        limit = session_limit(self.sc)
        if listen:
            return ZenohTransport(make_config("peer", (), [endpoint], max_message_size=limit))
        return ZenohTransport(make_config("peer", [endpoint], (), max_message_size=limit))

    def _endpoint(self) -> str:
        from railvbi.distributed.launch import free_port

        return f"tcp/127.0.0.1:{free_port()}"

    def _join_case(self) -> Outcome:
        endpoint, run_id = self._endpoint(), f"conf-join-{uuid.uuid4().hex[:8]}"
        keys = Keys(run_id)
        t = self._session(endpoint, listen=True)
        q: queue.SimpleQueue = queue.SimpleQueue()
        proc = None
        try:
            t.subscribe(keys.join_all, q, "join")
            t.declare_token(keys.alive("interface"))
            reply_pub = t.publisher(keys.join_reply)
            proc = self.cand.start(endpoint, run_id, self.slot, self.path, "join")
            deadline = time.monotonic() + self.cand.join_timeout
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise _Fail("J1", f"no Join within {self.cand.join_timeout:g} s ({proc.tail()})")
                try:
                    ev = q.get(timeout=min(remaining, 0.5))
                except queue.Empty:
                    if proc.p.poll() is not None:
                        rc = proc.p.returncode
                        raise _Fail("J1", f"exited with {rc} before a Join: {proc.tail()}") from None
                    continue
                break
            claim = ev.key.rsplit("/", 1)[-1]
            try:
                join = Join.from_bytes(ev.payload)
            except MessageError as exc:
                found = handshake_versions(Join, ev.payload)
                if found is not None and found[0] != SCHEMA_VERSION:
                    raise _Fail("J2", f"schema version {found[0]}") from None
                raise _Fail("J2", str(exc)) from None
            if join.protocol_version != PROTOCOL_VERSION:
                raise _Fail("J3", f"protocol_version {join.protocol_version}")
            if join.run_id != run_id:
                raise _Fail("J4", f"run id {join.run_id!r}, not {run_id!r}")
            if (
                claim != self.claim
                or join.role != self.role
                or join.requested_slot != self.slot
                or join.sender != join.instance_id
            ):
                raise _Fail(
                    "J5",
                    f"on join/{claim}: role {join.role!r}, requested_slot {join.requested_slot}, "
                    f"sender {join.sender!r}, instance_id {join.instance_id!r}",
                )
            if join.scenario_sha256 != self.sc.digest():
                raise _Fail("J6", f"{join.scenario_sha256[:16]}…, not {self.sc.digest()[:16]}…")
            reply = JoinReply(
                run_id=run_id,
                step=0,
                sender="interface",
                sim_time=0.0,
                instance_id=join.instance_id,
                accepted=False,
                reason="conformance kit: the join was checked; exit with status 2",
                slot=-1,
                participant="",
            ).to_bytes()
            deadline = time.monotonic() + EXIT_BOUND
            while (rc := proc.wait(0.2)) is None and time.monotonic() < deadline:
                reply_pub.put(reply)
            if rc != 2:
                got = "still running" if rc is None else f"status {rc}"
                raise _Fail("J7", f"{got} {EXIT_BOUND:g} s after the refusal")
            return Outcome("join", True)
        finally:
            if proc is not None:
                proc.end()
            t.close()

    def _run(self, case: str) -> Outcome:
        endpoint, run_id = self._endpoint(), f"conf-{case}-{uuid.uuid4().hex[:8]}"
        keys = Keys(run_id)
        step_timeout = 60.0 if case == "timeout" else 10.0
        timeouts = Timeouts(join=self.cand.join_timeout, step=step_timeout)
        # the reference participants give up soon after the candidate should have
        peer_step = self.cand.step_timeout + 5.0 if case == "timeout" else step_timeout
        peer_timeouts = Timeouts(join=self.cand.join_timeout, step=peer_step)
        cap = _Capture()
        it = self._session(endpoint, listen=True)
        transport = _ScriptedTransport(it, case, keys, self.n_c) if case != "run" else it
        iface = InterfaceNode(transport, self.sc, run_id, cap, timeouts, secure=True)
        failure: list[BaseException] = []
        done = threading.Event()

        def interface():
            try:
                iface.run()
            except BaseException as exc:  # what ended it is read below
                failure.append(exc)
            finally:
                it.close()  # its liveliness token goes: the lost and abort cases
                done.set()

        sessions, threads = [it], []
        proc = None
        try:
            threading.Thread(target=interface, daemon=True).start()
            peers: list[Participant] = []
            if self.role != "bridge":
                session = self._session(endpoint, False)
                peers.append(BridgeNode(session, self.sc, run_id, timeouts=peer_timeouts))
            peers += [
                VehicleNode(
                    self._session(endpoint, False), self.sc, run_id, k, peer_timeouts, secure=True
                )
                for k in self.others
            ]
            for node in peers:
                sessions.append(node.transport)
                th = threading.Thread(target=_quietly, args=(node,), daemon=True)
                th.start()
                threads.append(th)
            proc = self.cand.start(endpoint, run_id, self.slot, self.path, case)
            key = keys.bridge_data if self.role == "bridge" else keys.vehicle_data(self.slot)
            if case in ("run", "malformed"):
                return self._judge_run(case, proc, done, failure, cap, key)
            return self._judge_fault(case, proc, done, failure, iface, cap, key)
        finally:
            if proc is not None:
                proc.end()
            iface.interrupted = True
            done.wait(5.0)
            for s in sessions:
                s.close()
            for th in threads:
                th.join(timeout=5.0)

    def _judge_run(self, case, proc, done, failure, cap: _Capture, key: str) -> Outcome:
        bound = self.cand.join_timeout + 10.0 * (self.sc.n_steps() + 2)  # generous: a slow machine
        if not done.wait(bound):
            raise _Fail("T0", f"the run did not end within {bound:g} s")
        if failure:
            raise self._interface_failure(failure[0], cap, key, proc)
        rc = proc.wait(EXIT_BOUND)
        if rc != 0:
            got = "still running" if rc is None else f"status {rc}"
            raise _Fail("E1", f"{got} {EXIT_BOUND:g} s after the STOP ({proc.tail()})")
        drops = cap.drops(key)
        if drops:
            d = drops[0]
            raise _Fail(_DROP_RULE.get(d.kind, "V5"), f"{d.kind}: {d.reason}")
        data = cap.same_run_data(key)
        if case == "malformed":
            if self.clean is not None and data != self.clean:
                first = min(s for s in set(data) | set(self.clean) if data.get(s) != self.clean.get(s))
                raise _Fail("I1", f"its data of step {first} differ from the normal run's")
            return Outcome(case, True)
        self.clean = data
        return self._compare_model(cap.data(key))

    def _compare_model(self, data: dict[int, bytes]) -> Outcome:
        if self.kind == "external":
            return Outcome("run", True, detail="M1 n/a (an external vehicle)")
        from railvbi.distributed.inproc import run_in_memory

        ref_cap = _Capture()
        run_in_memory(self.sc, run_id="conf-reference", recorder=ref_cap)
        k = Keys("conf-reference")
        ref = ref_cap.data(k.bridge_data if self.role == "bridge" else k.vehicle_data(self.slot))
        if sorted(ref) != sorted(data):
            raise _Fail("M1", f"steps {sorted(data)[:3]}…, railvbi's {sorted(ref)[:3]}…")
        worst, where = 0.0, ""
        identical = True
        cls: type[BridgeData] | type[VehicleData] = VehicleData
        fields: tuple[str, ...] = ("d", "flexibility", "u", "a", "lam")
        if self.role == "bridge":
            cls = BridgeData
            fields = ("d", "flexibility_contacts", "flexibility_upper", "uz", "az", "uy", "ay")
        mine = {s: cls.from_bytes(p) for s, p in data.items()}
        theirs = {s: cls.from_bytes(p) for s, p in ref.items()}
        for name in fields:
            for s in ref:
                a, b = getattr(mine[s], name), getattr(theirs[s], name)
                if a.shape != b.shape:
                    raise _Fail("M1", f"step {s}: {name} has {a.size} values, railvbi's {b.size}")
            scale = max(
                (float(np.abs(getattr(theirs[s], name)).max(initial=0.0)) for s in ref), default=0.0
            )
            for s in ref:
                a, b = getattr(mine[s], name), getattr(theirs[s], name)
                if a.tobytes() != b.tobytes():
                    identical = False
                    rel = float(np.abs(a - b).max(initial=0.0)) / (scale or 1.0)
                    rel = rel if a.dtype.kind == "f" else max(rel, 1.0)  # indices: exact
                    if rel > worst:
                        worst, where = rel, f"{name} at step {s}"
        if worst > 1e-12:
            raise _Fail("M1", f"{worst:.2e} relative ({where}) against railvbi's {self.kind}")
        detail = (
            f"M1: identical to railvbi's {self.kind}"
            if identical
            else f"M1: {worst:.1e} relative to railvbi's {self.kind}"
        )
        return Outcome("run", True, detail=detail)

    def _judge_fault(self, case, proc, done, failure, iface, cap: _Capture, key: str) -> Outcome:
        rule = {"abort": "A1", "timeout": "T1", "lost": "L1"}[case]
        # the fault comes at FAULT_STEP; until then the candidate must keep up
        deadline = time.monotonic() + self.cand.join_timeout + 10.0 * (FAULT_STEP + 2)
        while time.monotonic() < deadline:
            if done.is_set() or proc.p.poll() is not None:
                break
            if FAULT_STEP in cap.data(key):
                break
            time.sleep(0.05)
        if done.is_set() and failure and not isinstance(failure[0], _Stop):
            raise self._interface_failure(failure[0], cap, key, proc)
        if FAULT_STEP not in cap.data(key) and proc.p.poll() is not None:
            raise _Fail("S0", f"exited with {proc.p.returncode} before step {FAULT_STEP}: {proc.tail()}")
        bound = EXIT_BOUND + (self.cand.step_timeout + 0.5 if case == "timeout" else 0.0)
        rc = proc.wait(bound)
        if rc != 1:
            got = "still running" if rc is None else f"status {rc}"
            raise _Fail(rule, f"{got} {bound:g} s after the {case} at step {FAULT_STEP} ({proc.tail()})")
        return Outcome(case, True)

    def _interface_failure(self, exc: BaseException, cap: _Capture, key: str, proc) -> _Fail:
        """The rule the candidate broke, from what ended the reference interface."""
        drops = cap.drops(key)
        if drops:
            d = drops[0]
            return _Fail(_DROP_RULE.get(d.kind, "V5"), f"{d.kind}: {d.reason}")
        text = str(exc)
        if "within" in text and "step 0" in text:
            return _Fail("S0", text)
        if "waiting for participants to join" in text:
            return _Fail("J1", text)
        if "within" in text:
            return _Fail("T0", text)
        if "lost participant" in text:
            return _Fail("T0", f"{text} ({proc.tail()})")
        return _Fail("E1", text)


class _Fail(Exception):
    def __init__(self, rule: str, detail: str):
        super().__init__(detail)
        self.rule, self.detail = rule, detail


def _quietly(node) -> None:
    """Run a reference participant; its failure is the case's (the interface names it)."""
    try:
        node.run()
    except BaseException:  # noqa: BLE001 - the reference side's own end is not the verdict
        pass


def run_kit(
    scenario: Scenario,
    scenario_path: str,
    slot: int,
    candidate: Candidate,
    cases=CASES,
    role: str = "vehicle",
):
    """Every case in order; a list of :class:`Outcome`."""
    kit = Kit(scenario, scenario_path, slot, candidate, role)
    return [kit.run_case(c) for c in cases]


def table(outcomes: list[Outcome]) -> str:
    """The pass/fail table, one line per case, naming the first violated rule."""
    lines = [f"{'case':<10} {'result':<6} {'s':>5}  rule"]
    for o in outcomes:
        if o.passed:
            rule = o.detail
        else:
            rule = f"{o.rule} {RULES.get(o.rule, '')}: {o.detail}"
        lines.append(
            f"{o.case:<10} {'pass' if o.passed else 'FAIL':<6} {o.seconds:5.1f}  {rule}".rstrip()
        )
    n = sum(o.passed for o in outcomes)
    lines.append(f"{n} of {len(outcomes)} cases passed")
    return "\n".join(lines)
