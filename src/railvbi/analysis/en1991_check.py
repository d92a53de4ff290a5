"""``railvbi en1991 check SCENARIO``: the static side of the EN 1991-2 dynamic check of a bridge.

- the first natural frequency against the limits of EN 1991-2 Figure 6.10;
- the Figure 6.9 flowchart ("is a dynamic analysis required?"), the branches railvbi can decide:
  V > 200 km/h: required; a simple structure with n0 outside Figure 6.10: required; otherwise the
  next branches need (v/n0)_lim of Annex F (Tables F.1/F.2), which railvbi does not hold, and a
  continuous structure needs Note 4 and Annex F: both reported as not decided, with the reason;
- LM71 (alpha) x Phi_2 or Phi_3 static: the largest vertical deflection over the deck against
  L / 600 (EN 1990 A2.4.4.2.3(1)), and the end rotations (value only: their limits depend on the
  track-bridge system, EN 1991-2 §6.5.4.5.2, not assessed).

The static deflections are those of the bridge model's own stiffness K, the loads through its
contact rows (LM71 as point loads: standards.lm71.lm71_loads), with the axle group stepped over the
bridge every 0.05 m; the distributed load covers the whole bridge (for a continuous structure the
unfavourable parts only would govern: noted in the criterion).
"""

from __future__ import annotations

import numpy as np

from railvbi.scenario.model import Scenario
from railvbi.standards import lm71
from railvbi.standards.criteria import Criterion, not_assessed

POSITION_STEP = 0.05  # [m] of the LM71 axle group over the bridge
CRITERIA = ("frequency_limits", "flowchart", "deflection_LM71", "end_rotation_LM71", "twist_LM71")


def lm71_static(sc: Scenario, alpha: float = 1.0) -> dict:
    """Max |static deflection| over the deck points [m] (and where), and the end rotations [rad]
    of LM71 x alpha stepped over the bridge (module docstring), for alpha = 1 unless given."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    model = sc.build_bridge()
    K = model.K.tocsc() if sp.issparse(model.K) else sp.csc_matrix(model.K)
    solve = spla.splu(K).solve
    L = sc.bridge_length
    pts = np.array([m.x for m in sc.deck_points])
    h = 1e-4 * L
    ends = np.array([h, L - h])
    xs_all = np.concatenate([pts, ends])
    dofs, vals = model.monitor_rows(xs_all, "z")
    n = model.n_dof
    best = (0.0, 0.0, 0.0)
    rot = np.zeros(2)
    centres = np.arange(0.0, L + 1e-9, POSITION_STEP)
    for xc in centres:
        x, p = lm71.lm71_loads(float(xc), 0.0, L, alpha)
        x = np.asarray(x)
        p = np.asarray(p)
        on = (x >= 0.0) & (x <= L)
        d, v = model.contact_rows(x[on], ("z",) * int(on.sum()), np.zeros(int(on.sum())))
        f = np.zeros(n)
        np.add.at(f, d, -v * p[on][:, None])  # downward loads
        u = solve(f)
        w = np.einsum("ij,ij->i", vals, u[dofs])
        k = int(np.argmax(np.abs(w[: pts.size])))
        if abs(w[k]) > best[0]:
            best = (abs(float(w[k])), float(pts[k]), float(xc))
        rot = np.maximum(rot, np.abs(w[pts.size :]) / h)
    return {"deflection": best[0], "x": best[1], "centre": best[2], "end_rotations": rot.tolist()}


def check(
    sc: Scenario, speed_kmh: float | None = None, alpha: float = 1.0, maintenance: str = "careful"
):
    """The criteria of ``railvbi en1991 check`` (module docstring) and the flowchart's steps."""
    from railvbi.scenario.timestep import cached_frequencies

    f = cached_frequencies(sc)
    n0 = f[0]
    spans = sc.bridge.get("spans") or [sc.bridge_length]
    L = float(max(spans))
    v = speed_kmh if speed_kmh is not None else sc.run["speed"] * 3.6
    out: list[Criterion] = []
    steps: list[str] = []
    limits = lm71.frequency_limits(L)
    fig610 = "EN 1991-2 6.4.4, Figure 6.10"
    if limits is None:
        out.append(
            not_assessed(
                "frequency_limits",
                "first natural frequency n0 within Figure 6.10",
                "Hz",
                fig610,
                fig610,
                f"L = {L:g} m is outside 4-100 m",
            )
        )
    else:
        lo, hi = limits
        inside = lo <= n0 <= hi
        out.append(
            Criterion(
                "frequency_limits_upper",
                "n0 below the upper limit of Figure 6.10",
                n0,
                hi,
                "Hz",
                fig610,
                "EN 1991-2 Figure 6.10: 94.76 L^-0.748",
                governing={"L_m": L},
            )
        )
        out.append(
            Criterion(
                "frequency_limits_lower",
                "n0 above the lower limit of Figure 6.10",
                n0,
                lo,
                "Hz",
                fig610,
                "EN 1991-2 Figure 6.10: 80/L (L <= 20 m), 23.58 L^-0.592",
                sense="min",
                governing={"L_m": L},
            )
        )
        steps.append(
            f"n0 = {n0:.4g} Hz, Figure 6.10 limits {lo:.4g}-{hi:.4g} Hz at L = {L:g} m: "
            + ("inside" if inside else "outside")
        )
    continuous = len(spans) > 1
    if v > 200.0:
        decision = "a dynamic analysis is required (V > 200 km/h)"
    elif continuous:
        decision = (
            "not decided: a continuous structure (EN 1991-2 Figure 6.9 note 4, Annex F); "
            "railvbi does not hold Annex F"
        )
    elif limits is not None and not (limits[0] <= n0 <= limits[1]):
        decision = "a dynamic analysis is required (n0 outside the limits of Figure 6.10)"
    else:
        decision = (
            "not decided: n0 inside Figure 6.10; the next branch needs (v/n0)_lim of Annex F "
            "Tables F.1/F.2 (not in railvbi): run the dynamic analysis"
        )
    steps.insert(0, f"V = {v:g} km/h; {'continuous' if continuous else 'simple'} structure, L = {L:g} m")
    steps.append(decision)
    phi = lm71.phi2(L) if maintenance == "careful" else lm71.phi3(L)
    name = "Phi_2" if maintenance == "careful" else "Phi_3"
    st = lm71_static(sc, alpha)
    delta = phi * st["deflection"]
    note = f"{name} = {phi:.4g} (L_phi = {L:g} m), alpha = {alpha:g}"
    if continuous or sc.is_3d:
        note += (
            "; L_phi taken as the longest span: the determinant lengths of EN 1991-2 Table 6.2 for "
            "continuous beams, arches and frames are not applied (check it)"
        )
    if continuous:
        note += "; the distributed load covers the whole bridge (not the unfavourable parts only)"
    out.append(
        Criterion(
            "deflection_LM71",
            f"max vertical deflection under LM71 x {name}",
            delta,
            L / lm71.DEFLECTION_RATIO,
            "m",
            "EN 1990 A2.4.4.2.3(1)",
            "EN 1990:2002/A1:2005 A2.4.4.2.3(1): L / 600",
            governing={"x_m": st["x"], "axle_group_centre_m": st["centre"]},
            reason=note,
        )
    )
    theta = phi * max(st["end_rotations"])
    out.append(
        Criterion(
            "end_rotation_LM71",
            f"end rotation of the deck under LM71 x {name}",
            theta,
            None,
            "rad",
            "EN 1991-2 6.5.4.5.2",
            "EN 1991-2 6.5.4.5.2",
            reason=f"value only ({note}): the limit depends on the track-bridge system",
        )
    )
    out.append(
        not_assessed(
            "twist_LM71",
            "deck twist under LM71 x Phi",
            "mm/3 m",
            "EN 1990 A2.4.4.2.2",
            "EN 1990 A2.4.4.2.2",
            "a 2D beam has no twist" if not sc.is_3d else "not computed by railvbi yet on 3D bridges",
        )
    )
    return out, steps, {"n0_hz": n0, "L_m": L, "phi": phi, "phi_name": name, "lm71": st}


def enhancement_criterion(rows, meta_static_lm71: float, L: float, n0: float, phi: float):
    """EN 1991-2 6.4.6.5(3), eq. 6.16 over a sweep's rows: max (1 + phi'dyn + phi''/2) y_stat
    of the trains against Phi x y(LM71), deck-wide deflections."""
    best = None
    for r in rows:
        if not r.get("uz_stat"):
            continue
        dyn = r["uz_max"] / r["uz_stat"] - 1.0
        value = (1.0 + max(dyn, 0.0) + lm71.phi_irregularity(L, n0, r["speed_m_s"]) / 2) * r["uz_stat"]
        if best is None or value > best[0]:
            best = (value, r)
    if best is None:
        return None
    value, r = best
    return Criterion(
        "dynamic_enhancement",
        "(1 + phi'dyn + phi''/2) x static effect vs Phi x LM71",
        value,
        phi * meta_static_lm71,
        "m",
        "EN 1991-2 6.4.6.5(3)",
        "EN 1991-2 eq. 6.16, phi'' of Annex C eq. C.4 (carefully maintained track)",
        governing={"train": r["train"], "speed_kmh": r["speed_kmh"]},
        reason="deck-wide max deflections; LM71 with alpha = 1",
    )
