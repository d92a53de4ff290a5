"""EN 14363 processing of the running-safety quantities (railvbi.standards.en14363): the 20 Hz
low-pass against the Butterworth magnitude |H|^2 = 1 / (1 + (f/fc)^8) of a forward-backward 4th
order filter, the 2 m sliding mean against a direct average, the criteria against hand values."""

from __future__ import annotations

import numpy as np
import pytest

from railvbi.standards import en14363


@pytest.mark.parametrize("f", [2.0, 10.0, 20.0, 30.0, 60.0])
def test_low_pass_has_the_butterworth_magnitude(f):
    """A sine of frequency f sampled at 1 kHz over 4 s: in the middle second the amplitude after
    the zero-phase filter equals 1 / (1 + (f/20)^8) (the squared magnitude of a 4th-order
    Butterworth, applied twice) to 2e-3."""
    dt = 1e-3
    t = np.arange(0, 4.0, dt)
    y = en14363.low_pass(np.sin(2 * np.pi * f * t), dt)
    mid = (t > 1.5) & (t < 2.5)
    amplitude = np.max(np.abs(y[mid]))
    assert abs(amplitude - 1 / (1 + (f / 20.0) ** 8)) <= 2e-3


def test_sliding_mean_and_window():
    """The window of 2 m at 83.33 m/s and dt 1 ms is 24 samples, made odd: 25; the sliding mean
    equals the average of every 25 consecutive samples computed directly."""
    n = en14363.window_samples(300 / 3.6, 1e-3)
    assert n == 25
    x = np.random.default_rng(1).standard_normal((200, 3))
    m = en14363.sliding_mean(x, n)
    direct = np.array([x[i : i + n].mean(axis=0) for i in range(200 - n + 1)])
    assert np.allclose(m, direct, rtol=0, atol=1e-12)


def test_running_safety_criteria_against_hand_values():
    """Constant forces: Y/Q is Y/Q of the constants; sum Y against Prud'homme's 10 + P0/3 kN with
    P0 = 143 kN (57.67 kN); dQ/Q0 = (Q0 - Q)/Q0 plus the one-sample dip of Q by 59 kN spread over
    the 25-sample window (the filter keeps its area: + 59/25 kN); the dip dominates the raw
    maxima (dQ/Q0 0.986, Y/Q 18) but not the processed values."""
    dt, V = 1e-3, 80.0
    t = np.arange(0, 1.0, dt)
    n = t.size
    Q0 = np.array([71.5e3, 71.5e3])
    Q = np.column_stack([np.full(n, 60e3), np.full(n, 83e3)])
    Y = np.column_stack([np.full(n, 18e3), np.full(n, -6e3)])
    S = (Y[:, 0] + Y[:, 1])[:, None]
    Q[500, 0] = 1e3  # a one-sample dip: raw dQ/Q0 = 0.986, Y/Q = 18
    wheels = [{"vehicle": 0, "wheelset": 1, "side": "L"}, {"vehicle": 0, "wheelset": 1, "side": "R"}]
    c = {x.id: x for x in en14363.running_safety(t, Q, Y, S, Q0, np.array([143e3]), V, wheels, [{}])}
    assert c["Y/Q"].value == pytest.approx(18 / 60, rel=0.05)
    assert c["Y/Q"].limit == 0.8 and c["Y/Q"].check == "pass"  # exact: a constant
    assert c["sum_Y"].value == pytest.approx(12.0, rel=1e-9)
    assert c["sum_Y"].limit == pytest.approx(10 + 143 / 3, rel=1e-10)
    assert c["dQ/Q0"].value == pytest.approx((71.5 - 60 + 59 / 25) / 71.5, rel=0.03)
    assert c["Y/Q"].governing["side"] == "L"
    raw = en14363.raw_maxima(t, Q, Y, S, Q0)
    assert raw["Y/Q_raw"] == pytest.approx(18.0, rel=1e-10)
    assert raw["dQ/Q0_raw"] == pytest.approx(70.5 / 71.5, rel=1e-10)
