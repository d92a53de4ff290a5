"""The protocol version of the join handshake (docs/protocol.md): a mismatch is refused with one
line naming both versions, on both sides, over the in-memory bus (no network)."""

from __future__ import annotations

import dataclasses
import queue
import threading

import pytest
from conftest import SCENARIOS

from railvbi.distributed.interface_node.loop import InterfaceNode
from railvbi.distributed.messages import (
    PROTOCOL_VERSION,
    SCHEMA_VERSION,
    Join,
    JoinReply,
    Keys,
)
from railvbi.distributed.participant import Refused, RunFailed, Timeouts
from railvbi.distributed.transport import InMemoryBus
from railvbi.distributed.vehicle_node import VehicleNode
from railvbi.scenario.load import load_scenario

TRAIN = SCENARIOS / "ice3-train-two-span-psd.toml"


def _interface_answer(join: Join) -> JoinReply:
    """Publish ``join`` to an interface on the bus; return its JoinReply (bounded waits)."""
    sc = load_scenario(TRAIN, ["run.duration=0.1"])
    bus = InMemoryBus()
    iface = InterfaceNode(bus.session(), sc, "r1", timeouts=Timeouts(join=1.5, step=1.0))
    failure: list[BaseException] = []

    def run():
        try:
            iface.run()
        except RunFailed as exc:
            failure.append(exc)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    t = bus.session()
    q: queue.SimpleQueue = queue.SimpleQueue()
    t.subscribe(Keys("r1").join_reply, q, "reply")
    pub = t.publisher(Keys("r1").join("vehicle0"))
    join = dataclasses.replace(join, scenario_sha256=sc.digest())
    reply = None
    for _ in range(40):
        pub.put(join.to_bytes())
        try:
            ev = q.get(timeout=0.1)
        except queue.Empty:
            continue
        reply = ev.payload
        break
    th.join(timeout=10)
    assert not th.is_alive() and failure  # the join timed out: nobody else came
    assert reply is not None, "the interface never answered"
    return JoinReply.from_bytes(reply)


JOIN = Join(
    run_id="r1",
    step=0,
    sender="abc123",
    sim_time=0.0,
    role="vehicle",
    instance_id="abc123",
    scenario_sha256="",
    requested_slot=0,
    software_version="foreign 0.1",
)


def test_the_interface_refuses_another_protocol_version():
    reply = _interface_answer(dataclasses.replace(JOIN, protocol_version=PROTOCOL_VERSION + 1))
    assert not reply.accepted and reply.protocol_version == PROTOCOL_VERSION
    assert f"protocol version {PROTOCOL_VERSION + 1} of vehicle abc123" in reply.reason
    assert f"speaks protocol version {PROTOCOL_VERSION}" in reply.reason
    assert "\n" not in reply.reason


def test_the_interface_refuses_a_join_without_a_protocol_version():
    """A participant that does not send one (an encoder that leaves field 7 out) reads 0."""
    reply = _interface_answer(dataclasses.replace(JOIN, protocol_version=0))
    assert not reply.accepted and "protocol version 0 of vehicle abc123" in reply.reason


def test_the_interface_refuses_another_schema_version_with_a_reason():
    """Not decodable as a Join of this version, but answered: no silent join timeout."""
    reply = _interface_answer(dataclasses.replace(JOIN, schema_version=SCHEMA_VERSION + 1))
    assert not reply.accepted
    assert f"schema version {SCHEMA_VERSION + 1}" in reply.reason
    assert f"speaks schema version {SCHEMA_VERSION}" in reply.reason


@pytest.mark.parametrize(
    "change,words",
    [
        (dict(protocol_version=PROTOCOL_VERSION + 1), f"speaks protocol version {PROTOCOL_VERSION + 1}"),
        (dict(schema_version=SCHEMA_VERSION + 1), f"speaks schema version {SCHEMA_VERSION + 1}"),
    ],
)
def test_a_participant_refuses_an_interface_of_another_version(change, words):
    """A fake interface accepts the vehicle in another version: the vehicle refuses, one line."""
    sc = load_scenario(TRAIN, ["run.duration=0.1"])
    bus = InMemoryBus()
    t = bus.session()
    q: queue.SimpleQueue = queue.SimpleQueue()
    t.subscribe(Keys("r1").join_all, q, "join")
    replies = t.publisher(Keys("r1").join_reply)
    node = VehicleNode(bus.session(), sc, "r1", 0, Timeouts(join=5.0, step=1.0))
    outcome: list[BaseException] = []

    def run():
        try:
            node.run()
        except (Refused, RunFailed) as exc:
            outcome.append(exc)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    join = Join.from_bytes(q.get(timeout=10).payload)
    reply = JoinReply(
        run_id="r1",
        step=0,
        sender="interface",
        sim_time=0.0,
        instance_id=join.instance_id,
        accepted=True,
        reason="",
        slot=0,
        participant="vehicle0",
        **change,
    )
    replies.put(reply.to_bytes())
    th.join(timeout=10)
    assert not th.is_alive()
    assert len(outcome) == 1 and isinstance(outcome[0], Refused), outcome
    text = str(outcome[0])
    assert words in text and "\n" not in text
