"""A linear bridge under moving constant forces, by modal superposition with exact recurrences.

The bridge ``M a + C v + K u = F(t)`` with classical damping (C diagonal in the modal basis:
Rayleigh, constant or per-mode modal ratios) decouples on its mass-normalized modes phi_j,
u = sum_j phi_j q_j, into

    q_j'' + 2 zeta_j omega_j q_j' + omega_j^2 q_j = f_j(t),     f_j(t) = -sum_a P_a phi_j(x_a(t))

for axle loads P_a [N, downward] at x_a(t) = x0_a + v t, counted only while 0 <= x_a <= L (the
rigid approach carries the others). Every mode is solved exactly for a force varying linearly
between the samples t_n = n dt (first-order hold): with the state s = (q, q'),

    s_{n+1} = E s_n + G1 f_n + G2 (f_{n+1} - f_n),   [[E, G1, G2], [0, 1, 1], [0, 0, 1]] =
              expm(dt [[A, b, 0], [0, 0, 1/dt], [0, 0, 0]]),  A = [[0, 1], [-omega^2, -2 zeta omega]]

which is a second-order recursive filter from f_j to q_j (and to q_j''). With its complex pole
pair (an underdamped mode) it is one complex first-order recursion in the eigenvector coordinates
of E (:class:`DiagonalSteps`), run for all modes at once by blocks
(:func:`railvbi.numerics.recursion.linear_recursion`: numpy, no scipy.signal, which takes about a
second to import); any other mode (overdamped, rigid) goes through ``scipy.signal.lfilter``. The
accelerations satisfy the modal equations exactly at the samples, q'' = f - 2 zeta omega q' -
omega^2 q.

The modal forces: on an FE beam (:class:`BeamShapes`) every mode is a cubic on each element, so
a train's f_j(y) = -sum_a P_a phi_j(x0_a + y) is a piecewise cubic of its travel y, with a break
wherever an axle passes a node; the pieces are formed once per train (:func:`train_polynomials`,
the same for every speed) and each step's travel y = v (n dt) is evaluated in its piece: a few
operations per step and mode, however many axles are on the bridge. Other shapes sum the axles
on the bridge at each step.

Differences to the step-by-step solver (``railvbi.analysis.run.run_scenario``, Newmark or
generalized-alpha on the FE model): no period error of the time integrator (the step-by-step
solution of a mode at omega dt = 0.2 is about 0.3 % slow), and the mode shapes are evaluated
exactly between nodes; with all modes of an FE model both solve the same semi-discrete equations.
The bridge starts at rest, as in the step-by-step solver; no load may be on the bridge at t = 0.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from railvbi.errors import InputError
from railvbi.numerics.recursion import linear_recursion

SKIP_SHAPE = 1e-9  # modes with |phi(x_monitor)| below this times max|phi| at every monitor are skipped


class FastEngineError(InputError, ValueError):
    """The fast engine does not apply to this case (e.g. vehicles with DOFs, a 3D bridge)."""


@dataclass(frozen=True)
class ModalBasis:
    """Mass-normalized modes of a bridge and their damping, for moving vertical loads.

    Attributes
    ----------
    omega : (n,) circular frequencies [rad/s]
    zeta : (n,) damping ratios [-]
    length : length of the loaded track [m]; loads count for 0 <= x <= length
    shape : ``shape(x) -> (len(x), n)`` vertical deck displacement of each mode at positions x [m]
        (mass-normalized: phi^T M phi = 1, units m/sqrt(kg))
    """

    omega: np.ndarray
    zeta: np.ndarray
    length: float
    shape: Callable[[np.ndarray], np.ndarray]
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def n_modes(self) -> int:
        """Number of modes."""
        return self.omega.size

    def filters(self, dt: float):
        """The lfilter coefficients (b_q, b_a, a) of every mode at step ``dt`` [s] (computed once
        per step size: a sweep reuses them for every analysis)."""
        key = ("filters", float(dt))
        if key not in self._cache:
            self._cache[key] = _foh_filters(self.omega, self.zeta, float(dt))
        return self._cache[key]

    def sections(self, dt: float) -> np.ndarray:
        """:meth:`filters` as second-order sections for the compiled section loop: (2 n_modes,
        1, 6), b0 b1 b2 a0 a1 a2 of q for each mode, then of q'' (once per step size;
        writeable: the loop takes no read-only buffer, and does not write them)."""
        key = ("sections", float(dt))
        if key not in self._cache:
            b_q, b_a, a = self.filters(dt)
            sos = np.concatenate([np.hstack([b_q, a]), np.hstack([b_a, a])])
            self._cache[key] = np.ascontiguousarray(sos[:, None, :])
        return self._cache[key]

    def diagonal(self, dt: float) -> DiagonalSteps:
        """The modes' exact steps in eigenvector coordinates at step ``dt`` [s]
        (:class:`DiagonalSteps`; computed once per step size)."""
        key = ("diagonal", float(dt))
        if key not in self._cache:
            self._cache[key] = _diagonal_steps(self.omega, self.zeta, float(dt))
        return self._cache[key]

    @property
    def shape_scale(self) -> np.ndarray:
        """max |phi_j| over the bridge (sampled at 201 points) of every mode."""
        if "scale" not in self._cache:
            x = np.linspace(0.0, self.length, 201)
            self._cache["scale"] = np.max(np.abs(self.shape(x)), axis=0)
        return self._cache["scale"]

    def select(self, keep: np.ndarray) -> ModalBasis:
        """The basis restricted to the modes ``keep`` (indices or a boolean mask)."""
        idx = np.arange(self.n_modes)[keep]
        shape = self.shape
        sub = shape.select(idx) if hasattr(shape, "select") else (lambda x: shape(x)[:, idx])
        return ModalBasis(self.omega[idx], self.zeta[idx], self.length, sub)


class SineShapes:
    """phi_j(x) = scale sin(k_j x) (simply supported beam), evaluated at positions x [m]."""

    def __init__(self, k: np.ndarray, scale: float):
        self.k, self.scale = k, scale

    def __call__(self, x) -> np.ndarray:
        return self.scale * np.sin(np.multiply.outer(np.asarray(x, dtype=float), self.k))

    def select(self, idx) -> SineShapes:
        return SineShapes(self.k[idx], self.scale)

    def accumulate(self, rows: np.ndarray, x: np.ndarray, w: np.ndarray, n_rows: int) -> np.ndarray:
        """(n_rows, n) sums of w_i phi_j(x_i) over the points i of each row ``rows[i]``."""
        m = self.k.size
        idx = (rows[:, None] * m + np.arange(m)).ravel()
        vals = (w[:, None] * self(x)).ravel()
        return np.bincount(idx, weights=vals, minlength=n_rows * m).reshape(n_rows, m)


class BeamShapes:
    """Mode shapes ``Phi`` (n_dof, n) of a 2D beam FE model interpolated with its Hermite rows."""

    def __init__(self, fe, Phi: np.ndarray):
        self.fe, self.Phi = fe, Phi

    def __call__(self, x) -> np.ndarray:
        dofs, vals = self.fe.interpolation(np.asarray(x, dtype=float))
        Phi = self.Phi
        out = vals[:, 0, None] * Phi[dofs[:, 0]]
        for k in range(1, vals.shape[1]):
            out += vals[:, k, None] * Phi[dofs[:, k]]
        return out

    def select(self, idx) -> BeamShapes:
        return BeamShapes(self.fe, self.Phi[:, idx])

    @functools.cached_property
    def piecewise(self) -> tuple[np.ndarray, np.ndarray]:
        """The modes as cubics on each element: (x_nodes (n_el + 1,), C (n_el, 4, n)) with
        phi_j(x) = sum_p C[e, p, j] xi^p on element e, xi = (x - x_e) / l_e in [0, 1] (the
        Hermite interpolation is cubic in xi; fitted exactly through four points inside each
        element)."""
        xn = np.asarray(self.fe.x_nodes, dtype=float)
        xi = np.array([0.125, 0.375, 0.625, 0.875])
        le = np.diff(xn)
        pts = (xn[:-1, None] + xi[None, :] * le[:, None]).ravel()
        vals = self(pts).reshape(le.size, 4, -1)  # (n_el, point, mode)
        V_inv = np.linalg.inv(np.vander(xi, 4, increasing=True))  # point values -> coefficients
        return xn, np.einsum("pk,ekj->epj", V_inv, vals)

    def accumulate(self, rows: np.ndarray, x: np.ndarray, w: np.ndarray, n_rows: int) -> np.ndarray:
        """(n_rows, n) sums of w_i phi_j(x_i) over the points i of each row ``rows[i]``: the
        nodal loads of each row (w_i times the Hermite rows at x_i, 4 values a point) summed
        first, then projected on the modes, G Phi (fewer operations than 4 n a point)."""
        dofs, vals = self.fe.interpolation(x)
        n_dof = self.Phi.shape[0]
        idx = (rows[:, None] * n_dof + dofs).ravel()
        G = np.bincount(idx, weights=(w[:, None] * vals).ravel(), minlength=n_rows * n_dof)
        return G.reshape(n_rows, n_dof) @ self.Phi


def sine_basis(length: float, EI: float, mass: float, n_modes: int, zeta) -> ModalBasis:
    """The simply supported Euler-Bernoulli beam: phi_j = sqrt(2 / (m L)) sin(j pi x / L),
    omega_j = (j pi / L)^2 sqrt(EI / m); span ``length`` [m], ``EI`` [N m^2], ``mass`` [kg/m],
    ``zeta`` one ratio for every mode or one per mode [-]."""
    j = np.arange(1, int(n_modes) + 1)
    k = j * np.pi / length
    omega = k**2 * np.sqrt(EI / mass)
    scale = float(np.sqrt(2.0 / (mass * length)))
    z = np.broadcast_to(np.asarray(zeta, dtype=float), omega.shape).copy()
    return ModalBasis(omega, z, float(length), SineShapes(k, scale))


def basis_from_model(
    model, n_modes: int | None = None, max_frequency: float | None = None
) -> ModalBasis:
    """The modal basis of a 2D beam model (``railvbi.bridge.beam.BeamModel``, or a modal beam with
    ``Phi``, ``omega``, ``damping_ratios`` and ``full``), with the damping ratio of each mode
    phi_j^T C phi_j / (2 omega_j).

    A full FE model gives all its modes (or the ``n_modes`` lowest, or those up to
    ``max_frequency`` [Hz]). Raises :class:`FastEngineError` if C is not classical (not diagonal
    in the modal basis to 1e-8 of its diagonal), since the modes would then not decouple.
    """
    if hasattr(model, "Phi") and hasattr(model, "full"):  # a modal beam: its own modes
        Phi = np.asarray(model.Phi)
        omega = np.asarray(model.omega, dtype=float)
        zeta = np.asarray(model.damping_ratios, dtype=float)
        fe = model.full
    else:
        if not hasattr(model, "interpolation"):
            raise FastEngineError("bridge: the fast moving-force engine needs a 2D beam")
        fe = model
        M, K, C = (
            X.toarray() if hasattr(X, "toarray") else np.asarray(X) for X in (model.M, model.K, model.C)
        )
        w2, Phi = sla.eigh(K, M)
        omega = np.sqrt(np.maximum(w2, 0.0))
        Cm = Phi.T @ C @ Phi
        diag = np.diag(Cm).copy()
        off = Cm - np.diag(diag)
        if np.max(np.abs(off), initial=0.0) > 1e-8 * max(np.max(np.abs(diag), initial=0.0), 1e-300):
            raise FastEngineError(
                "bridge.damping: not classical (C is not diagonal on the modes); "
                "the fast engine needs Rayleigh or modal damping"
            )
        zeta = np.where(omega > 0, diag / (2.0 * np.where(omega > 0, omega, 1.0)), 0.0)
    keep = np.ones(omega.size, dtype=bool)
    if max_frequency is not None:
        keep &= omega / (2 * np.pi) <= max_frequency
    if n_modes is not None:
        keep &= np.arange(omega.size) < n_modes
    return ModalBasis(omega[keep], zeta[keep], float(fe.length), BeamShapes(fe, Phi[:, keep]))


def modal_forces(basis: ModalBasis, x0, P, speed: float, dt: float, n_steps: int) -> np.ndarray:
    """Modal forces f_j(t_n) = -sum_a P_a phi_j(x0_a + speed t_n) for steps n = 0..n_steps, shape
    (n_steps + 1, n_modes); axles count while 0 <= x <= length (positions as the step-by-step
    solver computes them: x0 + speed (n dt)). ``x0`` [m], ``P`` [N, downward]."""
    x0 = np.asarray(x0, dtype=float)
    P = np.asarray(P, dtype=float)
    if hasattr(basis.shape, "piecewise") and x0.size:
        return _piecewise_forces(basis, x0, P, speed, dt, n_steps)
    L, vh = basis.length, speed * dt
    F = np.zeros((n_steps + 1, basis.n_modes))
    # steps each axle can be on the bridge (one step of margin; the exact test is below)
    # (clipped before the cast: a train 1e300 m away has no int64 step)
    lo = np.clip(np.floor(-x0 / vh) - 1, 0, n_steps + 1).astype(np.int64)
    hi = np.clip(np.ceil((L - x0) / vh) + 2, 0, n_steps + 1).astype(np.int64)
    count = np.maximum(hi - lo, 0)
    if not count.sum():
        return F
    axle = np.repeat(np.arange(x0.size), count)
    start = np.repeat(np.cumsum(count) - count, count)
    n = np.repeat(lo, count) + (np.arange(axle.size) - start)
    x = x0[axle] + speed * (n * dt)
    on = (x >= 0.0) & (x <= L)
    n, x, axle = n[on], x[on], axle[on]
    shape = basis.shape
    if hasattr(shape, "accumulate"):  # SineShapes, BeamShapes
        return shape.accumulate(n, x, -P[axle], n_steps + 1)
    m = basis.n_modes
    idx = (n[:, None] * m + np.arange(m)).ravel()
    w = (-P[axle, None] * shape(x)).ravel()
    F[:] = np.bincount(idx, weights=w, minlength=F.size).reshape(F.shape)
    return F


def train_polynomials(basis: ModalBasis, x0: np.ndarray, P: np.ndarray):
    """:func:`piecewise_loads` of a train on a basis' modes, computed once per train and basis
    (the same for every speed)."""
    key = ("train", x0.tobytes(), P.tobytes())
    if key not in basis._cache:
        basis._cache[key] = piecewise_loads(basis.shape, x0, P)
    return basis._cache[key]


def piecewise_loads(shape, x0: np.ndarray, P: np.ndarray):
    """f_j(y) = -sum_a P_a phi_j(x0_a + y) as piecewise cubics of the travel y [m], for shapes
    phi_j that are cubic on each element (``shape.piecewise``: :class:`BeamShapes`, modes or
    influence lines): a cubic in y between the travels at which an axle passes a node (enters,
    leaves, or changes element). Returns (breaks (k,), coefficients (4, k, n)): on
    [breaks[i], breaks[i + 1]), f_j = sum_p coefficients[p, i, j] (y - breaks[i])^p (the last
    piece extends to infinity: every axle has left; before breaks[0] none has arrived).
    :func:`piecewise_values` evaluates them."""
    xn, C = shape.piecewise
    n_el = xn.size - 1
    breaks = np.unique((xn[None, :] - x0[:, None]).ravel())
    mid = 0.5 * (breaks[:-1] + breaks[1:])
    x = x0[None, :] + mid[:, None]  # (piece, axle) at mid-piece
    piece, axle = np.nonzero((x > xn[0]) & (x < xn[-1]))
    xa = x0[axle] + breaks[piece]  # the axle's position at the start of its piece
    e = np.clip(np.searchsorted(xn, x[piece, axle], side="right") - 1, 0, n_el - 1)
    le = xn[e + 1] - xn[e]
    xi0 = (xa - xn[e]) / le
    c = C[e]  # (pair, 4, n): cubic in xi; expanded about xi0 in t = (y - break) / le
    d0 = shape(xa)  # (the value itself interpolated: exactly 0 at a held node)
    d1 = (3.0 * c[:, 3] * xi0[:, None] + 2.0 * c[:, 2]) * xi0[:, None] + c[:, 1]
    d2 = 3.0 * c[:, 3] * xi0[:, None] + c[:, 2]
    d3 = c[:, 3]
    w = -P[axle][:, None] / le[:, None]  # (1 / le per power of t: coefficients in y - break)
    D = np.stack([d0 * -P[axle][:, None], d1 * w, d2 * w / le[:, None], d3 * w / le[:, None] ** 2])
    coef = np.zeros((4, breaks.size, C.shape[2]))
    np.add.at(coef, (slice(None), piece), D)
    return breaks, coef


def piecewise_values(breaks: np.ndarray, coef: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The piecewise cubics of :func:`piecewise_loads` at the travels ``y`` (ascending) [m]:
    (len(y), n), zero before the first piece."""
    out = np.zeros((y.size, coef.shape[2]))
    first = int(np.searchsorted(y, breaks[0], side="left")) if breaks.size else y.size
    if first >= y.size:
        return out
    y = y[first:]
    i = np.searchsorted(breaks, y, side="right") - 1
    s = (y - breaks[i])[:, None]
    f = np.take(coef[3], i, axis=0)  # Horner, one power's coefficients at a time
    for p in (2, 1, 0):
        f *= s
        f += np.take(coef[p], i, axis=0)
    out[first:] = f
    return out


PRUNE_COARSE = 16  # every this many travels give the lower bound of piecewise_max_abs


def piecewise_max_abs(breaks: np.ndarray, coef: np.ndarray, y: np.ndarray) -> np.ndarray:
    """max over the travels ``y`` (ascending) of |:func:`piecewise_values`| per column (n,), with
    the cubics evaluated in full only where they can reach it: every PRUNE_COARSE-th travel gives
    each column a lower bound (values taken at travels of ``y``), each piece an upper bound
    |c0| + |c1| h + |c2| h^2 + |c3| h^3 over its length h, and only the travels in pieces whose
    bound reaches some column's lower bound are evaluated (2% of them for a train's static
    companion on the 20 m beam). The same values as the full evaluation's maximum: the travels
    left out cannot exceed the lower bound."""
    n = coef.shape[2]
    if y.size == 0 or breaks.size == 0:
        return np.zeros(n)
    lb = np.abs(piecewise_values(breaks, coef, y[::PRUNE_COARSE])).max(axis=0, initial=0.0)
    h = np.empty(breaks.size)
    h[:-1] = np.diff(breaks)
    h[-1] = max(0.0, float(y[-1] - breaks[-1]))
    h = h[:, None]
    ub = np.abs(coef[0]) + h * (np.abs(coef[1]) + h * (np.abs(coef[2]) + h * np.abs(coef[3])))
    need = (ub * (1.0 + 1e-9) >= lb).any(axis=1)
    i = np.searchsorted(breaks, y, side="right") - 1
    ys = y[(i >= 0) & need[np.maximum(i, 0)]]
    out = lb
    for s0 in range(0, ys.size, 1 << 16):  # (bounded memory)
        vals = np.abs(piecewise_values(breaks, coef, ys[s0 : s0 + (1 << 16)]))
        out = np.maximum(out, vals.max(axis=0, initial=0.0))
    return out


def _piecewise_forces(basis: ModalBasis, x0, P, speed: float, dt: float, n_steps: int):
    """:func:`modal_forces` from the train's piecewise cubics (:func:`train_polynomials`): each
    step's travel y = speed (n dt) evaluated in its piece (a few operations per step and mode,
    whatever the number of axles on the bridge)."""
    breaks, coef = train_polynomials(basis, x0, P)
    return piecewise_values(breaks, coef, speed * (np.arange(n_steps + 1) * dt))


def _foh_matrices(omega: np.ndarray, zeta: np.ndarray, dt: float):
    """Per mode, the exact first-order-hold step s_{n+1} = E s_n + B0 f_n + B1 f_{n+1} of the
    state s = (q, q') (module docstring): E (n, 2, 2), B0, B1 (n, 2)."""
    n = omega.size
    # in the scaled state (q, q'/w), w = max(omega, 1/dt), the block's norm is about omega dt
    w = np.maximum(omega, 1.0 / dt)
    blk = np.zeros((n, 4, 4))
    blk[:, 0, 1] = w
    blk[:, 1, 0] = -(omega**2) / w
    blk[:, 1, 1] = -2.0 * zeta * omega
    blk[:, 1, 2] = 1.0 / w
    blk[:, 2, 3] = 1.0 / dt
    ex = np.stack([sla.expm(b * dt) for b in blk]) if n else np.zeros((0, 4, 4))
    S = np.ones((n, 2))
    S[:, 1] = w  # unscale: s = diag(1, w) s_scaled
    E = ex[:, :2, :2] * S[:, :, None] / S[:, None, :]
    G1, G2 = ex[:, :2, 2] * S, ex[:, :2, 3] * S
    return E, G1 - G2, G2


def _foh_filters(omega: np.ndarray, zeta: np.ndarray, dt: float):
    """Per mode, the lfilter coefficients (b_q, b_a, a) from the modal force to q and to q''
    (module docstring), each (n, 3)."""
    n = omega.size
    E, B0, B1 = _foh_matrices(omega, zeta, dt)
    # s_{n+1} = E s_n + B0 f_n + B1 f_{n+1}; w = s - B1 f: w_{n+1} = E w_n + (E B1 + B0) f_n
    Bd = np.einsum("nij,nj->ni", E, B1) + B0
    tr = E[:, 0, 0] + E[:, 1, 1]
    det = E[:, 0, 0] * E[:, 1, 1] - E[:, 0, 1] * E[:, 1, 0]
    a = np.stack([np.ones(n), -tr, det], axis=1)

    def numerator(c, d):  # y = c s + d f  ->  y = c w + (c B1 + d) f
        D = np.einsum("ni,ni->n", c, B1) + d
        c1, c2, b1, b2 = c[:, 0], c[:, 1], Bd[:, 0], Bd[:, 1]
        e11, e12, e21, e22 = E[:, 0, 0], E[:, 0, 1], E[:, 1, 0], E[:, 1, 1]
        z1 = c1 * b1 + c2 * b2
        z0 = -c1 * e22 * b1 + c1 * e12 * b2 + c2 * e21 * b1 - c2 * e11 * b2
        return np.stack([D, z1 - D * tr, z0 + D * det], axis=1)

    b_q = numerator(np.stack([np.ones(n), np.zeros(n)], axis=1), np.zeros(n))
    b_a = numerator(np.stack([-(omega**2), -2.0 * zeta * omega], axis=1), np.ones(n))
    return b_q, b_a, a


@dataclass(frozen=True)
class DiagonalSteps:
    """The exact steps of the modes with a complex pole pair, in eigenvector coordinates. With
    E v = lam v (Im lam > 0), s_n = v z_n + conj(v z_n) and z_{n+1} = lam z_n + alpha f_n +
    beta f_{n+1}; the part w_n = z_n - beta f_n not fed by the same sample's force steps as
    w_{n+1} = lam w_n + gamma f_n (gamma = lam beta + alpha), and

        q_n = d_q f_n + 2 Re(v_q w_n),    q''_n = d_a f_n + 2 Re(c_a w_n),

    d_q = B1_q, d_a = 1 - omega^2 B1_q - 2 zeta omega B1_v (the direct terms, formed once: for a
    mode far above the sampling rate q'' is a small difference of f and omega^2 q, and the
    recursion then carries only the small part), c_a = -omega^2 v_q - 2 zeta omega v_v.
    ``modes``: the modes this covers (the others, e.g. overdamped, go through
    ``scipy.signal.lfilter``)."""

    modes: np.ndarray
    lam: np.ndarray
    gamma: np.ndarray
    v_q: np.ndarray
    c_a: np.ndarray
    d_q: np.ndarray
    d_a: np.ndarray


POLE_PAIR = 1e-8  # a mode is stepped in eigenvector coordinates if (tr^2 - 4 det) < -this tr^2


def _diagonal_steps(omega: np.ndarray, zeta: np.ndarray, dt: float) -> DiagonalSteps:
    """:class:`DiagonalSteps` of the modes whose step matrix E has a well separated complex pole
    pair (underdamped modes; a critically damped or rigid mode has a defective E)."""
    E, B0, B1 = _foh_matrices(omega, zeta, dt)
    tr = E[:, 0, 0] + E[:, 1, 1]
    det = E[:, 0, 0] * E[:, 1, 1] - E[:, 0, 1] * E[:, 1, 0]
    disc = tr**2 - 4.0 * det
    ok = (disc < -POLE_PAIR * tr**2) & (np.abs(E[:, 0, 1]) > 0.0) & (omega > 0.0)
    ok &= np.isfinite(E).all(axis=(1, 2)) & (det > 0.0)
    idx = np.flatnonzero(ok)
    E, B0, B1, tr, disc = E[idx], B0[idx], B1[idx], tr[idx], disc[idx]
    lam = 0.5 * (tr + 1j * np.sqrt(-disc))
    v0 = E[:, 0, 1].astype(complex)  # (E - lam) v = 0: v = (E01, lam - E00)
    v1 = lam - E[:, 0, 0]
    det_v = v0 * np.conj(v1) - np.conj(v0) * v1  # V = [v, conj v]; row 0 of V^-1 below
    l0, l1 = np.conj(v1) / det_v, -np.conj(v0) / det_v
    alpha = l0 * B0[:, 0] + l1 * B0[:, 1]
    beta = l0 * B1[:, 0] + l1 * B1[:, 1]
    w, z = omega[idx], zeta[idx]
    c_a = -(w**2) * v0 - 2.0 * z * w * v1
    d_a = 1.0 - w**2 * B1[:, 0] - 2.0 * z * w * B1[:, 1]
    return DiagonalSteps(idx, lam, lam * beta + alpha, v0, c_a, B1[:, 0].copy(), d_a)


def modal_response(basis: ModalBasis, F: np.ndarray, dt: float, weights: np.ndarray | None = None):
    """Exact first-order-hold response of every mode to the modal forces ``F`` (n_steps + 1,
    n_modes), from rest (F[0] must be 0): (q, q'') of shape (n_steps + 1, n_modes), or, with
    ``weights`` (n_modes, n_out), the superposed outputs (q @ weights, q'' @ weights).

    Each mode's q and q'' are its force through two second-order sections (:func:`_foh_filters`:
    the exact step's transfer functions) run by scipy's compiled section loop
    (:func:`railvbi.standards.en1991.compiled_sosfilt`, loaded without scipy.signal; about 4x
    faster than the recursions below, the same numbers to ~1e-12 of the largest value). Without
    that loop, the modes with a complex pole pair (all underdamped ones) are stepped together in
    eigenvector coordinates (:class:`DiagonalSteps`,
    :func:`railvbi.numerics.recursion.linear_recursion`), any other mode (overdamped,
    critically damped, rigid) through ``scipy.signal.lfilter``."""
    if np.any(F[0] != 0.0):
        raise FastEngineError("train: a load is on the bridge at t = 0 (the bridge starts at rest)")
    from railvbi.standards.en1991 import compiled_sosfilt

    loop = compiled_sosfilt()
    if loop is not None and F.shape[0] > 1:
        q, qa = _biquad_response(loop, basis.sections(dt), F)
        return (q, qa) if weights is None else (q @ weights, qa @ weights)
    d = basis.diagonal(dt)
    q = np.zeros_like(F)
    qa = np.zeros_like(F)
    if d.modes.size and F.shape[0] > 1:
        Fd = np.ascontiguousarray(F[:, d.modes].T)  # (modes, n + 1): time along the rows
        w = linear_recursion(d.lam, d.gamma[:, None] * Fd[:, :-1])  # w_1 .. w_n (w_0 = 0)
        qd = d.d_q[:, None] * Fd
        qd[:, 1:] += 2.0 * (d.v_q[:, None] * w).real
        q[:, d.modes] = qd.T
        Fd *= d.d_a[:, None]
        Fd[:, 1:] += 2.0 * (d.c_a[:, None] * w).real
        qa[:, d.modes] = Fd.T
    rest = np.setdiff1d(np.arange(basis.n_modes), d.modes)
    if rest.size:
        from scipy.signal import lfilter  # (about 1 s to import: only for such modes)

        b_q, b_a, a = basis.filters(dt)
        for j in rest:
            q[:, j] = lfilter(b_q[j], a[j], F[:, j])
            qa[:, j] = lfilter(b_a[j], a[j], F[:, j])
    if weights is None:
        return q, qa
    return q @ weights, qa @ weights


def _biquad_response(loop, sections: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(q, q'') (n + 1, modes) of :func:`modal_response` by the compiled section loop ``loop``:
    ``sections`` (2 modes, 1, 6) the sections of q (the first ``modes``) and of q'' (the
    others), each row of the forces filtered in place from rest."""
    m = F.shape[1]
    X = np.empty((2 * m, F.shape[0]))
    X[:m] = F.T
    X[m:] = F.T
    for row in range(2 * m):
        loop(sections[row], X[row : row + 1], np.zeros((1, 1, 2)))
    return np.ascontiguousarray(X[:m].T), np.ascontiguousarray(X[m:].T)


def max_abs_product(Q: np.ndarray, W: np.ndarray, lower: float = 0.0) -> tuple[float, int]:
    """max over rows t and columns p of |(Q W)[t, p]| and its column p (the first in column order
    of those that reach it), without forming Q W where it cannot be reached: a row's values are
    bounded by b_t = sum_j |Q_tj| max_p |W_jp|, so only the rows with b_t >= ``lower`` (a value
    known not to exceed the maximum, e.g. that of some columns) are multiplied out. ``Q`` (n, m),
    ``W`` (m, p). The result is that of the full product (each entry is the same dot product).
    Returns (0.0, 0) if every row is below ``lower`` (i.e. ``lower`` exceeded the maximum)."""
    if Q.shape[0] == 0 or W.shape[1] == 0:
        return 0.0, 0
    bound = np.abs(Q) @ np.max(np.abs(W), axis=1)
    # (1 + 1e-12): b_t and the products are rounded; the margin covers any rounding of m terms
    rows = np.flatnonzero(bound * (1.0 + 1e-12) >= lower)
    if rows.size == 0:
        return 0.0, 0
    peak = np.max(np.abs(Q[rows] @ W), axis=0)
    p = int(np.argmax(peak))
    return float(peak[p]), p


@dataclass(frozen=True)
class MovingForceResponse:
    """Deck histories at the monitors in modal form: t (n_steps + 1,) [s]; q, modal_a
    (n_steps + 1, modes) modal displacements and accelerations; weights (modes, n_monitors) the
    modes at the monitors; modes: modes used. The histories at the monitors, u = q @ weights and
    a = modal_a @ weights (n_steps + 1, n_monitors) vertical displacement [m] and acceleration
    [m/s^2], upward positive, are formed on first use (a sweep's envelope over many deck points
    needs only their peaks: :func:`max_abs_product`; and a linear filter of ``a`` is that of
    ``modal_a`` times ``weights``)."""

    t: np.ndarray
    q: np.ndarray
    modal_a: np.ndarray
    weights: np.ndarray
    modes: int

    @functools.cached_property
    def u(self) -> np.ndarray:
        """(n_steps + 1, n_monitors) vertical deck displacement at the monitors [m]."""
        return self.q @ self.weights

    @functools.cached_property
    def a(self) -> np.ndarray:
        """(n_steps + 1, n_monitors) vertical deck acceleration at the monitors [m/s^2]."""
        return self.modal_a @ self.weights

    @property
    def peaks(self) -> tuple[np.ndarray, np.ndarray]:
        """max |u| [m] and max |a| [m/s^2] at each monitor."""
        return np.max(np.abs(self.u), axis=0), np.max(np.abs(self.a), axis=0)


def moving_forces(
    basis: ModalBasis,
    x0,
    P,
    speed: float,
    dt: float,
    n_steps: int,
    monitor_x,
) -> MovingForceResponse:
    """Deck response at ``monitor_x`` [m] to loads ``P`` [N, downward] starting at ``x0`` [m]
    (<= 0: off the bridge) and moving at ``speed`` [m/s], sampled every ``dt`` [s] for
    ``n_steps`` steps (module docstring). Modes with no displacement at any monitor are skipped.
    The response keeps the modal histories and the mode shapes at the monitors
    (:class:`MovingForceResponse`)."""
    mon = basis.shape(np.asarray(monitor_x, dtype=float))  # (n_mon, n_modes)
    used = np.any(np.abs(mon) > SKIP_SHAPE * basis.shape_scale, axis=0)
    key = ("select", used.tobytes())
    if key not in basis._cache:
        basis._cache[key] = basis.select(used)
    sub = basis._cache[key]
    F = modal_forces(sub, x0, P, speed, dt, n_steps)
    t = np.arange(n_steps + 1) * dt
    q, qa = modal_response(sub, F, dt)
    return MovingForceResponse(t, q, qa, np.ascontiguousarray(mon[:, used].T), int(used.sum()))


def moving_force_response(sc, n_modes: int | None = None, max_frequency: float | None = None):
    """The fast engine on a scenario (``railvbi.scenario.model.Scenario``) of moving forces on a 2D beam:
    its monitors, speed, dt and steps; the bridge model's modes (all, or ``n_modes`` /
    ``max_frequency`` [Hz], see :func:`basis_from_model`). Raises :class:`FastEngineError` if the
    scenario has vehicles with DOFs or a 3D bridge."""
    if sc.bridge["kind"] != "beam":
        raise FastEngineError("bridge.kind: the fast moving-force engine needs a 2D beam")
    train = sc.build_train()
    if train.n_constraints:
        raise FastEngineError("vehicles: the fast moving-force engine takes moving forces only")
    basis = basis_from_model(sc.build_bridge(), n_modes, max_frequency)
    return moving_forces(
        basis,
        train.load_x0,
        train.load_forces,
        sc.run["speed"],
        sc.run["dt"],
        sc.n_steps(train),
        [m.x for m in sc.monitors],
    )
