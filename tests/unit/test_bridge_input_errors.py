"""Bad bridges from other programs: one line, exit status 2, the key or file named (the command
line and the Python API alike)."""

import shutil
import textwrap

import numpy as np
import pytest
import scipy.io
import scipy.sparse as sp

import railvbi
from railvbi.cli import main
from railvbi.scenario import opensees

HEAD = """
[run]
dt = 0.005
speed = 40.0
duration = 0.02

[[vehicles]]
kind = "moving_force"
load = 1.0e5

"""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A two-span box girder written as matrices (K.mtx, M.mtx, dofs.csv, nodes.csv) and as
    modes (modes.csv, shapes.csv): the good inputs the cases below spoil."""
    folder = tmp_path_factory.mktemp("bridge")
    sc = railvbi.load_scenario(
        {
            "run": {"dt": 0.005, "speed": 40.0},
            "bridge": {
                "kind": "frame3d",
                "generator": "box_girder",
                "spans": [20.0, 20.0],
                "elements_per_span": 8,
            },
            "vehicles": [{"kind": "moving_force", "load": 1.0e5}],
        }
    )
    railvbi.export_bridge(sc, folder / "m", "matrices")
    report = railvbi.modes(sc, count=4)
    track = report["bridge"]["track"]
    with (folder / "m" / "modes.csv").open("w") as f:
        f.write("mode,frequency_hz\n")
        for j, fr in enumerate(report["bridge"]["frequencies_hz"]):
            f.write(f"{j + 1},{fr!r}\n")
    names = "u v w rx ry rz".split()
    with (folder / "m" / "shapes.csv").open("w") as f:
        f.write("mode,node," + ",".join(names) + "\n")
        for j, shape in enumerate(track["shapes"]):
            for i, node in enumerate(track["nodes"]):
                f.write(f"{j + 1},{node}," + ",".join(repr(shape[c][i]) for c in names) + "\n")
    return folder / "m", track["nodes"]


def _matrices_table(track, **over) -> str:
    table = {
        "kind": '"matrices"',
        "stiffness": '"K.mtx"',
        "mass": '"M.mtx"',
        "dofs": '"dofs.csv"',
        "nodes": '"nodes.csv"',
        "track": str(track),
    }
    table.update(over)
    return "[bridge]\n" + "".join(f"{k} = {v}\n" for k, v in table.items())


def _modes_table(track) -> str:
    return (
        '[bridge]\nkind = "modes"\nmodes = "modes.csv"\nshapes = "shapes.csv"\nnodes = "nodes.csv"\n'
        f"track = {track}\n"
    )


def _run(tmp, text: str, capsys, command="modes") -> tuple[int, str]:
    path = tmp / "scenario.toml"
    path.write_text(HEAD + text)
    rc = main([command, str(path)])
    err = capsys.readouterr().err.strip()
    return rc, err


def _case(files, tmp_path, name):
    folder = tmp_path / name
    shutil.copytree(files[0], folder)
    return folder


def _expect(rc, err, *words):
    assert rc == 2, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("railvbi: error: ") and "Traceback" not in err
    for w in words:
        assert w in err, err


def test_the_good_inputs_load(files, tmp_path, capsys):
    """The inputs the cases spoil are good: both routes load and list the girder's modes."""
    folder, track = files
    rc, _ = _run(folder, _matrices_table(track), capsys)
    assert rc == 0
    rc, _ = _run(
        folder,
        _modes_table(track),
        capsys,
    )
    assert rc == 0


def test_a_stiffness_that_is_not_symmetric_is_refused(files, tmp_path, capsys):
    """K with one entry off its mirror by 1%: the file and the entry are named."""
    folder = _case(files, tmp_path, "asym")
    K = scipy.io.mmread(str(folder / "K.mtx")).tocsr()
    i, j = K.nonzero()
    k = int(np.flatnonzero(i != j)[0])
    K[i[k], j[k]] *= 1.01
    scipy.io.mmwrite(str(folder / "K.mtx"), K, precision=17)
    rc, err = _run(folder, _matrices_table(files[1]), capsys)
    _expect(rc, err, "bridge.stiffness", "K.mtx", "not symmetric", f"entry ({i[k]}, {j[k]})")


def test_a_singular_stiffness_is_refused(files, tmp_path, capsys):
    """K of the girder without its supports' rows held (an all-free girder: a mechanism), and K
    with a row of zeros: both named as singular."""
    folder = _case(files, tmp_path, "singular")
    K = scipy.io.mmread(str(folder / "K.mtx")).tocsr().tolil()
    K[3, :] = 0.0
    K[:, 3] = 0.0
    scipy.io.mmwrite(str(folder / "K.mtx"), sp.csr_matrix(K), precision=17)
    rc, err = _run(folder, _matrices_table(files[1]), capsys)
    _expect(rc, err, "bridge.stiffness", "singular", "(row 3)")
    # a mechanism: a free-floating beam (every DOF free, no support)
    n = 4
    nodes = "node,x,y,z\n" + "".join(f"{i},{5.0 * i},0.0,0.0\n" for i in range(n))
    (folder / "nodes.csv").write_text(nodes)
    from railvbi.bridge.frame3d import Section, build_frame

    sec = Section(E=3e10, G=1.2e10, rho=2500.0, A=5.0, Iy=4.0, Iz=20.0, J=6.0)
    free = build_frame(
        np.c_[5.0 * np.arange(n), np.zeros(n), np.zeros(n)],
        np.c_[np.arange(3), np.arange(1, 4)],
        sec,
        {},
    )
    scipy.io.mmwrite(str(folder / "K.mtx"), free.K, precision=17)
    scipy.io.mmwrite(str(folder / "M.mtx"), free.M, precision=17)
    (folder / "dofs.csv").write_text(
        "node,dof\n" + "".join(f"{i},{d}\n" for i in range(n) for d in "u v w rx ry rz".split())
    )
    rc, err = _run(folder, _matrices_table([0, 1, 2, 3]), capsys)
    _expect(rc, err, "bridge.stiffness", "K is singular", "rigid body")


def test_zero_mass_under_a_track_node_is_refused(files, tmp_path, capsys):
    """M with the vertical mass of a track node removed: the node and the DOF are named."""
    folder = _case(files, tmp_path, "massless")
    M = scipy.io.mmread(str(folder / "M.mtx")).tocsr().tolil()
    lines = (folder / "dofs.csv").read_text().splitlines()[1:]
    row = next(int(r.split(",")[0]) for r in lines if r.endswith(",3,w"))
    M[row, :] = 0.0
    M[:, row] = 0.0
    scipy.io.mmwrite(str(folder / "M.mtx"), sp.csr_matrix(M), precision=17)
    rc, err = _run(folder, _matrices_table(files[1]), capsys)
    _expect(rc, err, "bridge.track", "DOF w of track node 3 has no mass")


@pytest.mark.parametrize(
    ("track", "words"),
    [
        ("[0, 1, 99]", ("bridge.track[2]", "node 99 does not exist")),
        ("[0, 1, 3]", ("bridge.track", "nodes 1 and 3 are not joined")),
        ("[0, 1, 1]", ("bridge.track", "repeats a node")),
        ("[0]", ("bridge.track", "at least two")),
    ],
)
def test_track_nodes_that_do_not_exist_or_are_not_a_chain_are_refused(
    files, tmp_path, capsys, track, words
):
    """A track node not in the nodes file, two track nodes no stiffness joins, a repeated node,
    a single node."""
    rc, err = _run(files[0], _matrices_table(track), capsys)
    _expect(rc, err, *words)


@pytest.mark.parametrize("spoil", ["short", "duplicate", "unknown-dof", "no-node"])
def test_a_dof_map_that_does_not_match_the_matrices_is_refused(files, tmp_path, capsys, spoil):
    """The DOF map one row short, a DOF listed twice, an unknown DOF name, a node without
    coordinates: the file is named."""
    folder = _case(files, tmp_path, spoil)
    lines = (folder / "dofs.csv").read_text().splitlines()
    if spoil == "short":
        lines = lines[:-1]
        words = ("names", "the matrices have")
    elif spoil == "duplicate":
        lines[2] = lines[1].split(",")[0] + "," + ",".join(lines[1].split(",")[1:])
        lines[2] = "1," + ",".join(lines[1].split(",")[1:])
        words = ("are both DOF",)
    elif spoil == "unknown-dof":
        lines[1] = lines[1].rsplit(",", 1)[0] + ",theta"
        words = ("unknown DOF 'theta'",)
    else:
        lines[1] = "0,777," + lines[1].split(",")[2]
        words = ("node 777 has no coordinates",)
    (folder / "dofs.csv").write_text("\n".join(lines) + "\n")
    rc, err = _run(folder, _matrices_table(files[1]), capsys)
    _expect(rc, err, "bridge.dofs", "dofs.csv", *words)


@pytest.mark.parametrize(
    ("file", "drop", "key"),
    [
        ("shapes.csv", "w", "bridge.shapes"),
        ("modes.csv", "frequency_hz", "bridge.modes"),
        ("shapes.csv", "rz", "bridge.shapes"),
    ],
)
def test_a_modal_file_with_missing_columns_is_refused(files, tmp_path, capsys, file, drop, key):
    """Shapes without the vertical w, modes without their frequencies, shapes with ry but no rz:
    the file and the column are named."""
    folder = _case(files, tmp_path, f"cols-{drop}")
    lines = (folder / file).read_text().splitlines()
    header = lines[0].split(",")
    k = header.index(drop)
    (folder / file).write_text(
        "\n".join(",".join(v for i, v in enumerate(ln.split(",")) if i != k) for ln in lines) + "\n"
    )
    table = _modes_table(files[1])
    rc, err = _run(folder, table, capsys)
    _expect(rc, err, key, file, f"missing column {drop!r}")


def test_car3d_on_modes_without_lateral_and_torsion_is_refused(files, tmp_path, capsys):
    """car3d needs the lateral and torsional shapes: modes with w only are refused naming v."""
    folder = _case(files, tmp_path, "w-only")
    lines = (folder / "shapes.csv").read_text().splitlines()
    (folder / "shapes.csv").write_text(
        "\n".join(",".join(ln.split(",")[:2] + [ln.split(",")[4]]) for ln in lines) + "\n"
    )
    table = _modes_table(files[1])
    path = folder / "scenario.toml"
    path.write_text(
        HEAD.replace('kind = "moving_force"\nload = 1.0e5', 'kind = "car3d"\npreset = "trailer"') + table
    )
    rc = main(["modes", str(path)])
    _expect(rc, capsys.readouterr().err.strip(), "bridge.shapes", "missing column 'v'", "car3d")


def test_missing_openseespy_names_the_extra(tmp_path, capsys, monkeypatch):
    """kind = "opensees" where openseespy is not installed: the extra to install is named."""
    (tmp_path / "bridge.py").write_text("import openseespy.opensees as ops\n")
    monkeypatch.setattr(opensees, "have_openseespy", lambda: False)
    rc, err = _run(
        tmp_path, '[bridge]\nkind = "opensees"\nscript = "bridge.py"\ntrack = [1, 2]\n', capsys
    )
    _expect(rc, err, "bridge.kind", "openseespy", "pip install 'railvbi[opensees]'")


SCRIPT = """
import openseespy.opensees as ops
ops.wipe()
ops.model("basic", "-ndm", 3, "-ndf", 6)
for i in range(5):
    ops.node(i + 1, 5.0 * i, 0.0, 0.0)
ops.fix(1, 1, 1, 1, 1, 0, 0)
ops.fix(5, 0, 1, 1, 1, 0, 0)
ops.geomTransf("Linear", 1, 0.0, 0.0, 1.0)
for i in range(4):
    ops.element("elasticBeamColumn", i + 1, i + 1, i + 2, 5.0, 3e10, 1.2e10, 6.0, 4.0, 20.0, 1,
                "-mass", 12000.0, "-cMass")
"""


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        ("x = 1 / 0\n", ("bridge.script", "failed (line 13)", "ZeroDivisionError: division by zero")),
        (
            "ops.node(6, 1.0)\n",
            ("bridge.script", "failed (line 13)", "OpenSeesError", "insufficient number of arguments"),
        ),
        (
            'ops.section("Elastic", 1, 3e10, 5.0, 20.0, 4.0, 1.2e10, 6.0)\n'
            'ops.beamIntegration("Lobatto", 1, 1, 3)\nops.element("forceBeamColumn", 9, 1, 3, 1, 1)\n',
            (
                "bridge.script",
                "element 9 (ForceBeamColumn3d) cannot be expressed",
                'method = "matrices"',
            ),
        ),
        (
            'ops.uniaxialMaterial("Steel01", 7, 1e6, 1e8, 0.01)\nops.node(9, 0.0, 0.0, 0.0)\n'
            'ops.fix(9, 1, 1, 1, 1, 1, 1)\nops.element("zeroLength", 20, 9, 1, "-mat", 7, "-dir", 6)\n',
            ("bridge.script", "element 20 (ZeroLength) uses uniaxialMaterial 7 (Steel01)"),
        ),
        (
            'ops.uniaxialMaterial("Elastic", 1, 1e6)\n'
            'ops.element("twoNodeLink", 21, 1, 3, "-mat", 1, "-dir", 1)\n',
            ("bridge.script", "element 21 (TwoNodeLink) cannot be expressed"),
        ),
    ],
)
def test_an_opensees_script_that_fails_or_builds_what_cannot_be_expressed_is_refused(
    tmp_path, capsys, extra, words
):
    """A script that raises (its error and line shown), an OpenSees command that fails, an
    element or material railvbi cannot rebuild (named, with the way out: method = "matrices")."""
    (tmp_path / "bridge.py").write_text(textwrap.dedent(SCRIPT) + extra)
    rc, err = _run(
        tmp_path, '[bridge]\nkind = "opensees"\nscript = "bridge.py"\ntrack = [1, 2, 3, 4, 5]\n', capsys
    )
    _expect(rc, err, *words)


def test_an_opensees_track_off_the_model_or_not_a_chain_is_refused(tmp_path, capsys):
    """Track tags that are no node of the script's model, or not joined by an element."""
    (tmp_path / "bridge.py").write_text(textwrap.dedent(SCRIPT))
    rc, err = _run(
        tmp_path, '[bridge]\nkind = "opensees"\nscript = "bridge.py"\ntrack = [1, 2, 9]\n', capsys
    )
    _expect(rc, err, "bridge.track[2]", "node 9 does not exist", "bridge.py")
    rc, err = _run(
        tmp_path, '[bridge]\nkind = "opensees"\nscript = "bridge.py"\ntrack = [1, 3, 4]\n', capsys
    )
    _expect(rc, err, "bridge.track[1]", "nodes 1 and 3 are not joined")


def test_the_opensees_routes_load_the_good_script(tmp_path, capsys):
    """The script the cases spoil is good: both methods give its modes; the export refuses a
    bridge without elements as a table (matrices), naming the format to use."""
    (tmp_path / "bridge.py").write_text(textwrap.dedent(SCRIPT))
    for method in ("model", "matrices"):
        rc, _ = _run(
            tmp_path,
            f'[bridge]\nkind = "opensees"\nscript = "bridge.py"\nmethod = "{method}"\n'
            "track = [1, 2, 3, 4, 5]\n",
            capsys,
        )
        assert rc == 0
    path = tmp_path / "scenario.toml"
    rc = main(["bridge", "export", str(path), str(tmp_path / "out.toml")])
    _expect(rc, capsys.readouterr().err.strip(), "bridge:", "no frame elements", "--format matrices")
