"""railvbi.scenario.load.at_speed: a validated scenario at another speed is what validating it in
full at that speed gives (a sweep validates each train's first analysis in full, the others
with at_speed: railvbi.sweeps.grid.analysis_scenario)."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from railvbi.scenario.load import at_speed, read_raw, validate
from railvbi.scenario.schema import ScenarioError
from railvbi.sweeps.grid import KMH, Analysis, Context, analysis_scenario

ROOT = Path(__file__).resolve().parents[2] / "scenarios"


def same(a, b, where="") -> None:
    """a == b through dicts, lists, tuples, dataclasses and numpy arrays (named where not)."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and np.array_equal(a, b), where
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


def full(raw: dict, path: Path, speed: float, exact: bool):
    r = copy.deepcopy(raw)
    r["run"]["speed"] = speed
    return validate(r, str(path), path.parent, exact_step=exact)


CASES = [  # (scenario, overrides, exact step)
    ("hslm-20m-simply-supported.toml", ["run.dt=auto", "train.preset=HSLM-A4"], True),
    ("hslm-20m-simply-supported.toml", ["run.dt=auto", "train.preset=HSLM-A4"], False),
    ("hslm-20m-simply-supported.toml", ["run.dt=0.002", "train.preset=HSLM-A10"], True),
    ("steel-composite-15m.toml", ["run.dt=auto"], False),
    ("yang-yau-sprung-mass.toml", [], False),
    ("ice3-train-two-span-psd.toml", [], False),
    ("arch-bridge-8-cars.toml", [], False),  # (creep contact: validated in full)
]


@pytest.mark.parametrize(("name", "overrides", "exact"), CASES)
def test_at_speed_is_validate_at_that_speed(name, overrides, exact):
    path = ROOT / name
    raw = read_raw(path, overrides)
    raw["run"].pop("duration", None)
    first = full(raw, path, 40.0, exact)
    for kmh in (120.0, 200.0, 277.0, 420.0):
        v = kmh * KMH
        same(at_speed(first, v, exact_step=exact), full(raw, path, v, exact), f"{name}@{kmh}")


def test_the_step_follows_the_speed_and_bad_speeds_are_refused():
    """Where the axle passing frequency governs the rule, the step changes with the speed; a
    speed the run table refuses is refused by at_speed with validate's message."""
    path = ROOT / "hslm-20m-simply-supported.toml"
    raw = read_raw(path, ["run.dt=auto"])
    first = full(raw, path, 20.0, True)
    rules = [at_speed(first, kmh * KMH, exact_step=True).run["dt_rule"] for kmh in (200, 700)]
    assert [r["governing"] for r in rules] == ["cut-off", "axle passing"], rules
    assert rules[1]["dt"] < rules[0]["dt"]
    with pytest.raises(ScenarioError) as got:
        at_speed(first, -5.0)
    with pytest.raises(ScenarioError) as want:
        full(raw, path, -5.0, False)
    assert str(got.value) == str(want.value)


def test_a_sweeps_analyses_validate_each_train_once_per_context(monkeypatch):
    """analysis_scenario validates in full the first analysis of each train with a context and
    gives the others through at_speed: the same scenarios as validating each in full."""
    import railvbi.sweeps.grid as grid

    path = ROOT / "hslm-20m-simply-supported.toml"
    raw = read_raw(path, ["run.dt=auto"])
    ctx = Context(raw, str(path), str(path.parent), None, (), 0.0, 0.0, {}, "fast")
    calls: list[str] = []
    real = grid._validated

    def counted(c, train, speed, exact):
        calls.append(train)
        return real(c, train, speed, exact)

    monkeypatch.setattr(grid, "_validated", counted)
    analyses = [Analysis(0, t, v) for t in ("HSLM-A1", "HSLM-A7") for v in (150.0, 230.0, 390.0)]
    got = [analysis_scenario(ctx, a) for a in analyses]
    assert calls == ["HSLM-A1", "HSLM-A7"]
    for a, sc in zip(analyses, got, strict=True):
        same(sc, real(ctx, a.train, a.speed_kmh * KMH, True), f"{a.train}@{a.speed_kmh}")
    # a new context (the next chunk a worker gets): validated in full again
    ctx2 = dataclasses.replace(ctx)
    analysis_scenario(ctx2, analyses[1])
    assert calls == ["HSLM-A1", "HSLM-A7", "HSLM-A1"]
