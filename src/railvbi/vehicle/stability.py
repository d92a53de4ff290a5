"""Linear stability (hunting) of a car3d with lateral creep on rigid, straight track (§14.4).

On a rigid rail without irregularity every contact constraint W^T u = 0 holds the DOFs D that the
contacts act on (wheelset bounce and roll, the rail DOFs ``rail<i>.y``: W_D is square and
invertible, so u_D = 0). The remaining DOFs obey M a + C(V) v + K(V) u = 0, i.e. the first-order
system

    x' = A(V) x,    A = [[0, I], [-M^-1 K, -M^-1 C]]

whose eigenvalues s decide the stability: the car hunts when max Re(s) > 0. The linear critical
speed is the lowest V where max Re(s) crosses zero, found by bisection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from railvbi.vehicle.car3d import Car3dModel, Car3dParams, car3d, with_creep


@dataclass(frozen=True)
class StabilityResult:
    """critical_speed [m/s] (None if stable over the bracket), the bracket [m/s] it was sought in,
    and the least damped eigenvalue at the critical speed: frequency [Hz] (|Im s| / 2 pi)."""

    critical_speed: float | None
    bracket: tuple[float, float]
    frequency_hz: float | None
    conicity: float


def _free_dofs(model: Car3dModel) -> np.ndarray:
    return np.flatnonzero(~np.any(model.W != 0.0, axis=1))


def state_matrix(model: Car3dModel) -> np.ndarray:
    """A (2 n, 2 n) of the DOFs not held by the rigid rail (module docstring)."""
    R = _free_dofs(model)
    M = model.M[np.ix_(R, R)]
    C = model.C[np.ix_(R, R)]
    K = model.K[np.ix_(R, R)]
    n = R.size
    Minv_K = np.linalg.solve(M, K)
    Minv_C = np.linalg.solve(M, C)
    return np.block([[np.zeros((n, n)), np.eye(n)], [-Minv_K, -Minv_C]])


def state_eigenvalues(model: Car3dModel) -> np.ndarray:
    """The finite eigenvalues s of M a + C v + K u = 0 on the free DOFs: of ``state_matrix``, or,
    with massless DOFs (the nodes of yaw dampers with series stiffness), of the pencil
    [[0, I], [-K, -C]] x = s [[I, 0], [0, M]] x (its infinite eigenvalues, one per massless DOF,
    left out)."""
    R = _free_dofs(model)
    if np.all(np.diag(model.M)[R] > 0.0):
        return sla.eigvals(state_matrix(model))
    M = model.M[np.ix_(R, R)]
    C = model.C[np.ix_(R, R)]
    K = model.K[np.ix_(R, R)]
    n = R.size
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-K, -C]])
    B = np.block([[np.eye(n), np.zeros((n, n))], [np.zeros((n, n)), M]])
    with np.errstate(all="ignore"):
        s = sla.eigvals(A, B)
    return s[np.isfinite(s) & (np.abs(s) < 1e12)]


def eigenvalues(
    params: Car3dParams,
    speed: float,
    conicity: float = 0.2,
    creep_coefficients: tuple[float, float] | None = None,
) -> np.ndarray:
    """Eigenvalues s [1/s] of the car3d with creep at ``speed`` [m/s] on rigid track."""
    model = with_creep(car3d(params), speed, conicity, creep_coefficients=creep_coefficients)
    return state_eigenvalues(model)


def max_real_part(
    params: Car3dParams,
    speed: float,
    conicity: float = 0.2,
    creep_coefficients: tuple[float, float] | None = None,
) -> float:
    """max Re(s) [1/s] over the eigenvalues: > 0 means the car hunts at ``speed``."""
    return float(np.max(eigenvalues(params, speed, conicity, creep_coefficients).real))


def critical_speed(
    params: Car3dParams,
    conicity: float = 0.2,
    creep_coefficients: tuple[float, float] | None = None,
    bracket: tuple[float, float] = (1.0, 300.0),
    rtol: float = 1e-6,
) -> StabilityResult:
    """The linear critical (hunting) speed [m/s] by bisection on max Re(s) = 0 in ``bracket``.

    The car must be stable at bracket[0]; if it is stable at bracket[1] too, the result's
    critical_speed is None. The bisection stops when the interval is below ``rtol`` relative.
    """
    lo, hi = (float(b) for b in bracket)

    def growth(v: float) -> float:
        return max_real_part(params, v, conicity, creep_coefficients)

    if growth(lo) >= 0.0:
        raise ValueError(f"the car is not stable at the lower speed {lo:g} m/s")
    if growth(hi) < 0.0:
        return StabilityResult(None, (lo, hi), None, conicity)
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if growth(mid) < 0.0:
            lo = mid
        else:
            hi = mid
    s = eigenvalues(params, hi, conicity, creep_coefficients)
    least = s[np.argmax(s.real)]
    span = (float(bracket[0]), float(bracket[1]))
    return StabilityResult(0.5 * (lo + hi), span, abs(least.imag) / (2 * np.pi), conicity)


def simulate_rigid_track(
    model: Car3dModel,
    params,
    n_steps: int,
    perturbation: dict[str, float],
    rail: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    heading: np.ndarray | None = None,
) -> np.ndarray:
    """Time-domain response (n_steps + 1, n_dof) of the total displacements u [m, rad] of a
    vehicle on rigid track, by the partitioned step itself: per step the free prediction, the
    interface solve with F^B = 0, d^B = 0 (``railvbi.interface.llm``, LU when F^V is not
    symmetric) and the back-substitution. The vehicle starts in static equilibrium, displaced by
    ``perturbation`` ({DOF name: value}) with zero velocity.

    ``rail``: optional (r, rate0, accel0): the rail under the contacts (n_steps + 1, n_contacts)
    [m] at steps 0..n and its rate [m/s] and acceleration [m/s^2] at t = 0 (default straight);
    ``heading``: the rail's heading under each wheelset (n_steps + 2, n_wheelsets) [rad], row k
    at t = (k - 1) dt (``VehicleSolver.set_rail_heading``).
    """
    from railvbi.interface.llm import solve_interface  # the interface kernel of the runs
    from railvbi.vehicle.solver import VehicleSolver

    solver = VehicleSolver(model, params)
    nc = model.n_contacts
    if heading is not None:
        solver.set_rail_heading(heading)
    r = np.zeros((n_steps + 1, nc)) if rail is None else np.asarray(rail[0], float)
    if rail is None:
        solver.initialize(r[0])
    else:
        solver.initialize(r[0], rail[1], rail[2])
    S = solver._group.S
    assert S is not None  # initialized
    for name, value in perturbation.items():
        S[0, model.dof_names.index(name)] += value
    out = np.empty((n_steps + 1, model.n_dof))
    out[0] = solver.u
    zeros, FB = np.zeros(nc), np.zeros((nc, nc))
    for step in range(1, n_steps + 1):
        dV = solver.predict(step)
        lam, _ = solve_interface(solver.flexibility, dV, FB, zeros, r[step], model.symmetric)
        solver.advance(lam)
        out[step] = solver.u
    return out
