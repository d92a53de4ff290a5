"""EN 1991-2 / EN 1990 Annex A2 values for the dynamic check of railway bridges (SI units).

Damping lower bounds (EN 1991-2 §6.4.6.3.1, Table 6.6), span L [m], zeta in percent:

    steel and composite                  L < 20 m: 0.5 + 0.125 (20 - L)    L >= 20 m: 0.5
    prestressed concrete                 L < 20 m: 1.0 + 0.07 (20 - L)     L >= 20 m: 1.0
    filler beam and reinforced concrete  L < 20 m: 1.5 + 0.07 (20 - L)     L >= 20 m: 1.5

Additional damping for vehicle-bridge interaction with moving-force models on spans L < 30 m
(EN 1991-2 eq. 6.13, Fig. 6.15), in percent:

    delta_zeta = (0.0187 L - 0.00064 L^2) / (1 - 0.0441 L - 0.0044 L^2 + 0.000255 L^3)

(0 for L >= 30 m). Table 6.6 is marked unconfirmed in docs/parameters.md §3; the values above are the
standard's as reproduced in the HSLM literature.

Deck acceleration (EN 1990 A2.4.4.2.1, docs/parameters.md §6): peak vertical deck acceleration at most
3.5 m/s^2 on ballasted track, 5.0 m/s^2 on direct-fastening (slab) track, for frequencies up to
the cut-off max(30 Hz, 1.5 f1, f3) (EN 1991-2 §6.4.6.3.3(3): f1 the first, f3 the third natural
frequency of the member).

The acceleration filter (:func:`filter_acceleration`): a Butterworth low-pass of order 4
(``scipy.signal.butter``'s design), applied forward and backward as ``scipy.signal.sosfiltfilt``
applies it (zero phase, magnitude squared): by scipy's compiled loop over second-order sections
(:func:`compiled_sosfilt`, loaded without the scipy.signal package, which takes about a second
to import; sections :func:`butterworth_sections`), or, where that loop is not available, in
numpy (its four poles as first-order recursions: :func:`butterworth_poles`). The design
frequency is set so that the forward-backward response is -3 dB (gain 1/sqrt 2) exactly at the
cut-off f_c:
|H(f)|^2 = 1 / (1 + (f/f_d)^8) with f_d = f_c / (sqrt(2) - 1)^(1/8). Edges: odd extension of
the signal (``padtype="odd"``) over 6 periods of the cut-off at each end (fewer if the record is
shorter). A cut-off at or above the Nyquist frequency leaves the signal unchanged.

Passenger comfort (EN 1990 A2.4.4.3.2, Table A2.9; docs/parameters.md §6, unconfirmed): car-body vertical
acceleration b_v 1.0 (very good), 1.3 (good), 2.0 (acceptable) m/s^2.

Resonance: a train with a regular load spacing lambda (coach length D for HSLM-A) excites mode
frequency f at v_i = f lambda / i, i = 1, 2, 3, ...
"""

from __future__ import annotations

import functools
import math

import numpy as np

BRIDGE_TYPES = ("steel_composite", "prestressed_concrete", "reinforced_concrete")
_TABLE_6_6 = {  # (zeta at L >= 20 m [%], slope per metre below 20 m [%/m])
    "steel_composite": (0.5, 0.125),
    "prestressed_concrete": (1.0, 0.07),
    "reinforced_concrete": (1.5, 0.07),
}
DECK_ACCELERATION_LIMITS = {"ballasted": 3.5, "direct_fastening": 5.0}  # [m/s^2]
COMFORT_LEVELS = (("very good", 1.0), ("good", 1.3), ("acceptable", 2.0))  # [m/s^2]
FILTER_ORDER = 4
FILTER_PAD_PERIODS = 6
FILTER_STATEMENT = (
    "Butterworth low-pass order 4, forward-backward (zero phase), -3 dB at the cut-off "
    "max(30 Hz, 1.5 f1, f3); odd extension of 6 cut-off periods at each end"
)


def damping_lower_bound(bridge_type: str, span: float) -> float:
    """EN 1991-2 Table 6.6 lower bound of the damping ratio [-] for ``bridge_type`` and span [m]."""
    base, slope = _TABLE_6_6[bridge_type]
    return (base + slope * max(0.0, 20.0 - span)) / 100.0


def additional_damping(span: float) -> float:
    """EN 1991-2 eq. 6.13 additional damping ratio delta_zeta [-] for span [m] (0 for L >= 30 m)."""
    L = float(span)
    if L >= 30.0:
        return 0.0
    num = 0.0187 * L - 0.00064 * L**2
    den = 1.0 - 0.0441 * L - 0.0044 * L**2 + 0.000255 * L**3
    return max(0.0, num / den) / 100.0


def acceleration_cutoff(frequencies_hz) -> float:
    """EN cut-off max(30 Hz, 1.5 f1, f3) [Hz] from the bridge's lowest frequencies (f3 left out
    if fewer than three are given)."""
    f = np.asarray(frequencies_hz, dtype=float)
    f3 = float(f[2]) if f.size >= 3 else 0.0
    return max(30.0, 1.5 * float(f[0]), f3)


def filter_acceleration(a, dt: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase low-pass of acceleration histories ``a`` (time along axis 0) sampled every
    ``dt`` [s] at ``cutoff_hz`` (module docstring). Returns a new array.

    What ``scipy.signal.sosfiltfilt(butter(4, f_d, fs=1/dt, output="sos"), a, axis=0,
    padtype="odd", padlen=pad)`` gives (to round-off), without importing scipy.signal (about a
    second): its compiled section loop (:func:`compiled_sosfilt`) run forward and backward on
    :func:`butterworth_sections`, each pass started in the steady state of its first sample, as
    sosfiltfilt starts it; where that loop is not available, numpy: the filter in parallel form,
    k0 + sum over its four poles p_i of r_i / (1 - p_i z^-1) (:func:`butterworth_poles`), each
    pole a first-order recursion (:func:`railvbi.numerics.recursion.linear_recursion`, two of
    them: the others are their complex conjugates), started the same way."""
    a = np.asarray(a, dtype=float)
    fs = 1.0 / dt
    f_design = cutoff_hz / (math.sqrt(2.0) - 1.0) ** (1.0 / (2 * FILTER_ORDER))
    if f_design >= 0.5 * fs or a.shape[0] < 2:
        return a.copy()
    pad = min(a.shape[0] - 1, FILTER_PAD_PERIODS * math.ceil(fs / cutoff_hz))
    shape = a.shape
    x = a.reshape(shape[0], -1).T  # (columns, samples): time along the rows
    if pad > 0:  # odd extension (scipy.signal's odd_ext)
        x = np.concatenate(
            (2.0 * x[:, :1] - x[:, pad:0:-1], x, 2.0 * x[:, -1:] - x[:, -2 : -(pad + 2) : -1]),
            axis=1,
        )
    loop = compiled_sosfilt()
    if loop is not None:  # the compiled loop, as sosfiltfilt runs it
        sos, zi = butterworth_sections(f_design, fs)
        sos = np.array(sos)  # (a writeable copy: the compiled loop takes no read-only buffer)
        y = np.array(x, dtype=float, order="C")  # (filtered in place)
        loop(sos, y, np.ascontiguousarray(zi[None] * y[:, :1, None]))
        y = np.ascontiguousarray(y[:, ::-1])
        loop(sos, y, np.ascontiguousarray(zi[None] * y[:, :1, None]))
        y = y[:, ::-1]
    else:
        k0, p, r = butterworth_poles(f_design, fs)
        y = _parallel_pass(x, k0, p, r)
        y = _parallel_pass(y[:, ::-1], k0, p, r)[:, ::-1]
    if pad > 0:
        y = y[:, pad:-pad]
    return np.ascontiguousarray(y.T).reshape(shape)


@functools.lru_cache(maxsize=1)
def compiled_sosfilt():
    """scipy.signal's compiled second-order-section loop (the private ``_sosfilt(sos, x, zi)``
    that ``scipy.signal.sosfilt`` calls: x (signals, samples) and zi (signals, sections, 2),
    both C-ordered, filtered in place), loaded from its file without importing the
    ``scipy.signal`` package, whose import takes about a second (the same module object when
    scipy.signal is imported later); None if it cannot be found, loaded or called as expected,
    or if it does not give what :func:`_parallel_pass` gives on a probe signal to 1e-12 (the
    filter then runs in numpy: about 5x slower on a sweep's analyses)."""
    import importlib.util
    import sys
    from pathlib import Path

    try:
        mod = sys.modules.get("scipy.signal._sosfilt")
        if mod is None:
            import scipy

            found = sorted((Path(scipy.__file__).parent / "signal").glob("_sosfilt.*"))
            found = [f for f in found if f.suffix in (".so", ".pyd")]
            if not found:
                return None
            spec = importlib.util.spec_from_file_location("scipy.signal._sosfilt", found[0])
            if spec is None or spec.loader is None:
                return None
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
        loop = mod._sosfilt
        # the probe: a step and a ramp at 30 Hz sampled at 1 kHz, against the numpy recursion
        f_design = 30.0 / (math.sqrt(2.0) - 1.0) ** (1.0 / (2 * FILTER_ORDER))
        sos, zi = butterworth_sections(f_design, 1000.0)
        x = np.vstack([np.ones(400), np.linspace(-1.0, 3.0, 400) ** 2])
        y = x.copy()
        loop(np.array(sos), y, np.ascontiguousarray(zi[None] * y[:, :1, None]))
        want = _parallel_pass(x, *butterworth_poles(f_design, 1000.0))
        if not np.allclose(y, want, rtol=0.0, atol=1e-12 * np.abs(want).max()):
            return None
        return loop
    except Exception:  # (a scipy without it, another signature: the numpy recursion)
        return None


@functools.lru_cache(maxsize=64)
def butterworth_sections(f_design: float, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """The filter of :func:`butterworth_poles` as two second-order sections (sos (2, 6): b0 b1
    b2 a0 a1 a2 per section, the zeros at z = -1, the gain in the first section, as
    ``scipy.signal.butter(..., output="sos")`` gives) and the state of each section in the
    steady state of a unit input (zi (2, 2), what ``scipy.signal.sosfilt_zi`` gives): the
    transposed direct form II, z2 = b2 - a2 G, z1 = b1 - a1 G + z2 with G the section's DC
    gain, each section's scaled by the DC gain of those before it."""
    N = FILTER_ORDER
    m = np.arange(-N + 1, N, 2)
    warped = 4.0 * math.tan(math.pi * (f_design / (0.5 * fs)) / 2.0)
    pa = -np.exp(1j * np.pi * m / (2 * N)) * warped
    pz = (4.0 + pa) / (4.0 - pa)
    k = warped**N * float(np.real(1.0 / np.prod(4.0 - pa)))
    up = pz[pz.imag > 0]
    up = up[np.argsort(np.abs(up))]  # (the pole pair nearest the unit circle last)
    sos = np.zeros((up.size, 6))
    zi = np.zeros((up.size, 2))
    scale = 1.0
    for i, q in enumerate(up):
        g = k if i == 0 else 1.0
        b = np.array([g, 2.0 * g, g])
        a = np.array([1.0, -2.0 * q.real, abs(q) ** 2])
        sos[i] = np.concatenate([b, a])
        G = b.sum() / a.sum()
        z2 = b[2] - a[2] * G
        zi[i] = scale * np.array([b[1] - a[1] * G + z2, z2])
        scale *= G
    sos.setflags(write=False)
    zi.setflags(write=False)
    return sos, zi


def _parallel_pass(x: np.ndarray, k0: float, p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """One pass of the filter k0 + sum_i 2 Re(r_i / (1 - p_i z^-1)) along the rows of ``x``
    (m, n), from the steady state of a constant input x[:, 0] (what scipy.signal.sosfilt_zi
    gives): w_i,n = p_i w_i,n-1 + r_i x_n for both poles and every row at once, in blocks
    (:mod:`railvbi.numerics.recursion`)."""
    from railvbi.numerics.recursion import block_size, powers

    m, n = x.shape
    B = block_size(p, n)
    nb = -(-n // B)
    up, down = powers(p, B)  # (poles, 1, B)
    xp = np.zeros((m, nb * B))
    xp[:, :n] = x
    # S[i, row, block, k] = sum_{k' <= k} p_i^-k' r_i x_{k'} within each block
    S = xp.reshape(1, m, nb, B) * (r[:, None, None, None] * down[:, None])
    np.cumsum(S, axis=3, out=S)
    p_B = (p**B)[:, None]
    tail = up[:, 0, -1][:, None, None] * S[..., -1]  # each block's own end state (poles, m, nb)
    starts = np.empty((p.size, m, nb), dtype=complex)
    c = (r / (1.0 - p))[:, None] * x[None, :, 0]  # the steady state of x[:, 0]
    for b in range(nb):
        starts[..., b] = c
        c = p_B * c + tail[..., b]
    S += (p[:, None, None] * starts)[..., None]
    S *= up[:, None]
    out = k0 * xp.reshape(m, nb, B)
    for i in range(p.size):
        out += 2.0 * S[i].real
    return out.reshape(m, nb * B)[:, :n]


@functools.lru_cache(maxsize=64)
def butterworth_poles(f_design: float, fs: float) -> tuple[float, np.ndarray, np.ndarray]:
    """The order-4 Butterworth low-pass at ``f_design`` [Hz], sampled at ``fs`` [Hz], designed as
    ``scipy.signal.butter`` designs it (analog prototype poles -exp(i pi m / 8), m = -3, -1, 1, 3,
    frequency pre-warped to 4 tan(pi f_d / fs), bilinear transform with fs = 2, four zeros at
    z = -1, unit gain at f = 0) and written in parallel form H(z) = k0 + sum_i r_i / (1 - p_i
    z^-1): returns (k0, p, r) with the two poles of positive imaginary part (the other two are
    their conjugates, with conjugate residues). Designed once per step and cut-off."""
    N = FILTER_ORDER
    m = np.arange(-N + 1, N, 2)
    pa = -np.exp(1j * np.pi * m / (2 * N))  # analog prototype (unit cut-off), gain 1
    warped = 4.0 * math.tan(math.pi * (f_design / (0.5 * fs)) / 2.0)
    pa = pa * warped
    k = warped**N
    pz = (4.0 + pa) / (4.0 - pa)
    k = k * float(np.real(1.0 / np.prod(4.0 - pa)))
    # H(z) = k (1 + z^-1)^N / prod (1 - p_j z^-1); residues at each pole; k0 = H(z^-1 -> inf)
    up = pz[pz.imag > 0]
    r = np.array(
        [k * (1.0 + 1.0 / q) ** N / np.prod([1.0 - pj / q for pj in pz if pj != q]) for q in up]
    )
    k0 = float(np.real(k / np.prod(pz)))
    up.setflags(write=False)
    r.setflags(write=False)
    return k0, up, r


def comfort_level(a_max: float) -> str:
    """EN 1990 Table A2.9 comfort level of a peak car-body vertical acceleration [m/s^2]."""
    for name, limit in COMFORT_LEVELS:
        if a_max <= limit:
            return name
    return "beyond acceptable"


def resonance_speeds(
    f_hz: float, wavelength: float, v_max: float, orders: int = 6
) -> list[tuple[int, float]]:
    """(i, v_i [m/s]) with v_i = f wavelength / i <= v_max, i = 1 ... orders."""
    out = []
    for i in range(1, orders + 1):
        v = f_hz * wavelength / i
        if v <= v_max:
            out.append((i, v))
    return out
