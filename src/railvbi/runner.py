"""Run a scenario in one process and write its output folder (histories.csv, summary.json).

Results contract (README "Results"):

- ``histories.csv``: column ``t`` [s]; ``bridge.uz@X`` [m] and ``bridge.az@X`` [m/s^2] for each monitor
  (upward positive); ``vehicle<k>.<dof>.u`` / ``.a`` for each vehicle DOF; and
  ``vehicle<k>.contact<j>.force`` [N], the total wheel-rail force, compression positive.
  One row per step, starting with the initial state at t = 0.
- ``summary.json``: ``steps``, ``dt``, ``solver``, ``wall_time_s``, ``max_abs`` (every column but t)
  and run diagnostics.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np

from railvbi import __version__
from railvbi.errors import InputError, RunError
from railvbi.interface.coordinator import Simulation
from railvbi.scenario import Scenario
from railvbi.train import Train


@dataclass
class RunResult:
    """Histories (one row per step, t = 0 first) and the summary of a finished run."""

    columns: list[str]
    data: np.ndarray
    summary: dict
    extra: dict = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        """One history column by name."""
        return self.data[:, self.columns.index(name)]


WHEEL_COLUMNS = ("P_L", "P_R", "H", "QP_L", "QP_R", "dPP_L", "dPP_R", "Q_L", "Q_R")


def history_columns(train: Train, monitors, components=("z",)) -> list[str]:
    """Column names of histories.csv for ``train`` and ``monitors`` (scenario order).

    Per monitor: ``bridge.u<c>@X`` and ``bridge.a<c>@X`` for each component c (z; and y on 3D
    bridges). Per car3d wheelset i (1 = front): ``vehicle<k>.wheelset<i>.`` + P_L, P_R (wheel
    loads), H (lateral force), QP_L, QP_R (derailment coefficients), dPP_L, dPP_R (unloading),
    Q_L, Q_R (lateral force per wheel).
    """
    cols = ["t"]
    for m in monitors:
        for c in components:
            cols += [f"bridge.u{c}@{m.label}", f"bridge.a{c}@{m.label}"]
    for k, v in enumerate(train.vehicles):
        for dof in v.model.dof_names:
            cols += [f"vehicle{k}.{dof}.u", f"vehicle{k}.{dof}.a"]
        cols += [f"vehicle{k}.contact{j}.force" for j in range(v.model.n_contacts)]
        if v.model.kind == "car3d":
            for i in range(1, 5):
                cols += [f"vehicle{k}.wheelset{i}.{name}" for name in WHEEL_COLUMNS]
    return cols


def history_row(sim: Simulation, step: int) -> np.ndarray:
    """One row of histories for the current state of ``sim`` (order of ``history_columns``)."""
    uz, az = sim.bridge.monitors()
    per_vehicle = [
        None if v is None else (v.u, v.state.a, sim.lam[s])
        for v, s in zip(sim.vehicles, sim.slices, strict=True)
    ]
    return assemble_row(
        step * sim.params.dt, uz, az, sim.train, per_vehicle, len(sim.bridge.model.monitor_components)
    )


def assemble_row(
    t: float, uz, az, train: Train, per_vehicle, n_comp: int = 1, out: np.ndarray | None = None
) -> np.ndarray:
    """A histories row from the bridge monitors and, per vehicle, (u, a, contact forces) or None
    for a moving force (whose contact forces are its loads).

    ``uz``, ``az``: the monitor displacements and accelerations as the bridge gives them, one
    block of all monitors per component (``n_comp`` blocks: z, then y on 3D bridges).
    ``out``: the row to write into (e.g. a row of the histories array), else a new one. The
    values are copied into their columns (no arithmetic), so either way the same bits.
    """
    uz, az = np.asarray(uz, dtype=float), np.asarray(az, dtype=float)
    m = uz.size
    if out is None:
        width = 1 + 2 * m
        for tv, pv in zip(train.vehicles, per_vehicle, strict=True):
            if pv is None:
                width += len(tv.model.loads)
            else:
                width += 2 * len(pv[0]) + len(pv[2])
                if tv.model.kind == "car3d":
                    width += 4 * len(WHEEL_COLUMNS)
        out = np.empty(width)
    out[0] = t
    p = 1 + 2 * m
    block = out[1:p].reshape(m // n_comp if n_comp else 0, n_comp, 2)  # per monitor, component, (u, a)
    block[:, :, 0] = uz.reshape(n_comp, -1).T
    block[:, :, 1] = az.reshape(n_comp, -1).T
    for tv, pv in zip(train.vehicles, per_vehicle, strict=True):
        if pv is None:
            loads = tv.model.loads
            out[p : p + len(loads)] = loads
            p += len(loads)
        else:
            u, a, lam = pv
            n = len(u)
            out[p : p + 2 * n : 2] = u
            out[p + 1 : p + 2 * n : 2] = a
            p += 2 * n
            out[p : p + len(lam)] = lam
            p += len(lam)
            if tv.model.kind == "car3d":  # filled in after the run: fill_wheel_columns
                out[p : p + 4 * len(WHEEL_COLUMNS)] = 0.0
                p += 4 * len(WHEEL_COLUMNS)
    if p != out.size:
        raise ValueError(f"a histories row of {out.size} values for {p} columns")
    return out


class HistoryRecorder:
    """Writes the history rows of an in-process run straight into ``data`` (n_steps + 1, columns),
    the same numbers in the same places as :func:`assemble_row` (which the distributed interface
    and the replay use), with a handful of array writes per step: the moving forces' constant
    loads are written once, every vehicle group's states in one indexed write."""

    def __init__(self, sim: Simulation, data: np.ndarray):
        self.sim, self.data = sim, data
        n_comp = len(sim.bridge.model.monitor_components)
        self.n_comp = n_comp
        n_mon = len(sim.bridge.monitor_rows[0][0]) if sim.bridge.monitor_rows else 0
        p = 1 + 2 * n_mon * n_comp
        first: list[int] = []  # first history column of each vehicle
        for tv in sim.train.vehicles:
            first.append(p)
            m = tv.model
            if not m.is_constrained:
                data[:, p : p + m.n_contacts] = m.loads
                p += m.n_contacts
            else:
                p += 2 * m.n_dof + m.n_contacts + (4 * len(WHEEL_COLUMNS) if m.kind == "car3d" else 0)
                if m.kind == "car3d":
                    data[:, p - 4 * len(WHEEL_COLUMNS) : p] = 0.0
        if p != data.shape[1]:  # pragma: no cover - history_columns and this layout disagree
            raise AssertionError("history layout")
        # monitors: uz, az come as n_comp blocks of all monitors; column of (monitor i, comp c)
        order = np.arange(n_mon * n_comp).reshape(n_comp, n_mon).T.ravel()  # row position -> uz index
        self.mon_u = np.empty(n_mon * n_comp, dtype=int)
        self.mon_u[order] = 1 + 2 * np.arange(n_mon * n_comp)
        self.mon_a = self.mon_u + 1
        self.blocks = []  # groups of consecutive vehicles: strided views of the row
        self.groups = []  # other groups: indexed writes
        lam_cols: list[int] = []
        lam_src: list[int] = []
        for group, ks, c in sim.groups:
            n, nc = group.n_dof, group.model.n_contacts
            if np.array_equal(ks, np.arange(ks[0], ks[0] + ks.size)) and np.array_equal(
                c, np.arange(c[0], c[0] + c.size)
            ):
                stride = (first[ks[1]] - first[ks[0]]) if ks.size > 1 else 2 * n + nc
                self.blocks.append((group, first[ks[0]], stride, n, nc, int(c[0])))
                continue
            base = np.array([first[k] for k in ks])[:, None]
            self.groups.append((group, base + 2 * np.arange(n), base + 2 * np.arange(n) + 1))
            for k in ks:
                s = sim.slices[k]
                start = first[k] + 2 * tv_dof(sim, k)
                lam_cols += range(start, start + s.stop - s.start)
                lam_src += range(s.start, s.stop)
        self.lam_cols, self.lam_src = np.array(lam_cols, dtype=int), np.array(lam_src, dtype=int)

    def record(self, step: int) -> None:
        """Row ``step`` from the current state of the simulation."""
        sim, row = self.sim, self.data[step]
        row[0] = step * sim.params.dt
        uz, az = sim.bridge.monitors()
        row[self.mon_u] = uz
        row[self.mon_a] = az
        lam = sim.lam
        for group, start, stride, n, nc, c0 in self.blocks:
            N = group.count
            block = row[start : start + N * stride].reshape(N, stride)
            block[:, 0 : 2 * n : 2] = group.u
            block[:, 1 : 2 * n : 2] = group.a
            block[:, 2 * n : 2 * n + nc] = lam[c0 : c0 + N * nc].reshape(N, nc)
        for group, cu, ca in self.groups:
            row[cu] = group.u
            row[ca] = group.a
        if self.lam_cols.size:
            row[self.lam_cols] = lam[self.lam_src]


def tv_dof(sim: Simulation, k: int) -> int:
    """DOFs of vehicle k of the simulation's train."""
    return sim.train.vehicles[k].model.n_dof


def fill_wheel_columns(columns, data: np.ndarray, train: Train) -> np.ndarray:
    """Compute the car3d wheel indicator columns (WHEEL_COLUMNS) of ``data`` from its contact
    force columns, for all rows at once (in place; returns ``data``)."""
    from railvbi.vehicle.car3d import Car3dModel, wheel_indicators

    index = {c: i for i, c in enumerate(columns)}
    for k, tv in enumerate(train.vehicles):
        if tv.model.kind != "car3d":
            continue
        m = tv.model
        lam = data[:, [index[f"vehicle{k}.contact{j}.force"] for j in range(m.n_contacts)]]
        u = None
        if getattr(m, "creep", None) is not None:  # Q per wheel needs the lateral offsets
            u = data[:, [index[f"vehicle{k}.{dof}.u"] for dof in m.dof_names]]
        w = wheel_indicators(lam, cast(Car3dModel, m), m.static_contact_forces, u)
        values = (
            w.P_left,
            w.P_right,
            w.H,
            w.Q_over_P_left,
            w.Q_over_P_right,
            w.unloading_left,
            w.unloading_right,
            w.Q_left,
            w.Q_right,
        )
        for i in range(4):
            for name, v in zip(WHEEL_COLUMNS, values, strict=True):
                data[:, index[f"vehicle{k}.wheelset{i + 1}.{name}"]] = v[:, i]
    return data


CONTACT_COLUMNS = ("state", "delta")
SAFETY_LIMITS = {"QP": 0.8, "dPP": 0.6}  # EN 14363 / UIC 518: Q/P <= 0.8, dP/P <= 0.6


def add_contact_columns(columns, data: np.ndarray, train: Train, contact: dict):
    """With compliant vertical contact (``[contact] vertical`` not rigid), the columns
    ``vehicle<k>.contact<j>.state`` (1 in contact, 0 lifted or, bilateral, in tension) and
    ``vehicle<k>.contact<j>.delta`` (total compression of the contact [m]: Hertz plus the track
    layer; 0 while lifted; ``ContactLaw.compression``) of every vertical contact, computed from
    the contact forces after the run and appended after the other columns. Returns (columns,
    data); unchanged for rigid contact."""
    from railvbi.interface.contact import RIGID, build_contact_law

    if contact.get("vertical", "rigid") == "rigid" or not train.n_constraints:
        return columns, data
    static = np.concatenate(
        [tv.model.static_contact_forces for tv in train.vehicles if tv.model.is_constrained]
    )
    law = build_contact_law(contact, train, static)
    if law is None:  # pragma: no cover - rigid returned above
        return columns, data
    index = {c: i for i, c in enumerate(columns)}
    lam = data[:, [index[f"{label}.force"] for label in law.labels]]
    delta = law.compression(lam)
    new_cols, new = [], []
    for j, label in enumerate(law.labels):
        if law.mode[j] == RIGID:
            continue
        new_cols += [f"{label}.state", f"{label}.delta"]
        new += [(lam[:, j] > 0.0).astype(float), delta[:, j]]
    return list(columns) + new_cols, np.column_stack([data, *new])


def contact_summary(cols, data: np.ndarray, sc: Scenario) -> dict:
    """summary.json ``contact``: the contact law and, per vehicle with DOFs, its wheel-force and
    safety indices over the run (README "Wheel-rail contact"): lift-off count (transitions of a
    vertical contact out of contact: lifted, or in tension with a bilateral law) and the time of
    the first, max compression, max/min P, max dP/P and (car3d) max Q/P, with the EN 14363 /
    UIC 518 limits Q/P <= 0.8 and dP/P <= 0.6, their margins (limit - value) and pass/fail.
    Every value is finite; ``first_liftoff_s`` is -1 when no wheel leaves the rail."""
    from railvbi.interface.contact import hertz_constant

    c = sc.contact
    train = sc.build_train()
    index = {name: i for i, name in enumerate(cols)}
    t = data[:, 0]
    out: dict = {"vertical": c["vertical"], "lateral": c["lateral"], "limits": dict(SAFETY_LIMITS)}
    if c["vertical"] != "rigid":
        out["tolerance"] = c["tolerance"]
        out["track_stiffness"] = c["track_stiffness"] or 0.0
    vehicles = {}
    for k, tv in enumerate(train.vehicles):
        m = tv.model
        if not m.is_constrained:
            continue
        vert = [j for j, kind in enumerate(m.kinds) if kind == "z"]
        P = data[:, [index[f"vehicle{k}.contact{j}.force"] for j in vert]]
        P0 = m.static_contact_forces[vert]
        inside = P > 0.0
        leaving = ~inside[1:] & inside[:-1]
        rows = np.flatnonzero(~inside.all(axis=1))
        dPP = (P0 - P) / P0
        v: dict = {
            "wheels_per_contact": 1 if m.kind == "car3d" else 2,
            "liftoff_count": int(leaving.sum()),
            "first_liftoff_s": float(t[rows[0]]) if rows.size else -1.0,
            "P_max": float(P.max()),
            "P_min": float(P.min()),
            "dPP_max": float(dPP.max()),
        }
        if c["vertical"] != "rigid":
            radius = c["wheel_radius"] or getattr(m, "r0", 0.46)
            v["hertz_constant"] = c["hertz_constant"] or hertz_constant(radius, c["rail_head_radius"])
            v["compression_max"] = float(
                data[:, [index[f"vehicle{k}.contact{j}.delta"] for j in vert]].max()
            )
        checks = {"dPP": v["dPP_max"]}
        if m.kind == "car3d":
            qp = [index[f"vehicle{k}.wheelset{i}.{s}"] for i in range(1, 5) for s in ("QP_L", "QP_R")]
            v["QP_max"] = float(data[:, qp].max())
            v["Q_source"] = (
                "rigid lateral contact: each wheel carries half of its wheelset's lateral force"
                if getattr(m, "creep", None) is None
                else "creep: each wheel's creep force plus its normal force's lateral component"
            )
            checks["QP"] = v["QP_max"]
        for name, value in checks.items():
            v[f"{name}_margin"] = SAFETY_LIMITS[name] - value
            v[f"{name}_check"] = "pass" if value <= SAFETY_LIMITS[name] else "fail"
        vehicles[f"vehicle{k}"] = v
    out["vehicles"] = vehicles
    return out


@contextlib.contextmanager
def _unchecked(make_error):
    """No floating-point checks (``run_scenario(guard=False)``)."""
    yield


def _allocate(rows: int, columns: int) -> np.ndarray:
    """The histories array, or RunError if the machine cannot hold it."""
    try:
        return np.empty((rows, columns))
    except (MemoryError, ValueError) as exc:
        raise RunError(
            f"cannot allocate the histories ({rows} rows x {columns} columns, "
            f"{8.0 * rows * columns / 1e9:.3g} GB): {type(exc).__name__}"
        ) from None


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
) -> RunResult:
    """Run ``sc`` in one process with ``solver`` (default: the scenario's ``run.solver``).

    With ``guard`` (the default) floating-point faults raise typed errors
    (:func:`railvbi.checks.numerics`: :class:`~railvbi.checks.ModelError` while the models are
    built, exit 2; :class:`~railvbi.checks.StateDiverged` while stepping, exit 1) and every row
    is checked by a :class:`~railvbi.checks.StateGuard`, so a result is always finite.
    ``guard=False`` runs unchecked (to study an instability, say).
    """
    from railvbi.checks import StateDiverged, StateGuard, numerics

    solver = solver or sc.solver
    step = 0
    model_error = model_error_of(sc)

    def step_error(problem: str) -> Exception:
        return StateDiverged(f"{sc.path}: step {step}: {problem}; likely cause: {likely()}", step)

    def likely() -> str:
        from railvbi.checks import likely_cause

        return likely_cause(sc)

    fp = numerics if guard else _unchecked
    with fp(model_error):
        train = sc.build_train()
        n_steps = sc.n_steps(train)
        t_setup = time.perf_counter()
        sim = build_simulation(sc, train, n_steps)
        static = sim.initialize()
        modal = modal_reports(sc, sim.bridge.model)  # a bridge without modes: refused here
        stepper, obj = make_stepper(sim, solver, sc)
        cols = history_columns(train, sc.monitors, sc.monitor_components)
        data = _allocate(n_steps + 1, len(cols))
        history = HistoryRecorder(sim, data)
        history.record(0)
    state_guard = StateGuard(sc, cols, static) if guard else None
    if state_guard is not None:
        state_guard.check(0, data[0])
    setup_s = time.perf_counter() - t_setup
    t0 = time.perf_counter()
    checked = 1  # rows 0 .. checked-1 have passed the state guard
    with fp(step_error):
        for step in range(1, n_steps + 1):
            stepper(step)
            history.record(step)
            if state_guard is not None and (step - checked + 1 >= StateGuard.BLOCK or step == n_steps):
                state_guard.check_rows(checked, data[checked : step + 1])
                checked = step + 1
            if progress is not None:
                progress(step, n_steps)
        wall = time.perf_counter() - t0
        fill_wheel_columns(cols, data, train)
        cols, data = add_contact_columns(cols, data, train, sc.contact)
    summary = make_summary(cols, data, sc, solver, n_steps, wall, setup_s, modal=modal)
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
    return RunResult(cols, data, summary, {"simulation": sim})


def damping_report(sc: Scenario, model=None) -> dict:
    """summary.json ``damping``: how the bridge is damped (``statement``) and the resulting ratio
    of every mode used: all modes of a modal bridge; for a full 2D beam the modes up to the EN
    1991-2 acceleration cut-off max(30 Hz, 1.5 f1, f3), at least three; for a full 3D frame its
    six lowest modes."""
    from railvbi.scenario import damping_statement

    b = sc.bridge
    if b["kind"] == "frame3d":
        out: dict = {"statement": damping_statement(b)}
        model = model if model is not None else sc.build_bridge()
        zeta = getattr(model, "damping_ratios", None)
        if zeta is not None:
            f = model.omega / (2 * np.pi)
        else:  # full frame: the six lowest modes
            from railvbi.bridge.frame3d import modes

            f, phi = modes(model, 6)
            C = model.C
            zeta = np.einsum("ij,ij->j", phi, C @ phi) / (4 * np.pi * np.maximum(f, 1e-300))
        out["modes"] = [
            {"mode": i + 1, "frequency_hz": float(fi), "ratio": float(zi)}
            for i, (fi, zi) in enumerate(zip(f, zeta, strict=True))
        ]
        return out
    from railvbi import en1991
    from railvbi.bridge.beam import ModalBeam, modal_damping_ratios

    model = model if model is not None else sc.build_bridge()
    if isinstance(model, ModalBeam):
        f, zeta = modal_damping_ratios(model, model.n_modes)
    else:
        f, zeta = modal_damping_ratios(model, min(model.n_dof, 40))
        keep = max(3, int(np.sum(f <= en1991.acceleration_cutoff(f))))
        f, zeta = f[:keep], zeta[:keep]
    return {
        "statement": damping_statement(b),
        "modes": [
            {"mode": i + 1, "frequency_hz": float(fi), "ratio": float(zi)}
            for i, (fi, zi) in enumerate(zip(f, zeta, strict=True))
        ],
    }


def bridge_vertical_frequencies(sc: Scenario, model=None, n: int = 3) -> tuple[float, ...]:
    """The ``n`` lowest vertical natural frequencies of the scenario's bridge [Hz] (3D bridges:
    the modes typed vertical at the deck by ``railvbi.bridge.frame3d.describe_modes``)."""
    model = model if model is not None else sc.build_bridge()
    if sc.bridge["kind"] == "frame3d":
        from railvbi.bridge.frame3d import describe_modes

        full = getattr(model, "full", model)
        modes = describe_modes(full, max(4 * n, 12))
        vert = [f for f, kind in modes if kind.startswith("vertical")]
        f = vert[:n] if len(vert) >= n else [f for f, _ in modes][:n]
        return tuple(float(x) for x in f)
    from railvbi.bridge.beam import ModalBeam, natural_frequencies

    if isinstance(model, ModalBeam):
        return tuple(float(x) for x in (model.omega / (2 * np.pi))[:n])
    return tuple(float(x) for x in natural_frequencies(model.M, model.K, n))


def en1991_report(sc: Scenario, model=None) -> dict:
    """summary.json ``en1991``: the bridge's lowest vertical frequencies, the EN acceleration
    cut-off max(30 Hz, 1.5 f1, f3), the track form and its deck acceleration limit."""
    from railvbi import en1991

    f = bridge_vertical_frequencies(sc, model, 3)
    form = sc.bridge.get("track_form", "ballasted")
    return {
        "frequencies_hz": list(f),
        "acceleration_cutoff_hz": en1991.acceleration_cutoff(f),
        "filter": en1991.FILTER_STATEMENT,
        "track_form": form,
        "deck_acceleration_limit": en1991.DECK_ACCELERATION_LIMITS[form],
    }


def modal_reports(sc: Scenario, model=None) -> dict:
    """summary.json's ``damping`` and ``en1991`` (the bridge's modes), from the bridge ``model``
    (built from ``sc`` if None). The runs compute them before their first step, inside their
    model checks, so that a bridge whose modes cannot be computed is refused before any work."""
    model = model if model is not None else sc.build_bridge()
    return {"damping": damping_report(sc, model), "en1991": en1991_report(sc, model)}


def build_simulation(sc: Scenario, train, n_steps: int) -> Simulation:
    """The in-process :class:`Simulation` of ``sc`` for ``train`` (``sc.build_train()``) over
    ``n_steps`` steps: its bridge, track, monitors and contact law."""
    return Simulation(
        train,
        sc.build_bridge(),
        sc.integrator_params,
        sc.run["speed"],
        sc.build_track(),
        [m.x for m in sc.monitors],
        n_steps,
        sc.contact,
    )


def model_error_of(sc: Scenario):
    """The error for :func:`railvbi.checks.numerics` while the models of ``sc`` are built (a
    :class:`~railvbi.checks.ModelError`, exit 2, naming the value to check)."""

    def model_error(problem: str) -> Exception:
        from railvbi.checks import ModelError, value_hint

        return ModelError(
            f"{sc.path}: the models cannot be built from these values: {problem}; {value_hint(sc)}"
        )

    return model_error


def check_models(sc: Scenario) -> None:
    """Build what :func:`run_scenario` builds before its first step (the train, the bridge and its
    solver, the rail under the contacts, the bridge's modes), under the same checks: raises
    :class:`~railvbi.checks.ModelError` for values the models cannot be built from. A distributed
    run does this once, before any of its processes starts."""
    from railvbi.checks import numerics

    with numerics(model_error_of(sc)):
        train = sc.build_train()
        sim = build_simulation(sc, train, sc.n_steps(train))
        sim.initialize()
        modal_reports(sc, sim.bridge.model)


def make_summary(
    cols,
    data,
    sc: Scenario,
    solver: str,
    n_steps: int,
    wall: float,
    setup_s: float,
    bridge_model=None,
    modal: dict | None = None,
) -> dict:
    """summary.json content; ``max_abs`` maps every history column but t to max |value|;
    ``damping`` states the bridge damping and the ratio of every mode used (``damping_report``).
    ``modal``: ``modal_reports`` already made (else made here from ``bridge_model``)."""
    modal = modal if modal is not None else modal_reports(sc, bridge_model)
    max_abs = {c: float(np.max(np.abs(data[:, i]))) for i, c in enumerate(cols) if c != "t"}
    return {
        "railvbi_version": __version__,
        "scenario": sc.path,
        "scenario_sha256": sc.digest(),
        "solver": solver,
        "integrator": sc.run["integrator"],
        "steps": n_steps,
        "dt": sc.run["dt"],
        "duration_s": n_steps * sc.run["dt"],
        "speed": sc.run["speed"],
        "wall_time_s": wall,
        "setup_time_s": setup_s,
        "time_per_step_us": wall / n_steps * 1e6,
        "overrides": list(sc.overrides),
        "max_abs": max_abs,
        "damping": modal["damping"],
        "en1991": modal["en1991"],
        "static_contact_forces": _static_forces(sc),
        "contact": contact_summary(cols, data, sc),
    }


def _static_forces(sc: Scenario) -> dict:
    """Per vehicle with DOFs, ``vehicle<k>`` -> its static contact forces on a smooth rigid rail
    [N] (contact order of histories.csv; car3d: left, right, lateral per wheelset)."""
    train = sc.build_train()
    return {
        f"vehicle{k}": [float(x) for x in tv.model.static_contact_forces]
        for k, tv in enumerate(train.vehicles)
        if tv.model.is_constrained
    }


CSV_CHUNK = 2048  # rows formatted at a time when histories.csv is written


def format_csv(columns, data) -> str:
    """histories.csv text: header, then rows with 17 significant digits (exact round trip)."""
    return "".join(_csv_pieces(columns, data))


def _csv_pieces(columns, data):
    """histories.csv text in pieces of CSV_CHUNK rows (bounded memory for long runs)."""
    yield ",".join(columns) + "\n"
    fmt = ",".join(["%.17g"] * len(columns)) + "\n"
    for first in range(0, data.shape[0], CSV_CHUNK):
        yield "".join(fmt % tuple(row) for row in data[first : first + CSV_CHUNK].tolist())


# Files railvbi writes into an output folder. A run that succeeds replaces them all: those it
# does not write (the plots of an earlier run, a run.mcap of an earlier distributed run) are
# removed, so every file in the folder belongs to the last run.
RESULT_FILES = ("histories.csv", "summary.json", "scenario.toml", "run.mcap")
PLOT_FILES = (  # railvbi.plotting
    "deck.png",
    "contact_forces.png",
    "carbody.png",
    "wheels.png",
    "contact.png",
)


def check_output_dir(out_dir, option: str = "--out") -> Path:
    """Refuse (InputError) an output folder that names a file or cannot be created or written,
    before any work is done; nothing is left behind by the check. ``option``: how the message
    names it."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{option} {out}: is a file, not a folder")
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"{option} {out}: cannot create a folder there ({probe} is a file)")
    try:  # the one reliable test (permissions, read-only file systems, root): try it
        os.rmdir(tempfile.mkdtemp(prefix=".railvbi-probe-", dir=probe))
    except OSError as exc:
        raise InputError(
            f"{option} {out}: cannot write in {probe} ({exc.strerror or type(exc).__name__})"
        ) from None
    return out


def check_finite_result(result: RunResult) -> None:
    """RunError if the histories or the summary hold a NaN or an infinity (never written)."""
    bad = ~np.isfinite(result.data)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise RunError(
            f"{result.columns[col]} is {result.data[row, col]} at step {row}: "
            "non-finite results are not written"
        )
    path = _nonfinite_path(result.summary)
    if path:
        raise RunError(f"summary.json: {path} is not finite: non-finite results are not written")


def _nonfinite_path(obj, prefix="") -> str:
    if isinstance(obj, dict):
        for k, v in obj.items():
            found = _nonfinite_path(v, f"{prefix}.{k}" if prefix else str(k))
            if found:
                return found
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            found = _nonfinite_path(v, f"{prefix}[{i}]")
            if found:
                return found
    elif isinstance(obj, float) and not math.isfinite(obj):
        return prefix or "value"
    return ""


def scenario_toml(sc: Scenario) -> str:
    """The effective scenario of a run (after ``--set``) as TOML: it loads back to the same
    data, hence the same ``scenario_sha256``. File paths in it (an irregularity file, an
    explicit bridge file) are relative to the original scenario's folder, named in the header."""
    from railvbi.toml_text import dumps

    head = [
        "# The effective scenario of this run (railvbi writes it beside the results).",
        f"# source: {sc.path}",
        *(f"# --set {o}" for o in sc.overrides),
        f"# relative file paths below are relative to {sc.base_dir}",
        f"# scenario_sha256 = {sc.digest()}",
        "",
    ]
    return "\n".join(line.replace("\n", " ") for line in head) + dumps(sc.raw)


def write_results(
    out_dir,
    result: RunResult,
    extra_files: dict[str, Path] | None = None,
    scenario: Scenario | None = None,
    keep: tuple[str, ...] = (),
) -> None:
    """Write histories.csv, summary.json and (given ``scenario``) scenario.toml into ``out_dir``
    atomically, and remove the files of an earlier run that this one does not replace
    (RESULT_FILES and PLOT_FILES, except ``keep``: e.g. the run.mcap a distributed run is
    writing).

    Files are written into a temporary folder inside ``out_dir`` and moved into place only when
    complete: the old summary.json goes first, the new one last, so an interrupted write never
    leaves a folder that looks finished. Non-finite results are refused (RunError).
    """
    check_finite_result(result)
    out = Path(out_dir)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".partial-", dir=out))
    try:
        _write_into(out, tmp, result, extra_files, scenario, keep)
    except OSError as exc:  # a full disk, a quota, a read-only file system: one line, exit 1
        shutil.rmtree(tmp, ignore_errors=True)
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()  # (only if empty: nothing of an earlier run is lost)
        raise RunError(f"cannot write the results in {out}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write_into(out: Path, tmp: Path, result: RunResult, extra_files, scenario, keep) -> None:
    with (tmp / "histories.csv").open("w") as fh:
        fh.writelines(_csv_pieces(result.columns, result.data))
    (tmp / "summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
    written = [*(extra_files or {}), "histories.csv"]
    for name, src in (extra_files or {}).items():
        shutil.copyfile(src, tmp / name)
    if scenario is not None:
        (tmp / "scenario.toml").write_text(scenario_toml(scenario), encoding="utf-8")
        written.append("scenario.toml")
    (out / "summary.json").unlink(missing_ok=True)
    for name in (*RESULT_FILES, *PLOT_FILES):
        if name not in written and name not in keep and name != "summary.json":
            (out / name).unlink(missing_ok=True)
    for name in [*written, "summary.json"]:
        os.replace(tmp / name, out / name)


def read_histories(path) -> tuple[list[str], np.ndarray]:
    """Read a histories.csv back: (columns, data)."""
    path = Path(path)
    with path.open() as fh:
        header = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return header, data
