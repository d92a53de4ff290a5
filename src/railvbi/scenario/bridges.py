"""The ``[bridge]`` table of a scenario for 3D frame bridges (``kind = "frame3d"``).

Three ways to describe the bridge:

- ``generator = "box_girder"``: a straight simply supported or continuous deck: ``spans``,
  ``elements_per_span`` and a ``[bridge.section]`` table (default: the high-speed-rail box girder
  of ``railvbi.bridge.generators.hsr_box_girder``);
- ``generator = "arch"``: the arch bridge generator: ``span``, ``rise``, ``arch_kind`` ("tied" or
  "deck"), ``n_panels`` (defaults: the generator's documented realistic bridge);
- ``generator = "explicit"``: ``nodes`` ([[x, y, z], ...]), ``elements`` ([[i, j], [i, j, s] or
  [i, j, s, [vx, vy, vz]]], s the section index, [vx, vy, vz] the orientation vector in the local
  x'-z' plane), ``[[bridge.sections]]``, ``[[bridge.supports]]`` (``node``, ``type`` =
  "fixed" | "pinned" | "v w rx" style DOF names), optional ``[[bridge.springs]]`` (``node``,
  ``dof``, ``stiffness``: grounded), ``[[bridge.masses]]`` (``node``, ``mass`` = m or
  [m_x, m_y, m_z, J_xx, J_yy, J_zz]), ``[[bridge.links]]`` (two-node springs / bearings:
  ``nodes`` = [a, b], ``stiffness`` = six values along / about the link axes, optional ``x`` and
  ``y`` vectors giving the axes as OpenSees zeroLength's -orient), ``[[bridge.constraints]]``
  (``type`` = "rigid" | "equal", ``master``, ``slave``, ``dofs`` for "equal") and ``track`` (the
  deck nodes of the track line, in the order of travel) — given inline or in a TOML file named by
  ``file`` (relative to the scenario).

Sections take ``rotary_inertia`` (true: the bending rotary inertia in the consistent mass) and
``torsional_mass`` ("polar": (m/A) Ip, the default; "J": (m/A) J, OpenSees's -cMass); the two
generators take both as bridge keys, for every section they make.

Common keys: ``modal_modes`` (0 = full FE, n = modal reduction to the n lowest modes),
``damping_ratio`` (Rayleigh, first two modes) and ``rail_height`` (rail head above the deck's
shear centre [m]; lateral contacts act there).
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from railvbi.scenario import toml_text

SECTION_KEYS = {
    "E": "gt",
    "G": "gt",
    "rho": "gt",
    "A": "gt",
    "Iy": "gt",
    "Iz": "gt",
    "J": "gt",
    "mass_per_length": "opt",
    "Ip": "opt",
    "Asy": "opt",
    "Asz": "opt",
    "rotary_inertia": "bool",
    "torsional_mass": "str",
}
RISE_MIN, RISE_MAX = 1 / 20, 1.0  # arch rise / span accepted (railway arches: 1/4 to 1/8)
COMMON = {
    "kind",
    "generator",
    "modal_modes",
    "damping_ratio",
    "rail_height",
    "track_form",
    "damping",
}
GENERATED_MASS = {"rotary_inertia", "torsional_mass"}
GENERATORS = {
    "box_girder": COMMON | GENERATED_MASS | {"spans", "elements_per_span", "section"},
    "arch": COMMON | GENERATED_MASS | {"span", "rise", "arch_kind", "n_panels"},
    "explicit": COMMON
    | {
        "nodes",
        "elements",
        "sections",
        "supports",
        "springs",
        "masses",
        "links",
        "constraints",
        "track",
        "file",
    },
}


class BridgeSpecError(ValueError):
    """A problem in the bridge table: ``key`` (dotted, below ``bridge``) and the problem."""

    def __init__(self, key: str, problem: str):
        self.key, self.problem = key, problem
        super().__init__(f"{key}: {problem}")


INT_MAX = 2**63 - 1
SUPPORT_KEYS = ("node", "type")
SPRING_KEYS = ("node", "dof", "stiffness")
MASS_KEYS = ("node", "mass")
LINK_KEYS = ("nodes", "stiffness", "x", "y")
CONSTRAINT_KEYS = ("type", "master", "slave", "dofs")
DOF_NAMES = ("u", "v", "w", "rx", "ry", "rz")  # railvbi.bridge.frame3d.DOF_NAMES
TORSIONAL_MASS = ("polar", "J")  # railvbi.bridge.frame3d.TORSIONAL_MASS


def _shown(value, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 12]}...({len(text)} chars)"


def _num(table: dict, key: str, where: str, default=None, positive=True, integer=False):
    if key not in table:
        if default is None:
            raise BridgeSpecError(f"{where}.{key}", "missing required key")
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or (integer and not isinstance(v, int)):
        kind = "an integer" if integer else "a number"
        raise BridgeSpecError(f"{where}.{key}", f"must be {kind} (got {_shown(v)})")
    if isinstance(v, int) and abs(v) > INT_MAX:
        raise BridgeSpecError(f"{where}.{key}", f"too large (got {_shown(v)})")
    if not np.isfinite(v):
        raise BridgeSpecError(f"{where}.{key}", f"must be finite (got {v!r})")
    if positive and v <= 0:
        raise BridgeSpecError(f"{where}.{key}", f"must be > 0 (got {_shown(v)})")
    return v


def _index(v, where: str, n: int, what: str) -> int:
    """An integer index 0 <= v < n (a float such as 2.0 or 2.5 is refused, not truncated)."""
    if isinstance(v, bool) or not isinstance(v, int):
        raise BridgeSpecError(where, f"must be an integer {what} index (got {_shown(v)})")
    if not 0 <= v < n:
        raise BridgeSpecError(where, f"{what} index {_shown(v)} out of range (0 to {n - 1})")
    return v


def _array(value, where: str, what: str, allow_empty: bool = False) -> list:
    if not isinstance(value, list) or (not value and not allow_empty):
        article = "an" if allow_empty else "a non-empty"
        raise BridgeSpecError(where, f"must be {article} array of {what} (got {_shown(value)})")
    return value


def _tables(value, where: str, keys: tuple[str, ...], allow_empty: bool = False) -> list[dict]:
    """An array of tables, each with keys from ``keys`` only."""
    for i, t in enumerate(_array(value, where, "tables", allow_empty)):
        if not isinstance(t, dict):
            raise BridgeSpecError(f"{where}[{i}]", f"must be a table (got {_shown(t)})")
        for key in t:
            if key not in keys:
                raise BridgeSpecError(
                    f"{where}[{i}].{key}", f"unknown key (expected one of: {', '.join(keys)})"
                )
    return value


def _dof(v, where: str) -> None:
    if isinstance(v, str):
        if v not in DOF_NAMES:
            raise BridgeSpecError(
                where, f"unknown DOF {_shown(v)} (expected one of: {', '.join(DOF_NAMES)})"
            )
    else:
        _index(v, where, 6, "DOF")


def _support_type(v, where: str) -> None:
    if not isinstance(v, str):
        raise BridgeSpecError(where, f"must be a string (got {_shown(v)})")
    if v.strip().lower() in ("fixed", "pinned"):
        return
    names = v.replace(",", " ").split()
    if not names:
        raise BridgeSpecError(where, 'must be "fixed", "pinned" or DOF names such as "v w rx"')
    for name in names:
        _dof(name, where)


def _vector(v, where: str, what: str) -> np.ndarray:
    """Three finite numbers, not all zero."""
    if not isinstance(v, list) or len(v) != 3:
        raise BridgeSpecError(where, f"must be {what} (got {_shown(v)})")
    for k, c in enumerate(v):
        _num({"c": c}, "c", f"{where}[{k}]", positive=False)
    out = np.asarray(v, dtype=float)
    if not np.any(out):
        raise BridgeSpecError(where, "must not be the zero vector")
    return out


def _dof_names(text: str) -> list[str]:
    """DOF names of a support type or a DOF list ("fixed", "pinned", "u v w")."""
    key = text.strip().lower()
    if key == "fixed":
        return list(DOF_NAMES)
    if key == "pinned":
        return list(DOF_NAMES[:3])
    return text.replace(",", " ").split()


def validate_explicit(spec: dict) -> None:
    """Check the tables of an explicit frame (nodes, elements, sections, supports, springs,
    track): types, index ranges, unknown keys. Geometry (a straight track line along x, joined
    nodes) is checked when the model is built."""
    nodes = _array(spec["nodes"], "bridge.nodes", "[x, y, z] node coordinates")
    for i, p in enumerate(nodes):
        where = f"bridge.nodes[{i}]"
        if not isinstance(p, list) or len(p) != 3:
            raise BridgeSpecError(where, f"must be [x, y, z] (got {_shown(p)})")
        for c, name in zip(p, "xyz", strict=True):
            _num({name: c}, name, where, positive=False)
    sections = spec["sections"]
    _array(sections, "bridge.sections", "section tables")
    for i, s in enumerate(sections):
        _section(s, f"bridge.sections[{i}]")
    n = len(nodes)
    elements = _array(spec["elements"], "bridge.elements", "[i, j] or [i, j, section] elements")
    for e, el in enumerate(elements):
        where = f"bridge.elements[{e}]"
        if not isinstance(el, list) or len(el) not in (2, 3, 4):
            raise BridgeSpecError(
                where,
                f"must be [i, j], [i, j, section] or [i, j, section, [vx, vy, vz]] (got {_shown(el)})",
            )
        a = _index(el[0], f"{where}[0]", n, "node")
        b = _index(el[1], f"{where}[1]", n, "node")
        if a == b:
            raise BridgeSpecError(where, f"joins node {a} to itself")
        if len(el) >= 3:
            _index(el[2], f"{where}[2]", len(sections), "section")
        if len(el) == 4:
            _vector(el[3], f"{where}[3]", "the orientation vector [vx, vy, vz]")
    held = set()
    for i, sup in enumerate(_tables(spec["supports"], "bridge.supports", SUPPORT_KEYS, True)):
        where = f"bridge.supports[{i}]"
        if "node" not in sup:
            raise BridgeSpecError(f"{where}.node", "missing required key")
        node = _index(sup["node"], f"{where}.node", n, "node")
        if node in held:
            raise BridgeSpecError(f"{where}.node", f"node {node} has a support already")
        held.add(node)
        if "type" in sup:
            _support_type(sup["type"], f"{where}.type")
    for i, sp in enumerate(_tables(spec.get("springs", []), "bridge.springs", SPRING_KEYS, True)):
        where = f"bridge.springs[{i}]"
        for key in SPRING_KEYS:
            if key not in sp:
                raise BridgeSpecError(f"{where}.{key}", "missing required key")
        _index(sp["node"], f"{where}.node", n, "node")
        _dof(sp["dof"], f"{where}.dof")
        _num(sp, "stiffness", where)
    for i, m in enumerate(_tables(spec.get("masses", []), "bridge.masses", MASS_KEYS, True)):
        where = f"bridge.masses[{i}]"
        for key in MASS_KEYS:
            if key not in m:
                raise BridgeSpecError(f"{where}.{key}", "missing required key")
        _index(m["node"], f"{where}.node", n, "node")
        if isinstance(m["mass"], list):
            if len(m["mass"]) != 6:
                raise BridgeSpecError(
                    f"{where}.mass", "must be m [kg] or [m_x, m_y, m_z, J_xx, J_yy, J_zz] (6 values)"
                )
            for k, v in enumerate(m["mass"]):
                _num({"m": v}, "m", f"{where}.mass[{k}]", positive=False)
                if v < 0:
                    raise BridgeSpecError(f"{where}.mass[{k}]", f"must be >= 0 (got {_shown(v)})")
        else:
            _num(m, "mass", where)
    for i, lk in enumerate(_tables(spec.get("links", []), "bridge.links", LINK_KEYS, True)):
        where = f"bridge.links[{i}]"
        for key in ("nodes", "stiffness"):
            if key not in lk:
                raise BridgeSpecError(f"{where}.{key}", "missing required key")
        pair = lk["nodes"]
        if not isinstance(pair, list) or len(pair) != 2:
            raise BridgeSpecError(f"{where}.nodes", f"must be [a, b] (got {_shown(pair)})")
        a = _index(pair[0], f"{where}.nodes[0]", n, "node")
        b = _index(pair[1], f"{where}.nodes[1]", n, "node")
        if a == b:
            raise BridgeSpecError(f"{where}.nodes", f"joins node {a} to itself")
        k6 = lk["stiffness"]
        if not isinstance(k6, list) or len(k6) != 6:
            raise BridgeSpecError(
                f"{where}.stiffness", "must be six values [kx, ky, kz, krx, kry, krz] (N/m, N m/rad)"
            )
        for k, v in enumerate(k6):
            _num({"k": v}, "k", f"{where}.stiffness[{k}]", positive=False)
            if v < 0:
                raise BridgeSpecError(f"{where}.stiffness[{k}]", f"must be >= 0 (got {_shown(v)})")
        if ("x" in lk) != ("y" in lk):
            raise BridgeSpecError(
                f"{where}.{'y' if 'x' in lk else 'x'}", "give the axes as both x and y"
            )
        if "x" in lk:
            x = _vector(lk["x"], f"{where}.x", "a vector [x1, x2, x3] along the link's x'")
            y = _vector(lk["y"], f"{where}.y", "a vector [y1, y2, y3] in its x'-y' plane")
            if np.linalg.norm(np.cross(x, y)) <= 1e-9 * np.linalg.norm(x) * np.linalg.norm(y):
                raise BridgeSpecError(f"{where}.y", "is parallel to x")
    slaves: set[tuple[int, int]] = set()
    for i, c in enumerate(
        _tables(spec.get("constraints", []), "bridge.constraints", CONSTRAINT_KEYS, True)
    ):
        where = f"bridge.constraints[{i}]"
        for key in ("type", "master", "slave"):
            if key not in c:
                raise BridgeSpecError(f"{where}.{key}", "missing required key")
        if c["type"] not in ("rigid", "equal"):
            raise BridgeSpecError(
                f"{where}.type", f'must be "rigid" or "equal" (got {_shown(c["type"])})'
            )
        master = _index(c["master"], f"{where}.master", n, "node")
        slave = _index(c["slave"], f"{where}.slave", n, "node")
        if master == slave:
            raise BridgeSpecError(where, f"ties node {master} to itself")
        if c["type"] == "equal":
            if "dofs" not in c:
                raise BridgeSpecError(f"{where}.dofs", 'missing required key (e.g. "u v w")')
            _support_type(c["dofs"], f"{where}.dofs")
            names = _dof_names(c["dofs"])
        else:
            if "dofs" in c:
                raise BridgeSpecError(f"{where}.dofs", 'not used with type = "rigid" (all six DOFs)')
            names = list(DOF_NAMES)
        for name in names:
            if (slave, DOF_NAMES.index(name)) in slaves:
                raise BridgeSpecError(where, f"DOF {name} of node {slave} is tied twice")
            slaves.add((slave, DOF_NAMES.index(name)))
    track = _array(spec["track"], "bridge.track", "node indices")
    for i, t in enumerate(track):
        _index(t, f"bridge.track[{i}]", n, "node")
    if len(track) < 2:
        raise BridgeSpecError("bridge.track", "needs at least two nodes")
    if len(set(track)) != len(track):
        raise BridgeSpecError("bridge.track", "repeats a node")


def validate_frame(table: dict, base_dir: Path) -> dict:
    """Check a ``kind = "frame3d"`` bridge table; returns it with defaults filled in."""
    gen = table.get("generator", "explicit")
    if not isinstance(gen, str) or gen not in GENERATORS:
        raise BridgeSpecError(
            "bridge.generator", f"must be one of {', '.join(GENERATORS)} (got {_shown(gen)})"
        )
    for key in table:
        if key not in GENERATORS[gen]:
            raise BridgeSpecError(
                f"bridge.{key}",
                f"unknown key for generator = {gen!r} "
                f"(expected one of: {', '.join(sorted(GENERATORS[gen]))})",
            )
    out = dict(table)
    out["generator"] = gen
    out["modal_modes"] = _num(table, "modal_modes", "bridge", 0, positive=False, integer=True)
    if out["modal_modes"] < 0:
        raise BridgeSpecError("bridge.modal_modes", "must be >= 0 (0 = full FE)")
    ratio = _num(table, "damping_ratio", "bridge", 0.0, positive=False)
    if not 0.0 <= ratio < 1.0:
        raise BridgeSpecError("bridge.damping_ratio", f"must lie in [0, 1) (got {ratio!r})")
    out["damping_ratio"] = ratio
    out["track_form"] = table.get("track_form", "ballasted")
    if out["track_form"] not in ("ballasted", "direct_fastening"):
        raise BridgeSpecError(
            "bridge.track_form",
            f"must be one of ballasted, direct_fastening (got {out['track_form']!r})",
        )
    if "rail_height" in table:
        _num(table, "rail_height", "bridge", positive=False)
    if "rotary_inertia" in table and not isinstance(table["rotary_inertia"], bool):
        raise BridgeSpecError(
            "bridge.rotary_inertia", f"must be true or false (got {_shown(table['rotary_inertia'])})"
        )
    if "torsional_mass" in table and table["torsional_mass"] not in TORSIONAL_MASS:
        raise BridgeSpecError(
            "bridge.torsional_mass",
            f"must be one of {', '.join(repr(t) for t in TORSIONAL_MASS)} "
            f"(got {_shown(table['torsional_mass'])})",
        )
    if gen == "box_girder":
        spans = table.get("spans")
        if not isinstance(spans, list) or not spans:
            raise BridgeSpecError("bridge.spans", "must be a non-empty array of numbers")
        for i, s in enumerate(spans):
            _num({"s": s}, "s", f"bridge.spans[{i}]")
        out["elements_per_span"] = _num(table, "elements_per_span", "bridge", 20, integer=True)
        if "section" in table:
            _section(table["section"], "bridge.section")
    elif gen == "arch":
        out["span"] = _num(table, "span", "bridge", 150.0)
        out["rise"] = _num(table, "rise", "bridge", 30.0)
        lo, hi = out["span"] * RISE_MIN, out["span"] * RISE_MAX
        if not lo <= out["rise"] <= hi:  # flatter: ill-conditioned (ribs on the deck); higher: no arch
            raise BridgeSpecError(
                "bridge.rise",
                f"must lie between span/{1 / RISE_MIN:g} and span/{1 / RISE_MAX:g} "
                f"({lo:g} to {hi:g} m; got {_shown(out['rise'])})",
            )
        ak = table.get("arch_kind", "tied")
        if ak not in ("tied", "deck"):
            raise BridgeSpecError("bridge.arch_kind", f"must be 'tied' or 'deck' (got {_shown(ak)})")
        out["arch_kind"] = ak
        if "n_panels" in table and _num(table, "n_panels", "bridge", integer=True) < 2:
            raise BridgeSpecError("bridge.n_panels", f"must be >= 2 (got {table['n_panels']})")
    else:
        if "file" in table:
            if not isinstance(table["file"], str):
                raise BridgeSpecError("bridge.file", f"must be a string (got {_shown(table['file'])})")
            path = base_dir / table["file"]
            from railvbi.errors import input_file_problem

            problem = input_file_problem(path, 64 << 20)
            if problem is not None:
                raise BridgeSpecError("bridge.file", f"{path}: {problem}")
            try:
                extra = toml_text.loads(path.read_text())
            except FileNotFoundError:
                raise BridgeSpecError("bridge.file", f"{path}: file not found") from None
            except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
                raise BridgeSpecError("bridge.file", f"{path}: {exc}") from None
            for key in extra:
                if key not in GENERATORS["explicit"] - COMMON - {"file"}:
                    raise BridgeSpecError("bridge.file", f"{path}: unknown key {key!r}")
                if key in table:
                    raise BridgeSpecError(f"bridge.{key}", f"given both here and in {path}")
            out.update(extra)
        for key in ("nodes", "elements", "sections", "supports", "track"):
            if key not in out:
                raise BridgeSpecError(f"bridge.{key}", "missing required key (generator = 'explicit')")
        validate_explicit(out)
    return out


def _section(table, where: str):
    from railvbi.bridge.frame3d import Section

    if not isinstance(table, dict):
        raise BridgeSpecError(where, "must be a table")
    for key in table:
        if key not in SECTION_KEYS:
            raise BridgeSpecError(
                f"{where}.{key}", f"unknown key (expected one of: {', '.join(SECTION_KEYS)})"
            )
    kw: dict[str, Any] = {}
    for key, rule in SECTION_KEYS.items():
        if rule == "bool":
            if key in table:
                if not isinstance(table[key], bool):
                    raise BridgeSpecError(
                        f"{where}.{key}", f"must be true or false (got {_shown(table[key])})"
                    )
                kw[key] = table[key]
        elif rule == "str":
            if key in table:
                if table[key] not in TORSIONAL_MASS:
                    raise BridgeSpecError(
                        f"{where}.{key}",
                        f"must be one of {', '.join(repr(t) for t in TORSIONAL_MASS)} "
                        f"(got {_shown(table[key])})",
                    )
                kw[key] = table[key]
        elif key in ("rho", "mass_per_length"):  # 0: a massless element (nodal masses instead)
            if rule == "gt" or key in table:
                kw[key] = float(_num(table, key, where, positive=False))
                if kw[key] < 0:
                    raise BridgeSpecError(f"{where}.{key}", f"must be >= 0 (got {_shown(kw[key])})")
        elif rule == "gt" or key in table:
            kw[key] = float(_num(table, key, where))
    return Section(**kw)


def rigid_body_check(model) -> None:
    """Raise BridgeSpecError if ``model`` (a FrameModel) can move as a rigid body: its lowest
    natural frequency is below MECHANISM_HZ (not enough supports, or a part held by nothing)."""
    from railvbi.bridge.frame3d import natural_frequencies

    f1 = float(natural_frequencies(model, 1)[0])
    if f1 < MECHANISM_HZ:
        raise BridgeSpecError(
            "bridge.supports",
            f"the bridge can move as a rigid body (lowest natural frequency {f1:.2g} Hz): "
            "hold more DOFs",
        )


MECHANISM_HZ = 1e-3  # [Hz]: a mode this slow is a mechanism, not a structure


def frame_length(spec: dict) -> float:
    """Length of the track line on the bridge [m], without building the model."""
    if spec["generator"] == "box_girder":
        return float(sum(spec["spans"]))
    if spec["generator"] == "arch":
        return float(spec["span"])
    from railvbi.bridge.track_line import arc_lengths

    nodes = np.asarray(spec["nodes"], dtype=float)
    track = np.asarray(spec["track"], dtype=int)
    return float(arc_lengths(nodes[track])[-1])


def build_frame_bridge(spec: dict):
    """The FrameModel (or ModalModel) of a validated frame3d bridge table.

    With a resolved ``[bridge.damping]`` (``spec["damping"]``, railvbi.scenario): Rayleigh through
    the two chosen modes or frequencies (``railvbi.bridge.beam.rayleigh_coefficients``) on the
    full frame, then the modal reduction if asked; constant or per-mode modal damping directly on
    the modal model's coordinates (C = diag(2 zeta_i omega_i))."""

    d = spec.get("damping")
    if d is None:
        return _build_frame_bridge(spec, spec["damping_ratio"], spec["modal_modes"] or None)
    import scipy.sparse as sp

    from railvbi.bridge.beam import rayleigh_coefficients
    from railvbi.bridge.frame3d import lowest_modes, reduce_modal

    full = _build_frame_bridge(spec, 0.0, None)
    n = spec["modal_modes"]
    if d["kind"] == "rayleigh":
        if d["frequencies"] is not None:
            wa, wb = (2 * np.pi * f for f in d["frequencies"])
        else:
            i, j = d["modes"]
            omega = np.sqrt(lowest_modes(full.M, full.K, max(i, j))[0])
            wa, wb = omega[i - 1], omega[j - 1]
        alpha, beta = rayleigh_coefficients(wa, wb, *d["ratios"][:2])
        full = dataclasses.replace(full, C=sp.csr_matrix(alpha * full.M + beta * full.K))
        return reduce_modal(full, n) if n else full
    modal = reduce_modal(full, n)
    zeta = np.array([d["ratios"][min(i, len(d["ratios"])) - 1] for i in range(1, modal.n_modes + 1)])
    return dataclasses.replace(modal, C=sp.diags(2 * zeta * modal.omega).tocsr(), damping_ratios=zeta)


def _build_frame_bridge(spec: dict, damping_ratio: float, modal):
    """The frame of ``spec`` with Rayleigh ``damping_ratio`` on modes 1-2 (reduced if ``modal``)."""
    from railvbi.bridge import generators
    from railvbi.bridge.frame3d import FrameModel, build_frame, rayleigh_damping, reduce_modal

    extra: dict[str, Any] = {"rail_height": float(spec["rail_height"])} if "rail_height" in spec else {}
    for key in GENERATED_MASS:
        if key in spec:
            extra[key] = spec[key]
    if spec["generator"] == "box_girder":
        section = (
            _section(spec["section"], "bridge.section")
            if "section" in spec
            else generators.hsr_box_girder()
        )
        return generators.box_girder(
            spec["spans"], section, spec["elements_per_span"], damping_ratio, modal, **extra
        )
    if spec["generator"] == "arch":
        kw: dict[str, Any] = {"n_panels": spec["n_panels"]} if "n_panels" in spec else {}
        return generators.arch_bridge(
            spec["span"],
            spec["rise"],
            kind=spec["arch_kind"],
            damping_ratio=damping_ratio,
            modal=modal,
            **kw,
            **extra,
        )
    from railvbi.bridge.frame3d import Constraint, Link, link_axes

    sections = [_section(s, f"bridge.sections[{i}]") for i, s in enumerate(spec["sections"])]
    elements = [list(e) for e in spec["elements"]]
    conn = np.array([e[:2] for e in elements], dtype=int).reshape(-1, 2)
    sec_idx = np.array([e[2] if len(e) > 2 else 0 for e in elements], dtype=int)
    orientation = [e[3] if len(e) > 3 else None for e in elements]
    supports = {int(s["node"]): s.get("type", "pinned") for s in spec["supports"]}
    springs = [(int(s["node"]), s["dof"], float(s["stiffness"])) for s in spec.get("springs", [])]
    masses = [(int(m["node"]), m["mass"]) for m in spec.get("masses", [])]
    links = [
        Link(
            int(lk["nodes"][0]),
            int(lk["nodes"][1]),
            tuple(float(k) for k in lk["stiffness"]),
            link_axes(lk["x"], lk["y"]) if "x" in lk else None,
        )
        for lk in spec.get("links", [])
    ]
    constraints = [
        Constraint(
            c["type"],
            int(c["master"]),
            int(c["slave"]),
            tuple(_dof_names(c["dofs"])) if c["type"] == "equal" else (0, 1, 2, 3, 4, 5),
        )
        for c in spec.get("constraints", [])
    ]
    frame = build_frame(
        np.asarray(spec["nodes"], float),
        conn,
        sections,
        supports,
        springs,
        0.0,
        None,
        section_index=sec_idx,
        orientation=orientation,
        track=np.asarray(spec["track"], int),
        masses=masses,
        links=links,
        constraints=constraints,
        **extra,
    )
    assert isinstance(frame, FrameModel)  # modal=None: the full model
    rigid_body_check(frame)  # before the damping, which divides by the lowest frequencies
    if damping_ratio:
        ratio = float(damping_ratio)
        frame = dataclasses.replace(
            frame, C=rayleigh_damping(frame.M, frame.K, ratio), damping_ratio=ratio
        )
    return frame if modal is None else reduce_modal(frame, int(modal))
