"""Running a sweep: the checks before any analysis, the analyses (in this process, a pool or Dask),
the resume log, and the table at the end."""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from railvbi.errors import InputError, RunError
from railvbi.scenario.load import apply_overrides, read_raw, validate
from railvbi.scenario.model import Scenario
from railvbi.standards import en1991
from railvbi.sweeps.engines import ENGINES, fast_applicable
from railvbi.sweeps.envelopes import (
    STATIC_STEP,
    bridge_frequencies,
    envelope,
    resonances,
    static_envelope,
    sweep_warnings,
)
from railvbi.sweeps.grid import (
    KMH,
    Analysis,
    Context,
    SweepError,
    analysis_scenario,
    definition,
    speed_label,
)
from railvbi.sweeps.output import table_columns, write_atomic, write_table


def run_analysis(ctx: Context, analysis: Analysis) -> dict:
    """Run one analysis with the context's engine; returns {"key", "row", "wall_s"}."""
    t0 = time.perf_counter()
    sc = analysis_scenario(ctx, analysis).with_deck()  # the envelope is deck-wide
    label = f"{analysis.train}@{speed_label(analysis.speed_kmh)}kmh"
    resumed = None
    if ctx.checkpoints is not None and ctx.engine == "step":
        response, resumed, cps = _checkpointed(sc, Path(ctx.checkpoints) / label)
    else:
        response, cps = ENGINES[ctx.engine](sc), None
    row = envelope(ctx, analysis, sc, response)
    row["dt"] = sc.run["dt"]
    if ctx.histories is not None and response.result is not None:
        from railvbi.analysis.results import without_deck, write_results

        write_results(Path(ctx.histories) / label, without_deck(response.result))
    if cps is not None:  # the analysis is done (the parent logs it): its checkpoints go
        cps.finish()
        with contextlib.suppress(OSError):
            cps.out_dir.rmdir()
            cps.out_dir.parent.rmdir()  # (when no other analysis has checkpoints)
    rec = {"key": analysis.key, "row": row, "wall_s": time.perf_counter() - t0}
    if resumed is not None:
        rec["resumed_from_step"] = resumed
    return rec


def _checkpointed(sc: Scenario, folder: Path):
    """The step engine on ``sc`` with checkpoints in ``folder`` (the scenario's policy), resumed
    from the last one there if there is one. A checkpoint that cannot be resumed (another version,
    a damaged file) is not an error here: the analysis is computed from step 0 and replaces it.
    Returns (response, the step resumed from or None, the checkpoint options)."""
    from railvbi.analysis.checkpoint import CheckpointError, Options, step_folders
    from railvbi.sweeps.engines import step_engine

    if step_folders(folder):
        cps = Options(folder, resume=True)
        try:
            return step_engine(sc, checkpoints=cps), cps.resumed_from, cps
        except CheckpointError:
            pass
    cps = Options(folder)
    return step_engine(sc, checkpoints=cps), None, cps


@dataclass
class SweepResult:
    """A finished sweep: the rows in sweep order and the sweep-wide data (``envelopes.json``).

    ``rows``: one dict per analysis (the columns of envelopes.csv); ``column(name)`` one of them
    over the rows as a numpy array; ``meta``: frequencies, cut-off, limits, resonance speeds and
    warnings; ``out``: the sweep's folder (None for an in-memory sweep of the Python API)."""

    rows: list[dict]
    meta: dict
    out: Path | None
    ran: int = 0
    walls: list[float] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def columns(self) -> list[str]:
        """The table's columns, as envelopes.csv has them."""
        return table_columns(self.rows)

    def column(self, name: str):
        """One column over the rows (numbers as a float array; text as an object array)."""
        import numpy as np

        if name not in self.columns:
            raise KeyError(f"no column {name!r} in the sweep table")
        values = [r.get(name) for r in self.rows]
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            return np.asarray(values, dtype=float)
        return np.asarray(values, dtype=object)


def _read_log(path: Path) -> dict[str, dict]:
    """Finished analyses of ``analyses.jsonl`` by key; a torn last line is cut off the file."""
    done: dict[str, dict] = {}
    if not path.exists():
        return done
    from railvbi.errors import input_file_problem

    problem = input_file_problem(path, 1 << 62)
    if problem is not None:  # (a FIFO blocked the sweep forever)
        raise SweepError(f"{path}: {problem}; use --restart or a new --out folder")
    good = 0
    with path.open("rb") as fh:
        data = fh.read()
    for line in data.split(b"\n"):
        if not line.strip():
            good += len(line) + 1
            continue
        try:
            rec = json.loads(line)
            done[rec["key"]] = rec
        except (ValueError, KeyError):
            break
        good += len(line) + 1
    if good < len(data):
        with path.open("r+b") as fh:
            fh.truncate(good)
    return done


FAST_STEP_S = 2e-6  # [s] per step of the fast engine, on the high side (0.65 us measured, 3 modes)


MAX_JOBS_PER_CPU = 4  # --jobs above this many worker processes per CPU are refused


MIN_CROSSING_STEPS = 10  # time steps of one load's crossing of the bridge, at the fastest speed


def check_resolution(sc: Scenario, speeds, cutoff: float) -> None:
    """Refuse a sweep whose analyses cannot give the peaks it tabulates (SweepError): a step
    that samples the deck below twice the EN cut-off (the peaks "up to the cut-off" are not in
    the response), or a crossing of fewer than MIN_CROSSING_STEPS steps at the fastest speed
    (1e300 km/h, a 1e300 s step: zero peaks and an az_check "pass" that mean nothing)."""
    dt, L = sc.run["dt"], sc.bridge_length
    if not dt <= 0.5 / cutoff:
        raise SweepError(
            f"{sc.path}: run.dt = {dt:g} s samples the deck at {1.0 / dt:.4g} Hz, below twice the "
            f"EN cut-off of the deck acceleration ({cutoff:.4g} Hz): the peaks up to the cut-off "
            f"are not in its response; use dt <= {0.5 / cutoff:.3g} s"
        )
    v = max(speeds) * KMH
    steps = L / (v * dt)
    if not steps >= MIN_CROSSING_STEPS:
        raise SweepError(
            f"{sc.path}: at {max(speeds):g} km/h a load crosses the {L:g} m bridge in {steps:.3g} "
            f"steps of {dt:g} s (fewer than {MIN_CROSSING_STEPS}): no peak to take; use dt <= "
            f"{L / (v * MIN_CROSSING_STEPS):.3g} s"
        )


def exact_engine(sc: Scenario, engine: str) -> bool:
    """Whether ``engine`` integrates ``sc`` exactly (the fast engine on moving forces: its time
    step rule is :func:`railvbi.scenario.timestep.time_step_rule` with ``exact``)."""
    return engine == "fast" and all(v["kind"] == "moving_force" for v in sc.vehicles)


def _preflight(ctx0, trains, speeds, engine: str, *, force, strict, warn) -> None:
    """The checks of a run (:func:`railvbi.analysis.checks.preflight`) on each train's slowest and
    fastest analysis; each warning once. The fast engine is checked for plausibility only (the
    work estimate is the step engine's)."""
    from railvbi.analysis.checks import check_integrator, preflight
    from railvbi.analysis.plausibility import Implausible, plausibility
    from railvbi.analysis.work import DEFAULT_LIMITS, WorkRefused, estimate_work

    seen: set[str] = set()

    def once(text: str) -> None:
        if text not in seen:
            seen.add(text)
            if warn is not None:
                warn(text)

    for t in trains:
        for v in sorted({min(speeds), max(speeds)}):
            sc = analysis_scenario(ctx0, Analysis(0, t, v))
            check_integrator(sc, force, once)
            x0 = min(float(tv.contact_x0.min()) for tv in sc.build_train().vehicles)
            if not x0 < sc.bridge_length:  # the run lasts until the last axle has left the bridge
                raise SweepError(
                    f"{sc.path}: analysis {t} refused: every axle starts past the end of the bridge "
                    f"(the rearmost at x = {x0:g} m >= {sc.bridge_length:g} m; train.position): no "
                    "load crosses it, so its peaks and EN check would mean nothing"
                )
            if engine == "fast":
                fast_applicable(sc)
                steps = estimate_work(sc).steps  # the fast engine's time is its steps'
                seconds = steps * FAST_STEP_S
                if not math.isfinite(steps) or (seconds > DEFAULT_LIMITS.max_seconds and not force):
                    what = (
                        f"{steps:.3g} steps, about {seconds / 3600:.3g} h with the fast engine"
                        if math.isfinite(steps)
                        else "the duration is not a finite number of time steps"
                    )
                    raise WorkRefused(
                        f"{sc.path}: analysis {t} at {v:g} km/h refused: {what}"
                        + (" (--force runs it anyway)" if math.isfinite(steps) else "")
                    )
                findings = plausibility(sc, exact_step=exact_engine(sc, engine))
                if strict and findings:
                    raise Implausible(f"{sc.path}: {findings[0]} [--strict]")
                for f in findings:
                    once(f"{sc.path}: {f}")
            else:
                preflight(sc, force=force, strict=strict, warn=once)


def run_sweep(
    scenario_path,
    out,
    trains,
    speeds,
    *,
    overrides=(),
    model: str | None = None,
    jobs: int = 1,
    engine: str = "step",
    histories: bool = False,
    dask: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    analysis_timeout: float = 3600.0,
    report: bool = True,
    force: bool = False,
    strict: bool = False,
    warn: Callable[[str], None] | None = None,
    verify_dt: bool = False,
) -> SweepResult:
    """Run (or resume) the sweep of ``trains`` x ``speeds`` [km/h] on a scenario into ``out``.

    ``jobs`` local processes compute analyses (this one and ``jobs - 1`` workers, started at once
    so that their start-up overlaps the checks; :func:`_run_pool`); ``dask``: a Dask distributed
    scheduler address, or ``"local"`` for a LocalCluster of ``jobs`` worker processes. Every wait for an
    analysis is bounded by ``analysis_timeout`` [s] (RunError past it); with local workers they
    also draw the report's plots (:func:`railvbi.sweeps.report.write_report`). Returns the table.

    First the checks of a run (docs/guide/checks.md) on each train's slowest and fastest analysis:
    plausibility warnings to ``warn`` once each (errors if ``strict``), and an analysis that does
    not fit refused unless ``force`` (:func:`_preflight`). ``verify_dt``: rerun the governing
    analyses at dt / 2 (:func:`verify_time_step`), in envelopes.json ``sweep.verify_dt``.
    """
    pool = None
    forked = False
    cpus = os.cpu_count() or 1
    if dask is None and isinstance(jobs, int) and 1 < jobs <= MAX_JOBS_PER_CPU * cpus:
        from railvbi.sweeps.threads import start_method

        forked = start_method(engine, jobs) == "fork"
        pool = _start_workers(engine, jobs)
        if report:  # the workers' first task, while this process runs the checks
            for _ in range(jobs - 1):
                pool.apply_async(_warm_report)
    try:
        return _run_sweep(
            scenario_path,
            out,
            trains,
            speeds,
            overrides=overrides,
            model=model,
            jobs=jobs,
            engine=engine,
            histories=histories,
            dask=dask,
            progress=progress,
            analysis_timeout=analysis_timeout,
            report=report,
            force=force,
            strict=strict,
            warn=warn,
            verify_dt=verify_dt,
            pool=pool,
            forked=forked,
        )
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()


def _start_workers(engine: str, jobs: int):
    """The ``jobs - 1`` worker processes of a sweep (one BLAS thread each for the fast engine:
    :mod:`railvbi.sweeps.threads`), forked where that is safe, else spawned
    (:func:`railvbi.sweeps.threads.start_method`); they import the engine while the sweep's
    checks run."""
    import multiprocessing as mp

    from railvbi.sweeps.threads import child_threads, start_method

    method = start_method(engine, jobs)
    with child_threads(engine, jobs):
        return mp.get_context(method).Pool(jobs - 1, initializer=_worker_init, initargs=(engine,))


def _run_sweep(
    scenario_path,
    out,
    trains,
    speeds,
    *,
    overrides=(),
    model: str | None = None,
    jobs: int = 1,
    engine: str = "step",
    histories: bool = False,
    dask: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    analysis_timeout: float = 3600.0,
    report: bool = True,
    force: bool = False,
    strict: bool = False,
    warn: Callable[[str], None] | None = None,
    verify_dt: bool = False,
    pool=None,
    forked: bool = False,
) -> SweepResult:
    """:func:`run_sweep` (``pool``: its workers, or None; ``forked``: they were forked)."""
    from railvbi.scenario import trainsets

    out = Path(out)
    trains = tuple(trains)
    if not trains:
        raise SweepError("--trains: at least one train")
    for t in trains:
        if t not in trainsets.presets():
            raise SweepError(
                f"--trains: unknown train {t!r} (expected: {', '.join(trainsets.presets())})"
            )
    if model is not None:  # every train before the first analysis (real ones lack interaction)
        for t in trains:
            try:
                resolved = trainsets.resolve_model(t, model)
            except trainsets.TrainError as exc:
                raise SweepError(f"--model: {exc}") from None
            if resolved not in trainsets.models_of(t):
                raise SweepError(
                    f"--model: train.model: {t} is offered as {' or '.join(trainsets.models_of(t))}"
                    f" (got {model!r})"
                )
    if engine not in ENGINES:
        raise SweepError(f"--engine: unknown engine {engine!r} (expected: {', '.join(ENGINES)})")
    if jobs < 1:
        raise SweepError(f"--jobs: must be >= 1 (got {jobs})")
    cpus = os.cpu_count() or 1
    if dask in (None, "local") and jobs > MAX_JOBS_PER_CPU * cpus:
        raise SweepError(  # each worker imports numpy and scipy: 1000 of them filled the memory
            f"--jobs {jobs}: more worker processes than {MAX_JOBS_PER_CPU} x the {cpus} CPUs of "
            f"this machine only add memory (each imports numpy and scipy); use --jobs {cpus}, or "
            "--dask ADDRESS for a cluster"
        )
    trains = tuple(dict.fromkeys(trains))  # a train or speed given twice is analysed once
    speeds = tuple(dict.fromkeys(speeds))
    if not speeds:
        raise SweepError("--speeds: at least one speed")
    path = Path(scenario_path)
    raw = read_raw(path, overrides)
    if "vehicles" in raw:
        raise SweepError(
            f"{path}: vehicles: a sweep takes its trains from --trains; remove [[vehicles]] "
            "(a [train] table may give position and model)"
        )
    base_raw = apply_overrides(raw, [], str(path))
    base_raw.setdefault("train", {})
    if isinstance(base_raw["train"], dict):
        base_raw["train"] = {**base_raw["train"], "preset": trains[0]}
    base = validate(base_raw, str(path), path.parent)
    base = Scenario(base.path, raw, *_fields_after_raw(base))
    ctx0 = Context(base.raw, base.path, str(base.base_dir), model, (), 0.0, 0.0, {}, engine)
    # every train must build on this scenario (model offered, HSLM-B span): fail before running
    firsts = {t: analysis_scenario(ctx0, Analysis(0, t, speeds[0])) for t in trains}
    kept: list[str] = []  # every warning of the sweep goes to envelopes.json and the report

    def keep(text: str) -> None:
        kept.append(text)
        if warn is not None:
            warn(text)

    _preflight(ctx0, trains, speeds, engine, force=force, strict=strict, warn=keep)
    from railvbi.analysis.state_guard import modes_error, numerics

    with numerics(modes_error(base)):  # the bridge's modes and the static companion: before any analysis
        freqs = bridge_frequencies(base, 3)
        cutoff = en1991.acceleration_cutoff(freqs)
        check_resolution(firsts[trains[0]], speeds, cutoff)
        # the first train's (the others where their analyses run: envelopes.static_of)
        static = {trains[0]: static_envelope(firsts[trains[0]].with_deck())}
        y71 = None  # EN 1991-2 6.4.6.5(3): LM71's static deflection (2D beams), for after the analyses
        if not base.is_3d:
            from railvbi.analysis.en1991_check import lm71_static

            y71 = lm71_static(base)["deflection"]
    track_form = base.bridge.get("track_form", "ballasted")
    limit = en1991.DECK_ACCELERATION_LIMITS[track_form]
    spec = definition(base, overrides, trains, model, speeds, engine)

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    spec_path = out / "sweep.json"
    if spec_path.exists():
        try:
            old = json.loads(spec_path.read_text())
        except ValueError:
            raise SweepError(f"{spec_path}: not a sweep definition (unreadable)") from None
        changed = [k for k in spec if k != "railvbi_version" and old.get(k) != spec[k]]
        if changed:
            raise SweepError(
                f"{out}: holds a different sweep ({', '.join(changed)} differ); "
                "use a new --out folder or --restart"
            )
    else:
        write_atomic(spec_path, json.dumps(spec, indent=2) + "\n")

    analyses = [
        Analysis(i * len(speeds) + j, t, v) for i, t in enumerate(trains) for j, v in enumerate(speeds)
    ]
    log_path = out / "analyses.jsonl"
    done = _read_log(log_path)
    todo = [a for a in analyses if a.key not in done]
    ctx = Context(
        base.raw,
        base.path,
        str(base.base_dir),
        model,
        freqs,
        cutoff,
        limit,
        static,
        engine,
        str(out / "histories") if histories else None,
        # the step engine's checkpoints of long analyses (not on a remote cluster's disks)
        str(out / "checkpoints") if dask in (None, "local") else None,
    )
    walls: list[float] = []
    n_total = len(analyses)
    count = n_total - len(todo)
    if progress is not None:
        progress(count, n_total)
    with log_path.open("a", encoding="utf-8") as log:

        def record(rec: dict) -> None:
            nonlocal count
            log.write(json.dumps(rec, separators=(",", ":")) + "\n")
            log.flush()
            done[rec["key"]] = rec
            walls.append(rec["wall_s"])
            count += 1
            if progress is not None:
                progress(count, n_total)

        if dask is not None:
            _run_dask(ctx, todo, record, dask, jobs, analysis_timeout)
        elif jobs == 1 or len(todo) <= 1:
            for a in todo:
                record(run_analysis(ctx, a))
        else:
            _run_pool(ctx, todo, record, jobs, analysis_timeout, pool, warm_report=report)

    rows = [done[a.key]["row"] for a in analyses]
    res_by_train = {
        t: resonances(
            freqs[0],
            trainsets.composition(t, model, **_b_args(firsts[t])).characteristic_lengths,
            speeds[0],
            speeds[-1],
        )
        for t in trains
    }
    warnings = kept + [w for t in trains for w in sweep_warnings(t, res_by_train[t], speeds)]
    from railvbi.analysis.reports import dt_statement
    from railvbi.standards.criteria import to_json

    criteria = sweep_criteria(rows, limit, track_form)
    if y71 is not None:  # EN 1991-2 6.4.6.5(3): against Phi_2 x LM71 (2D beams)
        from railvbi.analysis.en1991_check import enhancement_criterion
        from railvbi.standards import lm71

        L = float(max(base.bridge["spans"]))
        enh = enhancement_criterion(rows, y71, L, freqs[0], lm71.phi2(L))
        if enh is not None:
            criteria.append(enh)
    from railvbi.standards.criteria import verdict as overall

    meta = {
        **spec,
        "date_utc": _now_utc(),
        "criteria": to_json(criteria),
        "verdict": overall(criteria),
        "inputs": _inputs(base),
        "dt": firsts[trains[0]].run["dt"],  # (the rule's, for the engine and model)
        "dt_rule": dt_statement(firsts[trains[0]], exact=exact_engine(firsts[trains[0]], engine)),
        "deck_envelope": (
            f"every monitor and {len(base.deck_points)} deck points (Scenario.deck_points: at "
            "least 40 intervals per span, at most 0.5 m apart)"
        ),
        "frequencies_hz": list(freqs),
        "acceleration_cutoff_hz": cutoff,
        "filter": en1991.FILTER_STATEMENT,
        "damping": _damping_statement(base),
        "track_form": track_form,
        "deck_acceleration_limit": limit,
        "deck_acceleration_limit_source": (
            "EN 1990 A2.4.4.2.1 (3.5 m/s^2 ballasted, 5 m/s^2 direct fastening)"
        ),
        "comfort_levels": {name: v for name, v in en1991.COMFORT_LEVELS},
        "static_companion": f"static axle loads at positions {STATIC_STEP:g} m apart, same bridge model",
        "resonances": res_by_train,
        "warnings": warnings,
        "monitors": [m.label for m in base.monitors],
    }
    if verify_dt:
        meta["verify_dt"] = verify_time_step(ctx, analyses, rows)
    write_table(out, rows, meta)
    result = SweepResult(rows, meta, out, len(todo), walls)
    if report:
        from railvbi.sweeps.report import drawn_figures, write_report

        drawers = _report_drawers(pool, jobs, len(drawn_figures(rows, meta))) if forked else None
        try:
            write_report(out, rows, meta, pool=pool if drawers is None else drawers)
        finally:
            if drawers not in (None, pool):
                drawers.terminate()
                drawers.join()
    return result


def _report_drawers(pool, jobs: int, n_plots: int):
    """The processes that draw the report's plots besides this one, which draws the first
    (:func:`railvbi.sweeps.report.write_report`), when the sweep's workers were forked: one per
    plot, at most 2 x jobs - 1, so that the plots are drawn all at once. The analyses' pool when
    it has that many workers; otherwise it is ended (and its threads) and as many processes are
    forked from this one, which has drawn before (:func:`_warm_report`): a few milliseconds
    each, against a plot's second or so (with --jobs 2 the one worker drew two of the three
    plots one after the other while this process waited). None (the plots drawn here, one after
    the other) if this process cannot fork safely by then (railvbi.sweeps.threads.start_method)."""
    import multiprocessing as mp

    from railvbi.sweeps.threads import can_fork

    want = min(n_plots, 2 * jobs) - 1
    if pool is None or want <= jobs - 1:
        return pool
    pool.terminate()  # (its work is done: the workers end, then the pool's threads)
    pool.join()
    if not can_fork():
        return None
    return mp.get_context("fork").Pool(want, initializer=_drawer_init)


def governing_analyses(rows: list[dict]) -> list[int]:
    """Rows whose verdict governs: per train the largest deck-wide filtered peak and the one
    nearest the limit (its smallest |margin|), in sweep order."""
    picks: set[int] = set()
    by_train: dict[str, list[int]] = {}
    for i, r in enumerate(rows):
        by_train.setdefault(r["train"], []).append(i)
    for idx in by_train.values():
        picks.add(max(idx, key=lambda i: rows[i]["az_filt_max"]))
        picks.add(min(idx, key=lambda i: abs(rows[i]["az_margin"])))
    return sorted(picks)


def verify_time_step(ctx: Context, analyses, rows: list[dict]) -> dict:
    """Rerun the governing analyses (:func:`governing_analyses`) at half their step and report
    the change of each governing peak (the deck-wide filtered deck acceleration): a verdict is
    dt-sensitive when its peak lies within that change of the limit (|peak - limit| <= |change|)
    or flips at dt / 2."""
    import dataclasses

    cases = []
    for i in governing_analyses(rows):
        row = rows[i]
        raw = apply_overrides(ctx.raw, [f"run.dt={row['dt'] / 2!r}"], ctx.file)
        half = run_analysis(dataclasses.replace(ctx, raw=raw, histories=None), analyses[i])["row"]
        a, b = row["az_filt_max"], half["az_filt_max"]
        change = b - a
        sensitive = abs(a - ctx.limit) <= abs(change) or row["az_check"] != half["az_check"]
        cases.append(
            {
                "train": row["train"],
                "speed_kmh": row["speed_kmh"],
                "dt": row["dt"],
                "az_filt_max": a,
                "az_filt_max_half_dt": b,
                "change": change,
                "relative_change": change / a if a > 0 else 0.0,
                "az_check": row["az_check"],
                "az_check_half_dt": half["az_check"],
                "dt_sensitive": bool(sensitive),
            }
        )
    worst = max((abs(c["relative_change"]) for c in cases), default=0.0)
    return {
        "rule": "governing analyses (per train: the largest peak and the one nearest the limit) "
        "rerun at dt / 2; dt-sensitive: |peak - limit| <= |change at dt / 2|, or the check flips",
        "cases": cases,
        "max_relative_change": worst,
        "dt_sensitive": [f"{c['train']}@{c['speed_kmh']:g}" for c in cases if c["dt_sensitive"]],
    }


def _now_utc() -> str:
    import datetime

    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _inputs(sc: Scenario) -> dict:
    """The bridge's inputs that the report states (span, EI, mass, mesh, track form)."""
    keys = ("kind", "spans", "EI", "mass", "elements_per_span", "modal_modes", "track_form")
    return {k: sc.bridge[k] for k in keys if k in sc.bridge}


def sweep_criteria(rows: list[dict], limit: float, track_form: str) -> list:
    """The criteria of a sweep (standards.criteria): the deck acceleration at its governing
    analysis (the largest deck-wide filtered peak: train, speed, position), and comfort b_v at
    the largest car-body acceleration (not assessed for moving forces)."""
    from railvbi.analysis.verdict import COMFORT_SOURCE, DECK_SOURCE
    from railvbi.standards.criteria import Criterion, not_assessed

    gov = max(rows, key=lambda r: r["az_filt_max"])
    n_fail = sum(r["az_check"] == "fail" for r in rows)
    bodies = [r for r in rows if r.get("carbody_az_max") is not None]
    comfort_title = "peak car-body vertical acceleration b_v (passenger comfort, very good)"
    if bodies:
        worst = max(bodies, key=lambda r: r["carbody_az_max"])
        comfort = Criterion(
            "comfort_bv",
            comfort_title,
            float(worst["carbody_az_max"]),
            en1991.COMFORT_LEVELS[0][1],
            "m/s^2",
            "EN 1990 A2.4.4.3.2",
            COMFORT_SOURCE,
            governing={"train": worst["train"], "speed_kmh": worst["speed_kmh"]},
            reason=f"comfort level reached: {worst['comfort']} (unfiltered)",
        )
    else:
        comfort = not_assessed(
            "comfort_bv",
            comfort_title,
            "m/s^2",
            "EN 1990 A2.4.4.3.2",
            COMFORT_SOURCE,
            "the trains are moving forces (no car body): --model sprung_mass / car2d to assess it",
        )
    return [
        comfort,
        Criterion(
            "deck_acceleration",
            f"peak vertical deck acceleration ({track_form.replace('_', ' ')} track)",
            float(gov["az_filt_max"]),
            limit,
            "m/s^2",
            "EN 1990 A2.4.4.2.1(4)P",
            DECK_SOURCE,
            governing={
                "train": gov["train"],
                "speed_kmh": gov["speed_kmh"],
                "x_m": gov["az_filt_max_x"],
            },
            reason=f"{n_fail} of {len(rows)} analyses fail; EN-filtered, deck-wide maximum",
        ),
    ][::-1]  # the deck acceleration first


def _fields_after_raw(sc: Scenario) -> tuple:
    """The fields of ``sc`` after ``raw`` (to rebuild it with the scenario's own raw table)."""
    return (sc.run, sc.bridge, sc.vehicles, sc.irregularity, sc.monitors, sc.base_dir, (), sc.contact)


def _b_args(sc: Scenario) -> dict:
    """HSLM-B's span as the analysis scenario resolved it (other trains: none)."""
    t = sc.raw.get("train", {})
    if t.get("preset") != "HSLM-B":
        return {}
    if "axles" in t:
        return {"axles": t["axles"], "spacing": t["spacing"]}
    return {"span": t.get("span") or max(sc.bridge.get("spans", [sc.bridge_length]))}


def _damping_statement(sc: Scenario) -> str:
    from railvbi.analysis.reports import damping_report

    return damping_report(sc)["statement"]


def _drawer_init() -> None:
    """A worker leaves Ctrl-C to the parent and ends at SIGTERM (Pool.terminate), whatever
    handlers a forked one inherited (the CLI's SIGTERM handler raises KeyboardInterrupt)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _worker_init(engine: str = "step") -> None:
    """Workers leave Ctrl-C to the parent (which terminates them), reuse the memory they free
    (:func:`railvbi.sweeps.threads.keep_freed_memory`) and import the engine's modules before
    the first task comes."""
    from railvbi.sweeps.threads import keep_freed_memory

    _drawer_init()
    keep_freed_memory()
    if engine == "fast":
        import railvbi.fast  # noqa: F401  (scipy.signal)
    import railvbi.sweeps.envelopes  # noqa: F401


MAX_CHUNK = 16  # fast-engine analyses handed to a worker at a time (a step-engine analysis: 1)


def _warm_report() -> None:
    """Import and warm up the report's drawing (a sweep's workers as their first task, this
    process before its first analyses: they then draw the report's plots,
    :func:`railvbi.sweeps.report.write_report`)."""
    from railvbi.sweeps.report import warm_up

    warm_up()


def _run_pool(
    ctx: Context, todo, record, jobs: int, timeout: float, pool=None, warm_report: bool = False
) -> None:
    """Analyses over ``jobs`` local processes: this one and ``jobs - 1`` workers (forked or spawned),
    each result recorded as it arrives. Work goes out in chunks (fast-engine analyses take
    milliseconds: up to MAX_CHUNK of them travel together, one pickled context a chunk), a new
    chunk to a worker as it finishes one, and this process takes the next chunk itself between
    looking for results, so that the workers' start-up is not waited for and no process idles
    (measured: two workers and a waiting parent were slower than one process on 2 cores).
    ``warm_report``: this process imports the report's drawing before its first share of
    analyses (the workers take more chunks meanwhile: about half a second less at the end of a
    fast sweep); the workers of the caller's ``pool``, which draw the report's other plots, did
    it as their first task (:func:`run_sweep`)."""
    import collections

    jobs = min(jobs, len(todo))  # (no more processes at work than analyses)
    own = pool is None
    if own:
        pool = _start_workers(ctx.engine, jobs)
    size = 1 if ctx.engine != "fast" else max(1, min(MAX_CHUNK, len(todo) // (8 * jobs)))
    warm_parent = warm_report and not own  # this process draws the report's first plot
    queue = collections.deque(todo[i : i + size] for i in range(0, len(todo), size))
    try:
        pending: list = []
        last = time.monotonic()
        while queue or pending:
            while queue and len(pending) < 2 * (jobs - 1):  # one queued behind each running
                pending.append(pool.apply_async(_pool_chunk, (ctx, queue.popleft())))
            done = [p for p in pending if p.ready()]
            for p in done:
                pending.remove(p)
                for rec in p.get():
                    record(rec)
                last = time.monotonic()
            if done:
                continue
            if queue and warm_parent:  # (the report's drawing imported while workers compute)
                _warm_report()
                warm_parent = False
                continue
            if queue:  # this process's share
                for a in queue.pop():  # (from the end: the workers take from the front)
                    record(run_analysis(ctx, a))
                last = time.monotonic()
            elif pending:  # (one worker finishes its chunks in order; several: look often)
                left = max(0.0, last + timeout - time.monotonic())
                pending[0].wait(left if jobs == 2 else min(left, 0.2))
                if not any(p.ready() for p in pending) and time.monotonic() - last > timeout:
                    raise RunError(f"no analysis finished within {timeout:g} s")
    finally:
        if own:
            pool.terminate()
            pool.join()


def _portable_analysis(ctx: Context, analysis: Analysis) -> dict:
    """:func:`run_analysis` in a worker process: its errors cross back to the parent as plain
    RunError / InputError with the same message (subclasses such as StateDiverged take more than
    one constructor argument and cannot be unpickled: the pool's result thread would fail on
    them and the sweep wait until --analysis-timeout)."""
    try:
        return run_analysis(ctx, analysis)
    except RunError as exc:
        raise RunError(str(exc)) from None
    except InputError as exc:
        raise InputError(str(exc)) from None


def _pool_chunk(ctx: Context, analyses) -> list[dict]:
    """:func:`_portable_analysis` of each analysis of a chunk, in order."""
    return [_portable_analysis(ctx, a) for a in analyses]


def _run_dask(ctx: Context, todo, record, address: str, jobs: int, timeout: float) -> None:
    """Analyses on a Dask distributed cluster (``address``, or "local": a LocalCluster of ``jobs``
    worker processes, one thread each); each result recorded as it arrives."""
    try:
        from distributed import Client, LocalCluster, wait
    except ImportError:
        raise SweepError("--dask needs the optional extra: pip install 'railvbi[dask]'") from None
    cluster = None
    try:
        if address == "local":
            cluster = LocalCluster(
                n_workers=min(jobs, max(len(todo), 1)),
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
            client = Client(cluster, timeout=60)
        else:
            try:
                client = Client(address, timeout=30)
            except (OSError, TimeoutError) as exc:
                raise RunError(f"--dask {address}: cannot connect: {exc}") from None
        try:
            pending = {client.submit(_portable_analysis, ctx, a, pure=False) for a in todo}
            while pending:
                finished, pending = wait(pending, timeout=timeout, return_when="FIRST_COMPLETED")
                if not finished:
                    raise RunError(f"no analysis finished within {timeout:g} s")
                for fut in finished:
                    record(fut.result())
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
