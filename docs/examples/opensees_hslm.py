"""My OpenSees bridge under HSLM: a bridge written in OpenSeesPy, brought into railvbi, checked and
swept with the ten HSLM-A trains.

The bridge is an OpenSeesPy script as a bridge engineer would write it: a 24 m simply supported
prestressed-concrete box girder (elasticBeamColumn, 1 m elements, consistent mass) on four
elastomeric bearings (zeroLength, under rigid links to the girder), with its end diaphragms as nodal
masses. railvbi runs the script (``[bridge] kind = "opensees"``: in a subprocess, openseespy's
libraries found by itself), rebuilds it as a railvbi frame, lists its modes, writes it out as
matrix files (``railvbi.export_bridge(..., "matrices")``) and reads those back: the same
frequencies. Then ``railvbi.sweep`` runs HSLM-A1 ... A10 as moving forces at 200 ... 300 km/h over
the matrix files, 20 modes, EN 1991-2 damping, and the deck acceleration is checked against the
EN 1990 limit (3.5 m/s^2, ballasted track). The script exits 1 (an AssertionError) if the
frequencies of the two imports differ or a deck acceleration exceeds the limit.

    python docs/examples/opensees_hslm.py [OUTDIR]   # OUTDIR: keep the script, files and sweep
"""

import sys
import tempfile
import warnings
from pathlib import Path

import railvbi

MY_BRIDGE = """
import openseespy.opensees as ops

ops.wipe()
ops.model("basic", "-ndm", 3, "-ndf", 6)
L, n = 24.0, 24
for i in range(n + 1):                          # the girder: nodes 1 .. 25 along x
    ops.node(i + 1, L * i / n, 0.0, 0.0)
ops.geomTransf("Linear", 1, 0.0, 0.0, 1.0)
for i in range(n):                              # C50 box: A, E, G, J, Iy (vertical), Iz; 25.9 t/m
    ops.element("elasticBeamColumn", i + 1, i + 1, i + 2, 6.5, 3.6e10, 1.5e10, 14.0, 6.8, 40.0, 1,
                "-mass", 25900.0, "-cMass")
for node in (1, n + 1):                         # end diaphragms
    ops.mass(node, 40000.0, 40000.0, 40000.0, 1.6e5, 2.0e4, 1.6e5)
ops.uniaxialMaterial("Elastic", 1, 3.0e9)       # bearing, vertical
ops.uniaxialMaterial("Elastic", 2, 5.0e6)       # bearing, shear
tag = 100
for girder, x in ((1, 0.0), (n + 1, L)):
    for y in (-2.2, 2.2):
        ops.node(tag, x, y, -1.0)               # bearing top, rigidly linked to the girder
        ops.node(tag + 1, x, y, -1.0)           # bearing bottom, on the abutment
        ops.fix(tag + 1, 1, 1, 1, 1, 1, 1)
        ops.rigidLink("beam", girder, tag)
        fixed_x = 1 if x == 0.0 else 2          # one end fixed longitudinally
        ops.element("zeroLength", tag, tag + 1, tag, "-mat", fixed_x, 2, 1, "-dir", 1, 2, 3)
        tag += 2
"""

SCENARIO = {
    "run": {"dt": 0.002, "speed": 70.0},  # each analysis of the sweep sets its speed
    "bridge": {
        "kind": "opensees",
        "script": "my_bridge.py",
        "track": list(range(1, 26)),  # the girder's node tags, in the order of travel
        "modal_modes": 20,
        "track_form": "ballasted",
        "damping": {"kind": "en1991", "bridge_type": "prestressed_concrete", "delta_zeta": True},
    },
    "train": {"preset": "HSLM-A1", "model": "moving_force"},  # each analysis sets its own
    "output": {"monitors": [12.0]},  # mid-span [m]
}


def main(out: str | None) -> None:
    with tempfile.TemporaryDirectory(prefix="railvbi-opensees-") as tmp:
        folder = Path(out) if out else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "my_bridge.py").write_text(MY_BRIDGE)
        sc = railvbi.load_scenario(SCENARIO, base_dir=folder)
        modes = railvbi.modes(sc, count=5)["bridge"]
        print(f"my_bridge.py rebuilt: {len(modes['track']['nodes'])} track nodes, lowest modes:")
        for f, kind in zip(modes["frequencies_hz"], modes["mode_types"], strict=True):
            print(f"  {f:8.3f} Hz  {kind}")
        railvbi.export_bridge(sc, folder / "matrices", "matrices")
        matrices = folder / "matrices" / "scenario.toml"
        again = railvbi.modes(matrices, count=5)["bridge"]["frequencies_hz"]
        worst = max(abs(a / b - 1) for a, b in zip(again, modes["frequencies_hz"], strict=True))
        print(f"read back from {matrices.parent.name}/: frequencies within {worst:.1e}")
        assert worst < 1e-9, f"the matrices give other frequencies ({worst:.2e})"
        with warnings.catch_warnings():  # the sweep's notes are kept on the result
            warnings.simplefilter("ignore", railvbi.RailvbiWarning)
            table = railvbi.sweep(
                matrices, "HSLM-A", "200:300:25", out=folder / "sweep" if out else None
            )
    peak = max(table.rows, key=lambda row: row["az_filt_max"])
    print(
        f"{len(table.rows)} analyses; governing: {peak['train']} at {peak['speed_kmh']:g} km/h, "
        f"deck acceleration {peak['az_filt_max']:.3f} m/s^2 (limit {peak['az_limit']:g}), "
        f"deflection {1000 * peak['uz_max@12.0']:.2f} mm"
    )
    failed = [f"{r['train']} at {r['speed_kmh']:g} km/h" for r in table.rows if r["az_check"] != "pass"]
    print("deck acceleration check:", "FAIL" if failed else "pass")
    assert not failed, f"the deck acceleration exceeds the limit: {', '.join(failed)}"


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
