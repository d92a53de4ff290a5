"""``[bridge] kind = "opensees"``: a bridge an OpenSeesPy script builds (docs/guide/bridges.md).

railvbi runs the script in a subprocess (``opensees_driver.py``, with the openseespy wheel's own
libraries on LD_LIBRARY_PATH, which it needs to import on Linux) and takes the bridge in one of
two ways (``method``):

- ``"model"`` (the default): it rebuilds the model as a railvbi frame from OpenSees's own
  description (nodes, fixities, nodal masses, equalDOF and rigidLink beam constraints,
  elasticBeamColumn and ElasticTimoshenkoBeam elements with their properties, orientation and
  mass, zeroLength elements with Elastic materials), refusing by name every element, material,
  release, joint offset or constraint it cannot express. Sparse, any size; the elements are
  railvbi's own, whose stiffness and consistent mass equal OpenSees's (mass conventions:
  torsional (m/A) J, rotary inertia in ElasticTimoshenkoBeam only, a lumped mass m l/2 on the
  translations of each end without -cMass). Rayleigh damping, loads and recorders of the script
  are not read: damping comes from the scenario.
- ``"matrices"``: K and M as OpenSees assembles them (GimmeMCK, printA on a FullGeneral system:
  dense), for elements railvbi cannot rebuild; refused above MAX_MATRIX_DOFS equations.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from railvbi.scenario.bridges import BridgeSpecError

EXTRA = "pip install 'railvbi[opensees]'"
MAX_MATRIX_DOFS = 5000  # dense printA: 5,000 equations took 23 s and 1.4 GB per matrix here
DEFAULT_TIMEOUT = 600.0  # [s] for the script and the description
DRIVER = Path(__file__).with_name("opensees_driver.py")
DIRS = {"P": 0, "Vy": 1, "Vz": 2, "T": 3, "My": 4, "Mz": 5}
BEAMS = ("ElasticBeam3d", "ElasticTimoshenkoBeam3d")
TRANSFORMS = ("LinearCrdTransf3d", "PDeltaCrdTransf3d")  # linear analysis without loads: the same
REBUILT = "railvbi rebuilds elasticBeamColumn, ElasticTimoshenkoBeam and zeroLength (Elastic materials)"


def openseespy_libraries() -> str | None:
    """The folder of the shared libraries the openseespy wheel bundles (``openseespylinux/lib``),
    None where it needs none or is not installed."""
    try:
        spec = importlib.util.find_spec("openseespylinux")
    except (ImportError, ValueError):
        return None
    if spec is None or spec.origin is None:
        return None
    lib = Path(spec.origin).parent / "lib"
    return str(lib) if lib.is_dir() else None


def opensees_env() -> dict[str, str]:
    """The environment of an OpenSeesPy subprocess: the wheel's libraries on LD_LIBRARY_PATH."""
    env = dict(os.environ)
    lib = openseespy_libraries()
    if lib is not None:
        old = env.get("LD_LIBRARY_PATH")
        env["LD_LIBRARY_PATH"] = lib if not old else f"{lib}{os.pathsep}{old}"
    return env


def have_openseespy() -> bool:
    """Whether openseespy is installed (it is then imported in the subprocess only)."""
    try:
        return importlib.util.find_spec("openseespy") is not None
    except (ImportError, ValueError):
        return False


def run_script(script: Path, method: str, timeout: float = DEFAULT_TIMEOUT) -> dict:
    """Run ``script`` in an OpenSeesPy subprocess and return its description (module
    docstring); ``BridgeSpecError`` (key ``bridge.script``) for everything that goes wrong, with
    the script's own error shown."""
    if not have_openseespy():
        raise BridgeSpecError(
            "bridge.kind", f'"opensees" needs openseespy, which is not installed: {EXTRA}'
        )
    if not script.is_file():
        raise BridgeSpecError("bridge.script", f"{script}: file not found")
    with tempfile.TemporaryDirectory(prefix="railvbi-opensees-") as tmp:
        out = Path(tmp) / "model.json"
        try:
            proc = subprocess.run(
                [
                    sys.executable,
                    str(DRIVER),
                    str(script.resolve()),
                    str(out),
                    method,
                    str(MAX_MATRIX_DOFS),
                ],
                cwd=script.resolve().parent,
                env=opensees_env(),
                capture_output=True,
                text=True,
                timeout=timeout,
            )
        except subprocess.TimeoutExpired:
            raise BridgeSpecError(
                "bridge.script", f"{script}: did not finish within {timeout:g} s (bridge.timeout)"
            ) from None
        data = None
        if out.is_file():
            try:
                data = json.loads(out.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                data = None
        if data is None:
            last = [ln for ln in (proc.stderr or "").splitlines() if ln.strip()]
            why = last[-1].strip() if last else f"exit status {proc.returncode}"
            raise BridgeSpecError("bridge.script", f"{script}: OpenSees stopped: {why}")
        if "error" in data:
            if data["error"] == "script":
                at = f" (line {data['line']})" if data.get("line") else ""
                message = data["message"]
                said = _opensees_said(proc)
                if "See stderr output" in message and said:
                    message = message.replace("See stderr output", said)
                raise BridgeSpecError("bridge.script", f"{script} failed{at}: {message}")
            if data["error"] == "import":
                raise BridgeSpecError(
                    "bridge.kind", f'"opensees": openseespy does not import ({data["message"]}): {EXTRA}'
                )
            raise BridgeSpecError("bridge.script", f"{script}: {data['message']}")
        if method == "matrices":
            with np.load(str(out) + ".npz") as z:
                data["arrays"] = {k: z[k] for k in z.files}
    _check_dimensions(data, script)
    return data


NOISE = ("Process 0 Terminating",)


def _opensees_said(proc: subprocess.CompletedProcess) -> str:
    """OpenSees's own last words (its C++ code writes its errors to the terminal, not into the
    Python exception): the last two lines of the subprocess's output that are not noise."""
    lines = [
        ln.strip()
        for ln in ((proc.stderr or "") + "\n" + (proc.stdout or "")).splitlines()
        if ln.strip() and not any(ln.strip().startswith(n) for n in NOISE)
    ]
    return "; ".join(lines[-2:])


def _check_dimensions(data: dict, script: Path) -> None:
    if data["ndm"] != [3]:
        raise BridgeSpecError(
            "bridge.script",
            f"{script}: the model must be 3D (model basic -ndm 3 -ndf 6), got ndm {data['ndm']}",
        )
    bad = [n["tag"] for n in data["nodes"] if n["ndf"] != 6]
    if bad:
        raise BridgeSpecError(
            "bridge.script", f"{script}: node {bad[0]} has {data['nodes'][0]['ndf']} DOFs; 6 are needed"
        )


def _track_indices(tags: list[int], track, script: Path) -> list[int]:
    index = {int(t): i for i, t in enumerate(tags)}
    out = []
    for i, t in enumerate(track):
        if int(t) not in index:
            raise BridgeSpecError(f"bridge.track[{i}]", f"node {t} does not exist in {script.name}")
        out.append(index[int(t)])
    return out


def _close(a: float, b: float, rel: float) -> bool:
    return abs(a - b) <= rel * max(abs(a), abs(b), 1e-300)


def frame_inputs(data: dict, track, script: Path) -> dict:
    """``build_frame`` keyword arguments of the model OpenSees described (method "model"):
    nodes, elements, sections (one per distinct property set), section_index, orientation,
    supports, masses, links, constraints, track; plus ``node_ids`` (the OpenSees tags)."""
    from railvbi.bridge.frame3d import Constraint, Link, Section

    name = script.name
    tags = [int(n["tag"]) for n in data["nodes"]]
    index = {t: i for i, t in enumerate(tags)}
    nodes = np.array([n["crd"] for n in data["nodes"]], dtype=float).reshape(-1, 3)
    masses = {index[int(n["tag"])]: n["mass"] for n in data["nodes"] if any(n["mass"])}
    supports = {}
    for t, dofs in data["fixed"].items():
        mask = [False] * 6
        for d in dofs:
            mask[int(d) - 1] = True
        supports[index[int(t)]] = tuple(mask)
    sections: list = []
    section_of: dict[tuple, int] = {}
    elements, sec_idx, orientation, links = [], [], [], []
    extra_mass: dict[int, np.ndarray] = {}
    for el in data["elements"]:
        tag, kind = el["tag"], el["type"]
        where = f"{name}: element {tag} ({kind})"
        if kind in BEAMS:
            if any(el["releases"]):
                raise BridgeSpecError(
                    "bridge.script", f"{where} has moment releases, which {REBUILT} without"
                )
            tf = el["transformation"]
            if tf["type"] not in TRANSFORMS:
                raise BridgeSpecError(
                    "bridge.script",
                    f"{where} uses the coordinate transformation {tf['type']}: only Linear and PDelta "
                    "(the same without loads) can be expressed",
                )
            if tf["offsets"]:
                raise BridgeSpecError(
                    "bridge.script", f"{where} has joint offsets: model them as rigid links"
                )
            p = el["props"]
            js = el.get("json", {})
            for prop, jkey in (
                ("E", "E"),
                ("G", "G"),
                ("A", "A"),
                ("J", "Jx"),
                ("Iy", "Iy"),
                ("Iz", "Iz"),
            ):
                if jkey in js and not _close(p[prop], float(js[jkey]), 1e-5):
                    raise BridgeSpecError(
                        "bridge.script",
                        f"{where}: {prop} read back as {p[prop]!r}, described as {js[jkey]}",
                    )
            a, b = (index[int(v)] for v in el["nodes"])
            l = float(np.linalg.norm(nodes[b] - nodes[a]))
            m = float(el["mass_total"]) / l
            consistent = abs(el["torsion_probe"][0]) > 0.0
            if consistent:
                expect = m / p["A"] * p["J"] * l
                got = el["torsion_probe"]
                if not (_close(got[0], expect / 3, 1e-8) and _close(got[1], expect / 6, 1e-8)):
                    raise BridgeSpecError(
                        "bridge.script",
                        f"{where}: its consistent mass has a torsional inertia {got[0]:.6g} at node "
                        f"{el['nodes'][0]}, not the (m/A) J l/3 = {expect / 3:.6g} railvbi rebuilds",
                    )
            elif m > 0.0:  # lumped: m l/2 on the translations of either end
                for node in (a, b):
                    extra_mass.setdefault(node, np.zeros(6))[:3] += 0.5 * m * l
            timo = kind == "ElasticTimoshenkoBeam3d"
            key = (
                p["E"],
                p["G"],
                p["A"],
                p["Iy"],
                p["Iz"],
                p["J"],
                m if consistent else 0.0,
                p.get("Avy"),
                p.get("Avz"),
                timo and consistent,
            )
            if key not in section_of:
                section_of[key] = len(sections)
                mpl = m if consistent else 0.0
                sections.append(
                    Section(
                        E=p["E"],
                        G=p["G"],
                        rho=mpl / p["A"],
                        A=p["A"],
                        Iy=p["Iy"],
                        Iz=p["Iz"],
                        J=p["J"],
                        mass_per_length=mpl,
                        Asy=p.get("Avy") if timo else None,
                        Asz=p.get("Avz") if timo else None,
                        rotary_inertia=bool(timo and consistent),
                        torsional_mass="J",
                    )
                )
            x_axis = (nodes[b] - nodes[a]) / l
            if not np.allclose(el["axes"][0], x_axis, atol=1e-9):
                raise BridgeSpecError(
                    "bridge.script", f"{where}: its local x axis is not along its nodes"
                )
            elements.append((a, b))
            sec_idx.append(section_of[key])
            orientation.append(tuple(el["axes"][2]))
        elif kind == "ZeroLength":
            if any(d not in DIRS for d in el["dirs"]) or len(set(el["dirs"])) != len(el["dirs"]):
                raise BridgeSpecError(
                    "bridge.script", f"{where}: directions {el['dirs']} (each of 1..6 once)"
                )
            dirs = [DIRS[d] for d in el["dirs"]]
            for mat in el["materials"]:
                ok = mat.get("type") == "ElasticMaterial" and mat.get("Epos") == mat.get("Eneg")
                if not ok:
                    what = mat.get("type", "an unknown material")
                    raise BridgeSpecError(
                        "bridge.script",
                        f"{where} uses uniaxialMaterial {mat.get('name')} ({what}): only Elastic "
                        "materials with one modulus can be expressed",
                    )
                if mat.get("eta"):
                    raise BridgeSpecError(
                        "bridge.script",
                        f"{where}: uniaxialMaterial {mat.get('name')} has a damping eta: damping "
                        "comes from the scenario ([bridge.damping])",
                    )
            n_d = len(dirs)
            basic = np.asarray(el["basic"], dtype=float).reshape(n_d, n_d)
            k6 = [0.0] * 6
            for i, d in enumerate(dirs):
                k6[d] = float(basic[i, i])
            a, b = (index[int(v)] for v in el["nodes"])
            links.append(Link(a, b, tuple(k6), tuple(tuple(r) for r in el["axes"])))
        else:
            raise BridgeSpecError(
                "bridge.script",
                f'{where} cannot be expressed: {REBUILT}; method = "matrices" takes K and M from '
                f"OpenSees instead (up to {MAX_MATRIX_DOFS:,} equations)",
            )
    constraints = []
    for c in data["constraints"]:
        where = f"{name}: the constraint of node {c['constrained']} to node {c['retained']}"
        if c["cdofs"] != c["rdofs"]:
            raise BridgeSpecError(
                "bridge.script", f"{where} ties different DOFs ({c['cdofs']} to {c['rdofs']})"
            )
        s, mst = index[int(c["constrained"])], index[int(c["retained"])]
        dofs = tuple(int(d) - 1 for d in c["cdofs"])
        C = np.asarray(c["matrix"] or [], dtype=float)
        if C.shape == (len(dofs), len(dofs)) and np.array_equal(C, np.eye(len(dofs))):
            constraints.append(Constraint("equal", mst, s, dofs))
            continue
        d = nodes[s] - nodes[mst]
        skew = np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]], [-d[1], d[0], 0.0]])
        rigid = np.block([[np.eye(3), -skew], [np.zeros((3, 3)), np.eye(3)]])
        if (
            dofs == (0, 1, 2, 3, 4, 5)
            and C.shape == (6, 6)
            and np.allclose(C, rigid, rtol=1e-5, atol=1e-5 * max(1.0, float(np.abs(d).max())))
        ):
            constraints.append(Constraint("rigid", mst, s))
            continue
        raise BridgeSpecError(
            "bridge.script",
            f"{where} is neither an equalDOF nor a rigidLink beam: it cannot be expressed",
        )
    for node, extra in extra_mass.items():
        masses[node] = np.asarray(masses.get(node, np.zeros(6)), dtype=float) + extra
    track_idx = _track_indices(tags, track, script)
    joined = {frozenset(e) for e in elements}
    for i, (a, b) in enumerate(zip(track_idx[:-1], track_idx[1:], strict=True)):
        if frozenset((a, b)) not in joined:
            raise BridgeSpecError(
                f"bridge.track[{i + 1}]",
                f"nodes {tags[a]} and {tags[b]} are not joined by a beam-column element in {name}: "
                "the track must be a chain of neighbouring deck nodes",
            )
    return {
        "nodes": nodes,
        "elements": np.array(elements, dtype=int).reshape(-1, 2),
        "sections": sections,
        "section_index": np.array(sec_idx, dtype=int),
        "orientation": orientation,
        "supports": supports,
        "masses": masses,
        "links": links,
        "constraints": constraints,
        "track": track_idx,
        "node_ids": np.array(tags),
    }


def matrix_inputs(data: dict, track, script: Path) -> dict:
    """``build_matrix_model`` arguments of K and M taken from OpenSees (method "matrices")."""
    import scipy.sparse as sp

    n = int(data["n"])
    arr = data["arrays"]
    K = sp.csr_matrix((arr["Kv"], (arr["Ki"], arr["Kj"])), shape=(n, n))
    M = sp.csr_matrix((arr["Mv"], (arr["Mi"], arr["Mj"])), shape=(n, n))
    tags = [int(nd["tag"]) for nd in data["nodes"]]
    coords = np.array([nd["crd"] for nd in data["nodes"]], dtype=float).reshape(-1, 3)
    dof_map = -np.ones((len(tags), 6), dtype=int)
    owner = -np.ones(n, dtype=int)
    for i, nd in enumerate(data["nodes"]):
        eq = [int(v) for v in nd["eq"]]
        own = [k for k in range(6) if k + 1 not in nd["constrained"]]
        if nd["constrained"]:  # Transformation: its own DOFs first, then its master's
            eq = eq[: len(own)]
        for k, e in zip(own, eq, strict=False):
            if e < 0:
                continue
            if owner[e] >= 0:
                raise BridgeSpecError(
                    "bridge.script",
                    f'{script.name}: equation {e} belongs to two node DOFs; use method = "model"',
                )
            owner[e] = i
            dof_map[i, k] = e
    if (owner < 0).any():
        raise BridgeSpecError(
            "bridge.script",
            f"{script.name}: equation {int(np.flatnonzero(owner < 0)[0])} belongs to no node DOF; "
            'use method = "model"',
        )
    track_idx = _track_indices(tags, track, script)
    slaves = [tags[i] for i in track_idx if data["nodes"][i]["constrained"]]
    if slaves:
        raise BridgeSpecError(
            "bridge.track",
            f"node {slaves[0]} is constrained to another node in {script.name}: put the track on "
            'the retained nodes, or use method = "model"',
        )
    return {
        "K": K,
        "M": M,
        "dof_map": dof_map,
        "node_ids": np.array(tags),
        "coordinates": coords,
        "track": [int(t) for t in track],
    }
