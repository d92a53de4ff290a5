"""Converged answers by default (issue 24 item 1): ``run.dt`` left out is chosen by the time step
rule (80 steps per period of the EN cut-off max(30 Hz, 1.5 f1, f3), 20 per axle passing and
contact period); at that step the step engine and the exact modal engine (``--engine fast``)
agree to 0.5% on the filtered peak deck acceleration on 10, 15 and 40 m spans; the 15 m
steel-composite case whose verdict dt = 1 ms flipped fails as its converged value does; a given
dt coarser than the rule is warned of (refused with --strict); Newmark with wheel masses is
refused before any step."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SCENARIOS

from railvbi.analysis.checks import UnstableIntegrator, check_integrator
from railvbi.analysis.plausibility import plausibility
from railvbi.cli import main
from railvbi.scenario.load import load_scenario, validate
from railvbi.scenario.timestep import time_step_rule
from railvbi.standards import en1991
from railvbi.sweeps.engines import fast_engine, step_engine

STEEL15 = SCENARIOS / "steel-composite-15m.toml"

# span [m]: (mass [kg/m], EI [N m^2], EN bridge type) of the three spans of the acceptance
SPANS = {
    10: (1.2e4, 4.86e9, "reinforced_concrete"),
    15: (1.0e4, 6.0e9, "steel_composite"),
    40: (2.0e4, 1.867e11, "prestressed_concrete"),
}


def beam(L: int, speed_kmh: float, train: str, dt: float | None = None, exact: bool = False):
    """A simply supported span of SPANS under moving forces (``exact``: validated for the exact
    modal engine, a sweep's ``--engine fast``: its own time step rule)."""
    m, EI, kind = SPANS[L]
    run = {"speed": speed_kmh / 3.6, "integrator": "newmark"}
    if dt is not None:
        run["dt"] = dt
    return validate(
        {
            "run": run,
            "bridge": {
                "kind": "beam",
                "spans": [float(L)],
                "EI": EI,
                "mass": m,
                "elements_per_span": 20,
                "damping": {"kind": "en1991", "bridge_type": kind, "delta_zeta": True},
            },
            "train": {"preset": train, "model": "moving_force"},
        },
        exact_step=exact,
    )


def filtered_peak(sc, r) -> float:
    fc = time_step_rule(sc).cutoff_hz
    return float(np.abs(en1991.filter_acceleration(r.a, sc.run["dt"], fc)).max())


def test_rule_on_the_15m_span_matches_the_hand_calculation():
    """f1 = pi / (2 L^2) sqrt(EI / m) = 5.4077 Hz, f3 = 9 f1 = 48.67 Hz (the FE beam: 48.671 Hz)
    is the EN cut-off; 1 / (80 f3) = 0.2567 ms, rounded down to two digits: 0.25 ms. The axle
    passing frequency of HSLM-A3 (2 m) at 220 km/h, 30.6 Hz, needs only 1.6 ms."""
    sc = load_scenario(STEEL15)
    f1 = math.pi / (2 * 15.0**2) * math.sqrt(6.0e9 / 1.0e4)
    assert f1 == pytest.approx(5.4077, abs=1e-4)
    rule = sc.run["dt_rule"]
    assert rule["governing"] == "cut-off" and rule["source"] == "rule"
    assert rule["cutoff_hz"] == pytest.approx(9 * f1, rel=2e-3)
    assert sc.run["dt"] == pytest.approx(0.25e-3, rel=1e-9)
    # the chosen step is 1 / (80 f_cut-off) rounded down to two significant digits
    exact = 1.0 / (80 * rule["cutoff_hz"])
    assert sc.run["dt"] == pytest.approx(math.floor(exact / 1e-5) * 1e-5, rel=1e-9)
    assert "80 steps per period of the EN cut-off" in rule["statement"]


def test_axle_passing_frequency_governs_a_stiff_short_span_at_high_speed():
    """A 40 m span at 420 km/h: the cut-off is 30 Hz (dt 0.41 ms) but the axle passing
    frequency of HSLM-A1 (d = 2 m) is 58.3 Hz: 1 / (20 x 58.3) = 0.857 ms, so the cut-off
    still governs; at 1500 km/h (a stress case) the axles pass at 208 Hz and govern: 0.24 ms."""
    sc = beam(40, 420, "HSLM-A1")
    assert sc.run["dt_rule"]["governing"] == "cut-off"
    assert sc.run["dt"] == pytest.approx(0.41e-3, rel=1e-9)
    rule = time_step_rule(sc, speed=1500 / 3.6)
    assert rule.governing == "axle passing"
    assert rule.governing_hz == pytest.approx(1500 / 3.6 / 2.0, rel=1e-9)
    assert rule.dt == pytest.approx(0.00024, rel=1e-9)


def test_hslm_a3_at_220_kmh_fails_at_the_chosen_step_as_converged():
    """The issue's case: at dt = 1 ms the step engine gives 3.481 m/s^2, a pass against 3.5;
    at the chosen step (0.25 ms) 3.517, a fail, within 0.5% of the exact modal engine's 3.527
    (at dt -> 0 the step engine tends to it: 3.507 at 0.5 ms)."""
    sc = load_scenario(STEEL15)
    step = filtered_peak(sc, step_engine(sc))
    fast = filtered_peak(sc, fast_engine(sc))
    assert step > 3.5 and fast > 3.5
    assert step == pytest.approx(3.52, abs=0.01)
    assert abs(step - fast) / fast < 0.005
    coarse = load_scenario(STEEL15, ["run.dt=0.001"])
    assert filtered_peak(coarse, step_engine(coarse)) < 3.5  # the verdict dt = 1 ms gave


CASES = [  # span, train, speed [km/h]: the governing speed of each train family (0.5 ms fast sweep)
    (10, "HSLM-A1", 320),
    (10, "HSLM-A6", 410),
    (15, "HSLM-A3", 220),
    (15, "HSLM-A8", 420),
    (40, "HSLM-A4", 230),
    (40, "HSLM-A9", 420),
]


@pytest.mark.slow
@pytest.mark.parametrize("L,train,speed", CASES, ids=[f"{c[0]}m-{c[1]}-{c[2]}" for c in CASES])
def test_step_and_fast_engines_agree_to_half_a_percent_at_the_chosen_step(L, train, speed):
    """At the chosen step the step engine's filtered peak deck acceleration is within 0.5% of the
    exact modal engine's (the worst of 30 governing cases was 0.23%: benchmarks/bench_timestep.py);
    at 40 steps per cut-off period (twice the step) it was up to 0.68%."""
    sc = beam(L, speed, train)
    step = filtered_peak(sc, step_engine(sc))
    fast = filtered_peak(sc, fast_engine(sc))
    assert abs(step - fast) / fast < 0.005, (step, fast)


def test_a_given_step_coarser_than_the_rule_is_warned_of_and_refused_with_strict(tmp_path, capsys):
    """dt = 1 ms on the 15 m span: kept, one warning naming the rule's step; --strict refuses it
    (exit 2, one line); dt at the rule: no warning."""
    coarse = load_scenario(STEEL15, ["run.dt=0.001"])
    found = [f for f in plausibility(coarse) if f.rule == "dt-rule"]
    assert len(found) == 1 and "0.00025 s" in found[0].message and found[0].key == "run.dt"
    fine = load_scenario(STEEL15, ["run.dt=0.00025"])
    assert not [f for f in plausibility(fine) if f.rule == "dt-rule"]
    status = main(
        ["run", str(STEEL15), "--out", str(tmp_path / "o"), "--set", "run.dt=0.001", "--strict"]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "run.dt" in err[0] and "[--strict]" in err[0]
    assert not (tmp_path / "o").exists()


def test_newmark_with_wheel_masses_is_refused_before_any_analysis(tmp_path, capsys):
    """`railvbi sweep scenarios/hslm-20m-simply-supported.toml --trains HSLM-A1 --model
    interaction` stopped at its first analysis with "the solution blew up"; it is refused before
    any analysis (exit 2, one line naming run.integrator and the remedy), and nothing runs."""
    out = tmp_path / "sw"
    argv = ["sweep", str(SCENARIOS / "hslm-20m-simply-supported.toml"), "--trains", "HSLM-A1"]
    status = main([*argv, "--speeds", "200", "--model", "interaction", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1, err
    assert "run.integrator" in err[0] and "generalized-alpha" in err[0] and "unstable" in err[0]
    assert not (out / "analyses.jsonl").exists()
    sc = load_scenario(SCENARIOS / "yang-yau-sprung-mass.toml", ["run.integrator=newmark"])
    check_integrator(sc)  # a sprung mass without a wheel mass: Newmark is stable
    with pytest.raises(UnstableIntegrator, match="vehicle 0"):
        check_integrator(
            load_scenario(
                SCENARIOS / "yang-yau-sprung-mass.toml",
                ["run.integrator=newmark", "vehicles.0.wheel_mass=1800.0"],
            )
        )


def test_verify_dt_reports_the_change_of_each_governing_peak(tmp_path):
    """`railvbi sweep --verify-dt` (the Python API's verify_dt): the governing analyses rerun at
    dt / 2. With the step engine at a given dt = 1 ms the deck-wide peak of HSLM-A3 at 220 km/h
    on the 15 m span moves by 0.37% at 0.5 ms; at the rule's step (0.25 ms) by less than half of
    that, and less than 0.5%."""
    import railvbi

    def check(overrides):
        res = railvbi.sweep(
            STEEL15, "HSLM-A3", [220.0], overrides, engine="step", verify_dt=True, force=True
        )
        cases = res.meta["verify_dt"]["cases"]
        assert [(c["train"], c["speed_kmh"]) for c in cases] == [("HSLM-A3", 220.0)]
        c = cases[0]
        assert c["relative_change"] == pytest.approx(c["change"] / c["az_filt_max"], rel=1e-9)
        assert c["dt_sensitive"] == (abs(c["az_filt_max"] - 3.5) <= abs(c["change"]))
        return c

    coarse = check(["run.dt=0.001"])
    assert coarse["dt"] == pytest.approx(0.001, rel=1e-9)
    fine = check(None)
    assert fine["dt"] == pytest.approx(0.00025, rel=1e-9)
    assert abs(fine["relative_change"]) < 0.005
    assert abs(coarse["relative_change"]) > 2 * abs(fine["relative_change"])


def test_a_step_below_what_the_work_guard_allows_is_one_line_exit_2(tmp_path, capsys):
    """run.dt = 1e-9 s on the 15 m span (6e10 steps): refused by the work guard, one line naming
    the steps, exit 2, nothing written; an unknown train in a sweep: one line naming it."""
    out = tmp_path / "o"
    assert main(["run", str(STEEL15), "--out", str(out), "--set", "run.dt=1e-9"]) == 2
    err = [x for x in capsys.readouterr().err.splitlines() if not x.startswith("railvbi: warning")]
    assert len(err) == 1 and "run refused" in err[0] and "steps" in err[0]
    assert not out.exists()
    argv = ["sweep", str(STEEL15), "--trains", "HSLM-A99", "--speeds", "200", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "HSLM-A99" in err[0]


@pytest.mark.slow
def test_the_deck_wide_envelope_finds_every_failure_that_mid_span_misses():
    """The issue's 610-analysis sweep of the 15 m span (HSLM-A1...A10, 120-420 km/h every 5 km/h,
    the fast engine at the rule's step), with monitors every 0.5 m: 446 analyses fail at
    mid-span, 453 over the 0.5 m monitors, and the deck-wide envelope finds each of those (454:
    its points are 0.375 m apart)."""
    import railvbi

    monitors = [0.5 * k for k in range(1, 30)]
    res = railvbi.sweep(STEEL15, "HSLM-A", "120:420:5", {"output.monitors": monitors}, engine="fast")
    assert len(res.rows) == 610
    labels = [f"{x!r}" for x in monitors]
    mid = {i for i, r in enumerate(res.rows) if r["az_filt_max@7.5"] > 3.5}
    half_m = {i for i, r in enumerate(res.rows) if max(r[f"az_filt_max@{m}"] for m in labels) > 3.5}
    deck = {i for i, r in enumerate(res.rows) if r["az_check"] == "fail"}
    assert len(mid) == 446 and len(half_m) == 453
    assert half_m <= deck and mid <= deck and len(deck) == 454


def test_the_deck_wide_envelope_does_not_depend_on_the_mesh():
    """The deck points are read through the shape functions: 20 elements per span (the default)
    and 80 give the same deck-wide peaks and positions on the 15 m span (measured: 0.003%)."""
    import railvbi

    def peaks(n):
        res = railvbi.sweep(
            STEEL15, "HSLM-A3,HSLM-A1", [220.0, 350.0], {"bridge.elements_per_span": n}, engine="fast"
        )
        return [(r["az_filt_max"], r["az_filt_max_x"]) for r in res.rows]

    for (a20, x20), (a80, x80) in zip(peaks(20), peaks(80), strict=True):
        assert a20 == pytest.approx(a80, rel=1e-3) and x20 == pytest.approx(x80, abs=1e-9)


@pytest.mark.parametrize("L,train,speed", CASES, ids=[f"{c[0]}m-{c[1]}-{c[2]}" for c in CASES])
def test_the_exact_engines_step_samples_the_converged_peaks(L, train, speed):
    """The exact modal engine of moving forces takes 40 steps per cut-off period (1 / (40 f_c)
    rounded down to two digits: the hand rule); at that step its deck-wide filtered peak and
    peak displacement are within 0.5% of those at a quarter of the step (measured: 0.03% at
    most on these six cases; the sampling bound for a component at the cut-off is 0.31%)."""
    sc = beam(L, speed, train, exact=True)
    rule = sc.run["dt_rule"]
    assert rule["governing"] == "cut-off" and "40 steps per period" in rule["statement"]
    exact = 1.0 / (40 * rule["cutoff_hz"])
    e = math.floor(math.log10(exact)) - 1
    assert sc.run["dt"] == pytest.approx(math.floor(exact / 10.0**e + 1e-9) * 10.0**e, rel=1e-9)
    assert sc.run["dt"] > beam(L, speed, train).run["dt"]  # coarser than the step engine's
    fine = beam(L, speed, train, dt=sc.run["dt"] / 4, exact=True)
    peaks = []
    for s in (sc, fine):
        r = fast_engine(s.with_deck())
        a = en1991.filter_acceleration(r.a, s.run["dt"], rule["cutoff_hz"])
        peaks.append((float(np.abs(a).max()), float(np.abs(r.u).max())))
    (a1, u1), (a4, u4) = peaks
    assert abs(a1 - a4) / a4 < 0.005, (a1, a4)
    assert abs(u1 - u4) / u4 < 0.005, (u1, u4)


def test_a_fast_sweep_states_the_exact_rule_and_interaction_keeps_the_step_rule():
    """A sweep on the fast engine with moving forces runs at the exact rule's step (0.83 ms on
    the 20 m beam: 40 steps per 30 Hz period) and states it; with vehicle models (the llm step
    of the step engine) the step rule's 80 stays."""
    import railvbi

    sc20 = SCENARIOS / "hslm-20m-simply-supported.toml"
    res = railvbi.sweep(sc20, "HSLM-A1", [200.0, 300.0], engine="fast", overrides=["run.dt=auto"])
    assert {r["dt"] for r in res.rows} == {0.00083}
    assert res.meta["dt"] == 0.00083 and "40 steps per period" in res.meta["dt_rule"]["statement"]
    assert not any("coarser than the time step rule" in w for w in res.meta["warnings"])
    step = railvbi.sweep(sc20, "HSLM-A1", [200.0], overrides=["run.dt=auto"])
    assert {r["dt"] for r in step.rows} == {0.00041}
    raw = {**beam(15, 200, "HSLM-A1", exact=True).raw}
    raw["train"] = {"preset": "HSLM-A1", "model": "sprung_mass"}
    raw["run"] = {**raw["run"], "integrator": "generalized-alpha"}
    inter = validate(raw, exact_step=True)
    assert "80 steps per period" in inter.run["dt_rule"]["statement"]
