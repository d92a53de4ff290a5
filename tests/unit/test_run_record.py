"""A complete record of a run (issue 7 item 7, in part): the effective scenario (after ``--set``)
written beside the results as TOML that loads back to the same digest, the overrides in
summary.json, and no stale file of an earlier run left in the folder - still atomically."""

from __future__ import annotations

import json
import math
import random
import tomllib

import pytest
from conftest import SCENARIOS

from railvbi.cli import main
from railvbi.scenario.load import load_scenario
from railvbi.scenario.toml_text import dumps

YANG = SCENARIOS / "yang-yau-sprung-mass.toml"
PLOTS = ("deck.png", "contact_forces.png", "carbody.png", "wheels.png", "contact.png")  # railvbi plot
SETS = ["run.duration=0.05", "vehicles.0.mass=6000", 'run.solver="coupled"']


def run(tmp_path, out, *extra) -> int:
    argv = ["run", str(YANG), "--out", str(out), *sum((["--set", s] for s in SETS), []), *extra]
    return main(argv)


def test_effective_scenario_and_overrides_are_recorded(tmp_path):
    """scenario.toml holds the scenario after --set: it parses to the same data and loads to the
    digest in summary.json; summary.json lists the --set overrides in order."""
    out = tmp_path / "o"
    assert run(tmp_path, out) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["overrides"] == SETS
    recorded = out / "scenario.toml"
    sc = load_scenario(YANG, SETS)
    assert tomllib.loads(recorded.read_text()) == sc.raw
    back = load_scenario(recorded)
    assert back.digest() == summary["scenario_sha256"] == sc.digest()
    assert back.raw["vehicles"][0]["mass"] == 6000 and back.run["solver"] == "coupled"


@pytest.mark.parametrize("name", sorted(p.name for p in SCENARIOS.glob("*.toml")))
def test_every_example_round_trips_through_the_toml_writer(name):
    """dumps() of each example scenario parses back to the same data (hence the same digest)."""
    raw = tomllib.loads((SCENARIOS / name).read_text())
    assert tomllib.loads(dumps(raw)) == raw


def test_toml_writer_round_trips_random_documents():
    """A seeded random sample of nested tables, arrays of tables, strings with escapes and
    control characters, 64-bit integers, floats (inf, nan, subnormals) reads back identically."""
    rng = random.Random(7)
    keys = ["a", "b.c", "x y", "", "ü", "1", "\n", "k-_", '"', "a\\b"]

    def value(depth=0):
        kind = rng.randrange(9 if depth < 3 else 5)
        if kind == 0:
            return rng.random() * 10 ** rng.randint(-300, 300)
        if kind == 1:
            return rng.randint(-(2**63), 2**63 - 1)
        if kind == 2:
            chars = [0x41, 0x22, 0x5C, 0x0A, 0x01, 0x7F, 0xE9, 0x1F600]
            return "".join(chr(rng.choice(chars)) for _ in range(rng.randrange(6)))
        if kind == 3:
            return rng.random() < 0.5
        if kind == 4:
            return rng.choice([math.inf, -math.inf, -0.0, 5e-324, math.nan])
        if kind == 5:
            return [value(depth + 1) for _ in range(rng.randrange(4))]
        if kind == 8:
            return [{rng.choice(keys): value(depth + 1)} for _ in range(rng.randrange(1, 3))]
        return {rng.choice(keys): value(depth + 1) for _ in range(rng.randrange(4))}

    for _ in range(500):
        doc = {rng.choice(keys): value() for _ in range(rng.randrange(5))}
        back = tomllib.loads(dumps(doc))
        assert json.dumps(back, sort_keys=True) == json.dumps(doc, sort_keys=True)


def test_stale_files_of_an_earlier_run_are_removed_by_a_run_that_succeeds(tmp_path):
    """Old plots and an old run.mcap in the folder are removed when a new run succeeds; files
    railvbi did not write stay; no temporary folder is left."""
    out = tmp_path / "o"
    out.mkdir()
    for name in (*PLOTS, "run.mcap", "notes.txt", "histories.csv", "summary.json"):
        (out / name).write_text("old")
    assert run(tmp_path, out) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["histories.csv", "summary.json", "scenario.toml", "notes.txt"])
    assert (out / "notes.txt").read_text() == "old"
    assert (out / "histories.csv").read_text() != "old"


def test_a_failed_run_leaves_the_earlier_results_untouched(tmp_path):
    """A run that fails (bad input, exit 2; or refused: Newmark with a wheel mass, exit 2)
    removes nothing and writes nothing."""
    out = tmp_path / "o"
    assert run(tmp_path, out) == 0
    (out / "deck.png").write_text("plot of the first run")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["run", str(YANG), "--out", str(out), "--set", "run.dt=-1"]) == 2
    unstable = ["--set", "run.integrator=newmark", "--set", "vehicles.0.wheel_mass=1800.0"]
    assert main(["run", str(YANG), "--out", str(out), *unstable]) == 2
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_the_stale_file_list_holds_every_plot_railvbi_writes(tmp_path):
    """`railvbi plot` on a car3d run (which writes every kind of plot) writes only files that a
    later run knows to remove (results.PLOT_FILES)."""
    from railvbi.analysis import results

    raw = {
        "run": {"dt": 0.002, "speed": 50.0, "duration": 0.02},
        "bridge": {
            "kind": "frame3d",
            "generator": "box_girder",
            "spans": [20.0],
            "elements_per_span": 8,
        },
        "vehicles": [{"kind": "car3d", "preset": "trailer", "position": -1.0}],
    }
    path = tmp_path / "s.toml"
    path.write_text(dumps(raw))
    out = tmp_path / "o"
    assert main(["run", str(path), "--out", str(out)]) == 0
    before = {p.name for p in out.iterdir()}
    assert main(["plot", str(out)]) == 0
    plots = {p.name for p in out.iterdir()} - before
    assert plots and plots <= set(results.PLOT_FILES) and set(PLOTS) == set(results.PLOT_FILES)
