"""3D frame finite elements for bridge models (x along the track, y to the left, z up; SI units).

Element
-------
Two nodes, six DOFs per node in the order (u, v, w, theta_x, theta_y, theta_z): translations along and
rotations about the axes (right-hand rule). The 12 element DOFs are node 1's six, then node 2's.
Local axes: x' from node 1 to node 2; the orientation vector ``ref`` lies in the local x'-z' plane on
the +z' side, so that

    z' = (ref - (ref . x') x') / |...|,   y' = z' x x'.

Default ``ref``: global z for non-vertical members (a deck along +x then has local = global axes) and
global x for vertical members (|x' x e_z| < 1e-6; for a member along +z: y' = -e_y, z' = e_x). Iy and
Iz are the second moments about y' and z': Iy governs bending in the x'-z' plane (w, theta_y), Iz in
the x'-y' plane (v, theta_z). With ``R`` = [x'; y'; z'] (rows), local DOFs are u_loc = T u_glob,
T = diag(R, R, R, R), and K = T^T K_loc T, M = T^T M_loc T.

Local stiffness (Przemieniecki, Theory of Matrix Structural Analysis, 1968, §5.4):

    axial  EA/l [[1, -1], [-1, 1]]           on (u1, u2)
    torsion GJ/l [[1, -1], [-1, 1]]          on (theta_x1, theta_x2)
    bending EI/((1 + phi) l^3) [[12, 6l, -12, 6l], [6l, (4+phi) l^2, -6l, (2-phi) l^2],
                                [-12, -6l, 12, -6l], [6l, (2-phi) l^2, -6l, (4+phi) l^2]]
            on q = (v1, theta_z1, v2, theta_z2) with EIz, phi_y = 12 E Iz / (G Asy l^2),
            and on q = (w1, -theta_y1, w2, -theta_y2) with EIy, phi_z = 12 E Iy / (G Asz l^2)
            (dv/dx = +theta_z, but dw/dx = -theta_y; phi = 0 without shear areas: Euler-Bernoulli).

Asy is the shear area for shear forces along y' (kappa A), Asz along z'.

Consistent mass from the same interpolation (m = mass per length, I_m = m/A = mass density of the
section's area, so that extra mass given by ``mass_per_length`` is spread like the section):

    axial    m l/6 [[2, 1], [1, 2]]          torsion  (m/A) Ip l/6 [[2, 1], [1, 2]]
    bending  m int N^T N dx  (+ (m/A) I int Npsi^T Npsi dx if ``rotary_inertia``)

with the exact static Timoshenko shape functions of a two-node element (Friedman & Kosmatka 1993,
Computers & Structures 47; Hermite cubics when phi = 0), xi = x/l:

    N1 = (1 - 3xi^2 + 2xi^3 + phi (1 - xi)) / (1+phi)     N3 = (3xi^2 - 2xi^3 + phi xi) / (1+phi)
    N2 = l (xi - (2 + phi/2) xi^2 + xi^3 + phi xi/2) / (1+phi)
    N4 = l (xi^3 - (1 - phi/2) xi^2 - phi xi/2) / (1+phi)
    Npsi1 = 6 (xi^2 - xi) / ((1+phi) l)                   Npsi3 = -Npsi1
    Npsi2 = (3xi^2 - (4+phi) xi + 1 + phi) / (1+phi)      Npsi4 = (3xi^2 - (2-phi) xi) / (1+phi)

integrated by 4-point Gauss quadrature (exact: the integrands are polynomials of degree 6). At phi = 0
this is the classical m l/420 [[156, 22l, 54, -13l], ...] matrix of beam.py.

Nodal masses, springs, bearings and constraints
-----------------------------------------------
Nodal masses add (m_x, m_y, m_z, J_xx, J_yy, J_zz) [kg, kg m^2] to the diagonal of a node's six
DOFs. Grounded springs add a stiffness to one global DOF. A ``Link`` (a two-node spring or bearing,
OpenSees ``zeroLength``) with axes R = [x'; y'; z'] and six stiffnesses k resists the relative
motion of its nodes a, b: K_link = B^T diag(R, R)^T diag(k) diag(R, R) B, B = [-I, I] (no lever arm
between the nodes: join offset nodes by a rigid link). A ``Constraint`` ties a slave node's DOFs to
a master's: "rigid" (OpenSees ``rigidLink beam``) u_s = u_m + theta_m x (x_s - x_m),
theta_s = theta_m; "equal" (OpenSees ``equalDOF``) the named DOFs equal. Constraints are
eliminated by a transformation U = T q (master-slave elimination: slave DOFs are rows of T that
combine their master's DOFs, held DOFs empty rows), so K = T^T K_U T and M = T^T M_U T stay
symmetric and sparse.

Torsional mass: the mass moment of inertia about the element axis per length is (m/A) Ip with
``torsional_mass = "polar"`` (Ip = Iy + Iz unless given: the polar moment of the section, the
default) or (m/A) J with ``torsional_mass = "J"`` (the torsion constant: OpenSees's consistent mass,
``-cMass``, of elasticBeamColumn and ElasticTimoshenkoBeam). For a closed box the two differ by
Ip/J (1.94^2 on the generators' box girder).

Rail contacts (docs/formulation.md §5, §15)
----------------------------
The track runs along a chain of deck nodes, consecutive ones joined by an element, in any direction
but vertical; the track coordinate is the arc length along the chain. Rails are rigid offsets of
the track line, interpolated by the one rule of ``track_line`` (the element's own shape functions in
its principal axes, projected on the track frame), so for a chain straight along +x with local
z' = global z a rail point at lateral offset e (+y, left) and height h (+z) moves by

    w = N_w . (w1, -theta_y1, w2, -theta_y2) + e (L1 theta_x1 + L2 theta_x2)       direction "z"
    v = N_v . (v1, theta_z1, v2, theta_z2)   - h (L1 theta_x1 + L2 theta_x2)       direction "y"
    u = L1 u1 + L2 u2 + h (L1 theta_y1 + L2 theta_y2) - e (L1 theta_z1 + L2 theta_z2)  direction "x"

(N the element's own bending shape functions above, Hermite cubics for Euler-Bernoulli decks;
L1 = 1 - xi, L2 = xi linear for torsion; theta x r of a rigid rotation). That row, transposed, is the
contact's column of W^B, so a unit contact force does virtual work equal to the rail-point displacement.

Rows come as ``(dofs, vals)``, each (n_contacts, n_cols), the convention of ``beam.BeamModel``:
``(vals * u[dofs]).sum(1)`` is the rail displacement; held DOFs are mapped to index 0 with value 0, and
positions off the deck (x < 0 or x > L, the rigid approaches) give all-zero rows. ``FrameModel`` rows
have n_cols = 12 k (two nodes x six DOFs x the most free DOFs a track DOF depends on: 1 without
constraints on the track nodes); ``ModalModel`` rows are dense over the modal coordinates,
n_cols = n_modes with ``dofs[i] = arange(n_modes)``. Both models offer ``interpolation_matrix``, the
sparse W^B (n_dof, n_contacts) for the same contacts, and ``interpolation(x)``, the vertical centre line
(e = h = 0), which is what ``beam.BeamModel.interpolation`` is for the 2D beam.

Bridge-solver protocol (``solver.BridgeSolver``), the same on both models as on ``beam.BeamModel``:
``M``, ``C``, ``K``, ``n_dof``, ``contact_rows(x, kinds, offsets)`` (kinds "z" / "y" per contact,
lateral offsets, heights = the model's ``rail_height``), ``monitor_rows(x, component)``,
``monitor_components`` = ("z", "y") and ``track_dofs`` (free DOFs of the track nodes; every modal
coordinate for a ModalModel). The solver handles both row widths (12 k sparse / n_modes dense) alike.

Damping: Rayleigh C = alpha M + beta K with one ratio on the first two modes (the coefficients of
``beam.rayleigh_damping``; frequencies from this module's sparse eigensolver, as the dense one in beam.py
is too slow for thousands of DOFs; a test checks both give the same C).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from railvbi.bridge.eigen import check_eigenpairs, lowest_eigenpairs
from railvbi.bridge.track_line import (
    TrackLine,
    TrackLineError,
    TrackRows,
    bending_shapes,
    rows_to_matrix,
)

DOF_NAMES = ("u", "v", "w", "rx", "ry", "rz")
"""Names of the six DOFs of a node, in their order: translations x, y, z and rotations about x, y, z."""

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(4)
_GAUSS_XI = 0.5 * (_GAUSS_X + 1.0)
_GAUSS_WXI = 0.5 * _GAUSS_W
_S = np.diag([1.0, -1.0, 1.0, -1.0])  # (w, theta_y) -> (w, dw/dx) plane coordinates
_IDX_V = np.array([1, 5, 7, 11])  # v1, theta_z1, v2, theta_z2
_IDX_W = np.array([2, 4, 8, 10])  # w1, theta_y1, w2, theta_y2
DENSE_EIGEN_MAX = 500  # free DOFs up to which the dense eigensolver is used
TORSIONAL_MASS = ("polar", "J")


class FrameInputError(ValueError):
    """A frame model cannot be built from the given nodes, elements, sections or supports."""


@dataclass(frozen=True)
class Section:
    """Cross-section and material of a frame element.

    Attributes
    ----------
    E, G : Young's and shear moduli [Pa]
    rho : density [kg/m^3]
    A : area [m^2]
    Iy, Iz : second moments of area about the local y' and z' axes [m^4] (module docstring)
    J : torsion constant [m^4]
    mass_per_length : mass per length [kg/m] overriding rho A (e.g. to add ballast and track)
    Ip : polar moment [m^4] for the torsional rotary inertia (m/A) Ip [kg m]; default Iy + Iz
    Asy, Asz : shear areas kappa A [m^2] for shear along y' and z' (Timoshenko); None = Euler-Bernoulli
    rotary_inertia : include the rotary inertia of bending (m/A) I [kg m] in the consistent mass
    torsional_mass : "polar" ((m/A) Ip, the default) or "J" ((m/A) J, OpenSees's -cMass convention)
    """

    E: float
    G: float
    rho: float
    A: float
    Iy: float
    Iz: float
    J: float
    mass_per_length: float | None = None
    Ip: float | None = None
    Asy: float | None = None
    Asz: float | None = None
    rotary_inertia: bool = False
    torsional_mass: str = "polar"

    def __post_init__(self):
        for name in ("E", "G", "A", "Iy", "Iz", "J"):
            if not getattr(self, name) > 0.0:
                raise FrameInputError(f"Section.{name} must be positive, got {getattr(self, name)}")
        if self.rho < 0.0 or (self.mass_per_length is not None and self.mass_per_length < 0.0):
            raise FrameInputError("Section.rho and mass_per_length must not be negative")
        for name in ("Ip", "Asy", "Asz"):
            value = getattr(self, name)
            if value is not None and not value > 0.0:
                raise FrameInputError(f"Section.{name} must be positive or None, got {value}")
        if self.torsional_mass not in TORSIONAL_MASS:
            raise FrameInputError(
                f"Section.torsional_mass must be one of {', '.join(TORSIONAL_MASS)}, "
                f"got {self.torsional_mass!r}"
            )

    @property
    def m(self) -> float:
        """Mass per length [kg/m]."""
        return self.rho * self.A if self.mass_per_length is None else float(self.mass_per_length)

    @property
    def polar(self) -> float:
        """Polar moment used for the torsional rotary inertia [m^4]."""
        return self.Iy + self.Iz if self.Ip is None else float(self.Ip)

    @property
    def torsional_inertia(self) -> float:
        """Mass moment of inertia about the element axis per length [kg m]: (m/A) Ip
        (``torsional_mass = "polar"``) or (m/A) J (``"J"``, OpenSees's -cMass)."""
        return self.m / self.A * (self.J if self.torsional_mass == "J" else self.polar)

    def phi(self, l: float) -> tuple[float, float]:
        """Shear parameters (phi_y, phi_z) = 12 E (Iz, Iy) / (G (Asy, Asz) l^2) for length ``l`` [m]."""
        py = 0.0 if self.Asy is None else 12.0 * self.E * self.Iz / (self.G * self.Asy * l * l)
        pz = 0.0 if self.Asz is None else 12.0 * self.E * self.Iy / (self.G * self.Asz * l * l)
        return py, pz


# --------------------------------------------------------------------------------------------------
# element


def bending_stiffness(EI: float, l: float, phi: float) -> np.ndarray:
    """Bending stiffness on plane coordinates (v1, psi1, v2, psi2) (module docstring)."""
    return (EI / ((1.0 + phi) * l**3)) * np.array(
        [
            [12, 6 * l, -12, 6 * l],
            [6 * l, (4 + phi) * l**2, -6 * l, (2 - phi) * l**2],
            [-12, -6 * l, 12, -6 * l],
            [6 * l, (2 - phi) * l**2, -6 * l, (4 + phi) * l**2],
        ]
    )


def _bending_mass(m: float, mr: float, l: float, phi: float) -> np.ndarray:
    """m int N^T N + mr int Npsi^T Npsi over the element, plane coordinates (4-point Gauss)."""
    N, Npsi = bending_shapes(_GAUSS_XI, l, phi)
    w = _GAUSS_WXI * l
    out = m * (N.T * w) @ N
    if mr:
        out += mr * (Npsi.T * w) @ Npsi
    return out


def element_stiffness(section: Section, l: float) -> np.ndarray:
    """12 x 12 local stiffness of an element of length ``l`` [m] (module docstring) [N/m, N, N m]."""
    s = section
    py, pz = s.phi(l)
    K = np.zeros((12, 12))
    K[np.ix_([0, 6], [0, 6])] = s.E * s.A / l * np.array([[1, -1], [-1, 1]])
    K[np.ix_([3, 9], [3, 9])] = s.G * s.J / l * np.array([[1, -1], [-1, 1]])
    K[np.ix_(_IDX_V, _IDX_V)] = bending_stiffness(s.E * s.Iz, l, py)
    K[np.ix_(_IDX_W, _IDX_W)] = _S @ bending_stiffness(s.E * s.Iy, l, pz) @ _S
    return K


def element_mass(section: Section, l: float) -> np.ndarray:
    """12 x 12 local consistent mass of a frame element of length ``l`` [m] (module docstring) [kg]."""
    s = section
    py, pz = s.phi(l)
    dens = s.m / s.A  # mass per length per unit area [kg/m^3]
    M = np.zeros((12, 12))
    pair = np.array([[2.0, 1.0], [1.0, 2.0]]) * (l / 6.0)
    M[np.ix_([0, 6], [0, 6])] = s.m * pair
    M[np.ix_([3, 9], [3, 9])] = s.torsional_inertia * pair
    ry = dens * s.Iz if s.rotary_inertia else 0.0
    rz = dens * s.Iy if s.rotary_inertia else 0.0
    M[np.ix_(_IDX_V, _IDX_V)] = _bending_mass(s.m, ry, l, py)
    M[np.ix_(_IDX_W, _IDX_W)] = _S @ _bending_mass(s.m, rz, l, pz) @ _S
    return M


def default_orientation(ex) -> tuple[float, float, float]:
    """The default orientation vector of an element along unit ``ex``: global z, or global x for
    a vertical member (|ex x e_z| < 1e-6)."""
    if np.linalg.norm(np.cross(ex, (0.0, 0.0, 1.0))) < 1e-6:
        return (1.0, 0.0, 0.0)
    return (0.0, 0.0, 1.0)


def element_axes(p1, p2, ref=None) -> np.ndarray:
    """Rotation R = [x'; y'; z'] (rows, unit vectors) of an element from ``p1`` to ``p2`` [m].

    ``ref`` is the orientation vector in the local x'-z' plane (module docstring); None gives global z,
    or global x for vertical members.
    """
    d = np.asarray(p2, dtype=float) - np.asarray(p1, dtype=float)
    l = np.linalg.norm(d)
    if not l > 0.0:
        raise FrameInputError(f"element from {p1} to {p2} has zero length")
    ex = d / l
    if ref is None or np.all(np.isnan(np.asarray(ref, dtype=float))):
        ref = default_orientation(ex)
    ref = np.asarray(ref, dtype=float)
    ez = ref - (ref @ ex) * ex
    nz = np.linalg.norm(ez)
    if nz < 1e-9 * max(float(np.linalg.norm(ref)), 1e-300):
        raise FrameInputError(f"orientation vector {ref} is parallel to the element axis {ex}")
    ez /= nz
    ey = np.cross(ez, ex)
    return np.array([ex, ey, ez])


def _transformation(R: np.ndarray) -> np.ndarray:
    """T = diag(R, R, R, R) (12 x 12), local = T global."""
    return np.kron(np.eye(4), R)


# --------------------------------------------------------------------------------------------------
# supports


def _held_mask(spec) -> np.ndarray:
    """Six booleans from a support spec: "fixed", "pinned", a 6-sequence of bools, or DOF names."""
    if isinstance(spec, str):
        key = spec.strip().lower()
        if key == "fixed":
            return np.ones(6, dtype=bool)
        if key == "pinned":
            return np.array([True, True, True, False, False, False])
        if key == "free":
            return np.zeros(6, dtype=bool)
        spec = key.replace(",", " ").split()
    spec = list(spec)
    if len(spec) == 6 and all(isinstance(s, bool | np.bool_ | int | np.integer) for s in spec):
        return np.array([bool(s) for s in spec])
    mask = np.zeros(6, dtype=bool)
    for name in spec:
        mask[_dof_index(name)] = True
    return mask


def _dof_index(dof) -> int:
    """Index 0..5 of a DOF given by index or name (u, v, w, rx, ry, rz)."""
    if isinstance(dof, str):
        if dof not in DOF_NAMES:
            raise FrameInputError(f"unknown DOF name {dof!r}; expected one of {DOF_NAMES}")
        return DOF_NAMES.index(dof)
    i = int(dof)
    if not 0 <= i < 6:
        raise FrameInputError(f"DOF index must lie in 0..5, got {dof}")
    return i


# --------------------------------------------------------------------------------------------------
# models


@dataclass(frozen=True)
class Link:
    """A two-node spring or bearing (OpenSees ``zeroLength``; module docstring).

    Attributes
    ----------
    a, b : node indices
    stiffness : six stiffnesses along and about the link axes x', y', z' [N/m x 3, N m/rad x 3]
        (0: no stiffness in that direction)
    axes : rows x', y', z' of the link axes (unit, right-handed); None = the global axes
    """

    a: int
    b: int
    stiffness: tuple[float, ...]
    axes: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self):
        k = tuple(float(v) for v in self.stiffness)
        if len(k) != 6 or not all(np.isfinite(k)) or min(k) < 0.0:
            raise FrameInputError(f"link {self.a}-{self.b}: six stiffnesses >= 0 are needed, got {k}")
        object.__setattr__(self, "stiffness", k)
        if self.axes is not None:
            R = np.asarray(self.axes, dtype=float)
            if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9):
                raise FrameInputError(f"link {self.a}-{self.b}: axes must be three orthonormal rows")
            object.__setattr__(self, "axes", tuple(tuple(float(v) for v in r) for r in R))

    def matrix(self) -> np.ndarray:
        """12 x 12 stiffness on (U_a, Theta_a, U_b, Theta_b) in global axes."""
        R = np.eye(3) if self.axes is None else np.asarray(self.axes)
        R6 = np.kron(np.eye(2), R)
        k6 = R6.T @ np.diag(self.stiffness) @ R6
        return np.block([[k6, -k6], [-k6, k6]])


def link_axes(x, y) -> tuple[tuple[float, ...], ...]:
    """Link axes from a vector ``x`` along x' and a vector ``y`` in the x'-y' plane (OpenSees
    zeroLength ``-orient x yp``): x' = x/|x|, y' = the part of y normal to x', z' = x' x y'."""
    ex = np.asarray(x, dtype=float)
    yp = np.asarray(y, dtype=float)
    nx = np.linalg.norm(ex)
    if not nx > 0.0:
        raise FrameInputError("link axes: x must not be the zero vector")
    ex = ex / nx
    ey = yp - (yp @ ex) * ex
    ny = np.linalg.norm(ey)
    if not ny > 1e-9 * max(np.linalg.norm(yp), 1e-300):
        raise FrameInputError(f"link axes: y {tuple(yp)} is parallel to x {tuple(ex)}")
    ey = ey / ny
    ez = np.cross(ex, ey)
    return tuple(tuple(float(v) for v in r) for r in (ex, ey, ez))


CONSTRAINT_KINDS = ("rigid", "equal")


@dataclass(frozen=True)
class Constraint:
    """A multi-point constraint of a slave node to a master node (module docstring).

    kind : "rigid" (rigid link: all six DOFs, with the lever arm) or "equal" (``dofs`` equal)
    master, slave : node indices
    dofs : the DOFs tied by "equal" (indices 0..5 or names u v w rx ry rz); "rigid": all six
    """

    kind: str
    master: int
    slave: int
    dofs: tuple[int | str, ...] = (0, 1, 2, 3, 4, 5)

    def __post_init__(self):
        if self.kind not in CONSTRAINT_KINDS:
            raise FrameInputError(
                f"constraint kind must be one of {', '.join(CONSTRAINT_KINDS)}, got {self.kind!r}"
            )
        dofs = tuple(sorted({_dof_index(d) for d in self.dofs}))
        if self.kind == "rigid":
            dofs = (0, 1, 2, 3, 4, 5)
        if not dofs:
            raise FrameInputError(f"constraint {self.master}-{self.slave}: no DOFs to tie")
        if int(self.master) == int(self.slave):
            raise FrameInputError(f"constraint ties node {self.master} to itself")
        object.__setattr__(self, "dofs", dofs)


@dataclass(frozen=True)
class FrameSpec:
    """What a frame was built from, normalized (``build_frame`` arguments): the explicit table a
    frame is written out as (``railvbi bridge export``), and rebuilt from bit for bit.

    nodes (n, 3) [m]; elements (n_el, 2); sections; section_index (n_el,); orientation (n_el, 3)
    with NaN rows for the default; held (n_nodes, 6) bool; springs ((node, dof index, k), ...);
    masses (n_nodes, 6) [kg, kg m^2]; links; constraints; track (node indices, empty: none);
    rail_height [m]
    """

    nodes: np.ndarray
    elements: np.ndarray
    sections: tuple[Section, ...]
    section_index: np.ndarray
    orientation: np.ndarray
    held: np.ndarray
    springs: tuple[tuple[int, int, float], ...]
    masses: np.ndarray
    links: tuple[Link, ...]
    constraints: tuple[Constraint, ...]
    track: np.ndarray
    rail_height: float


@dataclass(frozen=True)
class FrameModel(TrackRows):
    """A 3D frame assembled and reduced to its free DOFs (module docstring).

    Attributes
    ----------
    nodes : (n_nodes, 3) coordinates [m]
    elements : (n_el, 2) node indices
    section_index : (n_el,) index into ``sections`` per element
    sections : the cross-sections
    axes : (n_el, 3, 3) rotation R = [x'; y'; z'] of each element
    dof_map : (n_nodes, 6) index of (u, v, w, theta_x, theta_y, theta_z) among the free DOFs, -1 if held
        or tied by a constraint to another node's DOFs
    M, K, C : reduced mass [kg], stiffness [N/m] and damping [N s/m] matrices (scipy.sparse CSR)
    damping_ratio : Rayleigh damping ratio on the first two modes [-]
    track_nodes : node indices of the track line in the order of travel (empty if no track)
    track_elements : (len(track_nodes) - 1,) element joining each consecutive pair of track nodes
    rail_height : height of the rail heads above the spine / shear centre [m], used by
        ``contact_rows`` (lateral contacts act at the rail head)
    nodal_to_model : T (6 n_nodes, n_dof), the nodal DOFs U = T u of the free DOFs u (None: the
        selection ``dof_map``)
    spec : the normalized inputs (``FrameSpec``; None for a frame assembled otherwise)
    node_ids : the node numbers of the program the frame came from (None: the indices)
    """

    nodes: np.ndarray
    elements: np.ndarray
    section_index: np.ndarray
    sections: tuple[Section, ...]
    axes: np.ndarray
    dof_map: np.ndarray
    M: sp.csr_matrix
    K: sp.csr_matrix
    C: sp.csr_matrix
    damping_ratio: float
    track_nodes: np.ndarray
    track_elements: np.ndarray
    rail_height: float = 0.0
    nodal_to_model: sp.csr_matrix = field(default=None, repr=False)
    spec: FrameSpec | None = field(default=None, repr=False, compare=False)
    node_ids: np.ndarray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if self.nodal_to_model is None:
            object.__setattr__(self, "nodal_to_model", selection_map(self.dof_map, self.n_dof))

    @property
    def n_dof(self) -> int:
        """Number of free DOFs."""
        return self.M.shape[0]

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return self.nodes.shape[0]

    @functools.cached_property
    def track_line(self) -> TrackLine:
        """The track line (``track_line.TrackLine``): the element's axes and shear parameters."""
        if self.track_nodes.size < 2:
            raise FrameInputError("the model has no track line (build_frame(track=...))")
        return _frame_track_line(self)

    def element_length(self, e) -> np.ndarray:
        """Length(s) of element(s) ``e`` [m]."""
        a, b = self.elements[e, 0], self.elements[e, 1]
        return np.linalg.norm(self.nodes[b] - self.nodes[a], axis=-1)

    def _track_phi(self) -> np.ndarray:
        """(n_track_elements, 2) shear parameters (phi_y, phi_z) of the track elements."""
        out = np.zeros((self.track_elements.size, 2))
        for i, (e, l) in enumerate(
            zip(self.track_elements, self.element_length(self.track_elements), strict=True)
        ):
            out[i] = self.sections[self.section_index[e]].phi(float(l))
        return out

    def expand(self, u_free: np.ndarray) -> np.ndarray:
        """Nodal DOFs (n_nodes, 6) [m, rad] from free-DOF values (held DOFs 0; constrained DOFs
        from their masters)."""
        u_free = np.asarray(u_free)
        U = self.nodal_to_model @ u_free.reshape(u_free.shape[0], -1)
        return np.asarray(U).reshape((self.n_nodes, 6) + u_free.shape[1:])


def selection_map(dof_map: np.ndarray, n_dof: int) -> sp.csr_matrix:
    """T (dof_map.size, n_dof) with T[i, dof_map.flat[i]] = 1 for the DOFs in the map."""
    flat = np.asarray(dof_map).ravel()
    rows = np.flatnonzero(flat >= 0)
    return sp.csr_matrix((np.ones(rows.size), (rows, flat[rows])), shape=(flat.size, n_dof), dtype=float)


def _frame_track_line(frame: FrameModel) -> TrackLine:
    """The frame's track line: each segment interpolated in its element's principal axes, turned
    by 180 degrees about z' where the element runs against the direction of travel (so that x'
    points along the track; the bending planes stay those of the section)."""
    nodes = frame.track_nodes
    axes = frame.axes[frame.track_elements].copy()
    reverse = frame.elements[frame.track_elements, 0] != nodes[:-1]
    axes[reverse, :2] *= -1.0
    nodal = 6 * nodes[:, None] + np.arange(6)
    try:
        return TrackLine(frame.nodes[nodes], nodal, True, axes, frame._track_phi())
    except TrackLineError as exc:
        raise FrameInputError(str(exc)) from None


ModelWithTrack = TrackRows


@dataclass(frozen=True)
class ModalModel:
    """A bridge reduced to ``n_modes`` mass-normalized modes: u = Phi q.

    M = I, K = diag(omega^2), C = Phi^T C_full Phi (diagonal 2 zeta_i omega_i for Rayleigh damping;
    kept full if it is not diagonal). Interpolation rows are the full model's rows times Phi, dense over
    the modal coordinates (module docstring).

    Attributes
    ----------
    full : the full model (a FrameModel, a MatrixModel, or the TrackShapes of imported modes:
        anything with ``rail_interpolation``, ``contact_rows``, ``n_dof`` and ``rail_height``)
    Phi : (full.n_dof, n_modes) mode shapes, Phi^T M Phi = I
    omega : (n_modes,) circular frequencies [rad/s]
    M, K, C : modal matrices (scipy.sparse CSR, n_modes x n_modes) [-, 1/s^2, 1/s]
    damping_ratios : zeta_i = C_ii / (2 omega_i) [-]
    """

    full: TrackRows
    Phi: np.ndarray
    omega: np.ndarray
    M: sp.csr_matrix
    K: sp.csr_matrix
    C: sp.csr_matrix
    damping_ratios: np.ndarray

    @property
    def n_dof(self) -> int:
        """Number of modal coordinates."""
        return self.Phi.shape[1]

    @property
    def n_modes(self) -> int:
        """Number of modes."""
        return self.Phi.shape[1]

    monitor_components = TrackRows.monitor_components

    @property
    def track_dofs(self) -> np.ndarray:
        """Every modal coordinate (modal rows are dense)."""
        return np.arange(self.n_modes)

    @property
    def rail_height(self) -> float:
        """Height of the rail heads above the spine [m] (of the full model)."""
        return self.full.rail_height

    @property
    def length(self) -> float:
        """Arc length of the track line [m] (of the full model)."""
        return self.full.length

    def contact_rows(self, x, kinds=None, offsets=None) -> tuple[np.ndarray, np.ndarray]:
        """Modal W^B rows of the bridge solver's contacts (``FrameModel.contact_rows`` times Phi)."""
        dofs_f, vals_f = self.full.contact_rows(x, kinds, offsets)
        return self._modal_rows(dofs_f, vals_f)

    def monitor_rows(self, x, component: str = "z") -> tuple[np.ndarray, np.ndarray]:
        """Modal rows of the spine displacement ``component`` at ``x`` [m]."""
        return self.monitor_interpolation(x, component)

    def _modal_rows(self, dofs_f, vals_f) -> tuple[np.ndarray, np.ndarray]:
        """Full-model rows times Phi: dense (n, n_modes) values over dofs arange(n_modes)."""
        rows = rows_to_matrix(dofs_f, vals_f, self.Phi.shape[0]).T.tocsr()
        vals = np.asarray(rows @ self.Phi)
        return np.broadcast_to(np.arange(self.n_modes), vals.shape).copy(), vals

    def rail_interpolation(
        self, x, offset_y=0.0, height_z=0.0, direction="z"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Modal rows of rail points (arguments of ``FrameModel.rail_interpolation``).

        Returns ``dofs`` = arange(n_modes) per row and ``vals`` (n, n_modes) = full row times Phi, so
        ``(vals * q[dofs]).sum(1)`` is the rail displacement [m]; zero rows off the deck.
        """
        return self._modal_rows(*self.full.rail_interpolation(x, offset_y, height_z, direction))

    def interpolation(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Vertical modal rows on the deck centre line (e = h = 0)."""
        return self.rail_interpolation(x, 0.0, 0.0, "z")

    def monitor_interpolation(self, x, direction="z") -> tuple[np.ndarray, np.ndarray]:
        """Modal rows of the spine at track positions ``x`` [m] in ``direction``."""
        return self.rail_interpolation(x, 0.0, 0.0, direction)

    def interpolation_matrix(self, x, offset_y=0.0, height_z=0.0, direction="z") -> sp.csc_matrix:
        """W^B (n_modes, n_contacts), dense content stored sparse."""
        return rows_to_matrix(*self.rail_interpolation(x, offset_y, height_z, direction), self.n_dof)

    def expand(self, q: np.ndarray) -> np.ndarray:
        """Free-DOF displacements Phi q of the full model [m, rad]."""
        return self.Phi @ np.asarray(q)


# --------------------------------------------------------------------------------------------------
# assembly


def build_frame(
    nodes,
    elements,
    sections: Section | Sequence[Section],
    supports: dict,
    springs=(),
    damping_ratio: float = 0.0,
    modal: int | None = None,
    *,
    section_index=None,
    orientation=None,
    track=None,
    rail_height: float = 0.0,
    masses: Mapping | Iterable | None = None,
    links: Iterable[Link] = (),
    constraints: Iterable[Constraint] = (),
) -> FrameModel | ModalModel:
    """Assemble a 3D frame and reduce it to its free DOFs.

    Parameters
    ----------
    nodes : (n_nodes, 3) coordinates [m]
    elements : (n_el, 2) node indices
    sections : one Section, or a sequence indexed by ``section_index``
    supports : node -> held DOFs: "fixed" (all six), "pinned" (translations), a 6-sequence of bools
        or DOF names ("u v w rx", or ("v", "w")); DOFs are global
    springs : (node, dof, stiffness) grounded springs, dof an index 0..5 or name [N/m or N m/rad]
    damping_ratio : Rayleigh damping ratio on the first two modes [-]
    modal : number of modes to reduce to (returns ``reduce_modal(frame, modal)``); None = full model
    section_index : (n_el,) section of each element (default all 0)
    orientation : (n_el, 3) orientation vectors (module docstring), rows of NaN (or None) = default
    track : node indices of the track line in the order of travel, consecutive nodes joined by
        elements (None: no track line)
    rail_height : height of the rail heads above the spine [m] for ``contact_rows``
    masses : nodal masses: node -> (m_x, m_y, m_z, J_xx, J_yy, J_zz) [kg, kg m^2] (or an iterable
        of (node, values) pairs; values add up)
    links : two-node springs / bearings (``Link``)
    constraints : rigid links and equal-DOF constraints (``Constraint``), eliminated (module
        docstring); a slave may not be a master or be held, nor be tied twice in one DOF
    """
    nodes = np.asarray(nodes, dtype=float)
    if nodes.ndim != 2 or nodes.shape[1] != 3:
        raise FrameInputError(f"nodes must have shape (n, 3), got {nodes.shape}")
    elements = np.asarray(elements, dtype=int).reshape(-1, 2)
    n_nodes, n_el = nodes.shape[0], elements.shape[0]
    if elements.size and (elements.min() < 0 or elements.max() >= n_nodes):
        raise FrameInputError("element node index out of range")
    sections = (sections,) if isinstance(sections, Section) else tuple(sections)
    sec_idx = np.zeros(n_el, dtype=int) if section_index is None else np.asarray(section_index, int)
    if sec_idx.shape != (n_el,) or (n_el and (sec_idx.min() < 0 or sec_idx.max() >= len(sections))):
        raise FrameInputError("section_index must give a valid section for every element")
    refs = [None] * n_el if orientation is None else list(orientation)
    if len(refs) != n_el:
        raise FrameInputError(f"orientation needs one vector per element ({n_el}), got {len(refs)}")
    refs = [None if r is None or np.isnan(np.asarray(r, dtype=float)).any() else r for r in refs]

    axes = np.empty((n_el, 3, 3))
    rows, cols, kv, mv = [], [], [], []
    for e, (a, b) in enumerate(elements):
        R = element_axes(nodes[a], nodes[b], refs[e])
        axes[e] = R
        l = float(np.linalg.norm(nodes[b] - nodes[a]))
        T = _transformation(R)
        sec = sections[sec_idx[e]]
        Ke = T.T @ element_stiffness(sec, l) @ T
        Me = T.T @ element_mass(sec, l) @ T
        gd = np.concatenate([6 * a + np.arange(6), 6 * b + np.arange(6)])
        rr, cc = np.meshgrid(gd, gd, indexing="ij")
        rows.append(rr.ravel())
        cols.append(cc.ravel())
        kv.append(Ke.ravel())
        mv.append(Me.ravel())

    held = np.zeros((n_nodes, 6), dtype=bool)
    for node, spec in dict(supports).items():
        if not 0 <= int(node) < n_nodes:
            raise FrameInputError(f"support at node {node} out of range")
        held[int(node)] |= _held_mask(spec)
    spring_list = []
    for node, dof, k in springs:
        if not 0 <= int(node) < n_nodes:
            raise FrameInputError(f"spring at node {node} out of range")
        spring_list.append((int(node), _dof_index(dof), float(k)))
        rows.append(np.array([6 * int(node) + _dof_index(dof)]))
        cols.append(rows[-1])
        kv.append(np.array([float(k)]))
        mv.append(np.array([0.0]))
    mass = _nodal_masses(masses, n_nodes)
    for node in np.flatnonzero(mass.any(axis=1)):
        d = 6 * int(node) + np.arange(6)
        rows.append(d)
        cols.append(d)
        kv.append(np.zeros(6))
        mv.append(mass[node])
    links = tuple(links)
    for lk in links:
        for node in (lk.a, lk.b):
            if not 0 <= int(node) < n_nodes:
                raise FrameInputError(f"link at node {node} out of range")
        gd = np.concatenate([6 * int(lk.a) + np.arange(6), 6 * int(lk.b) + np.arange(6)])
        rr, cc = np.meshgrid(gd, gd, indexing="ij")
        rows.append(rr.ravel())
        cols.append(cc.ravel())
        kv.append(lk.matrix().ravel())
        mv.append(np.zeros(144))
    n_full = 6 * n_nodes
    cat = (lambda parts: np.concatenate(parts)) if rows else (lambda parts: np.zeros(0))
    r_all, c_all = cat(rows).astype(int), cat(cols).astype(int)
    K_full = sp.csr_matrix((cat(kv), (r_all, c_all)), shape=(n_full, n_full))
    M_full = sp.csr_matrix((cat(mv), (r_all, c_all)), shape=(n_full, n_full))

    constraints = tuple(constraints)
    if constraints:
        T_all, free = _constraint_map(nodes, held, constraints)
        dof_map = -np.ones(n_full, dtype=int)
        dof_map[free] = np.arange(free.size)
        T_map = sp.csr_matrix(T_all[:, free])
        K = T_map.T @ K_full @ T_map
        M = T_map.T @ M_full @ T_map
        K = sp.csr_matrix(0.5 * (K + K.T))
        M = sp.csr_matrix(0.5 * (M + M.T))
    else:
        free = np.flatnonzero(~held.ravel())
        dof_map = -np.ones(n_full, dtype=int)
        dof_map[free] = np.arange(free.size)
        T_map = None
        K = sp.csr_matrix(K_full[free][:, free])
        M = sp.csr_matrix(M_full[free][:, free])
    dof_map = dof_map.reshape(n_nodes, 6)
    zero = np.flatnonzero(np.abs(K.diagonal()) == 0.0)
    if zero.size:
        node, dof = divmod(int(free[zero[0]]), 6)
        raise FrameInputError(
            f"free DOF {DOF_NAMES[dof]} of node {node} has no stiffness (unconnected);"
            " hold it or attach it"
        )

    track_nodes, track_elements = _track_chain(nodes, elements, track)
    spec = FrameSpec(
        nodes=nodes,
        elements=elements,
        sections=sections,
        section_index=sec_idx,
        orientation=np.array(
            [np.full(3, np.nan) if r is None else np.asarray(r, dtype=float) for r in refs]
        ).reshape(n_el, 3),
        held=held,
        springs=tuple(spring_list),
        masses=mass,
        links=links,
        constraints=constraints,
        track=track_nodes,
        rail_height=float(rail_height),
    )
    frame = FrameModel(
        nodes=nodes,
        elements=elements,
        section_index=sec_idx,
        sections=sections,
        axes=axes,
        dof_map=dof_map,
        M=M,
        K=K,
        C=sp.csr_matrix(M.shape),
        damping_ratio=float(damping_ratio),
        track_nodes=track_nodes,
        track_elements=track_elements,
        rail_height=float(rail_height),
        nodal_to_model=T_map,  # None: the selection of dof_map
        spec=spec,
    )
    if track_nodes.size:
        frame.track_line  # noqa: B018 - checks the track geometry now, not at the first row
        check_track_mass(frame, track_nodes, frame.n_nodes)
    if damping_ratio:
        frame = _with_c(frame, rayleigh_damping(M, K, float(damping_ratio)))
    return frame if modal is None else reduce_modal(frame, int(modal))


def _with_c(frame: FrameModel, C) -> FrameModel:
    from dataclasses import replace

    return replace(frame, C=sp.csr_matrix(C))


def check_track_mass(model, track_nodes, n_nodes: int, name=None) -> None:
    """Refuse track nodes whose DOFs carry no mass (``FrameInputError``): a contact there would
    load DOFs without inertia. ``model`` has ``nodal_to_model`` and ``M``; ``name(node)`` shows
    a node (default its index)."""
    T = model.nodal_to_model
    d = model.M.diagonal()
    for node in track_nodes:
        for k in range(6):
            r = 6 * int(node) + k
            cols = T.indices[T.indptr[r] : T.indptr[r + 1]]
            if cols.size and not (d[cols] > 0.0).all():
                shown = name(node) if name is not None else node
                raise FrameInputError(
                    f"DOF {DOF_NAMES[k]} of track node {shown} has no mass: a contact there would load "
                    "a massless DOF (give the deck elements a consistent mass, OpenSees -cMass, or "
                    "the node a nodal mass)"
                )


def _nodal_masses(masses, n_nodes: int) -> np.ndarray:
    """(n_nodes, 6) nodal masses from a mapping or (node, values) pairs; values add up."""
    out = np.zeros((n_nodes, 6))
    if masses is None:
        return out
    items = masses.items() if isinstance(masses, Mapping) else masses
    for node, values in items:
        if not 0 <= int(node) < n_nodes:
            raise FrameInputError(f"nodal mass at node {node} out of range")
        v = np.asarray(values, dtype=float).ravel()
        if v.size == 1:
            v = np.r_[np.repeat(v, 3), np.zeros(3)]
        if v.size != 6 or not np.isfinite(v).all() or (v < 0).any():
            raise FrameInputError(
                f"nodal mass at node {node}: (m_x, m_y, m_z, J_xx, J_yy, J_zz) >= 0 (or one mass m "
                f"for the three translations) are needed, got {tuple(v)}"
            )
        out[int(node)] += v
    return out


def _constraint_map(
    nodes: np.ndarray, held: np.ndarray, constraints
) -> tuple[sp.csc_matrix, np.ndarray]:
    """U = T_all q over every nodal DOF (6 n_nodes columns, one per independent DOF) and the
    independent DOFs that are not held (``free``). Slave DOFs are rows combining their master's."""
    n_full = held.size
    slave_of = -np.ones(n_full, dtype=int)  # the constraint that ties each DOF
    for c, con in enumerate(constraints):
        for node in (con.master, con.slave):
            if not 0 <= int(node) < nodes.shape[0]:
                raise FrameInputError(f"constraint at node {node} out of range")
        for k in con.dofs:
            r = 6 * int(con.slave) + k
            if slave_of[r] >= 0:
                raise FrameInputError(
                    f"DOF {DOF_NAMES[k]} of node {con.slave} is tied by two constraints"
                )
            if held.ravel()[r]:
                raise FrameInputError(
                    f"DOF {DOF_NAMES[k]} of node {con.slave} is both held and tied to node "
                    f"{con.master}: hold the master instead"
                )
            slave_of[r] = c
    indep = np.flatnonzero(slave_of < 0)
    rows: list[int] = list(indep)
    cols: list[int] = list(indep)
    vals: list[float] = [1.0] * indep.size
    for r in np.flatnonzero(slave_of >= 0):
        con = constraints[slave_of[r]]
        k = int(r) % 6
        m = 6 * int(con.master)
        tied = slave_of[m : m + 6]
        if (tied >= 0).any():
            raise FrameInputError(
                f"node {con.master} is the master of node {con.slave} but itself tied to node "
                f"{constraints[tied[tied >= 0][0]].master} (a chain of constraints): tie node "
                f"{con.slave} to that node directly"
            )
        rows.append(int(r))
        cols.append(m + k)
        vals.append(1.0)
        if con.kind == "rigid" and k < 3:  # u_s = u_m + theta_m x d = u_m - skew(d) theta_m
            d = nodes[con.slave] - nodes[con.master]
            skew = np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]], [-d[1], d[0], 0.0]])
            for j in range(3):
                if skew[k, j] != 0.0:
                    rows.append(int(r))
                    cols.append(m + 3 + j)
                    vals.append(-skew[k, j])
    T_all = sp.csc_matrix((vals, (rows, cols)), shape=(n_full, n_full))
    independent = slave_of < 0
    free = np.flatnonzero(independent & ~held.ravel())
    return T_all, free


def _track_chain(nodes, elements, track) -> tuple[np.ndarray, np.ndarray]:
    """Track nodes and the elements joining them (any direction; the geometry is checked by the
    track line)."""
    if track is None:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    track = np.asarray(track, dtype=int)
    if track.size < 2:
        raise FrameInputError("a track line needs at least two nodes")
    if track.min() < 0 or track.max() >= nodes.shape[0]:
        raise FrameInputError("track node index out of range")
    if np.unique(track).size != track.size:
        raise FrameInputError("the track line repeats a node")
    lookup: dict[tuple[int, int], int] = {}
    for e, (a, b) in enumerate(elements):
        lookup.setdefault((int(a), int(b)), e)
        lookup.setdefault((int(b), int(a)), e)
    els = []
    for a, b in zip(track[:-1], track[1:], strict=True):
        found = lookup.get((int(a), int(b)))
        if found is None:
            raise FrameInputError(f"track nodes {a} and {b} are not joined by an element")
        els.append(found)
    return track, np.array(els, dtype=int)


# --------------------------------------------------------------------------------------------------
# eigenvalues, damping, modal reduction


def lowest_modes(M, K, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` lowest (omega^2, Phi) of K Phi = omega^2 M Phi, Phi^T M Phi = I, in ascending order.

    Dense ``eigh`` up to DENSE_EIGEN_MAX DOFs, else shift-invert Lanczos from a fixed start vector
    (``eigen.lowest_eigenpairs``: reproducible bit for bit) about sigma = -1 rad^2/s^2, which also
    admits rigid-body modes (K + M is definite). Each mode's largest component is made positive.
    """
    size = M.shape[0]
    n = min(int(n), size)
    if size <= DENSE_EIGEN_MAX or n >= size - 1:
        Kd, Md = _dense(K), _dense(M)
        try:
            w2, phi = sla.eigh(Kd, Md, subset_by_index=[0, n - 1])
        except np.linalg.LinAlgError:  # M singular (massless DOFs): the pencil (M, K + M)
            w2, phi = _singular_mass_modes(Kd, Md, n)
    else:
        w2, phi = lowest_eigenpairs(K, M, n, sigma=-1.0)
        phi /= np.sqrt(np.einsum("ij,ij->j", phi, M @ phi))
    check_eigenpairs(w2, phi, n)
    big = np.argmax(np.abs(phi), axis=0)
    phi *= np.sign(phi[big, np.arange(phi.shape[1])])
    return np.maximum(w2, 0.0), phi


def _dense(A) -> np.ndarray:
    return A.toarray() if sp.issparse(A) else np.asarray(A, dtype=float)


def _singular_mass_modes(K: np.ndarray, M: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` lowest modes when M is only semi-definite (massless DOFs): M phi = mu (K + M) phi
    with K + M definite, omega^2 = 1/mu - 1 (massless DOFs: mu = 0, omega infinite, never among
    the lowest); phi scaled to phi^T M phi = 1."""
    size = K.shape[0]
    mu, phi = sla.eigh(M, K + M, subset_by_index=[size - n, size - 1])
    mu, phi = mu[::-1], phi[:, ::-1]
    if not (mu > 0).all():
        raise np.linalg.LinAlgError(
            f"the bridge has fewer than {n} modes with mass ({int((mu > 0).sum())})"
        )
    w2 = 1.0 / mu - 1.0
    phi = phi / np.sqrt(np.einsum("ij,ij->j", phi, M @ phi))
    return w2, phi


def rayleigh_damping(M, K, ratio: float) -> sp.csr_matrix:
    """C = alpha M + beta K with ``ratio`` on the first two modes (the coefficients of
    ``beam.rayleigh_damping``; zero if ratio is 0)."""
    if ratio == 0.0:
        return sp.csr_matrix(M.shape)
    w1, w2 = np.sqrt(lowest_modes(M, K, 2)[0])
    alpha = 2 * ratio * w1 * w2 / (w1 + w2)
    beta = 2 * ratio / (w1 + w2)
    return sp.csr_matrix(alpha * M + beta * K)


def modes(model, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` lowest natural frequencies [Hz] and mass-normalized mode shapes (n_dof, n) of a
    full model (frame, matrices: anything with M and K) or a modal one (identity shapes)."""
    if isinstance(model, ModalModel):
        order = np.argsort(model.omega)[:n]
        return model.omega[order] / (2 * np.pi), np.eye(model.n_modes)[:, order]
    w2, phi = lowest_modes(model.M, model.K, n)
    return np.sqrt(w2) / (2 * np.pi), phi


def natural_frequencies(model, n: int) -> np.ndarray:
    """The ``n`` lowest natural frequencies [Hz] of a frame, matrix or modal model."""
    return modes(model, n)[0]


def reduce_modal(model, n: int, modes: tuple[np.ndarray, np.ndarray] | None = None) -> ModalModel:
    """Reduce ``model`` (a FrameModel or a MatrixModel) to its ``n`` lowest mass-normalized modes
    (ModalModel docstring); ``modes``: those modes (omega^2, Phi) if already computed."""
    w2, Phi = lowest_modes(model.M, model.K, n) if modes is None else modes
    omega = np.sqrt(w2)
    Cm = Phi.T @ (model.C @ Phi)
    Cm = 0.5 * (Cm + Cm.T)
    diag = np.diag(Cm).copy()
    off = Cm - np.diag(diag)
    scale = max(float(np.abs(diag).max(initial=0.0)), 1e-300)
    if np.abs(off).max(initial=0.0) <= 1e-10 * scale:
        Cm = np.diag(diag)
    with np.errstate(divide="ignore", invalid="ignore"):
        zeta = np.where(omega > 0, diag / (2 * omega), 0.0)
    n_m = omega.size
    return ModalModel(
        full=model,
        Phi=Phi,
        omega=omega,
        M=sp.identity(n_m, format="csr"),
        K=sp.diags(w2).tocsr(),
        C=sp.csr_matrix(Cm),
        damping_ratios=zeta,
    )


MODE_TYPES = ("longitudinal", "lateral", "vertical", "torsional")
RAIL_LEVER = 0.75  # [m]: twist weighed as the rails see it, e theta at e = 0.75 m (imported shapes)


def mode_participation(model, Phi: np.ndarray, nodes=None) -> np.ndarray:
    """Share of each mode's kinetic energy (diagonal mass) in u, v, w and theta_x at ``nodes``.

    Returns (n_modes, 5): the shares of (longitudinal u, lateral v, vertical w, torsional theta_x) at
    ``nodes`` (default the track nodes), normalized to sum to 1, and in the last column the fraction
    of the mode's whole kinetic energy that these four carry there (small for local modes of ribs,
    hangers or columns). Bending rotations theta_y, theta_z are left out: they follow w and v.
    ``model``: a FrameModel or a MatrixModel (global axes: on a track along +x, u is along it).
    """
    nodes = model.track_nodes if nodes is None else np.asarray(nodes, dtype=int)
    d = model.M.diagonal()
    energy = d[:, None] * Phi**2
    total = energy.sum(axis=0)
    out = np.zeros((Phi.shape[1], 5))
    for k in range(4):
        idx = model.dof_map[nodes, k]
        idx = idx[idx >= 0]
        out[:, k] = energy[idx].sum(axis=0)
    deck = out[:, :4].sum(axis=1)
    out[:, :4] /= np.where(deck > 0, deck, 1.0)[:, None]
    out[:, 4] = deck / np.where(total > 0, total, 1.0)
    return out


def _label(p: np.ndarray) -> str:
    order = np.argsort(p[:4])[::-1]
    label = MODE_TYPES[order[0]]
    if p[order[1]] > 0.3:
        label += "-" + MODE_TYPES[order[1]]
    if p[4] < 0.2:
        label = "local " + label
    return label


def describe_modes(model, n: int, nodes=None) -> list[tuple[float, str]]:
    """(frequency [Hz], type) of the ``n`` lowest modes, typed by ``mode_participation`` at the deck.

    Type is the dominant DOF direction ("vertical", "lateral", "torsional", "longitudinal"); a second
    direction above 30% is appended ("lateral-torsional"); "local" is prefixed when the deck carries
    less than 20% of the mode's kinetic energy. ``model``: a full model (FrameModel, MatrixModel),
    or imported modes (a ModalModel over TrackShapes), typed by what the rails see: the squares of
    u, v, w and of the twist times RAIL_LEVER summed over the track nodes.
    """
    if isinstance(model, ModalModel) and getattr(model.full, "M", None) is None:
        k = min(int(n), model.n_modes)
        order = np.argsort(model.omega)[:k]
        S = model.Phi[:, order].reshape(-1, 6, k)
        e = np.stack([(S[:, j] ** 2).sum(0) for j in range(3)] + [((RAIL_LEVER * S[:, 3]) ** 2).sum(0)])
        tot = np.where(e.sum(0) > 0, e.sum(0), 1.0)
        part = np.c_[(e / tot).T, np.ones(k)]
        return [
            (float(model.omega[i] / (2 * np.pi)), _label(p)) for i, p in zip(order, part, strict=True)
        ]
    return describe_and_shapes(model, n, nodes)[0]


def describe_and_shapes(model, n: int, nodes=None) -> tuple[list[tuple[float, str]], np.ndarray]:
    """``describe_modes`` and ``track_shapes`` of the same modes, computed once: (the list of
    (frequency [Hz], type), shapes (k, n_track, 6))."""
    if isinstance(model, ModalModel) and getattr(model.full, "M", None) is None:
        return describe_modes(model, n, nodes), track_shapes(model, n)[1]
    if isinstance(model, ModalModel):  # its own modes if it has enough, else the full model's
        if n > model.n_modes:
            return describe_and_shapes(model.full, n, nodes)
        order = np.argsort(model.omega)[:n]
        f, Phi = model.omega[order] / (2 * np.pi), model.Phi[:, order]
        part = mode_participation(model.full, Phi, nodes)
        labels = [(float(fj), _label(p)) for fj, p in zip(f, part, strict=True)]
        return labels, _shapes_at_track(model.full, Phi)
    f, Phi = modes(model, n)
    part = mode_participation(model, Phi, nodes)
    labels = [(float(fj), _label(p)) for fj, p in zip(f, part, strict=True)]
    return labels, _shapes_at_track(model, Phi)


def _shapes_at_track(full, Phi: np.ndarray) -> np.ndarray:
    U = full.nodal_to_model @ Phi  # (6 n_nodes, k)
    idx = 6 * np.asarray(full.track_nodes)[:, None] + np.arange(6)
    return np.asarray(U)[idx].transpose(2, 0, 1)


def track_shapes(model, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(f [Hz] (k,), shapes (k, n_track, 6)): the ``n`` lowest modes, mass-normalised, at the
    track nodes (u, v, w [m], rx, ry, rz [rad] per unit modal coordinate; held DOFs 0), of a full
    model or a modal one."""
    if isinstance(model, ModalModel):
        k = min(int(n), model.n_modes)
        order = np.argsort(model.omega)[:k]
        f = model.omega[order] / (2 * np.pi)
        full: Any = model.full
        Phi = model.Phi[:, order]
    else:
        f, Phi = modes(model, n)
        full = model
    return f, _shapes_at_track(full, Phi)
