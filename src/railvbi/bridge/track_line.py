"""The track line of a 3D bridge and the one rule that puts rail points on it (docs/formulation.md §15).

Every 3D bridge route (a frame built here, matrices or modes brought from another program) has a
track: a chain of nodes p_0 .. p_n, in the order the train crosses them. The track coordinate s is
the arc length along the chain (0 at p_0, L at p_n); segment j runs straight from p_j to p_j+1.

Track frame of segment j (rows of F_j): the tangent t = (p_j+1 - p_j)/l, the "up" normal
n_z = (e_z - (e_z . t) t)/|...| (global z made normal to the track: the deck's vertical) and the
lateral normal n_y = n_z x t (to the left of the direction of travel). On a chain straight along +x
at constant z, F = I: t = e_x, n_y = e_y, n_z = e_z. A vertical segment has no track frame and is
refused.

The rule (ONE rule for every route)
-----------------------------------
A rail point at lateral offset e (along n_y) and height h (along n_z) above the track line at s,
xi = (s - s_j)/l, moves rigidly with the cross-section:

    r_d = d . u_c(s) + theta(s) . (r x d),    r = e n_y + h n_z,    theta(s) = L1 theta_j + L2 theta_j+1

with d = n_z (direction "z", vertical contacts), n_y ("y", lateral contacts) or t ("x"), L1 = 1 - xi,
L2 = xi. The centre-line displacement u_c is interpolated in the axes E = [x'; y'; z'] of the
segment (the element's principal axes for a frame, F otherwise), from the nodal DOFs in those axes:

    u'(s) = L1 u'_j + L2 u'_j+1
    v'(s) = N(xi; l, phi_y) . (v'_j, theta'_z,j, v'_j+1, theta'_z,j+1)
    w'(s) = N(xi; l, phi_z) . (w'_j, -theta'_y,j, w'_j+1, -theta'_y,j+1)

- **where the model has rotation DOFs** (``hermite``): N are the cubic Hermite polynomials (phi = 0),
  or, for a frame element with shear areas, the element's own exact static Timoshenko shape
  functions (``frame3d.bending_shapes``; they reduce to Hermite at phi = 0);
- **where it has none**: N = (L1, 0, L2, 0), linear interpolation of the translations.

Hermite interpolation is invariant under rotations of the axes about the segment (it is linear in
the nodal values and slopes), so for Euler-Bernoulli segments the choice of E does not matter: a
frame, its matrices and its modes give the same rows to round-off.

Rows
----
``TrackLine.rows`` gives, per rail point, the 12 nodal DOFs of its segment's end nodes, (u, v, w,
theta_x, theta_y, theta_z) of p_j then p_j+1, as indices into the model's nodal DOF vector (-1:
the model has no such DOF) and the 12 coefficients: ``(vals * U[idx]).sum(1)`` is the rail
displacement for nodal displacements U. ``to_model_rows`` maps them through the model's
transformation U = T q (held DOFs: empty rows of T; constrained DOFs: combinations of their
masters) to the padded (dofs, vals) rows the bridge solver takes (``model.BridgeModel``).
Positions off the track (s < 0 or s > L) give all-zero rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

DIRECTIONS = ("x", "y", "z")


def bending_shapes(xi, l, phi) -> tuple[np.ndarray, np.ndarray]:
    """Shape functions of one bending plane of a two-node element at ``xi`` in [0, 1]: the exact
    static Timoshenko shape functions (Friedman & Kosmatka 1993, Computers & Structures 47;
    docs/formulation.md §9.1), the cubic Hermite polynomials at ``phi`` = 0.

    Returns N and Npsi, each (..., 4), on plane coordinates (v1, psi1, v2, psi2) with psi the section
    rotation (psi = dv/dx for Euler-Bernoulli). ``l`` [m] and ``phi`` [-] broadcast against ``xi``.
    """
    xi, l, phi = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (xi, l, phi)))
    c = 1.0 / (1.0 + phi)
    x2, x3 = xi * xi, xi * xi * xi
    N = np.stack(
        [
            c * (1 - 3 * x2 + 2 * x3 + phi * (1 - xi)),
            c * l * (xi - (2 + phi / 2) * x2 + x3 + phi * xi / 2),
            c * (3 * x2 - 2 * x3 + phi * xi),
            c * l * (x3 - (1 - phi / 2) * x2 - phi * xi / 2),
        ],
        axis=-1,
    )
    g = 6 * c * (x2 - xi) / l
    Npsi = np.stack(
        [g, c * (3 * x2 - (4 + phi) * xi + 1 + phi), -g, c * (3 * x2 - (2 - phi) * xi)], axis=-1
    )
    return N, Npsi


class TrackLineError(ValueError):
    """A track line that cannot carry rails: fewer than two nodes, a repeated point, a vertical
    segment."""


def arc_lengths(points) -> np.ndarray:
    """(n,) arc length of a chain of ``points`` (n, 3) at each point [m], 0 at the first."""
    pts = np.asarray(points, dtype=float)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])


def track_frames(points: np.ndarray) -> np.ndarray:
    """(n - 1, 3, 3) track frames F_j = [t; n_y; n_z] (rows) of the chain ``points`` (module
    docstring); raises TrackLineError for a zero-length or vertical segment."""
    d = np.diff(points, axis=0)
    l = np.linalg.norm(d, axis=1)
    scale = max(float(np.ptp(points, axis=0).max(initial=0.0)), 1.0)
    short = np.flatnonzero(~(l > 1e-9 * scale))
    if short.size:
        raise TrackLineError(f"track segment {short[0]} has zero length (a repeated point)")
    t = d / l[:, None]
    up = np.array([0.0, 0.0, 1.0])
    nz = up - t[:, 2:3] * t
    nn = np.linalg.norm(nz, axis=1)
    steep = np.flatnonzero(nn < 1e-6)
    if steep.size:
        raise TrackLineError(f"track segment {steep[0]} is vertical (a track runs along a deck)")
    nz /= nn[:, None]
    ny = np.cross(nz, t)
    return np.stack([t, ny, nz], axis=1)


@dataclass(frozen=True)
class TrackLine:
    """A chain of track nodes and the rail interpolation on it (module docstring).

    Attributes
    ----------
    points : (n, 3) coordinates of the track nodes [m], in the order of travel
    nodal : (n, 6) index of (u, v, w, theta_x, theta_y, theta_z) of each track node in the model's
        nodal DOF vector, -1 where the model has no such DOF
    hermite : cubic Hermite (True: the model has rotation DOFs) or linear (False) interpolation
    axes : (n - 1, 3, 3) axes E in which each segment's centre line is interpolated (a frame
        element's principal axes); None: the track frames
    phi : (n - 1, 2) shear parameters (phi_y, phi_z) of each segment's element (None: zeros)
    """

    points: np.ndarray
    nodal: np.ndarray
    hermite: bool
    axes: np.ndarray | None = None
    phi: np.ndarray | None = None
    frames: np.ndarray = field(init=False, repr=False)
    s_nodes: np.ndarray = field(init=False, repr=False)
    global_axes: bool = field(init=False, repr=False)  # every E and F the identity: skip them

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise TrackLineError("a track line needs at least two nodes with (x, y, z)")
        frames = track_frames(pts)
        s = arc_lengths(pts)
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "s_nodes", s)
        eye = bool(np.all(frames == np.eye(3))) and (
            self.axes is None or bool(np.all(self.axes == np.eye(3)))
        )
        object.__setattr__(self, "global_axes", eye)

    @property
    def length(self) -> float:
        """Arc length of the track line [m]."""
        return float(self.s_nodes[-1])

    @property
    def straight_along_x(self) -> bool:
        """Whether every segment runs along +x (the track frames are the global axes)."""
        return bool(np.all(self.frames == np.eye(3)))

    def rows(self, s, offset_y=0.0, height_z=0.0, direction="z") -> tuple[np.ndarray, np.ndarray]:
        """Nodal rows (idx, vals), each (n, 12), of rail points at track positions ``s`` [m].

        ``offset_y`` e [m] (along n_y, left), ``height_z`` h [m] (along n_z) and ``direction``
        ("z", "y", "x", or one per position) broadcast against ``s``. ``idx`` holds -1 where the
        model has no DOF; positions off the track give all-zero ``vals``.
        """
        local, vals = self.local_rows(s, offset_y, height_z, direction)
        return self.nodal.ravel()[local], vals

    def local_rows(self, s, offset_y=0.0, height_z=0.0, direction="z") -> tuple[np.ndarray, np.ndarray]:
        """``rows`` with the 12 DOFs given by their place among the track nodes' DOFs (6 j + k for
        DOF k of track node j), so that a model maps them through one table of 6 n rows."""
        s = np.atleast_1d(np.asarray(s, dtype=float)).ravel()
        n = s.size
        e = np.broadcast_to(np.asarray(offset_y, dtype=float), s.shape)
        h = np.broadcast_to(np.asarray(height_z, dtype=float), s.shape)
        dname = np.broadcast_to(np.asarray(direction), s.shape)
        bad = ~np.isin(dname, DIRECTIONS)
        if bad.any():
            raise ValueError(f"direction must be 'x', 'y' or 'z', got {dname[bad][0]!r}")
        sn = self.s_nodes
        on = (s >= 0.0) & (s <= sn[-1])
        seg = np.clip(np.searchsorted(sn, s, side="right") - 1, 0, sn.size - 2)
        le = sn[seg + 1] - sn[seg]
        xi = np.clip((s - sn[seg]) / le, 0.0, 1.0)
        L1, L2 = 1.0 - xi, xi
        k = np.select([dname == "x", dname == "y"], [0, 1], 2)
        if self.global_axes:  # E = F = I: the products below by I skipped (the same numbers)
            F = np.broadcast_to(np.eye(3), (n, 3, 3))
            d = c = np.eye(3)[k]
        else:
            F = self.frames[seg]  # (n, 3, 3) rows t, n_y, n_z
            d = F[np.arange(n), k]  # (n, 3) direction of each row
            E = F if self.axes is None else self.axes[seg]
            c = np.matmul(E, d[:, :, None])[:, :, 0]  # d in the axes E
        # the centre line in the axes E, times c: a row over the 12 local DOFs (u', v', w',
        # theta'(3)) x 2, (E d)^T P (module docstring)
        local = np.zeros((n, 12))
        local[:, 0], local[:, 6] = c[:, 0] * L1, c[:, 0] * L2
        if self.hermite:
            if self.phi is None or not self.phi.any():  # Euler-Bernoulli: one set of cubics
                Nv = Nw = bending_shapes(xi, le, 0.0)[0]
            else:
                phi = self.phi[seg]
                Nv, _ = bending_shapes(xi, le, phi[:, 0])
                Nw, _ = bending_shapes(xi, le, phi[:, 1])
            local[:, [1, 5, 7, 11]] = c[:, 1:2] * Nv
            local[:, [2, 4, 8, 10]] = c[:, 2:3] * (Nw * np.array([1.0, -1.0, 1.0, -1.0]))
        else:
            local[:, 1], local[:, 7] = c[:, 1] * L1, c[:, 1] * L2
            local[:, 2], local[:, 8] = c[:, 2] * L1, c[:, 2] * L2
        vals = local if self.global_axes else np.matmul(local.reshape(n, 4, 3), E).reshape(n, 12)
        r = e[:, None] * F[:, 1] + h[:, None] * F[:, 2]
        arm = np.cross(r, d)  # theta . (r x d): the rigid offset of the rail point
        vals[:, 3:6] += L1[:, None] * arm
        vals[:, 9:12] += L2[:, None] * arm
        local = 6 * seg[:, None] + np.arange(12)
        if (self.nodal < 0).any():
            vals[self.nodal.ravel()[local] < 0] = 0.0
        vals[~on] = 0.0
        return local, vals


def padded_map(T: sp.csr_matrix, nodal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows of U = T q at the nodal DOFs ``nodal`` (any shape, -1 = none) as padded tables
    (idx, coef), each nodal.shape + (k,), k the most model DOFs any of them depends on (1 without
    constraints); padding and missing DOFs have index 0 and coefficient 0."""
    flat = np.asarray(nodal).ravel()
    T = sp.csr_matrix(T)
    ok = flat >= 0
    counts = np.zeros(flat.size, dtype=int)
    counts[ok] = np.diff(T.indptr)[flat[ok]]
    k = max(1, int(counts.max(initial=0)))
    idx = np.zeros((flat.size, k), dtype=int)
    coef = np.zeros((flat.size, k))
    for j in range(k):
        has = counts > j
        ptr = T.indptr[flat[has]] + j
        idx[has, j] = T.indices[ptr]
        coef[has, j] = T.data[ptr]
    shape = np.asarray(nodal).shape + (k,)
    return idx.reshape(shape), coef.reshape(shape)


def to_model_rows(
    local: np.ndarray, vals: np.ndarray, table: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Model rows (dofs, vals), each (n, 12 k), of the rows (local, vals) of
    ``TrackLine.local_rows`` through ``table``, the padded map (``padded_map``) of the track
    nodes' DOFs in their order (6 j + k)."""
    tidx, tcoef = table
    n, k = local.shape[0], tidx.shape[1]
    if k == 1:  # no constraint on the track: one model DOF (or none) per nodal DOF
        return tidx[local, 0], vals * tcoef[local, 0]
    dofs = tidx[local]  # (n, 12, k)
    return dofs.reshape(n, 12 * k), (vals[..., None] * tcoef[local]).reshape(n, 12 * k)


def rows_to_matrix(dofs: np.ndarray, vals: np.ndarray, n_dof: int) -> sp.csc_matrix:
    """(n_dof, n) sparse matrix whose column i is row i (dofs[i], vals[i])."""
    cols = np.repeat(np.arange(dofs.shape[0]), dofs.shape[1])
    return sp.csc_matrix((vals.ravel(), (dofs.ravel(), cols)), shape=(n_dof, dofs.shape[0]))


class TrackRows:
    """The rail rows of a model with a track line: mixed into FrameModel, MatrixModel and
    TrackShapes. Needs ``track_line`` (TrackLine), ``nodal_to_model`` (T, the sparse map from
    the model's DOFs to its nodal DOFs: U = T q), ``n_dof`` and ``rail_height``."""

    monitor_components = ("z", "y")
    """Deck displacement components the bridge solver monitors: vertical, then lateral."""

    # provided by the concrete model
    rail_height: float
    nodal_to_model: sp.csr_matrix

    @property
    def track_line(self) -> TrackLine:  # pragma: no cover - every model overrides it
        raise NotImplementedError

    @property
    def n_dof(self) -> int:  # pragma: no cover - every model overrides it
        raise NotImplementedError

    def _table(self) -> tuple[np.ndarray, np.ndarray]:
        """The padded map (``padded_map``) of the track nodes' DOFs in their order, cached."""
        cache = self.__dict__.get("_track_table")
        if cache is None:
            cache = padded_map(self.nodal_to_model, self.track_line.nodal.ravel())
            self.__dict__["_track_table"] = cache
        return cache

    @property
    def track_dofs(self) -> np.ndarray:
        """The model DOFs that contact rows can load (sorted)."""
        idx, coef = self._table()
        return np.unique(idx[coef != 0.0])

    @property
    def length(self) -> float:
        """Arc length of the track line on the deck [m]."""
        return self.track_line.length

    @property
    def track_x(self) -> np.ndarray:
        """Track coordinates (arc lengths) of the track nodes [m], starting at 0."""
        return self.track_line.s_nodes

    def rail_interpolation(
        self, x, offset_y=0.0, height_z=0.0, direction="z"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Rows (dofs, vals) of rail points at track positions ``x`` [m] (arc length from the first
        track node), lateral offsets ``offset_y`` [m], heights ``height_z`` [m] above the track
        line, in ``direction`` "z", "y" or "x" (track frame; module docstring): held DOFs index 0
        with value 0, zero rows off the track; ``(vals * u[dofs]).sum(1)`` is the displacement."""
        local, vals = self.track_line.local_rows(x, offset_y, height_z, direction)
        return to_model_rows(local, vals, self._table())

    def contact_rows(self, x, kinds=None, offsets=None) -> tuple[np.ndarray, np.ndarray]:
        """W^B rows of the bridge solver's contacts: ``rail_interpolation`` at ``x`` [m] with
        ``kinds`` "z" / "y" per contact (default all "z"), lateral ``offsets`` [m] (default 0) and
        the model's ``rail_height``."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        kinds = "z" if kinds is None else np.asarray(kinds)
        offsets = 0.0 if offsets is None else np.asarray(offsets, dtype=float)
        return self.rail_interpolation(x, offsets, self.rail_height, kinds)

    def monitor_rows(self, x, component: str = "z") -> tuple[np.ndarray, np.ndarray]:
        """Rows of the track-line displacement ``component`` ("z", "y" or "x") at ``x`` [m]."""
        return self.monitor_interpolation(x, component)

    def interpolation(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Vertical rows on the track line (e = h = 0), as ``BeamModel.interpolation``."""
        return self.rail_interpolation(x, 0.0, 0.0, "z")

    def monitor_interpolation(self, x, direction="z") -> tuple[np.ndarray, np.ndarray]:
        """Rows of the track line at track positions ``x`` [m] in ``direction`` (e = h = 0)."""
        return self.rail_interpolation(x, 0.0, 0.0, direction)

    def interpolation_matrix(self, x, offset_y=0.0, height_z=0.0, direction="z") -> sp.csc_matrix:
        """W^B for rail points at ``x`` (``rail_interpolation`` arguments): sparse (n_dof, n)."""
        return rows_to_matrix(*self.rail_interpolation(x, offset_y, height_z, direction), self.n_dof)
