"""Writing a scenario's bridge out (``railvbi bridge export``; docs/guide/bridges.md):

- ``toml``: the built frame (any generator, or an OpenSees model rebuilt) as an explicit frame
  table, in a copy of the scenario: loading it gives the same K and M, hence the same modes, bit
  for bit;
- ``opensees``: an OpenSeesPy script that builds the frame (elasticBeamColumn, or
  ElasticTimoshenkoBeam for sections with shear areas, both with -cMass; zeroLength for links and
  grounded springs; equalDOF and rigidLink beam for constraints); the mass conventions that
  OpenSees cannot follow are stated in the script and returned as warnings;
- ``matrices``: K, M (and C) as MatrixMarket files with a DOF map, node coordinates and a copy
  of the scenario that reads them (``kind = "matrices"``): any full model, the 2D beam included
  (its rotation written as ry = -dw/dx).
"""

from __future__ import annotations

import copy
import math
import os
from pathlib import Path

import numpy as np

from railvbi.errors import InputError
from railvbi.scenario.model import Scenario
from railvbi.scenario.toml_text import dumps

FORMATS = ("toml", "opensees", "matrices")
COMMON_KEYS = ("modal_modes", "damping_ratio", "damping", "track_form")
DOF_NAMES = ("u", "v", "w", "rx", "ry", "rz")


class ExportRefused(InputError):
    """The bridge cannot be written in the format asked for."""


def _frame_of(model):
    """The FrameModel behind a (modal) frame model, or None."""
    from railvbi.bridge.frame3d import FrameModel

    full = getattr(model, "full", model)
    return full if isinstance(full, FrameModel) and full.spec is not None else None


def _rebased_raw(sc: Scenario, out_dir: Path) -> dict:
    """The scenario's tables with relative file names rewritten for a file in ``out_dir``."""
    raw = copy.deepcopy(sc.raw)
    irr = raw.get("irregularity")
    if isinstance(irr, dict) and isinstance(irr.get("path"), str) and not os.path.isabs(irr["path"]):
        target = (Path(sc.base_dir) / irr["path"]).resolve()
        irr["path"] = os.path.relpath(target, out_dir.resolve())
    return raw


def _common(sc: Scenario) -> dict:
    b_raw = sc.raw.get("bridge", {})
    return {k: copy.deepcopy(b_raw[k]) for k in COMMON_KEYS if k in b_raw}


def _v(value) -> str:
    """One TOML value (``dumps`` of it)."""
    return dumps({"v": value}).split("=", 1)[1].strip()


def section_table(s) -> dict:
    """The [[bridge.sections]] table of a Section (only what differs from the defaults)."""
    out = {k: float(getattr(s, k)) for k in ("E", "G", "rho", "A", "Iy", "Iz", "J")}
    for k in ("mass_per_length", "Ip", "Asy", "Asz"):
        if getattr(s, k) is not None:
            out[k] = float(getattr(s, k))
    if s.rotary_inertia:
        out["rotary_inertia"] = True
    if s.torsional_mass != "polar":
        out["torsional_mass"] = s.torsional_mass
    return out


def frame_table(frame) -> dict:
    """The explicit frame table (``generator = "explicit"``) of a FrameModel built by
    ``build_frame`` (its ``spec``): nodes, elements with sections and orientation vectors,
    supports, springs, masses, links, constraints, track, rail_height."""
    sp = frame.spec
    elements = []
    for (a, b), s, ref in zip(
        sp.elements.tolist(), sp.section_index.tolist(), sp.orientation, strict=True
    ):
        item: list = [int(a), int(b), int(s)]
        if not np.isnan(ref).any():
            item.append([float(v) for v in ref])
        elements.append(item)
    supports = []
    for node in np.flatnonzero(sp.held.any(axis=1)):
        mask = sp.held[node]
        kind = "fixed" if mask.all() else " ".join(n for n, h in zip(DOF_NAMES, mask, strict=True) if h)
        supports.append({"node": int(node), "type": kind})
    table: dict = {
        "kind": "frame3d",
        "generator": "explicit",
        "rail_height": float(sp.rail_height),
        "nodes": [[float(c) for c in p] for p in sp.nodes],
        "elements": elements,
        "track": [int(t) for t in sp.track],
        "sections": [section_table(s) for s in sp.sections],
        "supports": supports,
    }
    if sp.springs:
        table["springs"] = [
            {"node": int(n), "dof": DOF_NAMES[d], "stiffness": float(k)} for n, d, k in sp.springs
        ]
    masses = [
        {"node": int(n), "mass": [float(v) for v in sp.masses[n]]}
        for n in np.flatnonzero(sp.masses.any(axis=1))
    ]
    if masses:
        table["masses"] = masses
    if sp.links:
        links = []
        for lk in sp.links:
            link: dict = {"nodes": [int(lk.a), int(lk.b)], "stiffness": list(lk.stiffness)}
            if lk.axes is not None:
                link["x"], link["y"] = list(lk.axes[0]), list(lk.axes[1])
            links.append(link)
        table["links"] = links
    if sp.constraints:
        cons = []
        for c in sp.constraints:
            con: dict = {"type": c.kind, "master": int(c.master), "slave": int(c.slave)}
            if c.kind == "equal":
                con["dofs"] = " ".join(DOF_NAMES[int(d)] for d in c.dofs)
            cons.append(con)
        table["constraints"] = cons
    return table


def _toml_text(raw: dict, bridge: dict) -> str:
    """The scenario's TOML with ``bridge`` written readably: one node, element, ... per line."""
    rest = {k: v for k, v in raw.items() if k != "bridge"}
    scalars = {k: v for k, v in bridge.items() if not isinstance(v, list | dict)}
    long = [k for k in ("nodes", "elements", "track") if k in bridge]
    tables = {k: v for k, v in bridge.items() if k not in scalars and k not in long}
    lines = ["[bridge]"]
    lines += [f"{k} = {_v(v)}" for k, v in scalars.items()]
    for k in long:
        items = bridge[k]
        if k == "track":
            lines.append(f"track = {_v(items)}")
            continue
        lines.append(f"{k} = [")
        lines += [f"    {_v(it)}," for it in items]
        lines.append("]")
    body = dumps({"bridge": tables}) if tables else ""
    body = body.replace("[bridge]\n", "", 1) if body.startswith("[bridge]\n") else body
    head = dumps(rest) if rest else ""
    return head + "\n" + "\n".join(lines) + "\n" + ("\n" + body if body.strip() else "")


def export_toml(sc: Scenario, model, out: Path) -> list[str]:
    """Write ``sc`` with its bridge as an explicit frame table to ``out`` (module docstring)."""
    frame = _frame_of(model)
    if frame is None:
        raise ExportRefused(
            f"{sc.path}: bridge: this bridge (kind = {sc.bridge['kind']!r}) has no frame elements "
            "to write as a table (--format matrices writes its matrices)"
        )
    table = frame_table(frame)
    for k, v in _common(sc).items():
        table[k] = v
    if sc.bridge["kind"] in ("matrices", "modes", "opensees") and "modal_modes" not in table:
        table["modal_modes"] = sc.bridge["modal_modes"]
    raw = _rebased_raw(sc, out.parent)
    text = _toml_text(raw, table)
    out.write_text(text, encoding="utf-8")
    return []


def opensees_mismatches(frame) -> list[str]:
    """Where OpenSees's -cMass conventions (torsional (m/A) J; rotary inertia in
    ElasticTimoshenkoBeam, none in elasticBeamColumn) differ from the frame's sections."""
    out = []
    used = sorted(set(frame.spec.section_index.tolist()))
    for i in used:
        s = frame.spec.sections[i]
        timo = s.Asy is not None or s.Asz is not None
        if s.m and s.torsional_mass == "polar" and not math.isclose(s.polar, s.J, rel_tol=1e-12):
            out.append(
                f"section {i}: torsional mass (m/A) Ip here, (m/A) J in OpenSees (torsional modes "
                f'differ by about sqrt(Ip/J) = {math.sqrt(s.polar / s.J):.3g}); set torsional_mass = "J"'
            )
        if s.m and timo and not s.rotary_inertia:
            out.append(
                f"section {i}: no rotary inertia here; OpenSees's ElasticTimoshenkoBeam -cMass has it "
                "(set rotary_inertia = true)"
            )
        if s.m and s.rotary_inertia and not timo:
            out.append(f"section {i}: rotary inertia here; OpenSees's elasticBeamColumn -cMass has none")
        if s.Asy is None and s.Asz is not None or s.Asz is None and s.Asy is not None:
            out.append(
                f"section {i}: one shear area only; OpenSees needs both (the other written as 1e10 A)"
            )
    return out


def opensees_script(frame, title: str) -> tuple[str, list[str]]:
    """An OpenSeesPy script building ``frame`` (module docstring) and its warnings. Node tags
    are railvbi's node indices + 1; element tags their indices + 1 (the coordinate
    transformation of element k has tag k); zeroLength tags follow."""
    from railvbi._version import __version__
    from railvbi.bridge.frame3d import default_orientation

    sp = frame.spec
    warnings = opensees_mismatches(frame)
    n_nodes = sp.nodes.shape[0]
    lines = [
        f'"""OpenSeesPy model of the bridge of {title}, written by railvbi {__version__}',
        "(railvbi bridge export --format opensees).",
        "",
        "Node tag = railvbi node index + 1; element tag = railvbi element index + 1, its",
        "geomTransf the same tag. Units SI. Mass: -cMass (consistent): OpenSees's torsional mass is",
        "(m/A) J; ElasticTimoshenkoBeam includes the bending rotary inertia, elasticBeamColumn not.",
        f"TRACK: the track's node tags in the order of travel; RAIL_HEIGHT = {sp.rail_height!r} m.",
    ]
    if warnings:
        lines += ["", "Differences from the railvbi model (railvbi's mass conventions):"]
        lines += [f"- {w}" for w in warnings]
    lines += ['"""', "", "import openseespy.opensees as ops", ""]
    lines.append(f"TRACK = {[int(t) + 1 for t in sp.track]!r}")
    lines.append(f"RAIL_HEIGHT = {sp.rail_height!r}")
    lines += ["", "ops.wipe()", 'ops.model("basic", "-ndm", 3, "-ndf", 6)', "NODES = ["]
    lines += [f"    ({i + 1}, {p[0]!r}, {p[1]!r}, {p[2]!r})," for i, p in enumerate(sp.nodes.tolist())]
    lines += ["]", "for tag, x, y, z in NODES:", "    ops.node(tag, x, y, z)"]
    fix = [(int(n) + 1, *(int(h) for h in sp.held[n])) for n in np.flatnonzero(sp.held.any(axis=1))]
    lines += ["FIX = ["] + [f"    {f!r}," for f in fix] + ["]", "for f in FIX:", "    ops.fix(*f)"]
    mass = [
        (int(n) + 1, *(float(v) for v in sp.masses[n])) for n in np.flatnonzero(sp.masses.any(axis=1))
    ]
    lines += (
        ["MASSES = ["] + [f"    {m!r}," for m in mass] + ["]", "for m in MASSES:", "    ops.mass(*m)"]
    )
    lines.append("ELEMENTS = [  # (tag, i, j, vecxz, section)")
    for e, ((a, b), s, ref) in enumerate(
        zip(sp.elements.tolist(), sp.section_index.tolist(), sp.orientation, strict=True)
    ):
        if np.isnan(ref).any():
            d = sp.nodes[b] - sp.nodes[a]
            ref = default_orientation(d / np.linalg.norm(d))
        lines.append(f"    ({e + 1}, {a + 1}, {b + 1}, {tuple(float(v) for v in ref)!r}, {int(s)}),")
    lines.append("]")
    lines.append("SECTIONS = [  # E, G, A, J, Iy, Iz, Avy, Avz (None: Euler-Bernoulli), mass per length")
    for s in sp.sections:
        timo = s.Asy is not None or s.Asz is not None
        avy = (s.Asy if s.Asy is not None else 1e10 * s.A) if timo else None
        avz = (s.Asz if s.Asz is not None else 1e10 * s.A) if timo else None
        lines.append(f"    {(s.E, s.G, s.A, s.J, s.Iy, s.Iz, avy, avz, float(s.m))!r},")
    lines += [
        "]",
        "for tag, i, j, vecxz, s in ELEMENTS:",
        "    E, G, A, J, Iy, Iz, Avy, Avz, m = SECTIONS[s]",
        '    ops.geomTransf("Linear", tag, *vecxz)',
        '    mass = ["-mass", m, "-cMass"] if m else []',
        "    if Avy is None:",
        '        ops.element("elasticBeamColumn", tag, i, j, A, E, G, J, Iy, Iz, tag, *mass)',
        "    else:",
        "        ops.element(",
        '            "ElasticTimoshenkoBeam", tag, i, j, E, G, A, J, Iy, Iz, Avy, Avz, tag, *mass',
        "        )",
    ]
    springs = []  # zeroLength: (a, b, stiffnesses, x, yp)
    for lk in sp.links:
        axes = lk.axes or ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        springs.append((int(lk.a) + 1, int(lk.b) + 1, list(lk.stiffness), list(axes[0]), list(axes[1])))
    ground = []
    for k, (node, dof, stiff) in enumerate(sp.springs):
        tag = n_nodes + k + 1
        ground.append((tag, *(float(c) for c in sp.nodes[node])))
        kk = [0.0] * 6
        kk[dof] = float(stiff)
        springs.append((tag, int(node) + 1, kk, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    if ground:
        lines += ["GROUND = [  # fixed nodes of the grounded springs"]
        lines += [f"    {g!r}," for g in ground]
        lines += [
            "]",
            "for tag, x, y, z in GROUND:",
            "    ops.node(tag, x, y, z)",
            "    ops.fix(tag, 1, 1, 1, 1, 1, 1)",
        ]
    if springs:
        lines += ["LINKS = [  # zeroLength: (node a, node b, six stiffnesses, x, yp)"]
        lines += [f"    {s!r}," for s in springs]
        lines += [
            "]",
            f"mat, tag = 0, {len(sp.elements) + 1}",
            "for a, b, k, x, yp in LINKS:",
            "    dirs = [d + 1 for d in range(6) if k[d] > 0.0]",
            "    mats = []",
            "    for d in dirs:",
            "        mat += 1",
            '        ops.uniaxialMaterial("Elastic", mat, k[d - 1])',
            "        mats.append(mat)",
            "    if dirs:",
            "        ops.element(",
            '            "zeroLength", tag, a, b, "-mat", *mats, "-dir", *dirs, "-orient", *x, *yp',
            "        )",
            "        tag += 1",
        ]
    for c in sp.constraints:
        if c.kind == "rigid":
            lines.append(f'ops.rigidLink("beam", {int(c.master) + 1}, {int(c.slave) + 1})')
        else:
            dofs = ", ".join(str(d + 1) for d in c.dofs)
            lines.append(f"ops.equalDOF({int(c.master) + 1}, {int(c.slave) + 1}, {dofs})")
    return "\n".join(lines) + "\n", warnings


def export_opensees(sc: Scenario, model, out: Path) -> list[str]:
    """Write the OpenSeesPy script of ``sc``'s frame to ``out``; returns the warnings."""
    frame = _frame_of(model)
    if frame is None:
        raise ExportRefused(
            f"{sc.path}: bridge: this bridge (kind = {sc.bridge['kind']!r}) has no frame elements "
            "to write as an OpenSees script (--format matrices writes its matrices)"
        )
    text, warnings = opensees_script(frame, Path(sc.path).name)
    out.write_text(text, encoding="utf-8")
    return warnings


def _matrices_of(sc: Scenario, model):
    """(K, M, C, node ids, coordinates, rows (node id, dof name) per matrix row, track ids) of
    the full model behind ``model``."""
    import scipy.sparse as sp

    from railvbi.bridge.beam import BeamModel, ModalBeam

    full = getattr(model, "full", model)
    if isinstance(model, ModalBeam) or isinstance(full, BeamModel):
        beam = full
        n_nodes = beam.x_nodes.size
        S = np.ones(beam.n_dof)
        rows = []
        for node in range(n_nodes):
            for k, name in ((0, "w"), (1, "ry")):
                i = int(beam.dof_map[node, k])
                if i >= 0:
                    rows.append((i, node, name))
                    if k == 1:
                        S[i] = -1.0  # theta = dw/dx = -ry
        rows.sort()
        D = sp.diags(S)
        K, M, C = (sp.csr_matrix(D @ sp.csr_matrix(A) @ D) for A in (beam.K, beam.M, beam.C))
        coords = np.c_[beam.x_nodes, np.zeros(n_nodes), np.zeros(n_nodes)]
        return K, M, C, np.arange(n_nodes), coords, [(n, d) for _, n, d in rows], list(range(n_nodes))
    if not hasattr(full, "K"):
        raise ExportRefused(
            f"{sc.path}: bridge: imported modes have no matrices to write (--format toml or "
            "opensees need a frame, matrices a full model)"
        )
    ids = getattr(full, "node_ids", None)
    ids = np.arange(full.nodes.shape[0]) if ids is None else np.asarray(ids)
    dm = full.dof_map
    owner = [(-1, "")] * full.n_dof
    for node in range(dm.shape[0]):
        for k in range(6):
            if dm[node, k] >= 0:
                owner[dm[node, k]] = (int(ids[node]), DOF_NAMES[k])
    track = [int(ids[t]) for t in full.track_nodes]
    return full.K, full.M, full.C, ids, full.nodes, owner, track


def export_matrices(sc: Scenario, model, out: Path) -> list[str]:
    """Write K.mtx, M.mtx (C.mtx if damped), dofs.csv, nodes.csv and scenario.toml into the
    folder ``out`` (module docstring)."""
    import scipy.io

    K, M, C, ids, coords, owner, track = _matrices_of(sc, model)
    out.mkdir(parents=True, exist_ok=True)
    for name, A in (("K", K), ("M", M), ("C", C)):
        if name == "C" and not A.nnz:
            continue
        scipy.io.mmwrite(str(out / f"{name}.mtx"), A.tocoo(), precision=17, symmetry="general")
    with (out / "dofs.csv").open("w", encoding="utf-8") as f:
        f.write("row,node,dof\n")
        for i, (node, dof) in enumerate(owner):
            f.write(f"{i},{node},{dof}\n")
    with (out / "nodes.csv").open("w", encoding="utf-8") as f:
        f.write("node,x,y,z\n")
        for node, p in zip(np.asarray(ids).tolist(), np.asarray(coords).tolist(), strict=True):
            f.write(f"{node},{p[0]!r},{p[1]!r},{p[2]!r}\n")
    table: dict = {
        "kind": "matrices",
        "stiffness": "K.mtx",
        "mass": "M.mtx",
        "nodes": "nodes.csv",
        "dofs": "dofs.csv",
        "track": track,
        "rail_height": float(getattr(getattr(model, "full", model), "rail_height", 0.0)),
    }
    table.update(_common(sc))
    raw = _rebased_raw(sc, out)
    raw["bridge"] = table
    (out / "scenario.toml").write_text(dumps(raw), encoding="utf-8")
    return []


def export_bridge(sc: Scenario, fmt: str, out) -> list[str]:
    """Build ``sc``'s bridge and write it as ``fmt`` (toml, opensees or matrices) to ``out``;
    returns the warnings (mass conventions OpenSees cannot follow)."""
    if fmt not in FORMATS:
        raise InputError(f"--format: expected one of {', '.join(FORMATS)} (got {fmt!r})")
    out = Path(out)
    if fmt != "matrices" and out.is_dir():
        raise InputError(f"{out}: is a folder; --format {fmt} writes one file")
    if fmt == "matrices" and out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder; --format matrices writes a folder")
    if not (out.parent if fmt != "matrices" else out.parent).is_dir():
        raise InputError(f"{out.parent}: no such folder")
    model = sc.build_bridge()
    write = {"toml": export_toml, "opensees": export_opensees, "matrices": export_matrices}[fmt]
    return write(sc, model, out)
