"""Bridges brought from other programs: assembled matrices, or modes sampled at the track nodes
(docs/formulation.md §15; SI units, x y z as the source's global axes, z up).

``MatrixModel``: K, M (and C) [N/m, kg, N s/m] as another FE program assembled them, over its
DOFs; a DOF map names the node and the DOF (u, v, w, rx, ry, rz: translations along and rotations
about the global axes) of every row; node coordinates place the track nodes. A DOF a node lacks
in the map is held (supports) or does not exist (solid elements have no rotations). The rails
follow the one rule of ``track_line``: cubic Hermite from the translations and rotations where the
track nodes have rotation DOFs, linear where they have none. Modal reduction works on it as on a
frame (``frame3d.reduce_modal``).

``TrackShapes`` with ``modal_import``: frequencies, modal damping and mode shapes sampled at the
track nodes (the track nodes' six DOFs, zero where the source gives none): u = Phi q over
pseudo-DOFs that are the track nodes' nodal DOFs, interpolated along the track by the same rule
(Hermite when the shapes carry the bending rotations ry and rz, linear otherwise; twist from the
rotations given). Mass-normalised shapes, or shapes with their modal masses m_i = phi_i^T M phi_i
(then Phi = phi / sqrt(m_i)).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from railvbi.bridge.frame3d import (
    DOF_NAMES,
    FrameInputError,
    ModalModel,
    check_track_mass,
    selection_map,
)
from railvbi.bridge.track_line import TrackLine, TrackLineError, TrackRows

SYMMETRY_TOL = 1e-9  # |A - A^T| <= SYMMETRY_TOL max|A|: symmetric to the source's round-off


class BridgeImportError(ValueError):
    """A bridge from another program that cannot be used: ``what`` names the input ("stiffness",
    "mass", "damping_matrix", "dofs", "nodes", "track", "modes", "shapes"), ``problem`` says why."""

    def __init__(self, what: str, problem: str):
        self.what, self.problem = what, problem
        super().__init__(f"{what}: {problem}")


@dataclass(frozen=True)
class MatrixModel(TrackRows):
    """A bridge given by its assembled matrices (module docstring).

    Attributes
    ----------
    node_ids : (n_nodes,) the source's node numbers
    nodes : (n_nodes, 3) coordinates [m]
    dof_map : (n_nodes, 6) matrix row of each nodal DOF (u, v, w, rx, ry, rz), -1 if none
    M, K, C : mass [kg], stiffness [N/m] and damping [N s/m] (scipy.sparse CSR, symmetric)
    damping_ratio : Rayleigh damping ratio on the first two modes [-] (0: C given or none)
    track_nodes : indices (into ``nodes``) of the track nodes in the order of travel
    rail_height : rail heads above the track line [m]
    """

    node_ids: np.ndarray
    nodes: np.ndarray
    dof_map: np.ndarray
    M: sp.csr_matrix
    K: sp.csr_matrix
    C: sp.csr_matrix
    damping_ratio: float
    track_nodes: np.ndarray
    rail_height: float = 0.0
    nodal_to_model: sp.csr_matrix = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "nodal_to_model", selection_map(self.dof_map, self.n_dof))

    @property
    def n_dof(self) -> int:
        """Number of DOFs (rows of the matrices)."""
        return self.M.shape[0]

    @property
    def n_nodes(self) -> int:
        """Number of nodes with coordinates."""
        return self.nodes.shape[0]

    @functools.cached_property
    def track_line(self) -> TrackLine:
        """The track line: Hermite where the track nodes have rotation DOFs (module docstring)."""
        nodes = self.track_nodes
        hermite = bool((self.dof_map[nodes, 3:] >= 0).any())
        return TrackLine(self.nodes[nodes], 6 * nodes[:, None] + np.arange(6), hermite)

    def expand(self, u: np.ndarray) -> np.ndarray:
        """Nodal DOFs (n_nodes, 6) from DOF values (DOFs not in the map: 0)."""
        u = np.asarray(u)
        U = self.nodal_to_model @ u.reshape(u.shape[0], -1)
        return np.asarray(U).reshape((self.n_nodes, 6) + u.shape[1:])


def _check_square(name: str, A, n: int | None) -> sp.csr_matrix:
    A = sp.csr_matrix(A, dtype=float)
    if A.shape[0] != A.shape[1]:
        raise BridgeImportError(name, f"must be square (got {A.shape[0]} x {A.shape[1]})")
    if n is not None and A.shape[0] != n:
        raise BridgeImportError(name, f"is {A.shape[0]} x {A.shape[1]}, the stiffness {n} x {n}")
    if not np.isfinite(A.data).all():
        raise BridgeImportError(name, "holds a value that is not finite (NaN or infinity)")
    A.eliminate_zeros()
    return A


def _symmetric(name: str, A: sp.csr_matrix) -> sp.csr_matrix:
    """A made exactly symmetric, (A + A^T)/2, if it is symmetric to round-off; else refused."""
    scale = float(np.abs(A.data).max(initial=0.0))
    D = (A - A.T).tocoo()
    if D.nnz and np.abs(D.data).max() > SYMMETRY_TOL * scale:
        k = int(np.argmax(np.abs(D.data)))
        i, j = int(D.row[k]), int(D.col[k])
        raise BridgeImportError(
            name,
            f"is not symmetric: entry ({i}, {j}) is {A[i, j]:.6g}, entry ({j}, {i}) {A[j, i]:.6g} "
            "(rows and columns are counted from 0)",
        )
    return sp.csr_matrix(0.5 * (A + A.T))


def dof_table(node_of_row, dof_of_row, node_ids, n: int) -> np.ndarray:
    """(n_nodes, 6) matrix row of each nodal DOF from the DOF map (one node id and one DOF name
    or index 0..5 per matrix row); refuses a map that does not match the matrices."""
    node_of_row = np.asarray(node_of_row)
    dof_of_row = list(dof_of_row)
    if node_of_row.size != n or len(dof_of_row) != n:
        raise BridgeImportError(
            "dofs", f"names {node_of_row.size} DOFs, the matrices have {n} (one line per matrix row)"
        )
    index = {int(v): i for i, v in enumerate(np.asarray(node_ids).tolist())}
    table = -np.ones((len(index), 6), dtype=int)
    for row, (node, dof) in enumerate(zip(node_of_row.tolist(), dof_of_row, strict=True)):
        k = DOF_NAMES.index(dof) if isinstance(dof, str) and dof in DOF_NAMES else dof
        if not isinstance(k, int | np.integer) or not 0 <= int(k) < 6:
            raise BridgeImportError(
                "dofs", f"row {row}: unknown DOF {dof!r} (expected one of: {', '.join(DOF_NAMES)})"
            )
        i = index.get(int(node))
        if i is None:
            raise BridgeImportError("dofs", f"row {row}: node {node} has no coordinates")
        if table[i, k] >= 0:
            raise BridgeImportError(
                "dofs", f"rows {table[i, k]} and {row} are both DOF {DOF_NAMES[k]} of node {node}"
            )
        table[i, k] = row
    return table


def build_matrix_model(
    K,
    M,
    dof_map: np.ndarray,
    node_ids,
    coordinates,
    track,
    *,
    C=None,
    rail_height: float = 0.0,
) -> MatrixModel:
    """A MatrixModel from the source's matrices, checked (``BridgeImportError`` naming the input).

    Parameters
    ----------
    K, M, C : square sparse or dense matrices of one size n (C optional: zero)
    dof_map : (n_nodes, 6) matrix row of each nodal DOF (``dof_table``)
    node_ids : (n_nodes,) node numbers; ``coordinates`` (n_nodes, 3) [m]
    track : node numbers of the track, in the order of travel
    rail_height : rail heads above the track line [m]
    """
    K = _check_square("stiffness", K, None)
    n = K.shape[0]
    M = _check_square("mass", M, n)
    K = _symmetric("stiffness", K)
    M = _symmetric("mass", M)
    if C is not None:
        C = _symmetric("damping_matrix", _check_square("damping_matrix", C, n))
    node_ids = np.asarray(node_ids)
    coords = np.asarray(coordinates, dtype=float)
    if coords.shape != (node_ids.size, 3) or not np.isfinite(coords).all():
        raise BridgeImportError("nodes", "needs finite x, y, z for every node")
    dof_map = np.asarray(dof_map, dtype=int)
    row_of = np.full(n, -1, dtype=int)
    have = dof_map >= 0
    row_of[dof_map[have]] = np.flatnonzero(have.ravel())
    diag_m, diag_k = M.diagonal(), K.diagonal()

    def where(row: int) -> str:
        node, k = divmod(int(row_of[row]), 6)
        return f"DOF {DOF_NAMES[k]} of node {node_ids[node]} (row {row})"

    bad = np.flatnonzero(diag_m < 0)
    if bad.size:
        raise BridgeImportError("mass", f"{where(bad[0])} has a negative mass {diag_m[bad[0]]:.6g}")
    bad = np.flatnonzero(~(diag_k > 0))
    if bad.size:
        raise BridgeImportError(
            "stiffness",
            f"{where(bad[0])} has no positive stiffness ({diag_k[bad[0]]:.6g}): K is singular there "
            "(an unconnected or held DOF left in the matrices)",
        )
    index = {int(v): i for i, v in enumerate(node_ids.tolist())}
    track = [int(t) for t in track]
    if len(track) < 2:
        raise BridgeImportError("track", "needs at least two nodes")
    if len(set(track)) != len(track):
        raise BridgeImportError("track", "repeats a node")
    missing = [t for t in track if t not in index]
    if missing:
        raise BridgeImportError("track", f"node {missing[0]} does not exist (it has no coordinates)")
    tn = np.array([index[t] for t in track], dtype=int)
    for a, b, ia, ib in zip(track[:-1], track[1:], tn[:-1], tn[1:], strict=True):
        ra, rb = dof_map[ia][dof_map[ia] >= 0], dof_map[ib][dof_map[ib] >= 0]
        if ra.size and rb.size and K[ra][:, rb].nnz == 0:
            raise BridgeImportError(
                "track",
                f"nodes {a} and {b} are not joined (no stiffness couples them): the track must be "
                "a chain of neighbouring deck nodes",
            )
    model = MatrixModel(
        node_ids=node_ids,
        nodes=coords,
        dof_map=dof_map,
        M=M,
        K=K,
        C=sp.csr_matrix((n, n)) if C is None else C,
        damping_ratio=0.0,
        track_nodes=tn,
        rail_height=float(rail_height),
    )
    try:
        model.track_line  # noqa: B018 - the geometry, checked now
        check_track_mass(model, tn, model.n_nodes, name=lambda i: node_ids[i])
    except (TrackLineError, FrameInputError) as exc:
        raise BridgeImportError("track", str(exc)) from None
    return model


@dataclass(frozen=True)
class TrackShapes(TrackRows):
    """The pseudo-model under imported modes: the six nodal DOFs of each track node (module
    docstring). ``present`` says which of (u, v, w, rx, ry, rz) the source gave."""

    node_ids: np.ndarray
    nodes: np.ndarray
    present: tuple[bool, ...]
    rail_height: float = 0.0
    nodal_to_model: sp.csr_matrix = field(init=False, repr=False)

    def __post_init__(self):
        n = 6 * self.nodes.shape[0]
        object.__setattr__(self, "nodal_to_model", sp.identity(n, format="csr"))

    @property
    def n_dof(self) -> int:
        """Six pseudo-DOFs per track node."""
        return 6 * self.nodes.shape[0]

    @property
    def track_nodes(self) -> np.ndarray:
        """Every node is a track node."""
        return np.arange(self.nodes.shape[0])

    @functools.cached_property
    def track_line(self) -> TrackLine:
        """Hermite when the shapes carry the bending rotations ry and rz, linear otherwise."""
        n = self.nodes.shape[0]
        nodal = 6 * np.arange(n)[:, None] + np.arange(6)
        nodal = np.where(np.asarray(self.present)[None, :], nodal, -1)
        return TrackLine(self.nodes, nodal, bool(self.present[4] and self.present[5]))


def modal_import(
    frequencies_hz,
    shapes,
    node_ids,
    coordinates,
    *,
    damping_ratios=None,
    modal_masses=None,
    rail_height: float = 0.0,
) -> ModalModel:
    """A ModalModel from modes computed elsewhere (module docstring).

    Parameters
    ----------
    frequencies_hz : (n_modes,) natural frequencies [Hz], > 0
    shapes : (n_modes, n_track, 6) mode shapes at the track nodes in the order of travel
        (u, v, w [m], rx, ry, rz [rad] per unit modal coordinate); NaN where the source gives none
        (a whole column: w is required; ry and rz both or neither)
    node_ids, coordinates : the track nodes' numbers and (n_track, 3) coordinates [m]
    damping_ratios : (n_modes,) modal damping ratios [-] (None: undamped)
    modal_masses : (n_modes,) phi_i^T M phi_i [kg] of the shapes as given (None: mass-normalised)
    rail_height : rail heads above the track line [m]
    """
    f = np.asarray(frequencies_hz, dtype=float)
    S = np.asarray(shapes, dtype=float)
    n_m = f.size
    if f.ndim != 1 or n_m == 0 or not (np.isfinite(f).all() and (f > 0).all()):
        raise BridgeImportError("modes", "frequencies must be finite and > 0 [Hz]")
    coords = np.asarray(coordinates, dtype=float)
    n_t = coords.shape[0]
    if S.shape != (n_m, n_t, 6):
        raise BridgeImportError("shapes", f"need every mode at every track node ({n_m} x {n_t})")
    present = ~np.isnan(S).all(axis=(0, 1))
    partial = np.isnan(S[..., present]).any(axis=(0, 1))
    if partial.any():
        k = int(np.flatnonzero(present)[np.flatnonzero(partial)[0]])
        raise BridgeImportError("shapes", f"column {DOF_NAMES[k]} is missing for some modes or nodes")
    if not present[2]:
        raise BridgeImportError("shapes", "missing column w (the vertical mode shape)")
    if present[4] != present[5]:
        k = 5 if present[4] else 4
        raise BridgeImportError(
            "shapes", f"missing column {DOF_NAMES[k]}: give both bending rotations ry, rz or neither"
        )
    zeta = np.zeros(n_m) if damping_ratios is None else np.asarray(damping_ratios, dtype=float)
    if zeta.shape != (n_m,) or not (np.isfinite(zeta).all() and (zeta >= 0).all() and (zeta < 1).all()):
        raise BridgeImportError("modes", "damping ratios must lie in [0, 1)")
    Phi = np.nan_to_num(S, nan=0.0)
    if modal_masses is not None:
        mm = np.asarray(modal_masses, dtype=float)
        if mm.shape != (n_m,) or not (np.isfinite(mm).all() and (mm > 0).all()):
            raise BridgeImportError("modes", "modal masses must be finite and > 0 [kg]")
        Phi = Phi / np.sqrt(mm)[:, None, None]
    order = np.argsort(f, kind="stable")
    f, zeta, Phi = f[order], zeta[order], Phi[order]
    full = TrackShapes(np.asarray(node_ids), coords, tuple(bool(p) for p in present), float(rail_height))
    try:
        full.track_line  # noqa: B018 - the geometry, checked now
    except TrackLineError as exc:
        raise BridgeImportError("track", str(exc)) from None
    omega = 2 * np.pi * f
    return ModalModel(
        full=full,
        Phi=Phi.reshape(n_m, 6 * n_t).T.copy(),
        omega=omega,
        M=sp.identity(n_m, format="csr"),
        K=sp.diags(omega**2).tocsr(),
        C=sp.diags(2 * zeta * omega).tocsr(),
        damping_ratios=zeta,
    )
