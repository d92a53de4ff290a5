"""Quieter output (issue 24 item 7) and the warnings a run keeps: one plausibility warning per
cause, the progress ETA from the rate since the first call, EN 1991-2 eq. 6.13's additional
damping with an interaction model warned of, and every warning of a run in summary.json."""

from __future__ import annotations

import io
import json

from conftest import SCENARIOS

from railvbi.analysis.plausibility import plausibility
from railvbi.analysis.progress import Progress
from railvbi.cli import main
from railvbi.scenario.load import load_scenario

HSLM = SCENARIOS / "hslm-20m-simply-supported.toml"


def test_fifty_axles_starting_on_the_deck_are_one_warning():
    """HSLM-A1 placed 5 m onto the deck: several of its 50 moving forces start on it; one
    `starts-on-bridge` finding says so, with how many more."""
    found = [
        f
        for f in plausibility(load_scenario(HSLM, ["train.position=5.0"]))
        if f.rule == "starts-on-bridge"
    ]
    assert len(found) == 1 and "more of the same cause" in found[0].message


def test_delta_zeta_with_an_interaction_model_is_warned_of():
    """delta_zeta = true (the example) with sprung masses: the damping is counted twice."""
    sc = load_scenario(HSLM, ["train.model=sprung_mass", "run.integrator=generalized-alpha"])
    rules = {f.rule: f for f in plausibility(sc)}
    assert "delta-zeta-interaction" in rules and rules["delta-zeta-interaction"].key.endswith(
        "delta_zeta"
    )
    assert "delta-zeta-interaction" not in {f.rule for f in plausibility(load_scenario(HSLM))}


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_first_eta_of_a_resumed_sweep_is_unknown_not_zero():
    """A resumed sweep starts at 600 of 610: the ETA is '?' until an analysis is done, then the
    rate since the first call times what is left."""
    out = _Tty()
    p = Progress("sweep", stream=out, unit="analysis")
    p(600, 610)
    assert "eta     ?" in out.getvalue()
    d0, t0 = p._first  # noqa: SLF001 - the baseline the test sets
    p._first = (d0, t0 - 2.0)  # noqa: SLF001 - two seconds for the next analysis
    assert 17.0 < p.eta(601, 610, t0) < 19.0  # 9 left at 2 s each


def test_the_warnings_of_a_run_are_kept_in_summary_json(tmp_path, capsys):
    """The run's warnings (here: dt coarser than the rule, a train starting on the deck) are
    printed and kept in summary.json under warnings; summary.json has the verdict."""
    out = tmp_path / "o"
    argv = [
        "run",
        str(HSLM),
        "--out",
        str(out),
        "--set",
        "train.position=5.0",
        "--set",
        "run.duration=0.05",
    ]
    assert main(argv) == 0
    err = [x for x in capsys.readouterr().err.splitlines() if x.startswith("railvbi: warning: ")]
    summary = json.loads((out / "summary.json").read_text())
    assert len(err) == len(summary["warnings"]) >= 2
    assert [f"railvbi: warning: {w}" for w in summary["warnings"]] == err
    assert summary["verdict"] in ("pass", "fail")
