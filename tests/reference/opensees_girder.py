"""A bridge written natively in OpenSeesPy (the reference model of tests/verification/
test_bridge_import.py), and a runner that asks OpenSees itself for its modes and matrices.

The bridge: a two-span continuous prestressed-concrete box girder, 2 x 30 m, on elastomeric
bearings: at each support line two bearings at y = +-2.5 m, 1 m below the girder's spine, joined to
it by rigid links (rigidLink beam); at the abutments the bearings stand on fixed ground nodes, at
the middle support on the cap beam of a 12 m pier. Bearings are zeroLength elements with Elastic
materials (vertical 2.5e9 N/m, shear 4e6 N/m, 9e6 N/m across the guided abutment bearings, local
axes turned 20 degrees in plan at the pier). The girder (elasticBeamColumn, 2.5 m elements,
consistent mass -cMass) has its principal axes turned 8 degrees about its axis (a skewed orientation
vector: superelevation); the pier is an ElasticTimoshenkoBeam (-cMass) with a skewed orientation
vector in plan, the cap beam an elasticBeamColumn with a lumped mass; nodal masses (translational
and rotational) at the diaphragms over the supports and at mid-span. Girder nodes 1 .. 25 carry the
track.
"""

import json
import subprocess
import sys
import textwrap

GIRDER = textwrap.dedent(
    """
    import math
    import openseespy.opensees as ops

    ops.wipe()
    ops.model("basic", "-ndm", 3, "-ndf", 6)
    # girder: nodes 1..25 along x, 2.5 m apart
    for i in range(25):
        ops.node(i + 1, 2.5 * i, 0.0, 0.0)
    skew = math.radians(8.0)
    ops.geomTransf("Linear", 1, 0.0, math.sin(skew), math.cos(skew))
    for i in range(24):
        ops.element("elasticBeamColumn", i + 1, i + 1, i + 2, 7.2, 3.45e10, 1.4375e10, 12.3,
                    5.6, 40.0, 1, "-mass", 25000.0, "-cMass")
    # diaphragms: nodal masses at the supports and at mid-span
    for node, m in ((1, 30000.0), (13, 45000.0), (25, 30000.0), (7, 12000.0), (19, 12000.0)):
        ops.mass(node, m, m, m, m * 4.1, m * 1.3, m * 4.4)
    # pier at x = 30 m: Timoshenko column 12 m high in 4 elements, then a cap beam
    base, top = 100, 104
    for k in range(5):
        ops.node(base + k, 30.0, 0.0, -13.5 + 3.0 * k)
    ops.fix(base, 1, 1, 1, 1, 1, 1)
    ops.geomTransf("Linear", 2, 1.0, 0.35, 0.0)
    for k in range(4):
        ops.element("ElasticTimoshenkoBeam", 100 + k, base + k, base + k + 1, 3.2e10, 1.33e10,
                    4.5, 4.2, 2.5, 3.8, 3.75, 3.75, 2, "-mass", 11250.0, "-cMass")
    ops.node(110, 30.0, -2.5, -1.5)
    ops.node(111, 30.0, 2.5, -1.5)
    ops.geomTransf("Linear", 3, 0.0, 0.0, 1.0)
    ops.element("elasticBeamColumn", 110, top, 110, 2.4, 3.2e10, 1.33e10, 1.1, 0.72, 0.5, 3,
                "-mass", 6000.0)
    ops.element("elasticBeamColumn", 111, top, 111, 2.4, 3.2e10, 1.33e10, 1.1, 0.72, 0.5, 3,
                "-mass", 6000.0)
    ops.mass(top, 20000.0, 20000.0, 20000.0, 0.0, 0.0, 0.0)
    # bearings: rigid links from the girder to the bearing tops, zeroLength to the supports
    ops.uniaxialMaterial("Elastic", 1, 2.5e9)   # vertical
    ops.uniaxialMaterial("Elastic", 2, 4.0e6)   # shear
    ops.uniaxialMaterial("Elastic", 3, 3.0e7)   # rotation about the bearing's vertical
    ops.uniaxialMaterial("Elastic", 4, 9.0e6)   # shear across a guided abutment bearing
    tag = 200
    for girder, x, support in ((1, 0.0, None), (13, 30.0, (110, 111)), (25, 60.0, None)):
        for side, y in enumerate((-2.5, 2.5)):
            b_top, b_bot = tag, tag + 1
            ops.node(b_top, x, y, -1.0)
            if support is None:
                ops.node(b_bot, x, y, -1.0)
                ops.fix(b_bot, 1, 1, 1, 1, 1, 1)
                bottom, mats = b_bot, (2, 4, 1, 3)
                orient = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
            else:
                bottom, mats = support[side], (2, 2, 1, 3)
                a = math.radians(20.0)
                orient = (math.cos(a), math.sin(a), 0.0, -math.sin(a), math.cos(a), 0.0)
            ops.rigidLink("beam", girder, b_top)
            ops.element("zeroLength", tag, bottom, b_top, "-mat", *mats,
                        "-dir", 1, 2, 3, 6, "-orient", *orient)
            tag += 2
    TRACK = list(range(1, 26))
    """
)

EIGEN = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    import runpy
    ns = runpy.run_path(sys.argv[1], run_name="__main__")
    import openseespy.opensees as ops
    n, solver, out = int(sys.argv[2]), sys.argv[3], sys.argv[4]
    lam = ops.eigen(solver, n) if solver != "default" else ops.eigen(n)
    tags = ops.getNodeTags()
    vec = {str(t): [ops.nodeEigenvector(t, k + 1) for k in range(n)] for t in tags}
    res = {"eigenvalues": list(lam), "vectors": vec}
    if len(sys.argv) > 5:  # K and M (GimmeMCK, printA) and the DOF of every equation
        ops.wipeAnalysis()
        ops.system("FullGeneral"); ops.numberer("Plain"); ops.constraints("Transformation")
        ops.algorithm("Linear"); ops.integrator("GimmeMCK", 0.0, 0.0, 1.0); ops.analysis("Transient")
        ops.analyze(1, 0.0)
        size = ops.systemSize()
        mats = {}
        for name, c in (("K", (0.0, 0.0, 1.0)), ("M", (1.0, 0.0, 0.0))):
            ops.integrator("GimmeMCK", *c)
            ops.analyze(1, 0.0)
            mats[name] = np.array(ops.printA("-ret")).reshape(size, size)
        np.savez(sys.argv[5], **mats)
        slaves = set(ops.getConstrainedNodes())
        res["equations"] = {str(t): ops.nodeDOFs(t) for t in tags if t not in slaves}
        res["coordinates"] = {str(t): ops.nodeCoord(t) for t in tags}
    with open(out, "w") as f:
        json.dump(res, f)
    """
)


def opensees_modes(script_path, n: int, tmp_path, solver: str = "-fullGenLapack", matrices=None):
    """OpenSees's own ``eigen(solver, n)`` of the model ``script_path`` builds: (omega^2 (n,),
    {node tag: n eigenvectors of 6}, and with ``matrices`` (a path for an .npz) OpenSees's K, M
    there and the equation numbers and coordinates of the nodes). Runs in a subprocess with the
    openseespy wheel's libraries on LD_LIBRARY_PATH."""
    from railvbi.scenario.opensees import opensees_env

    runner = tmp_path / "eigen_runner.py"
    runner.write_text(EIGEN)
    out = tmp_path / "eigen.json"
    args = [sys.executable, str(runner), str(script_path), str(n), solver, str(out)]
    if matrices is not None:
        args.append(str(matrices))
    proc = subprocess.run(args, env=opensees_env(), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(out.read_text())
