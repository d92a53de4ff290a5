"""The in-process history recorder writes the rows that assemble_row (the distributed interface's
and the replay's row builder) gives, bit for bit."""

import numpy as np
import pytest

from railvbi.analysis.history import HistoryRecorder, history_columns, history_row
from railvbi.analysis.run import build_simulation
from railvbi.scenario.load import validate

SPRUNG = {"kind": "sprung_mass", "mass": 8000.0, "stiffness": 1e6, "wheel_mass": 500.0}
TRAINS = {
    # a group of three sprung masses split by a moving force and a car2d (indexed writes)
    "mixed": [
        {**SPRUNG, "position": 2.0},
        {"kind": "moving_force", "position": -1.0, "load": 1e5},
        {"kind": "car2d", "preset": "ice3", "position": -4.0},
        {**SPRUNG, "position": -25.0, "repeat": 2, "spacing": 3.0},
    ],
    # groups of consecutive vehicles (strided writes)
    "repeats": [
        {"kind": "car2d", "preset": "ice3", "position": 3.0, "repeat": 3, "spacing": 25.0},
        {**SPRUNG, "position": -75.0, "repeat": 4, "spacing": 2.5},
    ],
}


@pytest.mark.parametrize("layout", sorted(TRAINS))
def test_history_recorder_rows_equal_assemble_row_bitwise(layout):
    """Moving forces, sprung masses and car2d coaches on a PSD rail, in groups that are or are not
    consecutive in the train: every row of HistoryRecorder equals history_row's, byte for byte."""
    sc = validate(
        {
            "run": {"dt": 0.002, "speed": 30.0, "duration": 0.6},
            "bridge": {"spans": [12.0, 12.0], "EI": 5e9, "mass": 8000.0, "damping_ratio": 0.02},
            "vehicles": TRAINS[layout],
            "irregularity": {"kind": "psd", "spectrum": "german-low", "seed": 3},
            "output": {"monitors": [6.0, 18.0]},
        }
    )
    train = sc.build_train()
    n = sc.n_steps(train)
    sim = build_simulation(sc, train, n)
    sim.initialize()
    assert len(sim.groups) == 2  # the sprung masses step together, the car2d coaches too
    data = np.full((n + 1, len(history_columns(train, sc.monitors))), np.nan)
    rec = HistoryRecorder(sim, data, block=7)  # full blocks, and a flush of part of one
    rows = []
    for step in range(n + 1):
        if step:
            sim.step_llm(step)
        rec.record(step)
        if step == 40:
            rec.flush()  # as a checkpoint does, in the middle of a block
        rows.append(history_row(sim, step))
    assert np.isnan(data[-1]).any()  # the last steps are kept, not yet written
    rec.flush()
    assert np.array(rows).tobytes() == data.tobytes()


def frame(modal_modes: int, monitors: list[float]) -> dict:
    """The explicit 12 m frame3d deck of the fuzz scenarios under a sprung mass on a sine rail,
    full FE or reduced to ``modal_modes`` modes, with ``monitors``."""
    from fuzz_scenarios import _explicit_frame

    raw = _explicit_frame()
    raw["run"]["duration"] = 0.3
    raw["irregularity"] = {"kind": "sine", "amplitude": 0.002, "wavelength": 3.0}
    raw["output"]["monitors"] = monitors
    if modal_modes:
        raw["bridge"]["modal_modes"] = modal_modes
    return raw


BRIDGES = {
    # beam rows of 4 values, 120 deck points: u and a copied whole
    "beam-deck": (
        {
            "run": {"dt": 0.002, "speed": 30.0, "duration": 0.3},
            "bridge": {"spans": [30.0, 30.0], "EI": 5e9, "mass": 8000.0, "damping_ratio": 0.02},
            "vehicles": TRAINS["repeats"],
            "irregularity": {"kind": "psd", "spectrum": "german-low", "seed": 3},
        },
        True,
    ),
    # 3D rows of 12 values (z and y): the DOFs read gathered
    "frame3d": (frame(0, [3.0, 6.0, 9.0]), False),
    # modal rows dense over the modes, one monitor and several
    "modal-one-monitor": (frame(9, [6.0]), False),
    "modal": (frame(9, [3.0, 6.0, 9.0]), False),
    # modal with the whole-deck points (as run_scenario adds them): many dense rows
    "modal-deck": (frame(9, [3.0, 6.0, 9.0]), True),
}


@pytest.mark.parametrize("name", sorted(BRIDGES))
def test_history_recorder_monitor_blocks_equal_bridge_monitors_bitwise(name):
    """The monitors of a block of steps (HistoryRecorder.flush) equal BridgeSolver.monitors step by
    step, byte for byte, on beams with the whole-deck points and on 3D frames, full FE and modal
    (rows of 4, 12 and n_modes values, vertical and lateral); each case takes the block's product
    (sparse; dense for the modal rows), not the step-by-step fallback."""
    raw, deck = BRIDGES[name]
    sc = validate(raw)
    sc = sc.with_deck() if deck else sc
    train = sc.build_train()
    n = sc.n_steps(train)
    sim = build_simulation(sc, train, n)
    sim.initialize()
    data = np.full((n + 1, len(history_columns(train, sc.monitors, sc.monitor_components))), np.nan)
    rec = HistoryRecorder(sim, data)
    block = rec.monitor_block
    assert block.blocked
    if name.startswith("modal"):  # rows dense over the modes: products per group and block
        assert block.dense is not None and block.matrix is None
    else:
        assert block.matrix is not None and block.dense is None
    assert_rows_are_history_rows(sim, rec, data, n)


@pytest.mark.parametrize("name", sorted(BRIDGES))
def test_bridge_monitors_are_the_monitor_rows_applied_to_the_state(name):
    """BridgeSolver.monitors (one sparse product per step) equals the monitor rows applied to the
    state by numpy, row by row (v * u[d]).sum(axis=1), to round-off, for displacements and
    accelerations, on every bridge of BRIDGES after some steps."""
    raw, deck = BRIDGES[name]
    sc = validate(raw)
    sc = sc.with_deck() if deck else sc
    train = sc.build_train()
    sim = build_simulation(sc, train, sc.n_steps(train))
    sim.initialize()
    for step in range(1, 60):
        sim.step_llm(step)
    b = sim.bridge
    n = b.model.n_dof
    u, a = b.s[:n], b.s[2 * n :]
    want_u = np.concatenate([(v * u[d]).sum(axis=1) for d, v in b.monitor_rows])
    want_a = np.concatenate([(v * a[d]).sum(axis=1) for d, v in b.monitor_rows])
    got_u, got_a = b.monitors()
    assert np.abs(want_u).max() > 0.0
    np.testing.assert_allclose(got_u, want_u, rtol=1e-10, atol=1e-10 * np.abs(want_u).max())
    np.testing.assert_allclose(got_a, want_a, rtol=1e-10, atol=1e-10 * np.abs(want_a).max())


def modal_sim(deck: bool = True):
    """An initialized Simulation of the 9-mode frame of BRIDGES, with the deck points as
    run_scenario adds them (their own monitor group)."""
    own = validate(frame(9, [3.0, 6.0, 9.0]))
    sc = own.with_deck() if deck else own
    train = sc.build_train()
    n = sc.n_steps(train)
    groups = (len(own.monitors), len(sc.monitors) - len(own.monitors)) if deck else None
    sim = build_simulation(sc, train, n, monitor_groups=groups)
    sim.initialize()
    return sc, train, n, sim


def test_dense_monitor_probe_rejects_a_per_step_product_of_other_bits():
    """The probe of the block products (dense_block_is_exact) accepts the bridge's own choice per
    monitor group and rejects per-step products that add the same products in another order (the
    modes reversed: the same numbers to round-off, other bits)."""
    from types import SimpleNamespace

    from railvbi.analysis.history import dense_block_is_exact
    from railvbi.bridge.solver import dense_monitor_groups, dense_monitors, monitor_matrix

    _, _, _, sim = modal_sim()
    b = sim.bridge
    assert b.monitor_groups is not None and len(b.monitor_groups) == 2  # monitors, deck points
    assert dense_block_is_exact(b, b.monitor_groups, 64)
    dense = dense_monitor_groups(b.monitor_rows, 9, (3, len(b.monitor_rows[0][0]) - 3))
    assert dense is not None and [D.shape[1] for D, _ in dense] == [6, b.monitor_matrix.shape[0] - 6]
    w = b.monitor_matrix.shape[0]
    groups = [(D, pos, monitor_matrix([], 9)) for D, pos in dense]  # every group dense

    def reversed_monitors(s):
        r = s.reshape(3, 9)[:, ::-1].ravel()
        uz, az = np.empty(w), np.empty(w)
        for D, pos in dense:
            uz[pos], az[pos] = dense_monitors(np.ascontiguousarray(D[::-1]), r, 9)
        return uz, az

    fake = SimpleNamespace(model=SimpleNamespace(n_dof=9), monitors_of=reversed_monitors)
    s = np.random.default_rng(1).standard_normal(27)
    np.testing.assert_allclose(np.concatenate(reversed_monitors(s)), np.concatenate(b.monitors_of(s)))
    assert not dense_block_is_exact(fake, groups, 64)


def test_monitor_groups_take_their_csr_rows_where_the_dense_blocks_are_inexact(monkeypatch):
    """A monitor group whose dense blocks do not give the per-step bits (forced here for the
    scenario's own monitors) takes its CSR rows, the other group the dense product: the recorder
    still writes history_row's rows byte for byte, in blocks; where no group is dense the bridge
    uses the whole CSR matrix."""
    import railvbi.bridge.solver as solver

    monkeypatch.setattr(solver, "dense_product_is_exact", lambda D, steps=64: D.shape[1] > 6)
    sc, train, n, sim = modal_sim()
    groups = sim.bridge.monitor_groups
    assert groups is not None and groups[0][0] is None and groups[1][0] is not None
    data = np.full((n + 1, len(history_columns(train, sc.monitors, sc.monitor_components))), np.nan)
    rec = HistoryRecorder(sim, data)
    assert rec.monitor_block.blocked
    assert_rows_are_history_rows(sim, rec, data, n)
    monkeypatch.setattr(solver, "dense_product_is_exact", lambda D, steps=64: False)
    assert modal_sim()[3].bridge.monitor_groups is None


def assert_rows_are_history_rows(sim, rec, data, n: int) -> None:
    """Step ``sim`` through ``n`` steps recording each: ``data`` (flushed) holds history_row's
    rows byte for byte, and the bridge moved."""
    rows = []
    for step in range(n + 1):
        if step:
            sim.step_llm(step)
        rec.record(step)
        rows.append(history_row(sim, step))
    rec.flush()
    assert np.abs(data[:, 1]).max() > 0.0
    assert np.array(rows).tobytes() == data.tobytes()


def test_modal_monitors_with_deck_points_equal_a_bridge_of_the_monitors_alone_bitwise():
    """In process the deck points are monitors of their own group: the recorder's columns of the
    scenario's monitors equal, byte for byte, the per-step monitors of a bridge built with those
    monitors alone (a distributed bridge's BridgeData), on the same steps."""
    from railvbi.bridge.solver import BridgeSolver

    sc, train, n, sim = modal_sim()
    own = validate(frame(9, [3.0, 6.0, 9.0]))
    alone = BridgeSolver.for_train(
        sim.bridge.model, sc.integrator_params, train, sc.run["speed"], [m.x for m in own.monitors]
    )
    assert alone.monitor_groups is not None and len(alone.monitor_groups) == 1
    cols = history_columns(train, sc.monitors, sc.monitor_components)
    data = np.full((n + 1, len(cols)), np.nan)
    rec = HistoryRecorder(sim, data)
    assert rec.monitor_block.dense is not None
    want = []
    for step in range(n + 1):
        if step:
            sim.step_llm(step)
        rec.record(step)
        alone.s = sim.bridge.s
        want.append(np.concatenate(alone.monitors()))
    rec.flush()
    names = [f"bridge.{q}{c}@{m.label}" for q in "ua" for c in ("z", "y") for m in own.monitors]
    got = data[:, [cols.index(c) for c in names]]
    assert np.abs(got).max() > 0.0
    assert np.array(want).tobytes() == np.ascontiguousarray(got).tobytes()


def test_dense_monitor_fallback_asks_each_step(monkeypatch):
    """Where the probe fails the recorder asks the bridge step by step: the rows are still
    history_row's, byte for byte."""
    import railvbi.analysis.history as history

    monkeypatch.setattr(history, "dense_block_is_exact", lambda *a: False)
    sc, train, n, sim = modal_sim()
    data = np.full((n + 1, len(history_columns(train, sc.monitors, sc.monitor_components))), np.nan)
    rec = HistoryRecorder(sim, data)
    assert not rec.monitor_block.blocked
    assert_rows_are_history_rows(sim, rec, data, n)


def test_dense_monitor_matrix_only_for_rows_dense_over_the_dofs():
    """dense_monitor_matrix: the transposed rows where every row reads DOFs 0 .. n-1 in order,
    None for sparse rows (another order, fewer DOFs) or no monitors; dense_monitor_groups: one
    matrix per group of monitors, with its rows' positions (one block per component)."""
    from railvbi.bridge.solver import dense_monitor_groups, dense_monitor_matrix

    vals = np.arange(6.0).reshape(2, 3)
    dense = np.tile(np.arange(3), (2, 1))
    D = dense_monitor_matrix([(dense, vals), (dense, vals + 10)], 3)
    assert D is not None and D.flags.c_contiguous
    assert np.array_equal(D, np.concatenate([vals, vals + 10]).T)
    assert dense_monitor_matrix([(dense[:, ::-1], vals)], 3) is None
    assert dense_monitor_matrix([(dense[:, :2], vals[:, :2])], 3) is None
    assert dense_monitor_matrix([], 3) is None
    groups = dense_monitor_groups([(dense, vals), (dense, vals + 10)], 3, (1, 1))
    assert groups is not None and [pos.tolist() for _, pos in groups] == [[0, 2], [1, 3]]
    assert np.array_equal(groups[1][0], np.stack([vals[1], vals[1] + 10], axis=1))
    with pytest.raises(ValueError):
        dense_monitor_groups([(dense, vals)], 3, (1, 2))
