"""Bridges in and out, verified against OpenSees (OpenSeesPy, pinned in the test extra): railvbi's
frames exported to OpenSees, a bridge written natively in OpenSees imported three ways (by script,
by matrices, by modes), and the explicit-table round trip.

Conventions where railvbi and OpenSees are compared (docs/guide/bridges.md): OpenSees's consistent
mass (-cMass) has the torsional inertia (m/A) J and, in ElasticTimoshenkoBeam only, the bending
rotary inertia; so railvbi's sections are given torsional_mass = "J" and rotary_inertia on the
sections with shear areas (which the exporter writes as ElasticTimoshenkoBeam). Frequencies are
compared as f = sqrt(omega^2)/(2 pi) of each program's own eigensolver; mode shapes by the MAC of
the nodal DOF vectors (translations and rotations, unweighted).
"""

import dataclasses
import json

import numpy as np
import pytest
import scipy.io
import scipy.sparse as sp
from reference.opensees_girder import GIRDER, opensees_modes

import railvbi
from railvbi.analysis.bridge_export import opensees_mismatches, opensees_script
from railvbi.bridge.frame3d import build_frame, lowest_modes
from railvbi.bridge.generators import arch_bridge, box_girder, hsr_box_girder

TRACK = list(range(1, 26))  # the girder's nodes in GIRDER
N_MODES = 12  # modes of the modal comparisons


def _opensees_mass(frame):
    """``frame`` rebuilt with OpenSees's mass conventions (module docstring)."""
    sp_ = frame.spec
    sections = [
        dataclasses.replace(s, torsional_mass="J", rotary_inertia=s.Asy is not None or s.Asz is not None)
        for s in sp_.sections
    ]
    supports = {int(i): tuple(bool(v) for v in m) for i, m in enumerate(sp_.held) if m.any()}
    return build_frame(
        sp_.nodes,
        sp_.elements,
        sections,
        supports,
        section_index=sp_.section_index,
        track=sp_.track,
        rail_height=sp_.rail_height,
    )


def _mac(a, b) -> float:
    return float((a @ b) ** 2 / ((a @ a) * (b @ b)))


@pytest.mark.parametrize("which", ["tied arch", "box girder"])
def test_frames_exported_to_opensees_have_railvbi_frequencies_and_modes(which, tmp_path):
    """The default tied arch (2519 DOFs: EB deck, hangers and arms, Timoshenko ribs and bracing) and
    a three-span box girder (30, 40, 35 m: no two modes alike), with OpenSees's mass conventions,
    written by ``railvbi bridge export --format opensees`` and run in OpenSees (its default
    eigensolver, ARPACK on a banded system; -fullGenLapack took 368 s on the arch and agreed as
    closely): the 20 lowest frequencies equal railvbi's within 1e-8 relative and every mode's MAC
    with railvbi's is at least 0.999."""
    frame = _opensees_mass(
        arch_bridge() if which == "tied arch" else box_girder([30.0, 40.0, 35.0], hsr_box_girder(), 24)
    )
    assert opensees_mismatches(frame) == []
    text, warnings = opensees_script(frame, which)
    assert warnings == []
    script = tmp_path / "bridge.py"
    script.write_text(text)
    ref = opensees_modes(script, 20, tmp_path, solver="-genBandArpack")
    w2, Phi = lowest_modes(frame.M, frame.K, 20)
    f_os = np.sqrt(np.array(ref["eigenvalues"])) / (2 * np.pi)
    f = np.sqrt(w2) / (2 * np.pi)
    np.testing.assert_allclose(f, f_os, rtol=1e-8)
    U = frame.expand(Phi)  # (n_nodes, 6, 20)
    for j in range(20):
        ours = U[:, :, j].ravel()
        theirs = np.concatenate([ref["vectors"][str(i + 1)][j] for i in range(frame.n_nodes)])
        assert _mac(ours, theirs) >= 0.999, (j, _mac(ours, theirs))


def _girder_scenario(bridge: dict, vehicles=None) -> dict:
    return {
        "run": {"dt": 0.002, "speed": 55.0},
        "bridge": {"rail_height": 1.6, **bridge},
        "vehicles": vehicles or [{"kind": "moving_force", "load": 1.7e5}],
        "output": {"monitors": [15.0, 30.0, 42.5]},
    }


def _write_matrices(ref: dict, npz, folder):
    """OpenSees's K (as .mtx) and M (as .npz), its DOF map and coordinates, in ``folder``."""
    with np.load(npz) as z:
        K, M = z["K"], z["M"]
    scipy.io.mmwrite(str(folder / "K.mtx"), sp.coo_matrix(K), precision=17)
    sp.save_npz(str(folder / "M.npz"), sp.csr_matrix(M))
    rows = {}
    for tag, eqs in ref["equations"].items():
        for k, e in enumerate(eqs):
            if e >= 0:
                rows[e] = (int(tag), "u v w rx ry rz".split()[k])
    assert sorted(rows) == list(range(K.shape[0]))
    (folder / "dofs.csv").write_text(
        "node,dof\n" + "".join(f"{rows[e][0]},{rows[e][1]}\n" for e in range(K.shape[0]))
    )
    (folder / "nodes.csv").write_text(
        "node,x,y,z\n"
        + "".join(f"{t},{c[0]!r},{c[1]!r},{c[2]!r}\n" for t, c in ref["coordinates"].items())
    )
    return rows, M


def _write_modes(ref: dict, rows: dict, M: np.ndarray, folder, n: int):
    """OpenSees's modes as railvbi's modal files: frequencies with the modal masses
    phi^T M phi of OpenSees's own eigenvectors (as OpenSees scales them), shapes at the track."""
    size = M.shape[0]
    names = "u v w rx ry rz".split()
    lines = ["mode,frequency_hz,modal_mass"]
    shapes = ["mode,node," + ",".join(names)]
    for j in range(n):
        phi = np.array(
            [ref["vectors"][str(rows[e][0])][j][names.index(rows[e][1])] for e in range(size)]
        )
        f = np.sqrt(ref["eigenvalues"][j]) / (2 * np.pi)
        lines.append(f"{j + 1},{float(f)!r},{float(phi @ M @ phi)!r}")
        for t in TRACK:
            shapes.append(f"{j + 1},{t}," + ",".join(repr(v) for v in ref["vectors"][str(t)][j]))
    (folder / "modes.csv").write_text("\n".join(lines) + "\n")
    (folder / "shapes.csv").write_text("\n".join(shapes) + "\n")


@pytest.fixture(scope="module")
def girder(tmp_path_factory):
    """The native OpenSees girder (tests/reference/opensees_girder.py) and OpenSees's own 20
    lowest modes (-fullGenLapack), K and M, written as railvbi's matrix and modal files."""
    folder = tmp_path_factory.mktemp("girder")
    script = folder / "girder.py"
    script.write_text(GIRDER)
    ref = opensees_modes(script, 20, folder, matrices=folder / "km.npz")
    rows, M = _write_matrices(ref, folder / "km.npz", folder)
    _write_modes(ref, rows, M, folder, 20)
    return folder, ref


def test_opensees_girder_imported_by_script_and_matrices_has_opensees_frequencies(girder):
    """A two-span girder on elastomeric bearings on a pier, written natively in OpenSees (nodal
    masses, rigid links, zeroLength bearings in turned axes, a skewed girder orientation, a
    Timoshenko pier with a skewed orientation, a lumped-mass cap beam) imported as
    kind = "opensees" (method "model": rebuilt as a railvbi frame; "matrices": K and M from
    OpenSees) and as kind = "matrices" (OpenSees's printA written to .mtx / .npz files): the 20
    lowest frequencies equal OpenSees's (-fullGenLapack) within 1e-8 relative."""
    folder, ref = girder
    f_os = np.sqrt(np.array(ref["eigenvalues"])) / (2 * np.pi)
    bridges = {
        "script": {"kind": "opensees", "script": "girder.py", "track": TRACK},
        "script-matrices": {
            "kind": "opensees",
            "script": "girder.py",
            "track": TRACK,
            "method": "matrices",
        },
        "matrices": {
            "kind": "matrices",
            "stiffness": "K.mtx",
            "mass": "M.npz",
            "dofs": "dofs.csv",
            "nodes": "nodes.csv",
            "track": TRACK,
        },
    }
    for name, bridge in bridges.items():
        sc = railvbi.load_scenario(_girder_scenario(bridge), base_dir=folder)
        report = railvbi.modes(sc, count=20)
        f = np.array(report["bridge"]["frequencies_hz"])
        np.testing.assert_allclose(f, f_os, rtol=1e-8, err_msg=name)
        assert report["bridge"]["track"]["nodes"] == TRACK


def test_opensees_girder_imported_by_modes_runs_as_the_script_and_matrix_imports(girder):
    """The same girder imported by modes (OpenSees's 12 lowest modes at the track nodes, with
    their modal masses) and by script and matrices reduced to the same 12 modes, 2% modal
    damping: a moving-force run and a car2d interaction run (ICE3, three coaches) give the same
    histories within 1e-8 relative (every column against its own maximum)."""
    folder, _ = girder
    damping = {"kind": "modal", "ratio": 0.02}
    bridges = {
        "script": {"kind": "opensees", "script": "girder.py", "track": TRACK},
        "matrices": {
            "kind": "matrices",
            "stiffness": "K.mtx",
            "mass": "M.npz",
            "dofs": "dofs.csv",
            "nodes": "nodes.csv",
            "track": TRACK,
        },
        "modes": {
            "kind": "modes",
            "modes": "modes.csv",
            "shapes": "shapes.csv",
            "nodes": "nodes.csv",
            "track": TRACK,
        },
    }
    trains = {
        "moving forces": [{"kind": "moving_force", "load": 1.7e5, "repeat": 4, "spacing": 17.4}],
        "car2d": [{"kind": "car2d", "preset": "ice3", "repeat": 3, "spacing": 25.0}],
    }
    for train_name, vehicles in trains.items():
        results = {}
        for name, bridge in bridges.items():
            table = {**bridge, "modal_modes": N_MODES, "damping": damping}
            sc = railvbi.load_scenario(_girder_scenario(table, vehicles), base_dir=folder)
            results[name] = railvbi.run(sc)
        base = results["script"]
        for name in ("matrices", "modes"):
            other = results[name]
            assert other.columns == base.columns
            for col in base.columns:
                scale = np.abs(base[col]).max()
                if scale == 0.0:
                    continue
                err = np.abs(other[col] - base[col]).max() / scale
                assert err <= 1e-8, (train_name, name, col, err)


@pytest.mark.parametrize("which", ["tied arch", "box girder", "opensees girder"])
def test_bridges_exported_as_toml_give_the_same_modes_bit_for_bit(which, tmp_path, girder):
    """Generated (arch, box girder) and rebuilt (the OpenSees girder: links, rigid links, nodal
    masses, orientations) bridges written by ``railvbi bridge export --format toml`` and loaded
    again: the same K and M and the same 20 lowest modes, bit for bit."""
    if which == "tied arch":
        bridge = {"kind": "frame3d", "generator": "arch", "damping_ratio": 0.02}
        base = tmp_path
    elif which == "box girder":
        bridge = {
            "kind": "frame3d",
            "generator": "box_girder",
            "spans": [25.0, 25.0],
            "torsional_mass": "J",
        }
        base = tmp_path
    else:
        base = girder[0]
        bridge = {"kind": "opensees", "script": "girder.py", "track": TRACK}
    sc = railvbi.load_scenario(_girder_scenario(bridge), base_dir=base)
    out = tmp_path / "exported.toml"
    assert railvbi.export_bridge(sc, out, "toml") == []
    again = railvbi.load_scenario(out)
    assert again.bridge["generator"] == "explicit"
    a, b = sc.build_bridge(), again.build_bridge()
    assert (a.K != b.K).nnz == 0 and (a.M != b.M).nnz == 0  # exact: the same inputs, the same sums
    wa, pa = lowest_modes(a.M, a.K, 20)
    wb, pb = lowest_modes(b.M, b.K, 20)
    assert np.array_equal(wa, wb) and np.array_equal(pa, pb)  # exact: bit for bit is the claim


def test_matrices_export_reads_back_with_the_same_frequencies(tmp_path):
    """``--format matrices`` of the tied arch (MatrixMarket with 17 digits, DOF map, nodes) read
    back as kind = "matrices": K and M equal to round-off (made exactly symmetric on reading),
    the 20 lowest frequencies within 1e-8 and the rail rows equal."""
    sc = railvbi.load_scenario(_girder_scenario({"kind": "frame3d", "generator": "arch"}))
    out = tmp_path / "arch"
    railvbi.export_bridge(sc, out, "matrices")
    assert sorted(p.name for p in out.iterdir()) == [
        "K.mtx",
        "M.mtx",
        "dofs.csv",
        "nodes.csv",
        "scenario.toml",
    ]
    again = railvbi.load_scenario(out / "scenario.toml")
    a, b = sc.build_bridge(), again.build_bridge()
    assert abs(a.K - b.K).max() <= 1e-15 * abs(a.K).max()
    assert abs(a.M - b.M).max() <= 1e-15 * abs(a.M).max()
    fa = np.sqrt(lowest_modes(a.M, a.K, 20)[0])
    fb = np.sqrt(lowest_modes(b.M, b.K, 20)[0])
    np.testing.assert_allclose(fb, fa, rtol=1e-8)
    x = np.linspace(-1.0, 151.0, 77)
    for d in "xyz":
        ra, rb = a.rail_interpolation(x, 0.75, 2.5, d), b.rail_interpolation(x, 0.75, 2.5, d)
        u = np.random.default_rng(0).normal(size=a.n_dof)
        np.testing.assert_allclose(
            (rb[1] * u[rb[0]]).sum(1), (ra[1] * u[ra[0]]).sum(1), rtol=1e-10, atol=1e-14
        )


def test_modes_json_of_an_imported_bridge_gives_the_shapes_at_the_track_nodes(girder):
    """``railvbi modes --json`` of the modal import lists the track nodes and, per mode, the
    shapes there: mass-normalised, i.e. OpenSees's eigenvectors divided by sqrt(modal mass)."""
    folder, ref = girder
    bridge = {
        "kind": "modes",
        "modes": "modes.csv",
        "shapes": "shapes.csv",
        "nodes": "nodes.csv",
        "track": TRACK,
    }
    report = railvbi.modes(railvbi.load_scenario(_girder_scenario(bridge), base_dir=folder), count=3)
    track = report["bridge"]["track"]
    assert track["nodes"] == TRACK and track["s_m"][-1] == pytest.approx(60.0)
    lines = (folder / "modes.csv").read_text().splitlines()[1:]
    mass = [float(line.split(",")[2]) for line in lines]
    for j in range(3):
        w = np.array(track["shapes"][j]["w"])
        theirs = np.array([ref["vectors"][str(t)][j][2] for t in TRACK]) / np.sqrt(mass[j])
        np.testing.assert_allclose(w, theirs, rtol=1e-10, atol=1e-15 * np.abs(theirs).max())
    json.dumps(report)  # it is JSON
