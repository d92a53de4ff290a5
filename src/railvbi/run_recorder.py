"""The interface's recorder thread: every message of a distributed run into ``run.mcap``.

:class:`RunRecorder` adapts :class:`railvbi.recording.Recorder` (the MCAP writer) to the interface
node's two calls, ``record(key, payload, step)`` and ``flush()`` once per step, and runs the writing
on a thread of its own, off the interface's critical path.

Batched: ``record`` only appends to the current step's list (no queue item, no wake-up of the
writer per message); ``flush`` hands the whole step to the writer as one queue item. So the writer
wakes once per step, not once per message (N + 3 messages per step with N vehicles), and the
interface's gather is not interrupted by it message by message (issue 11, target 6).
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path

from railvbi import __version__
from railvbi.messages import schema_for, schema_name_for_key


class RunRecorder:
    """Records every message of a run into ``run.mcap``: topic = key, schema from the key,
    log time = simulation time of the message's step.

    The MCAP writing runs on a writer thread, off the interface's critical path: ``record``
    only appends the bytes to the current step's batch (with the wall clock of the call as the
    publish time). ``flush`` (once per step) queues the batch, which the writer writes and ends
    with a chunk boundary, and waits until the previous batch is on disk, so at most two steps
    are lost when the process is killed: the batch being written and the step being gathered.
    ``record`` and ``flush`` are called from one thread (the interface's).
    """

    _STOP = object()

    def __init__(
        self,
        path: Path,
        scenario,
        run_id: str,
        scenario_text: str,
        overrides,
        security: str = "none",
        compression: str = "none",
    ):
        from railvbi.platform_info import numerics_environment
        from railvbi.recording import Recorder

        self.dt = scenario.run["dt"]
        meta = {
            "run_id": run_id,
            "scenario_sha256": scenario.digest(),
            "scenario_file": Path(scenario.path).name,
            "scenario_path": str(scenario.path),
            "railvbi_version": __version__,
            "overrides": "\n".join(overrides),
            "transport": "zenoh",
            "solver": "llm",
            "security": security,  # none, or the authentication of railvbi.certs: tls, password, both
            **numerics_environment(),  # env.python, env.numpy, ... (railvbi.platform_info)
        }
        attachments = {"scenario.toml": scenario_text.encode()}
        irr = scenario.irregularity
        if irr["kind"] == "file":  # the profile too, so that the log alone reproduces the run
            attachments["irregularity.csv"] = (Path(scenario.base_dir) / irr["path"]).read_bytes()
        # uncompressed chunks by default: float payloads barely compress (2 % with zstd on the
        # arch's F^B, benchmarks/bench_recording.py) while zstd adds to every step's flush
        self.recorder = Recorder(path, metadata=meta, attachments=attachments, compression=compression)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._batch: list[tuple[str, bytes, int, int]] = []  # the current step's messages
        self._schemas: dict[str, str] = {}  # key -> schema name, registered on first use
        self._flushed = threading.Condition()
        self._n_flush_sent = 0
        self._n_flushed = 0
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._writer, name="mcap-writer", daemon=True)
        self._thread.start()

    def _writer(self) -> None:
        rec, schemas, dt = self.recorder, self._schemas, self.dt
        while True:
            item = self._queue.get()
            if item is self._STOP:
                return
            try:
                for key, payload, step, wall_ns in item:  # one step's messages, in order
                    if key not in schemas:
                        name = schema_name_for_key(key)
                        rec.register(key, name, schema_for(name))
                        schemas[key] = name
                    rec.write(key, payload, int(round(step * dt * 1e9)), wall_ns)
                rec.flush()  # the step's chunk
                with self._flushed:
                    self._n_flushed += 1
                    self._flushed.notify_all()
            except BaseException as exc:  # reported to the interface at its next flush
                self._error = exc
                with self._flushed:
                    self._n_flushed = 1 << 62
                    self._flushed.notify_all()
                return

    def record(self, key: str, payload: bytes, step: int) -> None:
        """Add one message to the current step's batch (its channel is registered on first use)."""
        self._batch.append((key, payload, step, time.time_ns()))

    def flush(self) -> None:
        """End the step: its messages go to the writer as one batch and become one chunk; wait
        for the previous step's chunk."""
        batch, self._batch = self._batch, []
        self._queue.put(batch)
        self._n_flush_sent += 1
        with self._flushed:
            self._flushed.wait_for(lambda: self._n_flushed >= self._n_flush_sent - 1, timeout=30)
        if self._error is not None:
            raise RuntimeError(f"recording failed: {self._error}") from self._error

    def close(self) -> None:
        """Write what is queued, then finalize the file (summary and index)."""
        if self._thread.is_alive():
            batch, self._batch = self._batch, []
            self._queue.put(batch)
            self._queue.put(self._STOP)
            self._thread.join(timeout=60)
        self.recorder.close()
