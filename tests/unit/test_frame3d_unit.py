"""Unit checks of the 3D frame element, its assembly and its input validation."""

import numpy as np
import pytest
import scipy.sparse as sp

from railvbi.bridge.beam import element_matrices, rayleigh_damping
from railvbi.bridge.frame3d import (
    FrameInputError,
    Section,
    bending_shapes,
    bending_stiffness,
    build_frame,
    element_axes,
    element_mass,
    element_stiffness,
)
from railvbi.bridge.generators import box_girder

SEC = Section(E=2.1e11, G=8.1e10, rho=7850.0, A=0.02, Iy=3.0e-4, Iz=1.2e-4, J=2.0e-4)


def _poly_columns(xi, values, deg=3):
    """Polynomial fits (exact for the cubic shape functions) of each column of ``values``."""
    return [
        np.polynomial.Polynomial.fit(xi, values[:, k], deg).convert() for k in range(values.shape[1])
    ]


@pytest.mark.parametrize("phi", [0.0, 0.37, 2.5])
def test_timoshenko_shapes_solve_the_homogeneous_equations_and_give_the_stiffness(phi):
    """Shape functions: nodal values are the identity, the shear strain v' - psi is constant and
    EI psi'' + kappa G A (v' - psi) = 0; their strain energy EI int psi'^2 + GAs int gamma^2 equals
    the closed-form stiffness."""
    l, EI = 2.0, 5.0e6
    GAs = 12 * EI / (phi * l**2) if phi else None
    xi = np.linspace(0, 1, 11)
    N, Npsi = bending_shapes(xi, l, phi)
    np.testing.assert_allclose(np.c_[N[0], Npsi[0], N[-1], Npsi[-1]].T, np.eye(4), atol=1e-14)
    pN = _poly_columns(xi * l, N)
    pP = _poly_columns(xi * l, Npsi)
    x = np.linspace(0, l, 7)
    gamma = np.array([(pN[k].deriv() - pP[k])(x) for k in range(4)])
    np.testing.assert_allclose(gamma, gamma[:, :1] * np.ones_like(x), atol=1e-12)
    if phi:
        curv2 = np.array([pP[k].deriv(2)(x) for k in range(4)])
        np.testing.assert_allclose(EI * curv2 + GAs * gamma, 0.0, atol=1e-6 * EI)
    xg, wg = np.polynomial.legendre.leggauss(6)
    xq = 0.5 * l * (xg + 1)
    dpsi = np.array([pP[k].deriv()(xq) for k in range(4)])
    K = EI * (dpsi * 0.5 * l * wg) @ dpsi.T
    if phi:
        g = np.array([(pN[k].deriv() - pP[k])(xq) for k in range(4)])
        K += GAs * (g * 0.5 * l * wg) @ g.T
    np.testing.assert_allclose(K, bending_stiffness(EI, l, phi), rtol=1e-10, atol=1e-6)


def test_euler_bernoulli_element_matches_the_2d_beam_element():
    """Without shear areas, the (w, theta_y) block equals beam.element_matrices with theta = -theta_y."""
    l = 1.7
    Kb, Mb = element_matrices(SEC.E * SEC.Iy, SEC.m, l)
    S = np.diag([1.0, -1.0, 1.0, -1.0])
    idx = np.array([2, 4, 8, 10])
    np.testing.assert_allclose(element_stiffness(SEC, l)[np.ix_(idx, idx)], S @ Kb @ S, rtol=1e-10)
    np.testing.assert_allclose(element_mass(SEC, l)[np.ix_(idx, idx)], S @ Mb @ S, rtol=1e-10)


def _rigid_modes(p1, p2):
    """Six rigid-body motions of the 12 global element DOFs (3 translations, 3 rotations)."""
    out = []
    for k in range(6):
        t, th = np.zeros(3), np.zeros(3)
        (t if k < 3 else th)[k % 3] = 1.0
        out.append(np.r_[t + np.cross(th, p1), th, t + np.cross(th, p2), th])
    return np.array(out).T


@pytest.mark.parametrize("timoshenko", [False, True])
def test_skew_element_has_six_rigid_modes_and_total_mass(timoshenko):
    """A skew element in global axes: K r = 0 for the six rigid motions, rank 6; the mass of a rigid
    translation in any direction is m l; of a rotation about the element axis (m/A) Ip l."""
    s = SEC if not timoshenko else Section(**{**SEC.__dict__, "Asy": 0.01, "Asz": 0.012})
    p1, p2 = np.array([1.0, -2.0, 0.5]), np.array([3.0, 1.0, 2.5])
    R = element_axes(p1, p2, (0.3, 0.2, 1.0))
    T = np.kron(np.eye(4), R)
    l = np.linalg.norm(p2 - p1)
    K = T.T @ element_stiffness(s, l) @ T
    M = T.T @ element_mass(s, l) @ T
    r = _rigid_modes(p1, p2)
    assert np.abs(K @ r).max() < 1e-6 * np.abs(K).max()
    assert np.linalg.matrix_rank(K, tol=1e-9 * np.abs(K).max()) == 6
    d = np.array([0.2, -0.7, 0.4]) / np.linalg.norm([0.2, -0.7, 0.4])
    tr = np.r_[d, 0, 0, 0, d, 0, 0, 0]
    assert tr @ M @ tr == pytest.approx(s.m * l, rel=1e-10)
    ax = np.r_[0, 0, 0, R[0], 0, 0, 0, R[0]]
    assert ax @ M @ ax == pytest.approx(s.torsional_inertia * l, rel=1e-10)
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


def test_rayleigh_damping_equals_the_beam_module_coefficients():
    """The frame's Rayleigh damping (own eigensolver) equals beam.rayleigh_damping on the same M, K."""
    frame = box_girder([20.0, 25.0], SEC, 6, damping_ratio=0.015)
    C_ref = rayleigh_damping(frame.M, frame.K, 0.015)
    assert abs(frame.C - C_ref).max() <= 1e-9 * abs(C_ref).max()


def test_supports_accept_names_bools_and_keywords_and_springs_add_stiffness():
    """Support specs "fixed", "pinned", DOF names and 6 bools hold the stated DOFs; a grounded spring
    adds its stiffness to the DOF's diagonal."""
    nodes = np.c_[[0.0, 1.0, 2.0, 3.0], np.zeros(4), np.zeros(4)]
    el = np.c_[[0, 1, 2], [1, 2, 3]]
    f = build_frame(
        nodes,
        el,
        SEC,
        {0: "fixed", 1: "pinned", 2: "v w rx", 3: (True, False, 0, 0, 0, 1)},
        springs=[(3, "v", 5.0e6), (3, 2, 7.0e6)],
    )
    assert (f.dof_map[0] < 0).all()
    np.testing.assert_array_equal(f.dof_map[1] < 0, [1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(f.dof_map[2] < 0, [0, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(f.dof_map[3] < 0, [1, 0, 0, 0, 0, 1])
    g = build_frame(nodes, el, SEC, {0: "fixed", 1: "pinned", 2: "v w rx", 3: (1, 0, 0, 0, 0, 1)})
    dK = (f.K - g.K).tocoo()
    assert sorted(dK.data) == [5.0e6, 7.0e6] and sp.issparse(f.M)


def test_bad_input_raises_frame_input_error():
    """Unconnected free nodes, zero-length elements, bad sections and vertical tracks are rejected
    with FrameInputError (a track in any other direction is a track: docs/formulation.md §15)."""
    nodes = np.c_[[0.0, 1.0, 2.0], np.zeros(3), np.zeros(3)]
    with pytest.raises(FrameInputError, match="node 2"):
        build_frame(nodes, [[0, 1]], SEC, {0: "fixed"})
    with pytest.raises(FrameInputError, match="zero length"):
        build_frame(nodes, [[0, 1], [1, 1]], SEC, {0: "fixed"})
    with pytest.raises(FrameInputError, match="Iy"):
        Section(E=1.0, G=1.0, rho=1.0, A=1.0, Iy=0.0, Iz=1.0, J=1.0)
    column = np.c_[np.zeros(3), np.zeros(3), [0.0, 1.0, 2.0]]
    with pytest.raises(FrameInputError, match="vertical"):
        build_frame(column, [[0, 1], [1, 2]], SEC, {0: "fixed"}, track=[0, 1, 2])
    with pytest.raises(FrameInputError, match="not joined"):
        build_frame(nodes, [[0, 1], [1, 2]], SEC, {0: "fixed"}, track=[0, 2])
    with pytest.raises(FrameInputError, match="parallel"):
        build_frame(nodes, [[0, 1], [1, 2]], SEC, {0: "fixed"}, orientation=[(1, 0, 0)] * 2)
