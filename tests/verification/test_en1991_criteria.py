"""The EN criteria of issue 24 item 4, each against a hand calculation: the dynamic factors Phi_2 /
Phi_3 (EN 1991-2 eqs. 6.4, 6.5), phi'' (Annex C eq. C.4), the first-frequency limits of Figure
6.10, LM71's deflection and end rotation on a simply supported beam (closed forms of the
Euler-Bernoulli beam integrated here), the deck acceleration and comfort criteria of a run, the
dynamic enhancement of a sweep (eq. 6.16); `railvbi en1991 check` and its bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import SCENARIOS
from scipy.integrate import quad

from railvbi.analysis.en1991_check import check, lm71_static
from railvbi.cli import main
from railvbi.scenario.load import load_scenario
from railvbi.standards import en1991, lm71

STEEL15 = SCENARIOS / "steel-composite-15m.toml"
L, EI = 15.0, 6.0e9


def test_dynamic_factors_match_the_hand_calculation():
    """L_phi = 15 m: Phi_2 = 1.44 / (3.8730 - 0.2) + 0.82 = 1.2121; Phi_3 = 2.16 / 3.6730 + 0.73
    = 1.3181; Phi_2 at 3 m clamps to 1.67, Phi_3 at 100 m (0.950) to 1.00."""
    assert lm71.phi2(15.0) == pytest.approx(1.2121, abs=1e-4)
    assert lm71.phi3(15.0) == pytest.approx(1.3181, abs=1e-4)
    assert lm71.phi2(3.0) == pytest.approx(1.67, rel=1e-9)
    assert lm71.phi3(100.0) == pytest.approx(1.0, rel=1e-9)


def test_phi_irregularity_matches_the_hand_calculation():
    """L = 15 m, n0 = 5.408 Hz, v > 22 m/s: phi'' = 0.01 [56 e^-2.25 + 50 (5.408 x 15 / 80 - 1)
    e^-0.5625] = 0.01 (5.9025 + 0.3989) = 0.0630; at 11 m/s, a = 0.5: half of it."""
    assert lm71.phi_irregularity(15.0, 5.408, 61.1) == pytest.approx(0.0630, abs=1e-4)
    assert lm71.phi_irregularity(15.0, 5.408, 11.0) == pytest.approx(0.0315, abs=1e-4)
    assert lm71.phi_irregularity(60.0, 1.0, 61.1) == pytest.approx(0.0, abs=1e-6)  # >= 0


def test_frequency_limits_of_figure_6_10():
    """15 m: lower 80 / 15 = 5.333 Hz, upper 94.76 x 15^-0.748 = 12.50 Hz; 40 m: lower
    23.58 x 40^-0.592 = 2.655 Hz, upper 6.002 Hz; outside 4-100 m: none."""
    lo, hi = lm71.frequency_limits(15.0)
    assert (lo, hi) == (pytest.approx(5.3333, abs=1e-4), pytest.approx(12.500, abs=1e-3))
    lo, hi = lm71.frequency_limits(40.0)
    assert (lo, hi) == (pytest.approx(2.6554, abs=1e-4), pytest.approx(6.0018, abs=1e-4))
    assert lm71.frequency_limits(3.0) is None and lm71.frequency_limits(120.0) is None


def _closed_form(xc: float) -> tuple[float, float, float]:
    """Midspan deflection, left and right end rotations of a simply supported beam (L, EI) under
    LM71 (alpha = 1) with its axle group centred at xc: point loads P at a from the left give
    w(L/2) = P a' (3 L^2 - 4 a'^2) / (48 EI), a' = min(a, L - a); theta_A = P b (L^2 - b^2) /
    (6 L EI), b = L - a; theta_B = P a (L^2 - a^2) / (6 L EI); the distributed 80 kN/m
    integrated over the bridge outside the axle zone."""

    def w(a):
        a = min(a, L - a)
        return a * (3 * L**2 - 4 * a**2) / (48 * EI)

    def ta(a):
        b = L - a
        return b * (L**2 - b**2) / (6 * L * EI)

    def tb(a):
        return a * (L**2 - a**2) / (6 * L * EI)

    axles = [xc + (k - 1.5) * 1.6 for k in range(4)]
    lo, hi = max(0.0, xc - 3.2), min(L, xc + 3.2)
    out = []
    for f in (w, ta, tb):
        value = sum(250e3 * f(a) for a in axles if 0.0 <= a <= L)
        for seg in ((0.0, lo), (hi, L)):
            if seg[1] > seg[0]:
                value += 80e3 * quad(f, *seg, points=[L / 2] if seg[0] < L / 2 < seg[1] else None)[0]
        out.append(value)
    return out[0], out[1], out[2]


def test_lm71_deflection_and_end_rotation_match_the_closed_forms():
    """The 15 m beam: the largest LM71 deflection over the deck (axle group stepped every 0.05 m)
    is the closed form's at mid-span with the group centred, 14.09 mm, to 0.2%; the end rotation
    the closed form's maximum over the same positions to 0.5%."""
    sc = load_scenario(STEEL15)
    st = lm71_static(sc)
    w_mid = _closed_form(7.5)[0]
    assert w_mid == pytest.approx(0.01409, abs=2e-5)
    assert st["deflection"] == pytest.approx(w_mid, rel=2e-3)
    assert st["x"] == pytest.approx(7.5, abs=0.4)
    theta = max(max(_closed_form(xc)[1:]) for xc in np.arange(0.0, L + 1e-9, 0.05))
    assert max(st["end_rotations"]) == pytest.approx(theta, rel=5e-3)


def test_en1991_check_gives_the_deflection_against_l_over_600_and_the_flowchart():
    """Deflection Phi_2 x 14.09 mm = 17.08 mm against L / 600 = 25 mm: pass; n0 = 5.408 Hz inside
    5.333-12.50 Hz; at 220 km/h the flowchart requires a dynamic analysis, at 160 km/h it cannot
    decide without Annex F (said so)."""
    sc = load_scenario(STEEL15)
    crit, steps, info = check(sc)
    by = {c.id: c for c in crit}
    assert by["deflection_LM71"].value == pytest.approx(lm71.phi2(15.0) * info["lm71"]["deflection"])
    assert by["deflection_LM71"].limit == pytest.approx(0.025, rel=1e-9)
    assert by["deflection_LM71"].check == "pass"
    assert by["frequency_limits_lower"].check == "pass" and by["frequency_limits_upper"].check == "pass"
    assert by["twist_LM71"].check == "not assessed" and "2D beam" in by["twist_LM71"].reason
    assert "required (V > 200 km/h)" in steps[-1]
    _, steps160, _ = check(sc, speed_kmh=160.0)
    assert "Annex F" in steps160[-1] and "not decided" in steps160[-1]
    stiff = load_scenario(STEEL15, ["bridge.EI=6e11"])  # n0 = 54 Hz: above the upper limit
    _, steps_stiff, _ = check(stiff, speed_kmh=160.0)
    assert "outside the limits of Figure 6.10" in steps_stiff[-1]


def test_en1991_check_cli_and_its_bad_input(capsys):
    """`railvbi en1991 check` prints JSON with the criteria; a criterion that does not apply (deck
    twist on a 2D beam) and an unknown one: one line, exit 2, naming it."""
    assert main(["en1991", "check", str(STEEL15), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {c["id"] for c in data["criteria"]} >= {"deflection_LM71", "end_rotation_LM71"}
    for bad, word in (("twist_LM71", "does not apply"), ("bogus", "unknown criterion")):
        assert main(["en1991", "check", str(STEEL15), "--criteria", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and word in err[0] and bad in err[0]


def test_deck_acceleration_criterion_of_a_run_is_the_filtered_deck_wide_peak(tmp_path):
    """summary.json of a run: the deck acceleration criterion is the largest EN-filtered peak
    over the deck; a run monitoring only the governing position gives the same value (to 1e-9:
    the same histories), its limit follows the track form (5 m/s^2 direct fastening)."""
    import railvbi

    res = railvbi.run(STEEL15, {"run.duration": 0.4}, force=True)
    deck = next(c for c in res.summary["criteria"] if c["id"] == "deck_acceleration")
    assert deck["limit"] == pytest.approx(3.5) and deck["unit"] == "m/s^2"
    x = deck["governing"]["x_m"]
    one = railvbi.run(STEEL15, {"run.duration": 0.4, "output.monitors": [x]}, force=True)
    fc = res.summary["en1991"]["acceleration_cutoff_hz"]
    a = en1991.filter_acceleration(one.column(f"bridge.az@{x!r}"), res.summary["dt"], fc)
    assert deck["value"] == pytest.approx(float(np.abs(a).max()), rel=1e-9)
    assert not any("@deck:" in c for c in res.columns)  # histories: the monitors only
    slab = railvbi.run(STEEL15, {"run.duration": 0.4, "bridge.track_form": "direct_fastening"})
    deck5 = next(c for c in slab.summary["criteria"] if c["id"] == "deck_acceleration")
    assert deck5["limit"] == pytest.approx(5.0)
    assert deck5["check"] == ("pass" if deck5["value"] <= 5.0 else "fail")


def test_comfort_criterion_with_vehicle_models_is_the_peak_car_body_acceleration():
    """With car bodies (the ICE3 car2d train, 0.3 s) comfort b_v is max |vehicle*.body.z.a|
    against 1.0 m/s^2 (very good); with moving forces it is not assessed, saying why."""
    import railvbi

    res = railvbi.run(SCENARIOS / "ice3-train-two-span-psd.toml", {"run.duration": 0.3}, force=True)
    cb = next(c for c in res.summary["criteria"] if c["id"] == "comfort_bv")
    body = [c for c in res.columns if c.endswith(".body.z.a")]
    assert body and cb["value"] == pytest.approx(max(float(np.abs(res[c]).max()) for c in body))
    assert cb["limit"] == pytest.approx(1.0) and cb["check"] in ("pass", "fail")
    mf = railvbi.run(STEEL15, {"run.duration": 0.1}, force=True)
    cb0 = next(c for c in mf.summary["criteria"] if c["id"] == "comfort_bv")
    assert cb0["check"] == "not assessed" and "moving forces" in cb0["reason"]


def test_dynamic_enhancement_of_a_sweep_is_eq_6_16():
    """A sweep's dynamic_enhancement criterion: max over its rows of (1 + phi'dyn + phi''/2)
    y_stat (phi'dyn = uz_max / uz_stat - 1, deck-wide) against Phi_2 x y(LM71)."""
    import railvbi

    res = railvbi.sweep(STEEL15, "HSLM-A3", [200.0, 220.0], engine="fast")
    crit = next(c for c in res.meta["criteria"] if c["id"] == "dynamic_enhancement")
    n0 = res.meta["frequencies_hz"][0]
    expected = max(
        (r["uz_max"] / r["uz_stat"] + lm71.phi_irregularity(15.0, n0, r["speed_m_s"]) / 2) * r["uz_stat"]
        for r in res.rows
    )
    assert crit["value"] == pytest.approx(expected, rel=1e-9)
    y71 = lm71_static(load_scenario(STEEL15))["deflection"]
    assert crit["limit"] == pytest.approx(lm71.phi2(15.0) * y71, rel=1e-9)
    assert math.isfinite(crit["margin"])


def test_comfort_criterion_of_a_sweep_with_vehicle_models():
    """An interaction sweep (sprung masses): comfort b_v is the largest car-body acceleration of
    its rows against 1.0 m/s^2; a moving-force sweep lists it as not assessed, saying why."""
    pytest.importorskip("numba")
    import railvbi

    over = {"run.integrator": "generalized-alpha", "bridge.damping.delta_zeta": False}
    res = railvbi.sweep(
        SCENARIOS / "hslm-20m-simply-supported.toml",
        "HSLM-A1",
        [200.0, 210.0],
        over,
        model="sprung_mass",
        engine="fast",
    )
    cb = next(c for c in res.meta["criteria"] if c["id"] == "comfort_bv")
    assert cb["value"] == pytest.approx(max(r["carbody_az_max"] for r in res.rows), rel=1e-9)
    assert cb["limit"] == pytest.approx(1.0) and cb["governing"]["train"] == "HSLM-A1"
    mf = railvbi.sweep(STEEL15, "HSLM-A3", [220.0], engine="fast")
    cb0 = next(c for c in mf.meta["criteria"] if c["id"] == "comfort_bv")
    assert cb0["check"] == "not assessed" and "moving forces" in cb0["reason"]
