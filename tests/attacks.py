"""The injections of issue 9: what an outsider publishes into a live run, and what must happen.

Each :class:`Injection` makes the messages (key, payload) an attacker publishes once the run has
reached a step (``when="mid"``: right after it sees the Solution of ``TRIGGER``), or from the very
start (``when="start"``: before and while the participants join). The attacker knows the
scenario (the file may be public) and learns the run id and the current step from what it
receives; on the in-memory bus it also sees the participants' own messages, on Zenoh only what
the session it reaches publishes (in an open run: the interface's Start, Solutions, JoinReplies).

``outcome``: what the run must do when the attacker reaches *every* session (the in-memory bus:
the worst case, an open router):

- ``"identical"``: the run completes with histories bitwise equal to a clean run; ``dropped``
  names the drop kind (``railvbi.distributed.messages.DROP_KINDS``) counted by the interface
  (``"interface"``) or the participants (``"participants"``), or nothing (``None``: the message
  is ignored as a repeat, or answered with a refusal);
- ``"refused"``: valid data that cannot be told from a participant's own: the run must not end
  with results that differ; it either completes identical or fails naming a conflict (two
  different valid messages for one step) or a refused/missing participant.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from railvbi.distributed.messages import (
    BridgeData,
    Control,
    Join,
    JoinReply,
    Keys,
    Solution,
    Start,
    VehicleData,
    decode,
    schema_name_for_key,
)

TRIGGER = 20  # the step after whose Solution the "mid" injections are sent


@dataclass
class Context:
    """What the attacker knows when it injects."""

    run_id: str
    step: int  # the step of the last Solution seen (-1: none yet)
    n_c: int  # contacts of the train
    vehicle_contacts: int  # of vehicle slot 0
    vehicle_dofs: int
    n_mon: int
    lateral: bool
    seen: dict  # schema name -> the last genuine message of that type (what the attacker saw)
    instances: list  # instance ids of the Joins seen

    @property
    def keys(self) -> Keys:
        return Keys(self.run_id)

    def vehicle_data(self, step: int, value: float = 1e-4, **change) -> VehicleData:
        nc, nd = self.vehicle_contacts, self.vehicle_dofs
        msg = VehicleData(
            run_id=self.run_id,
            step=step,
            sender="vehicle0",
            sim_time=(step - 1) * 1e-3,
            slot=0,
            d=np.full(nc, value),
            flexibility=np.zeros(0),
            u=np.full(nd, value),
            a=np.full(nd, value),
            lam=np.zeros(0),
        )
        return dataclasses.replace(msg, **change)

    def bridge_data(self, step: int, **change) -> BridgeData:
        n = self.n_c
        m = self.n_mon
        msg = BridgeData(
            run_id=self.run_id,
            step=step,
            sender="bridge",
            sim_time=(step - 1) * 1e-3,
            d=np.full(n, -1e-4),
            flexibility_contacts=np.arange(n),
            flexibility_upper=np.full(n * (n + 1) // 2, 1e-9),
            uz=np.zeros(m),
            az=np.zeros(m),
            uy=np.zeros(m if self.lateral else 0),
            ay=np.zeros(m if self.lateral else 0),
        )
        return dataclasses.replace(msg, **change)

    def solution(self, step: int, value: float = 5e4, **change) -> Solution:
        msg = Solution(
            run_id=self.run_id,
            step=step,
            sender="interface",
            sim_time=step * 1e-3,
            lam=np.full(self.n_c, value),
            uf=np.zeros(self.n_c),
        )
        return dataclasses.replace(msg, **change)

    def control(self, kind, sender: str = "interface") -> Control:
        return Control(
            run_id=self.run_id,
            step=max(self.step, 0),
            sender=sender,
            sim_time=0.0,
            kind=kind,
            reason="spoofed by the attacker",
            lost_participant="vehicle0",
        )

    def join(self, claim_slot: int, scenario_sha256: str, instance: str = "attacker00000001") -> Join:
        return Join(
            run_id=self.run_id,
            step=0,
            sender=instance,
            sim_time=0.0,
            role="vehicle",
            instance_id=instance,
            scenario_sha256=scenario_sha256,
            requested_slot=claim_slot,
            software_version="0.1.0",
        )


@dataclass(frozen=True)
class Injection:
    name: str
    make: Callable[[Context, str], list[tuple[str, bytes]]]  # (context, scenario sha256)
    outcome: str = "identical"  # or "refused"
    dropped: str | None = None  # the drop kind
    where: str = "interface"  # who counts it: interface or participants
    when: str = "mid"  # or "start"


def _k(ctx: Context) -> Keys:
    return ctx.keys


HUGE = b"\x0a" + b"\xff" * (3 << 20)  # 3 MiB


INJECTIONS: tuple[Injection, ...] = (
    Injection(
        "garbage on a vehicle data key",
        lambda c, sha: [(_k(c).vehicle_data(0), b"\x00garbage\xff" * 7)],
        dropped="undecodable",
    ),
    Injection(
        "garbage on bridge/data",
        lambda c, sha: [(_k(c).bridge_data, b"\xff\xfe\xfd" * 50)],
        dropped="undecodable",
    ),
    Injection(
        "garbage on interface/solution",
        lambda c, sha: [(_k(c).solution, b"\x12\x34" * 40)],
        dropped="undecodable",
        where="participants",
    ),
    Injection(
        "garbage on interface/control",
        lambda c, sha: [(_k(c).control, b"\x08\x01\xff\xff")],
        dropped="undecodable",
        where="participants",
    ),
    Injection(
        "garbage on a join key",
        lambda c, sha: [(_k(c).join("vehicle"), b"not a join")],
        dropped="undecodable",
    ),
    Injection(
        "VehicleData of another run id",
        lambda c, sha: [
            (_k(c).vehicle_data(0), c.vehicle_data(c.step + 1, run_id="other-run").to_bytes())
        ],
        dropped="wrong_run",
    ),
    Injection(
        "Solution of another run id",
        lambda c, sha: [(_k(c).solution, c.solution(c.step + 1, run_id="other-run").to_bytes())],
        dropped="wrong_run",
        where="participants",
    ),
    Injection(
        "VehicleData of a far-future step",
        lambda c, sha: [(_k(c).vehicle_data(0), c.vehicle_data(c.step + 1000).to_bytes())],
        dropped="wrong_step",
    ),
    Injection(
        "VehicleData of an old step",
        lambda c, sha: [(_k(c).vehicle_data(0), c.vehicle_data(c.step - 5).to_bytes())],
        dropped="stale",
    ),
    Injection(
        "VehicleData of an old step with NaN",  # dropped for its content, however late it is
        lambda c, sha: [(_k(c).vehicle_data(0), c.vehicle_data(c.step - 5, float("nan")).to_bytes())],
        dropped="non_finite",
    ),
    Injection(
        "Solution of a future step",
        lambda c, sha: [(_k(c).solution, c.solution(c.step + 7).to_bytes())],
        dropped="wrong_step",
        where="participants",
    ),
    Injection(
        "VehicleData with wrong lengths",
        lambda c, sha: [
            (
                _k(c).vehicle_data(0),
                c.vehicle_data(c.step + 1, d=np.zeros(c.vehicle_contacts + 3)).to_bytes(),
            )
        ],
        dropped="wrong_length",
    ),
    Injection(
        "BridgeData with a wrong flexibility layout",
        lambda c, sha: [
            (_k(c).bridge_data, c.bridge_data(c.step + 1, flexibility_upper=np.ones(5)).to_bytes())
        ],
        dropped="wrong_length",
    ),
    Injection(
        "VehicleData with NaN",
        lambda c, sha: [(_k(c).vehicle_data(0), c.vehicle_data(c.step + 1, float("nan")).to_bytes())],
        dropped="non_finite",
    ),
    Injection(
        "Solution with NaN",
        lambda c, sha: [(_k(c).solution, c.solution(c.step + 1, float("nan")).to_bytes())],
        dropped="non_finite",
        where="participants",
    ),
    Injection(
        "huge payload on bridge/data",
        lambda c, sha: [(_k(c).bridge_data, HUGE)],
        dropped="oversized",
    ),
    Injection(
        "huge payload on interface/solution",
        lambda c, sha: [(_k(c).solution, HUGE)],
        dropped="oversized",
        where="participants",
    ),
    Injection(
        "spoofed Control ABORT",
        lambda c, sha: [(_k(c).control, c.control(Control.Kind.ABORT).to_bytes())],
        dropped="unconfirmed_control",
        where="participants",
    ),
    Injection(
        "spoofed Control STOP before the end",
        lambda c, sha: [(_k(c).control, c.control(Control.Kind.STOP).to_bytes())],
        dropped="unconfirmed_control",
        where="participants",
    ),
    Injection(
        "Control ABORT from another sender",
        lambda c, sha: [(_k(c).control, c.control(Control.Kind.ABORT, "vehicle0").to_bytes())],
        dropped="wrong_sender",
        where="participants",
    ),
    Injection(
        "VehicleData from another sender on a vehicle's key",
        lambda c, sha: [
            (_k(c).vehicle_data(0), c.vehicle_data(c.step + 1, sender="vehicle1", slot=1).to_bytes())
        ],
        dropped="wrong_sender",
    ),
    Injection(
        "duplicate Join after the start",
        lambda c, sha: [(_k(c).join("vehicle0"), c.join(0, sha).to_bytes())],
        dropped=None,  # answered: slot 0 is already taken
    ),
    Injection(
        "replay of a genuine Solution",
        lambda c, sha: (
            [(_k(c).solution, c.seen[Solution.SCHEMA_NAME].to_bytes())]
            if Solution.SCHEMA_NAME in c.seen
            else []
        ),
        dropped=None,  # the same message again: ignored
    ),
    Injection(
        "plausible VehicleData for the next step",
        lambda c, sha: [(_k(c).vehicle_data(0), c.vehicle_data(c.step + 1, 2e-4).to_bytes())],
        outcome="refused",
    ),
    Injection(
        "plausible Solution for the next step",
        lambda c, sha: [(_k(c).solution, c.solution(c.step + 1).to_bytes())],
        outcome="refused",
    ),
    Injection(
        "a second, different Start",
        lambda c, sha: (
            [
                (
                    _k(c).start,
                    dataclasses.replace(
                        c.seen[Start.SCHEMA_NAME], r0=np.full(c.n_c, 1e-3), sender="interface"
                    ).to_bytes(),
                )
            ]
            if Start.SCHEMA_NAME in c.seen
            else []
        ),
        outcome="refused",
    ),
    Injection(
        "early Join taking a free slot",
        lambda c, sha: [(_k(c).join("vehicle"), c.join(-1, sha).to_bytes())],
        outcome="refused",
        when="start",
    ),
    Injection(
        "JoinReply refusing a genuine process",
        lambda c, sha: [
            (
                _k(c).join_reply,
                JoinReply(
                    run_id=c.run_id,
                    step=0,
                    sender="interface",
                    sim_time=0.0,
                    instance_id=inst,
                    accepted=False,
                    reason="spoofed refusal",
                    slot=-1,
                    participant="",
                ).to_bytes(),
            )
            for inst in c.instances
        ],
        outcome="refused",
        when="start",
    ),
)

NAMES = [i.name for i in INJECTIONS]
BY_NAME = {i.name: i for i in INJECTIONS}


class Attacker:
    """Watches a run through ``transport`` (subscribed to everything of the run) and publishes
    ``injections`` at their moment; ``publish(key, payload)`` sends (a fresh put per message).

    "start" injections are sent every 20 ms and on each Join seen until the run starts (early
    joins race the genuine ones); "mid" injections once, after the Solution of ``TRIGGER``.
    ``watch``: the key expressions to subscribe to (default everything of the run; an identity of
    a secure run may subscribe to less).
    """

    def __init__(
        self, transport, publish, run_id, scenario, injections, trigger: int = TRIGGER, watch=None
    ):
        import queue

        self.transport = transport
        self.publish = publish
        self.run_id = run_id
        self.sha = scenario.digest()
        train = scenario.build_train()
        slot0 = next(k for k, v in enumerate(train.vehicles) if v.model.is_constrained)
        self.ctx = Context(
            run_id,
            -1,
            train.n_constraints,
            train.slices[slot0].stop - train.slices[slot0].start,
            train.vehicles[slot0].model.n_dof,
            len(scenario.monitors),
            "y" in scenario.monitor_components,
            {},
            [],
        )
        self.injections = list(injections)
        self.trigger = trigger
        self.sent: dict[str, int] = {}
        self.payloads: dict[str, set[bytes]] = {}  # injection name -> what was sent
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        for expr in watch or [Keys(run_id).everything]:
            transport.subscribe(expr, self.q, "all")
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def start(self) -> Attacker:
        self.thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=10)

    def _send(self, injection: Injection) -> None:
        for key, payload in injection.make(self.ctx, self.sha):
            self.publish(key, payload)
            self.sent[injection.name] = self.sent.get(injection.name, 0) + 1
            self.payloads.setdefault(injection.name, set()).add(payload)

    def _loop(self) -> None:
        import queue

        early = [i for i in self.injections if i.when == "start"]
        mid = [i for i in self.injections if i.when == "mid"]
        started = False
        next_early = 0.0
        while not self._stop.is_set():
            if early and not started and time.monotonic() >= next_early:
                next_early = time.monotonic() + 0.02
                for inj in early:
                    self._send(inj)
            try:
                ev = self.q.get(timeout=0.02)
            except queue.Empty:
                continue
            msg = self._observe(ev)
            if isinstance(msg, Start):
                started = True
            elif isinstance(msg, Join) and early and not started:
                # at once on each Join seen (not only every 20 ms): a join phase that ends within
                # 20 ms of the first Join would leave the injections that need one unsent
                for inj in early:
                    self._send(inj)
            due = isinstance(msg, Solution) and msg.sender == "interface" and msg.step >= self.trigger
            if due and mid:
                # the queue may hold a backlog of the run's messages: catch up to the latest
                # Solution, so that the injections carry the step in progress (not a stale one)
                while True:
                    try:
                        self._observe(self.q.get_nowait())
                    except queue.Empty:
                        break
                time.sleep(0.001)
                for inj in mid:
                    self._send(inj)
                mid = []

    def _observe(self, ev):
        """Decode one event of the run and update the context; None if it is not ours."""
        try:
            schema = schema_name_for_key(ev.key)
            msg = decode(schema, ev.payload)
        except Exception:  # our own garbage, or another kind of key
            return None
        if msg.run_id != self.run_id or msg.sender == "attacker00000001":
            return None
        if isinstance(msg, Join) and msg.instance_id not in self.ctx.instances:
            self.ctx.instances.append(msg.instance_id)
        if isinstance(msg, Solution | VehicleData | BridgeData | Start):
            self.ctx.seen[schema] = msg
        if isinstance(msg, Solution) and msg.sender == "interface":
            self.ctx.step = max(self.ctx.step, msg.step)
        return msg
