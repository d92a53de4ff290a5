"""The EN verdict of one run (summary.json ``criteria`` and ``verdict``): each EN 1990 A2.4.4 /
EN 1991-2 §6.4 criterion the run's model can give, in the schema of
:mod:`railvbi.standards.criteria`, and those it cannot give listed as not assessed with the reason.

- deck acceleration (EN 1990 A2.4.4.2.1(4)P): the peak of the EN-filtered vertical deck
  acceleration over every monitor and deck point (:attr:`Scenario.deck_points`) against 3.5
  m/s^2 (ballasted) or 5 m/s^2 (direct fastening);
- passenger comfort (EN 1990 A2.4.4.3.2, Table A2.9): the peak car-body vertical acceleration
  b_v of the vehicles with a body against the "very good" level 1.0 m/s^2 (the level reached is in
  ``reason``); not assessed for moving forces (no car body);
- the criteria of other commands are listed as not assessed, naming the command that gives them:
  the dynamic enhancement against Phi x LM71 (``railvbi sweep``), the deformations under
  LM71 x Phi (``railvbi en1991 check``).
"""

from __future__ import annotations

import numpy as np

from railvbi.scenario.model import Scenario, is_deck_label
from railvbi.standards import en1991
from railvbi.standards.criteria import Criterion, not_assessed

DECK_SOURCE = "EN 1990:2002/A1:2005 A2.4.4.2.1(4)P: 3.5 m/s^2 ballasted, 5 m/s^2 direct fastening"
COMFORT_SOURCE = "EN 1990:2002/A1:2005 A2.4.4.3.2, Table A2.9 (1.0 / 1.3 / 2.0 m/s^2)"


def deck_acceleration(
    cols, data, sc: Scenario, cutoff_hz: float, extra: dict | None = None
) -> Criterion:
    """The deck acceleration criterion from the ``bridge.az@X`` columns of a run (module
    docstring); ``extra``: where it governs beyond the position and time (train, speed)."""
    idx = [i for i, c in enumerate(cols) if c.startswith("bridge.az@")]
    form = sc.bridge.get("track_form", "ballasted")
    limit = en1991.DECK_ACCELERATION_LIMITS[form]
    title = f"peak vertical deck acceleration ({form.replace('_', ' ')} track)"
    if not idx:
        return not_assessed(
            "deck_acceleration",
            title,
            "m/s^2",
            "EN 1990 A2.4.4.2.1(4)P",
            DECK_SOURCE,
            "the run records no deck acceleration",
        )
    a = en1991.filter_acceleration(data[:, idx], sc.run["dt"], cutoff_hz)
    peak = np.abs(a)
    row, col = np.unravel_index(int(np.argmax(peak)), peak.shape)
    label = cols[idx[col]].split("@", 1)[1]
    x = float(label[5:]) if is_deck_label(label) else next(m.x for m in sc.monitors if m.label == label)
    deck = any(is_deck_label(cols[i].split("@", 1)[1]) for i in idx)
    where = "every monitor and deck point" if deck else "the monitors only"
    return Criterion(
        "deck_acceleration",
        title,
        float(peak[row, col]),
        limit,
        "m/s^2",
        "EN 1990 A2.4.4.2.1(4)P",
        DECK_SOURCE,
        governing={**(extra or {}), "x_m": x, "t_s": float(data[row, 0])},
        reason=f"EN-filtered at {cutoff_hz:.4g} Hz ({en1991.FILTER_STATEMENT}); maximum over {where}",
    )


def comfort(cols, data, extra: dict | None = None) -> Criterion:
    """Passenger comfort b_v: the peak |car-body vertical acceleration| of every vehicle with a
    body against the "very good" level (module docstring)."""
    idx = [i for i, c in enumerate(cols) if c.endswith(".body.z.a")]
    title = "peak car-body vertical acceleration b_v (passenger comfort, very good)"
    if not idx:
        return not_assessed(
            "comfort_bv",
            title,
            "m/s^2",
            "EN 1990 A2.4.4.3.2",
            COMFORT_SOURCE,
            "the vehicles are moving forces (no car body); model them (car2d, car3d) to assess it",
        )
    peak = np.abs(data[:, idx])
    row, col = np.unravel_index(int(np.argmax(peak)), peak.shape)
    value = float(peak[row, col])
    return Criterion(
        "comfort_bv",
        title,
        value,
        en1991.COMFORT_LEVELS[0][1],
        "m/s^2",
        "EN 1990 A2.4.4.3.2",
        COMFORT_SOURCE,
        governing={**(extra or {}), "vehicle": cols[idx[col]].split(".")[0], "t_s": float(data[row, 0])},
        reason=f"comfort level reached: {en1991.comfort_level(value)} (unfiltered)",
    )


def elsewhere(ids=("dynamic_enhancement", "deflection_LM71", "end_rotation_LM71")) -> list[Criterion]:
    """The criteria of other commands, listed by a single run as not assessed."""
    titles = {
        "dynamic_enhancement": (
            "dynamic enhancement (1 + phi'dyn + phi''/2) vs Phi x LM71",
            "EN 1991-2 6.4.6.5(3)",
        ),
        "deflection_LM71": ("vertical deflection under LM71 x Phi", "EN 1990 A2.4.4.2.3"),
        "end_rotation_LM71": ("end rotation of the deck under LM71 x Phi", "EN 1990 A2.4.4.2.3"),
    }
    where = {
        "dynamic_enhancement": "needs the trains' static effect against Phi x LM71: railvbi sweep "
        "gives it (EN 1991-2 eq. 6.16)",
        "deflection_LM71": "a static LM71 load case: railvbi en1991 check SCENARIO gives it",
        "end_rotation_LM71": "a static LM71 load case: railvbi en1991 check SCENARIO gives it",
    }
    return [
        not_assessed(i, titles[i][0], "-", titles[i][1], "EN 1991-2 / EN 1990 A2", where[i]) for i in ids
    ]


def run_criteria(cols, data, sc: Scenario, cutoff_hz: float) -> list[Criterion]:
    """Every criterion of one run (module docstring)."""
    return [deck_acceleration(cols, data, sc, cutoff_hz), comfort(cols, data), *elsewhere()]
