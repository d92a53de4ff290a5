"""Running-safety quantities processed as EN 14363 processes them, as :class:`Criterion` values.

EN 14363 (running characteristics of railway vehicles) compares its running-safety limits with
processed signals, not with single samples: the wheel forces are low-pass filtered at 20 Hz and
the quantities are then averaged over a sliding window of 2 m of track. For a run at speed V [m/s]
with step dt [s] (the histories' rows) this module computes

    Y/Q   per wheel: the ratio |Y_f| / Q_f per sample of the 20 Hz low-passed lateral (Y) and
          vertical (Q) wheel forces, its 2 m sliding mean, the maximum over the run;
          limit (Y/Q)_lim = 0.8 (flange climbing, curve radii >= 250 m)
    sum Y per wheelset: the 20 Hz low-passed total lateral force of the wheelset, its 2 m sliding
          mean, the largest magnitude; limit Prud'homme's (sum Y)_lim = alpha (10 + 2 Q0 / 3) kN,
          2 Q0 the static axle load [kN], alpha = 1 (state alpha: no reduction)
    dQ/Q0 per wheel: the unloading (Q0 - Q_f) / Q0 of the low-passed wheel load, its 2 m sliding
          mean, the maximum; limit 0.6

The low-pass filter is a 4th-order Butterworth applied forward and backward (zero phase,
``scipy.signal.sosfiltfilt``); with a sampling rate at or below 40 Hz no filter is applied (the
signal has no content above 20 Hz to remove). The window is the nearest odd number of samples to
2 m / (V dt), at least one; the sliding mean is taken where the window fits ('valid'). Q is
floored at 1 % of the wheel's static load in the ratio, as the raw Q/P columns do.
"""

from __future__ import annotations

import numpy as np

from railvbi.standards.criteria import Criterion

CUTOFF_HZ = 20.0  # EN 14363: low-pass filter of the wheel forces for running safety
WINDOW_M = 2.0  # EN 14363: sliding mean over 2 m of track
YQ_LIMIT = 0.8
DQ_LIMIT = 0.6
QP_FLOOR = 0.01

SOURCE_YQ = (
    "EN 14363:2016, running safety: (Y/Q)_lim = 0.8 for curve radii R >= 250 m; processing 20 Hz "
    "low-pass, 2 m sliding mean"
)
SOURCE_SUMY = (
    "EN 14363:2016, running safety (track shift): Prud'homme's limit "
    "(sum Y)_lim = alpha (10 + 2 Q0 / 3) kN, alpha = 1; processing 20 Hz low-pass, 2 m sliding mean"
)
SOURCE_DQ = (
    "0.6 is EN 14363:2016's limit of the quasi-static twist test (dQ/Q0 <= 0.6), not a dynamic "
    "criterion of EN 14363; applied here dynamically, as Chinese VBI practice applies the wheel "
    "unloading rate <= 0.6 (GB/T 5599; status: unconfirmed, docs/parameters.md §6); processing "
    "20 Hz low-pass, 2 m sliding mean"
)


def low_pass(x: np.ndarray, dt: float, cutoff: float = CUTOFF_HZ) -> np.ndarray:
    """``x`` (n, ...) sampled every ``dt`` [s] low-passed at ``cutoff`` [Hz] along axis 0
    (4th-order Butterworth, forward and backward); unchanged when 1/dt <= 2 cutoff or when there
    are too few samples for the filter's edges."""
    x = np.asarray(x, float)
    fs = 1.0 / dt
    if fs <= 2.0 * cutoff:
        return x.copy()
    from scipy.signal import butter, sosfiltfilt  # here: scipy.signal costs start-up time

    sos = butter(4, cutoff, fs=fs, output="sos")
    pad = 3 * (2 * sos.shape[0] + 1)
    if x.shape[0] <= pad:
        return x.copy()
    return sosfiltfilt(sos, x, axis=0)


def window_samples(speed: float, dt: float, length: float = WINDOW_M) -> int:
    """The sliding window of ``length`` [m] at ``speed`` [m/s] in samples of ``dt`` [s] (odd)."""
    n = max(1, int(round(length / (speed * dt))))
    return n if n % 2 else n + 1


def sliding_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Mean of every window of ``n`` consecutive samples along axis 0 ('valid': n_rows - n + 1
    rows; the whole signal's mean if it is shorter than the window)."""
    x = np.asarray(x, float)
    if x.shape[0] < n:
        return x.mean(axis=0, keepdims=True)
    c = np.cumsum(np.concatenate([np.zeros((1, *x.shape[1:])), x]), axis=0)
    return (c[n:] - c[:-n]) / n


def _argmax2(a: np.ndarray) -> tuple[int, int]:
    i, j = np.unravel_index(int(np.argmax(a)), a.shape)
    return int(i), int(j)


def running_safety(
    t: np.ndarray,
    Q: np.ndarray,
    Y: np.ndarray,
    sumY: np.ndarray,
    Q0: np.ndarray,
    axle_load: np.ndarray,
    speed: float,
    wheels: list[dict],
    wheelsets: list[dict],
) -> list[Criterion]:
    """The processed Y/Q, sum Y and dQ/Q0 criteria (module docstring) of a run.

    t (n,) [s]; Q, Y (n, n_wheels) [N] the vertical and lateral force of every wheel; sumY
    (n, n_wheelsets) [N] the total lateral force of every wheelset; Q0 (n_wheels,) the static
    wheel loads, axle_load (n_wheelsets,) the static axle loads [N]; ``wheels`` and ``wheelsets``
    describe each column (vehicle, wheelset, side) for ``governing``."""
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    n = window_samples(speed, dt)
    half = n // 2 if t.size >= n else 0
    Qf, Yf, Sf = low_pass(Q, dt), low_pass(Y, dt), low_pass(sumY, dt)
    note = f"20 Hz low-pass, sliding mean over {n} samples ({n * speed * dt:.3g} m)"
    out = []
    yq = sliding_mean(np.abs(Yf) / np.maximum(Qf, QP_FLOOR * Q0), n)
    i, j = _argmax2(yq)
    out.append(
        Criterion(
            "Y/Q",
            "derailment quotient Y/Q per wheel (processed)",
            float(yq[i, j]),
            YQ_LIMIT,
            "-",
            "EN 14363:2016, running safety, (Y/Q)_lim",
            SOURCE_YQ,
            governing={**wheels[j], "time_s": float(t[i + half])},
            reason=note,
        )
    )
    limit = 10.0 + axle_load / 3.0 / 1e3  # [kN]
    sy = np.abs(sliding_mean(Sf, n)) / 1e3
    i, j = _argmax2(sy / limit)
    out.append(
        Criterion(
            "sum_Y",
            "track shift force sum Y per wheelset (processed)",
            float(sy[i, j]),
            float(limit[j]),
            "kN",
            "EN 14363:2016, running safety, (sum Y)_lim (Prud'homme)",
            SOURCE_SUMY,
            governing={**wheelsets[j], "time_s": float(t[i + half])},
            reason=note,
        )
    )
    dq = sliding_mean((Q0 - Qf) / Q0, n)
    i, j = _argmax2(dq)
    out.append(
        Criterion(
            "dQ/Q0",
            "wheel unloading dQ/Q0 per wheel (processed)",
            float(dq[i, j]),
            DQ_LIMIT,
            "-",
            "EN 14363:2016, twist test limit dQ/Q0 <= 0.6 (applied dynamically)",
            SOURCE_DQ,
            governing={**wheels[j], "time_s": float(t[i + half])},
            reason=note,
        )
    )
    return out


def raw_maxima(
    t: np.ndarray, Q: np.ndarray, Y: np.ndarray, sumY: np.ndarray, Q0: np.ndarray
) -> dict[str, float]:
    """The per-sample maxima of the same quantities, unprocessed (labelled raw in summary.json)."""
    return {
        "Y/Q_raw": float(np.max(np.abs(Y) / np.maximum(Q, QP_FLOOR * Q0))),
        "sum_Y_raw_kN": float(np.max(np.abs(sumY)) / 1e3),
        "dQ/Q0_raw": float(np.max((Q0 - Q) / Q0)),
    }
