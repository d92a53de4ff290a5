"""Running the distributed protocol: every participant as a thread on the in-memory bus.

This drives the very node code that runs in separate processes over Zenoh, without a network: it
is what the unit tests use and what ``railvbi replay --verify`` re-runs to regenerate a recorded
run's messages.
"""

from __future__ import annotations

import random
import threading
import time

from railvbi.analysis.results import RunResult
from railvbi.distributed.bridge_node import BridgeNode
from railvbi.distributed.interface_node.loop import InterfaceNode
from railvbi.distributed.messages import JoinReply, Solution, Start
from railvbi.distributed.participant import Participant, Timeouts
from railvbi.distributed.transport import InMemoryBus
from railvbi.distributed.vehicle_node import VehicleNode
from railvbi.scenario.model import Scenario


def participant_count(scenario: Scenario) -> int:
    """Number of vehicle processes a run needs (vehicles with DOFs but the external ones;
    moving forces ride on the bridge)."""
    from railvbi.distributed.compose import vehicle_count

    return vehicle_count(scenario)


class _Recorded:
    """A message already encoded: ``to_bytes`` gives its bytes as recorded."""

    def __init__(self, payload: bytes):
        self._payload = payload

    def to_bytes(self) -> bytes:
        return self._payload


class RecordedVehicle(Participant):
    """An external vehicle of a recorded run played back: it joins for ``slot`` and sends, for
    every step, the payload that vehicle sent in the recorded run (``payloads[step]``), so that
    the rest of the run can be regenerated around it (``railvbi replay --verify``)."""

    role = "vehicle"

    def __init__(self, transport, scenario, run_id, slot: int, payloads: dict[int, bytes], timeouts):
        super().__init__(transport, scenario, run_id, slot, timeouts)
        self.payloads = payloads

    def setup(self, reply: JoinReply) -> None:
        """Nothing to build: the messages are recorded."""

    @property
    def data_key(self) -> str:
        return self.keys.vehicle_data(self.slot)

    @property
    def ack_key(self) -> str:
        return self.keys.vehicle_checkpoint(self.slot)

    def _recorded(self, step: int) -> bytes:
        try:
            return self.payloads[step]
        except KeyError:
            raise ValueError(f"the log has no message of step {step} from vehicle{self.slot}") from None

    def initialize(self, start: Start):
        return _Recorded(self._recorded(0))

    def data_bytes(self, step: int) -> bytes:
        return self._recorded(step)

    def advance(self, solution: Solution) -> None:
        """Nothing to integrate: the next message is recorded."""


def run_in_memory(
    scenario: Scenario,
    run_id: str = "inmemory",
    recorder=None,
    timeouts: Timeouts = Timeouts(join=30.0, step=30.0),
    shuffle_seed=None,
    interface_hook=None,
    requested_slots=None,
    bus: InMemoryBus | None = None,
    participants_hook=None,
    recorded: dict[int, dict[int, bytes]] | None = None,
    checkpoints=None,
) -> RunResult:
    """Run ``scenario`` with the interface in this thread and every participant in its own.

    ``shuffle_seed`` starts the participants in a random order. ``interface_hook(node)`` may
    adjust the interface node before it runs (tests), ``participants_hook(nodes)`` sees the
    participant nodes before they start (tests). ``requested_slots``: the slot each vehicle
    process asks for (-1: any; default all -1). ``bus``: the bus to use (tests that add other
    sessions to it). ``recorded``: per external vehicle slot (``kind = "external"``), its
    recorded messages by step, played back by a :class:`RecordedVehicle` (a run with external
    vehicles needs them: nothing here can integrate those vehicles). Participant errors are
    re-raised. ``checkpoints`` (:class:`railvbi.analysis.checkpoint.Options`): coordinated
    checkpoints into its folder, or the resumption of the last one there
    (docs/guide/checkpoints.md).
    """
    from railvbi.analysis.checkpoint import CHECKPOINT_DIR

    folder = None if checkpoints is None else checkpoints.out_dir / CHECKPOINT_DIR
    bus = bus or InMemoryBus()
    n = participant_count(scenario)
    slots = list(requested_slots) if requested_slots is not None else [-1] * n
    if len(slots) != n:
        raise ValueError(f"requested_slots: {len(slots)} values for {n} vehicle processes")
    nodes: list[Participant] = [
        BridgeNode(bus.session(), scenario, run_id, timeouts=timeouts, checkpoints=folder)
    ]
    external = scenario.external_slots
    if external:
        from railvbi.analysis.run import refuse_external

        if recorded is None or set(external) - set(recorded):
            refuse_external(scenario, "a run in memory")
        assert recorded is not None
        nodes += [
            RecordedVehicle(bus.session(), scenario, run_id, k, recorded[k], timeouts) for k in external
        ]
    nodes += [
        VehicleNode(bus.session(), scenario, run_id, slot, timeouts, checkpoints=folder)
        for slot in slots
    ]
    if shuffle_seed is not None:
        random.Random(shuffle_seed).shuffle(nodes)
    if participants_hook is not None:
        participants_hook(nodes)
    errors: list[BaseException] = []

    def target(node):
        try:
            node.run()
        except BaseException as exc:  # reported to the caller below
            errors.append(exc)
        finally:
            node.transport.close()

    threads = [threading.Thread(target=target, args=(n,), daemon=True) for n in nodes]
    named = [n for n in nodes if n.requested_slot >= 0]
    first = [th for th, n in zip(threads, nodes, strict=True) if n.role == "bridge" or n in named]
    later = [th for th in threads if th not in first]
    for th in first:
        th.start()
    done = threading.Event()
    if later and named:
        # vehicles asking for any slot join once the named ones have theirs (else one of them
        # could take a slot a named vehicle asks for)
        def start_later():
            deadline = time.monotonic() + timeouts.join
            while any(n.slot < 0 for n in named) and not errors and time.monotonic() < deadline:
                if done.wait(0.005):
                    return
            for th in later:
                th.start()

        starter = threading.Thread(target=start_later, daemon=True)
        starter.start()
        threads.append(starter)
    else:
        for th in later:
            th.start()
    iface_transport = bus.session()
    iface = InterfaceNode(iface_transport, scenario, run_id, recorder, timeouts, checkpoints=checkpoints)
    if interface_hook is not None:
        interface_hook(iface)
    try:
        result = iface.run()
    finally:
        done.set()
        iface_transport.close()
        for th in threads:
            if th.ident is not None:  # started
                th.join(timeout=timeouts.step + 5.0)
    if errors:
        raise errors[0]
    return result
