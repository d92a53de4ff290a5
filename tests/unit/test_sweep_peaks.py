"""The deck-wide peaks of the fast engine without forming every deck point's history
(``railvbi.fast.moving_forces.max_abs_product``, ``ModalResponse.peaks``) against the brute force
over the formed histories: the same maxima and the same columns."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from railvbi.fast.moving_forces import max_abs_product
from railvbi.scenario.load import load_scenario
from railvbi.scenario.model import is_deck_label
from railvbi.sweeps.engines import ModalResponse, fast_engine, peaks

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "hslm-20m-simply-supported.toml"


def brute(Q, W):
    """max |Q W| over every entry and its column (the first that reaches it), formed in full."""
    col = np.max(np.abs(Q @ W), axis=0)
    p = int(np.argmax(col))
    return float(col[p]), p


@pytest.mark.parametrize("seed", range(5))
def test_max_abs_product_equals_the_full_product_for_any_valid_lower_bound(seed):
    """Random histories (a decaying sine per mode, as a train's passage gives) and shapes: the
    pruned maximum equals the full product's for lower bounds from 0 up to the maximum itself."""
    rng = np.random.default_rng(seed)
    n, m, p = 3000, 6, 41
    t = np.arange(n)[:, None] * 1e-3
    Q = rng.standard_normal(m) * np.exp(-t) * np.sin(2 * np.pi * rng.uniform(1, 50, m) * t)
    W = rng.standard_normal((m, p))
    value, col = brute(Q, W)
    for lower in (0.0, 0.3 * value, 0.999 * value, value):
        assert max_abs_product(Q, W, lower) == (pytest.approx(value, rel=1e-10), col)


def test_max_abs_product_ties_take_the_first_column_and_a_too_high_bound_gives_nothing():
    """Two equal columns: the first is named; a lower bound above the maximum leaves no row."""
    Q = np.array([[1.0, 0.0], [0.5, 2.0], [-3.0, 0.1]])
    W = np.array([[0.1, 2.0, 2.0], [1.0, 0.0, 0.0]])
    assert brute(Q, W) == (6.0, 1)
    assert max_abs_product(Q, W, 1.0) == (6.0, 1)
    assert max_abs_product(Q, W, 7.0) == (0.0, 0)


def test_fast_engine_peaks_equal_the_brute_force_over_every_deck_point():
    """HSLM-A1 at 210 km/h on the 20 m beam, monitors and every deck point (41 columns): the
    envelope's peaks from the modal form equal those of the formed histories (u, a, a filtered
    at every column), maxima to 1e-12 and the same columns."""
    sc = load_scenario(SCENARIO, ["run.dt=auto"]).with_deck()
    r = fast_engine(sc)
    assert isinstance(r, ModalResponse)
    columns = [i for i, m in enumerate(sc.monitors) if not is_deck_label(m.label)]
    assert len(columns) == 2 and r.weights.shape[1] > 40
    fast = r.peaks(columns)
    full = peaks(r, r.a_filtered, columns)  # the histories formed at every column
    for name in ("u", "a", "a_filt"):
        np.testing.assert_allclose(getattr(fast, name), getattr(full, name), rtol=1e-10)
    assert fast.u_max == pytest.approx(full.u_max, rel=1e-10) and fast.u_col == full.u_col
    assert fast.a_filt_max == pytest.approx(full.a_filt_max, rel=1e-10)
    assert fast.a_filt_col == full.a_filt_col
    # (and the brute force is what np.abs(...).max() of the formed arrays gives)
    assert full.a_filt_max == float(np.abs(r.qa_f @ r.weights).max())


def test_fast_moving_force_analysis_does_not_import_scipy_signal():
    """A fast-engine analysis of moving forces and its envelope (the static companion, the
    filter, the peaks) run without importing scipy.signal (about a second per process: each
    sweep worker paid it)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from railvbi.scenario.load import load_scenario\n"
        "from railvbi.sweeps.engines import fast_engine, fast_applicable\n"
        "from railvbi.sweeps.envelopes import static_envelope\n"
        f"sc = load_scenario({str(SCENARIO)!r}, ['run.dt=auto']).with_deck()\n"
        "fast_applicable(sc)\n"
        "static_envelope(sc)\n"
        "fast_engine(sc).peaks([0, 1])\n"
        "assert 'scipy.signal' not in sys.modules, 'scipy.signal imported'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("seed", range(4))
def test_piecewise_max_abs_equals_the_full_evaluation(seed):
    """Random piecewise cubics (pieces of random lengths, columns of random scales, a long tail
    of zero coefficients) sampled at ascending travels that start before the first piece: the
    pruned maximum per column equals the maximum of every travel's value, bit for bit."""
    from railvbi.fast.moving_forces import piecewise_max_abs, piecewise_values

    rng = np.random.default_rng(seed)
    n_p, n = 300, 17
    breaks = np.cumsum(rng.uniform(0.01, 0.5, n_p)) - 2.0
    coef = rng.standard_normal((4, n_p, n)) * rng.uniform(0.1, 10.0, n) * 1e-3
    coef[:, -20:] = 0.0
    y = np.arange(-3.0, breaks[-1] + 1.0, 0.01)
    full = np.abs(piecewise_values(breaks, coef, y)).max(axis=0)
    assert np.array_equal(piecewise_max_abs(breaks, coef, y), full)


def test_static_companion_equals_its_full_evaluation():
    """The static companion of HSLM-A1 on the 20 m beam (every deck point, positions 0.01 m
    apart) by the pruned maximum equals the maximum over every position."""
    import importlib

    from railvbi.sweeps.envelopes import static_envelope

    mf = importlib.import_module("railvbi.fast.moving_forces")  # (not the function of that name)
    sc = load_scenario(SCENARIO, ["train.preset=HSLM-A1"]).with_deck()
    pruned = static_envelope(sc)
    full = mf.piecewise_max_abs
    try:
        mf.piecewise_max_abs = lambda b, c, y: np.abs(mf.piecewise_values(b, c, y)).max(axis=0)
        everywhere = static_envelope(sc)
    finally:
        mf.piecewise_max_abs = full
    assert pruned == everywhere
    assert max(pruned) > 0.0
