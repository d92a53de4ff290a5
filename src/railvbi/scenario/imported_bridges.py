"""The ``[bridge]`` table of bridges brought from other programs (docs/guide/bridges.md):

- ``kind = "matrices"``: ``stiffness``, ``mass`` (and ``damping_matrix``): MatrixMarket ``.mtx``
  or scipy ``.npz`` files of K, M (C); ``dofs``: a CSV file naming the node and the DOF of every
  matrix row (columns ``node, dof``, optional ``row``); ``nodes``: a CSV file of node coordinates
  (columns ``node, x, y, z``); ``track``: the track's node numbers in the order of travel;
- ``kind = "modes"``: ``modes``: a CSV file of the modes (columns ``mode, frequency_hz``, optional
  ``damping_ratio`` and ``modal_mass``), ``shapes``: a CSV file of the mode shapes at the track
  nodes (columns ``mode, node`` and any of ``u, v, w, rx, ry, rz``; ``w`` required), ``nodes`` and
  ``track`` as above;
- ``kind = "opensees"``: ``script``: an OpenSeesPy script that builds the model, ``track``: node
  tags, ``method`` = "model" (rebuilt, the default) or "matrices" (K and M from OpenSees),
  ``timeout`` [s] (``railvbi.scenario.opensees``).

Common keys, as for frames: ``modal_modes``, ``damping_ratio`` or ``[bridge.damping]``,
``rail_height``, ``track_form``. File names are relative to the scenario.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from railvbi.scenario.bridges import MECHANISM_HZ, BridgeSpecError, _num, _shown

IMPORT_KINDS = ("matrices", "modes", "opensees")
COMMON = {"kind", "modal_modes", "damping_ratio", "rail_height", "track_form", "damping"}
KEYS = {
    "matrices": COMMON | {"stiffness", "mass", "damping_matrix", "nodes", "dofs", "track"},
    "modes": COMMON | {"modes", "shapes", "nodes", "track"},
    "opensees": COMMON | {"script", "track", "method", "timeout"},
}
REQUIRED = {
    "matrices": ("stiffness", "mass", "nodes", "dofs", "track"),
    "modes": ("modes", "shapes", "nodes", "track"),
    "opensees": ("script", "track"),
}
MAX_FILE_BYTES = 8 << 30  # a matrix file (200,000 DOFs of a frame: about 200 MiB as .mtx)
DOF_COLUMNS = ("u", "v", "w", "rx", "ry", "rz")


def _path(table: dict, key: str, base_dir: Path, suffixes: tuple[str, ...]) -> Path:
    from railvbi.errors import input_file_problem

    value = table[key]
    if not isinstance(value, str) or not value:
        raise BridgeSpecError(f"bridge.{key}", f"must be a file name (got {_shown(value)})")
    path = base_dir / value
    if suffixes and path.suffix.lower() not in suffixes:
        raise BridgeSpecError(f"bridge.{key}", f"{path}: must be a {' or '.join(suffixes)} file")
    if not path.exists():
        raise BridgeSpecError(f"bridge.{key}", f"{path}: file not found")
    problem = input_file_problem(path, MAX_FILE_BYTES)
    if problem is not None:
        raise BridgeSpecError(f"bridge.{key}", f"{path}: {problem}")
    return path


def read_csv(path: Path, key: str, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> dict:
    """Columns of a CSV file with a header line ({name: list of texts}); '#' lines and blank lines
    are skipped; a missing required column is refused naming the file and the column."""
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise BridgeSpecError(f"bridge.{key}", f"{path}: cannot read: {exc}") from None
    if not rows:
        raise BridgeSpecError(f"bridge.{key}", f"{path}: empty (a header line is needed)")
    header = [h.strip() for h in rows[0]]
    for name in required:
        if name not in header:
            raise BridgeSpecError(
                f"bridge.{key}", f"{path}: missing column {name!r} (columns: {', '.join(header)})"
            )
    unknown = [h for h in header if h not in required + optional]
    if unknown:
        raise BridgeSpecError(
            f"bridge.{key}",
            f"{path}: unknown column {unknown[0]!r} (expected: {', '.join(required + optional)})",
        )
    out: dict[str, list[str]] = {h: [] for h in header}
    for i, r in enumerate(rows[1:], start=2):
        if len(r) != len(header):
            raise BridgeSpecError(
                f"bridge.{key}", f"{path}: line {i} has {len(r)} values, the header {len(header)}"
            )
        for h, v in zip(header, r, strict=True):
            out[h].append(v.strip())
    return out


def _numbers(path: Path, key: str, column: str, texts: list[str], integer=False) -> np.ndarray:
    try:
        vals = [int(t) if integer else float(t) for t in texts]
    except ValueError:
        bad = next(t for t in texts if not _parses(t, integer))
        kind = "an integer" if integer else "a number"
        raise BridgeSpecError(
            f"bridge.{key}", f"{path}: column {column!r}: {bad!r} is not {kind}"
        ) from None
    out = np.array(vals, dtype=int if integer else float)
    if not integer and not np.isfinite(out).all():
        raise BridgeSpecError(
            f"bridge.{key}", f"{path}: column {column!r} holds a value that is not finite"
        )
    return out


def _parses(text: str, integer: bool) -> bool:
    try:
        int(text) if integer else float(text)
    except ValueError:
        return False
    return True


def read_nodes(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(node ids, (n, 3) coordinates) of a nodes file."""
    cols = read_csv(path, "nodes", ("node", "x", "y", "z"))
    ids = _numbers(path, "nodes", "node", cols["node"], integer=True)
    if np.unique(ids).size != ids.size:
        raise BridgeSpecError("bridge.nodes", f"{path}: a node is listed twice")
    xyz = np.c_[tuple(_numbers(path, "nodes", c, cols[c]) for c in "xyz")].reshape(-1, 3)
    return ids, xyz


def _track(table: dict) -> list[int]:
    track = table["track"]
    if not isinstance(track, list) or len(track) < 2:
        raise BridgeSpecError(
            "bridge.track", f"must be an array of at least two node numbers (got {_shown(track)})"
        )
    for i, t in enumerate(track):
        if isinstance(t, bool) or not isinstance(t, int):
            raise BridgeSpecError(
                f"bridge.track[{i}]", f"must be an integer node number (got {_shown(t)})"
            )
    if len(set(track)) != len(track):
        raise BridgeSpecError("bridge.track", "repeats a node")
    return list(track)


def _track_points(ids: np.ndarray, xyz: np.ndarray, track: list[int], path: Path) -> np.ndarray:
    index = {int(v): i for i, v in enumerate(ids.tolist())}
    for i, t in enumerate(track):
        if t not in index:
            raise BridgeSpecError(f"bridge.track[{i}]", f"node {t} does not exist (not in {path.name})")
    return xyz[[index[t] for t in track]]


def matrix_shape(path: Path, key: str) -> tuple[int, int]:
    """The shape of a matrix file, from its header only."""
    try:
        if path.suffix.lower() == ".mtx":
            import scipy.io

            rows, cols = scipy.io.mminfo(str(path))[:2]
            return int(rows), int(cols)
        with np.load(str(path), allow_pickle=False) as z:
            if "shape" not in z.files:
                raise BridgeSpecError(
                    f"bridge.{key}", f"{path}: not a scipy.sparse .npz (scipy.sparse.save_npz)"
                )
            shape = z["shape"]
            return int(shape[0]), int(shape[1])
    except BridgeSpecError:
        raise
    except (OSError, ValueError, KeyError, IndexError) as exc:
        raise BridgeSpecError(f"bridge.{key}", f"{path}: cannot read: {exc}") from None


def read_matrix(path: Path, key: str):
    """The sparse (CSR) matrix of a .mtx or scipy.sparse .npz file."""
    import scipy.sparse as sp

    try:
        if path.suffix.lower() == ".mtx":
            import scipy.io

            A = scipy.io.mmread(str(path))
        else:
            A = sp.load_npz(str(path))
    except (OSError, ValueError, KeyError, IndexError) as exc:
        raise BridgeSpecError(f"bridge.{key}", f"{path}: cannot read: {exc}") from None
    A = sp.csr_matrix(A) if sp.issparse(A) else sp.csr_matrix(np.asarray(A))
    if not np.isrealobj(A.data):
        raise BridgeSpecError(f"bridge.{key}", f"{path}: a real matrix is needed")
    return A


def validate_imported(table: dict, base_dir: Path) -> dict:
    """Check a matrices / modes / opensees bridge table and read what it names (module
    docstring); returns the table with defaults and the data read (keys starting "_")."""
    kind = table["kind"]
    for key in table:
        if key not in KEYS[kind]:
            raise BridgeSpecError(
                f"bridge.{key}",
                f"unknown key for kind = {kind!r} (expected one of: {', '.join(sorted(KEYS[kind]))})",
            )
    for key in REQUIRED[kind]:
        if key not in table:
            raise BridgeSpecError(f"bridge.{key}", f"missing required key (kind = {kind!r})")
    out = dict(table)
    out["generator"] = kind
    out["modal_modes"] = _num(table, "modal_modes", "bridge", 0, positive=False, integer=True)
    if out["modal_modes"] < 0:
        raise BridgeSpecError("bridge.modal_modes", "must be >= 0 (0 = the full model)")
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
    out["rail_height"] = float(_num(table, "rail_height", "bridge", 0.0, positive=False))
    track = _track(table)
    if kind == "matrices":
        if "damping_matrix" in table and ("damping_ratio" in table or "damping" in table):
            raise BridgeSpecError(
                "bridge.damping_matrix",
                "give the damping as a matrix or by damping_ratio / [bridge.damping], not both",
            )
        paths = {k: _path(table, k, base_dir, (".mtx", ".npz")) for k in ("stiffness", "mass")}
        if "damping_matrix" in table:
            paths["damping_matrix"] = _path(table, "damping_matrix", base_dir, (".mtx", ".npz"))
        nodes_path = _path(table, "nodes", base_dir, (".csv",))
        dofs_path = _path(table, "dofs", base_dir, (".csv",))
        shape = matrix_shape(paths["stiffness"], "stiffness")
        for key, path in paths.items():
            s = matrix_shape(path, key)
            if s[0] != s[1]:
                raise BridgeSpecError(f"bridge.{key}", f"{path}: must be square (got {s[0]} x {s[1]})")
            if s != shape:
                raise BridgeSpecError(
                    f"bridge.{key}", f"{path}: is {s[0]} x {s[1]}, the stiffness {shape[0]} x {shape[1]}"
                )
        ids, xyz = read_nodes(nodes_path)
        cols = read_csv(dofs_path, "dofs", ("node", "dof"), ("row",))
        node_of = _numbers(dofs_path, "dofs", "node", cols["node"], integer=True)
        dof_of = cols["dof"]
        if "row" in cols:
            rows = _numbers(dofs_path, "dofs", "row", cols["row"], integer=True)
            if sorted(rows.tolist()) != list(range(len(rows))):
                raise BridgeSpecError(
                    "bridge.dofs",
                    f"{dofs_path}: column 'row' must number the matrix rows 0 .. n-1 once each",
                )
            order = np.argsort(rows)
            node_of, dof_of = node_of[order], [dof_of[i] for i in order]
        from railvbi.bridge.imported import BridgeImportError, dof_table

        try:
            dof_map = dof_table(node_of, dof_of, ids, shape[0])
        except BridgeImportError as exc:
            raise BridgeSpecError("bridge.dofs", f"{dofs_path}: {exc.problem}") from None
        points = _track_points(ids, xyz, track, nodes_path)
        out.update(_files=paths, _ids=ids, _xyz=xyz, _dof_map=dof_map, _points=points)
    elif kind == "modes":
        out.update(_read_modes(table, base_dir, track))
        points = out["_points"]
    else:
        from railvbi.scenario.opensees import DEFAULT_TIMEOUT, run_script

        method = table.get("method", "model")
        if method not in ("model", "matrices"):
            raise BridgeSpecError(
                "bridge.method", f'must be "model" or "matrices" (got {_shown(method)})'
            )
        out["method"] = method
        out["timeout"] = float(_num(table, "timeout", "bridge", DEFAULT_TIMEOUT))
        script = table["script"]
        if not isinstance(script, str) or not script.endswith(".py"):
            raise BridgeSpecError(
                "bridge.script", f"must be the file name of a .py script (got {_shown(script)})"
            )
        path = base_dir / script
        data = run_script(path, method, out["timeout"])
        tags = [int(n["tag"]) for n in data["nodes"]]
        crd = np.array([n["crd"] for n in data["nodes"]], dtype=float).reshape(-1, 3)
        points = _track_points(np.array(tags), crd, track, path)
        out.update(_script=path, _opensees=data, _points=points)
    from railvbi.bridge.track_line import TrackLineError, arc_lengths, track_frames

    try:
        track_frames(points)
    except TrackLineError as exc:
        raise BridgeSpecError("bridge.track", str(exc)) from None
    out["_length"] = float(arc_lengths(points)[-1])
    return out


def _read_modes(table: dict, base_dir: Path, track: list[int]) -> dict:
    modes_path = _path(table, "modes", base_dir, (".csv",))
    shapes_path = _path(table, "shapes", base_dir, (".csv",))
    nodes_path = _path(table, "nodes", base_dir, (".csv",))
    cols = read_csv(modes_path, "modes", ("mode", "frequency_hz"), ("damping_ratio", "modal_mass"))
    mode = _numbers(modes_path, "modes", "mode", cols["mode"], integer=True)
    if mode.size == 0 or np.unique(mode).size != mode.size:
        raise BridgeSpecError("bridge.modes", f"{modes_path}: needs one line per mode (each mode once)")
    f = _numbers(modes_path, "modes", "frequency_hz", cols["frequency_hz"])
    zeta = (
        _numbers(modes_path, "modes", "damping_ratio", cols["damping_ratio"])
        if "damping_ratio" in cols
        else None
    )
    mm = (
        _numbers(modes_path, "modes", "modal_mass", cols["modal_mass"]) if "modal_mass" in cols else None
    )
    if zeta is not None and ("damping_ratio" in table or "damping" in table):
        raise BridgeSpecError(
            "bridge.damping", f"{modes_path} gives damping_ratio per mode: give the damping in one place"
        )
    sc = read_csv(
        shapes_path, "shapes", ("mode", "node", "w"), tuple(c for c in DOF_COLUMNS if c != "w")
    )
    smode = _numbers(shapes_path, "shapes", "mode", sc["mode"], integer=True)
    snode = _numbers(shapes_path, "shapes", "node", sc["node"], integer=True)
    ids, xyz = read_nodes(nodes_path)
    points = _track_points(ids, xyz, track, nodes_path)
    pos = {int(m): i for i, m in enumerate(mode.tolist())}
    tpos = {t: i for i, t in enumerate(track)}
    S = np.full((mode.size, len(track), 6), np.nan)
    seen = np.zeros((mode.size, len(track)), dtype=bool)
    values = {c: _numbers(shapes_path, "shapes", c, sc[c]) for c in DOF_COLUMNS if c in sc}
    for r, (m, nd) in enumerate(zip(smode.tolist(), snode.tolist(), strict=True)):
        if m not in pos:
            raise BridgeSpecError(
                "bridge.shapes", f"{shapes_path}: line {r + 2}: mode {m} is not in {modes_path.name}"
            )
        j = tpos.get(int(nd))
        if j is None:
            continue  # a node off the track: not needed
        i = pos[m]
        if seen[i, j]:
            raise BridgeSpecError(
                "bridge.shapes", f"{shapes_path}: mode {m} at node {nd} is given twice"
            )
        seen[i, j] = True
        for k, c in enumerate(DOF_COLUMNS):
            if c in values:
                S[i, j, k] = values[c][r]
    if not seen.all():
        i, j = np.argwhere(~seen)[0]
        raise BridgeSpecError(
            "bridge.shapes", f"{shapes_path}: mode {mode[i]} has no shape at track node {track[j]}"
        )
    if "ry" in values and "rz" not in values or "rz" in values and "ry" not in values:
        missing = "rz" if "ry" in values else "ry"
        raise BridgeSpecError(
            "bridge.shapes",
            f"{shapes_path}: missing column {missing!r} (give both bending rotations ry, rz or neither)",
        )
    return {
        "_files": {"modes": modes_path, "shapes": shapes_path, "nodes": nodes_path},
        "_frequencies": f,
        "_zeta": zeta,
        "_modal_mass": mm,
        "_shapes": S,
        "_points": points,
        "_ids": np.array(track),
        "_present": [c in values for c in DOF_COLUMNS],
    }


def imported_length(spec: dict) -> float:
    """Arc length of the track [m] (known since validation)."""
    return float(spec["_length"])


def mode_count(spec: dict) -> int | None:
    """Modes an imported modal file has (None for the other kinds)."""
    return int(spec["_frequencies"].size) if spec["kind"] == "modes" else None


def build_imported_bridge(spec: dict):
    """The model of a validated matrices / modes / opensees bridge table (damped and reduced as
    the table says)."""
    kind = spec["kind"]
    if kind == "modes":
        return _modal_bridge(spec)
    from railvbi.bridge.frame3d import FrameInputError, build_frame
    from railvbi.bridge.imported import BridgeImportError, build_matrix_model

    if kind == "opensees" and spec["method"] == "model":
        from railvbi.scenario.opensees import frame_inputs

        kw = frame_inputs(spec["_opensees"], spec["track"], spec["_script"])
        node_ids = kw.pop("node_ids")
        sections = kw.pop("sections")
        full: Any
        try:
            full = build_frame(
                kw.pop("nodes"),
                kw.pop("elements"),
                sections,
                kw.pop("supports"),
                rail_height=spec["rail_height"],
                **kw,
            )
        except FrameInputError as exc:
            raise BridgeSpecError(
                "bridge.script", f"{spec['_script'].name}: {_with_tags(str(exc), node_ids)}"
            ) from None
        full = dataclasses.replace(full, node_ids=node_ids)
        return damp_and_reduce(full, spec, "bridge.script")
    if kind == "opensees":
        from railvbi.scenario.opensees import matrix_inputs

        mi = matrix_inputs(spec["_opensees"], spec["track"], spec["_script"])
        model: Any
        key_of = {w: "bridge.script" for w in ("stiffness", "mass", "dofs", "nodes")}
        key_of["track"] = "bridge.track"
        try:
            model = build_matrix_model(
                mi["K"],
                mi["M"],
                mi["dof_map"],
                mi["node_ids"],
                mi["coordinates"],
                mi["track"],
                rail_height=spec["rail_height"],
            )
        except BridgeImportError as exc:
            raise BridgeSpecError(
                key_of.get(exc.what, "bridge.script"), f"{spec['_script'].name}: {exc.problem}"
            ) from None
        return damp_and_reduce(model, spec, "bridge.script")
    files = spec["_files"]
    K = read_matrix(files["stiffness"], "stiffness")
    M = read_matrix(files["mass"], "mass")
    C = read_matrix(files["damping_matrix"], "damping_matrix") if "damping_matrix" in files else None
    try:
        matrices = build_matrix_model(
            K,
            M,
            spec["_dof_map"],
            spec["_ids"],
            spec["_xyz"],
            spec["track"],
            C=C,
            rail_height=spec["rail_height"],
        )
    except BridgeImportError as exc:
        where = files.get(exc.what) or (files.get("stiffness") if exc.what == "track" else None)
        text = exc.problem if exc.what == "track" else f"{where}: {exc.problem}"
        raise BridgeSpecError(f"bridge.{exc.what}", text) from None
    return damp_and_reduce(matrices, spec, "bridge.stiffness")


def _with_tags(text: str, node_ids) -> str:
    """A frame message about node indices, told in the source's node numbers."""
    import re

    return re.sub(r"\bnode (\d+)\b", lambda m: f"node {node_ids[int(m.group(1))]}", text)


def _rayleigh(spec: dict, omega: np.ndarray):
    """(alpha, beta) of [bridge.damping] kind = "rayleigh" given the frequencies ``omega``."""
    from railvbi.bridge.beam import rayleigh_coefficients

    d = spec["damping"]
    if d["frequencies"] is not None:
        wa, wb = (2 * np.pi * f for f in d["frequencies"])
    else:
        i, j = d["modes"]
        if max(i, j) > omega.size:
            raise BridgeSpecError("bridge.damping.modes", f"the bridge has only {omega.size} modes here")
        wa, wb = omega[i - 1], omega[j - 1]
    return rayleigh_coefficients(wa, wb, *d["ratios"][:2])


def damp_and_reduce(full, spec: dict, key: str):
    """``full`` (a FrameModel or MatrixModel, C = 0 or given) damped as the table says and reduced
    to ``modal_modes`` (0: the full model); a mechanism (lowest frequency below MECHANISM_HZ) is
    refused naming ``key``. The modes are computed once."""
    import scipy.sparse as sp

    from railvbi.bridge.frame3d import lowest_modes, reduce_modal

    d = spec.get("damping")
    n = spec["modal_modes"]
    need = max(n, 2 if (spec["damping_ratio"] or (d and d["kind"] == "rayleigh")) else 1)
    if d is not None and d["kind"] == "rayleigh" and d["modes"] is not None:
        need = max(need, *d["modes"])
    if d is not None and d["kind"] == "modal" and not n:
        raise BridgeSpecError(
            "bridge.damping.kind",
            'modal damping needs the modal reduction (bridge.modal_modes > 0); or use kind = "rayleigh"',
        )
    try:
        w2, Phi = lowest_modes(full.M, full.K, need)
    except (np.linalg.LinAlgError, RuntimeError, ValueError) as exc:
        raise BridgeSpecError(
            key, f"the eigenproblem K phi = omega^2 M phi cannot be solved: {exc}"
        ) from None
    f1 = math.sqrt(max(float(w2[0]), 0.0)) / (2 * np.pi)
    if f1 < MECHANISM_HZ:
        raise BridgeSpecError(
            key,
            f"K is singular: the bridge can move as a rigid body (lowest natural frequency {f1:.2g} Hz)",
        )
    omega = np.sqrt(w2)
    if spec["damping_ratio"]:
        r = spec["damping_ratio"]
        alpha, beta = 2 * r * omega[0] * omega[1] / (omega[0] + omega[1]), 2 * r / (omega[0] + omega[1])
        full = dataclasses.replace(
            full, C=sp.csr_matrix(alpha * full.M + beta * full.K), damping_ratio=r
        )
    elif d is not None and d["kind"] == "rayleigh":
        alpha, beta = _rayleigh(spec, omega)
        full = dataclasses.replace(full, C=sp.csr_matrix(alpha * full.M + beta * full.K))
    if not n:
        return full
    modal = reduce_modal(full, n, modes=(w2[:n], Phi[:, :n]))
    if d is not None and d["kind"] == "modal":
        zeta = np.array([d["ratios"][min(i, len(d["ratios"])) - 1] for i in range(1, modal.n_modes + 1)])
        modal = dataclasses.replace(
            modal, C=sp.diags(2 * zeta * modal.omega).tocsr(), damping_ratios=zeta
        )
    return modal


def _modal_bridge(spec: dict):
    """The ModalModel of imported modes (the n lowest if ``modal_modes``), damped by the file's
    ratios or the table's (Rayleigh: zeta_i = alpha/(2 omega_i) + beta omega_i/2)."""
    import scipy.sparse as sp

    from railvbi.bridge.imported import BridgeImportError, modal_import

    files = spec["_files"]
    f = spec["_frequencies"]
    n = spec["modal_modes"] or f.size
    if n > f.size:
        raise BridgeSpecError(
            "bridge.modal_modes", f"{files['modes']} has only {f.size} modes (got {n})"
        )
    try:
        model = modal_import(
            f,
            spec["_shapes"],
            spec["_ids"],
            spec["_points"],
            damping_ratios=spec["_zeta"],
            modal_masses=spec["_modal_mass"],
            rail_height=spec["rail_height"],
        )
    except BridgeImportError as exc:
        key = "shapes" if exc.what == "shapes" else "modes"
        raise BridgeSpecError(f"bridge.{key}", f"{files[key]}: {exc.problem}") from None
    keep = np.arange(n)
    model = dataclasses.replace(
        model,
        Phi=model.Phi[:, keep],
        omega=model.omega[keep],
        M=sp.identity(n, format="csr"),
        K=sp.diags(model.omega[keep] ** 2).tocsr(),
        C=sp.csr_matrix(model.C.toarray()[np.ix_(keep, keep)]),
        damping_ratios=model.damping_ratios[keep],
    )
    d = spec.get("damping")
    zeta = None
    omega = model.omega
    if spec["damping_ratio"]:
        r = spec["damping_ratio"]
        alpha, beta = 2 * r * omega[0] * omega[1] / (omega[0] + omega[1]), 2 * r / (omega[0] + omega[1])
        zeta = alpha / (2 * omega) + beta * omega / 2
    elif d is not None and d["kind"] == "rayleigh":
        alpha, beta = _rayleigh(spec, omega)
        zeta = alpha / (2 * omega) + beta * omega / 2
    elif d is not None:
        zeta = np.array([d["ratios"][min(i, len(d["ratios"])) - 1] for i in range(1, n + 1)])
    if zeta is not None:
        model = dataclasses.replace(model, C=sp.diags(2 * zeta * omega).tocsr(), damping_ratios=zeta)
    return model


def describe_source(spec: dict) -> dict[str, Any]:
    """What an imported bridge came from (for reports): kind and files."""
    out: dict[str, Any] = {"kind": spec["kind"]}
    if "_files" in spec:
        out["files"] = {k: str(v) for k, v in spec["_files"].items()}
    if "_script" in spec:
        out["script"] = str(spec["_script"])
        out["method"] = spec["method"]
    return out
