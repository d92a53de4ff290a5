"""``railvbi replay LOG.mcap``: look at, export, verify and republish a recorded distributed run.

A run file (``run.mcap``, written by the interface, see :mod:`railvbi.recording`) holds every
message of the run, the scenario text (attachment ``"scenario.toml"``) and the run's metadata
(run id, software version, scenario file name and hash, ``--set`` overrides). That is enough to

- summarize the run (:func:`summarize`, :func:`format_summary`);
- rebuild ``histories.csv`` and ``summary.json`` from the messages alone (:func:`export`);
- re-run the recorded scenario in this process on the in-memory bus and compare every recorded
  message with the regenerated one (:func:`verify`);
- publish the recorded messages again on Zenoh, at the recorded pace (:func:`republish`).

:func:`run_cli` is the adapter behind the ``replay`` subcommand of :mod:`railvbi.cli`.

What ``verify`` compares, and how
---------------------------------
The re-run is :func:`railvbi.distributed.run_in_memory` with the recorded run id, the scenario
rebuilt from the log and a recorder that keeps every message in memory. Recorded messages are
taken in file order; the first one that does not match is reported (channel, header step,
message type, first differing field) and nothing after it is compared.

- Data channels (``vehicle/<slot>/data``, ``bridge/data``, ``interface/solution``,
  ``interface/control``): per channel (topic), in order, the payload bytes must be equal. The
  message counts must be equal too, unless the log ends early (see below).
- ``interface/start``: the interface re-sends ``Start`` every 0.5 s until every participant's
  step-0 data has arrived, and records each copy, so the number of copies depends on timing.
  A recorded ``Start`` equal to the previous recorded one is a re-send: it is compared with the
  same regenerated ``Start``. Every copy must be bitwise equal; the count is not compared.
- ``join/<instance id>`` and ``join-reply/<instance id>``: the key and the ``instance_id``
  field are random per process, the order of the joins depends on which process starts first,
  and a participant repeats its ``Join`` until answered (timing again). So they are compared by
  content, per participant name (the ``participant`` field of the ``JoinReply`` that answered
  the instance): every recorded ``Join`` must equal the regenerated ``Join`` of the same
  participant in every field except ``instance_id`` and ``sender`` (``sender`` is the instance
  id): run id, step, sim time, schema version, role, scenario hash, requested slot, software
  version. Every recorded ``JoinReply`` must equal the regenerated one in every field except
  ``instance_id``: run id, step, sender, sim time, schema version, accepted, reason, slot,
  participant. The number of repeats is not compared. Joins that were refused (a process that
  did not belong to the run) and joins whose reply is not in the log cannot be regenerated;
  they are skipped and counted in the notes.
- Liveliness tokens are not recorded, hence not compared; log and publish times are not
  compared (log times are the header step times, publish times are wall clock).

A log that ends early (no ``Control`` message: the interface died; or ``Control`` ABORT) is
compared as far as it goes: each recorded channel must be a prefix of the regenerated one. If
the re-run itself ends with the same ABORT (a deterministic failure), the ABORT is compared
too; otherwise the recorded ABORT is not compared, and the report says so.

Exit status of ``railvbi replay``: 0 success; 1 an export that is incomplete (a failed run), a
verification that found a divergence, or a re-run that failed; 2 bad input (missing,
unreadable or non-MCAP file, no railvbi metadata, a scenario in the log that does not
reproduce its hash, bad options); 130 interrupted.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import re
import signal
import struct
import sys
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from railvbi import __version__
from railvbi.messages import (
    BridgeData,
    Control,
    Join,
    JoinReply,
    Message,
    MessageError,
    Solution,
    Start,
    VehicleData,
    decode,
)
from railvbi.recording import RunLog, is_finalized, read_run

__all__ = [
    "CaptureRecorder",
    "Divergence",
    "ReplayError",
    "VerifyResult",
    "export",
    "first_difference",
    "format_summary",
    "open_log",
    "rebuild_histories",
    "rebuild_scenario",
    "republish",
    "run_cli",
    "summarize",
    "verify",
]

SCENARIO_ATTACHMENT = "scenario.toml"
IRREGULARITY_ATTACHMENT = "irregularity.csv"  # the profile of an irregularity kind = "file"


def _materialize(rel_path: str, data: bytes) -> Path:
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


_PREFIX_RE = re.compile(r"^railvbi/[^/]+(?=/)")


class ReplayError(Exception):
    """A replay that cannot go on; ``status`` is the exit status (2 bad input, 1 failure)."""

    def __init__(self, message: str, status: int = 2):
        super().__init__(message)
        self.status = status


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
        What :func:`railvbi.recording.read_run` found (a crashed file is read up to its last
        complete record; ``recovered`` is then true).

    Raises
    ------
    ReplayError
        Status 2, with a one-line message naming the file: missing, a directory, unreadable,
        not MCAP, or without the ``"railvbi.run"`` metadata (no run id).
    """
    p = Path(path)
    if not p.exists():
        raise ReplayError(f"{p}: file not found")
    if p.is_dir():
        raise ReplayError(f"{p}: is a directory, not a run file")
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
    return log


def _decode(log: RunLog, index: int) -> Message:
    m = log.messages[index]
    try:
        return decode(m.schema_name, m.payload)
    except MessageError as exc:
        raise ReplayError(
            f"{log.path}: message {index + 1} on {m.topic} does not decode: {exc}"
        ) from None


def _overrides(log: RunLog) -> list[str]:
    return [line for line in log.metadata.get("overrides", "").split("\n") if line.strip()]


def _natural(text: str) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def _run_end(controls: list[Control], last_step: int | None) -> dict[str, Any]:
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


def _iso(ns: int) -> str:
    t = _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.UTC)
    return t.isoformat(timespec="milliseconds").replace("+00:00", "Z")


# ---------------------------------------------------------------------------------------------
# summary


def summarize(log: RunLog) -> dict[str, Any]:
    """What the log says about its run, as plain data (``--json`` prints exactly this).

    Parameters
    ----------
    log
        From :func:`open_log`.

    Returns
    -------
    dict
        ``file``, ``run_id``, ``railvbi_version``, ``scenario_file``, ``scenario_sha256``,
        ``overrides`` (list), ``transport``, ``solver``, ``participants`` (from ``Start``),
        ``n_steps`` (of ``Start``; None without one), ``last_step`` (largest header step of any
        message), ``last_solution_step``, ``messages`` (total), ``channels`` (list of
        ``{topic, schema, count}``, plus ``participant`` on join channels: the name the
        interface gave that instance, "refused", or "" without a reply), ``sim_time_s``
        (first and last log time [s]),
        ``wall_clock`` (first and last publish time, ISO UTC, and the span [s]), ``finalized``,
        ``recovered``, ``stop_reason``, ``undecodable`` (count and first problem), ``end``
        (``kind`` stop / abort / none, ``step``, ``reason``, ``lost_participant``, ``text``)
        and ``metadata`` (the whole record).
    """
    counts: dict[str, int] = {}
    joined: dict[str, str] = {}  # instance id -> participant name (or "refused")
    start: Start | None = None
    controls: list[Control] = []
    last_step = last_solution = None
    bad: list[str] = []
    for i, m in enumerate(log.messages):
        counts[m.topic] = counts.get(m.topic, 0) + 1
        try:
            msg = decode(m.schema_name, m.payload)
        except MessageError as exc:
            bad.append(f"message {i + 1} on {m.topic}: {exc}")
            continue
        last_step = msg.step if last_step is None else max(last_step, msg.step)
        if isinstance(msg, Start) and start is None:
            start = msg
        elif isinstance(msg, Solution):
            last_solution = msg.step
        elif isinstance(msg, Control):
            controls.append(msg)
        elif isinstance(msg, JoinReply):
            joined.setdefault(msg.instance_id, msg.participant if msg.accepted else "refused")
    meta = log.metadata
    log_times = [m.log_time_ns for m in log.messages]
    pub_times = [m.publish_time_ns for m in log.messages]
    try:
        finalized = is_finalized(log.path) and not log.recovered
    except OSError:
        finalized = not log.recovered
    return {
        "file": str(log.path),
        "run_id": meta.get("run_id", ""),
        "railvbi_version": meta.get("railvbi_version", ""),
        "scenario_file": meta.get("scenario_file", ""),
        "scenario_sha256": meta.get("scenario_sha256", ""),
        "overrides": _overrides(log),
        "transport": meta.get("transport", ""),
        "solver": meta.get("solver", ""),
        "participants": list(start.participants) if start is not None else [],
        "n_steps": int(start.n_steps) if start is not None else None,
        "last_step": last_step,
        "last_solution_step": last_solution,
        "messages": len(log.messages),
        "channels": [
            {
                "topic": t,
                "schema": log.topics.get(t, ""),
                "count": counts[t],
                **(
                    {"participant": joined.get(t.rpartition("/")[2], "")}
                    if t.rpartition("/")[0].endswith(("/join", "/join-reply"))
                    else {}
                ),
            }
            for t in sorted(counts, key=_natural)
        ],
        "sim_time_s": [min(log_times) / 1e9, max(log_times) / 1e9] if log_times else None,
        "wall_clock": None
        if not pub_times
        else {
            "start": _iso(min(pub_times)),
            "end": _iso(max(pub_times)),
            "span_s": (max(pub_times) - min(pub_times)) / 1e9,
        },
        "finalized": finalized,
        "recovered": log.recovered,
        "stop_reason": log.stop_reason,
        "undecodable": {"count": len(bad), "first": bad[0] if bad else None},
        "end": _run_end(controls, last_step),
        "metadata": dict(meta),
    }


def format_summary(s: dict[str, Any]) -> str:
    """The summary of :func:`summarize` as text for people."""
    lines = [
        f"{s['file']}: run {s['run_id']} (railvbi {s['railvbi_version'] or '?'}, "
        f"transport {s['transport'] or '?'}, solver {s['solver'] or '?'})",
        f"scenario: {s['scenario_file'] or '?'} (sha256 {s['scenario_sha256'] or '?'})",
        f"overrides: {' '.join(s['overrides']) if s['overrides'] else 'none'}",
        f"participants: {', '.join(s['participants']) or 'none (no Start message)'}",
    ]
    if s["n_steps"] is None:
        steps = "no Start message"
    else:
        steps = f"{s['n_steps']} (Start)"
    steps += f"; last step seen {s['last_step']}" if s["last_step"] is not None else "; no messages"
    if s["last_solution_step"] is not None:
        steps += f"; last solution step {s['last_solution_step']}"
    lines.append(f"steps: {steps}")
    lines.append(f"messages: {s['messages']} on {len(s['channels'])} channels")
    width = max([len(c["schema"]) for c in s["channels"]] + [6])
    lines.append(f"  {'count':>7}  {'schema':<{width}}  topic")
    for c in s["channels"]:
        who = f" ({c['participant'] or 'no reply'})" if "participant" in c else ""
        lines.append(f"  {c['count']:>7}  {c['schema']:<{width}}  {c['topic']}{who}")
    if s["sim_time_s"] is not None:
        lo, hi = s["sim_time_s"]
        lines.append(f"simulated time: {lo:.6g} to {hi:.6g} s (log times)")
        w = s["wall_clock"]
        lines.append(f"wall clock: {w['start']} to {w['end']}, {w['span_s']:.3f} s (publish times)")
    if s["finalized"]:
        lines.append("file: finalized")
    else:
        why = s["stop_reason"] or "the end of the last complete record"
        lines.append(
            f"file: not finalized (no footer or unreadable summary): recovered, reading stopped at {why}"
        )
    if s["undecodable"]["count"]:
        lines.append(
            f"undecodable: {s['undecodable']['count']} messages; first: {s['undecodable']['first']}"
        )
    lines.append(f"ended: {s['end']['text']}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# the scenario and the histories


def rebuild_scenario(log: RunLog):
    """The run's scenario, from the log alone: attachment ``scenario.toml`` + recorded overrides.

    Relative files (an irregularity ``path``) are looked up next to the log file.

    Returns
    -------
    railvbi.scenario.Scenario
        Its ``path`` is the recorded scenario file name.

    Raises
    ------
    ReplayError
        Status 2: no scenario attachment, a scenario that does not validate, or one whose hash
        differs from the recorded ``scenario_sha256``.
    """
    from railvbi.scenario import ScenarioError, apply_overrides, validate

    text = log.attachments.get(SCENARIO_ATTACHMENT)
    if text is None:
        raise ReplayError(
            f"{log.path}: no attachment {SCENARIO_ATTACHMENT!r}: the log cannot reproduce its scenario"
        )
    name = log.metadata.get("scenario_file") or SCENARIO_ATTACHMENT
    try:
        raw = tomllib.loads(text.decode("utf-8"))
        raw = apply_overrides(raw, _overrides(log), name)
        base = log.path.parent
        profile = log.attachments.get(IRREGULARITY_ATTACHMENT)
        irr = raw.get("irregularity")
        if profile is not None and isinstance(irr, dict) and isinstance(irr.get("path"), str):
            base = _materialize(irr["path"], profile)
        sc = validate(raw, name, base)
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ReplayError(
            f"{log.path}: attachment {SCENARIO_ATTACHMENT}: not valid TOML: {exc}"
        ) from None
    except ScenarioError as exc:
        raise ReplayError(f"{log.path}: the scenario in the log: {exc}") from None
    recorded = log.metadata.get("scenario_sha256")
    if recorded and sc.digest() != recorded:
        raise ReplayError(
            f"{log.path}: the scenario rebuilt from the log has sha256 "
            f"{sc.digest()[:12]}…, the run recorded {recorded[:12]}… (different "
            "software version or edited attachment?)"
        )
    return sc


@dataclass
class Histories:
    """The history rows rebuilt from a log (see :func:`rebuild_histories`)."""

    columns: list[str]
    data: np.ndarray  # the complete rows only
    n_steps: int | None  # planned (Start), None without a Start
    participants: list[str]
    complete: bool  # every planned row is there
    problem: str  # why not, "" if complete
    t0_ns: int | None  # publish time that ends the step-0 gather
    t_end_ns: int | None  # publish time that ends the last complete row's gather
    first_ns: int | None  # first publish time of the log


def rebuild_histories(log: RunLog, scenario) -> Histories:
    """Rebuild the history rows exactly as the interface does, from the recorded messages.

    Row 0 is the step-0 ``VehicleData`` (u, a, lam) of every vehicle and the step-0
    ``BridgeData`` (uz, az); row s >= 1 is the ``Solution`` of step s (lam) and the
    ``VehicleData`` / ``BridgeData`` of step s + 1, which carry the state at step s. The first
    message per (channel, step) counts (the interface records no duplicates). Rows are built with
    :func:`railvbi.runner.assemble_row`, so they are bitwise the interface's.

    Parameters
    ----------
    log
        From :func:`open_log`.
    scenario
        From :func:`rebuild_scenario`.

    Returns
    -------
    Histories
        The longest complete prefix of rows; ``complete`` says whether it is all of them.
    """
    from railvbi.runner import assemble_row, fill_wheel_columns, history_columns

    train = scenario.build_train()
    cols = history_columns(train, scenario.monitors, scenario.monitor_components)
    n_comp = len(scenario.monitor_components)
    slices = train.slices
    slots = [k for k, v in enumerate(train.vehicles) if v.model.is_constrained]
    names = [f"vehicle{k}" for k in slots] + ["bridge"]
    dt = scenario.run["dt"]
    start: Start | None = None
    vdata: dict[tuple[int, int], tuple[VehicleData, int]] = {}
    bdata: dict[int, tuple[BridgeData, int]] = {}
    sols: dict[int, Solution] = {}
    for i, m in enumerate(log.messages):
        if m.schema_name not in (
            Start.SCHEMA_NAME,
            VehicleData.SCHEMA_NAME,
            BridgeData.SCHEMA_NAME,
            Solution.SCHEMA_NAME,
        ):
            continue
        msg = _decode(log, i)
        if isinstance(msg, Start):
            start = start or msg
        elif isinstance(msg, VehicleData):
            vdata.setdefault((msg.slot, msg.step), (msg, m.publish_time_ns))
        elif isinstance(msg, BridgeData):
            bdata.setdefault(msg.step, (msg, m.publish_time_ns))
        elif isinstance(msg, Solution):
            sols.setdefault(msg.step, msg)
    first_ns = min((m.publish_time_ns for m in log.messages), default=None)
    empty = np.empty((0, len(cols)))
    if start is None:
        return Histories(cols, empty, None, [], False, "no Start message", None, None, first_ns)
    n_steps = int(start.n_steps)
    if list(start.participants) != names:
        raise ReplayError(
            f"{log.path}: the Start message lists participants "
            f"{', '.join(start.participants)}; the scenario in the log has "
            f"{', '.join(names)}"
        )
    if n_steps != scenario.n_steps(train):
        raise ReplayError(
            f"{log.path}: the Start message says {n_steps} steps; the scenario in "
            f"the log has {scenario.n_steps(train)}"
        )

    def gathered(step: int):
        """Every participant's data of ``step`` and the last publish time, or a missing name."""
        got, last = {}, 0
        for k in slots:
            item = vdata.get((k, step))
            if item is None:
                return None, f"vehicle{k}", 0
            got[f"vehicle{k}"], last = item[0], max(last, item[1])
        item = bdata.get(step)
        if item is None:
            return None, "bridge", 0
        got["bridge"], last = item[0], max(last, item[1])
        return got, "", last

    def row(step: int, got: dict, lam: np.ndarray) -> np.ndarray:
        per_vehicle = []
        for k, s in enumerate(slices):
            if not train.vehicles[k].model.is_constrained:
                per_vehicle.append(None)
            else:
                v = got[f"vehicle{k}"]
                per_vehicle.append((v.u, v.a, lam[s]))
        b = got["bridge"]
        try:
            r = assemble_row(step * dt, b.uz, b.az, train, per_vehicle, n_comp)
        except ValueError as exc:
            r, detail = None, str(exc)
        else:
            detail = f"{r.size} values"
        if r is None or r.size != len(cols):
            raise ReplayError(
                f"{log.path}: the data of step {step} does not fit the scenario in "
                f"the log ({detail}, expected {len(cols)} columns)"
            )
        return r

    rows: list[np.ndarray] = []
    got, missing, t0 = gathered(0)
    if got is None:
        return Histories(
            cols, empty, n_steps, names, False, f"no step-0 data from {missing}", None, None, first_ns
        )
    n_c = train.n_constraints
    lam = np.zeros(n_c)
    for k in slots:
        lam[slices[k]] = got[f"vehicle{k}"].lam
    rows.append(row(0, got, lam))
    t_end, problem = t0, ""
    for step in range(1, n_steps + 1):
        sol = sols.get(step)
        if sol is None:
            problem = f"no Solution of step {step}"
            break
        got, missing, last = gathered(step + 1)
        if got is None:
            problem = f"no data of step {step + 1} from {missing} (the state at step {step})"
            break
        rows.append(row(step, got, np.asarray(sol.lam)))
        t_end = last
    data = fill_wheel_columns(cols, np.vstack(rows), train)
    return Histories(cols, data, n_steps, names, not problem, problem, t0, t_end, first_ns)


def export(log: RunLog, out_dir) -> dict[str, Any]:
    """Write ``histories.csv`` and ``summary.json`` of the recorded run into ``out_dir``.

    ``histories.csv`` is byte-identical to the run's own. ``summary.json`` has the run's keys
    (those of :func:`railvbi.runner.make_summary` plus ``transport``, ``run_id``,
    ``participants``) and ``exported_from`` (the log path). Differences from the run's own
    summary: ``scenario`` is the recorded file name (the log does not keep the path given on
    the command line); ``wall_time_s`` is the publish-time span from the end of the step-0
    gather to the end of the last gather (what the interface times with its own clock);
    ``setup_time_s`` is the span from the first recorded message (a ``Join``) to the end of the
    step-0 gather, which misses the interface's setup before the first ``Join`` arrived;
    ``time_per_step_us`` follows from ``wall_time_s``; ``railvbi_version`` is the recorded one.

    For a run that did not finish, the complete rows are written; ``steps`` is then the number
    of complete steps and ``complete`` (false), ``planned_steps`` and ``incomplete`` (why) are
    added.

    Parameters
    ----------
    log
        From :func:`open_log`.
    out_dir
        Output folder (created); files are written atomically (:func:`railvbi.runner.write_results`).
        The log's own folder is refused when it already holds a ``summary.json`` (the run's
        results would be replaced by approximations).

    Returns
    -------
    dict
        ``out``, ``rows``, ``steps``, ``complete``, ``problem``.

    Raises
    ------
    ReplayError
        Status 2 for bad input (see :func:`rebuild_scenario`); status 1 when nothing at all is
        complete (no file is written then). An incomplete export is *not* an exception: check
        ``complete``.
    """
    from railvbi.runner import RunResult, make_summary, write_results

    out = Path(out_dir)
    if out.resolve() == log.path.resolve().parent and (out / "summary.json").exists():
        raise ReplayError(
            f"{out}: is the log's own folder and holds the run's results; export into another folder"
        )
    sc = rebuild_scenario(log)
    h = rebuild_histories(log, sc)
    if h.data.shape[0] == 0:
        raise ReplayError(f"{log.path}: nothing to export: {h.problem}", status=1)
    steps = h.data.shape[0] - 1
    wall = (h.t_end_ns - h.t0_ns) / 1e9
    setup = (h.t0_ns - h.first_ns) / 1e9
    meta = log.metadata
    summary = make_summary(
        h.columns, h.data, sc, meta.get("solver") or "llm", max(steps, 1), wall, setup
    )
    summary["railvbi_version"] = meta.get("railvbi_version") or summary["railvbi_version"]
    if steps == 0:  # only row 0 is complete: no step to time
        summary.update(steps=0, duration_s=0.0, time_per_step_us=None)
    summary.update(
        transport=meta.get("transport") or "zenoh", run_id=meta["run_id"], participants=h.participants
    )
    if not h.complete:
        summary.update(complete=False, planned_steps=h.n_steps, incomplete=h.problem)
    summary["exported_from"] = str(log.path)
    write_results(out, RunResult(h.columns, h.data, summary))
    return {
        "out": str(out),
        "rows": int(h.data.shape[0]),
        "steps": steps,
        "planned_steps": h.n_steps,
        "complete": h.complete,
        "problem": h.problem,
    }


# ---------------------------------------------------------------------------------------------
# verification


class CaptureRecorder:
    """A recorder for :class:`railvbi.interface.node.InterfaceNode` that keeps every message in memory.

    Attributes
    ----------
    messages : list of (key, payload, step), in the order the interface recorded them
    """

    def __init__(self) -> None:
        self.messages: list[tuple[str, bytes, int]] = []
        self._lock = threading.Lock()

    def record(self, key: str, payload: bytes, step: int) -> None:
        """Keep one message."""
        with self._lock:
            self.messages.append((key, bytes(payload), int(step)))

    def flush(self) -> None:
        """Nothing to do (called once per step)."""


@dataclass
class Divergence:
    """The first recorded message that differs from the re-run."""

    channel: str
    step: int | None
    message_type: str
    field: str
    detail: str
    index: int  # 1-based position of the message in the file

    def text(self) -> str:
        step = "?" if self.step is None else self.step
        return (
            f"first divergence: channel {self.channel}, step {step}, {self.message_type}, "
            f"{self.field}: {self.detail}"
        )


@dataclass
class VerifyResult:
    """Outcome of :func:`verify`."""

    ok: bool
    messages: int  # recorded messages compared and equal (before the divergence, if any)
    channels: int  # recorded channels
    complete: bool  # the log has the whole run (Control STOP, or an ABORT the re-run repeats)
    end: dict[str, Any]
    divergence: Divergence | None = None
    notes: list[str] = field(default_factory=list)
    rerun_failed: str = ""  # the re-run's RunFailed message, if it failed

    def text(self) -> str:
        """The report printed by ``railvbi replay --verify``."""
        if self.divergence is not None:
            lines = [self.divergence.text(), f"({self.messages} messages matched before it)"]
        else:
            lines = [f"verified {self.messages} messages on {self.channels} channels"]
        lines += self.notes
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        """Plain data (for ``--json``)."""
        return dataclasses.asdict(self)


def _bits(x: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", x))[0]


def first_difference(rec: Message, gen: Message, skip=()) -> tuple[str, str] | None:
    """The first field (in schema order, header first) in which two messages differ.

    Floats and arrays of floats are compared bitwise (``-0.0 != 0.0``, a NaN equals the same
    NaN). Returns ``(field, "recorded X, regenerated Y")`` or None if every compared field is
    equal. ``skip`` names fields not compared.
    """
    if type(rec) is not type(gen):
        return "type", f"recorded {type(rec).__name__}, regenerated {type(gen).__name__}"
    for f in dataclasses.fields(type(rec)):
        if f.name in skip:
            continue
        a, b = getattr(rec, f.name), getattr(gen, f.name)
        if isinstance(a, np.ndarray):
            if a.shape != b.shape:
                return f.name, f"recorded {a.size} values, regenerated {b.size}"
            diff = np.flatnonzero(
                np.ascontiguousarray(a).view("<u8") != np.ascontiguousarray(b).view("<u8")
            )
            if diff.size:
                i = int(diff[0])
                return f"{f.name}[{i}]", f"recorded {float(a[i])!r}, regenerated {float(b[i])!r}"
        elif isinstance(a, float):
            if _bits(a) != _bits(b):
                return f.name, f"recorded {a!r}, regenerated {b!r}"
        elif a != b:
            return f.name, f"recorded {a!r}, regenerated {b!r}"
    return None


def _conversations(items) -> tuple[dict[str, tuple[Join, JoinReply]], dict[str, JoinReply]]:
    """From (schema name, topic, payload) triples: participant -> (first Join, first accepted
    JoinReply), and instance id -> first JoinReply. Undecodable ones are left out."""
    joins: dict[str, Join] = {}
    replies: dict[str, JoinReply] = {}
    for schema, _topic, payload in items:
        try:
            if schema == Join.SCHEMA_NAME:
                j = Join.from_bytes(payload)
                joins.setdefault(j.instance_id, j)
            elif schema == JoinReply.SCHEMA_NAME:
                r = JoinReply.from_bytes(payload)
                replies.setdefault(r.instance_id, r)
        except MessageError:
            continue
    conv = {}
    for inst, r in replies.items():
        if r.accepted and inst in joins:
            conv.setdefault(r.participant, (joins[inst], r))
    return conv, replies


_JOIN_SKIP = ("instance_id", "sender")
_REPLY_SKIP = ("instance_id",)


def verify(log: RunLog, *, timeouts=None) -> VerifyResult:
    """Re-run the recorded scenario in this process and compare every recorded message.

    See the module docstring for what is compared how. The re-run is
    :func:`railvbi.distributed.run_in_memory` with the recorded run id.

    Parameters
    ----------
    log
        From :func:`open_log`.
    timeouts
        :class:`railvbi.participant.Timeouts` of the re-run (default that of ``run_in_memory``).

    Returns
    -------
    VerifyResult
        ``ok`` is true when every compared message matched (and, for a complete log, nothing is
        missing on either side).

    Raises
    ------
    ReplayError
        Status 2 for a scenario that cannot be rebuilt; status 1 when the re-run fails with an
        error other than an abort of the protocol.
    """
    from railvbi.distributed import run_in_memory
    from railvbi.participant import RunFailed

    sc = rebuild_scenario(log)
    run_id = log.metadata["run_id"]
    cap = CaptureRecorder()
    kwargs = {} if timeouts is None else {"timeouts": timeouts}
    rerun_failed = ""
    try:
        run_in_memory(sc, run_id=run_id, recorder=cap, **kwargs)
    except RunFailed as exc:
        rerun_failed = str(exc)
    except Exception as exc:
        raise ReplayError(
            f"{log.path}: the re-run failed: {type(exc).__name__}: {exc}", status=1
        ) from None

    from railvbi.messages import schema_name_for_key

    gen_items = [(schema_name_for_key(k), k, p) for k, p, _ in cap.messages]
    gen: dict[str, list[bytes]] = {}
    for schema, key, payload in gen_items:
        if schema in (Join.SCHEMA_NAME, JoinReply.SCHEMA_NAME):
            continue
        seq = gen.setdefault(key, [])
        if schema == Start.SCHEMA_NAME and seq and seq[-1] == payload:
            continue  # a re-sent Start (timing dependent, see the module docstring)
        seq.append(payload)
    gen_conv, _ = _conversations(gen_items)
    rec_conv, rec_replies = _conversations((m.schema_name, m.topic, m.payload) for m in log.messages)

    # how the recorded run ended
    controls = []
    last_step = None
    for m in log.messages:
        try:
            msg = decode(m.schema_name, m.payload)
        except MessageError:
            continue
        last_step = msg.step if last_step is None else max(last_step, msg.step)
        if isinstance(msg, Control):
            controls.append(msg)
    end = _run_end(controls, last_step)
    gen_control = gen.get(f"railvbi/{run_id}/interface/control", [])
    gen_aborted = bool(gen_control) and Control.from_bytes(gen_control[-1]).kind == Control.Kind.ABORT
    if end["kind"] == "stop":
        complete = True
    elif end["kind"] == "abort":
        complete = gen_aborted  # a deterministic failure: the re-run aborts the same way
    else:
        complete = False

    notes: list[str] = []
    cursor: dict[str, int] = {}
    last_payload: dict[str, bytes] = {}
    n_ok = 0
    skipped_refused = skipped_unanswered = 0
    result = VerifyResult(
        False,
        0,
        len(log.topics) or len({m.topic for m in log.messages}),
        complete,
        end,
        rerun_failed=rerun_failed,
    )

    def diverge(i, topic, step, mtype, fld, detail) -> VerifyResult:
        result.divergence = Divergence(topic, step, mtype, fld, detail, i + 1)
        result.messages = n_ok
        result.notes = notes
        return result

    def header_step(m) -> int | None:
        try:
            return decode(m.schema_name, m.payload).step
        except MessageError:
            return None

    for i, m in enumerate(log.messages):
        mtype = m.schema_name.rpartition(".")[2] or "?"
        if m.schema_name in (Join.SCHEMA_NAME, JoinReply.SCHEMA_NAME):
            try:
                msg = decode(m.schema_name, m.payload)
            except MessageError as exc:
                return diverge(
                    i, m.topic, None, mtype, "payload", f"recorded bytes do not decode: {exc}"
                )
            reply = msg if isinstance(msg, JoinReply) else rec_replies.get(msg.instance_id)
            if reply is None:
                skipped_unanswered += 1
                continue
            if not reply.accepted:
                skipped_refused += 1
                continue
            pair = gen_conv.get(reply.participant)
            if pair is None:
                return diverge(
                    i,
                    m.topic,
                    msg.step,
                    mtype,
                    "participant",
                    f"recorded {reply.participant!r}, not a participant of the re-run",
                )
            other, skip = (pair[0], _JOIN_SKIP) if isinstance(msg, Join) else (pair[1], _REPLY_SKIP)
            d = first_difference(msg, other, skip)
            if d is not None:
                return diverge(i, m.topic, msg.step, mtype, *d)
            n_ok += 1
            continue
        if end["kind"] == "abort" and not complete and m.schema_name == Control.SCHEMA_NAME:
            try:
                aborted = Control.from_bytes(m.payload).kind == Control.Kind.ABORT
            except MessageError:
                aborted = False
            if aborted:
                continue  # the re-run did not fail: nothing to compare the ABORT with
        topic = m.topic
        is_start = m.schema_name == Start.SCHEMA_NAME
        if is_start and last_payload.get(topic) == m.payload:
            n_ok += 1  # a re-sent Start, equal to the one already compared
            continue
        k = cursor.get(topic, 0)
        theirs = gen.get(topic, [])
        if k >= len(theirs):
            why = f" (the re-run failed: {rerun_failed})" if rerun_failed else ""
            return diverge(
                i,
                topic,
                header_step(m),
                mtype,
                "message",
                f"recorded message {k + 1} on this channel; the re-run has {len(theirs)}{why}",
            )
        cursor[topic] = k + 1
        last_payload[topic] = m.payload
        if m.payload == theirs[k]:
            n_ok += 1
            continue
        try:
            rec_msg = decode(m.schema_name, m.payload)
        except MessageError as exc:
            return diverge(i, topic, None, mtype, "payload", f"recorded bytes do not decode: {exc}")
        gen_msg = decode(m.schema_name, theirs[k])
        d = first_difference(rec_msg, gen_msg) or (
            "encoding",
            f"the bytes differ ({len(m.payload)} recorded, {len(theirs[k])} "
            "regenerated) but every field is equal",
        )
        return diverge(i, topic, rec_msg.step, mtype, *d)

    if complete:
        # nothing may be missing from the log
        for topic, payloads in gen.items():
            k = cursor.get(topic, 0)
            if k < len(payloads):
                nxt = decode(schema_name_for_key(topic), payloads[k])
                return diverge(
                    len(log.messages),
                    topic,
                    nxt.step,
                    type(nxt).__name__,
                    "message",
                    f"the log has {k} messages on this channel, the re-run {len(payloads)}",
                )
        missing = sorted(set(gen_conv) - set(rec_conv))
        if missing:
            return diverge(
                len(log.messages),
                "join",
                0,
                "Join",
                "participant",
                f"the log has no join of {', '.join(missing)}",
            )
    else:
        regen_last = max(
            (decode(schema_name_for_key(k), p).step for k, p, _ in cap.messages[-1:]), default=0
        )
        how = f"the re-run ended at step {regen_last}"
        if rerun_failed:
            how += f" (it failed too: {rerun_failed})"
        notes.append(f"the log ends early: {end['text']}; only the part it has was compared; {how}")
        if end["kind"] == "abort":
            notes.append("the recorded Control ABORT was not compared (the re-run did not abort)")
    if skipped_refused:
        notes.append(f"{skipped_refused} Join/JoinReply messages of refused processes not compared")
    if skipped_unanswered:
        notes.append(f"{skipped_unanswered} Join messages without a recorded reply not compared")
    if log.metadata.get("railvbi_version") and log.metadata["railvbi_version"] != __version__:
        notes.append(
            f"note: recorded with railvbi {log.metadata['railvbi_version']}, re-run with {__version__}"
        )
    result.ok = True
    result.messages = n_ok
    result.notes = notes
    return result


# ---------------------------------------------------------------------------------------------
# republishing


def map_key(topic: str, prefix: str | None) -> str:
    """The key to republish ``topic`` on: ``railvbi/<run>`` replaced by ``prefix`` (if given)."""
    if not prefix:
        return topic
    m = _PREFIX_RE.match(topic)
    rest = topic[m.end() :] if m else "/" + topic
    return prefix.rstrip("/") + rest


def _check_prefix(prefix: str) -> None:
    p = prefix.strip("/")
    if not p or any(c in prefix for c in "*$?#") or "//" in prefix or prefix != prefix.strip():
        raise ReplayError(
            f"--prefix {prefix!r}: must be a key expression without wildcards, e.g. replay/run1"
        )


def republish(
    log: RunLog,
    *,
    rate: float = 1.0,
    connect=(),
    listen=(),
    mode: str = "peer",
    prefix: str | None = None,
    wait_subscribers: float = 1.0,
    config_file: str | None = None,
) -> dict[str, Any]:
    """Publish the recorded messages on Zenoh at the recorded pace.

    Message i goes out ``(log_time_i - log_time_0) / rate`` seconds after the first (log times
    are simulation times, so ``rate=1`` is real time). One publisher per key, declared once,
    reliable with congestion control BLOCK. Ctrl-C (KeyboardInterrupt) stops publishing; the
    publishers are undeclared and the session is closed in every case.

    Parameters
    ----------
    log
        From :func:`open_log`.
    rate
        Speed-up factor (> 0); ``math.inf``: as fast as possible.
    connect, listen, mode, config_file
        Zenoh session options (:func:`railvbi.zenoh_transport.make_config`; scouting off).
    prefix
        Replaces ``railvbi/<run>`` in every key (None: the recorded keys).
    wait_subscribers
        Seconds to wait, before the first message, until every publisher has a matching
        subscriber (it goes on after that time anyway).

    Returns
    -------
    dict
        ``messages`` (published), ``total``, ``keys``, ``seconds`` (first to last message),
        ``matched`` (every publisher had a subscriber before the first message),
        ``interrupted``.
    """
    import zenoh

    from railvbi.zenoh_transport import TransportError, ZenohTransport, make_config

    if not rate > 0:
        raise ReplayError(f"--rate must be > 0 or max (got {rate})")
    if prefix is not None:
        _check_prefix(prefix)
    try:
        transport = ZenohTransport(make_config(mode, connect, listen, config_file))
    except TransportError as exc:
        raise ReplayError(str(exc)) from None
    pubs: dict[str, Any] = {}
    sent, seconds, matched, interrupted = 0, 0.0, False, False
    try:
        try:
            for m in log.messages:
                if m.topic not in pubs:
                    pubs[m.topic] = transport.session.declare_publisher(
                        map_key(m.topic, prefix), congestion_control=zenoh.CongestionControl.BLOCK
                    )
            deadline = time.monotonic() + max(wait_subscribers, 0.0)
            while True:
                matched = all(_matching(p) for p in pubs.values())
                if matched or time.monotonic() >= deadline:
                    break
                time.sleep(0.01)
            if log.messages:
                lt0 = log.messages[0].log_time_ns
                t0 = time.monotonic()
                for m in log.messages:
                    if math.isfinite(rate):
                        wait = t0 + (m.log_time_ns - lt0) / 1e9 / rate - time.monotonic()
                        if wait > 0:
                            time.sleep(wait)
                    pubs[m.topic].put(m.payload)
                    sent += 1
                seconds = time.monotonic() - t0
        except KeyboardInterrupt:
            interrupted = True
            seconds = time.monotonic() - t0 if sent else 0.0
    finally:
        for p in pubs.values():
            try:
                p.undeclare()
            except Exception:  # the session may be failing; close() below releases the rest
                pass
        transport.close()
    return {
        "messages": sent,
        "total": len(log.messages),
        "keys": len(pubs),
        "seconds": seconds,
        "matched": matched,
        "interrupted": interrupted,
        "rate": rate,
    }


def _matching(pub) -> bool:
    try:
        return bool(pub.matching_status.matching)
    except Exception:  # an older zenoh without matching status: do not wait
        return True


def parse_rate(text: str) -> float:
    """``--rate``: a number > 0, or ``0`` / ``max`` for as fast as possible (``math.inf``)."""
    if text.strip().lower() in ("max", "inf"):
        return math.inf
    try:
        value = float(text)
    except ValueError:
        raise ReplayError(f"--rate {text!r}: expected a number > 0, or 0 or max") from None
    if value == 0:
        return math.inf
    if not value > 0:  # negative or NaN
        raise ReplayError(f"--rate {text!r}: expected a number > 0, or 0 or max")
    return value


# ---------------------------------------------------------------------------------------------
# the command


def run_cli(args, stdout=None, stderr=None) -> int:
    """``railvbi replay``: the options of the ``replay`` subparser in :mod:`railvbi.cli`.

    Without ``--export``, ``--verify`` or ``--republish`` it prints the summary. The actions can
    be combined; they run in that order and the exit status is the worst of them. With
    ``--json`` the summary is printed as a JSON object (that of :func:`summarize`); with
    actions, one JSON object with a key per action (``export``, ``verify``, ``republish``)
    replaces the text on stdout.

    Returns
    -------
    int
        The exit status (module docstring).
    """
    out = stdout or sys.stdout
    err = stderr or sys.stderr
    report: dict[str, Any] = {}
    status = 0

    def say(text: str) -> None:
        if not args.json:
            print(text, file=out, flush=True)

    try:
        republish_opts = [
            o
            for o, v in (
                ("--rate", args.rate),
                ("--connect", args.connect),
                ("--listen", args.listen),
                ("--prefix", args.prefix),
                ("--config", args.config),
            )
            if v
        ]
        if republish_opts and not args.republish:
            verb = "applies" if len(republish_opts) == 1 else "apply"
            raise ReplayError(f"{', '.join(republish_opts)} {verb} only with --republish")
        rate = parse_rate(args.rate) if args.rate is not None else 1.0
        if args.prefix is not None:
            _check_prefix(args.prefix)
        log = open_log(args.log)
        if not (args.export or args.verify or args.republish):
            s = summarize(log)
            report["summary"] = s
            say(format_summary(s))
        if args.export:
            r = export(log, args.export)
            report["export"] = r
            if r["complete"]:
                say(f"exported {r['rows']} rows ({r['steps']} steps) to {r['out']}")
            else:
                status = max(status, 1)
                print(
                    f"railvbi replay: the run did not finish ({r['problem']}): exported the "
                    f"{r['rows']} complete rows ({r['steps']} of {r['planned_steps']} steps) to "
                    f"{r['out']}",
                    file=err,
                    flush=True,
                )
        if args.verify:
            v = verify(log)
            report["verify"] = v.as_dict()
            if v.ok:
                say(v.text())
            else:
                status = max(status, 1)
                if args.json:
                    print(f"railvbi replay: {v.divergence.text()}", file=err, flush=True)
                else:
                    print(v.text(), file=out, flush=True)
        if args.republish:
            # SIGTERM behaves like Ctrl-C, so the session is closed cleanly either way
            on_main = threading.current_thread() is threading.main_thread()
            previous = signal.signal(signal.SIGTERM, signal.default_int_handler) if on_main else None
            try:
                r = republish(
                    log,
                    rate=rate,
                    connect=args.connect or (),
                    listen=args.listen or (),
                    mode=args.mode,
                    prefix=args.prefix,
                    wait_subscribers=args.wait_subscribers,
                    config_file=args.config,
                )
            finally:
                if on_main:
                    signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)
            report["republish"] = {**r, "rate": None if math.isinf(r["rate"]) else r["rate"]}
            pace = "as fast as possible" if math.isinf(rate) else f"rate {rate:g}"
            if r["interrupted"]:
                status = 130
                print(
                    f"railvbi replay: interrupted: republished {r['messages']} of {r['total']} "
                    f"messages in {r['seconds']:.3f} s",
                    file=err,
                    flush=True,
                )
            else:
                note = ""
                if not r["matched"] and args.wait_subscribers > 0:
                    note = f" (not every key had a subscriber within {args.wait_subscribers:g} s)"
                say(
                    f"republished {r['messages']} messages on {r['keys']} keys in "
                    f"{r['seconds']:.3f} s ({pace}){note}"
                )
    except ReplayError as exc:
        prefix = "railvbi: error" if exc.status == 2 else "railvbi replay"
        print(f"{prefix}: {exc}", file=err, flush=True)
        return exc.status
    except KeyboardInterrupt:
        print("railvbi: interrupted", file=err, flush=True)
        return 130
    except BrokenPipeError:  # `railvbi replay ... | head`: stop quietly
        _silence_stdout()
        return status
    if args.json:
        body = report["summary"] if list(report) == ["summary"] else report
        try:
            print(json.dumps(body, indent=2, default=str), file=out, flush=True)
        except BrokenPipeError:
            _silence_stdout()
    return status


def _silence_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null so that the exit does not complain."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
