"""The interface's recorder: every message of a distributed run into ``run.mcap``.

:class:`RunRecorder` adapts :class:`railvbi.distributed.recording.writer.Recorder` (the MCAP writer) to
the interface
node's two calls, ``record(key, payload, step)`` and ``flush()`` once per step.

Batched and inline: ``record`` only appends to the current step's list; ``flush`` writes the step
(the received bytes verbatim) and closes its chunk, in the interface's own thread. The interface
calls ``flush`` after it has published the step's Solution, while the participants advance, so the
writing is off the critical path without a writer thread: on a machine with fewer cores than
processes a second thread only adds wake-ups (a queue hand-off and a condition per step) and GIL
hand-offs (issue 11, target 6: about 150 µs of CPU per step at 8 vehicles). A SIGKILL loses at
most the current step (its ``record`` calls not yet flushed), as before.
"""

from __future__ import annotations

import time
from pathlib import Path

from railvbi._version import __version__
from railvbi.distributed.messages import schema_for, schema_name_for_key
from railvbi.errors import RunError


class RecordingError(RunError):
    """run.mcap cannot be written (a full disk, a quota, a read-only file system): exit 1."""


class RunRecorder:
    """Records every message of a run into ``run.mcap``: topic = key, schema from the key,
    log time = simulation time of the message's step.

    ``record`` appends the bytes to the current step's batch (with the wall clock of the call as
    the publish time); ``flush`` (once per step) writes the batch and ends it with a chunk
    boundary handed to the OS, so at most the current step is lost when the process is killed.
    """

    def __init__(
        self,
        path: Path,
        scenario,
        run_id: str,
        scenario_text: str,
        overrides,
        security: str = "none",
        compression: str = "none",
        extra_metadata: dict[str, str] | None = None,
    ):
        from railvbi.analysis.environment import numerics_environment
        from railvbi.distributed.recording.writer import Recorder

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
            # none, or the authentication of railvbi.distributed.certs: tls, password, both
            "security": security,
            **numerics_environment(),  # env.python, env.numpy, ... (railvbi.analysis.environment)
            **(extra_metadata or {}),  # a resumed run: resumed_from_step
        }
        attachments = {"scenario.toml": scenario_text.encode()}
        irr = scenario.irregularity
        if irr["kind"] == "file":  # the profile too, so that the log alone reproduces the run
            attachments["irregularity.csv"] = (Path(scenario.base_dir) / irr["path"]).read_bytes()
        # uncompressed chunks by default: float payloads barely compress (2 % with zstd on the
        # arch's F^B, benchmarks/bench_recording.py) while zstd adds to every step's flush
        self.recorder = Recorder(path, metadata=meta, attachments=attachments, compression=compression)
        self.path = Path(path)
        self.failed: RecordingError | None = None  # set when a write failed
        self._batch: list[tuple[str, bytes, int, int]] = []  # the current step's messages
        self._schemas: dict[str, str] = {}  # key -> schema name, registered on first use

    def copy(self, path: Path, through_step: int) -> tuple[int, int]:
        """Write the records of an interrupted session's log ``path`` (finalized or not) up to
        step ``through_step`` (by their log times), as they were: the first part of a resumed
        run's log. Returns (records copied, the last step they reach)."""
        from railvbi.distributed.recording.reader import read_run

        log = read_run(path)
        batch = []
        last = -1
        for m in log.messages:
            step = int(round(m.log_time_ns / (self.dt * 1e9)))
            if step <= through_step:
                batch.append((m.topic, m.payload, step, m.publish_time_ns))
                last = max(last, step)
        try:
            self.recorder.write_step(self._messages(batch))
        except OSError as exc:
            raise self._failure(exc) from None
        return len(batch), last

    def record(self, key: str, payload: bytes, step: int) -> None:
        """Add one message to the current step's batch (its channel is registered on first use)."""
        self._batch.append((key, payload, step, time.time_ns()))

    def flush(self) -> None:
        """End the step: write its messages (in order) and close their chunk. RecordingError if
        the file cannot be written; after that, nothing more is written (the file holds every
        step before the failure: ``railvbi replay --recover``)."""
        batch, self._batch = self._batch, []
        if self.failed is not None:
            return
        try:
            self.recorder.write_step(self._messages(batch))
        except OSError as exc:
            raise self._failure(exc) from None

    def _failure(self, exc: OSError) -> RecordingError:
        self.failed = RecordingError(
            f"cannot record the run in {self.path}: {exc.strerror or exc} (the log holds the steps "
            "before; `railvbi replay --recover` reads them)"
        )
        return self.failed

    def _messages(self, batch) -> list:
        """``Recorder.write_step`` arguments of a batch (channels registered on first use)."""
        rec, schemas, dt = self.recorder, self._schemas, self.dt
        for key, _, _, _ in batch:
            if key not in schemas:
                name = schema_name_for_key(key)
                rec.register(key, name, schema_for(name))
                schemas[key] = name
        return [(key, payload, int(round(step * dt * 1e9)), wall) for key, payload, step, wall in batch]

    def close(self) -> None:
        """Write what is batched, then finalize the file (summary and index). RecordingError if
        that fails now (not again after a failed flush: it was reported)."""
        batch, self._batch = self._batch, []
        failed_before = self.failed is not None
        try:
            try:
                if batch and not self.recorder.closed and not failed_before:
                    self.recorder.write_step(self._messages(batch))
            finally:
                self.recorder.close()
        except OSError as exc:
            if not failed_before:
                raise self._failure(exc) from None
