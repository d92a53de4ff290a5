"""Engines of a sweep: a function ``engine(sc) -> Response`` giving the histories of one analysis
(the step engine, the reference; the fast engine, exact to round-off, whose moving-force
analyses give a :class:`ModalResponse`: the same histories in modal form, and the envelope's
:class:`Peaks` without forming every deck point's history)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from railvbi.scenario.model import Scenario


@dataclass
class Response:
    """Histories of one analysis that the envelopes need (one row per step, t = 0 first).

    t [s]; u, a: vertical deck displacement [m] and acceleration [m/s^2] at the monitors (n, n_mon);
    carbody_a: car-body vertical acceleration of each vehicle with a body [m/s^2] (n, n_body) or
    None; wheel_force, wheel_static: vertical contact forces of the vehicles with DOFs [N]
    (n, n_wheel) and their static values (n_wheel,), or None; result: the full run result, when
    the engine has one (histories on request)."""

    t: np.ndarray
    u: np.ndarray
    a: np.ndarray
    carbody_a: np.ndarray | None = None
    wheel_force: np.ndarray | None = None
    wheel_static: np.ndarray | None = None
    result: Any = None
    a_filtered: np.ndarray | None = None  # the EN-filtered a, where the engine gives it
    cutoff_hz: float | None = None  # ... at this cut-off [Hz]


def step_engine(sc: Scenario, checkpoints=None) -> Response:
    """The step-by-step reference: :func:`railvbi.analysis.run.run_scenario` with the scenario's
    solver (``checkpoints``: its :class:`railvbi.analysis.checkpoint.Options`)."""
    from railvbi.analysis.run import run_scenario

    return _response(sc, run_scenario(sc, checkpoints=checkpoints))


def _response(sc: Scenario, res) -> Response:
    """The histories of a RunResult that the envelopes need. The static wheel loads are those of
    the run's vehicle groups (``lam_static``: the same static equilibrium as the models'
    ``static_contact_forces``, computed once per group, not once per vehicle)."""
    idx = {c: i for i, c in enumerate(res.columns)}
    d = res.data
    u = d[:, [idx[f"bridge.uz@{m.label}"] for m in sc.monitors]]
    a = d[:, [idx[f"bridge.az@{m.label}"] for m in sc.monitors]]
    sim = res.extra.get("simulation")
    train = sim.train if sim is not None else sc.build_train()
    body, force, static = [], [], []
    for k, tv in enumerate(train.vehicles):
        m = tv.model
        if not m.is_constrained:
            continue
        loads = sim.vehicles[k].group.lam_static if sim is not None else m.static_contact_forces
        if f"vehicle{k}.body.z.a" in idx:
            body.append(idx[f"vehicle{k}.body.z.a"])
        for j, kind in enumerate(m.kinds):
            if kind == "z":
                force.append(idx[f"vehicle{k}.contact{j}.force"])
                static.append(loads[j])
    return Response(
        d[:, 0],
        u,
        a,
        d[:, body] if body else None,
        d[:, force] if force else None,
        np.array(static) if static else None,
        res,
    )


_FAST_BASES: dict[str, Any] = {}  # bridge digest -> modal basis, per process (analyses share it)


_FAST_BRIDGES: dict[str, Any] = {}  # bridge digest -> bridge model (interaction analyses share it)


def _bridge_key(sc: Scenario) -> str:
    from railvbi.scenario.timestep import bridge_key

    return bridge_key(sc.bridge)


def fast_applicable(sc: Scenario) -> None:
    """Refuse (FastEngineError, bad input) a scenario that :func:`fast_engine` cannot run, before
    a sweep starts: a 3D bridge; with vehicles that have DOFs what
    :func:`railvbi.fast.interaction.check_applicable` refuses, or numba missing."""
    from railvbi.fast import FastEngineError

    if sc.bridge["kind"] != "beam":
        raise FastEngineError("bridge.kind: the fast engine needs a 2D beam (use --engine step)")
    if any(v["kind"] != "moving_force" for v in sc.vehicles):
        from railvbi.fast import interaction

        interaction.check_applicable(sc)
        interaction.require_compiled()


_LAST_TRAIN: list = [None, None, None]  # [vehicle entries, their moving-force train, its loads]


def _moving_forces_train(sc: Scenario):
    """(``sc.build_train()``, its moving-force loads (start positions, forces) as read-only
    arrays); a train of moving forces (nothing in it changes as it runs) is built once for the
    scenarios that share its vehicle entries (a sweep's analyses of one train:
    :func:`railvbi.scenario.load.at_speed`; 0.8 ms of a 9 ms analysis, on a loaded 2-core
    machine)."""
    if _LAST_TRAIN[0] is sc.vehicles:
        return _LAST_TRAIN[1], _LAST_TRAIN[2]
    train = sc.build_train()
    loads = (train.load_x0, train.load_forces)
    for a in loads:
        a.setflags(write=False)
    if all(v["kind"] == "moving_force" for v in sc.vehicles):
        _LAST_TRAIN[:] = [sc.vehicles, train, loads]
    return train, loads


def fast_engine(sc: Scenario) -> Response | ModalResponse:
    """The fast exact engines of :mod:`railvbi.fast` on a 2D beam.

    Moving forces: exact modal superposition (:mod:`railvbi.fast.moving_forces`), every mode of
    the beam up to 4x the EN cut-off max(30 Hz, 1.5 f1, f3), each integrated exactly for forces
    linear between samples; the modal basis is computed once per bridge in each worker process.
    Interaction models (vehicles with DOFs): the llm step of the step engine in one compiled loop
    (:mod:`railvbi.fast.interaction`, the same numbers to round-off; needs numba, ``railvbi[fast]``);
    the bridge model is built once per bridge in each worker process.
    Refuses (bad input, one line) 3D bridges, car3d, non-rigid contact laws, non-classical
    damping under moving forces, and interaction without numba."""
    from railvbi.fast import FastEngineError, basis_from_model, moving_forces
    from railvbi.scenario.timestep import cached_frequencies
    from railvbi.standards.en1991 import acceleration_cutoff, filter_acceleration

    if sc.bridge["kind"] != "beam":
        raise FastEngineError("bridge.kind: the fast engine needs a 2D beam (use --engine step)")
    train, (load_x0, load_forces) = _moving_forces_train(sc)
    key = _bridge_key(sc)
    if train.n_constraints:
        from railvbi.analysis import fast_run
        from railvbi.fast import interaction

        interaction.check_applicable(sc)
        interaction.require_compiled()
        model = _FAST_BRIDGES.get(key)
        if model is None:
            model = _FAST_BRIDGES[key] = sc.build_bridge()
        return _response(sc, fast_run.run(sc, bridge_model=model, summary=False))
    basis = _FAST_BASES.get(key)
    if basis is None:
        from railvbi.bridge.beam import natural_frequencies

        model = sc.build_bridge()
        fe = getattr(model, "full", model)
        fc = acceleration_cutoff(natural_frequencies(fe.M, fe.K, 3))
        basis = _FAST_BASES[key] = basis_from_model(model, max_frequency=4.0 * fc)
    r = moving_forces(
        basis,
        load_x0,
        load_forces,
        sc.run["speed"],
        sc.run["dt"],
        sc.n_steps(train),
        [m.x for m in sc.monitors],
    )
    # the EN filter is linear: filtering the modal accelerations (a few) and superposing them
    # gives the filtered deck accelerations at every point (many) to round-off
    fc = acceleration_cutoff(cached_frequencies(sc))
    qa_f = filter_acceleration(r.modal_a, sc.run["dt"], fc)
    if not all(np.isfinite(X).all() for X in (r.q, r.modal_a, qa_f)):  # (EI = 1e300)
        from railvbi.analysis.state_guard import StateDiverged, value_hint

        raise StateDiverged(
            f"{sc.path}: the fast engine's response is not finite; {value_hint(sc)} "
            "(--engine step steps it under the run's checks)",
            0,
        )
    return ModalResponse(r.t, r.q, r.modal_a, qa_f, r.weights, fc)


@dataclass
class ModalResponse:
    """The histories of the fast moving-force engine in modal form (what :class:`Response` gives,
    formed on first use): at the monitors u = q @ weights, a = qa @ weights, a_filtered =
    qa_f @ weights; q, qa, qa_f (n, modes) modal displacements, accelerations and EN-filtered
    accelerations (at ``cutoff_hz``); weights (modes, n_mon) the modes at the monitors.
    :meth:`peaks` gives the envelope's peaks without forming the histories at every deck point."""

    t: np.ndarray
    q: np.ndarray
    qa: np.ndarray
    qa_f: np.ndarray
    weights: np.ndarray
    cutoff_hz: float
    carbody_a: None = None
    wheel_force: None = None
    wheel_static: None = None
    result: None = None

    @functools.cached_property
    def u(self) -> np.ndarray:
        return self.q @ self.weights

    @functools.cached_property
    def a(self) -> np.ndarray:
        return self.qa @ self.weights

    @functools.cached_property
    def a_filtered(self) -> np.ndarray:
        return self.qa_f @ self.weights

    def peaks(self, columns: list[int]) -> Peaks:
        """The envelope's peaks (:class:`Peaks`): the monitors ``columns`` from their histories,
        the deck-wide maxima by :func:`railvbi.fast.moving_forces.max_abs_product` (the rows that
        can reach the largest monitor peak only)."""
        from railvbi.fast.moving_forces import max_abs_product

        u, a, a_f = (_column_peaks(X, self.weights, columns) for X in (self.q, self.qa, self.qa_f))
        u_max = max_abs_product(self.q, self.weights, float(u.max(initial=0.0)))
        a_max = max_abs_product(self.qa_f, self.weights, float(a_f.max(initial=0.0)))
        return Peaks(u, a, a_f, *u_max, *a_max)


def _column_peaks(X: np.ndarray, W: np.ndarray, columns: list[int]) -> np.ndarray:
    """max_t |(X W)[t, c]| for the columns c of W (one matrix-vector product each: a few
    monitors; a product with a few columns runs slower in BLAS than as many vectors)."""
    return np.array([float(np.max(np.abs(X @ W[:, c]), initial=0.0)) for c in columns])


@dataclass(frozen=True)
class Peaks:
    """What a sweep's row takes from an analysis' histories: at the monitors ``columns`` (the
    scenario's own, not the deck points) max |u| [m], max |a| and max |a filtered| [m/s^2]; over
    every column (monitors and deck points) max |u| and max |a filtered| and the column of each
    (the first that reaches it)."""

    u: np.ndarray
    a: np.ndarray
    a_filt: np.ndarray
    u_max: float
    u_col: int
    a_filt_max: float
    a_filt_col: int


def peaks(r: Response | ModalResponse, a_f: np.ndarray, columns: list[int]) -> Peaks:
    """:class:`Peaks` of histories given as arrays (``a_f``: the filtered ``r.a``)."""
    u_peak = np.max(np.abs(r.u), axis=0)
    a_peak = np.max(np.abs(a_f), axis=0)
    i_u, i_a = int(np.argmax(u_peak)), int(np.argmax(a_peak))
    a_mon = np.max(np.abs(r.a[:, columns]), axis=0) if columns else np.zeros(0)
    return Peaks(
        u_peak[columns], a_mon, a_peak[columns], float(u_peak[i_u]), i_u, float(a_peak[i_a]), i_a
    )


ENGINES: dict[str, Callable[..., Response | ModalResponse]] = {"step": step_engine, "fast": fast_engine}
