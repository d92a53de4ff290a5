"""Time integration for linear subsystems: Newmark and generalized-alpha at constant step.

Every subsystem (each vehicle, the bridge) is linear,

    M a + C v + K u = F(t) + W lam                                   (method.md §1)

and advanced with the generalized-alpha family (Chung & Hulbert 1993). With
``alpha_m = alpha_f = 0``, ``beta = 1/4``, ``gamma = 1/2`` it is Newmark's average
acceleration rule of method.md §3. Equilibrium is written at t_{n+1-alpha}:

    M a_{n+1-am} + C v_{n+1-af} + K u_{n+1-af} = F_{n+1-af} + W lam     x_{n+1-a} = (1-a) x_{n+1} + a x_n

and the Newmark relations eliminate a_{n+1}, v_{n+1}, leaving

    Khat u_{n+1} = Fhat_{n+1} + W lam
    Khat = (1-am) a0 M + (1-af) a1 C + (1-af) K                       constant: factorized once
    Fhat = F_{n+1-af} + M[(1-am)(a0 u + a2 v + a3 a) - am a] + C[(1-af)(a1 u + a4 v + a5 a) - af v]
           - af K u                                                   (u, v, a at step n)

The code solves the same equation for the increment du = u_{n+1} - u_n,

    Khat du = R + W lam,   R = Fhat - Khat u_n
            = F_{n+1-af} - K u + M[(1-am)(a2 v + a3 a) - am a] + C[(1-af)(a4 v + a5 a) - af v]

so that the accelerations a_{n+1} = a0 du - a2 v - a3 a carry the round-off of du, not of u
(a0 = 1/(beta dt^2) is about 4e6 at dt = 1 ms).

In the generalized-alpha case ``lam`` is the contact force at t_{n+1-af}.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


class Scheme(enum.Enum):
    """Time-integration schemes offered to scenarios (``run.integrator``)."""

    NEWMARK = "newmark"
    GENERALIZED_ALPHA = "generalized-alpha"


@dataclass(frozen=True, slots=True)
class IntegratorParams:
    """Coefficients of the generalized-alpha / Newmark scheme at constant step ``dt`` [s]."""

    dt: float
    beta: float = 0.25
    gamma: float = 0.5
    alpha_m: float = 0.0
    alpha_f: float = 0.0

    @classmethod
    def newmark(cls, dt: float) -> IntegratorParams:
        """Newmark average acceleration (beta = 1/4, gamma = 1/2): method.md §3."""
        return cls(dt=dt)

    @classmethod
    def generalized_alpha(cls, dt: float, rho_inf: float = 0.8) -> IntegratorParams:
        """Chung-Hulbert generalized-alpha with spectral radius ``rho_inf`` at infinite frequency."""
        if not 0.0 <= rho_inf <= 1.0:
            raise ValueError(f"rho_inf must lie in [0, 1], got {rho_inf}")
        am = (2.0 * rho_inf - 1.0) / (rho_inf + 1.0)
        af = rho_inf / (rho_inf + 1.0)
        gamma = 0.5 - am + af
        beta = 0.25 * (1.0 - am + af) ** 2
        return cls(dt=dt, beta=beta, gamma=gamma, alpha_m=am, alpha_f=af)

    @property
    def a(self) -> tuple[float, float, float, float, float, float]:
        """The Newmark constants a0..a5 of method.md §3."""
        b, g, dt = self.beta, self.gamma, self.dt
        return (
            1.0 / (b * dt * dt),
            g / (b * dt),
            1.0 / (b * dt),
            1.0 / (2.0 * b) - 1.0,
            g / b - 1.0,
            dt * (g / (2.0 * b) - 1.0),
        )


def make_params(scheme: Scheme, dt: float, rho_inf: float = 0.8) -> IntegratorParams:
    """Integrator coefficients for ``scheme`` at step ``dt`` [s]."""
    if scheme is Scheme.NEWMARK:
        return IntegratorParams.newmark(dt)
    return IntegratorParams.generalized_alpha(dt, rho_inf)


@dataclass(frozen=True, slots=True)
class State:
    """Displacement u, velocity v and acceleration a of a subsystem at one step (SI units)."""

    u: np.ndarray
    v: np.ndarray
    a: np.ndarray


class LinearIntegrator:
    """Generalized-alpha integrator for ``M a + C v + K u = F + W lam`` with a constant ``Khat``.

    ``M``, ``C``, ``K`` are scipy.sparse or dense arrays of shape (n, n). ``Khat`` is assembled
    and factorized once, at construction; the time loop only back-substitutes.
    """

    def __init__(self, M, C, K, params: IntegratorParams):
        self.params = params
        self.M = sp.csr_matrix(M)
        self.C = sp.csr_matrix(C)
        self.K = sp.csr_matrix(K)
        a0, a1 = params.a[0], params.a[1]
        am, af = params.alpha_m, params.alpha_f
        self.Khat = sp.csc_matrix((1 - am) * a0 * self.M + (1 - af) * a1 * self.C + (1 - af) * self.K)
        self.n = self.Khat.shape[0]
        self._lu = spla.splu(self.Khat) if self.n else None
        self.n_factorizations = 1

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Back-substitute ``Khat x = rhs`` (rhs of shape (n,) or (n, k))."""
        if self.n == 0:
            return np.zeros_like(rhs)
        return self._lu.solve(rhs)

    def increment_rhs(self, state: State, F_next: np.ndarray, F_prev: np.ndarray) -> np.ndarray:
        """R of the module docstring (Khat du = R + W lam) from the state at step n and the
        loads at steps n+1 and n."""
        _, _, a2, a3, a4, a5 = self.params.a
        am, af = self.params.alpha_m, self.params.alpha_f
        u, v, a = state.u, state.v, state.a
        rhs = (1 - af) * F_next + af * F_prev if af else F_next.copy()
        rhs -= self.K @ u
        rhs += self.M @ ((1 - am) * (a2 * v + a3 * a) - am * a)
        rhs += self.C @ ((1 - af) * (a4 * v + a5 * a) - af * v)
        return rhs

    def update(self, state: State, du: np.ndarray) -> State:
        """Newmark update given the increment du = u_{n+1} - u_n (method.md §3)."""
        a0, _, a2, a3, _, _ = self.params.a
        g, dt = self.params.gamma, self.params.dt
        a_next = a0 * du - a2 * state.v - a3 * state.a
        v_next = state.v + dt * ((1 - g) * state.a + g * a_next)
        return State(u=state.u + du, v=v_next, a=a_next)
