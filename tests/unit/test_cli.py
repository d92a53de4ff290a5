"""The command line: --set overrides, modes, column names, and the progress bar."""

import io
import json

import pytest
from conftest import SCENARIOS

from railvbi.analysis.progress import Progress
from railvbi.cli import main
from railvbi.scenario.load import load_scenario, parse_override

YY = str(SCENARIOS / "yang-yau-sprung-mass.toml")
TRAIN = str(SCENARIOS / "ice3-train-two-span-psd.toml")


@pytest.mark.parametrize(
    "text,expected",
    [
        ("run.speed=80", (["run", "speed"], 80)),
        ("run.solver=coupled", (["run", "solver"], "coupled")),
        ('run.solver="iterative"', (["run", "solver"], "iterative")),
        ("bridge.spans=[10.0, 12.5]", (["bridge", "spans"], [10.0, 12.5])),
        ("vehicles[0].mass=6000.0", (["vehicles", "0", "mass"], 6000.0)),
    ],
)
def test_parse_override(text, expected):
    """KEY=VALUE parses the value as TOML; bare words are strings; [i] indexes arrays."""
    assert parse_override(text) == expected


def test_set_overrides_change_the_run(tmp_path):
    """--set run.speed and vehicles.0.mass reach the model; summary shows the new speed."""
    sc = load_scenario(YY, ["run.speed=20.0", "vehicles.0.mass=6000.0", "run.duration=0.1"])
    assert sc.run["speed"] == 20.0 and sc.vehicles[0]["mass"] == 6000.0
    out = tmp_path / "o"
    assert (
        main(["run", YY, "--out", str(out), "--set", "run.speed=20.0", "--set", "run.duration=0.1"]) == 0
    )
    s = json.loads((out / "summary.json").read_text())
    assert s["speed"] == 20.0 and s["steps"] == 100


def test_solver_option_overrides_the_scenario(tmp_path):
    """--solver coupled is recorded in summary.json."""
    out = tmp_path / "o"
    assert main(["run", YY, "--out", str(out), "--solver", "coupled", "--set", "run.duration=0.05"]) == 0
    assert json.loads((out / "summary.json").read_text())["solver"] == "coupled"


def test_modes_json_lists_bridge_and_vehicle_frequencies(capsys):
    """`railvbi modes --json`: bridge f1 = 4.778 Hz, sprung mass sqrt(k/m)/(2 pi) with the wheel held."""
    assert main(["modes", YY, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["bridge"]["frequencies_hz"][0] == pytest.approx(4.778, rel=1e-3)
    (veh,) = report["vehicles"]
    assert veh["modes"][0]["frequency_hz"] == pytest.approx(
        (1.595e6 / 5750) ** 0.5 / 6.283185307, rel=1e-9
    )


def test_modes_text_output(capsys):
    """The text table names the bridge modes and each vehicle's dominant DOF, identical vehicles
    once (the four ICE3 cars: one group)."""
    assert main(["modes", TRAIN]) == 0
    out = capsys.readouterr().out
    assert "mode  1" in out and "body.pitch" in out
    assert "vehicle0-3 (4 identical vehicles) (car2d)" in out and out.count("body.pitch") == 1


def test_trailer_car2d_frequencies_match_published(tmp_path, capsys):
    """2D trailer car, wheelsets held (docs/parameters.md §1.3): 0.753 / 0.835 / 6.00 / 7.10 Hz
    within 1%."""
    path = tmp_path / "t.toml"
    path.write_text(
        "[run]\ndt = 0.001\nspeed = 50.0\n[bridge]\nspans = [30.0]\nEI = 1e11\n"
        'mass = 12000.0\n[[vehicles]]\nkind = "car2d"\npreset = "trailer"\n'
    )
    assert main(["modes", str(path), "--json"]) == 0
    modes = json.loads(capsys.readouterr().out)["vehicles"][0]["modes"]
    by_dof = {}
    for m in modes:
        by_dof.setdefault(m["dominant_dof"].replace("2.", "1."), m["frequency_hz"])
    for dof, ref in [
        ("body.z", 0.753),
        ("body.pitch", 0.835),
        ("bogie1.z", 6.00),
        ("bogie1.pitch", 7.10),
    ]:
        assert by_dof[dof] == pytest.approx(ref, rel=1e-2), dof


def test_progress_bar_only_on_a_terminal():
    """Progress writes nothing to a non-terminal stream and a bar to a terminal one."""

    class Tty(io.StringIO):
        def isatty(self):
            return True

    quiet, tty = io.StringIO(), Tty()
    for stream in (quiet, tty):
        p = Progress("x", stream)
        for i in range(1, 11):
            p(i, 10)
    assert quiet.getvalue() == ""
    assert "100.0%" in tty.getvalue() and "step 10/10" in tty.getvalue()
