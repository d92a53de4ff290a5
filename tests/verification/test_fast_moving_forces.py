"""The fast moving-force engine (railvbi.fast.moving_forces) against independent references: Fryba's
closed form (docs/parameters.md §1.1), the closed-form response of one damped mode to a ramp
force, a direct sum of the modal forces over axles and steps, and the step-by-step FE solver with
the same damping per mode (issue 11, target 1)."""

import math

import numpy as np
import pytest
from reference.closed_forms import fryba_daf_table, fryba_midspan, simply_supported_frequencies
from scipy.signal import butter, sosfiltfilt

from railvbi.analysis.run import run_scenario
from railvbi.bridge.beam import build_beam
from railvbi.fast import (
    FastEngineError,
    ModalBasis,
    basis_from_model,
    modal_forces,
    modal_response,
    moving_force_response,
    moving_forces,
    sine_basis,
)
from railvbi.scenario.load import validate

L, EI, MASS, P = 25.0, 8.323e9, 2303.0, 56407.5


@pytest.mark.parametrize("alpha", [0.1, 0.3, 0.6175])
@pytest.mark.parametrize("basis_kind", ["sine", "fe"])
def test_fast_moving_force_midspan_matches_fryba(alpha, basis_kind):
    """One force crossing the undamped simply supported beam: the midspan history within 2e-5 of
    Fryba's series (200 modes) and the DAF within 1e-4 of the published table
    (docs/parameters.md §1.1), with the analytic sine modes (40) and with all modes of the
    20-element FE beam."""
    f1 = simply_supported_frequencies(L, EI, MASS, 1)[0]
    v = 2 * alpha * f1 * L
    dt = (L / v) / 4000
    n = math.ceil(L / v / dt)
    if basis_kind == "sine":
        basis = sine_basis(L, EI, MASS, 40, 0.0)
    else:
        basis = basis_from_model(build_beam([L], EI, MASS, 20))
    r = moving_forces(basis, [0.0], [P], v, dt, n, [L / 2])
    t = r.t
    ref = fryba_midspan(t, P, L, EI, MASS, v)  # downward positive
    scale = np.max(np.abs(ref))
    assert np.max(np.abs(-r.u[:, 0] - ref)) / scale < 2e-5
    daf = np.max(-r.u[:, 0]) / (P * L**3 / (48 * EI))
    assert daf == pytest.approx(fryba_daf_table()[alpha], abs=1e-4)


def ramp_response(t, c, omega, zeta):
    """q and q'' of q'' + 2 zeta omega q' + omega^2 q = c t from rest (closed form)."""
    wd = omega * math.sqrt(1 - zeta**2)
    C1, C2 = 2 * zeta / omega, (2 * zeta**2 - 1) / wd
    e = np.exp(-zeta * omega * t)
    cos, sin = np.cos(wd * t), np.sin(wd * t)
    q = c / omega**2 * (t - 2 * zeta / omega + e * (C1 * cos + C2 * sin))
    dq = (
        c
        / omega**2
        * (1 + e * ((-zeta * omega * C1 + wd * C2) * cos + (-zeta * omega * C2 - wd * C1) * sin))
    )
    return q, c * t - 2 * zeta * omega * dq - omega**2 * q


@pytest.fixture(params=["compiled", "numpy"])
def stepping(request, monkeypatch):
    """Both ways the modes are stepped: scipy's compiled section loop (the default where it
    loads) and the numpy recursions (without it)."""
    from railvbi.standards import en1991

    if request.param == "numpy":
        monkeypatch.setattr(en1991, "compiled_sosfilt", lambda: None)
    else:
        assert en1991.compiled_sosfilt() is not None
    return request.param


@pytest.mark.parametrize("omega_dt", [0.002, 0.2, 3.0, 60.0])
@pytest.mark.parametrize("zeta", [0.0, 0.01, 0.3])
def test_exact_recurrence_matches_closed_form_ramp_response(omega_dt, zeta, stepping):
    """The first-order-hold recurrence is exact for a force linear in time: one mode under
    f = c t from rest, displacement and acceleration within 1e-9 of the closed form, from slow
    (omega dt = 0.002) to far above the sampling rate (omega dt = 60), both ways of stepping."""
    dt = 1e-3
    omega = omega_dt / dt
    basis = ModalBasis(np.array([omega]), np.array([zeta]), 1.0, lambda x: np.ones((len(x), 1)))
    t = np.arange(3001) * dt
    c = 7.0
    q, qa = modal_response(basis, (c * t)[:, None], dt)
    q_ref, a_ref = ramp_response(t, c, omega, zeta)
    assert np.max(np.abs(q[:, 0] - q_ref)) <= 1e-9 * np.max(np.abs(q_ref))
    assert np.max(np.abs(qa[:, 0] - a_ref)) <= 1e-9 * np.max(np.abs(a_ref)) + 1e-12 * c


def test_overdamped_mode_matches_closed_form_ramp_response(stepping):
    """A mode without a complex pole pair (zeta = 1.5, stepped by the lfilter form) beside an
    underdamped one (stepped in eigenvector coordinates): both within 1e-9 of the closed-form
    response to f = c t from rest (overdamped: q = c / omega^2 (t - 2 zeta / omega) + A e^(s1 t)
    + B e^(s2 t), s1,2 = -omega (zeta -+ sqrt(zeta^2 - 1)))."""
    dt, omega = 1e-3, 40.0
    basis = ModalBasis(
        np.array([omega, omega]), np.array([1.5, 0.05]), 1.0, lambda x: np.ones((len(x), 2))
    )
    t = np.arange(3001) * dt
    c = 7.0
    q, qa = modal_response(basis, np.column_stack([c * t, c * t]), dt)
    zeta = 1.5
    s1, s2 = -omega * (zeta - math.sqrt(zeta**2 - 1)), -omega * (zeta + math.sqrt(zeta**2 - 1))
    # q(0) = 0: A + B = 2 zeta c / omega^3; q'(0) = 0: c / omega^2 + A s1 + B s2 = 0
    A, B = np.linalg.solve([[1.0, 1.0], [s1, s2]], [2 * zeta * c / omega**3, -c / omega**2])
    q_ref = c / omega**2 * (t - 2 * zeta / omega) + A * np.exp(s1 * t) + B * np.exp(s2 * t)
    a_ref = A * s1**2 * np.exp(s1 * t) + B * s2**2 * np.exp(s2 * t)
    assert np.max(np.abs(q[:, 0] - q_ref)) <= 1e-9 * np.max(np.abs(q_ref))
    assert np.max(np.abs(qa[:, 0] - a_ref)) <= 1e-9 * np.max(np.abs(a_ref))
    q_u, a_u = ramp_response(t, c, omega, 0.05)
    assert np.max(np.abs(q[:, 1] - q_u)) <= 1e-9 * np.max(np.abs(q_u))
    assert np.max(np.abs(qa[:, 1] - a_u)) <= 1e-9 * np.max(np.abs(a_u))


def test_modal_forces_equal_a_direct_sum_over_axles_and_steps():
    """The all-at-once modal forces (on the FE beam: the train's piecewise cubics) equal
    sum_a -P_a phi(x0_a + v n dt) evaluated axle by axle and step by step, counting only axles on
    the bridge (0 <= x <= L)."""
    basis = basis_from_model(build_beam([12.0, 15.0], 3e9, 9000.0, 9))
    x0 = np.array([0.0, -2.5, -3.0, -17.25, -40.0])
    loads = np.array([1e5, 2e5, 1.5e5, 0.7e5, 1.2e5])
    v, dt, n = 41.3, 0.002, 900
    F = modal_forces(basis, x0, loads, v, dt, n)
    ref = np.zeros_like(F)
    for step in range(n + 1):
        for xa, pa in zip(x0, loads, strict=True):
            x = xa + v * (step * dt)
            if 0.0 <= x <= 27.0:
                ref[step] -= pa * basis.shape(np.array([x]))[0]
    assert np.max(np.abs(F - ref)) <= 1e-12 * np.max(np.abs(ref))


def en_filter(a, dt, fc=30.0):
    """Butterworth order 4, forward-backward, -3 dB at fc (EN cut-off; en's definition)."""
    fd = fc / (math.sqrt(2.0) - 1.0) ** 0.125
    sos = butter(4, fd, btype="low", fs=1.0 / dt, output="sos")
    return sosfiltfilt(
        sos, a, axis=0, padtype="odd", padlen=min(a.shape[0] - 1, 6 * math.ceil(1 / (dt * fc)))
    )


def hslm_scenario(kmh: float) -> dict:
    """HSLM-A1 as moving forces over the 20 m beam of the issue 11 sweep (1 % Rayleigh damping)."""
    return {
        "run": {"dt": 1e-3, "speed": kmh / 3.6},
        "bridge": {"kind": "beam", "spans": [20.0], "EI": 1e10, "mass": 15000.0, "damping_ratio": 0.01},
        "train": {"preset": "HSLM-A1"},
        "output": {"monitors": [10.0]},
    }


@pytest.mark.slow
@pytest.mark.parametrize("kmh", [150.0, 208.0, 390.0])
def test_fast_hslm_peaks_match_step_by_step_solution(kmh):
    """HSLM-A1 on the 20 m simply supported beam (EI 1e10, 15 t/m, 1 ms), below, at (v = f1 D)
    and above resonance: the fast engine's mid-span peaks within 0.5 % (displacement) and 1 %
    (acceleration filtered at 30 Hz) of the step-by-step FE run of the same scenario (generalized-
    alpha; the same damping ratio on every mode, read from the model's C)."""
    sc = validate(hslm_scenario(kmh))
    step = run_scenario(sc)
    fast = moving_force_response(sc)
    u, a = step.column("bridge.uz@10.0"), step.column("bridge.az@10.0")
    assert fast.u.shape == (u.size, 1)
    assert np.max(np.abs(fast.u[:, 0])) == pytest.approx(np.max(np.abs(u)), rel=5e-3)
    a_f, a_fast = en_filter(a, 1e-3), en_filter(fast.a[:, 0], 1e-3)
    assert np.max(np.abs(a_fast)) == pytest.approx(np.max(np.abs(a_f)), rel=1e-2)


def test_fast_engine_refuses_what_it_does_not_solve():
    """Vehicles with DOFs, a load on the bridge at t = 0 and non-classical damping are refused
    with FastEngineError (an input error), not computed wrongly."""
    raw = hslm_scenario(200.0)
    raw["train"]["model"] = "sprung_mass"
    with pytest.raises(FastEngineError, match="moving forces only"):
        moving_force_response(validate(raw))
    basis = sine_basis(20.0, 1e10, 15000.0, 5, 0.01)
    with pytest.raises(FastEngineError, match="t = 0"):
        moving_forces(basis, [5.0], [1e5], 50.0, 1e-3, 100, [10.0])
    model = build_beam([20.0], 1e10, 15000.0, 10)
    C = model.M.copy().tolil()
    C[0, 5] = C[5, 0] = 1e6
    import dataclasses

    with pytest.raises(FastEngineError, match="not classical"):
        basis_from_model(dataclasses.replace(model, C=C.tocsr()))
