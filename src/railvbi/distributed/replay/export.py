"""Rebuild a run's scenario, histories.csv and summary.json from its log alone."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from railvbi.distributed.messages import (
    BridgeData,
    Dropped,
    MessageError,
    Solution,
    Start,
    VehicleData,
)
from railvbi.distributed.recording.reader import RunLog
from railvbi.distributed.replay.log import (
    IRREGULARITY_ATTACHMENT,
    SCENARIO_ATTACHMENT,
    ReplayError,
    decode_message,
    log_overrides,
    materialize,
)
from railvbi.scenario import toml_text

# the scenario and the histories


def rebuild_scenario(log: RunLog):
    """The run's scenario, from the log alone: attachment ``scenario.toml`` + recorded overrides.

    Relative files (an irregularity ``path``) are looked up next to the log file.

    Returns
    -------
    railvbi.scenario.model.Scenario
        Its ``path`` is the recorded scenario file name.

    Raises
    ------
    ReplayError
        Status 2: no scenario attachment, a scenario that does not validate, or one whose hash
        differs from the recorded ``scenario_sha256``.
    """
    from railvbi.scenario.load import apply_overrides, validate
    from railvbi.scenario.schema import ScenarioError

    text = log.attachments.get(SCENARIO_ATTACHMENT)
    if text is None:
        raise ReplayError(
            f"{log.path}: no attachment {SCENARIO_ATTACHMENT!r}: the log cannot reproduce its scenario"
        )
    name = log.metadata.get("scenario_file") or SCENARIO_ATTACHMENT
    try:
        raw = toml_text.loads(text.decode("utf-8"))
        raw = apply_overrides(raw, log_overrides(log), name)
        base = log.path.parent
        profile = log.attachments.get(IRREGULARITY_ATTACHMENT)
        irr = raw.get("irregularity")
        if profile is not None and isinstance(irr, dict) and isinstance(irr.get("path"), str):
            base = materialize(irr["path"], profile)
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
    ``BridgeData`` (uz, az; uy, ay on 3D bridges); row s >= 1 is the ``Solution`` of step s
    (lam) and the ``VehicleData`` / ``BridgeData`` of step s + 1, which carry the state at step
    s. The first message per (channel, step) counts (the interface records no duplicates). Rows
    are built with
    :func:`railvbi.analysis.history.assemble_row`, so they are bitwise the interface's.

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
    from railvbi.analysis.history import (
        add_contact_columns,
        add_linear_creep_columns,
        add_wheel_creep_columns,
        assemble_row,
        fill_wheel_columns,
        history_columns,
    )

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
        msg = decode_message(log, i)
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
        got: dict[str, Any] = {}
        last = 0
        for k in slots:
            item = vdata.get((k, step))
            if item is None:
                return None, f"vehicle{k}", 0
            got[f"vehicle{k}"], last = item[0], max(last, item[1])
        bitem = bdata.get(step)
        if bitem is None:
            return None, "bridge", 0
        got["bridge"], last = bitem[0], max(last, bitem[1])
        return got, "", last

    def row(step: int, got: dict, lam: np.ndarray) -> np.ndarray:
        per_vehicle: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = []
        for k, s in enumerate(slices):
            if not train.vehicles[k].model.is_constrained:
                per_vehicle.append(None)
            else:
                v = got[f"vehicle{k}"]
                per_vehicle.append((v.u, v.a, lam[s]))
        b = got["bridge"]
        uz, az = b.uz, b.az
        if n_comp > 1:  # the interface's block layout: z, then y
            uz, az = np.concatenate([uz, b.uy]), np.concatenate([az, b.ay])
        try:
            r: np.ndarray | None = assemble_row(step * dt, uz, az, train, per_vehicle, n_comp)
        except ValueError as exc:
            r, detail = None, str(exc)
        else:
            detail = f"{len(cols) if r is None else r.size} values"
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
    creep, blocks, TX = _creep_history(train, slices, slots, got, n_c)
    if blocks is not None and creep is not None:  # the interface's plan of the same blocks
        from railvbi.interface.contact import CreepStep, creep_plan, creepages

        plan = creep_plan(creep, *blocks)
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
        if blocks is not None and creep is not None:  # the creepages as the interface made them
            xi_free = np.zeros(creep.n_unknowns)
            for k in slots:
                ts = creep.slices[k]
                item = vdata.get((k, step))
                if ts is not None and item is not None:
                    xi_free[ts] = item[0].xi
            T = np.asarray(sol.creep)
            cs = CreepStep(blocks[0], blocks[1], blocks[2], xi_free, T, plan=plan)
            TX.append(np.concatenate([T, creepages(cs, np.asarray(sol.lam, float), T)]))
        t_end = last
    data = fill_wheel_columns(cols, np.vstack(rows), train)
    cols, data = add_contact_columns(cols, data, train, scenario.contact)
    if creep is not None:
        cols, data = add_wheel_creep_columns(cols, data, train, creep, np.vstack(TX))
    cols, data = add_linear_creep_columns(cols, data, train, scenario)
    return Histories(cols, data, n_steps, names, not problem, problem, t0, t_end, first_ns)


def _creep_history(train, slices, slots, got: dict, n_c: int):
    """Saturating creep (docs/formulation.md §14.5): the run's creep interface, the vehicles'
    creep blocks (F_VT, X_lam, X_T) from their step-0 data, assembled as the interface assembles
    them, and the list of creep rows (T, xi) started with the initial creep forces; (None, None,
    []) without saturating creep."""
    from railvbi.interface.contact import build_creep_interface

    creep = build_creep_interface(train)
    if creep is None:
        return None, None, []
    n_T = creep.n_unknowns
    F_VT, X_lam, X_T = np.zeros((n_c, n_T)), np.zeros((n_T, n_c)), np.zeros((n_T, n_T))
    T0 = np.zeros(n_T)
    for k in slots:
        ts = creep.slices[k]
        if ts is None:
            continue
        nc, nt = slices[k].stop - slices[k].start, ts.stop - ts.start
        parts = np.split(got[f"vehicle{k}"].creep_flexibility, np.cumsum([nc * nt, nt * nc, nt * nt]))
        F_VT[slices[k], ts] = parts[0].reshape(nc, nt)
        X_lam[ts, slices[k]] = parts[1].reshape(nt, nc)
        X_T[ts, ts] = parts[2].reshape(nt, nt)
        T0[ts] = parts[3]
    return creep, (F_VT, X_lam, X_T), [np.concatenate([T0, np.zeros(n_T)])]


def dropped_counts(log: RunLog) -> dict[str, int]:
    """Dropped messages per kind, from the log's ``Dropped`` records (what the run's
    summary.json calls ``dropped``)."""
    counts: dict[str, int] = {}
    for m in log.messages:
        if m.schema_name == Dropped.SCHEMA_NAME:
            try:
                d = Dropped.from_bytes(m.payload)
            except MessageError:
                continue
            counts[d.kind] = counts.get(d.kind, 0) + int(d.count)
    return dict(sorted(counts.items()))


def export(log: RunLog, out_dir) -> dict[str, Any]:
    """Write ``histories.csv`` and ``summary.json`` of the recorded run into ``out_dir``.

    ``histories.csv`` is byte-identical to the run's own. ``summary.json`` has the run's keys
    (those of :func:`railvbi.analysis.reports.make_summary` plus ``transport``, ``run_id``,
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
        Output folder (created); files are written atomically
        (:func:`railvbi.analysis.results.write_results`).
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
    from railvbi.analysis.reports import make_summary
    from railvbi.analysis.results import RunResult, write_results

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
    assert h.t0_ns is not None and h.t_end_ns is not None and h.first_ns is not None  # rows exist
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
        transport=meta.get("transport") or "zenoh",
        run_id=meta["run_id"],
        participants=h.participants,
        dropped=dropped_counts(log),
    )
    if not h.complete:
        summary.update(complete=False, planned_steps=h.n_steps, incomplete=h.problem)
    summary["exported_from"] = str(log.path)
    write_results(out, RunResult(h.columns, h.data, summary), keep=("run.mcap",))
    return {
        "out": str(out),
        "rows": int(h.data.shape[0]),
        "steps": steps,
        "planned_steps": h.n_steps,
        "complete": h.complete,
        "problem": h.problem,
    }
