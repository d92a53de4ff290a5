"""Bridge damping as codes define it: the ``[bridge.damping]`` table and the damping matrices."""

from __future__ import annotations

from railvbi.scenario.schema import DAMPING, DAMPING_KEYS, ScenarioError, validate_table


def validate_damping(
    table, b_raw: dict, bridge: dict, file: str, span: float, n_modes: int | None
) -> dict | None:
    """The resolved ``[bridge.damping]``: kind "rayleigh" (ratios, modes or frequencies) or
    "modal" (ratios per mode), and ``statement``, how it was defined; None without the table
    (the legacy ``damping_ratio``: Rayleigh on modes 1-2). ``span`` [m] is EN's default L,
    ``n_modes`` the number of modes the bridge has (None: not known before it is built)."""
    if table is None:
        return None
    if "damping_ratio" in b_raw:
        raise ScenarioError(
            file, "bridge.damping_ratio", "give either damping_ratio or [bridge.damping]"
        )
    if isinstance(table, dict) and isinstance(table.get("delta_zeta"), bool):
        table = {**table, "delta_zeta": "yes" if table["delta_zeta"] else "no"}
    d = validate_table(table, DAMPING, "bridge.damping", file)
    kind = d["kind"]
    for key in table:
        if key != "kind" and key not in DAMPING_KEYS[kind]:
            raise ScenarioError(file, f"bridge.damping.{key}", f"not used with kind = {kind!r}")

    def err(key, problem):
        raise ScenarioError(file, f"bridge.damping.{key}", problem)

    if kind == "en1991":
        from railvbi.standards import en1991

        if d["bridge_type"] is None:
            err("bridge_type", f"missing required key ({', '.join(en1991.BRIDGE_TYPES)})")
        L = d["span"] if d["span"] is not None else span
        zeta = en1991.damping_lower_bound(d["bridge_type"], L)
        text = (
            f"EN 1991-2 Table 6.6 {d['bridge_type'].replace('_', ' ')}, L = {L:g} m: {100 * zeta:.4g}%"
        )
        if d["delta_zeta"] == "yes":
            dz = en1991.additional_damping(L)
            zeta += dz
            text += f" + delta_zeta {100 * dz:.4g}% (eq. 6.13)"
        return {
            "kind": "modal",
            "ratios": [zeta],
            "statement": f"{text}, constant modal damping on every mode",
        }
    if (d["ratio"] is None) == (d["ratios"] is None):
        err("ratio", "give ratio (one value) or ratios (a list), not both")
    if d["ratios"] is not None and any(r >= 1.0 for r in d["ratios"]):
        err("ratios", "every ratio must be < 1")
    if kind == "modal":
        ratios = [d["ratio"]] if d["ratio"] is not None else d["ratios"]
        if len(ratios) == 1:
            text = f"constant modal damping {100 * ratios[0]:.4g}% on every mode"
        else:
            text = (
                "modal damping per mode "
                + ", ".join(f"{100 * r:.4g}%" for r in ratios)
                + " (the last for the higher modes)"
            )
        return {"kind": "modal", "ratios": ratios, "statement": text}
    ratios = [d["ratio"]] * 2 if d["ratio"] is not None else d["ratios"]
    if len(ratios) != 2:
        err("ratios", f"Rayleigh damping takes two ratios (got {len(ratios)})")
    if d["modes"] is not None and d["frequencies"] is not None:
        err("frequencies", "give modes or frequencies, not both")
    out = {"kind": "rayleigh", "ratios": ratios, "modes": None, "frequencies": None}
    if d["frequencies"] is not None:
        f = d["frequencies"]
        if len(f) != 2 or f[0] == f[1]:
            err("frequencies", f"two different frequencies [Hz] (got {f!r})")
        out["frequencies"] = f
        where = f"{f[0]:g} Hz and {f[1]:g} Hz"
    else:
        m = d["modes"] or [1.0, 2.0]
        if len(m) != 2 or m[0] == m[1] or any(x != int(x) for x in m):
            err("modes", f"two different mode numbers (got {m!r})")
        if n_modes is not None and max(m) > n_modes:
            err("modes", f"the bridge has only {n_modes} modes")
        out["modes"] = [int(x) for x in m]
        where = f"modes {int(m[0])} and {int(m[1])}"
    out["statement"] = f"Rayleigh damping {100 * ratios[0]:.4g}% / {100 * ratios[1]:.4g}% at {where}"
    return out


def beam_dofs(bridge: dict) -> int:
    """Free DOFs of the 2D beam: two per node less the held vertical DOF at every support."""
    n_spans = len(bridge["spans"])
    return 2 * (bridge["elements_per_span"] * n_spans + 1) - (n_spans + 1)


def beam_damping(bridge: dict):
    """The beam's :class:`railvbi.bridge.beam.Damping` from the validated bridge table."""
    from railvbi.bridge.beam import Damping

    d = bridge.get("damping")
    if d is None:
        return None
    if d["kind"] == "modal":
        return Damping("modal", tuple(d["ratios"]))
    return Damping(
        "rayleigh",
        tuple(d["ratios"]),
        modes=tuple(d["modes"]) if d["modes"] else None,
        frequencies=tuple(d["frequencies"]) if d["frequencies"] else None,
    )


def damping_statement(bridge: dict) -> str:
    """How the bridge is damped, in words (summary.json ``damping.statement``)."""
    d = bridge.get("damping")
    if d is not None:
        return d["statement"]
    files = bridge.get("_files", {})
    if "damping_matrix" in files:
        return f"the damping matrix C of {files['damping_matrix']}"
    if bridge.get("_zeta") is not None:
        return f"modal damping per mode from {files['modes']}"
    ratio = bridge.get("damping_ratio", 0.0)
    if not ratio:
        return "undamped"
    return f"Rayleigh damping {100 * ratio:.4g}% at modes 1 and 2 (damping_ratio)"
