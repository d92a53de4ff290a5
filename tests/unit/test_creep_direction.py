"""The Newton direction of the saturating-creep interface solve (``creep_direction``: the creep
unknowns eliminated vehicle by vehicle, by a batched LU of J_TT or, when the creepages have a
low-rank basis, by Woodbury's identity) against a dense solve of the whole Jacobian as the
docstring of ``_newton_creep`` writes it."""

from __future__ import annotations

import numpy as np
import pytest

from railvbi.interface.contact import (
    HERTZ,
    RIGID,
    CreepInterface,
    CreepStep,
    creep_direction,
    creep_plan,
    creepages,
)
from railvbi.vehicle.creep import flange_forces, saturated_creep_forces

N_V, N_C, N_W = 2, 3, 4  # vehicles, contacts and wheels per vehicle
LOCAL = np.array([0, 0, 1, 2])  # the contact of each wheel of a vehicle


def _interface(extra: int = 0) -> CreepInterface:
    """N_V creep vehicles; ``extra`` more contacts after them of a vehicle without creep (the
    creep blocks then do not cover the whole problem: the index-array path of the elimination)."""
    wheel = np.concatenate([v * N_C + LOCAL for v in range(N_V)])
    n_t = 2 * N_W
    return CreepInterface(
        wheel,
        np.ones((N_V * N_W, 2)),
        np.ones(N_V * N_W),
        0.3,
        "shen-hedrick-elkins",
        tuple(slice(v * n_t, (v + 1) * n_t) for v in range(N_V)) + ((None,) if extra else ()),
        tuple(slice(v * N_C, (v + 1) * N_C) for v in range(N_V)) + ((None,) if extra else ()),
    )


def _blocks(rng, rank: int | None, extra: int = 0):
    """F_VT, X_lam, X_T block diagonal over the vehicles; [X_lam | X_T] of each vehicle of the
    given rank (None: full); ``extra`` contacts without creep after them."""
    n_c, n_t = N_V * N_C + extra, N_V * 2 * N_W
    F_VT, X_lam, X_T = np.zeros((n_c, n_t)), np.zeros((n_t, n_c)), np.zeros((n_t, n_t))
    for v in range(N_V):
        c, t = slice(v * N_C, (v + 1) * N_C), slice(v * 2 * N_W, (v + 1) * 2 * N_W)
        X = rng.normal(size=(2 * N_W, N_C + 2 * N_W))
        if rank is not None:
            X = rng.normal(size=(2 * N_W, rank)) @ rng.normal(size=(rank, N_C + 2 * N_W))
        X_lam[t, c], X_T[t, t] = 0.1 * X[:, :N_C], 0.1 * X[:, N_C:]
        F_VT[c, t] = rng.normal(size=(N_C, 2 * N_W))
    return F_VT, X_lam, X_T


def _dense_direction(cr, A, hertz, dP, dxi, dN, phi, F_VT, X_lam, X_T):
    """J d = -Phi with J assembled row by row (``_newton_creep``'s docstring)."""
    n_c, n_t = A.shape[0], X_T.shape[0]
    J = np.zeros((n_c + n_t, n_c + n_t))
    for j in range(n_c):
        if hertz[j]:
            J[j, :n_c] = dP[j] * A[j]
            J[j, j] += 1.0
            J[j, n_c:] = dP[j] * F_VT[j]
        else:
            J[j, :n_c], J[j, n_c:] = A[j] / A[j, j], F_VT[j] / A[j, j]
    D = np.zeros((n_t, n_t))
    for w in range(n_t // 2):
        D[2 * w : 2 * w + 2, 2 * w : 2 * w + 2] = dxi[w]
    EN = np.zeros((n_t, n_c))
    for k in range(n_t):
        EN[k, cr.wheel_contact[k // 2]] = dN[k // 2, k % 2]
    J[n_c:, :n_c] = -EN - D @ X_lam
    J[n_c:, n_c:] = np.eye(n_t) - D @ X_T
    return np.linalg.solve(J, -phi)


@pytest.mark.parametrize("extra", [0, 1], ids=["stacked", "indexed"])
@pytest.mark.parametrize("rank", [2, None], ids=["low-rank", "full-rank"])
def test_creep_direction_matches_dense_jacobian_solve(rank, extra):
    rng = np.random.default_rng(7)
    cr = _interface(extra)
    F_VT, X_lam, X_T = _blocks(rng, rank, extra)
    plan = creep_plan(cr, F_VT, X_lam, X_T)
    assert (plan[0].U is not None) == (rank is not None)  # the paths under test
    assert plan[0].stacked == (extra == 0)
    n_c, n_t = N_V * N_C + extra, X_T.shape[0]
    A = rng.normal(size=(n_c, n_c)) + 5.0 * np.eye(n_c)
    hertz = np.array([HERTZ, HERTZ, RIGID] * N_V + [RIGID] * extra) == HERTZ
    dP = np.where(hertz, rng.uniform(0.5, 2.0, n_c), 0.0)
    dxi = rng.normal(size=(n_t // 2, 2, 2))
    dN = rng.normal(size=(n_t // 2, 2))
    phi = rng.normal(size=n_c + n_t)
    d = creep_direction(plan, A, 1.0 / np.diag(A), hertz, np.flatnonzero(hertz), dP, dxi, dN, phi)
    ref = _dense_direction(cr, A, hertz, dP, dxi, dN, phi, F_VT, X_lam, X_T)
    assert d is not None
    np.testing.assert_allclose(d, ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref)))


@pytest.mark.parametrize("extra", [0, 1], ids=["stacked", "indexed"])
def test_creepages_equal_the_dense_products(extra):
    """``creepages`` (batched over the vehicles' blocks when they are the whole problem) against
    xi_free + X_lam lam + X_T T with the dense matrices."""
    rng = np.random.default_rng(3)
    cr = _interface(extra)
    F_VT, X_lam, X_T = _blocks(rng, 2, extra)
    plan = creep_plan(cr, F_VT, X_lam, X_T)
    lam, T, xi_free = (
        rng.normal(size=F_VT.shape[0]),
        rng.normal(size=X_T.shape[0]),
        rng.normal(size=X_T.shape[0]),
    )
    got = creepages(CreepStep(F_VT, X_lam, X_T, xi_free, T, plan=plan), lam, T)
    np.testing.assert_allclose(got, xi_free + X_lam @ lam + X_T @ T, rtol=1e-11, atol=1e-13)


def test_forces_of_wheels_and_flange_pairs_by_slices_equal_them_one_by_one():
    """``CreepInterface.forces`` with each vehicle's wheels followed by its flange pairs (taken
    by slices) against the saturation and flange laws applied to each (pseudo-)wheel alone."""
    rng = np.random.default_rng(5)
    n_v, n_w, n_fl = 3, 4, 2
    n_p = n_w + n_fl
    flange = np.tile(np.r_[np.zeros(n_w, bool), np.ones(n_fl, bool)], n_v)
    f0 = np.where(flange[:, None], 1.0, rng.uniform(5e6, 1e7, (n_v * n_p, 2)))
    N0 = np.where(flange, 1.0, rng.uniform(5e4, 8e4, n_v * n_p))
    cr = CreepInterface(
        np.arange(n_v * n_p),
        f0,
        N0,
        0.3,
        "shen-hedrick-elkins",
        tuple(slice(2 * n_p * v, 2 * n_p * (v + 1)) for v in range(n_v)),
        tuple(slice(n_p * v, n_p * (v + 1)) for v in range(n_v)),
        flange,
        0.005,
        1e8,
    )
    assert cr._blocks == (n_v, n_w, n_p)  # the path under test
    N = N0 * rng.uniform(0.5, 1.5, N0.size)
    N[1] = -1.0  # a lifted wheel
    xi = rng.normal(scale=2e-3, size=(n_v * n_p, 2))
    xi[flange] = rng.uniform(0.0, 0.01, (int(flange.sum()), 2))  # flange approaches [m]
    T, dxi, dN = cr.forces(N, xi.ravel())
    for w in range(N.size):
        if flange[w]:
            Tw, Jw = flange_forces(xi[w : w + 1], 0.005, 1e8)
            dNw = np.zeros((1, 2))
        else:
            Tw, Jw, dNw = saturated_creep_forces(
                N[w : w + 1], xi[w : w + 1], f0[w : w + 1], N0[w : w + 1], 0.3
            )
        np.testing.assert_allclose(T[2 * w : 2 * w + 2], Tw[0], rtol=1e-11, atol=1e-9)
        np.testing.assert_allclose(dxi[w], Jw[0], rtol=1e-11, atol=1e-6)
        np.testing.assert_allclose(dN[w], dNw[0], rtol=1e-11, atol=1e-15)
    assert np.all(T[2:4] == 0.0)  # the lifted wheel
