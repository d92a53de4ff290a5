"""The EN acceleration filter: zero-phase Butterworth low-pass at max(30 Hz, 1.5 f1, f3)."""

from __future__ import annotations

import numpy as np
import pytest

from railvbi.standards import en1991

DT = 1e-3
T = np.arange(0.0, 10.0, DT)


def _gain(f_hz, cutoff=30.0):
    """Amplitude of a unit sine at f_hz after filtering, read in the middle of a 10 s record."""
    out = en1991.filter_acceleration(np.sin(2 * np.pi * f_hz * T), DT, cutoff)
    mid = slice(T.size // 4, 3 * T.size // 4)
    return np.max(np.abs(out[mid]))


def test_cutoff_is_minus_3_db_and_the_stop_band_is_removed():
    """A sine at the cut-off keeps 1/sqrt(2) of its amplitude (the forward-backward response is
    -3 dB there); 10 Hz passes (> 0.999), 90 Hz is removed (< 1e-3)."""
    assert _gain(30.0) == pytest.approx(1 / np.sqrt(2), abs=2e-3)
    assert _gain(10.0) > 0.999
    assert _gain(90.0) < 1e-3


def test_no_phase_lag_of_the_peak():
    """A 10 Hz sine comes out in phase (zero lag by cross-correlation); a Gaussian pulse of 20 ms
    keeps its peak at the same sample and its height within 1%."""
    s = np.sin(2 * np.pi * 10.0 * T)
    out = en1991.filter_acceleration(s, DT, 30.0)
    mid = slice(2000, 8000)
    lags = np.arange(-20, 21)
    corr = [np.dot(s[mid], np.roll(out, -k)[mid]) for k in lags]
    assert lags[int(np.argmax(corr))] == 0
    pulse = np.exp(-0.5 * ((T - 5.0) / 0.02) ** 2)
    fp = en1991.filter_acceleration(pulse, DT, 30.0)
    assert int(np.argmax(fp)) == int(np.argmax(pulse))
    assert fp.max() == pytest.approx(1.0, rel=1e-2)


def test_edges_keep_a_constant_and_columns_filter_independently():
    """Odd extension at the edges: a constant signal stays constant; 2D input filters each
    column (time along axis 0)."""
    c = np.full(500, 2.5)
    np.testing.assert_allclose(en1991.filter_acceleration(c, DT, 30.0), 2.5, rtol=1e-10)
    two = np.column_stack([np.sin(2 * np.pi * 5 * T), np.sin(2 * np.pi * 90 * T)])
    out = en1991.filter_acceleration(two, DT, 30.0)
    np.testing.assert_allclose(out[:, 0], en1991.filter_acceleration(two[:, 0], DT, 30.0))


def test_cutoff_rule():
    """max(30 Hz, 1.5 f1, f3): 30 Hz for a 3 Hz / 27 Hz beam, f3 = 43 Hz for the Yang-Yau beam,
    1.5 f1 when the first frequency is high."""
    assert en1991.acceleration_cutoff([3.2, 12.8, 27.0]) == 30.0
    assert en1991.acceleration_cutoff([4.78, 19.1, 43.0]) == 43.0
    assert en1991.acceleration_cutoff([25.0, 30.0, 35.0]) == 37.5


@pytest.mark.parametrize("path", ["compiled", "numpy"])
@pytest.mark.parametrize(
    ("dt", "cutoff", "n"),
    [(4.1e-4, 30.0, 15_000), (1e-3, 30.0, 3_000), (1e-3, 43.0, 40), (2e-3, 120.0, 500)],
)
def test_filter_equals_scipy_sosfiltfilt(dt, cutoff, n, path, monkeypatch):
    """The filter gives what scipy.signal.sosfiltfilt gives with butter's sections, odd padding
    of 6 cut-off periods (fewer on a short record), to 1e-10 of the largest value: long and
    short records, a cut-off near the Nyquist frequency, 2D input; both ways it runs: the
    compiled section loop of scipy (loaded without scipy.signal) and, where that is not
    available, numpy (the parallel form's poles as first-order recursions)."""
    import math

    from scipy.signal import butter, sosfiltfilt

    if path == "numpy":
        monkeypatch.setattr(en1991, "compiled_sosfilt", lambda: None)
    else:
        assert en1991.compiled_sosfilt() is not None  # (this scipy has it)

    rng = np.random.default_rng(5)
    a = np.cumsum(rng.standard_normal((n, 3)), axis=0) + 5.0 * rng.standard_normal((n, 3))
    fd = cutoff / (math.sqrt(2.0) - 1.0) ** 0.125
    sos = butter(4, fd, btype="low", fs=1.0 / dt, output="sos")
    pad = min(n - 1, 6 * math.ceil(1.0 / (dt * cutoff)))
    ref = sosfiltfilt(sos, a, axis=0, padtype="odd", padlen=pad)
    out = en1991.filter_acceleration(a, dt, cutoff)
    assert out.shape == a.shape
    assert np.max(np.abs(out - ref)) <= 1e-10 * np.max(np.abs(ref))


def test_butterworth_design_equals_scipy_butter():
    """The parallel form k0 + sum r_i / (1 - p_i z^-1) has butter's poles and unit gain at f = 0."""
    from scipy.signal import butter

    k0, p, r = en1991.butterworth_poles(33.5, 2439.0)
    _, poles, _ = butter(4, 33.5, fs=2439.0, output="zpk")
    np.testing.assert_allclose(np.sort_complex(p), np.sort_complex(poles[poles.imag > 0]), rtol=1e-11)
    assert k0 + 2.0 * float(np.real(np.sum(r / (1.0 - p)))) == pytest.approx(1.0, abs=1e-12)


def test_butterworth_sections_equal_scipy_butter_and_sosfilt_zi():
    """The two sections (gain in the first, the pole pair nearest the unit circle last) and their
    steady-state states are butter(..., output="sos")'s and sosfilt_zi's."""
    from scipy.signal import butter, sosfilt_zi

    sos, zi = en1991.butterworth_sections(33.5, 2439.0)
    ref = butter(4, 33.5, fs=2439.0, output="sos")
    np.testing.assert_allclose(sos, ref, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(zi, sosfilt_zi(ref), rtol=1e-10, atol=1e-14)


def test_the_compiled_loop_is_loaded_without_scipy_signal():
    """Loading the compiled loop does not import the scipy.signal package (about a second), in a
    fresh interpreter."""
    import subprocess
    import sys

    code = (
        "import sys; from railvbi.standards import en1991; "
        "assert en1991.compiled_sosfilt() is not None; "
        "print(sorted(m for m in sys.modules if m.startswith('scipy.signal')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "['scipy.signal._sosfilt']"
