"""One row of a sweep's table from one analysis: peaks, the static companion, EN checks, resonances."""

from __future__ import annotations

import math

import numpy as np

from railvbi.scenario.model import Scenario, is_deck_label
from railvbi.standards import en1991
from railvbi.sweeps.engines import ModalResponse, Response, peaks
from railvbi.sweeps.grid import KMH, Analysis, Context, resolved_model


def envelope(ctx: Context, analysis: Analysis, sc: Scenario, r: Response | ModalResponse) -> dict:
    """One row of the table (module docstring) from an analysis' response."""
    dt = sc.run["dt"]
    columns = [i for i, m in enumerate(sc.monitors) if not is_deck_label(m.label)]
    same_cutoff = r.cutoff_hz is not None and abs(r.cutoff_hz - ctx.cutoff) < 1e-9 * ctx.cutoff
    if isinstance(r, ModalResponse) and same_cutoff:
        pk = r.peaks(columns)  # (the deck points' histories are not formed)
    else:
        a_f = r.a_filtered if r.a_filtered is not None and same_cutoff else None
        if a_f is None:
            a_f = en1991.filter_acceleration(r.a, dt, ctx.cutoff)
        pk = peaks(r, a_f, columns)
    row: dict = {
        "train": analysis.train,
        "model": resolved_model(analysis.train, sc.raw["train"].get("model")),
        "speed_kmh": analysis.speed_kmh,
        "speed_m_s": sc.run["speed"],
        "steps": int(r.t.size - 1),
    }
    static = static_of(ctx, analysis.train, sc)
    for k, i in enumerate(columns):
        label = sc.monitors[i].label
        u_max = float(pk.u[k])
        row[f"uz_max@{label}"] = u_max
        row[f"az_max@{label}"] = float(pk.a[k])
        row[f"az_filt_max@{label}"] = float(pk.a_filt[k])
        row[f"uz_stat@{label}"] = static[i]
        row[f"enhancement@{label}"] = u_max / static[i] if static[i] > 0 else None
    # the deck-wide envelope: every monitor and deck point (Scenario.deck_points)
    peak = pk.a_filt_max
    u_stat = float(max(static))
    row["az_filt_max"] = peak
    row["az_filt_max_x"] = sc.monitors[pk.a_filt_col].x
    row["uz_max"] = pk.u_max
    row["uz_max_x"] = sc.monitors[pk.u_col].x
    row["uz_stat"] = u_stat
    row["enhancement"] = pk.u_max / u_stat if u_stat > 0 else None
    row["az_limit"] = ctx.limit
    row["az_margin"] = ctx.limit - peak
    row["az_check"] = "pass" if peak <= ctx.limit else "fail"
    if r.carbody_a is not None:
        cb = float(np.max(np.abs(r.carbody_a)))
        row["carbody_az_max"] = cb
        row["comfort"] = en1991.comfort_level(cb)
    if r.wheel_force is not None:
        ratio = r.wheel_force / r.wheel_static
        row["wheel_force_ratio_min"] = float(ratio.min())
        row["wheel_force_ratio_max"] = float(ratio.max())
        row["wheel_unloading_max"] = float(1.0 - ratio.min())
    return row


def bridge_frequencies(sc: Scenario, n: int = 3) -> tuple[float, ...]:
    """The ``n`` lowest vertical natural frequencies of the scenario's bridge [Hz]."""
    from railvbi.scenario.timestep import bridge_vertical_frequencies

    return bridge_vertical_frequencies(sc, None, n)


STATIC_STEP = 0.01  # train position step of the static companion [m]

_STATIC: dict[tuple, list[float]] = {}  # (scenario, train, model) -> static companion, per process


def static_of(ctx: Context, train: str, sc: Scenario) -> list[float]:
    """The static companion of ``train`` (:func:`static_envelope` at every monitor and deck point
    of the analysis scenario ``sc``): from the context when the sweep computed it before the
    analyses (the first train: the check of the bridge's numerics), else computed once per
    process where the train's analyses run (it depends on the train, the bridge and the deck
    points, not on the speed or the step; same numbers in any process)."""
    got = ctx.static.get(train)
    if got is not None:
        return got
    if _LAST_STATIC[0] is ctx and _LAST_STATIC[1] == train:  # (the context's next analysis)
        return _LAST_STATIC[2]
    import json

    raw = {k: v for k, v in ctx.raw.items() if k != "run"}  # (the speed and the step do not matter)
    key = (ctx.file, json.dumps(raw, sort_keys=True, default=str), train, ctx.model)
    got = _STATIC.get(key)
    if got is None:
        got = _STATIC[key] = static_envelope(sc)
    _LAST_STATIC[:] = [ctx, train, got]
    return got


_LAST_STATIC: list = [None, None, None]  # [context, train, its static companion] last given


def static_envelope(sc: Scenario) -> list[float]:
    """Static companion: max over train positions of |static deck displacement| at each monitor
    [m], the train's static axle loads (contact forces for interaction models) standing still on
    the bridge at positions STATIC_STEP apart, through the bridge model's own stiffness K
    (u = K^-1 F, monitor value = influence line eta_X(x) = N_X K^-1 N(x)). On a 2D FE beam the
    influence lines are cubic on each element and the train's sum is evaluated as piecewise
    cubics of the position (:func:`railvbi.fast.moving_forces.piecewise_loads`); otherwise the
    loads of every position are formed."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    model = sc.build_bridge()
    train = sc.build_train()
    xs: list[float] = []
    ps: list[float] = []
    for tv in train.vehicles:
        m = tv.model
        loads = m.static_contact_forces  # moving force: its loads
        for j, kind in enumerate(m.kinds):
            if kind == "z":
                xs.append(float(tv.contact_x0[j]))
                ps.append(float(loads[j]))
    x0, P = np.array(xs), np.array(ps)
    n = model.n_dof
    K = model.K.tocsc() if sp.issparse(model.K) else sp.csc_matrix(model.K)
    mon_x = np.array([m.x for m in sc.monitors])
    dofs, vals = model.monitor_rows(mon_x, "z")
    Wm = np.zeros((n, mon_x.size))
    np.add.at(Wm, (dofs, np.broadcast_to(np.arange(mon_x.size)[:, None], dofs.shape)), vals)
    Z = spla.splu(K).solve(Wm)  # K^-1 N_X^T: the influence line's nodal values
    L = sc.bridge_length
    # shifts k STATIC_STEP from the first with a load on the bridge to the first with all off (the
    # earlier ones add nothing; a train starting past the bridge has none)
    span = L - x0.min() + STATIC_STEP
    n_shift = math.ceil(span / STATIC_STEP) if span > 0 else 0
    first = min(int(max(0.0, -x0.max()) // STATIC_STEP), n_shift)
    shifts = np.arange(first, n_shift) * STATIC_STEP
    if hasattr(model, "x_nodes") and x0.size:  # a 2D FE beam: the influence lines are cubic
        from railvbi.fast.moving_forces import BeamShapes, piecewise_loads, piecewise_max_abs

        # per element: the train's u_X(s) = sum_a P_a eta_X(x0_a + s) as piecewise cubics in s,
        # their maximum over the shifts evaluated only where it can be reached
        breaks, coef = piecewise_loads(BeamShapes(model, Z), x0, P)
        return [float(v) for v in piecewise_max_abs(breaks, coef, shifts)]
    # per block of shifts: the nodal loads of each shift G (shifts, n_dof) summed from the Hermite
    # rows of the axles on the bridge, then u_X = G Z (only the loads on the bridge are formed)
    out = np.zeros(mon_x.size)
    block = 4096
    for s0 in range(0, shifts.size, block):
        s = shifts[s0 : s0 + block]
        x = (x0[None, :] + s[:, None]).ravel()
        on = np.flatnonzero((x >= 0.0) & (x <= L))
        if on.size == 0:
            continue
        dd, vv = model.contact_rows(x[on], ("z",) * on.size, np.zeros(on.size))
        row = on // x0.size
        w = P[on % x0.size, None] * vv
        G = np.bincount((row[:, None] * n + dd).ravel(), weights=w.ravel(), minlength=s.size * n)
        uX = G.reshape(s.size, n) @ Z
        out = np.maximum(out, np.abs(uX).max(axis=0))
    return [float(v) for v in out]


def resonances(f1: float, lengths, v_min: float, v_max: float, orders: int = 6) -> list[dict]:
    """Resonance speeds v_i = f1 lambda / i [km/h] up to 1.2 v_max for each characteristic length
    lambda [m] of a train (EN 1991-2 §6.4.6.2 range: up to 1.2 x the line speed)."""
    out = []
    for lam in lengths:
        for i, v in en1991.resonance_speeds(f1, lam, 1.2 * v_max * KMH, orders):
            out.append({"order": i, "wavelength_m": lam, "speed_kmh": v / KMH})
    return out


def sweep_warnings(train: str, res: list[dict], speeds: tuple[float, ...]) -> list[str]:
    """Warnings for one train: a resonance of order i <= 3 the range misses (between half the
    lowest and 1.2 x the highest speed, outside the sweep), or one inside it where the speed step
    around it is coarser than 10 km/h."""
    out = []
    lo, hi = speeds[0], speeds[-1]
    for r in res:
        v, i = r["speed_kmh"], r["order"]
        if i > 3:
            continue
        if (lo / 2 <= v < lo) or (hi < v <= 1.2 * hi):
            out.append(
                f"{train}: the speed range {lo:g}-{hi:g} km/h misses the resonance at "
                f"{v:.1f} km/h (f1 x {r['wavelength_m']:g} m / {i})"
            )
        elif lo <= v <= hi and len(speeds) > 1:
            below = max(s for s in speeds if s <= v)
            above = min(s for s in speeds if s >= v)
            if above - below > 10.0:
                out.append(
                    f"{train}: speed step {above - below:g} km/h around the resonance at "
                    f"{v:.1f} km/h (i = {i}) is coarser than 10 km/h"
                )
    return out
