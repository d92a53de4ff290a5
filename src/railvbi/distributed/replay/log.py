"""Reading a run log for replay: open and check it, decode its messages, how the run ended."""

from __future__ import annotations

import datetime as _dt
import re
from pathlib import Path
from typing import Any

from railvbi.distributed.messages import (
    SCHEMA_VERSION,
    Control,
    Message,
    MessageError,
    decode,
    protobuf_class,
)
from railvbi.distributed.recording.reader import RunLog, read_run
from railvbi.errors import InputError

SCENARIO_ATTACHMENT = "scenario.toml"
IRREGULARITY_ATTACHMENT = "irregularity.csv"  # the profile of an irregularity kind = "file"


def materialize(rel_path: str, data: bytes) -> Path:
    """Write an attached irregularity profile under a temporary folder so that ``rel_path``
    resolves to it from the returned base folder (removed at interpreter exit)."""
    import atexit
    import shutil
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="railvbi-replay-"))
    atexit.register(shutil.rmtree, tmp, True)
    rel = Path(rel_path)
    if rel.is_absolute():
        rel = Path(*rel.parts[1:])
    depth = sum(1 for part in rel.parts if part == "..")
    base = tmp.joinpath(*(["up"] * depth))
    target = (base / rel).resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(data)
    return base


PREFIX_RE = re.compile(r"^railvbi/[^/]+(?=/)")


class ReplayError(InputError):
    """A replay that cannot go on; ``status`` is the exit status (2 bad input, 1 failure)."""

    def __init__(self, message: str, status: int = 2):
        super().__init__(message)
        self.status = self.exit_status = status
        self.label = "error" if status == 2 else "replay failed"


# ---------------------------------------------------------------------------------------------
# reading


def open_log(path) -> RunLog:
    """Read a run file (finalized or crashed) and check that it is a railvbi run log.

    Parameters
    ----------
    path
        The ``run.mcap`` file.

    Returns
    -------
    RunLog
        What :func:`railvbi.distributed.recording.reader.read_run` found (a crashed file is read up to
        its last complete record; ``recovered`` is then true).

    Raises
    ------
    ReplayError
        Status 2, with a one-line message naming the file: missing, a directory, unreadable,
        not MCAP, without the ``"railvbi.run"`` metadata (no run id), or written with another
        message schema version (``recorded_schema_version``): such a log is refused by name, not
        read message by message.
    """
    p = Path(path)
    if not p.exists():
        raise ReplayError(f"{p}: file not found")
    if p.is_dir():
        raise ReplayError(f"{p}: is a directory, not a run file")
    from railvbi.errors import input_file_problem

    problem = input_file_problem(p, 1 << 62)  # (any size: a run file is read by chunks)
    if problem is not None:
        raise ReplayError(f"{p}: {problem}")
    try:
        log = read_run(p)
    except ValueError as exc:  # bad magic
        raise ReplayError(f"{p}: {exc}") from None
    except OSError as exc:
        raise ReplayError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except Exception as exc:  # the mcap reader's own errors on a damaged file
        raise ReplayError(f"{p}: cannot read as MCAP: {type(exc).__name__}: {exc}") from None
    if not log.metadata.get("run_id"):
        raise ReplayError(
            f"{p}: no railvbi run metadata (record 'railvbi.run' with a run_id); "
            "not a run file written by `railvbi run --transport zenoh`?"
        )
    version = recorded_schema_version(log)
    if version is not None and version != SCHEMA_VERSION:
        written = log.metadata.get("railvbi_version") or "an older railvbi"
        raise ReplayError(
            f"{p}: recorded with message schema version {version} (railvbi {written}); this "
            f"railvbi reads schema version {SCHEMA_VERSION} only: replay it with the railvbi that "
            "wrote it"
        )
    return log


def recorded_schema_version(log: RunLog) -> int | None:
    """The schema version in the header of the log's first railvbi message (None: no message
    decodes; the header is read with the standard protobuf class, which parses every version)."""
    for m in log.messages:
        try:
            pb = protobuf_class(m.schema_name).FromString(m.payload)
        except Exception:  # noqa: BLE001 - a damaged or foreign message: look at the next one
            continue
        if pb.HasField("header"):
            return int(pb.header.schema_version)
    return None


def decode_message(log: RunLog, index: int) -> Message:
    m = log.messages[index]
    try:
        return decode(m.schema_name, m.payload)
    except MessageError as exc:
        raise ReplayError(
            f"{log.path}: message {index + 1} on {m.topic} does not decode: {exc}"
        ) from None


def log_overrides(log: RunLog) -> list[str]:
    return [line for line in log.metadata.get("overrides", "").split("\n") if line.strip()]


def natural_key(text: str) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def run_end(controls: list[Control], last_step: int | None) -> dict[str, Any]:
    """How the run ended, from its Control messages (the last one counts)."""
    if not controls:
        where = "" if last_step is None else f" (last step seen {last_step})"
        return {
            "kind": "none",
            "step": last_step,
            "reason": "",
            "lost_participant": "",
            "text": f"no Control message: the interface died{where}",
        }
    c = controls[-1]
    if c.kind == Control.Kind.STOP:
        text = (
            f"Control STOP at step {c.step} ({c.reason})"
            if c.reason
            else f"Control STOP at step {c.step}"
        )
        return {"kind": "stop", "step": c.step, "reason": c.reason, "lost_participant": "", "text": text}
    lost = f"; lost participant {c.lost_participant}" if c.lost_participant else ""
    return {
        "kind": "abort",
        "step": c.step,
        "reason": c.reason,
        "lost_participant": c.lost_participant,
        "text": f"Control ABORT at step {c.step}: {c.reason}{lost}",
    }


def iso_time(ns: int) -> str:
    t = _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.UTC)
    return t.isoformat(timespec="milliseconds").replace("+00:00", "Z")
