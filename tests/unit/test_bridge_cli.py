"""The bridge routes from the command line: export in the three formats, and runs, modes and
exports of the imported bridges they write."""

import json
import tomllib

import numpy as np
import pytest

import railvbi
from railvbi.cli import main

SCENARIO = """
[run]
dt = 0.004
speed = 50.0
duration = 0.2

[bridge]
kind = "frame3d"
generator = "box_girder"
spans = [20.0, 25.0]
elements_per_span = 8
damping_ratio = 0.02

[[vehicles]]
kind = "moving_force"
load = 1.5e5

[output]
monitors = [10.0, 30.0]
"""


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / "girder.toml"
    path.write_text(SCENARIO)
    return path


def test_bridge_export_writes_the_three_formats(scenario, tmp_path, capsys):
    """``railvbi bridge export`` (exit 0) writes a scenario with the explicit table, an OpenSeesPy
    script naming the track (with a warning on the torsional-mass convention, which the box
    girder does not follow), and a matrix folder with a scenario that reads it."""
    out = tmp_path / "out"
    out.mkdir()
    assert main(["bridge", "export", str(scenario), str(out / "table.toml")]) == 0
    table = tomllib.loads((out / "table.toml").read_text())["bridge"]
    assert (
        table["generator"] == "explicit" and len(table["nodes"]) == 17 and table["damping_ratio"] == 0.02
    )
    assert main(["bridge", "export", str(scenario), str(out / "girder.py"), "--format", "opensees"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and 'torsional_mass = "J"' in err
    text = (out / "girder.py").read_text()
    assert "TRACK = [" + ", ".join(str(i) for i in range(1, 18)) + "]" in text
    assert "elasticBeamColumn" in text and "-cMass" in text
    assert main(["bridge", "export", str(scenario), str(out / "m"), "--format", "matrices"]) == 0
    names = sorted(p.name for p in (out / "m").iterdir())
    assert names == ["C.mtx", "K.mtx", "M.mtx", "dofs.csv", "nodes.csv", "scenario.toml"]


def test_imported_bridges_run_and_list_their_modes_from_the_command_line(scenario, tmp_path, capsys):
    """The matrix folder of an export runs (``railvbi run``, exit 0, summary.json with the
    monitors' peaks, equal to the frame's run to 1e-9 of each peak) and lists its modes with the
    track (``railvbi modes --json``); its modes, written as modal files, run too."""
    out = tmp_path / "m"
    assert main(["bridge", "export", str(scenario), str(out), "--format", "matrices"]) == 0
    capsys.readouterr()
    assert main(["modes", str(out / "scenario.toml"), "--json", "--count", "4"]) == 0
    report = json.loads(capsys.readouterr().out)
    track = report["bridge"]["track"]
    assert track["nodes"] == list(range(17)) and len(track["shapes"]) == 4
    assert main(["run", str(out / "scenario.toml"), "--out", str(tmp_path / "run-m")]) == 0
    assert main(["run", str(scenario), "--out", str(tmp_path / "run-f")]) == 0
    a = json.loads((tmp_path / "run-f" / "summary.json").read_text())["max_abs"]
    b = json.loads((tmp_path / "run-m" / "summary.json").read_text())["max_abs"]
    for key, value in a.items():
        assert b[key] == pytest.approx(value, rel=1e-9, abs=1e-9 * max(a.values())), key
    # the modes as a modal file: frequencies from the JSON, shapes mass-normalised
    names = "u v w rx ry rz".split()
    (out / "modes.csv").write_text(
        "mode,frequency_hz\n"
        + "".join(f"{i + 1},{f!r}\n" for i, f in enumerate(report["bridge"]["frequencies_hz"]))
    )
    rows = [
        f"{j + 1},{node}," + ",".join(repr(s[c][i]) for c in names)
        for j, s in enumerate(track["shapes"])
        for i, node in enumerate(track["nodes"])
    ]
    (out / "shapes.csv").write_text("mode,node," + ",".join(names) + "\n" + "\n".join(rows) + "\n")
    modal = tmp_path / "modal.toml"
    modal.write_text(
        SCENARIO.split("[bridge]")[0]
        + '[bridge]\nkind = "modes"\nmodes = "m/modes.csv"\nshapes = "m/shapes.csv"\n'
        + 'nodes = "m/nodes.csv"\n'
        + f'track = {track["nodes"]}\n\n[[vehicles]]\nkind = "moving_force"\nload = 1.5e5\n'
    )
    assert main(["run", str(modal), "--out", str(tmp_path / "run-modes")]) == 0
    assert main(["bridge", "export", str(modal), str(tmp_path / "x.toml")]) == 2  # no elements


def test_the_python_api_exports_and_reads_back(tmp_path):
    """``railvbi.export_bridge`` from a dict scenario: the table's frame has the same first
    frequency as the generated one (exactly: the same assembly)."""
    sc = railvbi.load_scenario(
        {
            "run": {"dt": 0.004, "speed": 50.0},
            "bridge": {"kind": "frame3d", "generator": "arch", "n_panels": 10},
            "vehicles": [{"kind": "moving_force", "load": 1.0e5}],
        }
    )
    assert railvbi.export_bridge(sc, tmp_path / "arch.toml") == []
    f0 = railvbi.modes(sc, count=2)["bridge"]["frequencies_hz"]
    f1 = railvbi.modes(tmp_path / "arch.toml", count=2)["bridge"]["frequencies_hz"]
    assert np.array_equal(f0, f1)  # exact: the same K and M (bit for bit is the claim)
    with pytest.raises(railvbi.InputError, match="--format"):
        railvbi.export_bridge(sc, tmp_path / "x", "vtk")
