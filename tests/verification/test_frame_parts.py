"""The parts an imported bridge brings, against closed forms: rigid links and equal-DOF constraints,
two-node links in turned axes, nodal masses, the torsional-mass conventions, massless DOFs, and
the one rail-interpolation rule on tracks that are not straight along +x."""

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from railvbi.bridge.frame3d import (
    Constraint,
    FrameInputError,
    Link,
    Section,
    build_frame,
    link_axes,
    lowest_modes,
    modes,
)
from railvbi.bridge.imported import modal_import
from railvbi.bridge.track_line import TrackLine

SEC = Section(E=2.1e11, G=8.1e10, rho=7850.0, A=0.02, Iy=3.0e-4, Iz=1.2e-4, J=2.0e-4)


def _static(frame, node, force):
    F = np.zeros(frame.n_dof)
    F += frame.nodal_to_model[6 * node : 6 * node + 6].T @ np.asarray(force, float)
    return frame.expand(spla.spsolve(frame.K.tocsc(), F))


def test_rigid_link_carries_a_lateral_load_through_its_lever_arm():
    """Cantilever along x (L = 4 m, clamped at node 0), a slave node h = 1.5 m above its tip on a
    rigid link: a lateral load P on the slave bends the cantilever (P L^3 / (3 E Iz)) and twists
    it (T = P h), so the slave moves by P L^3 / (3 E Iz) + P h^2 L / (G J), exact to 1e-10."""
    L, h, P = 4.0, 1.5, 1.0e3
    nodes = np.array([[0, 0, 0], [L / 2, 0, 0], [L, 0, 0], [L, 0, h]], float)
    frame = build_frame(
        nodes, [[0, 1], [1, 2]], SEC, {0: "fixed"}, constraints=[Constraint("rigid", 2, 3)]
    )
    assert (frame.dof_map[3] < 0).all()  # the slave's DOFs are eliminated
    U = _static(frame, 3, (0, P, 0, 0, 0, 0))
    s = SEC
    expect = P * L**3 / (3 * s.E * s.Iz) + P * h * h * L / (s.G * s.J)
    assert U[3, 1] == pytest.approx(expect, rel=1e-10)
    assert U[3, 3] == pytest.approx(U[2, 3], rel=1e-10)  # the same rotation
    assert abs(frame.K - frame.K.T).max() == 0.0  # exact: made symmetric by construction


def test_equal_dof_constraint_shares_a_tip_load_between_two_cantilevers():
    """Two equal parallel cantilevers whose tips are tied in w (equalDOF w): a vertical tip load on
    one deflects both by P L^3 / (6 E Iy), half the single cantilever's, exact to 1e-10; their
    other DOFs stay independent (no lateral coupling)."""
    L, P = 3.0, 2.0e3
    nodes = np.array([[0, 0, 0], [L, 0, 0], [0, 2, 0], [L, 2, 0]], float)
    frame = build_frame(
        nodes,
        [[0, 1], [2, 3]],
        SEC,
        {0: "fixed", 2: "fixed"},
        constraints=[Constraint("equal", 1, 3, ("w",))],
    )
    U = _static(frame, 1, (0, P, P, 0, 0, 0))
    assert U[1, 2] == pytest.approx(P * L**3 / (6 * SEC.E * SEC.Iy), rel=1e-10)
    assert U[3, 2] == pytest.approx(U[1, 2], rel=1e-10)
    assert U[1, 1] == pytest.approx(P * L**3 / (3 * SEC.E * SEC.Iz), rel=1e-10)
    assert abs(U[3, 1]) < 1e-14


def test_link_in_turned_axes_and_nodal_mass_give_the_closed_form_stiffness_and_frequency():
    """A node on a link (zeroLength) to a held node, axes x' = (1, 1, 0)/sqrt 2, y' in the
    x-y plane: its static displacement is R^T diag(1/k) R F, and with a nodal mass m the lowest
    mode is sqrt(k_min / m) (translations; rotations with their own stiffness and inertia)."""
    k = (2.0e6, 5.0e6, 9.0e6, 1.0e6, 2.0e6, 3.0e6)
    axes = link_axes((1.0, 1.0, 0.0), (-1.0, 1.0, 0.0))
    nodes = np.array([[0, 0, 0], [0, 0, 0.0]])
    m = 500.0
    frame = build_frame(
        nodes,
        [],
        SEC,
        {0: "fixed"},
        links=[Link(0, 1, k, axes)],
        masses={1: (m, m, m, 10.0, 20.0, 30.0)},
    )
    R = np.asarray(axes)
    F = np.array([1.0e3, -2.0e3, 3.0e3])
    U = _static(frame, 1, np.r_[F, 0, 0, 0])
    np.testing.assert_allclose(U[1, :3], R.T @ np.diag(1 / np.array(k[:3])) @ R @ F, rtol=1e-10)
    f = modes(frame, 1)[0][0]
    assert f == pytest.approx(np.sqrt(min(k[:3]) / m) / (2 * np.pi), rel=1e-10)


@pytest.mark.parametrize("convention", ["polar", "J"])
def test_torsional_mass_convention_sets_the_torsion_frequencies(convention):
    """A shaft held in torsion at both ends (40 elements, 30 m): f_1 = (1 / (2 L)) sqrt(G J / i)
    with i = (m/A) Ip ("polar") or (m/A) J ("J", OpenSees's -cMass), within 0.1%."""
    sec = Section(
        E=3.45e10, G=1.44e10, rho=2500.0, A=4.8, Iy=50.0, Iz=80.0, J=0.5, torsional_mass=convention
    )
    L, n = 30.0, 40
    nodes = np.c_[np.linspace(0, L, n + 1), np.zeros(n + 1), np.zeros(n + 1)]
    sup = {0: "fixed", n: "u v w rx"}
    sup.update({i: "u v w ry rz" for i in range(1, n)})  # only twist is free
    frame = build_frame(nodes, np.c_[np.arange(n), np.arange(1, n + 1)], sec, sup)
    inertia = sec.m / sec.A * (sec.J if convention == "J" else sec.Iy + sec.Iz)
    f1 = modes(frame, 1)[0][0]
    assert f1 == pytest.approx(np.sqrt(sec.G * sec.J / inertia) / (2 * L), rel=1e-3)


def test_massless_dofs_off_the_track_are_allowed_and_on_the_track_refused():
    """A girder on a massless bearing node (a vertical link to a node whose w alone is free): the
    modes from the dense pencil (M, K + M) equal shift-invert Lanczos's to 1e-10, and the lowest
    equals the girder's on the two springs in series (a grounded spring of k k_g/(k + k_g) at
    mid-span; the bearing node's own stiffness k_g) to 1e-10; a massless track is refused."""
    n = 8
    nodes = np.c_[np.linspace(0, 16.0, n + 1), np.zeros(n + 1), np.zeros(n + 1)]
    el = np.c_[np.arange(n), np.arange(1, n + 1)]
    sup = {0: "pinned", n: "v w rx"}
    k, kg = 4.0e7, 6.0e7
    with_node = build_frame(
        np.r_[nodes, [[8.0, 0.0, 0.0]]],
        el,
        SEC,
        {**sup, n + 1: "u v rx ry rz"},
        springs=[(n + 1, "w", kg)],
        links=[Link(4, n + 1, (0.0, 0.0, k, 0.0, 0.0, 0.0))],
        track=range(n + 1),
    )
    assert with_node.M.diagonal().min() == 0.0
    w_dense = lowest_modes(with_node.M, with_node.K, 5)[0]
    from railvbi.bridge.eigen import lowest_eigenpairs

    w_sparse = lowest_eigenpairs(with_node.K, with_node.M, 5, sigma=-1.0, vectors=False)
    np.testing.assert_allclose(w_dense, w_sparse, rtol=1e-10)
    series = build_frame(nodes, el, SEC, sup, springs=[(4, "w", k * kg / (k + kg))], track=range(n + 1))
    np.testing.assert_allclose(w_dense, lowest_modes(series.M, series.K, 5)[0], rtol=1e-10)
    massless = Section(**{**SEC.__dict__, "mass_per_length": 0.0})
    with pytest.raises(FrameInputError, match="of track node 0 has no mass"):
        build_frame(
            nodes, el, massless, sup, masses={i: 100.0 for i in range(n + 1)}, track=range(n + 1)
        )


def _chain(angle_deg: float, n: int = 6, curved: bool = False):
    """Track points along direction angle (in plan) or on an arc of 40 m radius."""
    if curved:
        phi = np.linspace(0.0, 0.6, n + 1)
        return np.c_[40 * np.sin(phi), 40 * (1 - np.cos(phi)), 0.3 * phi]
    a = np.radians(angle_deg)
    s = np.linspace(0.0, 12.0, n + 1) ** 1.1
    return np.c_[s * np.cos(a), s * np.sin(a), 0.05 * s]


@pytest.mark.parametrize("curved", [False, True])
def test_rail_points_on_a_track_not_along_x_follow_rigid_body_motion(curved):
    """On a skew straight chain (30 degrees in plan, on a grade) and on a chain curved in plan,
    a rigid motion t + theta x r of the deck moves every rail point (arc length s, offset e along
    n_y, height h along n_z of its segment) by the projection of t + theta x (p(s) + e n_y + h n_z)
    on the contact direction, to 1e-10; Hermite (rotations) and linear rows alike."""
    P = _chain(30.0, curved=curved)
    n = P.shape[0]
    t = np.array([1e-3, -2e-3, 3e-3])
    th = np.array([2e-4, -3e-4, 5e-4])
    U = np.c_[t + np.cross(th, P), np.tile(th, (n, 1))].ravel()
    for hermite in (True, False):
        line = TrackLine(P, 6 * np.arange(n)[:, None] + np.arange(6), hermite)
        s = np.linspace(0.0, line.length, 37)
        e, h = 0.75, 1.2
        seg = np.clip(np.searchsorted(line.s_nodes, s, side="right") - 1, 0, n - 2)
        F = line.frames[seg]
        xi = (s - line.s_nodes[seg]) / np.diff(line.s_nodes)[seg]
        p = P[seg] + xi[:, None] * (P[seg + 1] - P[seg])
        r = p + e * F[:, 1] + h * F[:, 2]
        move = t + np.cross(th, r)
        for k, d in enumerate("xyz"):
            idx, vals = line.rows(s, e, h, d)
            got = (vals * U[idx]).sum(1)
            np.testing.assert_allclose(got, np.einsum("ni,ni->n", move, F[:, k]), rtol=1e-10, atol=1e-16)


def test_hermite_rows_on_a_skew_track_are_exact_for_cubic_bending():
    """Along a straight chain at 30 degrees in plan, nodal values of a cubic deflection w(s) and
    lateral v(s) (with their slopes as rotations about the track frame's axes) are interpolated
    exactly between the nodes by the Hermite rows, and linearly (exact at the nodes) without
    rotations."""
    P = _chain(30.0)
    n = P.shape[0]
    line = TrackLine(P, 6 * np.arange(n)[:, None] + np.arange(6), True)
    F = line.frames[0]
    t, ny, nz = F
    s_n = line.s_nodes
    w = np.polynomial.Polynomial([1e-3, -2e-4, 3e-5, -4e-6])
    v = np.polynomial.Polynomial([-5e-4, 1e-4, 2e-5, 3e-6])
    disp = w(s_n)[:, None] * nz + v(s_n)[:, None] * ny
    # slopes: dw/ds = -theta . n_y (right hand rule about n_y), dv/ds = theta . n_z
    theta = -w.deriv()(s_n)[:, None] * ny + v.deriv()(s_n)[:, None] * nz
    U = np.c_[disp, theta].ravel()
    s = np.linspace(0, line.length, 41)
    idx, vals = line.rows(s, 0.0, 0.0, "z")
    np.testing.assert_allclose((vals * U[idx]).sum(1), w(s), rtol=1e-10, atol=1e-17)
    idx, vals = line.rows(s, 0.0, 0.0, "y")
    np.testing.assert_allclose((vals * U[idx]).sum(1), v(s), rtol=1e-10, atol=1e-17)
    linear = TrackLine(P, 6 * np.arange(n)[:, None] + np.arange(6), False)
    idx, vals = linear.rows(s_n, 0.0, 0.0, "z")
    np.testing.assert_allclose((vals * U[idx]).sum(1), w(s_n), rtol=1e-10)


def test_a_frame_on_a_curved_track_carries_contacts_along_the_arc():
    """A girder curved in plan (an arc of 40 m radius in 12 straight elements): the track length
    is the chord polygon's; a unit vertical rail load at the arc's mid-point deflects the rail
    there by W^T K^-1 W > 0, and a load at s beyond the end gives a zero row."""
    phi = np.linspace(0.0, 0.9, 13)
    P = np.c_[40 * np.sin(phi), 40 * (1 - np.cos(phi)), np.zeros(13)]
    frame = build_frame(
        P, np.c_[np.arange(12), np.arange(1, 13)], SEC, {0: "fixed", 12: "fixed"}, track=range(13)
    )
    chord = np.linalg.norm(np.diff(P, axis=0), axis=1).sum()
    assert frame.length == pytest.approx(chord, rel=1e-11)
    W = frame.interpolation_matrix([chord / 2, chord + 1.0], 0.75, 0.0, "z").toarray()
    assert not W[:, 1].any()
    assert W[:, 0] @ spla.spsolve(frame.K.tocsc(), W[:, 0]) > 0.0


def test_imported_modes_without_rotations_interpolate_linearly():
    """Imported modes with w only: the rows are the linear interpolation of the nodal shapes
    between track nodes (exact for a linear shape), and the modal model's frequencies are the
    file's."""
    pts = np.c_[np.linspace(0, 20.0, 5), np.zeros(5), np.zeros(5)]
    S = np.full((2, 5, 6), np.nan)
    S[:, :, 2] = [[0.0, 0.25, 0.5, 0.75, 1.0], [1.0, 1.0, 1.0, 1.0, 1.0]]
    model = modal_import([2.0, 5.0], S, range(5), pts, damping_ratios=[0.01, 0.02])
    x = np.array([3.0, 11.0, 17.5])
    dofs, vals = model.rail_interpolation(x, 0.0, 0.0, "z")
    np.testing.assert_allclose(vals[:, 0], x / 20.0, rtol=1e-10)
    np.testing.assert_allclose(vals[:, 1], 1.0, rtol=1e-10)
    np.testing.assert_allclose(model.omega / (2 * np.pi), [2.0, 5.0], rtol=1e-11)


def test_a_track_node_that_is_a_rigid_link_slave_gives_the_rows_of_its_master():
    """A girder over a pier whose cap node sits 1.2 m below the girder's mid node, joined by a
    rigid link, once with the girder node as the slave (its rail rows then combine the cap's six
    DOFs: 12 k wide rows) and once as the master: the same frequencies and the same static rail
    deflections W^T K^-1 W under unit rail loads (vertical at e = 0.75 m, lateral at h = 1.8 m)
    along the track, to 1e-9."""
    n = 8
    nodes = np.c_[np.linspace(0.0, 24.0, n + 1), np.zeros(n + 1), np.zeros(n + 1)]
    nodes = np.r_[nodes, [[12.0, 0.0, -1.2], [12.0, 0.0, -9.0]]]
    cap, base = n + 1, n + 2
    el = [[i, i + 1] for i in range(n)] + [[base, cap]]
    sup = {0: "u v w rx", n: "v w rx", base: "fixed"}
    models = {
        slave_is_track: build_frame(
            nodes,
            el,
            SEC,
            sup,
            constraints=[Constraint("rigid", cap, 4) if slave_is_track else Constraint("rigid", 4, cap)],
            track=range(n + 1),
            rail_height=1.8,
        )
        for slave_is_track in (True, False)
    }
    a, b = models[True], models[False]
    assert a.contact_rows([12.0])[0].shape[1] > 12 and b.contact_rows([12.0])[0].shape[1] == 12
    np.testing.assert_allclose(modes(a, 8)[0], modes(b, 8)[0], rtol=1e-9)
    s = np.linspace(0.5, 23.5, 17)
    for d, e in (("z", 0.75), ("y", 0.0)):
        flex = []
        for m in (a, b):
            W = m.interpolation_matrix(s, e, 1.8 if d == "y" else 0.0, d).toarray()
            flex.append(np.einsum("ij,ij->j", W, spla.spsolve(m.K.tocsc(), W)))
        np.testing.assert_allclose(flex[0], flex[1], rtol=1e-9)
