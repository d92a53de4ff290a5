"""What both sides of the lock-step protocol share: message size bounds and the drop account.

Every message a node receives is checked before it is used (size, then decoding, then run id,
sender, step, lengths and finite values). A message that fails is *dropped*: it is counted by
kind (``railvbi.distributed.messages.DROP_KINDS``), the first one of each kind gets one log line, and the
interface records each one in the run log (``railvbi.distributed.messages.Dropped``). The run goes on.

Size bounds come from the scenario: :func:`size_bounds` gives, per message type, the largest
encoding a genuine participant can produce; anything longer is dropped before it is decoded,
and every Zenoh session is opened with ``transport/link/rx/max_message_size`` set to
:func:`session_limit` so that Zenoh itself refuses what no node could use.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

from railvbi.distributed.messages import (
    BridgeData,
    Checkpoint,
    CheckpointAck,
    Control,
    Dropped,
    Join,
    JoinReply,
    Solution,
    Start,
    VehicleData,
)

# Bytes beyond the doubles: header (run id, sender, sim time, version, step; a chunk is at most
# 64 characters), field tags and lengths, the strings of Join/JoinReply/Control.
_SLACK = 1024
_TEXT = 16 * 1024  # reasons and participant lists in JoinReply, Control, Start


def size_bounds(scenario) -> dict[str, int]:
    """Largest encoded size [bytes] of each message type a genuine participant of ``scenario``
    can send (schema name -> bytes). Generous (every repeated field at its largest length plus
    1 KiB), so that a genuine message is never refused."""
    train = scenario.build_train()
    n_c = train.n_constraints
    n_mon = len(scenario.monitors) * len(scenario.monitor_components)
    vehicle = 0
    n_T = 0  # saturating creep: two creep forces per wheel (docs/formulation.md §14.5)
    for k, v in enumerate(train.vehicles):
        if v.model.is_constrained:
            nc = train.slices[k].stop - train.slices[k].start
            nt = int(getattr(v.model, "n_creep", 0))
            n_T += nt
            creep = nt + 2 * nc * nt + nt * nt + nt
            vehicle = max(vehicle, 8 * (nc + nc * nc + 2 * v.model.n_dof + nc + creep))
    participants = sum(1 for v in train.vehicles if v.model.is_constrained) + 1
    return {
        VehicleData.SCHEMA_NAME: vehicle + _SLACK,
        BridgeData.SCHEMA_NAME: 8 * (n_c + n_c * (n_c + 1) // 2 + 2 * n_mon) + 5 * n_c + _SLACK,
        Solution.SCHEMA_NAME: 8 * (2 * n_c + n_T) + _SLACK,
        Start.SCHEMA_NAME: 8 * 3 * n_c + 80 * participants + _TEXT,
        Join.SCHEMA_NAME: _SLACK,
        JoinReply.SCHEMA_NAME: _TEXT,
        Control.SCHEMA_NAME: _TEXT,
        Dropped.SCHEMA_NAME: _TEXT,
        Checkpoint.SCHEMA_NAME: 80 * (participants + 1) + _TEXT,
        CheckpointAck.SCHEMA_NAME: _SLACK,
    }


def session_limit(scenario) -> int:
    """``max_message_size`` [bytes] for a Zenoh session of ``scenario``: twice the largest
    bound of :func:`size_bounds`, at least 64 KiB."""
    return max(64 * 1024, 2 * max(size_bounds(scenario).values()))


LEASE_MARGIN = 5.0  # [s] a session's lease beyond the longest wait of the run
ZENOH_LEASE = 10.0  # [s] Zenoh's own default lease (``transport/link/tx/lease``)


def session_lease(join_timeout: float, step_timeout: float) -> float:
    """The Zenoh lease [s] of a session of a run with these timeouts: the longest of them plus
    ``LEASE_MARGIN``, and never less than Zenoh's default.

    A session announces its lease to the other end of each link, which closes the link (and
    drops the session's liveliness tokens) after that long without a message or keep-alive
    from it. With Zenoh's 10 s, a participant frozen for 10.1 s (``docker pause``, SIGSTOP, a
    VM stalled) was dropped however long ``--step-timeout`` allowed. With this lease, the step
    (or join) timeout always comes first: a participant that stays silent for it is named as
    frozen by the timeout, one that resumes in time goes on. A process that dies still closes
    its TCP links at once and is seen lost at once (the lease only matters for silence).
    """
    return max(ZENOH_LEASE, max(join_timeout, step_timeout) + LEASE_MARGIN)


class Drops:
    """The drop account of one node: counts per kind, one log line per kind, optional records.

    ``log(text)`` prints a line for people; ``record(key, kind, reason, size)`` (the interface:
    write a ``Dropped`` record) is called for every drop.
    """

    def __init__(self, log: Callable[[str], None], record=None):
        self.counts: Counter[str] = Counter()
        self.first: dict[str, str] = {}  # kind -> the first reason
        self._log = log
        self._record = record

    def __call__(self, key: str, kind: str, reason: str, size: int) -> None:
        """Count one dropped message (received on ``key``, ``size`` bytes)."""
        if not self.counts[kind]:
            self.first[kind] = reason
            self._log(
                f"dropped a message on {key} ({kind}): {reason}; further {kind} drops are "
                "counted, not logged"
            )
        self.counts[kind] += 1
        if self._record is not None:
            self._record(key, kind, reason, size)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def text(self) -> str:
        """``"3 (undecodable 2, wrong_run 1)"``, or ``"none"``."""
        if not self.counts:
            return "none"
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(self.counts.items()))
        return f"{self.total} ({kinds})"
