"""Run an OpenSeesPy script and describe the model it built, for railvbi's ``kind = "opensees"``.

This file runs as a script in a subprocess of its own (``railvbi.scenario.opensees`` starts it
with the openseespy libraries on LD_LIBRARY_PATH); it imports neither railvbi nor anything but
the standard library, numpy and openseespy.

    python opensees_driver.py SCRIPT OUT MODE MAX_DOFS

runs SCRIPT (as ``__main__``, in its own folder), then writes OUT (JSON):

- MODE "model": OpenSees's own description of what the script built: nodes (tags, coordinates
  from nodeCoord at full precision, DOFs per node, nodal masses), fixities, multi-point
  constraints (DOFs and, from printModel, their constraint matrices), and every element with
  its type and nodes; elastic beam-columns with E, G, A, J, Iy, Iz (and Avy, Avz) read back at
  full precision through OpenSees parameters, their local axes (eleResponse xaxis, yaxis,
  zaxis), their mass (an acceleration probe through eleDynamicalForce: the translational mass m l
  and the torsional inertia at node 1, zero for a lumped mass), and from printModel('-JSON') their
  releases and coordinate transformation; zeroLength elements with their directions, materials and
  basic stiffness. Numbers printModel('-JSON') writes with 6 digits are used only to classify.
- MODE "matrices": K and M assembled by OpenSees (GimmeMCK, printA on a FullGeneral system,
  Plain numberer, Transformation constraints) into OUT + ".npz" (nonzeros), and the equation
  number of every node DOF (nodeDOFs); refused above MAX_DOFS equations.

Exit status 0; 3 when the script failed (OUT: its error and line), 4 when openseespy does not
import, 5 when the model cannot be described (OUT: why).
"""

import json
import os
import re
import runpy
import sys
import traceback

PARAM_BASE = 987_000_000  # parameter tags used for reading properties back (then removed)
BEAM_PARAMS = {
    "ElasticBeam3d": ("E", "G", "A", "J", "Iy", "Iz"),
    "ElasticTimoshenkoBeam3d": ("E", "G", "A", "J", "Iy", "Iz", "Avy", "Avz"),
}


class Refused(Exception):
    """The model cannot be described."""


def write(path, data):
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f)


def run_script(script):
    """Run the user's script; returns None or (message, line)."""
    folder = os.path.dirname(os.path.abspath(script))
    os.chdir(folder)
    sys.path.insert(0, folder)
    sys.argv = [script]
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as exc:
        if exc.code not in (None, 0):
            return f"it called sys.exit({exc.code!r})", None
    except BaseException as exc:  # the script's own error, shown to the user
        line = None
        for frame in traceback.extract_tb(exc.__traceback__):
            if os.path.abspath(frame.filename) == os.path.abspath(script):
                line = frame.lineno
        text = str(exc).strip().splitlines()
        return f"{type(exc).__name__}: {text[-1] if text else ''}".rstrip(": "), line
    return None


def read_json_model(ops, path):
    """printModel('-JSON') as a dict (OpenSees writes nan for undefined numbers: read as null)."""
    ops.printModel("-JSON", "-file", path)
    with open(path, encoding="utf-8") as f:
        text = f.read()
    os.remove(path)
    text = re.sub(r"-?\bnan\b", "null", text)
    return json.loads(text)["StructuralAnalysisModel"]


def read_mp_matrices(ops, path):
    """{(constrained, retained): constraint matrix rows} from printModel's text (6 digits)."""
    ops.printModel("-file", path)
    with open(path, encoding="utf-8") as f:
        lines = f.read().splitlines()
    os.remove(path)
    out = {}
    i = 0
    while i < len(lines):
        m = re.search(r"Node Constrained:\s*(-?\d+)\s*node Retained:\s*(-?\d+)", lines[i])
        if m:
            key = f"{m.group(1)} {m.group(2)}"
            j = i + 1
            while j < len(lines) and "constraint matrix" not in lines[j]:
                j += 1
            rows = []
            j += 1
            while j < len(lines) and lines[j].strip():
                try:
                    rows.append([float(v) for v in lines[j].split()])
                except ValueError:
                    break
                j += 1
            out[key] = rows
            i = j
        i += 1
    return out


def probe(ops, tag, nodes, accel):
    """Change of element ``tag``'s eleDynamicalForce for accelerations ``accel`` {(node, dof
    1..6): value} of its ``nodes`` (reset to zero afterwards)."""
    base = ops.eleDynamicalForce(tag)
    for (node, dof), value in accel.items():
        ops.setNodeAccel(node, dof, value, "-commit")
    after = ops.eleDynamicalForce(tag)
    for node in nodes:
        for dof in range(1, 7):
            ops.setNodeAccel(node, dof, 0.0, "-commit")
    return [a - b for a, b in zip(after, base, strict=True)]


def describe(ops, tmp):
    data = read_json_model(ops, tmp + ".json")
    mp_text = read_mp_matrices(ops, tmp + ".txt")
    nodes = []
    for t in ops.getNodeTags():
        nodes.append(
            {"tag": t, "crd": ops.nodeCoord(t), "ndf": ops.getNDF(t)[0], "mass": ops.nodeMass(t)}
        )
    fixed = {str(t): ops.getFixedDOFs(t) for t in ops.getFixedNodes()}
    constraints = []
    for c in ops.getConstrainedNodes():
        for r in ops.getRetainedNodes(c):
            constraints.append(
                {
                    "constrained": c,
                    "retained": r,
                    "cdofs": ops.getConstrainedDOFs(c, r),
                    "rdofs": ops.getRetainedDOFs(r, c),
                    "matrix": mp_text.get(f"{c} {r}"),
                }
            )
    json_elements = {int(e["name"]): e for e in data.get("geometry", {}).get("elements", [])}
    transforms = {str(t["name"]): t for t in data.get("properties", {}).get("crdTransformations", [])}
    materials = {str(m["name"]): m for m in data.get("properties", {}).get("uniaxialMaterials", [])}
    elements = []
    ptag = PARAM_BASE
    for t in ops.getEleTags():
        kind = ops.eleType(t)
        en = ops.eleNodes(t)
        item = {"tag": t, "type": kind, "nodes": en}
        js = json_elements.get(t, {})
        if kind in BEAM_PARAMS:
            props = {}
            for name in BEAM_PARAMS[kind]:
                ptag += 1
                ops.parameter(ptag, "element", t, name)
                props[name] = ops.getParamValue(ptag)
                ops.remove("parameter", ptag)
            item["props"] = props
            item["axes"] = [ops.eleResponse(t, a) for a in ("xaxis", "yaxis", "zaxis")]
            ex = item["axes"][0]
            a, b = en
            tr = probe(ops, t, en, {(n, k + 1): ex[k] for n in (a, b) for k in range(3)})
            rot = probe(ops, t, en, {(a, k + 4): ex[k] for k in range(3)})
            item["mass_total"] = sum((tr[k] + tr[6 + k]) * ex[k] for k in range(3))
            item["torsion_probe"] = [
                sum(rot[3 + k] * ex[k] for k in range(3)),
                sum(rot[9 + k] * ex[k] for k in range(3)),
            ]
            item["releases"] = [js.get("releasez", 0), js.get("releasey", 0)]
            tf = transforms.get(str(js.get("crdTransformation")), {})
            item["transformation"] = {
                "type": tf.get("type"),
                "offsets": bool(tf.get("iOffset") or tf.get("jOffset")),
            }
            item["json"] = js
        elif kind == "ZeroLength":
            item["dirs"] = js.get("dof", [])
            item["materials"] = [materials.get(str(m), {"name": m}) for m in js.get("materials", [])]
            item["basic"] = ops.eleResponse(t, "basicStiffness")
            item["axes"] = [ops.eleResponse(t, a) for a in ("xaxis", "yaxis", "zaxis")]
        else:
            item["json"] = js
        elements.append(item)
    return {
        "ndm": sorted({len(n["crd"]) for n in nodes}),
        "nodes": nodes,
        "fixed": fixed,
        "constraints": constraints,
        "elements": elements,
    }


def matrices(ops, out, max_dofs):
    import numpy as np

    ops.wipeAnalysis()
    ops.system("FullGeneral")
    ops.numberer("Plain")
    ops.constraints("Transformation")
    ops.algorithm("Linear")
    ops.integrator("GimmeMCK", 0.0, 0.0, 1.0)
    ops.analysis("Transient")
    ops.analyze(1, 0.0)
    n = ops.systemSize()
    if n > max_dofs:
        raise Refused(
            f"the model has {n:,} equations, more than the {max_dofs:,} that K and M taken from "
            'OpenSees (dense: printA on a FullGeneral system) may have; use method = "model" '
            'or write the matrices to files (kind = "matrices")'
        )
    arrays = {"n": np.array(n)}
    for name, coefficients in (("K", (0.0, 0.0, 1.0)), ("M", (1.0, 0.0, 0.0))):
        ops.integrator("GimmeMCK", *coefficients)
        ops.analyze(1, 0.0)
        A = np.array(ops.printA("-ret"), dtype=float).reshape(n, n)
        i, j = np.nonzero(A)
        arrays[name + "i"], arrays[name + "j"], arrays[name + "v"] = i, j, A[i, j]
        del A
    np.savez(out + ".npz", **arrays)
    constrained: dict = {int(c): [] for c in ops.getConstrainedNodes()}
    for c in constrained:
        for r in ops.getRetainedNodes(c):
            constrained[c] += list(ops.getConstrainedDOFs(c, r))
    nodes = []
    for t in ops.getNodeTags():
        nodes.append(
            {
                "tag": t,
                "crd": ops.nodeCoord(t),
                "ndf": ops.getNDF(t)[0],
                "eq": ops.nodeDOFs(t),
                "constrained": sorted(constrained.get(int(t), [])),
            }
        )
    return {"ndm": sorted({len(n["crd"]) for n in nodes}), "n": n, "nodes": nodes}


def main(argv):
    script, out, mode, max_dofs = argv[1], argv[2], argv[3], int(argv[4])
    try:
        import openseespy.opensees as ops
    except Exception as exc:  # whatever stops the import is the message
        write(out, {"error": "import", "message": f"{type(exc).__name__}: {exc}"})
        return 4
    failed = run_script(script)
    if failed is not None:
        message, line = failed
        write(out, {"error": "script", "message": message, "line": line})
        return 3
    try:
        data = describe(ops, out) if mode == "model" else matrices(ops, out, max_dofs)
    except Refused as exc:
        write(out, {"error": "refused", "message": str(exc)})
        return 5
    except Exception as exc:  # OpenSees could not be queried
        write(out, {"error": "refused", "message": f"OpenSees: {type(exc).__name__}: {exc}"})
        return 5
    write(out, data)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
