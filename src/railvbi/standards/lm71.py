"""EN 1991-2 §6.3.2 Load Model 71 and the static side of the dynamic check (SI units).

LM71 (EN 1991-2 §6.3.2, Figure 6.1): four axles of Q_vk = 250 kN, 1.6 m apart, with a uniformly
distributed q_vk = 80 kN/m on both sides, up to 0.8 m from the outer axles, unlimited in length;
both multiplied by alpha (1.0 unless the line is classified: 0.75 ... 1.46).

Dynamic factors for a simply supported span of determinant length L_phi [m] (EN 1991-2 §6.4.5.2,
eqs. 6.4 and 6.5; L_phi = L for a simply supported beam, Table 6.2 case 5.1):

    Phi_2 = 1.44 / (sqrt(L_phi) - 0.2) + 0.82,   1.00 <= Phi_2 <= 1.67   (carefully maintained track)
    Phi_3 = 2.16 / (sqrt(L_phi) - 0.2) + 0.73,   1.00 <= Phi_3 <= 2.00   (standard maintenance)

The track-irregularity allowance of EN 1991-2 Annex C (eq. C.4), for v [m/s] and the first natural
frequency n0 [Hz] of the unloaded span:

    phi'' = a / 100 [56 exp(-(L_phi/10)^2) + 50 (n0 L_phi / 80 - 1) exp(-(L_phi/20)^2)],  phi'' >= 0
    a = v / 22 for v <= 22 m/s, else 1

and the check of EN 1991-2 §6.4.6.5(3) (eq. 6.16): the real or HSLM train's static effect times
(1 + phi'dyn + phi''/2) (carefully maintained track; phi'' for standard maintenance) shall not
exceed Phi_2 (or Phi_3) x LM71, with phi'dyn = max |y_dyn| / max |y_stat| - 1 from the dynamic
analysis.

First natural frequency limits (EN 1991-2 §6.4.4, Figure 6.10), 4 m <= L <= 100 m:

    upper  n0 = 94.76 L^-0.748
    lower  n0 = 80 / L             (4 m <= L <= 20 m)
           n0 = 23.58 L^-0.592     (20 m < L <= 100 m)

Deflection limit for passenger comfort (EN 1990 A2.4.4.3) is speed- and span-dependent (Figure
A2.3) and not tabulated here; the limit kept here is the one of the deformation check of EN 1990
A2.4.4.2.3(1) under LM71 x Phi: delta <= L / 600.
"""

from __future__ import annotations

import math

Q_VK = 250e3  # [N] per axle
Q_VK_SPACING = 1.6  # [m]
QV_K = 80e3  # [N/m]
DEFLECTION_RATIO = 600.0  # EN 1990 A2.4.4.2.3(1): max vertical deflection L / 600 under LM71 x Phi


def phi2(L_phi: float) -> float:
    """Phi_2 of EN 1991-2 eq. 6.4 (carefully maintained track), clamped to [1.00, 1.67]."""
    return min(1.67, max(1.0, 1.44 / (math.sqrt(L_phi) - 0.2) + 0.82))


def phi3(L_phi: float) -> float:
    """Phi_3 of EN 1991-2 eq. 6.5 (standard maintenance), clamped to [1.00, 2.00]."""
    return min(2.0, max(1.0, 2.16 / (math.sqrt(L_phi) - 0.2) + 0.73))


def phi_irregularity(L_phi: float, n0: float, v: float) -> float:
    """phi'' of EN 1991-2 Annex C eq. C.4 (module docstring), >= 0."""
    a = v / 22.0 if v <= 22.0 else 1.0
    value = (
        a
        / 100.0
        * (
            56.0 * math.exp(-((L_phi / 10.0) ** 2))
            + 50.0 * (n0 * L_phi / 80.0 - 1.0) * math.exp(-((L_phi / 20.0) ** 2))
        )
    )
    return max(0.0, value)


def frequency_limits(L: float) -> tuple[float, float] | None:
    """(lower, upper) first natural frequency limits of Figure 6.10 [Hz] for span L [m]; None
    outside 4 m <= L <= 100 m."""
    if not 4.0 <= L <= 100.0:
        return None
    lower = 80.0 / L if L <= 20.0 else 23.58 * L**-0.592
    return lower, 94.76 * L**-0.748


def lm71_loads(x_centre: float, x_from: float, x_to: float, alpha: float = 1.0, step: float = 0.1):
    """LM71 as point loads (x [m], P [N]) with its axle group centred at ``x_centre``: the four
    axles and the distributed load lumped every ``step`` [m] between ``x_from`` and ``x_to``
    outside the axle zone (0.8 m beyond the outer axles)."""
    xs = [x_centre + (k - 1.5) * Q_VK_SPACING for k in range(4)]
    ps = [alpha * Q_VK] * 4
    zone = 1.5 * Q_VK_SPACING + 0.8
    n = max(1, int(math.ceil((x_to - x_from) / step)))
    h = (x_to - x_from) / n
    for i in range(n):
        x = x_from + (i + 0.5) * h
        if abs(x - x_centre) > zone:
            xs.append(x)
            ps.append(alpha * QV_K * h)
    return xs, ps
