"""Lateral wheel-rail creep for ``car3d`` (docs/formulation.md §14): Kalker's linear theory.

Per wheelset, with V the train speed [m/s], y_c = y + r0 phi the lateral displacement of the
contact points (the rigid model's lateral column), y_r the lateral position of the rail under the
wheelset and e = y_c - y_r, psi the wheelset yaw and psi_r the rail's heading (the alignment's
slope) [rad]; de/dt is the rate of e along the moving contact:

    lateral creepage (both wheels)       xi_y = (de/dt)/V - psi + psi_r
    longitudinal creepage, left/right    xi_x = -+ (b0 psi_dot/V + gamma e / r0)

(spin creepage neglected). The rail forces on the wheelset, f11, f22 [N] per wheel:

    H   = -2 f22 xi_y - k_gy e           k_gy = W gamma / b0  (gravitational stiffness, W the
                                                               static axle load)
    M_z = -2 f11 b0 (b0 psi_dot/V + gamma e / r0)

The rail position y_r is a massless auxiliary DOF ``rail<i>.y`` per wheelset, tied rigidly to the
deck by the wheelset's lateral contact column (multiplier = H, the total lateral rail force), so the
vehicle stays linear with constant (non-symmetric) K and C: F^V = W^T Khat^-1 W stays constant and
the step exact. The creep coefficients come from Hertz's contact ellipse and Kalker's table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Steel wheel and rail (both bodies), the rail head's transverse radius, and Kalker's table column
YOUNG_MODULUS = 2.1e11  # E [Pa]
POISSON = 0.25  # nu [-]: the column of Kalker's table used (steel: 0.27-0.30)
SHEAR_MODULUS = YOUNG_MODULUS / (2 * (1 + POISSON))  # G [Pa]
RAIL_HEAD_RADIUS = 0.3  # R_r [m], transverse radius of the rail crown (60E1: 300 mm; [contact] key)

# Kalker's creepage coefficients C11, C22 at nu = 0.25 (Kalker 1967, "On the rolling contact of two
# elastic bodies in the presence of dry friction", Table; reprinted in Kalker 1990, Three-dimensional
# elastic bodies in rolling contact, and in Garg & Dukkipati 1984, Dynamics of railway vehicle
# systems, Table 4.2). Rows: a/b = 0.1 ... 1.0, then b/a = 0.9 ... 0.1 (a along the rolling
# direction x, b lateral). The C22 rows b/a = 0.5 ... 0.1 were corrected (4.90, 5.48, 6.40, 8.14,
# 12.8) against an independent transcription of the same table; the rest agreed.
_KALKER_RATIO = np.array(
    [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    + [1 / 0.9, 1 / 0.8, 1 / 0.7, 1 / 0.6, 1 / 0.5, 1 / 0.4, 1 / 0.3, 1 / 0.2, 1 / 0.1]
)  # a/b
_KALKER_C11 = np.array(
    [3.31, 3.37, 3.44, 3.53, 3.62, 3.72, 3.81, 3.91, 4.01, 4.12]
    + [4.22, 4.36, 4.54, 4.78, 5.10, 5.57, 6.34, 7.78, 11.7]
)
_KALKER_C22 = np.array(
    [2.52, 2.63, 2.75, 2.88, 3.01, 3.14, 3.28, 3.41, 3.54, 3.67]
    + [3.81, 3.99, 4.21, 4.50, 4.90, 5.48, 6.40, 8.14, 12.8]
)

# Kalker's spin coefficient C23 (lateral force from spin) at nu = 0.25, the same rows a/b: the
# nu = 0.25 row of a public C++ transcription of Kalker's table (``kLateralSpin`` of
# orvd::wheel_rail_contact, kalker_coefficient_table, whose C11 and C22 rows at nu = 0.25 equal the
# two above digit for digit; Kalker 1967 / 1990, Garg & Dukkipati 1984 Table 4.2 print the same
# table). f23 = G (a b)^{3/2} C23 [N m]. C33 (the spin moment) is not used (the spin moment is not
# modelled: docs/formulation.md §14.7).
_KALKER_C23 = np.array(
    [0.473, 0.603, 0.715, 0.823, 0.929, 1.03, 1.14, 1.25, 1.36, 1.47]
    + [1.59, 1.75, 1.95, 2.23, 2.62, 3.24, 4.32, 6.63, 14.6]
)

SATURATION_LAWS = ("shen-hedrick-elkins", "polach", "none")  # docs/formulation.md §14.5
SHE = "shen-hedrick-elkins"
POLACH = "polach"


def she_factor(beta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shen, Hedrick & Elkins (1983) reduction factor eps(beta) and d eps / d beta of the combined
    creep force, T = eps(beta) T_lin with beta = |T_lin| / (mu N) (Vehicle System Dynamics 12,
    pp. 79-83; Johnson's cubic in beta):

        beta <= 3:  eps = 1 - beta/3 + beta^2/27     (|T| = mu N (beta - beta^2/3 + beta^3/27))
        beta >  3:  eps = 1/beta                     (|T| = mu N)

    continuous with its first derivative at beta = 3 (eps = 1/3, eps' = -1/9)."""
    beta = np.asarray(beta, float)
    if beta.size and beta.max() <= 3.0:  # none saturated (the common case): the cubic only
        b27 = beta * (1.0 / 27.0)
        return 1.0 + beta * (b27 - 1.0 / 3.0), 2.0 * b27 - 1.0 / 3.0
    low = beta <= 3.0
    safe = np.where(low, 1.0, beta)
    eps = np.where(low, 1.0 - beta / 3.0 + beta * beta / 27.0, 1.0 / safe)
    deps = np.where(low, -1.0 / 3.0 + 2.0 * beta / 27.0, -1.0 / (safe * safe))
    return eps, deps


def polach_factor(beta: np.ndarray, kA: float = 1.0, kS: float = 1.0):
    """Polach's combined creep force |T| = mu N g(beta) and g'(beta), with beta = |T_lin| / (mu N)
    and Polach's gradient eps = (pi/4) beta (docs/formulation.md §14.5):

        g = (2/pi) (kA eps / (1 + (kA eps)^2) + arctan(kS eps))

    Polach 1999 (Vehicle System Dynamics Suppl. 33, pp. 728-739: eps = pi G a b c_J s / (4 Q mu),
    c_J = sqrt((c11 sx/s)^2 + (c22 sy/s)^2), i.e. pi |T_lin| / (4 mu N) with T_lin Kalker's linear
    force) has kA = kS = 1; Polach 2005 (Wear 258, pp. 992-1000) adds the reduction factors of the
    areas of adhesion and slip, kS <= kA <= 1. g increases from 0 to 1 (for kS <= kA it stays
    below 1), slope (kA + kS)/2 of Kalker's at beta = 0."""
    beta = np.asarray(beta, float)
    e = 0.25 * math.pi * beta
    a, b = kA * e, kS * e
    g = (2.0 / math.pi) * (a / (1.0 + a * a) + np.arctan(b))
    dg = 0.5 * (kA * (1.0 - a * a) / (1.0 + a * a) ** 2 + kS / (1.0 + b * b))
    return g, dg


# flange contact defaults (docs/guide/contact.md "Flange contact"): the nominal S1002 wheelset
# (back-to-back 1360 mm, flange thickness 32.5 mm) in standard gauge 1435 mm leaves
# (1435 - 1360 - 2 x 32.5) / 2 = 5 mm a side; S1002's flange angle is about 70 degrees; the
# lateral flange-rail stiffness (rail head and fastening, in series with the flange's Hertz
# contact) of the order of 1e8 N/m is an assumption (status: unconfirmed)
FLANGE_CLEARANCE = 0.005  # [m]
FLANGE_ANGLE_DEG = 70.0  # [deg]
FLANGE_STIFFNESS = 1.0e8  # [N/m]


def flange_forces(gap: np.ndarray, clearance: float, stiffness: float):
    """Flange forces F = k max(s - c, 0) [N] (n, 2) on the lateral approach s (n, 2) [m] of each
    flange to its rail (left: e, right: -e) and their derivatives dF/ds (n, 2, 2) (diagonal)."""
    s = np.asarray(gap, float)
    F = stiffness * np.maximum(s - clearance, 0.0)
    d = np.zeros((*s.shape, 2))
    d.reshape(*s.shape[:-1], 4)[..., ::3] = (s > clearance) * stiffness  # the diagonal
    return F, d


def saturated_creep_forces(
    N: np.ndarray,
    xi: np.ndarray,
    f0: np.ndarray,
    N0: np.ndarray,
    mu: float,
    saturation: str = SHE,
    polach: tuple[float, float] = (1.0, 1.0),
    spin: tuple[np.ndarray, np.ndarray] | None = None,
):
    """Creep forces T (n, 2) [N] (x, y) on n wheels and their derivatives dT/dxi (n, 2, 2) [N] and
    dT/dN (n, 2) [-] (docs/formulation.md §14.5); with ``spin`` also dT/dphi (n, 2) [N m].

    N (n,) normal loads [N] (<= 0: lifted, T = 0), xi (n, 2) creepages [-], f0 (n, 2) Kalker's
    coefficients (f11, f22) [N] at the reference loads N0 (n,) [N]. Kalker's coefficients follow
    the load through Hertz's ellipse, f = f0 (N/N0)^{2/3} (the semi-axes grow as N^{1/3}, their
    ratio does not change); the linear force T_lin = -f xi is saturated at mu N by
    ``saturation`` (``she_factor``; "polach": ``polach_factor`` with (kA, kS) = ``polach``, the
    force along -xi as Polach has it; "none": T = T_lin, load-dependent but linear in xi).

    ``spin`` = (phi (n,) [1/m], f23_0 (n,) [N m]): the spin creepages and Kalker's spin
    coefficient f23 at N0, f23 = f23_0 N/N0 (G (a b)^{3/2} C23 grows as N); the linear lateral
    force gains -f23 phi, T_lin = (-f11 xi_x, -f22 xi_y - f23 phi), and Shen-Hedrick-Elkins
    saturates that resultant (docs/formulation.md §14.7; Shen-Hedrick-Elkins only)."""
    if spin is not None:
        return _she_spin_forces(N, xi, f0, N0, mu, *spin)
    N = np.asarray(N, float)
    xi = np.asarray(xi, float)
    n = N.size
    on = N > 0.0
    every = bool(on.all())  # (no gathering and scattering: the common case)
    if not every and not on.any():
        return np.zeros((n, 2)), np.zeros((n, 2, 2)), np.zeros((n, 2))
    Np, xo, f0o, N0o = (N, xi, f0, N0) if every else (N[on], xi[on], f0[on], N0[on])
    scale = np.cbrt(Np / N0o)
    scale *= scale  # (N/N0)^{2/3}
    f = f0o * scale[:, None]  # (m, 2)
    L = f * xo
    np.negative(L, out=L)  # the linear forces -f xi
    if saturation == "none":
        J = np.zeros((Np.size, 2, 2))
        J[:, 0, 0], J[:, 1, 1] = -f[:, 0], -f[:, 1]
        return _on_wheels(on, every, L, J, (2.0 / 3.0) * L / Np[:, None])
    tau = np.hypot(L[:, 0], L[:, 1])
    cap = mu * Np
    beta = tau / cap
    if saturation == POLACH:
        return _on_wheels(on, every, *_polach_forces(xo, f, tau, cap, beta, Np, polach))
    eps, deps = she_factor(beta)
    To = L * eps[:, None]
    # dT/dxi = eps dL/dxi + eps' L (dbeta/dxi)^T; dL/dxi = -diag(f); dbeta/dxi = (dL/dxi)^T L/(tau cap)
    # = -f L / (tau cap): J = -q L (f L)^T - diag(eps f) with q = eps' / (tau cap) (at rest, tau = 0,
    # L = 0 and so the product is 0: tau is replaced by 1 only to divide)
    q = deps / (np.where(tau > 0.0, tau, 1.0) * cap)
    qL = L * q[:, None]
    np.negative(qL, out=qL)
    J = qL[:, :, None] * (f * L)[:, None, :]
    J.reshape(-1, 4)[:, ::3] -= f * eps[:, None]  # the diagonal, eps dL/dxi
    # dT/dN = eps dL/dN + eps' L dbeta/dN with dL/dN = (2/3) L / N, dbeta/dN = -beta / (3 N):
    # L (2 eps - eps' beta) / (3 N)
    dNo = L * ((2.0 * eps - deps * beta) / (3.0 * Np))[:, None]
    return _on_wheels(on, every, To, J, dNo)


def _she_spin_forces(N, xi, f0, N0, mu, phi, f23_0):
    """``saturated_creep_forces`` of Shen-Hedrick-Elkins with spin: (T, dT/dxi, dT/dN, dT/dphi).

    With L = (-f11 xi_x, -f22 xi_y - f23 phi), tau = |L|, beta = tau / (mu N), T = eps(beta) L:

        dT/dxi  = eps dL/dxi + eps' L dbeta/dxi^T,    dbeta/dxi = (dL/dxi)^T L / (tau mu N)
        dT/dphi = eps dL/dphi + eps' L dbeta/dphi,    dL/dphi = (0, -f23)
        dT/dN   = eps dL/dN + eps' L dbeta/dN,        dbeta/dN = L . dL/dN / (tau mu N) - beta / N

    with dL/dN = (2/3) (-f xi) / N + (0, -f23 phi / N) (f ~ N^{2/3}, f23 ~ N)."""
    N = np.asarray(N, float)
    xi = np.asarray(xi, float)
    n = N.size
    T, J = np.zeros((n, 2)), np.zeros((n, 2, 2))
    dN, dphi = np.zeros((n, 2)), np.zeros((n, 2))
    on = N > 0.0
    if not on.any():
        return T, J, dN, dphi
    Np, xo, ph = N[on], xi[on], np.asarray(phi, float)[on]
    f = f0[on] * (np.cbrt(Np / N0[on]) ** 2)[:, None]
    f23 = np.asarray(f23_0, float)[on] * Np / N0[on]
    L = -f * xo
    L[:, 1] -= f23 * ph
    dL_dN = (2.0 / 3.0) * (-f * xo) / Np[:, None]
    dL_dN[:, 1] -= f23 * ph / Np
    tau = np.hypot(L[:, 0], L[:, 1])
    cap = mu * Np
    beta = tau / cap
    eps, deps = she_factor(beta)
    moving = tau > 0.0
    w = np.where(moving, 1.0 / np.where(moving, tau * cap, 1.0), 0.0)  # 1 / (tau mu N), 0 at rest
    dbeta_xi = -f * L * w[:, None]  # (m, 2)
    Jo = np.zeros((Np.size, 2, 2))
    Jo[:, 0, 0], Jo[:, 1, 1] = -f[:, 0] * eps, -f[:, 1] * eps
    Jo += (deps[:, None, None] * L[:, :, None]) * dbeta_xi[:, None, :]
    dbeta_phi = -f23 * L[:, 1] * w
    dphio = deps[:, None] * L * dbeta_phi[:, None]
    dphio[:, 1] -= eps * f23
    dbeta_N = np.einsum("ij,ij->i", L, dL_dN) * w - beta / Np
    dNo = eps[:, None] * dL_dN + (deps * dbeta_N)[:, None] * L
    T[on], J[on], dN[on], dphi[on] = eps[:, None] * L, Jo, dNo, dphio
    return T, J, dN, dphi


def _on_wheels(on, every, T, J, dN):
    """(T, dT/dxi, dT/dN) of the wheels in contact ``on`` spread over all wheels (0 lifted)."""
    if every:
        return T, J, dN
    n = on.size
    To, Jo, dNo = np.zeros((n, 2)), np.zeros((n, 2, 2)), np.zeros((n, 2))
    To[on], Jo[on], dNo[on] = T, J, dN
    return To, Jo, dNo


def _polach_forces(xi, f, tau, cap, beta, N, k):
    """Polach's T = -mu N g(beta) xi/|xi| (m, 2) on the wheels in contact, dT/dxi (m, 2, 2), dT/dN
    (m, 2) (``saturated_creep_forces``). With n = xi/|xi|, dbeta/dxi = f^2 xi / (tau mu N),
    dbeta/dN = -beta / (3 N):

        dT/dxi = -mu N (g' n dbeta/dxi^T + g (I - n n^T) / |xi|),   dT/dN = -mu g n - mu N g' n dbeta/dN

    At xi = 0 (T = 0) the direction is not defined: the limit along the axes, -(kA + kS)/2 diag(f)."""
    g, dg = polach_factor(beta, *k)
    s = np.hypot(xi[:, 0], xi[:, 1])
    moving = s > 0.0
    safe = np.where(moving, s, 1.0)
    n = xi / safe[:, None]
    T = -(cap * g)[:, None] * n
    safe_tau = np.where(tau > 0.0, tau, 1.0)
    dbeta = f * f * xi / (safe_tau * cap)[:, None]  # (m, 2)
    P = np.eye(2)[None] - n[:, :, None] * n[:, None, :]
    J = -cap[:, None, None] * (
        dg[:, None, None] * n[:, :, None] * dbeta[:, None, :] + (g / safe)[:, None, None] * P
    )
    still = ~moving
    if still.any():
        J[still] = 0.0
        J[still, 0, 0] = -0.5 * (k[0] + k[1]) * f[still, 0]
        J[still, 1, 1] = -0.5 * (k[0] + k[1]) * f[still, 1]
    dN = -(cap / N * g)[:, None] * n - (cap * dg * (-beta / (3.0 * N)))[:, None] * n
    return T, J, dN


def hertz_ellipse(load: float, A: float, B: float) -> tuple[float, float]:
    """Semi-axes (a along x, b along y) [m] of Hertz's contact ellipse under the normal ``load`` [N].

    A, B [1/m]: half the relative curvatures in x and y (steel on steel, E* = E / (2 (1 - nu^2))).
    With e the eccentricity of the ellipse (major semi-axis a_M, minor b_M = a_M sqrt(1 - e^2)),
    K(e), E(e) the complete elliptic integrals and A_M <= B_M the curvature sums along the major and
    minor axes (Johnson 1985, Contact mechanics, §4.2, eqs. 4.39-4.40 with p0 = 3 P / (2 pi a b)):

        B_M / A_M = [E(e) / (1 - e^2) - K(e)] / [K(e) - E(e)]
        a_M^3 = 3 P (K(e) - E(e)) / (2 pi E* e^2 A_M)

    (circular limit A = B = 1/(2R): a^3 = 3 P R / (4 E*)).
    """
    if not (load > 0 and A > 0 and B > 0):
        raise ValueError("Hertz contact needs a positive load and positive curvatures")
    e_star = YOUNG_MODULUS / (2 * (1 - POISSON**2))
    Am, Bm = min(A, B), max(A, B)
    if Bm / Am < 1 + 1e-9:
        a = (3 * load / (8 * e_star * Am)) ** (1 / 3)
        return a, a
    from scipy.special import ellipe, ellipk  # here: scipy.special costs start-up time

    def ratio(m: float) -> float:  # m = e^2
        K, E = ellipk(m), ellipe(m)
        return (E / (1 - m) - K) / (K - E)

    lo, hi = 1e-12, 1 - 1e-15
    for _ in range(200):  # bisection: ratio(m) increases from 1 to infinity
        mid = 0.5 * (lo + hi)
        if ratio(mid) < Bm / Am:
            lo = mid
        else:
            hi = mid
    m = 0.5 * (lo + hi)
    major = (3 * load * (ellipk(m) - ellipe(m)) / (2 * np.pi * e_star * m * Am)) ** (1 / 3)
    minor = major * np.sqrt(1 - m)
    return (major, minor) if A <= B else (minor, major)


MIN_SPEED = 0.1  # [m/s] the linear creep law's damping 2 f22 / V grows without bound as V -> 0


def ellipse_ratio(rolling_radius: float, rail_head_radius: float) -> float:
    """a/b of Hertz's ellipse of a conical wheel of rolling radius r0 [m] on a rail crown of
    transverse radius R_r [m] (the ratio does not depend on the load); nan where the radii are too
    far apart for floating point. Kalker's table covers 0.1 <= a/b <= 10."""
    try:
        with np.errstate(all="ignore"):
            a, b = hertz_ellipse(1.0, 1 / (2 * rolling_radius), 1 / (2 * rail_head_radius))
            g = float(a / b)
    except (ValueError, ArithmeticError):
        return math.nan
    return g if math.isfinite(g) else math.nan


def kalker_coefficients(a: float, b: float) -> tuple[float, float]:
    """Kalker's linear creep coefficients (f11, f22) [N] of one contact ellipse (a along x, b along y
    [m]): f_ii = G a b C_ii with C_ii from Kalker's table at nu = 0.25, linear in a/b between its
    rows (a/b outside 0.1 ... 10 is refused)."""
    g = a / b
    if not _KALKER_RATIO[0] <= g <= _KALKER_RATIO[-1]:
        raise ValueError(f"contact ellipse a/b = {g:.3g} outside Kalker's table (0.1 to 10)")
    c11 = float(np.interp(g, _KALKER_RATIO, _KALKER_C11))
    c22 = float(np.interp(g, _KALKER_RATIO, _KALKER_C22))
    return SHEAR_MODULUS * a * b * c11, SHEAR_MODULUS * a * b * c22


def kalker_spin_coefficient(a: float, b: float) -> float:
    """Kalker's linear spin coefficient f23 [N m] of one contact ellipse (a along x, b along y
    [m]): f23 = G (a b)^{3/2} C23, C23 from Kalker's table at nu = 0.25 (``_KALKER_C23``), linear in
    a/b between its rows (a/b outside 0.1 ... 10 is refused)."""
    g = a / b
    if not _KALKER_RATIO[0] <= g <= _KALKER_RATIO[-1]:
        raise ValueError(f"contact ellipse a/b = {g:.3g} outside Kalker's table (0.1 to 10)")
    c23 = float(np.interp(g, _KALKER_RATIO, _KALKER_C23))
    return SHEAR_MODULUS * (a * b) ** 1.5 * c23


def default_spin_coefficient(
    wheel_load: float, rolling_radius: float, rail_head_radius: float = RAIL_HEAD_RADIUS
) -> float:
    """f23 [N m] of ``default_creep_coefficients``' ellipse (``kalker_spin_coefficient``)."""
    a, b = hertz_ellipse(wheel_load, 1 / (2 * rolling_radius), 1 / (2 * rail_head_radius))
    return kalker_spin_coefficient(a, b)


def default_creep_coefficients(
    wheel_load: float, rolling_radius: float, rail_head_radius: float = RAIL_HEAD_RADIUS
) -> tuple[float, float]:
    """(f11, f22) [N] for a conical wheel (transverse radius infinite) of rolling radius r0 [m] on a
    rail crown of transverse radius R_r [m] (default ``RAIL_HEAD_RADIUS``) under ``wheel_load``
    [N]: A = 1/(2 r0), B = 1/(2 R_r)."""
    a, b = hertz_ellipse(wheel_load, 1 / (2 * rolling_radius), 1 / (2 * rail_head_radius))
    return kalker_coefficients(a, b)


@dataclass(frozen=True)
class CreepLaw:
    """The linear creep law of every wheelset of one car3d (docs/formulation.md §14).

    speed V [m/s], conicity gamma [-], friction mu [-] (for a saturation law; unused by the linear
    law), f11, f22 [N] per wheel and wheelset (front first), axle_load W [N] per wheelset (the
    static wheel loads of the rigid-lateral model, left + right) for the gravitational stiffness
    k_gy = W gamma / b0, saturation "none".
    """

    speed: float
    conicity: float
    friction: float
    f11: tuple[float, ...]
    f22: tuple[float, ...]
    axle_load: tuple[float, ...]
    saturation: str = "none"
    polach: tuple[float, float] = (1.0, 1.0)  # Polach's (kA, kS) (saturation "polach")
    # flange contact (with a saturation law, docs/formulation.md §14.6): the lateral gap between
    # wheel flange and rail [m], the flange-rail contact stiffness [N/m] and the flange angle [rad]
    flange_clearance: float | None = None
    flange_stiffness: float = 0.0
    flange_angle: float = 0.0
    # spin creep (Shen-Hedrick-Elkins, docs/formulation.md §14.7): Kalker's f23 [N m] per wheelset
    # at the static wheel load; () without spin. The spin creepages ride on a "pseudo-wheel" per
    # wheelset after the flange pairs, whose two unknowns (the spin moments) are held at 0
    f23: tuple[float, ...] = ()

    @property
    def spin(self) -> bool:
        """True with spin creep."""
        return bool(self.f23)

    @property
    def nadal_limit(self) -> float | None:
        """Nadal's flange-climb limit (tan d - mu) / (1 + mu tan d) [-] at the flange angle d."""
        if self.flange_clearance is None:
            return None
        t = math.tan(self.flange_angle)
        return (t - self.friction) / (1 + self.friction * t)

    @property
    def wheel_coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """(f0 (n_wheels, 2) [N], N0 (n_wheels,) [N]): Kalker's (f11, f22) of every wheel (left,
        right per wheelset, front first) at its reference load N0 = W/2."""
        f0 = np.repeat(np.column_stack([self.f11, self.f22]), 2, axis=0)
        N0 = np.repeat(np.asarray(self.axle_load, float) / 2, 2)
        return f0, N0

    def wheel_forces(self, N: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """Creep forces (n_T,) [N] in the order (wheel, x|y) from the wheel loads N (n_wheels,)
        [N] and the creepages xi (n_T,) [-] (``saturated_creep_forces``)."""
        f0, N0 = self.wheel_coefficients
        xi = np.reshape(xi, (-1, 2))
        n_w = f0.shape[0]
        n_ws = n_w // 2
        spin = None
        if self.spin:  # the spin pairs after the wheels and the flange pairs
            phi = xi[xi.shape[0] - n_ws :].ravel()
            spin = (phi, np.repeat(np.asarray(self.f23, float), 2))
        T = saturated_creep_forces(
            N, xi[:n_w], f0, N0, self.friction, self.saturation, self.polach, spin
        )[0]
        if self.flange_clearance is not None and xi.shape[0] > n_w:  # flange pairs after the wheels
            F, _ = flange_forces(xi[n_w : n_w + n_ws], self.flange_clearance, self.flange_stiffness)
            T = np.vstack([T, F])
        if self.spin:
            T = np.vstack([T, np.zeros((n_ws, 2))])  # the spin moments: not modelled
        return T.ravel()

    def gravitational_stiffness(self, b0: float) -> np.ndarray:
        """k_gy = W gamma / b0 per wheelset [N/m]."""
        return np.asarray(self.axle_load) * self.conicity / b0


def _g(n_dof: int, index: dict[str, int], i: int, r0: float) -> np.ndarray:
    g = np.zeros(n_dof)
    g[index[f"wheelset{i + 1}.y"]] = 1.0
    g[index[f"wheelset{i + 1}.roll"]] = r0
    g[index[f"rail{i + 1}.y"]] = -1.0
    return g


def heading_load_matrix(law: CreepLaw, n_dof: int, index: dict[str, int], r0: float) -> np.ndarray:
    """H (n_dof, n_wheelsets): the load H psi_r of the rail's heading psi_r [rad] per wheelset.

    The lateral creepage relative to the rail is xi_y = (de/dt)/V - psi + psi_r when de/dt is the
    rate of e along the moving contact (docs/formulation.md §14.1); the psi_r term is the load
    -2 f22 psi_r g on the vehicle, column i of H = -2 f22_i g_i.
    """
    return np.column_stack([-2 * law.f22[i] * _g(n_dof, index, i, r0) for i in range(len(law.f22))])


def creep_matrices(
    law: CreepLaw, n_dof: int, index: dict[str, int], b0: float, r0: float
) -> tuple[np.ndarray, np.ndarray]:
    """(C_creep, K_creep) (n_dof, n_dof) to add to the car3d's C and K (left-hand side).

    Per wheelset i with g = e_y + r0 e_roll - e_rail (so e = g^T u) and e_psi the yaw DOF:

        C += (2 f22 / V) g g^T + (2 f11 b0^2 / V) e_psi e_psi^T
        K += k_gy g g^T - 2 f22 g e_psi^T + (2 f11 b0 gamma / r0) e_psi g^T      (not symmetric)
    """
    C = np.zeros((n_dof, n_dof))
    K = np.zeros((n_dof, n_dof))
    V, gamma = law.speed, law.conicity
    k_gy = law.gravitational_stiffness(b0)
    for i in range(len(law.f11)):
        g = _g(n_dof, index, i, r0)
        psi = np.zeros(n_dof)
        psi[index[f"wheelset{i + 1}.yaw"]] = 1.0
        f11, f22 = law.f11[i], law.f22[i]
        C += (2 * f22 / V) * np.outer(g, g) + (2 * f11 * b0**2 / V) * np.outer(psi, psi)
        K += k_gy[i] * np.outer(g, g) - 2 * f22 * np.outer(g, psi)
        K += (2 * f11 * b0 * gamma / r0) * np.outer(psi, g)
    return C, K
