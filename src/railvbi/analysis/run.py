"""Run a scenario in one process and write its output folder (histories.csv, summary.json).

Results contract (docs/guide/results.md):

- ``histories.csv``: column ``t`` [s]; ``bridge.uz@X`` [m] and ``bridge.az@X`` [m/s^2] for each monitor
  (upward positive); ``vehicle<k>.<dof>.u`` / ``.a`` for each vehicle DOF; and
  ``vehicle<k>.contact<j>.force`` [N], the total wheel-rail force, compression positive.
  One row per step, starting with the initial state at t = 0.
- ``summary.json``: ``steps``, ``dt``, ``solver``, ``wall_time_s``, ``max_abs`` (every column but t)
  and run diagnostics."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable

import numpy as np

from railvbi.analysis.checkpoint import Options as CheckpointOptions
from railvbi.analysis.history import (
    HistoryRecorder,
    add_contact_columns,
    add_linear_creep_columns,
    add_wheel_creep_columns,
    allocate_history,
    fill_wheel_columns,
    history_columns,
)
from railvbi.analysis.reports import make_summary, modal_reports
from railvbi.analysis.results import RunResult
from railvbi.errors import InputError
from railvbi.interface.coordinator import Simulation
from railvbi.scenario.model import Scenario, is_deck_label


@contextlib.contextmanager
def unchecked(make_error):
    """No floating-point checks (``run_scenario(guard=False)``)."""
    yield


def make_stepper(sim: Simulation, solver: str, sc: Scenario):
    """The per-step function of ``solver`` (llm, coupled or iterative) and its object."""
    if solver == "llm":
        return sim.step_llm, None
    from railvbi.interface.baselines import (  # only when used
        CompliantCoupledSolver,
        CoupledSolver,
        IterativeSolver,
    )

    obj: CoupledSolver | IterativeSolver
    if solver == "coupled":
        coupled = CompliantCoupledSolver(sim) if sim.law is not None else CoupledSolver(sim)
        return coupled.step, coupled
    if sim.law is not None and sim.law.creep is not None:
        raise InputError(
            f"{sc.path}: contact.saturation: {sim.law.creep.saturation!r} is not available with "
            'the iterative solver (use llm or coupled, or saturation = "none")'
        )
    if sim.law is not None:
        raise InputError(
            f"{sc.path}: contact.vertical: {sim.law.name!r} is not available with the iterative "
            "solver (use llm or coupled)"
        )
    obj = IterativeSolver(sim, sc.run["tolerance"], sc.run["max_iterations"])
    return obj.step, obj


def run_scenario(
    sc: Scenario,
    solver: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    guard: bool = True,
    checkpoints: CheckpointOptions | None = None,
) -> RunResult:
    """Run ``sc`` in one process with ``solver`` (default: the scenario's ``run.solver``).

    With ``guard`` (the default) floating-point faults raise typed errors
    (:func:`railvbi.analysis.state_guard.numerics`: :class:`~railvbi.analysis.state_guard.ModelError`
    while the models are
    built, exit 2; :class:`~railvbi.analysis.state_guard.StateDiverged` while stepping, exit 1) and
    every row is checked by a :class:`~railvbi.analysis.state_guard.StateGuard`, so a result is always
    finite.
    ``guard=False`` runs unchecked (to study an instability, say).

    ``checkpoints`` (:class:`railvbi.analysis.checkpoint.Options`): write checkpoints into its
    folder by ``run.checkpoint_every`` / ``run.checkpoint_seconds``, or resume from the last one
    there; the histories and the summary (timings aside) are those of an uninterrupted run, bit
    for bit.
    """
    from railvbi.analysis.state_guard import StateDiverged, StateGuard, numerics

    refuse_external(sc)
    solver = solver or sc.solver
    step = 0
    added = not any(is_deck_label(m.label) for m in sc.monitors)
    run_sc = sc.with_deck() if added else sc  # the deck points: for the EN verdict, not histories
    model_error = model_error_of(sc)

    def step_error(problem: str) -> Exception:
        return StateDiverged(f"{sc.path}: step {step}: {problem}; likely cause: {likely()}", step)

    def likely() -> str:
        from railvbi.analysis.state_guard import likely_cause

        return likely_cause(sc)

    fp = numerics if guard else unchecked
    with fp(model_error):
        train = sc.build_train()
        n_steps = sc.n_steps(train)
        t_setup = time.perf_counter()
        groups = (len(sc.monitors), len(run_sc.monitors) - len(sc.monitors)) if added else None
        sim = build_simulation(run_sc, train, n_steps, monitor_groups=groups)
        static = sim.initialize()
        modal = modal_reports(sc, sim.bridge.model)  # a bridge without modes: refused here
        stepper, obj = make_stepper(sim, solver, sc)
        cols = history_columns(train, run_sc.monitors, sc.monitor_components)
        data = allocate_history(n_steps + 1, len(cols))
        history = HistoryRecorder(sim, data, StateGuard.BLOCK)
        history.record(0)
        history.flush()
        TX = sim.creep_history  # saturating creep: T and xi per step
        if sim.n_T:
            sim.record_creep(0)
        first = 1
        if checkpoints is not None:
            first = checkpoints.start(sc, solver, n_steps, sim, obj, data)
    writer = checkpoints.writer if checkpoints is not None else None
    state_guard = StateGuard(sc, cols, static) if guard else None
    if state_guard is not None:
        state_guard.check(0, data[0])
    setup_s = time.perf_counter() - t_setup
    t0, c0 = time.perf_counter(), time.thread_time()
    written = first  # rows 0 .. written-1 are in data and have passed the state guard
    trap = checkpoints.signals() if checkpoints is not None else contextlib.nullcontext()
    with fp(step_error), trap:
        for step in range(first, n_steps + 1):
            stepper(step)
            history.record(step)  # kept; written into data by history.flush()
            if sim.n_T:
                sim.record_creep(step)
            save = writer is not None and writer.due(step)
            stop = checkpoints is not None and bool(checkpoints.interrupted)
            if save or stop or step - written + 1 >= StateGuard.BLOCK or step == n_steps:
                history.flush()  # a block of rows, a checkpoint's rows, the last rows
                if state_guard is not None:
                    state_guard.check_rows(written, data[written : step + 1])
                written = step + 1
            if save and checkpoints is not None and writer is not None:
                writer.save(step, checkpoints.parts(sim, obj), data)
            if stop and checkpoints is not None:
                checkpoints.take_interrupt(step, sim, obj, data)
            if progress is not None:
                progress(step, n_steps)
        wall = time.perf_counter() - t0
        loop_cpu = time.thread_time() - c0
        fill_wheel_columns(cols, data, train)
        cols, data = add_contact_columns(cols, data, train, sc.contact)
        cols, data = add_wheel_creep_columns(cols, data, train, sim.creep, TX)
        cols, data = add_linear_creep_columns(cols, data, train, sc)
    summary = make_summary(cols, data, run_sc, solver, n_steps, wall, setup_s, modal=modal)
    if added:
        cols, data = drop_deck(cols, data)
    if solver == "iterative":
        it = np.array(obj.iterations)
        summary["iterations"] = {
            "mean": float(it.mean()),
            "max": int(it.max()),
            "min": int(it.min()),
            "total": int(it.sum()),
        }
    if solver == "coupled":
        summary["factorizations"] = obj.n_factorizations
    # the time loop's CPU time of this thread [s] (benchmarks: steadier than wall time on a
    # loaded machine), not in the summary
    return RunResult(cols, data, summary, {"simulation": sim, "loop_cpu_s": loop_cpu})


def drop_deck(cols: list[str], data):
    """The columns and rows without the deck points' (``bridge.*@deck:<x>``)."""
    keep = [i for i, c in enumerate(cols) if "@deck:" not in c]
    return [cols[i] for i in keep], data[:, keep]


def build_simulation(
    sc: Scenario, train, n_steps: int, bridge_model=None, monitor_groups=None
) -> Simulation:
    """The in-process :class:`Simulation` of ``sc`` for ``train`` (``sc.build_train()``) over
    ``n_steps`` steps: its bridge (``bridge_model`` if already built), track, monitors and
    contact law. ``monitor_groups``: sizes of consecutive groups of ``sc.monitors`` computed apart
    (``run_scenario``: the scenario's own monitors, as a distributed bridge has them, and the
    deck points it adds; ``BridgeSolver``)."""
    return Simulation(
        train,
        bridge_model if bridge_model is not None else sc.build_bridge(),
        sc.integrator_params,
        sc.run["speed"],
        sc.build_track(),
        [m.x for m in sc.monitors],
        n_steps,
        sc.contact,
        monitor_groups,
    )


def model_error_of(sc: Scenario):
    """The error for :func:`railvbi.analysis.state_guard.numerics` while the models of ``sc`` are built
    (a
    :class:`~railvbi.analysis.state_guard.ModelError`, exit 2, naming the value to check)."""

    def model_error(problem: str) -> Exception:
        from railvbi.analysis.state_guard import ModelError, value_hint

        return ModelError(
            f"{sc.path}: the models cannot be built from these values: {problem}; {value_hint(sc)}"
        )

    return model_error


def refuse_external(sc: Scenario, what: str = "an in-process run") -> None:
    """InputError if ``sc`` has an external vehicle (``kind = "external"``): only a distributed
    run, where that vehicle is a process of its own, can run it."""
    if sc.external_slots:
        k = sc.external_slots[0]
        raise InputError(
            f'{sc.path}: vehicle {k} is external (kind = "external"), which {what} cannot '
            "integrate: run it distributed (railvbi run --transport zenoh starts the rest and "
            "waits for it; docs/protocol.md)"
        )


def stand_in_train(sc: Scenario):
    """``sc.build_train()`` with each external vehicle replaced by moving forces of its static
    loads at its contacts: what can be built and checked here of a run with external vehicles
    (the bridge, the rail under every contact)."""
    from railvbi.vehicle.models import VehicleModel
    from railvbi.vehicle.train import Train, TrainVehicle

    train = sc.build_train()
    out = []
    for tv in train.vehicles:
        m = tv.model
        if m.kind == "external":
            z = np.zeros((0, 0))
            n = m.n_contacts
            m = VehicleModel(
                "moving_force", (), z, z, z, np.zeros(0), np.zeros((0, n)), m.contact_offsets,
                m.static_contact_forces,
            )  # fmt: skip
        out.append(TrainVehicle(m, tv.position))
    return Train(tuple(out))


def check_models(sc: Scenario) -> None:
    """Build what :func:`run_scenario` builds before its first step (the train, the bridge and its
    solver, the rail under the contacts, the bridge's modes), under the same checks: raises
    :class:`~railvbi.analysis.state_guard.ModelError` for values the models cannot be built from. A
    distributed run does this once, before any of its processes starts."""
    from railvbi.analysis.state_guard import numerics

    with numerics(model_error_of(sc)):
        train = stand_in_train(sc) if sc.external_slots else sc.build_train()
        sim = build_simulation(sc, train, sc.n_steps(train))
        sim.initialize()
        modal_reports(sc, sim.bridge.model)
