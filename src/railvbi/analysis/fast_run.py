"""A 2D interaction scenario run by the compiled llm loop (``--engine fast``): the step engine's
set-up (:class:`railvbi.interface.coordinator.Simulation`), the loop of
:mod:`railvbi.fast.interaction`, and the step engine's checks and results contract."""

from __future__ import annotations

import time

import numpy as np

from railvbi.analysis.history import allocate_history, history_columns
from railvbi.analysis.reports import make_summary, modal_reports
from railvbi.analysis.results import RunResult
from railvbi.analysis.run import build_simulation, drop_deck, unchecked
from railvbi.analysis.state_guard import ModelError, StateDiverged, StateGuard, numerics, value_hint
from railvbi.fast import interaction
from railvbi.fast.interaction import LoopTimes, check_applicable, pack_arguments, require_compiled
from railvbi.fast.moving_forces import FastEngineError
from railvbi.scenario.model import is_deck_label


def run(
    sc,
    *,
    compiled: bool | None = None,
    bridge_model=None,
    summary: bool = True,
    guard: bool = True,
):
    """Run ``sc`` (a 2D interaction scenario) with the fast llm engine; returns a
    :class:`railvbi.analysis.results.RunResult` with the columns and rows of ``run_scenario`` (solver
    llm).

    ``compiled``: True needs numba, False runs the loop interpreted, None (default) compiles
    where numba is installed. ``bridge_model``: the scenario's bridge, already built (a sweep
    builds it once). ``summary``: also compute the summary.json content of ``run_scenario``
    (its damping and EN reports cost eigen-solves); otherwise only the run figures.
    ``guard``: the checks of ``run_scenario`` (model errors while building, the
    :class:`~railvbi.analysis.state_guard.StateGuard` bounds on every row) -- a result is always finite.
    Refuses (:class:`FastEngineError`) what :func:`check_applicable` refuses.
    """

    check_applicable(sc)
    if compiled is None:
        compiled = interaction.HAVE_NUMBA
    if compiled and not interaction.HAVE_NUMBA:
        require_compiled()

    def model_error(problem: str) -> Exception:
        return ModelError(
            f"{sc.path}: the models cannot be built from these values: {problem}; {value_hint(sc)}"
        )

    fp = numerics if guard else unchecked
    t_setup = time.perf_counter()
    added = summary and not any(is_deck_label(m.label) for m in sc.monitors)
    run_sc = sc.with_deck() if added else sc  # the deck points: for the EN verdict, not histories
    with fp(model_error):
        train = sc.build_train()
        n_steps = sc.n_steps(train)
        model = bridge_model if bridge_model is not None else sc.build_bridge()
        sim = build_simulation(run_sc, train, n_steps, model)
        static = sim.initialize()
        modal = modal_reports(sc, model) if summary else None  # refused here, not after the run
        cols = history_columns(train, run_sc.monitors, sc.monitor_components)
        data = allocate_history(n_steps + 1, len(cols))
        t_tables = time.perf_counter()
        args = pack_arguments(sim, train, n_steps, data, static)
        _check_layout(cols, train, [m.label for m in run_sc.monitors])
    t_jit = time.perf_counter()
    if compiled:
        interaction.load_compiled(args)
    t_loop = time.perf_counter()
    loop = interaction.llm_loop_compiled if compiled else interaction.llm_loop
    failed = int(loop(*args))
    wall = time.perf_counter() - t_loop
    if failed:
        raise StateDiverged(
            f"{sc.path}: step {failed}: a matrix that should be positive definite is not (the "
            "interface system); likely cause: values out of the range the models are meant for",
            failed,
        )
    if guard:
        StateGuard(sc, cols, static).check_rows(0, data)
    times = LoopTimes(t_tables - t_setup, t_jit - t_tables, t_loop - t_jit, wall)
    if summary:
        info = make_summary(cols, data, run_sc, "llm", n_steps, wall, t_loop - t_setup, modal=modal)
        if added:
            cols, data = drop_deck(cols, data)
    else:
        max_abs = np.max(np.abs(data), axis=0)
        info = {
            "steps": n_steps,
            "dt": sc.run["dt"],
            "solver": "llm",
            "wall_time_s": wall,
            "setup_time_s": t_loop - t_setup,
            "max_abs": {c: float(x) for c, x in zip(cols, max_abs, strict=True) if c != "t"},
        }
    info["engine"] = "fast"
    info["compiled"] = bool(compiled)
    info["time_per_step_us"] = wall / n_steps * 1e6
    return RunResult(cols, data, info, {"simulation": sim, "times": times})


def _check_layout(cols: list[str], train, labels: list[str]) -> None:
    """Refuse (FastEngineError) histories whose columns are not the ones the loop writes, in its
    order (t; per monitor u, a; per vehicle per DOF u, a, then its contact forces): a column
    added to ``history_columns`` is refused by name, never left unwritten."""
    names = ["t"]
    for label in labels:
        names += [f"bridge.uz@{label}", f"bridge.az@{label}"]
    for k, tv in enumerate(train.vehicles):
        m = tv.model
        for dof in m.dof_names:
            names += [f"vehicle{k}.{dof}.u", f"vehicle{k}.{dof}.a"]
        names += [f"vehicle{k}.contact{j}.force" for j in range(m.n_contacts)]
    if names != list(cols):
        bad = next(
            (c for c, n in zip(cols, names, strict=False) if c != n),
            cols[len(names)] if len(cols) > len(names) else names[len(cols)],
        )
        raise FastEngineError(
            f"history column {bad!r}: the fast engine does not write it (use --engine step)"
        )
