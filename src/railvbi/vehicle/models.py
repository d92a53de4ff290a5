"""Vehicle models: plain factory functions returning matrices (SI units, z up, pitch about y).

Each vehicle is a linear subsystem ``M a + C v + K u = F_g + W lam`` (docs/formulation.md §1) with a
constant contact matrix W (n_dof, n_contacts). Contacts are listed front to back; contact j runs
at ``x_front(t) - contact_offsets[j]``. A point at longitudinal offset a_x (forward positive) from
a body's centre moves vertically by ``z - theta a_x`` (docs/formulation.md §6 with a_y = 0).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

GRAVITY = 9.81  # [m/s^2]


@dataclass(frozen=True)
class VehicleModel:
    """Matrices and contact layout of one vehicle.

    Attributes
    ----------
    kind : model name (``moving_force``, ``sprung_mass``, ``car2d``)
    dof_names : names of the DOFs, in the order of u (e.g. ``body.z``, ``body.pitch``)
    M, C, K : mass [kg, kg m^2], damping and stiffness matrices (dense, small)
    F : constant load vector: gravity [N, N m]
    W : contact matrix (n_dof, n_contacts); column j is the DOF combination that contact j follows
    contact_offsets : distance of each contact behind the front contact [m]
    loads : for ``moving_force`` only: the constant axle loads [N, downward] (no DOFs, no W)
    contact_kinds : per contact "z" (vertical) or "y" (lateral); empty = all vertical
    contact_y : per contact lateral offset from the track centre line [m]; None = all 0
    """

    kind: str
    dof_names: tuple[str, ...]
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    F: np.ndarray
    W: np.ndarray
    contact_offsets: np.ndarray
    loads: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_kinds: tuple[str, ...] = ()
    contact_y: np.ndarray | None = None

    @property
    def kinds(self) -> tuple[str, ...]:
        """Kind of each contact: "z" (vertical, the default) or "y" (lateral)."""
        return self.contact_kinds or ("z",) * self.n_contacts

    @property
    def lateral_offsets(self) -> np.ndarray:
        """Lateral offset of each contact from the track centre line [m] (default 0)."""
        return np.zeros(self.n_contacts) if self.contact_y is None else np.asarray(self.contact_y)

    @property
    def symmetric(self) -> bool:
        """K and C are symmetric, so F^V is (the interface solve may use Cholesky)."""
        return True

    @property
    def n_dof(self) -> int:
        """Number of DOFs."""
        return len(self.dof_names)

    @property
    def n_contacts(self) -> int:
        """Number of contacts (constrained or, for a moving force, loaded)."""
        return self.contact_offsets.size

    @property
    def is_constrained(self) -> bool:
        """True if the vehicle has DOFs and its contacts are kinematic constraints."""
        return self.n_dof > 0

    @functools.cached_property
    def static_contact_forces(self) -> np.ndarray:
        """Static wheel loads [N] on a rigid, smooth rail (moving force: the loads)."""
        if not self.is_constrained:
            return self.loads.copy()
        return static_equilibrium(self, np.zeros(self.n_contacts))[1]


def static_equilibrium(model: VehicleModel, r0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Static state u [m, rad] and contact forces lam [N] with the contacts on profile ``r0`` [m]."""
    n, nc = model.n_dof, model.n_contacts
    A = np.block([[model.K, -model.W], [model.W.T, np.zeros((nc, nc))]])
    x = sla.solve(A, np.concatenate([model.F, np.asarray(r0, dtype=float)]))
    return x[:n], x[n:]


def moving_force(load: float) -> VehicleModel:
    """A constant vertical axle load ``load`` [N, downward] with no DOFs."""
    z = np.zeros((0, 0))
    return VehicleModel(
        "moving_force", (), z, z, z, np.zeros(0), np.zeros((0, 1)), np.zeros(1), np.array([load])
    )


def sprung_mass(mass: float, stiffness: float, damping: float = 0.0, wheel_mass: float = 0.0):
    """A mass on a spring and dashpot over one contact point (the seed paper's first example).

    ::

          [ m ]      body.z
          |   |
          k   c
          |   |
          ( o )      wheel.z  (mass ``wheel_mass``, default 0: a massless contact point)
        ===========  rail

    Parameters: mass [kg], stiffness [N/m], damping [N s/m], wheel_mass [kg].
    """
    M = np.diag([mass, wheel_mass])
    K = stiffness * np.array([[1.0, -1.0], [-1.0, 1.0]])
    C = damping * np.array([[1.0, -1.0], [-1.0, 1.0]])
    F = -GRAVITY * np.array([mass, wheel_mass])
    W = np.array([[0.0], [1.0]])
    return VehicleModel("sprung_mass", ("body.z", "wheel.z"), M, C, K, F, W, np.zeros(1))


@dataclass(frozen=True)
class Car2dParams:
    """Parameters of the 10-DOF vertical-plane coach (docs/parameters.md §2.1: 2D sums of left and
    right).

    body_mass [kg], body_pitch_inertia [kg m^2], bogie_mass [kg], bogie_pitch_inertia [kg m^2],
    wheelset_mass [kg], primary_stiffness [N/m] and primary_damping [N s/m] per wheelset,
    secondary_stiffness [N/m] and secondary_damping [N s/m] per bogie, bogie_spacing 2 l_c [m]
    (bogie centre to bogie centre), wheelbase 2 l_t [m].
    """

    body_mass: float
    body_pitch_inertia: float
    bogie_mass: float
    bogie_pitch_inertia: float
    wheelset_mass: float
    primary_stiffness: float
    primary_damping: float
    secondary_stiffness: float
    secondary_damping: float
    bogie_spacing: float
    wheelbase: float


CAR2D_PRESETS: dict[str, Car2dParams] = {
    # ICE3 / AVE S103 coach (Goicolea 2014), docs/parameters.md §2.1
    "ice3": Car2dParams(47800, 1957888, 3500, 1715, 1800, 2.4e6, 2.0e4, 7.0e5, 4.0e4, 17.375, 2.5),
    # Shinkansen S300 (Wu & Yang 2003), docs/parameters.md §2.1
    "s300": Car2dParams(41750, 2.08e6, 3040, 3930, 1780, 1.18e6, 3.92e4, 5.30e5, 9.02e4, 17.5, 2.5),
    # Manchester benchmark (Iwnicki 1998), docs/parameters.md §2.1
    "manchester": Car2dParams(32000, 1.97e6, 2615, 1476, 1813, 2.4e6, 8.0e3, 8.6e5, 4.0e4, 19.0, 2.56),
    # Trailer car (Shock and Vibration 2014, art. 304219, Table 1), docs/parameters.md §1.3
    "trailer": Car2dParams(4.4e4, 2.7e6, 2.4e3, 2.2e3, 2.4e3, 1.4e6, 8.0e4, 6.0e5, 8.0e4, 17.375, 2.5),
}

CAR2D_DOFS = (
    "body.z",
    "body.pitch",
    "bogie1.z",
    "bogie1.pitch",
    "bogie2.z",
    "bogie2.pitch",
    "wheelset1.z",
    "wheelset2.z",
    "wheelset3.z",
    "wheelset4.z",
)


def _spring_rows(p: Car2dParams) -> list[np.ndarray]:
    """Rows B with Delta = B u for every suspension element, secondary first (per bogie)."""
    lc, lt = p.bogie_spacing / 2, p.wheelbase / 2
    rows = []
    for i, ax in enumerate((lc, -lc)):  # bogie 1 in front (+x), bogie 2 behind
        b = np.zeros(10)
        b[0], b[1] = 1.0, -ax  # body point above bogie i: z_c - theta_c a_x
        b[2 + 2 * i] = -1.0
        rows.append(b)
    for i in range(2):
        for j, ax in enumerate((lt, -lt)):
            b = np.zeros(10)
            b[2 + 2 * i], b[3 + 2 * i] = 1.0, -ax
            b[6 + 2 * i + j] = -1.0
            rows.append(b)
    return rows


def car2d(p: Car2dParams) -> VehicleModel:
    """The 10-DOF vertical-plane coach: car body bounce + pitch, two bogies, four wheelsets.

    ::

                 body (z, pitch)
        ==========================================
            |  ks, cs  |              |  ks, cs  |
          bogie1 (z, pitch)         bogie2 (z, pitch)
          |kp,cp|  |kp,cp|          |kp,cp|  |kp,cp|
           (w1)     (w2)             (w3)     (w4)
        --> x (travel)

    DOFs: ``CAR2D_DOFS``. Contacts: wheelsets 1-4, offsets 0, 2 l_t, 2 l_c, 2 l_c + 2 l_t behind
    the front wheelset; each wheelset's vertical displacement follows rail + irregularity.
    """
    rows = _spring_rows(p)
    k = [p.secondary_stiffness] * 2 + [p.primary_stiffness] * 4
    c = [p.secondary_damping] * 2 + [p.primary_damping] * 4
    K = functools.reduce(np.add, [ki * np.outer(b, b) for ki, b in zip(k, rows, strict=True)])
    C = functools.reduce(np.add, [ci * np.outer(b, b) for ci, b in zip(c, rows, strict=True)])
    m = [
        p.body_mass,
        p.body_pitch_inertia,
        p.bogie_mass,
        p.bogie_pitch_inertia,
        p.bogie_mass,
        p.bogie_pitch_inertia,
    ] + [p.wheelset_mass] * 4
    M = np.diag(m)
    F = np.zeros(10)
    F[[0, 2, 4, 6, 7, 8, 9]] = -GRAVITY * np.array([m[0], m[2], m[4]] + [p.wheelset_mass] * 4)
    W = np.zeros((10, 4))
    W[6:, :] = np.eye(4)
    offsets = np.array([0.0, p.wheelbase, p.bogie_spacing, p.bogie_spacing + p.wheelbase])
    return VehicleModel("car2d", CAR2D_DOFS, M, C, K, F, W, offsets)


@dataclass(frozen=True)
class ExternalModel(VehicleModel):
    """A vehicle railvbi does not build: it runs as a process of its own (docs/protocol.md) and
    only its layout is known here, the DOF count, the contacts and their static loads. Its
    matrices are zero placeholders: nothing in this process integrates it (an in-process run
    refuses it)."""

    static_loads: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def static_contact_forces(self) -> np.ndarray:
        """The static loads the scenario gives [N] (the vehicle's own, on a smooth rigid rail)."""
        return np.array(self.static_loads, dtype=float)


def external(n_dof: int, contact_offsets, static_loads, dof_names=None) -> ExternalModel:
    """The layout of an external vehicle: ``n_dof`` DOFs (named ``dof_names``, default
    ``dof0`` ...), contacts at ``contact_offsets`` [m] behind the front one with
    ``static_loads`` [N]."""
    n = int(n_dof)
    offsets = np.asarray(contact_offsets, dtype=float)
    names = tuple(dof_names) if dof_names else tuple(f"dof{i}" for i in range(n))
    z = np.zeros((n, n))
    return ExternalModel(
        "external",
        names,
        z,
        z,
        z,
        np.zeros(n),
        np.zeros((n, offsets.size)),
        offsets,
        static_loads=np.asarray(static_loads, dtype=float),
    )
