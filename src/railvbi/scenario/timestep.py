"""The time step a scenario's check needs, and the bridge frequencies it is chosen from.

``run.dt`` may be left out: :func:`time_step_rule` chooses it as the largest step that samples

- the EN 1991-2 §6.4.6.3.3(3) cut-off of the deck acceleration f_c = max(30 Hz, 1.5 f1, f3)
  with at least ``SAMPLES_PER_CUTOFF_PERIOD`` = 80 steps per period (dt <= 1 / (80 f_c));
- the axle passing frequency v / d_min (d_min the shortest distance between two axles) with at
  least ``SAMPLES_PER_AXLE_PERIOD`` = 20 steps per period;
- each compliant contact mode (``contact.vertical`` = "hertz" or "hertz-linear": the wheel's
  effective mass 1 / (W^T M^-1 W)_jj on its linearized contact spring, in series with the track
  spring) with at least ``SAMPLES_PER_CONTACT_PERIOD`` = 20 steps per period.

80 steps per cut-off period (the step rounded down to two significant digits) is what the step
engine (the average-acceleration or generalized-alpha step of the FE beam) needs for its
filtered peak deck accelerations to agree with the exact modal engine (``--engine fast``) to
0.5%: measured on 10, 15 and 40 m spans under every HSLM-A train at its governing speed
(benchmarks/bench_timestep.py; 40 steps gave up to 0.68%, 20 steps up to 2.6%). Modes above
the cut-off are not resolved on purpose: the check filters them out. The chosen step and the
statement of the rule go to summary.json (``dt_rule``);
a given ``run.dt`` coarser than the rule is kept and warned of (refused with ``--strict``).

The exact modal engine of moving forces (a sweep's ``--engine fast`` with moving-force trains:
``exact=True``) integrates each mode exactly for forces linear between samples, so its step does
not integrate the response, it only samples it (the peaks and the EN filter's input): it takes
``SAMPLES_PER_CUTOFF_PERIOD_EXACT`` = 40 steps per cut-off period (the axle and contact terms as
above). A component at the cut-off itself, sampled 40 times a period, has its peak read at most
1 - cos(pi / 40) = 0.31% low; measured on the 610 analyses of the 20 m HSLM sweep, the
deck-wide filtered peaks at 40 steps differ from those at 160 by at most 0.14% (0.03% at 80),
the peak displacements by 6e-5 (tests/verification/test_timestep.py checks the 10, 15 and 40 m
spans).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

SAMPLES_PER_CUTOFF_PERIOD = 80
SAMPLES_PER_CUTOFF_PERIOD_EXACT = 40  # the exact modal engine of moving forces (module docstring)
SAMPLES_PER_AXLE_PERIOD = 20
SAMPLES_PER_CONTACT_PERIOD = 20
EXACT_NOTE = " (the exact modal engine: the step samples the response, it does not integrate it)"
MAX_DT = 0.01  # [s]: the rule never chooses a coarser step
MAX_RULE_DOFS = 100_000  # a larger 2D beam: run.dt must be given (no eigen-solve to choose it)


@dataclass(frozen=True)
class TimeStepRule:
    """The step a scenario needs: ``dt`` [s], the frequency that governs it ``governing_hz``
    [Hz] and what it is (``governing``: "cut-off", "axle passing" or "contact"), the EN cut-off
    ``cutoff_hz`` [Hz], and ``statement``, the rule in words with its numbers."""

    dt: float
    governing: str
    governing_hz: float
    cutoff_hz: float
    statement: str

    def to_json(self) -> dict:
        return {
            "dt": self.dt,
            "governing": self.governing,
            "governing_hz": self.governing_hz,
            "cutoff_hz": self.cutoff_hz,
            "statement": self.statement,
        }


_FREQUENCIES: dict[str, tuple[float, ...]] = {}  # bridge digest -> lowest vertical frequencies


_LAST_BRIDGE: list = [None, ""]  # [the bridge table last digested, its digest]


def bridge_key(bridge: dict) -> str:
    """SHA-256 of a bridge table (what identifies its modes); the same table object as last
    time is not digested again (a validated table is not changed; a sweep's analyses of one
    train share theirs: railvbi.scenario.load.at_speed)."""
    if _LAST_BRIDGE[0] is bridge:
        return _LAST_BRIDGE[1]
    text = json.dumps(bridge, sort_keys=True, default=str)
    key = hashlib.sha256(text.encode()).hexdigest()
    _LAST_BRIDGE[:] = [bridge, key]
    return key


def bridge_vertical_frequencies(sc, model=None, n: int = 3) -> tuple[float, ...]:
    """The ``n`` lowest vertical natural frequencies of the scenario's bridge [Hz] (3D bridges:
    the modes typed vertical at the deck by ``railvbi.bridge.frame3d.describe_modes``)."""
    model = model if model is not None else sc.build_bridge()
    if sc.is_3d:
        from railvbi.bridge.frame3d import describe_modes

        modes = describe_modes(model, max(4 * n, 12))
        vert = [f for f, kind in modes if kind.startswith("vertical")]
        f = vert[:n] if len(vert) >= n else [f for f, _ in modes][:n]
        return tuple(float(x) for x in f)
    from railvbi.bridge.beam import ModalBeam, natural_frequencies

    if isinstance(model, ModalBeam):
        return tuple(float(x) for x in (model.omega / (2 * np.pi))[:n])
    return tuple(float(x) for x in natural_frequencies(model.M, model.K, n))


def cached_frequencies(sc) -> tuple[float, ...]:
    """:func:`bridge_vertical_frequencies` (three), once per bridge table in this process."""
    key = bridge_key(sc.bridge)
    f = _FREQUENCIES.get(key)
    if f is None:
        f = _FREQUENCIES[key] = bridge_vertical_frequencies(sc, None, 3)
    return f


def contact_frequencies(sc, train) -> list[tuple[str, float]]:
    """(label, frequency [Hz]) of each compliant vertical contact: the contact's effective mass
    on its spring linearized at the static wheel load (module docstring); empty for rigid
    contact."""
    c = sc.contact
    if c["vertical"] == "rigid":
        return []
    from railvbi.interface.contact import hertz_constant, linear_stiffness

    out = []
    k_t = c.get("track_stiffness")
    for k, tv in enumerate(train.vehicles):
        m = tv.model
        if not m.is_constrained:
            continue
        radius = float(c.get("wheel_radius") or getattr(m, "r0", None) or 0.46)
        C_H = c.get("hertz_constant") or hertz_constant(radius, c["rail_head_radius"])
        n_w = 1.0 if m.kind == "car3d" else 2.0
        Minv_W = np.linalg.pinv(m.M) @ m.W  # (car3d: DOFs without a mass of their own)
        flex = np.einsum("ij,ij->j", m.W, Minv_W)  # (W^T M^-1 W)_jj [1/kg]
        static = m.static_contact_forces
        for j, kind in enumerate(m.kinds):
            if kind != "z" or not flex[j] > 0:
                continue
            k_c = n_w * linear_stiffness(C_H, static[j] / n_w)
            if k_t:
                k_c = 1.0 / (1.0 / k_c + 1.0 / (n_w * k_t))
            out.append((f"vehicle{k}.contact{j}", math.sqrt(k_c * flex[j]) / (2 * math.pi)))
    return out


_TRAIN_TERMS: dict[str, tuple[list[float], list[tuple[str, float]]]] = {}


def _train_terms(sc) -> tuple[list[float], list[tuple[str, float]]]:
    """The train's part of the rule: ([the shortest distance between two contacts] or [], the
    compliant contacts' frequencies :func:`contact_frequencies`), once per train and contact
    table in this process (a sweep asks for every speed of each train)."""
    if _LAST_TERMS[0] is sc.vehicles and _LAST_TERMS[1] is sc.contact:  # (at_speed's scenarios)
        return _LAST_TERMS[2]
    key = json.dumps([sc.vehicles, sc.contact], sort_keys=True, default=str)
    got = _TRAIN_TERMS.get(key)
    if got is None:
        train = sc.build_train()
        x = np.unique(np.concatenate([tv.contact_x0 for tv in train.vehicles]))
        gaps = [float(np.diff(x).min())] if x.size > 1 else []
        got = _TRAIN_TERMS[key] = (gaps, contact_frequencies(sc, train))
    _LAST_TERMS[:] = [sc.vehicles, sc.contact, got]
    return got


_LAST_TERMS: list = [None, None, None]  # [vehicle entries, contact table, their _train_terms]


def _round_down(x: float) -> float:
    """``x`` > 0 rounded down to two significant digits (0.2568 ms -> 0.25 ms)."""
    e = math.floor(math.log10(x)) - 1
    return float(f"{math.floor(x / 10.0**e + 1e-9)}e{e}")


def time_step_rule(sc, speed: float | None = None, exact: bool = False) -> TimeStepRule:
    """The time step ``sc`` needs at ``speed`` [m/s] (default ``run.speed``): module docstring.
    ``exact``: for the exact modal engine of moving forces (40 steps per cut-off period)."""
    from railvbi.standards.en1991 import acceleration_cutoff

    b = sc.bridge
    if b["kind"] == "beam" and 2 * (len(b["spans"]) * b["elements_per_span"] + 1) > MAX_RULE_DOFS:
        raise ValueError(f"a beam of more than {MAX_RULE_DOFS} DOFs")
    v = float(speed if speed is not None else sc.run["speed"])
    f = cached_frequencies(sc)
    fc = acceleration_cutoff(f)
    n_fc = SAMPLES_PER_CUTOFF_PERIOD_EXACT if exact else SAMPLES_PER_CUTOFF_PERIOD
    cands = [("cut-off", fc, n_fc)]
    gaps, contact = _train_terms(sc)
    if gaps and min(gaps) > 0:
        cands.append(("axle passing", v / min(gaps), SAMPLES_PER_AXLE_PERIOD))
    if contact:
        cands.append(("contact", max(fk for _, fk in contact), SAMPLES_PER_CONTACT_PERIOD))
    name, f_g, n = max(cands, key=lambda c: c[1] * c[2])  # the smallest step
    dt = min(MAX_DT, _round_down(1.0 / (f_g * n)))
    parts = [
        f"{n_fc} steps per period of the EN cut-off {fc:.4g} Hz "
        f"(max(30 Hz, 1.5 f1, f3), f1 = {f[0]:.4g} Hz)" + (EXACT_NOTE if exact else "")
    ]
    if gaps and min(gaps) > 0:
        parts.append(
            f"{SAMPLES_PER_AXLE_PERIOD} per period of the axle passing frequency "
            f"{v / min(gaps):.4g} Hz ({min(gaps):g} m at {v:.4g} m/s)"
        )
    if contact:
        parts.append(
            f"{SAMPLES_PER_CONTACT_PERIOD} per period of the highest contact mode "
            f"{max(fk for _, fk in contact):.4g} Hz"
        )
    statement = f"dt = {dt:.4g} s: at least " + "; ".join(parts) + f" (governed by the {name} frequency)"
    return TimeStepRule(dt, name, f_g, fc, statement)
